"""Checkpoint files: atomic writes (an interrupted or killed save never replaces a good checkpoint),
latest-checkpoint discovery, RNG state round trips, and rebuilding the inference model."""

from __future__ import annotations

import random
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from sbmvtrack.foundation.config.coerce import to_dict
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.fileio import remove_stale_temp_files
from sbmvtrack.models import build_model
from sbmvtrack.models import checkpoint as ckpt
from sbmvtrack.training import resume as resume_ckpt

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


class Unpicklable:
    def __reduce__(self):
        raise RuntimeError("disk full (simulated)")


def test_failed_save_keeps_the_old_checkpoint_and_leaves_no_temp_file(tmp_path):
    path = ckpt.checkpoint_path(tmp_path, 1, 10)
    ckpt.save_atomic({"model": {"w": torch.full((1000,), 1.0)}, "format": ckpt.TRAIN_FORMAT}, path)
    with pytest.raises(RuntimeError, match="disk full"):
        ckpt.save_atomic({"model": {"w": torch.full((1000,), 2.0)}, "bad": Unpicklable()}, path)
    assert torch.equal(ckpt.load_checkpoint(path)["model"]["w"], torch.full((1000,), 1.0))
    assert [p.name for p in path.parent.iterdir()] == [path.name]


def test_truncated_temp_file_is_ignored_and_cleaned(tmp_path):
    good = ckpt.checkpoint_path(tmp_path, 1, 10)
    ckpt.save_atomic({"model": {"w": torch.arange(5000.0)}, "format": ckpt.TRAIN_FORMAT, "step": 10}, good)
    data = good.read_bytes()
    # What a save of step 20 killed half-way leaves behind: a truncated temp file.
    newer = ckpt.checkpoint_path(tmp_path, 2, 20)
    stale = newer.parent / f".{newer.name}.abc123.tmp"
    stale.write_bytes(data[: len(data) // 2])
    assert ckpt.list_checkpoints(tmp_path) == [good]
    path, state = resume_ckpt.load_latest(tmp_path)
    assert path == good and state["step"] == 10
    assert remove_stale_temp_files(tmp_path / ckpt.CHECKPOINT_DIR) == [stale]
    assert not stale.exists() and good.exists()


def test_damaged_newest_checkpoint_falls_back_to_an_older_one(tmp_path):
    old = ckpt.checkpoint_path(tmp_path, 1, 10)
    ckpt.save_atomic({"model": {}, "format": ckpt.TRAIN_FORMAT, "step": 10}, old)
    bad = ckpt.checkpoint_path(tmp_path, 2, 20)
    bad.write_bytes(old.read_bytes()[:100])  # not something the atomic writer can produce: disk damage
    with pytest.raises(ckpt.CheckpointError, match=bad.name):
        ckpt.load_checkpoint(bad)
    with pytest.warns(UserWarning, match="unreadable checkpoint"):
        path, state = resume_ckpt.load_latest(tmp_path)
    assert path == old and state["step"] == 10


def test_discovery_orders_by_step_and_prunes(tmp_path):
    for epoch, step in ((1, 5), (3, 15), (2, 10), (10, 50)):
        ckpt.save_atomic({"model": {}, "format": ckpt.TRAIN_FORMAT}, ckpt.checkpoint_path(tmp_path, epoch, step))
    (tmp_path / ckpt.CHECKPOINT_DIR / "notes.txt").write_text("x")
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == [
        "ckpt_e0001_s000000005.pt", "ckpt_e0002_s000000010.pt", "ckpt_e0003_s000000015.pt",
        "ckpt_e0010_s000000050.pt"]
    resume_ckpt.prune_checkpoints(tmp_path, keep=2)
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == ["ckpt_e0003_s000000015.pt",
                                                                  "ckpt_e0010_s000000050.pt"]
    assert ckpt.latest_checkpoint(tmp_path / "nowhere") is None


# Saves version 1 of a checkpoint, then starts saving version 2 and stops at POINT: it prints the
# point and waits to be killed, so each kill lands at one known moment of the atomic write.
WRITER = textwrap.dedent("""
    import os, signal, sys, torch
    from sbmvtrack.foundation import fileio
    from sbmvtrack.models.checkpoint import save_atomic

    path, point = sys.argv[1], sys.argv[2]

    def stop(at):
        print(at, flush=True)
        while True:
            signal.pause()

    save_atomic({"w": torch.full((250_000,), 1.0), "version": 1}, path)
    plain_write, plain_replace = fileio._RecordingFile.write, os.replace

    def write(self, data):  # the temp file holds part of version 2
        plain_write(self, data)
        self.flush()
        stop(point)

    def replace(src, dst):
        if point == "after replace":
            plain_replace(src, dst)
        stop(point)

    if point == "mid write":
        fileio._RecordingFile.write = write
    else:
        os.replace = replace
    save_atomic({"w": torch.full((250_000,), 2.0), "version": 2}, path)
""")


KILL_POINTS = {"mid write": 1, "before replace": 1, "after replace": 2}  # -> the version the file must hold


def test_sigkill_during_a_save_never_corrupts_the_checkpoint(tmp_path):
    """Real processes SIGKILLed inside ``save_atomic``: the file is the old or the new one, whole.
    The writers start together, so the suite waits for one interpreter start-up, not three."""
    runs = {}
    for point in KILL_POINTS:
        folder = tmp_path / point.replace(" ", "_")
        folder.mkdir()
        with open(folder / "stderr.txt", "w") as err:
            runs[point] = folder, subprocess.Popen([sys.executable, "-c", WRITER, str(folder / "ckpt.pt"), point],
                                                   stdout=subprocess.PIPE, stderr=err, text=True)
    try:
        for point, (folder, proc) in runs.items():
            stopped_at = proc.stdout.readline()
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            assert stopped_at == f"{point}\n", (folder / "stderr.txt").read_text()[-2000:]
            assert proc.returncode == -signal.SIGKILL
            version = KILL_POINTS[point]
            state = torch.load(folder / "ckpt.pt", weights_only=True)
            assert state["version"] == version, point
            assert torch.equal(state["w"], torch.full((250_000,), float(version))), point
            stale = list(folder.glob(".ckpt.pt.*.tmp"))
            assert len(stale) == (0 if point == "after replace" else 1), point  # the killed save's temp file
            assert remove_stale_temp_files(folder) == stale and (folder / "ckpt.pt").exists()
    finally:  # no writer outlives a failed assert
        for _, proc in runs.values():
            proc.kill()
            proc.wait()
            proc.stdout.close()


def test_rng_state_round_trips_through_a_weights_only_file(tmp_path):
    random.seed(1)
    np.random.seed(2)
    torch.manual_seed(3)
    np.random.normal()  # leaves a cached gaussian in numpy's legacy state
    ckpt.save_atomic({"model": {}, "rng": resume_ckpt.capture_rng_state()}, tmp_path / "r.pt")
    expected = (random.random(), np.random.normal(), np.random.rand(3).tolist(), torch.rand(3))
    random.seed(9)
    np.random.seed(9)
    torch.manual_seed(9)
    resume_ckpt.restore_rng_state(ckpt.load_checkpoint(tmp_path / "r.pt")["rng"])
    got = (random.random(), np.random.normal(), np.random.rand(3).tolist(), torch.rand(3))
    assert got[:3] == expected[:3] and torch.equal(got[3], expected[3])


def tiny_model_and_cfg():
    cfg = load_config(CONFIGS / "sbmvtrack_tiny.yaml")
    torch.manual_seed(0)
    model = build_model(cfg.model)
    with torch.no_grad():  # make the state differ from a fresh init, buffers included
        for p in model.parameters():
            p.add_(0.01 * torch.randn_like(p))
        for b in model.buffers():
            if b.is_floating_point():
                b.add_(0.1)
    return model, cfg


def test_load_inference_model_from_every_kind_of_checkpoint(tmp_path):
    model, cfg = tiny_model_and_cfg()
    inference = ckpt.save_inference_model(tmp_path / "run" / ckpt.FINAL_MODEL, model, cfg, epoch=3, step=30)
    train_path = ckpt.checkpoint_path(tmp_path / "other", 3, 30)
    ckpt.save_atomic({"format": ckpt.TRAIN_FORMAT, "model": model.state_dict(), "objective": {"proj.w": torch.ones(2)},
                      "config": to_dict(cfg)}, train_path)
    for source in (inference, tmp_path / "run", train_path, tmp_path / "other"):
        loaded, loaded_cfg = ckpt.load_inference_model(source)
        assert loaded_cfg == cfg and not loaded.training
        ref = model.state_dict()
        got = loaded.state_dict()
        assert got.keys() == ref.keys()
        assert all(torch.equal(got[k], ref[k]) for k in ref), source


def test_load_inference_model_rejects_a_mismatching_config(tmp_path):
    model, cfg = tiny_model_and_cfg()
    path = ckpt.save_inference_model(tmp_path / "m.pt", model, cfg)
    other = load_config(CONFIGS / "sbmvtrack_tiny.yaml", ["model.embed_dims=[16, 32, 64, 128]"])
    with pytest.raises(ckpt.CheckpointError, match=r"m\.pt: weights do not match"):
        ckpt.load_inference_model(path, other)
    (tmp_path / "empty_run").mkdir()
    with pytest.raises(ckpt.CheckpointError, match="neither model_final.pt nor"):
        ckpt.load_inference_model(tmp_path / "empty_run")
    with pytest.raises(ckpt.CheckpointError, match="checkpoint not found"):
        ckpt.load_inference_model(tmp_path / "missing.pt")
