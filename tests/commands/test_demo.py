"""`sbmvtrack demo`: the report is what the pipeline promises (the sweep on validation, the chosen rate the
best there, the baselines given what the tracker gets), every cache is reused only under its identity,
and training is a function of the seed on the demo's own loader path."""

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from sbmvtrack.apps.demo import (
    README_END,
    README_START,
    RELEASE,
    SIZE_RATES,
    STATIC,
    TINY,
    bar_text,
    default_config_path,
    make_data,
    on_demo_data,
    publish_readme,
    run_demo,
    training_config,
)
from sbmvtrack.apps.experiments import SMOKE, run_split, score, train_model
from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.evaluation.baselines import track_opencv
from sbmvtrack.evaluation.results import is_finished, read_boxes
from sbmvtrack.foundation.config.loading import load_config, with_overrides
from sbmvtrack.models.checkpoint import checkpoint_config
from sbmvtrack.models.pretrained import DEFAULT_TRACKER, SHIPPED, file_sha256, pretrained_path

SPLITS = ("photo_test", "synthetic_test")


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    root = tmp_path_factory.mktemp("demo")
    readme = root / "README.md"
    readme.write_text(f"# title\n\n{README_START}\nold\n{README_END}\n\nrest\n")
    result = run_demo(root / "out", SMOKE, default_config_path(), readme, from_scratch=True)
    return root, result


def _json(path):
    return json.loads(path.read_text())


def test_the_report_has_one_block_per_test_split(demo):
    root, result = demo
    report = root / "out" / "report"
    metrics = _json(report / "metrics.json")
    assert set(metrics) == set(SPLITS)
    for block in metrics.values():
        assert set(block["trackers"]) == {RELEASE, TINY, "sbmvtrack_tiny_paper_inference", "opencv_kcf", STATIC}
        for entry in block["trackers"].values():
            assert {"success_auc", "precision", "norm_precision"} <= set(entry)
        assert block["convention"] == "ostrack"
    for split in SPLITS:
        for name in ("success.png", "energy.json"):
            assert (report / split / name).is_file(), (split, name)
        runs = _json(report / split / "energy.json")["datasets"]["synthetic"]["runs"]
        for name in (RELEASE, TINY):
            assert 0 < runs[name]["energy_mj"] < runs[name]["dense_ann_mj"]
    assert list(report.glob("photo_*_tracked.mp4")), "annotated video of a photo test sequence missing"
    assert {"log_w", "log_h", "log_aspect"} <= set(_json(report / "demo.json")["size_bias"]["gt_crops_photo_test"])
    one_step = _json(report / "demo.json")["one_step"]
    assert set(one_step) == set(SPLITS) and all(0 <= v["iou"] <= 1 and v["frames"] > 0 for v in one_step.values())
    summary = (report / "summary.md").read_text()
    assert "One training seed" in summary and "Validation sweep" in summary and "OpenCV KCF" in summary
    assert "One step from the ground truth" in summary
    assert result["success_auc"]["photo_test"] == pytest.approx(metrics["photo_test"]["trackers"][TINY]["success_auc"])
    text = (root / "README.md").read_text()
    assert "old" not in text and "Validation sweep" in text and text.endswith("rest\n")


def test_the_sweep_ran_on_validation_and_chose_its_best(demo):
    """Rescoring the sweep's result folders against the *validation* ground truth gives the recorded sweep
    (so they are validation runs), their first boxes are the validation init boxes, and the chosen rate is
    the best mean there (ties to the larger rate)."""
    root, _ = demo
    out = root / "out"
    info = _json(out / "report" / "demo.json")
    sweep = {float(r): v for r, v in info["val_sweep"].items()}
    assert set(sweep) == set(SIZE_RATES)
    for bench in ("photo", "synthetic"):
        val = out / "data" / bench / "val"
        test_first = {s.name: s.boxes[0] for s in build_dataset("synthetic", out / "data" / bench / "test")}
        for rate in SIZE_RATES:
            folder = out / "val" / bench / f"size_rate_{rate:g}"
            (ev,), sequences = score({"r": folder}, val)
            assert 100 * ev.summary.success_auc == pytest.approx(sweep[rate][f"{bench}_val"])
            for seq in sequences:
                first = read_boxes(folder / f"{seq.name}.txt")[0]
                np.testing.assert_allclose(first, seq.boxes[0], atol=1e-3)
                if seq.name in test_first:  # validation and test sequences share names, not boxes
                    assert not np.allclose(first, test_first[seq.name])
    best = max(SIZE_RATES, key=lambda r: (round(sweep[r]["mean"], 6), r))
    assert info["size_rate"] == best
    assert sweep[best]["mean"] == pytest.approx(np.mean([sweep[best]["photo_val"], sweep[best]["synthetic_val"]]))


