"""The weights this project trains itself and ships in the package, each pinned by its sha256.

``create_model("sbmvtrack_release", pretrained=True)`` and ``Tracker.from_pretrained()`` read a file
from ``sbmvtrack/weights/`` through :func:`pretrained_path`, which refuses a file whose hash is not the
pinned one (a corrupted checkout, a Git LFS pointer, or weights swapped without updating the pin). The
files are inference checkpoints (``model`` and the ``config`` they were trained with, see
sbmvtrack/models/checkpoint.py); how each was trained is in docs/model_card.md.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from .weights import WeightsError

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"
DEFAULT_TRACKER = "sbmvtrack_release"  # what `sbmvtrack track` and Tracker.from_pretrained() use by default


@dataclass(frozen=True)
class ShippedWeights:
    file: str  # under WEIGHTS_DIR
    sha256: str
    trained: str  # one line: how far its training got (the model card has the rest)


SHIPPED: dict[str, ShippedWeights] = {
    "sbmvtrack_release": ShippedWeights(
        "sbmvtrack_release.pt", "8e391529916c7e88d6edafecefd03194dbdf1b31073c40d26a3dc3291c2067da",
        "step 14000 of configs/sbmvtrack_release.yaml fine-tuned for 2000 steps with the photo benchmark's "
        "training sequences as a third source (configs/sbmvtrack_release_tune_photo.yaml, seed 42; AMD EPYC "
        "under the AVX2 kernels, 1 thread), chosen on a fresh validation draw (THIRD_VAL)"),
}


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def pretrained_path(name: str, shipped: dict[str, ShippedWeights] | None = None,
                    weights_dir: Path | None = None) -> Path:
    """The shipped weights file of ``name``, after checking its sha256 against the pin."""
    table = SHIPPED if shipped is None else shipped
    if name not in table:
        known = ", ".join(sorted(table)) or "none"
        raise WeightsError(f"no shipped weights for '{name}' (shipped: {known}); pass a checkpoint path instead")
    entry = table[name]
    path = (weights_dir or WEIGHTS_DIR) / entry.file
    if not path.is_file():
        raise WeightsError(f"{path}: the shipped weights of '{name}' are missing from this installation")
    found = file_sha256(path)
    if found != entry.sha256:
        raise WeightsError(f"{path}: sha256 {found} is not the pinned {entry.sha256} of '{name}' "
                           "(a corrupted or replaced file; reinstall, or pass your own checkpoint)")
    return path

