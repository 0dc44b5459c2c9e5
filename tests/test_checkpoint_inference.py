"""Inference checkpoints: a trained network loads without its ``model.pretrained`` file, the tracker,
evaluation and profiling never import the trainer package, and a runner worker loads the model once."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.models import build_model
from sbmvtrack.models.checkpoint import load_inference_model, save_inference_model

TINY = str(Path(__file__).resolve().parents[1] / "configs" / "sbmvtrack_tiny.yaml")


def trained_like(tmp_path: Path) -> tuple[Path, object, dict]:
    """A checkpoint whose config names an ImageNet file that does not exist here (a cluster path)."""
    cfg = load_config(TINY, ["model.pretrained=/cluster/weights/espikeformer_10m.pth"])
    torch.manual_seed(0)
    model = build_model(dataclasses.replace(cfg.model, pretrained=None))
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.01)
    return save_inference_model(tmp_path / "model_final.pt", model, cfg), cfg, model.state_dict()


def test_a_trained_checkpoint_loads_without_the_pretrained_file(tmp_path):
    path, cfg, weights = trained_like(tmp_path)
    assert not Path(cfg.model.pretrained).exists()
    model, loaded_cfg = load_inference_model(path)
    assert loaded_cfg.model.pretrained == cfg.model.pretrained  # the config is reported as stored
    assert all(torch.equal(model.state_dict()[k], weights[k]) for k in weights)
    model, _ = load_inference_model(tmp_path, cfg)  # with an explicit config (sbmvtrack test) as well
    assert all(torch.equal(model.state_dict()[k], weights[k]) for k in weights)


def test_tracking_and_evaluation_do_not_import_the_trainer(tmp_path):
    path, _, _ = trained_like(tmp_path)
    code = f"""
import sys
from sbmvtrack.evaluation import runner
from sbmvtrack.tracking import video, online, speed
from sbmvtrack.apps import profile_report as profile
from sbmvtrack.models.checkpoint import load_inference_model
model, cfg = load_inference_model({str(path)!r})
spec = runner.make_run_spec(cfg, {str(path)!r}, "synthetic", ".", ".")
tracker = runner.open_tracker(spec)
loaded = sorted(m for m in sys.modules if m.startswith("sbmvtrack.training"))
print("TRAINING_MODULES", loaded)
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "TRAINING_MODULES []" in done.stdout, done.stdout


def test_a_pool_worker_loads_the_model_once_for_its_chunk_of_sequences(tmp_path, monkeypatch):
    from sbmvtrack.evaluation import runner

    path, cfg, _ = trained_like(tmp_path)
    loads = []
    plain_load = runner.open_tracker

    def counting(spec, policy=None):
        loads.append(spec.checkpoint)
        return plain_load(spec, policy)

    class OneSequenceSet:
        def get_sequence(self, name):
            from sbmvtrack.data.datasets.base import Sequence

            frames = [str(tmp_path / f"{name}_{i}.png") for i in range(3)]
            for f in frames:
                import cv2
                import numpy as np

                cv2.imwrite(f, np.full((60, 80, 3), 90, dtype=np.uint8))
            boxes = np.array([[20.0, 15.0, 12.0, 10.0]] * 3)
            return Sequence(name, frames, boxes, np.ones(3, dtype=bool))

    monkeypatch.setattr(runner, "open_tracker", counting)
    monkeypatch.setattr("sbmvtrack.data.datasets.build_dataset", lambda name, root, split=None: OneSequenceSet())
    spec = runner.make_run_spec(cfg, path, "synthetic", tmp_path, tmp_path / "out", threads=1)
    (tmp_path / "out").mkdir()
    done = runner._worker(spec, ["a", "b", "c"])
    assert [name for name, _ in done] == ["a", "b", "c"]
    assert all(runner.is_finished(tmp_path / "out", name) for name in ("a", "b", "c"))
    assert loads == [str(path)]  # three sequences, one load
    other = dataclasses.replace(spec, out_dir=str(tmp_path / "other"))
    (tmp_path / "other").mkdir()
    runner._worker(other, ["a"])  # each task opens its own run: nothing is cached between tasks
    assert len(loads) == 2


def test_sequences_are_dealt_into_chunks_that_cover_each_once():
    from sbmvtrack.evaluation.runner import CHUNKS_PER_WORKER, chunk_sequences

    names = [f"s{i:02d}" for i in range(20)]
    chunks = chunk_sequences(names, workers=2)
    assert len(chunks) == 2 * CHUNKS_PER_WORKER
    assert sorted(n for c in chunks for n in c) == names
    assert max(map(len, chunks)) - min(map(len, chunks)) <= 1
    assert chunk_sequences(names[:2], workers=4) == [["s00"], ["s01"]]
    assert chunk_sequences([], workers=2) == []


def test_averaged_weights_are_the_mean_of_the_checkpoints_and_name_their_steps(tmp_path):
    from sbmvtrack.models.checkpoint import CheckpointError, load_checkpoint, write_inference_file

    cfg = load_config(TINY)
    paths, states = [], []
    for step in (100, 200, 300):
        torch.manual_seed(step)
        model = build_model(cfg.model)
        with torch.no_grad():
            for buf in model.buffers():  # BatchNorm statistics differ as well, not only the weights
                if buf.is_floating_point():
                    buf.uniform_(0.5, 1.5)
        states.append(model.state_dict())
        paths.append(save_inference_model(tmp_path / f"ckpt_{step}.pt", model, cfg, epoch=step // 100, step=step))
    out = write_inference_file(paths, tmp_path / "mean.pt")
    blob = load_checkpoint(out)
    assert (blob["step"], blob["epoch"], blob["averaged_steps"]) == (300, 3, [100, 200, 300])
    mean, _ = load_inference_model(out)
    floats = [k for k, v in states[0].items() if v.is_floating_point()]
    assert len(floats) > 10 and any("running_var" in k for k in floats)
    for k, v in mean.state_dict().items():
        expected = (states[0][k] + states[1][k] + states[2][k]) / 3 if k in floats else states[2][k]
        torch.testing.assert_close(v, expected, rtol=0, atol=1e-6, msg=k)
    assert not torch.equal(mean.state_dict()[floats[0]], states[0][floats[0]])
    # one checkpoint is copied as it is, and names no average
    single = load_checkpoint(write_inference_file(paths[1], tmp_path / "one.pt"))
    assert "averaged_steps" not in single and all(torch.equal(single["model"][k], states[1][k]) for k in floats)
    # another network is refused, naming its file
    other_cfg = load_config(TINY, ["model.head_channels=32"])
    other = save_inference_model(tmp_path / "other.pt", build_model(other_cfg.model), other_cfg)
    with pytest.raises(CheckpointError, match=r"other\.pt: another network.*head_channels"):
        write_inference_file([paths[0], other], tmp_path / "bad.pt")
    assert not (tmp_path / "bad.pt").exists()