def test_the_baselines_get_what_the_tracker_gets(demo):
    """The demo's OpenCV rows equal a direct run on the full-resolution test frames from the ground-truth
    init box, and the static baseline repeats that box: no baseline is handicapped."""
    root, _ = demo
    out = root / "out"
    for split in SPLITS:
        sequences = list(build_dataset("synthetic", out / "data" / split.split("_")[0] / "test"))
        for seq in sequences:
            direct, _ = track_opencv("kcf", seq.frames, seq.boxes[0])
            demo_boxes = read_boxes(out / "results" / split / "opencv_kcf" / f"{seq.name}.txt")
            np.testing.assert_allclose(demo_boxes, direct, atol=1e-3)
            static = read_boxes(out / "results" / split / STATIC / f"{seq.name}.txt")
            np.testing.assert_allclose(static, np.repeat(seq.boxes[:1], len(seq), axis=0), atol=1e-3)
            tiny = read_boxes(out / "results" / split / TINY / f"{seq.name}.txt")
            np.testing.assert_allclose(tiny[0], seq.boxes[0], atol=1e-3)


def test_a_rerun_reuses_every_cache_and_a_tracker_change_reruns_the_results(demo, tmp_path):
    root, _ = demo
    out = root / "out"
    again = run_demo(out, SMOKE, default_config_path(), from_scratch=True)
    assert {c.status for c in again["checks"]} == {"reused"}, [c.line() for c in again["checks"]]
    assert all(s == "reused" for s in _json(out / "report" / "demo.json")["reuse"].values())
    # the demo's results cache under a changed tracker setting: the folder is rerun, naming the key
    results = tmp_path / "results"
    shutil.copytree(out / "results" / "photo_test" / TINY, results)
    chosen = load_config(out / "report" / "chosen_config.yaml")
    checkpoint = out / "train" / "model_final.pt"
    root_test = out / "data" / "photo" / "test"
    assert run_split(chosen, checkpoint, root_test, results).check.reused
    changed = run_split(with_overrides(chosen, ["tracker.update_threshold=0.65"]), checkpoint, root_test, results)
    assert changed.check.status.startswith("rebuilt") and "tracker.update_threshold" in changed.check.status
    assert changed.fps and all(is_finished(results, name) for name in changed.fps)


def test_the_data_cache_follows_its_settings(tmp_path):
    data, checks = make_data(tmp_path, SMOKE)
    assert [c.status for c in checks] == ["new", "new"]
    _, checks = make_data(tmp_path, SMOKE)
    assert [c.status for c in checks] == ["reused", "reused"]
    fewer = dataclasses.replace(SMOKE.photo, plan=dataclasses.replace(SMOKE.plan("photo"), n_test=1))
    _, checks = make_data(tmp_path, dataclasses.replace(SMOKE, photo=fewer))
    assert checks[0].status == "rebuilt: plan.n_test changed" and checks[1].reused
    assert build_dataset("synthetic", data["photo"] / "test").sequence_names() == ["photo_001"]


