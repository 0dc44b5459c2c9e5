"""The real photographs the photo benchmark is made of, their licences and their split.

The photos are read at run time from the installed packages that ship them (the ``photos`` extra:
scikit-image and scikit-learn; matplotlib is a core dependency); none is committed here. Every split
draws its backgrounds, targets, distractors, clutter and occluders from its own photos only, so a test
photo never appears in training or validation, not even as background. Photos of one scene (the two
views of the Middlebury motorcycle) are one source and stay in one split.

Only colour photographs are used: a grayscale texture under a colour target would be a colour shortcut.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import cv2
import numpy as np

from sbmvtrack.foundation.errors import SbmvtrackError


@dataclass(frozen=True)
class Photo:
    source: str  # one scene; the unit that splits are disjoint in
    package: str  # the installed distribution's import name
    path: str  # file inside the package
    licence: str


PHOTOS: tuple[Photo, ...] = (
    Photo("astronaut", "skimage", "data/astronaut.png", "NASA; public domain"),
    Photo("motorcycle", "skimage", "data/motorcycle_left.png",
          "Middlebury 2014 stereo benchmark (Scharstein et al.); research use, no licence file in the package"),
    Photo("motorcycle", "skimage", "data/motorcycle_right.png",
          "Middlebury 2014 stereo benchmark (Scharstein et al.); research use, no licence file in the package"),
    Photo("rocket", "skimage", "data/rocket.jpg", "SpaceX; released into the public domain (CC0)"),
    Photo("flower", "sklearn", "datasets/images/flower.jpg", "Flickr user vultilion; CC BY 2.0"),
    Photo("hubble_deep_field", "skimage", "data/hubble_deep_field.jpg", "NASA; public domain"),
    Photo("immunohistochemistry", "skimage", "data/ihc.png", "no known copyright restrictions (scikit-image)"),
    Photo("retina", "skimage", "data/retina.jpg", "Mikael Haggstrom; CC0 1.0"),
    Photo("chelsea", "skimage", "data/chelsea.png", "Stefan van der Walt; CC0"),
    Photo("grace_hopper", "matplotlib", "mpl-data/sample_data/grace_hopper.jpg", "US Navy; public domain"),
    Photo("coffee", "skimage", "data/coffee.png", "Rachel Michetti; CC0"),
    Photo("china", "sklearn", "datasets/images/china.jpg", "Flickr user danielbuechele; CC BY 2.0"),
)

SPLIT_SOURCES: dict[str, tuple[str, ...]] = {
    "train": ("astronaut", "motorcycle", "rocket", "flower", "hubble_deep_field", "immunohistochemistry", "retina"),
    "val": ("chelsea", "grace_hopper"),
    "test": ("coffee", "china"),
}

INSTALL_HINT = "pip install -e '.[photos]' (make installs it)"


class PhotoSourceError(SbmvtrackError, RuntimeError):
    """A photo the benchmark needs is not installed."""


def split_photos(split: str) -> tuple[Photo, ...]:
    return tuple(p for p in PHOTOS if p.source in SPLIT_SOURCES[split])


def photo_path(photo: Photo) -> Path:
    """Where the installed package keeps ``photo`` (found without importing the package)."""
    spec = importlib.util.find_spec(photo.package)
    if spec is None or not spec.submodule_search_locations:
        raise PhotoSourceError(f"the photo benchmark needs the package '{photo.package}' for {photo.path}: "
                               f"{INSTALL_HINT}")
    path = Path(next(iter(spec.submodule_search_locations))) / photo.path
    if not path.is_file():
        raise PhotoSourceError(f"{path}: not found in the installed '{photo.package}' ({INSTALL_HINT})")
    return path


def decode_photo(path: Path) -> np.ndarray:
    """The image file ``path`` as an HxWx3 uint8 BGR array; an undecodable file fails naming it."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise PhotoSourceError(f"{path}: cannot be decoded as an image")
    return img


@cache
def load_photo(photo: Photo) -> np.ndarray:
    """The photo as an HxWx3 uint8 BGR array (read-only; callers copy what they change)."""
    img = decode_photo(photo_path(photo))
    img.setflags(write=False)
    return img
