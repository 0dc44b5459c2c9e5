"""End to end: `sbmvtrack test` (two worker processes, their result names and resume; and int boxes) +
`sbmvtrack eval` on a tiny synthetic benchmark with a tiny checkpoint, compared with an oracle tracker whose
scores are known."""

import json
import shutil

import numpy as np
import pytest
import torch

from sbmvtrack.cli import main
from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.data.synthetic import generate_synthetic
from sbmvtrack.data.synthetic.writer import BenchmarkPlan
from sbmvtrack.evaluation.results import read_boxes, read_json
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.models import build_model
from sbmvtrack.models.checkpoint import save_inference_model

TINY = "configs/sbmvtrack_tiny.yaml"


def test_test_then_eval_on_synthetic(tmp_path, capsys):
    torch.set_num_threads(1)
    generate_synthetic(tmp_path / "synth", BenchmarkPlan(n_train=0, n_test=4, seed=2, test_frames=8), workers=1)
    root = tmp_path / "synth" / "test"
    dataset = build_dataset("synthetic", root)
    # OPE needs a visible target in the first frame
    seqs = [s for s in dataset if np.isfinite(s.boxes[0]).all()]
    assert len(seqs) >= 2
    names = [s.name for s in seqs]
    cfg = load_config(TINY)
    torch.manual_seed(0)
    ckpt = save_inference_model(tmp_path / "tiny.pt", build_model(cfg.model).eval(), cfg)

    results = tmp_path / "results"
    common = ["--checkpoint", str(ckpt), "--dataset", "synthetic", "--root", str(root), "--threads", "1",
              "--device", "cpu", "--sequences", *names]
    parallel = ["test", TINY, *common, "--output", str(results / "tiny"), "--workers", "2"]
    assert main(parallel) == 0
    assert f"{len(names)} sequences tracked, 0 already finished" in capsys.readouterr().out
    # the workers wrote the plain result names, and a rerun finds every sequence finished and keeps it
    expected = sorted(f"{n}{suffix}" for n in names for suffix in (".txt", "_rates.json", "_time.txt"))
    assert sorted(p.name for p in (results / "tiny").iterdir()) == ["run_info.json", *expected]
    written = {p.name: p.stat().st_mtime_ns for p in (results / "tiny").iterdir()}
    assert main(parallel) == 0
    assert f"0 sequences tracked, {len(names)} already finished" in capsys.readouterr().out
    assert {p.name: p.stat().st_mtime_ns for p in (results / "tiny").iterdir()} == written
    assert main(["test", TINY, *common, "--output", str(results / "tiny_int"), "--int-boxes"]) == 0
    oracle = results / "oracle"
    oracle.mkdir()
    for s in seqs:  # a foreign, space-separated result file: the GT itself
        np.savetxt(oracle / f"{s.name}.txt", s.boxes, fmt="%.2f", delimiter=" ")
    for s in seqs:
        floats = read_boxes(results / "tiny" / f"{s.name}.txt", len(s))
        ints = read_boxes(results / "tiny_int" / f"{s.name}.txt", len(s))
        # the parallel float run and the serial int run made the same predictions
        assert np.all(np.abs(floats - ints) < 1.0 + 1e-3)
        assert read_json(results / "tiny" / f"{s.name}_rates.json")["frames"] == len(s) - 1
    capsys.readouterr()

    plots = tmp_path / "plots"
    dirs = [str(results / d) for d in ("tiny", "tiny_int", "oracle")]
    argv = ["eval", *dirs, "--dataset", "synthetic", "--root", str(root), "--sequences", *names]
    assert main([*argv, "--json", "--attributes"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["convention"] == "ostrack" and doc["dataset"] == "synthetic"
    assert set(doc["trackers"]) == {"tiny", "tiny_int", "oracle"}
    for entry in doc["trackers"].values():
        assert set(entry["sequences"]) == set(names)
        for key in ("success_auc", "precision", "norm_precision"):
            assert 0.0 <= entry[key] <= 100.0
        assert entry["attributes"]
    # the oracle hits every valid frame at every threshold but 1; invalid frames are misses (ostrack)
    valid = [float(np.mean(np.isfinite(s.boxes).all(1) & (s.boxes[:, 2] > 0) & (s.boxes[:, 3] > 0)))
             for s in seqs]
    oracle_doc = doc["trackers"]["oracle"]
    assert oracle_doc["success_auc"] == pytest.approx(100 * np.mean(valid) * 20 / 21, abs=1e-3)
    assert oracle_doc["precision"] == pytest.approx(100 * np.mean(valid), abs=1e-3)
    assert oracle_doc["success_auc"] >= doc["trackers"]["tiny"]["success_auc"]
    # the OPE plots (per-attribute plots: tests/analysis/test_report.py)
    assert main([*argv, "--plots", str(plots)]) == 0
    assert (plots / "success.png").read_bytes()[:4] == b"\x89PNG"
    assert (plots / "precision.png").is_file()
    capsys.readouterr()

    assert main([*argv, "--convention", "exclude-invalid", "--attributes"]) == 0
    text = capsys.readouterr().out
    assert "invalid-GT convention: exclude-invalid" in text and "oracle" in text and "per-attribute" in text

    shutil.rmtree(oracle)
    oracle.mkdir()
    (oracle / f"{names[0]}.txt").write_text("1,2,3,4\n")
    assert main([*argv]) == 2
    err = capsys.readouterr().err
    assert f"{names[0]}.txt: 1 boxes, but the sequence has" in err