def _weights_hash(path):
    import hashlib

    import torch

    state = torch.load(path, map_location="cpu", weights_only=True)["model"]
    h = hashlib.sha256()
    for name in sorted(state):
        h.update(name.encode())
        h.update(state[name].contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def test_demo_training_is_a_function_of_the_seed(demo, tmp_path):
    """A fixed step count, not a clock, on the demo's loader path (one worker process): the same seed gives
    bit-identical weights (BN buffers included), another seed others; a changed recipe retrains."""
    data, checks = make_data(demo[0] / "out" / "data", SMOKE)  # the demo's own data (read only here)
    assert [c.status for c in checks] == ["reused", "reused"]
    base = training_config(default_config_path(), data, SMOKE)
    hashes = []
    for run, seed in (("a", 42), ("b", 42), ("c", 7)):
        cfg = with_overrides(base, ["data.num_workers=1", f"train.seed={seed}"])
        trained = train_model(cfg, tmp_path / run)
        assert trained.summary["steps"] == 2 and trained.check.status == "new"
        hashes.append(_weights_hash(trained.checkpoint))
    assert hashes[0] == hashes[1]
    assert hashes[0] != hashes[2]
    same = train_model(with_overrides(base, ["data.num_workers=1", "train.seed=42"]), tmp_path / "a")
    assert same.check.reused and _weights_hash(same.checkpoint) == hashes[0]
    other = train_model(with_overrides(base, ["data.num_workers=1", "train.seed=42", "train.lr_head=1e-3"]),
                        tmp_path / "a")
    assert other.check.status.startswith("rebuilt") and "lr_head" in other.check.status


def test_publish_readme_needs_the_markers(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("no markers here\n")
    plot = tmp_path / "p.png"
    plot.write_bytes(b"png")
    with pytest.raises(ValueError, match="demo-summary"):
        publish_readme(readme, "table", plot)
    assert readme.read_text() == "no markers here\n"


@pytest.fixture(scope="module")
def shipped_demo(tmp_path_factory):
    """The default demo (`make demo`): the shipped tracker, no training."""
    out = tmp_path_factory.mktemp("shipped") / "out"
    return out, run_demo(out, SMOKE, default_config_path())


def test_the_default_demo_reports_the_shipped_weights_without_training(shipped_demo):
    out, result = shipped_demo
    report = out / "report"
    metrics = _json(report / "metrics.json")
    for block in metrics.values():
        assert set(block["trackers"]) == {RELEASE, "opencv_kcf", STATIC}
        assert block["host"]["seed"] == 42 and block["host"]["cpu_capability"]  # seed, CPU and ISA per block
    assert not (out / "train").exists() and not (out / "val").exists()  # nothing trained, nothing swept
    info = _json(report / "demo.json")
    assert info["from_scratch"] is False and info["size_rate"] == 1.0 and info["val_sweep"] == {}
    pin = SHIPPED[DEFAULT_TRACKER]
    assert info["release"]["sha256"] == pin.sha256 == file_sha256(pretrained_path(DEFAULT_TRACKER))
    assert Path(info["checkpoint"]) == pretrained_path(DEFAULT_TRACKER)
    summary = (report / "summary.md").read_text()
    assert "the shipped weights" in summary and "make demo-scratch" in summary and "Validation sweep" not in summary
    assert result["success_auc"] == result["release_success_auc"]
    for split in SPLITS:  # the shipped tracker starts every test sequence on its ground-truth box
        for seq in build_dataset("synthetic", out / "data" / split.split("_")[0] / "test"):
            boxes = read_boxes(out / "results" / split / RELEASE / f"{seq.name}.txt")
            np.testing.assert_allclose(boxes[0], seq.boxes[0], atol=1e-3)


def test_the_bar_line_gives_the_gap_to_csrt_and_its_paired_standard_error():
    def tracker(*aucs):
        seqs = {f"s{i}": {"success_auc": v} for i, v in enumerate(aucs)}
        return {"success_auc": sum(aucs) / len(aucs), "sequences": seqs}

    trackers = {"opencv_csrt": tracker(20.0, 30.0, 10.0), RELEASE: tracker(26.0, 30.0, 13.0)}
    assert bar_text(trackers, RELEASE) == "met (+3.0 AUC; paired per-sequence s.e. 1.7, 3 sequences)"
    trackers[RELEASE] = tracker(14.0, 30.0, 7.0)
    assert bar_text(trackers, RELEASE) == "NOT met (-3.0 AUC; paired per-sequence s.e. 1.7, 3 sequences)"
    assert bar_text({RELEASE: trackers[RELEASE]}, RELEASE) == "NOT met (no opencv_csrt result)"


def test_the_shipped_weights_photo_sequences_are_read_from_the_demo_data(tmp_path):
    """The shipped file's config trains on the photo benchmark's training split (runs/release_data/photo, which
    `make release-photo-data` writes and a fresh clone lacks); the demo's training-pair diagnostic reads the
    demo's own photo split in its place, and leaves the procedural sources and every other key alone."""
    cfg = checkpoint_config(pretrained_path(DEFAULT_TRACKER))
    assert [Path(d.root).name for d in cfg.data.datasets] == ["photo"]
    data = {"photo": tmp_path / "photo", "synthetic": tmp_path / "synthetic"}
    moved = on_demo_data(cfg, data)
    assert [d.root for d in moved.data.datasets] == [str(tmp_path / "photo")]
    assert dataclasses.replace(moved.data, datasets=cfg.data.datasets) == cfg.data and moved.model == cfg.model
    assert on_demo_data(moved, data) == moved
