"""benchmarks/release_curve.py keeps rows and tracking results under each checkpoint's file name: a second
file of the same name is refused, never let overwrite the first one's results."""

from __future__ import annotations

import json
from pathlib import Path

from sbmvtrack.apps.experiments import LARGE_VAL
from sbmvtrack.models.pretrained import file_sha256


def _file(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def test_a_second_checkpoint_of_the_same_name_is_refused(tmp_path, benchmark_script):
    rc = benchmark_script("release_curve")
    out = tmp_path / "curve"
    first = _file(tmp_path / "run1" / "ckpt_e0002_s000002000.pt", "first")
    other = _file(tmp_path / "run2" / "ckpt_e0002_s000002000.pt", "second")
    _file(out / "ckpt_e0002_s000002000.large_val.identity.json", json.dumps({"checkpoint_sha256": file_sha256(first)}))
    assert rc.cache_clash([first], out) is None  # its own cached row: reused
    why = rc.cache_clash([other], out)
    assert why is not None and "another checkpoint named ckpt_e0002_s000002000.pt" in why and "--out" in why
    assert "same file name" in rc.cache_clash([first, other], tmp_path / "empty")
    assert rc.cache_clash([other], tmp_path / "empty") is None


def test_every_split_tracked_for_a_checkpoint_has_its_own_results_folder(tmp_path, benchmark_script):
    """A results folder is rebuilt when its split changes: the demo's photo_val (16 sequences) and the larger
    validation split's (64) in one folder would re-track each other's sequences on every call."""
    rc = benchmark_script("release_curve")
    ckpt = tmp_path / "ckpt_e0002_s000002000.pt"
    names = [*rc.AUC, "photo_train", *(rc.large_val_split(bench) for bench in LARGE_VAL)]
    folders = [rc.results_dir(tmp_path, ckpt, name) for name in names]
    assert len(set(folders)) == len(folders) == len(rc.AUC) + 1 + 2
    assert all(folder.parent == tmp_path / "results" / ckpt.stem for folder in folders)
