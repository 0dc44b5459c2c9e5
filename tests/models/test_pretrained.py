"""Shipped weights (sbmvtrack/models/pretrained.py): the pinned hash, strict loading, the default tracker."""

from __future__ import annotations

import dataclasses
import shutil

import cv2
import numpy as np
import pytest
import torch

from sbmvtrack.cli import main
from sbmvtrack.models import pretrained
from sbmvtrack.models.pretrained import DEFAULT_TRACKER, SHIPPED, ShippedWeights, file_sha256, pretrained_path
from sbmvtrack.models.registry import create_model, model_config
from sbmvtrack.models.weights import WeightsError
from sbmvtrack.tracking.api import Tracker


def test_the_release_tracker_ships_and_its_file_has_the_pinned_hash():
    assert DEFAULT_TRACKER in SHIPPED
    for name, entry in SHIPPED.items():
        path = pretrained_path(name)
        assert file_sha256(path) == entry.sha256
        assert path.stat().st_size <= 10 * 2**20  # the release budget: at most 10 MB in the repository


def test_the_shipped_release_weights_load_strictly_into_the_registered_network():
    model = create_model(DEFAULT_TRACKER, pretrained=True)
    state = torch.load(pretrained_path(DEFAULT_TRACKER), map_location="cpu", weights_only=True)
    stored, registered = state["config"]["model"], dataclasses.asdict(model_config(DEFAULT_TRACKER))
    assert {key: registered[key] for key in stored} == stored  # widths, geometry, score-map stride
    for key, value in model.state_dict().items():
        assert torch.equal(value, state["model"][key]), key


@pytest.fixture
def shipped_tiny(tmp_path, monkeypatch, tiny_checkpoint):
    """The tiny checkpoint shipped as the default tracker in a temporary weights folder."""
    cfg, model, ckpt = tiny_checkpoint
    shutil.copy(ckpt, tmp_path / "tiny.pt")
    entry = ShippedWeights("tiny.pt", file_sha256(tmp_path / "tiny.pt"), "test")
    monkeypatch.setattr(pretrained, "SHIPPED", {DEFAULT_TRACKER: entry, "sbmvtrack_tiny": entry})
    monkeypatch.setattr(pretrained, "WEIGHTS_DIR", tmp_path)
    return cfg, model, tmp_path / "tiny.pt"


def test_a_changed_byte_is_refused_naming_the_file(shipped_tiny):
    _, _, path = shipped_tiny
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(WeightsError, match=r"tiny\.pt: sha256 .* is not the pinned"):
        create_model("sbmvtrack_tiny", pretrained=True)


def test_missing_or_unknown_weights_are_clear_errors(shipped_tiny):
    _, _, path = shipped_tiny
    with pytest.raises(WeightsError, match="no shipped weights for 'sbmvtrack_s'"):
        create_model("sbmvtrack_s", pretrained=True)
    path.unlink()
    with pytest.raises(WeightsError, match="missing from this installation"):
        pretrained_path("sbmvtrack_tiny")


def test_pretrained_true_loads_the_shipped_file(shipped_tiny):
    _, model, _ = shipped_tiny
    loaded = create_model("sbmvtrack_tiny", pretrained=True)
    for key, value in model.state_dict().items():
        assert torch.equal(value, loaded.state_dict()[key]), key


def _clip(folder, n=6):
    folder.mkdir()
    for i in range(n):
        img = np.full((96, 128, 3), 90, dtype=np.uint8)
        cv2.rectangle(img, (30 + 2 * i, 40), (50 + 2 * i, 60), (30, 200, 240), -1)
        cv2.imwrite(str(folder / f"{i}.png"), img)
    return folder


def test_from_pretrained_and_track_without_checkpoint_use_the_shipped_weights(shipped_tiny, tmp_path, capsys):
    _, _, path = shipped_tiny
    frames = _clip(tmp_path / "clip")
    res_default, res_explicit = tmp_path / "default.txt", tmp_path / "explicit.txt"
    assert main(["track", str(frames), "--init", "30,40,21,21", "--results", str(res_default),
                 "--threads", "1"]) == 0
    assert "weights: the shipped sbmvtrack_release" in capsys.readouterr().err
    assert main(["track", str(frames), "--init", "30,40,21,21", "--results", str(res_explicit),
                 "--checkpoint", str(path), "--threads", "1"]) == 0
    assert res_default.read_text() == res_explicit.read_text()
    tracker = Tracker.from_pretrained()
    assert tracker.config.model == model_config("sbmvtrack_tiny")


def test_track_set_changes_a_setting_of_the_stored_config(shipped_tiny, tmp_path, capsys):
    """``--set tracker.size_update_rate=0`` (keep the initial size) holds the init box's size on every frame;
    without it the shipped tiny model's boxes change size. A bad value is refused naming its key."""
    frames = _clip(tmp_path / "clip")
    fixed, free = tmp_path / "fixed.txt", tmp_path / "free.txt"
    common = ["track", str(frames), "--init", "30,40,21,21", "--threads", "1"]
    assert main([*common, "--results", str(fixed), "--set", "tracker.size_update_rate=0"]) == 0
    assert main([*common, "--results", str(free)]) == 0
    held, changed = (np.loadtxt(f, delimiter=",") for f in (fixed, free))
    inside = held[:, 0] > 0  # a box at the image's left edge is clipped to the image
    np.testing.assert_allclose(held[inside, 2:], 21.0, atol=1e-4)
    assert (held[:, 2:] <= 21.0 + 1e-4).all()
    assert not np.allclose(changed[1:, 2:], 21.0, atol=1e-2)
    capsys.readouterr()
    assert main([*common, "--results", str(tmp_path / "bad.txt"), "--set", "tracker.window_power=-1"]) == 2
    assert "tracker.window_power" in capsys.readouterr().err
