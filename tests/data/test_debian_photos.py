"""The Debian packages' photographs (sbmvtrack/data/photo/debian.py), read from a folder laid out as the
packages install them: every file found, downscaled, a missing package named, and the release runs that use them
(the second stage, the from-scratch run) reading only training photos and these files (never a validation or
test photo)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from sbmvtrack.data.images import ImageReader
from sbmvtrack.data.loader import build_train_dataset
from sbmvtrack.data.photo import debian, sources
from sbmvtrack.foundation.config.loading import load_config
from tests.dispatch import lower_dispatch_environ

DEBIAN_CONFIGS = ("configs/sbmvtrack_release_stage2.yaml", "configs/sbmvtrack_release_debian.yaml",
                  "configs/sbmvtrack_release.yaml", "configs/sbmvtrack_release_tune.yaml")


@pytest.fixture
def package_root(tmp_path: Path, monkeypatch) -> Path:
    """Every file of DEBIAN_PHOTOS under tmp_path, as colour noise; the first one wallpaper-sized."""
    rng = np.random.default_rng(0)
    for i, photo in enumerate(debian.DEBIAN_PHOTOS):
        path = tmp_path / photo.path
        path.parent.mkdir(parents=True, exist_ok=True)
        h, w = (1600, 2560) if i == 0 else (96, 128)
        cv2.imwrite(str(path), rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
    debian.load_debian_photo.cache_clear()
    monkeypatch.setattr(debian, "ROOT", tmp_path)
    yield tmp_path
    debian.load_debian_photo.cache_clear()


def test_every_photo_is_read_from_its_package_path_and_downscaled(package_root):
    photos = debian.debian_photos()
    assert len(photos) == len(debian.DEBIAN_PHOTOS)
    assert photos[0].shape == (640, 1024, 3)  # 2560x1600 read at MAX_SIDE
    assert all(p.shape == (96, 128, 3) and p.dtype == np.uint8 for p in photos[1:])
    assert not photos[0].flags.writeable


_DIGEST = """
import hashlib, sys
from pathlib import Path
from sbmvtrack.data.photo.debian import debian_photos
h = hashlib.sha256()
for photo in debian_photos(Path(sys.argv[1])):
    h.update(photo.tobytes())
print(h.hexdigest())
"""


def test_the_photos_are_the_same_bytes_at_a_lower_dispatch_level(package_root):
    """Decoding and the downscale (uint8 INTER_AREA) do not depend on the CPU's kernels."""
    def digest(env=None):
        return subprocess.run([sys.executable, "-c", _DIGEST, str(package_root)], capture_output=True, text=True,
                              env=env, check=True).stdout.strip()

    assert digest() == digest(lower_dispatch_environ())


def test_a_missing_package_is_named_with_its_file(package_root):
    missing = next(p for p in debian.DEBIAN_PHOTOS if p.package == "mate-backgrounds")
    (package_root / missing.path).unlink()
    with pytest.raises(sources.PhotoSourceError, match=r"Aqua\.jpg.*'mate-backgrounds'.*apt-get install"):
        debian.debian_photos()


def test_the_manifest_names_a_licence_for_every_file_and_holds_no_benchmark_photo():
    paths = [p.path for p in debian.DEBIAN_PHOTOS]
    assert len(paths) == len(set(paths))
    assert set(debian.PACKAGES) == {"plasma-workspace-wallpapers", "mate-backgrounds", "opencv-doc"}
    assert all(p.licence.strip() for p in debian.DEBIAN_PHOTOS)
    benchmark = {p.source for p in sources.PHOTOS} | {Path(p.path).stem for p in sources.PHOTOS}
    assert not {p.source for p in debian.DEBIAN_PHOTOS} & benchmark
    assert not {Path(p.path).stem for p in debian.DEBIAN_PHOTOS} & benchmark


@pytest.mark.parametrize("config", DEBIAN_CONFIGS)
def test_the_debian_runs_read_only_training_and_package_photos(config, package_root, opened_image_files):
    cfg = load_config(config)
    assert any(g.name == "photo_collage_debian" for g in cfg.data.generators)
    dataset = build_train_dataset(cfg.data, cfg.model, seed=0)
    for i in range(8):
        dataset[i]
    opened = opened_image_files
    train = {str(sources.photo_path(p)) for p in sources.split_photos("train")}
    package = {str(package_root / p.path) for p in debian.DEBIAN_PHOTOS}
    held_out = {str(sources.photo_path(p)) for split in ("val", "test") for p in sources.split_photos(split)}
    assert train <= set(opened) and package <= set(opened)  # the collage pool holds both
    assert set(opened) <= train | package
    assert not set(opened) & held_out


def test_the_photo_tune_stage_reads_only_the_training_split_of_the_photo_benchmark(package_root, opened_image_files,
                                                                                 tmp_path, monkeypatch):
    """configs/sbmvtrack_release_tune_photo.yaml adds the photo benchmark's training sequences (the demo's split,
    made by `make release-photo-data` from the training photos alone, tests/data/test_photo.py): its pairs open
    frames of that split's folder and the collages' training and package photos, never a held-out photo."""
    from sbmvtrack.apps.experiments import FULL, synthetic_data
    from sbmvtrack.data.synthetic.writer import BenchmarkPlan

    cfg = load_config("configs/sbmvtrack_release_tune_photo.yaml")
    (spec,) = cfg.data.datasets
    assert (spec.name, spec.split, spec.root) == ("synthetic_train", "train", "runs/release_data/photo")
    makefile = Path("Makefile").read_text(encoding="utf-8")
    assert f"RELEASE_PHOTO_DATA := {spec.root}\n" in makefile and "FULL.photo" in makefile
    small = dataclasses.replace(FULL.photo, plan=BenchmarkPlan(n_train=2, n_val=1, n_test=1, train_frames=6,
                                                               test_frames=6))
    synthetic_data(tmp_path / spec.root, small, workers=1)
    opened_image_files.clear()  # the generation above reads every split's photos; the pairs below must not
    sources.load_photo.cache_clear()
    frames: list[str] = []
    real_read = ImageReader.read
    monkeypatch.setattr(ImageReader, "read", lambda self, path: frames.append(path) or real_read(self, path))
    monkeypatch.chdir(tmp_path)
    dataset = build_train_dataset(cfg.data, cfg.model, seed=0)
    for i in range(24):
        dataset[i]
    assert frames, "no pair drew from the photo benchmark's training split"
    assert all(Path(f).is_relative_to(Path(spec.root) / "train") for f in frames)
    train = {str(sources.photo_path(p)) for p in sources.split_photos("train")}
    package = {str(package_root / p.path) for p in debian.DEBIAN_PHOTOS}
    assert set(opened_image_files) & train and set(opened_image_files) <= train | package
