import dataclasses
import json

import pytest

from sbmvtrack.demo import README_END, README_START, SMOKE, default_config_path, publish_readme, run_demo


def test_demo_smoke_run_writes_the_whole_report(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\n{README_START}\nold\n{README_END}\n\nrest\n")
    # one validation sequence: the size-rate sweep still runs all three rates and picks one
    settings = dataclasses.replace(SMOKE, n_val=1)
    result = run_demo(tmp_path / "demo", settings, default_config_path(), readme)
    report = tmp_path / "demo" / "report"
    for name in ("metrics.json", "success.png", "precision.png", "energy.json", "energy.txt", "summary.md"):
        assert (report / name).is_file(), name
    assert list(report.glob("*_tracked.mp4")), "annotated video missing"
    metrics = json.loads((report / "metrics.json").read_text())
    assert set(metrics["trackers"]) == {"sbmvtrack_tiny", "sbmvtrack_tiny_paper_inference", "opencv_kcf",
                                        "static_baseline"}
    for entry in metrics["trackers"].values():
        assert {"success_auc", "precision", "norm_precision"} <= set(entry)
    demo = json.loads((report / "demo.json").read_text())
    assert demo["size_rate"] in (1.0, 0.5, 0.25) and set(demo["val_sweep"]) == {"1.0", "0.5", "0.25"}
    assert demo["size_rate"] == result["size_rate"]
    assert set(demo["size_bias"]) == {"training_pairs", "gt_crops_test"}
    assert metrics["convention"] == "ostrack"
    energy = json.loads((report / "energy.json").read_text())
    run = energy["datasets"]["synthetic"]["runs"]["sbmvtrack_tiny"]
    assert 0 < run["energy_mj"] < run["dense_ann_mj"]
    summary = (report / "summary.md").read_text()
    assert "static baseline" in summary and "OpenCV KCF" in summary and "Validation sweep" in summary
    assert result["success_auc"] == pytest.approx(metrics["trackers"]["sbmvtrack_tiny"]["success_auc"])
    text = readme.read_text()
    assert "old" not in text and "Validation sweep" in text and text.endswith("rest\n")
    assert (tmp_path / "docs" / "demo" / "success.png").is_file()


def test_publish_readme_needs_the_markers(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("no markers here\n")
    plot = tmp_path / "p.png"
    plot.write_bytes(b"png")
    with pytest.raises(ValueError, match="demo-summary"):
        publish_readme(readme, "table", plot)
    assert readme.read_text() == "no markers here\n"


def _weights_hash(path):
    import hashlib

    import torch

    state = torch.load(path, map_location="cpu", weights_only=True)["model"]
    h = hashlib.sha256()
    for name in sorted(state):
        h.update(name.encode())
        h.update(state[name].contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def test_demo_training_is_a_function_of_the_seed(tmp_path):
    """A fixed step count, not a clock: the same seed gives bit-identical weights (BN buffers included)."""
    from sbmvtrack.demo import make_data, train_tiny, training_config

    data = make_data(tmp_path / "data", SMOKE)
    hashes = []
    for run, seed in (("a", 42), ("b", 42), ("c", 7)):
        cfg = training_config(default_config_path(), data, SMOKE)
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seed=seed))
        final, summary = train_tiny(cfg, tmp_path / run)
        assert summary["steps"] == 2
        hashes.append(_weights_hash(final))
    assert hashes[0] == hashes[1]
    assert hashes[0] != hashes[2]
