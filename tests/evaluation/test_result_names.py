"""Result file names: `eval` reads both ours (bike1.txt) and pytracking's / OSTrack's (uav_bike1.txt);
`test --result-names pytracking` writes theirs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from sbmvtrack.analysis.energy_analysis import add_accuracy, analyze_run
from sbmvtrack.cli import main
from sbmvtrack.evaluation.results import (
    ResultFileError,
    find_box_file,
    read_boxes,
    read_json,
    result_stem,
    write_boxes,
)
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.models import build_model
from sbmvtrack.models.checkpoint import save_inference_model

TINY = "configs/sbmvtrack_tiny.yaml"
SEQS = {"bike2": 553, "bike3": 433}  # UAV123 table lengths


def make_uav123(root: Path) -> dict[str, np.ndarray]:
    """Two UAV123 sequences (eval never decodes frames: empty files are enough)."""
    rng = np.random.default_rng(0)
    gts = {}
    for name, n in SEQS.items():
        folder = root / "data_seq" / "UAV123" / name
        folder.mkdir(parents=True)
        for k in range(1, n + 1):
            (folder / f"{k:06d}.jpg").write_bytes(b"")
        gt = np.column_stack([50 + np.cumsum(rng.normal(0, 2, n)), 40 + np.cumsum(rng.normal(0, 2, n)),
                              np.full(n, 24.0), np.full(n, 18.0)])
        gt[n // 2] = np.nan  # target absent
        anno = root / "anno" / "UAV123" / f"{name}.txt"
        anno.parent.mkdir(parents=True, exist_ok=True)
        anno.write_text("".join("NaN,NaN,NaN,NaN\n" if np.isnan(b).any() else ",".join(map(str, b)) + "\n"
                                for b in gt))
        gts[name] = gt
    return gts


def write_tracker(folder: Path, gts: dict[str, np.ndarray], style: str, seed: int = 1) -> None:
    rng = np.random.default_rng(seed)
    for name, gt in gts.items():
        pred = np.nan_to_num(gt, nan=10.0) + rng.normal(0, 6, gt.shape) * [1, 1, 0.3, 0.3]
        write_boxes(folder / f"{result_stem('uav123', name, style)}.txt", pred)


def eval_json(capsys, *dirs: Path, root: Path) -> tuple[int, dict | str]:
    rc = main(["eval", *map(str, dirs), "--dataset", "uav123", "--root", str(root), "--json", "--attributes"])
    out = capsys.readouterr()
    return rc, (json.loads(out.out) if rc == 0 else out.err)


def test_result_stems_follow_pytracking_per_benchmark():
    assert result_stem("uav123", "bike1", "pytracking") == "uav_bike1"
    assert result_stem("uav123_10fps", "bike1", "pytracking") == "uav_bike1"
    for dataset in ("uav20l", "uavdt", "visdrone2018", "uavtrack112", "lasot", "got10k", "synthetic"):
        assert result_stem(dataset, "s1", "pytracking") == "s1"
    assert result_stem("uav123", "bike1") == "bike1"
    with pytest.raises(ValueError, match="unknown result-name style 'ostrack'"):
        result_stem("uav123", "bike1", "ostrack")


def test_eval_gives_the_same_numbers_on_pytracking_names(tmp_path, capsys):
    gts = make_uav123(tmp_path / "uav")
    plain, prefixed = tmp_path / "plain" / "trk", tmp_path / "pytracking" / "trk"
    write_tracker(plain, gts, "plain")
    write_tracker(prefixed, gts, "pytracking")
    assert sorted(p.name for p in prefixed.iterdir()) == ["uav_bike2.txt", "uav_bike3.txt"]
    rc, doc = eval_json(capsys, plain, prefixed, root=tmp_path / "uav")
    assert rc == 0 and doc["sequences"] == 2
    a, b = doc["trackers"]["plain/trk"], doc["trackers"]["pytracking/trk"]
    a.pop("results_dir"), b.pop("results_dir")
    assert a == b  # every summary, per-sequence and per-attribute value
    assert 0 < a["success_auc"] < 100 and set(a["sequences"]) == set(SEQS)


def test_both_names_for_one_sequence_is_an_error(tmp_path, capsys):
    gts = make_uav123(tmp_path / "uav")
    folder = tmp_path / "trk"
    write_tracker(folder, gts, "plain")
    shutil.copy(folder / "bike3.txt", folder / "uav_bike3.txt")
    rc, err = eval_json(capsys, folder, root=tmp_path / "uav")
    assert rc == 2 and "both bike3.txt and uav_bike3.txt exist for sequence 'bike3'" in err
    (folder / "bike3.txt").unlink()
    (folder / "uav_bike3.txt").unlink()
    with pytest.raises(ResultFileError, match=r"missing result file bike3.txt or uav_bike3.txt"):
        find_box_file(folder, "uav123", "bike3")


def write_frames_and_gt(root: Path, name: str, n: int) -> None:
    """UAV123@10fps toolkit layout (data_seq/<seq>/ + anno/<seq>.txt): a moving square on noise."""
    rng = np.random.default_rng(3)
    folder = root / "data_seq" / name
    folder.mkdir(parents=True)
    x, y, rows = 30.0, 24.0, []
    for k in range(n):
        img = rng.integers(0, 80, (96, 128, 3), dtype=np.uint8)
        img[int(y):int(y) + 14, int(x):int(x) + 18] = (230, 200, 40)
        cv2.imwrite(str(folder / f"{k + 1:06d}.jpg"), img)
        rows.append(f"{x},{y},18,14")
        x, y = x + 1.5, y + 1.0
    (root / "anno").mkdir(exist_ok=True)
    (root / "anno" / f"{name}.txt").write_text("\n".join(rows) + "\n")


def test_test_writes_pytracking_names_and_eval_and_energy_read_them(tmp_path, capsys):
    torch.set_num_threads(1)
    root = tmp_path / "uav10"
    write_frames_and_gt(root, "uav6", 37)  # the shortest UAV123@10fps sequence: frames 1-37
    cfg = load_config(TINY)
    torch.manual_seed(0)
    ckpt = save_inference_model(tmp_path / "tiny.pt", build_model(cfg.model).eval(), cfg)
    out = tmp_path / "results" / "tiny"
    argv = ["test", TINY, "--checkpoint", str(ckpt), "--dataset", "uav123_10fps", "--root", str(root),
            "--output", str(out), "--threads", "1", "--device", "cpu", "--sequences", "uav6"]
    assert main([*argv, "--result-names", "pytracking"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["run_info.json", "uav_uav6.txt", "uav_uav6_rates.json",
                                                     "uav_uav6_time.txt"]
    assert read_json(out / "run_info.json")["result_names"] == "pytracking"
    capsys.readouterr()
    assert main([*argv, "--result-names", "pytracking"]) == 0  # resume: recognised as finished
    assert "0 sequences tracked, 1 already finished" in capsys.readouterr().out
    assert main(argv) == 2  # plain names into the same folder: refused, not mixed
    assert "'result_names' differs" in capsys.readouterr().err

    assert main(["eval", str(out), "--dataset", "uav123_10fps", "--root", str(root), "--json",
                 "--sequences", "uav6"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["trackers"]["tiny"]["sequences"]["uav6"]["frames"] == 37
    run = analyze_run(out)
    add_accuracy(run, "uav123_10fps", str(root))
    assert run.success_auc == pytest.approx(doc["trackers"]["tiny"]["success_auc"] / 100, abs=1e-4)


def test_parallel_workers_write_the_asked_for_names_and_resume_finds_them(tmp_path, capsys):
    # pytracking names: a worker that ignored the asked-for style would write the plain ones and fail here
    # (plain names from two workers and their resume: test_test_then_eval.py, which pays for the same pool)
    style = "pytracking"
    root = tmp_path / "uav10"
    lengths = {"uav6": 37, "uav2": 45}  # the two shortest UAV123@10fps sequences
    for name, n in lengths.items():
        write_frames_and_gt(root, name, n)
    cfg = load_config(TINY)
    torch.manual_seed(0)
    ckpt = save_inference_model(tmp_path / "tiny.pt", build_model(cfg.model).eval(), cfg)
    out = tmp_path / "results" / "tiny"
    argv = ["test", TINY, "--checkpoint", str(ckpt), "--dataset", "uav123_10fps", "--root", str(root),
            "--output", str(out), "--threads", "1", "--device", "cpu", "--sequences", "uav6", "uav2",
            "--workers", "2", "--result-names", style]
    assert main(argv) == 0
    assert "2 sequences tracked, 0 already finished" in capsys.readouterr().out
    stems = sorted(result_stem("uav123_10fps", n, style) for n in lengths)
    assert stems == (["uav2", "uav6"] if style == "plain" else ["uav_uav2", "uav_uav6"])
    expected = sorted(f"{s}{suffix}" for s in stems for suffix in (".txt", "_rates.json", "_time.txt"))
    assert sorted(p.name for p in out.iterdir()) == ["run_info.json", *expected]
    for name, n in lengths.items():
        assert len(read_boxes(out / f"{result_stem('uav123_10fps', name, style)}.txt")) == n
    written = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    assert main(argv) == 0  # resume: both found finished under the asked-for names, and kept
    assert "0 sequences tracked, 2 already finished" in capsys.readouterr().out
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == written
