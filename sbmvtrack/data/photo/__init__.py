"""The photo benchmark: tracking sequences made of real photographs, held out by source photo.

The synthetic generator's targets are saturated sprites on a desaturated ground, which a network can
find by colour alone. Here every pixel comes from a real photograph: the ground is one photo, and the
target, its distractors (other regions of the same photo, or of the split's other photos), the static
clutter and the occluders are regions of photos of the same split behind soft masks. Only matching the
template tells the target apart. Sources, licences and the split of each photo: :mod:`.sources`.

``generate_photo_benchmark(OUT, ...)`` writes the synthetic generator's layouts (GOT-10k ``train/``,
UAV123 ``val/`` and ``test/``, sequences ``photo_001``...) and manifest, read as the datasets
``synthetic_train`` (root ``OUT``) and ``synthetic`` (root ``OUT/test`` or ``OUT/val``).
"""

from __future__ import annotations

from pathlib import Path

from sbmvtrack.data.synthetic.writer import BenchmarkPlan, Generator, generate_synthetic

from .sequence import render_photo_sequence
from .sources import PHOTOS, SPLIT_SOURCES, PhotoSourceError, load_photo, split_photos

PHOTO = Generator("sbmvtrack.data.photo", render_photo_sequence, "photo")


def generate_photo_benchmark(out: Path, plan: BenchmarkPlan, workers: int | None = None) -> dict:
    """Write the photo benchmark under ``out``; return its manifest (see the synthetic writer)."""
    return generate_synthetic(out, plan, PHOTO, workers)


__all__ = ["PHOTO", "PHOTOS", "SPLIT_SOURCES", "PhotoSourceError", "generate_photo_benchmark",
           "load_photo", "render_photo_sequence", "split_photos"]
