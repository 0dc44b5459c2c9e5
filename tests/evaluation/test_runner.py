"""`sbmvtrack test`: output format, resume after an interruption (in-process and a killed process),
no partial files, refusal to mix runs. A tiny benchmark in the UAV123 layout is written here."""

import json
import os
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
import torch

from sbmvtrack.cli import main
from sbmvtrack.evaluation.results import read_boxes, read_json, read_times
from sbmvtrack.evaluation.runner import is_finished, make_run_spec, run_benchmark, sequence_files, tracking_pool
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.models import build_model
from sbmvtrack.models.checkpoint import save_inference_model

SEQS = {"seq_a": 6, "seq_b": 7, "seq_c": 5}
TINY = "configs/sbmvtrack_tiny.yaml"


def write_uav123_layout(root, seqs, size=(120, 160), seed=0):
    """A moving bright square on noise, UAV123 layout: data_seq/UAV123/<seq>/%06d.jpg + anno/UAV123/<seq>.txt."""
    rng = np.random.default_rng(seed)
    anno = root / "anno" / "UAV123"
    anno.mkdir(parents=True)
    for name, n in seqs.items():
        folder = root / "data_seq" / "UAV123" / name
        folder.mkdir(parents=True)
        x, y, rows = 40.0, 30.0, []
        for i in range(n):
            img = rng.integers(0, 80, (*size, 3), dtype=np.uint8)
            img[int(y):int(y) + 16, int(x):int(x) + 20] = (230, 200, 40)
            cv2.imwrite(str(folder / f"{i + 1:06d}.jpg"), img)
            rows.append(f"{x},{y},20,16")
            x, y = x + 3, y + 2
        (anno / f"{name}.txt").write_text("\n".join(rows) + "\n")
    return root


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    torch.set_num_threads(1)
    base = tmp_path_factory.mktemp("bench")
    root = write_uav123_layout(base / "synth_test", SEQS)
    cfg = load_config(TINY)
    torch.manual_seed(0)
    ckpt = save_inference_model(base / "tiny.pt", build_model(cfg.model).eval(), cfg)
    return {"root": root, "ckpt": ckpt, "cfg": cfg, "base": base}


def _spec(bench, out_dir):
    return make_run_spec(bench["cfg"], bench["ckpt"], "synthetic", bench["root"], out_dir, threads=1)


def _test_args(bench, out_dir, *extra):
    return ["test", TINY, "--checkpoint", str(bench["ckpt"]), "--dataset", "synthetic", "--root",
            str(bench["root"]), "--output", str(out_dir), "--threads", "1", "--device", "cpu", *extra]


def _assert_complete_or_absent(out_dir):
    """Every sequence has all three files, whole, or none of them; no temp file is visible."""
    finished = []
    for name, n in SEQS.items():
        paths = sequence_files(out_dir, name)
        if paths[0].exists():
            assert all(p.exists() for p in paths), name
            assert read_boxes(paths[0]).shape == (n, 4)
            assert read_times(paths[1]).shape == (n,)
            assert read_json(paths[2])["frames"] == n - 1
            finished.append(name)
    return finished


def test_output_files_and_run_info(bench, tmp_path):
    out = tmp_path / "run"
    assert main(_test_args(bench, out)) == 0
    info = read_json(out / "run_info.json")
    assert info["dataset"] == "synthetic" and info["config"]["name"] == "sbmvtrack_tiny"
    assert info["rate_scale"] == "normalized" and len(info["checkpoint_sha256"]) == 64
    table = info["layer_table"]
    assert {"name", "fed_by", "macs", "kind"} <= set(table[0])
    assert sum(1 for row in table if row["fed_by"] is None) == 1  # only the stem sees real values
    fed_by = {row["fed_by"] for row in table} - {None}
    for name, n in SEQS.items():
        boxes = read_boxes(out / f"{name}.txt", expected_len=n)
        gt = np.loadtxt(bench["root"] / "anno" / "UAV123" / f"{name}.txt", delimiter=",")
        np.testing.assert_allclose(boxes[0], gt[0])  # first line: the initial GT box
        rates = read_json(out / f"{name}_rates.json")
        assert rates["frames"] == n - 1 and isinstance(rates["template_updates"], int)
        assert fed_by <= set(rates["rates"])  # a rate for every neuron that feeds a layer
        assert all(0.0 <= r <= 1.0 for r in rates["rates"].values())
        assert (read_times(out / f"{name}_time.txt") > 0).all()
    assert not list(out.glob(".*.tmp"))


