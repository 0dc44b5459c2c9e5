"""Procedural training pairs drawn on the fly (no files): dead-leaves scenes and collages of photographs.

``photo_collage`` cuts its scenes from the photo benchmark's training photos; ``photo_collage_debian`` from
those and the colour photographs of Debian's wallpaper and documentation packages
(:mod:`sbmvtrack.data.photo.debian`, a maintainer's release training only).

``build_source(name)`` returns a :class:`SceneSource`; the training-pair dataset draws from it by ratio
beside the on-disk datasets (config ``data.generators``). A source's ``draw(rng)`` gives three frames and
boxes, which the ordinary training-pair processing crops and augments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sbmvtrack.foundation.config.schema import GENERATOR_NAMES

from .scenes import SceneSettings, draw_scene


@dataclass
class SceneSource:
    """A named, unlimited source of (Z1, Z2, X) frames; ``photos`` empty draws dead-leaves scenes."""

    name: str
    photos: tuple[np.ndarray, ...] = ()
    settings: SceneSettings = SceneSettings()
    is_video = True  # three distinct frames, like a video's (not one image for all views)

    def draw(self, rng: np.random.Generator) -> tuple[list[np.ndarray], list[np.ndarray]] | None:
        return draw_scene(rng, self.photos, self.settings)


def training_photos() -> tuple[np.ndarray, ...]:
    """The photo benchmark's *training* photographs only (validation and test photos are never read)."""
    from sbmvtrack.data.photo.sources import load_photo, split_photos

    return tuple(load_photo(p) for p in split_photos("train"))


def debian_training_photos() -> tuple[np.ndarray, ...]:
    """The benchmark's training photos and the Debian packages' photographs (never a validation or test one)."""
    from sbmvtrack.data.photo.debian import debian_photos

    return training_photos() + debian_photos()


def build_source(name: str) -> SceneSource:
    if name == "dead_leaves":
        return SceneSource(name)
    if name == "photo_collage":
        return SceneSource(name, training_photos())
    if name == "photo_collage_debian":
        return SceneSource(name, debian_training_photos())
    raise ValueError(f"unknown generator '{name}' (known: {', '.join(GENERATOR_NAMES)})")


__all__ = ["SceneSettings", "SceneSource", "build_source", "debian_training_photos", "draw_scene", "training_photos"]
