"""Procedural training scenes (sbmvtrack/data/procedural): determinism, the same bytes at a lower CPU
dispatch level, tight boxes, and the release data never reading a validation or test photo."""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from sbmvtrack.data.loader import build_train_dataset
from sbmvtrack.data.photo import sources
from sbmvtrack.data.procedural import build_source
from sbmvtrack.data.procedural.sprites import Sprite, place
from sbmvtrack.foundation.config.loading import load_config
from tests.dispatch import lower_dispatch_environ

RELEASE_CONFIG = "configs/sbmvtrack_release_first.yaml"

# sha256 over the frames and boxes of scenes 0..5 of each source (see _scene_digest). The release model's
# training draws its pairs from these generators: a change here changes the data of a resumed release
# training, so change the pin only together with a new release training.
PINNED = {
    "dead_leaves": "12b21ab160c8984ca71be7a0bdba485b7d3415dc6f4fee0bf4ee274d94103e1e",
    "photo_collage": "4bc68f95cbf70bf6a145738fedf84a3e25c9602459736d61f983db5362b55773",
}

_DIGEST_SCRIPT = """
import hashlib, json, sys
import numpy as np
from sbmvtrack.data.procedural import build_source
out = {}
for name in sys.argv[1:]:
    src, h = build_source(name), hashlib.sha256()
    for seed in range(6):
        scene = src.draw(np.random.default_rng(seed))
        if scene is not None:
            for f, b in zip(*scene):
                h.update(np.ascontiguousarray(f).tobytes()); h.update(np.asarray(b, dtype=np.float64).tobytes())
    out[name] = h.hexdigest()
print(json.dumps(out))
"""


def _digests(env: dict | None = None) -> dict[str, str]:
    run = subprocess.run([sys.executable, "-c", _DIGEST_SCRIPT, *PINNED], capture_output=True, text=True,
                         env=env, check=True)
    return json.loads(run.stdout.strip().splitlines()[-1])


def test_scenes_are_the_same_bytes_at_a_lower_dispatch_level_and_match_the_pin():
    native = _digests()
    assert native == _digests(lower_dispatch_environ())
    assert native == PINNED


@pytest.mark.parametrize("name", list(PINNED))
def test_a_scene_is_a_function_of_its_generator(name):
    src = build_source(name)
    a = src.draw(np.random.default_rng(7))
    b = src.draw(np.random.default_rng(7))
    c = src.draw(np.random.default_rng(8))
    assert a is not None and b is not None and c is not None
    for fa, fb in zip(a[0], b[0], strict=True):
        assert np.array_equal(fa, fb)
    assert not np.array_equal(a[0][2], c[0][2])
    for frame, box in zip(*a, strict=True):
        assert frame.dtype == np.uint8 and frame.shape[2] == 3
        x, y, w, h = box
        assert 0 <= x and 0 <= y and x + w <= frame.shape[1] and y + h <= frame.shape[0] and w >= 4 and h >= 4


@pytest.mark.parametrize("angle, expect_wh", [(0.0, (40, 20)), (math.pi / 2, (20, 40))])
def test_a_placed_sprite_reports_the_tight_box_of_its_mask(angle, expect_wh):
    frame = np.zeros((100, 120, 3), dtype=np.uint8)
    sprite = Sprite(np.full((30, 60, 3), 200, dtype=np.uint8), np.ones((30, 60)))
    box = place(frame, sprite, (60.0, 50.0), (40.0, 20.0), angle)
    assert box is not None
    assert np.allclose(box[2:], expect_wh, atol=1.5)
    assert np.allclose(box[:2] + box[2:] / 2, (60.0, 50.0), atol=1.0)
    inside = frame[int(box[1]) + 1:int(box[1] + box[3]) - 1, int(box[0]) + 1:int(box[0] + box[2]) - 1]
    assert inside.min() >= 190 and frame[:, :5].max() == 0  # painted inside the box, untouched far away


def test_the_release_data_reads_only_training_photos(opened_image_files):
    """Every photo file the release training's data opens is a training photo (never validation or test)."""
    cfg = load_config(RELEASE_CONFIG)
    dataset = build_train_dataset(cfg.data, cfg.model, seed=0)
    for i in range(24):
        dataset[i]
    opened = opened_image_files
    train = {str(sources.photo_path(p)) for p in sources.split_photos("train")}
    held_out = {str(sources.photo_path(p)) for split in ("val", "test") for p in sources.split_photos(split)}
    assert opened and set(opened) <= train
    assert not set(opened) & held_out
    assert any(g.name == "photo_collage" for g in cfg.data.generators)


def test_scene_digests_differ_between_sources():
    digests = {}
    for name in PINNED:
        h = hashlib.sha256()
        scene = build_source(name).draw(np.random.default_rng(0))
        assert scene is not None
        h.update(scene[0][0].tobytes())
        digests[name] = h.hexdigest()
    assert len(set(digests.values())) == len(digests)