def test_resume_after_interruption_leaves_no_partial_files(bench, tmp_path):
    clean, out = tmp_path / "clean", tmp_path / "interrupted"
    run_benchmark(_spec(bench, clean), list(SEQS), show_progress=False)

    def interrupt(seq, frame):
        if seq == "seq_b" and frame == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_benchmark(_spec(bench, out), list(SEQS), on_frame=interrupt, show_progress=False)
    assert _assert_complete_or_absent(out) == ["seq_a"]
    assert sorted(p.name for p in out.iterdir()) == ["seq_a.txt", "seq_a_rates.json", "seq_a_time.txt"]
    (out / ".seq_b.txt.x1y2.tmp").write_text("1,2")  # what a process killed mid-write leaves
    stamp = [p.stat().st_mtime_ns for p in sequence_files(out, "seq_a")]
    ran = run_benchmark(_spec(bench, out), list(SEQS), show_progress=False)
    assert sorted(ran) == ["seq_b", "seq_c"]  # seq_a was skipped ...
    assert [p.stat().st_mtime_ns for p in sequence_files(out, "seq_a")] == stamp  # ... and not rewritten
    assert not list(out.glob(".*.tmp"))
    for name in SEQS:
        np.testing.assert_array_equal(read_boxes(out / f"{name}.txt"), read_boxes(clean / f"{name}.txt"))
        assert read_json(out / f"{name}_rates.json") == read_json(clean / f"{name}_rates.json")


def test_runs_share_one_pool_of_workers(bench, tmp_path):
    """Two runs through one tracking pool: the same worker processes serve both (none started anew), the
    pool outlives each run, and the boxes equal those of a serial run."""
    serial = tmp_path / "serial"
    run_benchmark(_spec(bench, serial), list(SEQS), show_progress=False)
    with tracking_pool(2) as pool:
        ran = run_benchmark(_spec(bench, tmp_path / "first"), list(SEQS), workers=1, show_progress=False, pool=pool)
        workers = set(pool._processes)  # pid -> process of the pool's live workers
        again = run_benchmark(_spec(bench, tmp_path / "second"), list(SEQS), show_progress=False, pool=pool)
        assert workers and set(pool._processes) == workers
        assert pool.submit(os.getpid).result(timeout=60) in workers  # still open after both runs
    assert sorted(ran) == sorted(again) == sorted(SEQS)
    for name in SEQS:
        for run in ("first", "second"):
            np.testing.assert_array_equal(read_boxes(tmp_path / run / f"{name}.txt"),
                                          read_boxes(serial / f"{name}.txt"))


def test_killed_process_resumes(bench, tmp_path, capsys):
    out = tmp_path / "killed"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "sbmvtrack.cli", *_test_args(bench, out)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not (out / "seq_a.txt").exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    after_kill = _assert_complete_or_absent(out)
    assert "seq_a" in after_kill
    assert main(_test_args(bench, out)) == 0
    assert f"{len(after_kill)} already finished" in capsys.readouterr().out
    assert _assert_complete_or_absent(out) == list(SEQS)
    assert not list(out.glob(".*.tmp"))


def test_a_different_run_is_not_mixed_in(bench, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(_test_args(bench, out, "--sequences", "seq_c")) == 0
    assert is_finished(out, "seq_c") and not is_finished(out, "seq_a")
    assert main(_test_args(bench, out, "--set", "tracker.update_threshold=0.5")) == 2
    assert "'config' differs" in capsys.readouterr().err
    assert main(_test_args(bench, out, "--int-boxes")) == 2
    assert main(_test_args(bench, out, "--sequences", "nope")) == 2
    assert "no such sequence(s): nope" in capsys.readouterr().err
    assert not is_finished(out, "seq_a")


def test_int_boxes_option(bench, tmp_path):
    out = tmp_path / "ints"
    assert main(_test_args(bench, out, "--int-boxes", "--sequences", "seq_a")) == 0
    lines = (out / "seq_a.txt").read_text().splitlines()
    assert all("." not in line for line in lines) and lines[0] == "40,30,20,16"
    assert json.loads((out / "run_info.json").read_text())["int_boxes"] is True
