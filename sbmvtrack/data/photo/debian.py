"""Colour photographs that Debian's wallpaper and documentation packages install, for training only.

A maintainer's release training may depend on Debian packages (its make target says which); a user's
demo, the tests and the photo benchmark never do. Every file here is read from the installed package at
run time, never committed. Each entry names its package, its file (under the file-system root), its
author where the package names one, and the licence that the package states for it:

- ``plasma-workspace-wallpapers``: ``/usr/share/wallpapers/<Name>/metadata.json``, key ``License``;
- ``mate-backgrounds``: ``/usr/share/doc/mate-backgrounds/copyright``, per file;
- ``opencv-doc``: ``/usr/share/doc/opencv-doc/copyright``, ``Files: *`` (OpenCV's sample data).

Only photographs in colour were taken (grayscale pictures and abstract art were left out, as in
:mod:`.sources`); the choice was made by looking at every picture of the three packages. Several
views of one scene (the two aerial shots, the two Leuven streets) are one ``source``. None of these is
a validation or test photo of the photo benchmark, which come from PyPI packages (:mod:`.sources`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import cv2
import numpy as np

from .sources import PhotoSourceError, decode_photo

# The longest side a photo is read at: about that of the photo benchmark's own photos, so that the
# collages cut regions of a similar scale from either (a 2560 px wallpaper is mostly smooth at 64 px).
MAX_SIDE = 1024
ROOT = Path("/")  # where the packages are installed (tests point it at a folder of the same layout)


@dataclass(frozen=True)
class DebianPhoto:
    source: str  # one scene; the unit that splits would be disjoint in
    package: str  # the Debian package that installs the file
    path: str  # the file, relative to the file-system root
    licence: str


def _plasma(name: str, author: str, size: str = "1920x1080") -> DebianPhoto:
    return DebianPhoto(name, "plasma-workspace-wallpapers", f"usr/share/wallpapers/{name}/contents/images/{size}.jpg",
                       f"{author}; LGPL-3.0 (metadata.json)")


def _mate(name: str, author: str) -> DebianPhoto:
    return DebianPhoto(name, "mate-backgrounds", f"usr/share/backgrounds/mate/nature/{name}.jpg", f"{author}; GPL-2+")


_OPENCV = "OpenCV sample data; Apache-2.0 AND BSD-3-Clause (the package's Files: *)"


def _opencv(source: str, file: str) -> DebianPhoto:
    return DebianPhoto(source, "opencv-doc", f"usr/share/doc/opencv-doc/examples/data/{file}", _OPENCV)


DEBIAN_PHOTOS: tuple[DebianPhoto, ...] = (
    _plasma("BytheWater", "Maciej Wiklo"),
    _plasma("ColorfulCups", "Dmitri Popov", size="2560x1600"),
    _plasma("DarkestHour", "Risto Saukonpaa"),
    _plasma("EveningGlow", "Ian Hex"),
    _plasma("FallenLeaf", "Martin Klapetek"),
    _plasma("Kite", "Risto Saukonpaa"),
    _plasma("OneStandsOut", "Risto Saukonpaa"),
    _plasma("Path", "Risto Saukonpaa"),
    _plasma("summer_1am", "Risto Saukonpaa"),
    _mate("Aqua", "Charles Barbin"),
    _mate("Blinds", "Lennart Poettering, Andrea Cimitan"),
    _mate("Dune", "Marco Cogoni, Hylke Bons"),
    _mate("FreshFlower", "Jens Ansorg"),
    _mate("Garden", "Charles Barbin"),
    _mate("GreenMeadow", "Timothy Schellhase, Lapo Calamandrei"),
    _mate("LadyBird", "Charles Barbin"),
    _mate("RainDrops", "blackcombwhistler07"),
    _mate("Storm", "Sergey Nazarov"),
    _mate("TwoWings", "Charles Barbin, Hylke Bons"),
    _mate("Wood", "Jean-Francois Fortin Tam"),
    _mate("YellowFlower", "Charles Barbin"),
    _opencv("aero", "aero1.jpg"),
    _opencv("aero", "aero3.jpg"),
    _opencv("aloe", "aloeL.jpg"),
    _opencv("apple", "apple.jpg"),
    _opencv("baboon", "baboon.jpg"),
    _opencv("board", "board.jpg"),
    _opencv("building", "building.jpg"),
    _opencv("butterfly", "butterfly.jpg"),
    _opencv("chicky", "chicky_512.png"),
    _opencv("ela", "ela_original.jpg"),
    _opencv("fruits", "fruits.jpg"),
    _opencv("graffiti", "graf1.png"),
    _opencv("home", "home.jpg"),
    _opencv("stereo_books", "left.jpg"),
    _opencv("leuven", "leuvenA.jpg"),
    _opencv("leuven", "leuvenB.jpg"),
    _opencv("licenseplate", "licenseplate_motion.jpg"),
    _opencv("messi", "messi5.jpg"),
    _opencv("orange", "orange.jpg"),
    _opencv("rubberwhale", "rubberwhale1.png"),
    _opencv("smarties", "smarties.png"),
    _opencv("squirrel", "squirrel_cls.jpg"),
    _opencv("stuff", "stuff.jpg"),
)

PACKAGES = tuple(dict.fromkeys(p.package for p in DEBIAN_PHOTOS))
INSTALL_HINT = f"apt-get install {' '.join(PACKAGES)} (a maintainer's release training only)"


def debian_photo_path(photo: DebianPhoto, root: Path) -> Path:
    path = root / photo.path
    if not path.is_file():
        raise PhotoSourceError(f"{path}: not found; the photo comes from the Debian package '{photo.package}': "
                               f"{INSTALL_HINT}")
    return path


@cache
def load_debian_photo(photo: DebianPhoto, root: Path) -> np.ndarray:
    """The photo under ``root`` as an HxWx3 uint8 BGR array, its longest side at most :data:`MAX_SIDE`
    (read-only)."""
    img = decode_photo(debian_photo_path(photo, root))
    scale = MAX_SIDE / max(img.shape[:2])
    if scale < 1:  # uint8 INTER_AREA is fixed-point in OpenCV: the same bytes at every dispatch level
        img = cv2.resize(img, (round(img.shape[1] * scale), round(img.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    img.setflags(write=False)
    return img


def debian_photos(root: Path | None = None) -> tuple[np.ndarray, ...]:
    """Every photo of :data:`DEBIAN_PHOTOS` under ``root`` (default :data:`ROOT`); a missing package fails
    naming the file and the package."""
    return tuple(load_debian_photo(p, root or ROOT) for p in DEBIAN_PHOTOS)
