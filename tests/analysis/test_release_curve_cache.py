"""benchmarks/release_curve.py keeps rows and tracking results under each checkpoint's file name: a second
file of the same name is refused, never let overwrite the first one's results."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from sbmvtrack.models.pretrained import file_sha256

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "release_curve.py"


def _release_curve():
    spec = importlib.util.spec_from_file_location("release_curve", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _file(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def test_a_second_checkpoint_of_the_same_name_is_refused(tmp_path):
    rc = _release_curve()
    out = tmp_path / "curve"
    first = _file(tmp_path / "run1" / "ckpt_e0002_s000002000.pt", "first")
    other = _file(tmp_path / "run2" / "ckpt_e0002_s000002000.pt", "second")
    _file(out / "ckpt_e0002_s000002000.large_val.identity.json", json.dumps({"checkpoint_sha256": file_sha256(first)}))
    assert rc.cache_clash([first], out) is None  # its own cached row: reused
    why = rc.cache_clash([other], out)
    assert why is not None and "another checkpoint named ckpt_e0002_s000002000.pt" in why and "--out" in why
    assert "same file name" in rc.cache_clash([first, other], tmp_path / "empty")
    assert rc.cache_clash([other], tmp_path / "empty") is None
