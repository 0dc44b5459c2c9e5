"""Causal frame sampling, the pair dataset's determinism, loaders and bad-image handling."""

from __future__ import annotations

import logging
import shutil

import numpy as np
import pytest
import torch

from sbmvtrack.data.images import BadImageRateError
from sbmvtrack.data.loader import LoaderSettings, build_train_dataset, build_train_loader
from sbmvtrack.data.sampler import dataset_probabilities, sample_frame_ids
from sbmvtrack.data.synthetic import generate_synthetic
from sbmvtrack.data.synthetic.writer import BenchmarkPlan
from sbmvtrack.foundation.config.schema import DataConfig, DatasetSpec, ModelConfig

GEOMETRY = ModelConfig(template_size=64, search_size=128)  # tiny crops keep the tests fast


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    generate_synthetic(out, BenchmarkPlan(n_train=3, n_test=0, seed=5, train_frames=24), workers=1)
    return out


def config(*specs: DatasetSpec, pairs: int = 16) -> DataConfig:
    return DataConfig(datasets=list(specs), pairs_per_epoch=pairs)


def test_frames_are_causal_visible_and_within_the_gap():
    rng = np.random.default_rng(0)
    found = 0
    for _ in range(300):
        n = int(rng.integers(2, 400))
        visible = rng.random(n) < rng.uniform(0.3, 1.0)
        max_gap = int(rng.integers(1, 60))
        ids = sample_frame_ids(visible, max_gap, rng)
        if ids is None:
            continue
        found += 1
        z1, z2, x = ids
        assert z1 <= z2 < x < n
        assert visible[[z1, z2, x]].all()
        if visible.all():  # templates within the gap before the base frame, search within it after
            assert z2 - z1 <= max_gap and x - z1 <= 2 * max_gap and z1 < z2
    assert found > 250


def test_dense_sequence_uses_the_whole_gap_and_distinct_templates():
    rng = np.random.default_rng(1)
    draws = np.array([sample_frame_ids(np.ones(1000, bool), 200, rng) for _ in range(3000)])
    assert (draws[:, 0] < draws[:, 1]).all() and (draws[:, 1] < draws[:, 2]).all()
    span = draws[:, 2] - draws[:, 0]
    assert span.max() <= 400 and span.max() > 350 and (draws[:, 1] - draws[:, 0]).max() <= 200


def test_edge_cases_of_frame_sampling():
    rng = np.random.default_rng(2)
    assert sample_frame_ids(np.array([True]), 200, rng, is_video=False) == (0, 0, 0)
    assert sample_frame_ids(np.array([False]), 200, rng, is_video=False) is None
    assert sample_frame_ids(np.array([True, False, False]), 200, rng) is None  # nothing after the base
    assert sample_frame_ids(np.zeros(50, bool), 200, rng) is None
    # Only frames 3 and 40 are visible: the gap grows until the search frame is reachable.
    visible = np.zeros(60, bool)
    visible[[3, 40]] = True
    assert sample_frame_ids(visible, 30, rng) == (3, 3, 40)
    np.testing.assert_allclose(dataset_probabilities([1, 1, 2]), [0.25, 0.25, 0.5])
    with pytest.raises(ValueError, match="ratios"):
        dataset_probabilities([0, 0])


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_items_depend_only_on_seed_epoch_and_index(synth_root):
    spec = DatasetSpec(name="synthetic_train", root=str(synth_root))
    a = build_train_dataset(config(spec), GEOMETRY, seed=3)
    b = build_train_dataset(config(spec), GEOMETRY, seed=3)
    assert len(a) == 16
    assert_same(a[5], b[5])
    b[2]  # another item in between changes nothing (no shared generator state)
    assert_same(a[7], b[7])
    assert not torch.equal(a[5]["x"], a[6]["x"])
    b.set_epoch(1)
    assert not torch.equal(a[5]["x"], b[5]["x"])
    c = build_train_dataset(config(spec), GEOMETRY, seed=4)
    assert not torch.equal(a[5]["x"], c[5]["x"])
    item = a[0]
    assert item["z1"].shape == (3, 64, 64) and item["x"].shape == (3, 128, 128)
    assert item["x_pad"].dtype == torch.bool and item["z2_box"].dtype == torch.float32


def test_loader_batches_do_not_depend_on_workers_or_ranks(synth_root):
    spec = DatasetSpec(name="synthetic_train", root=str(synth_root))
    ds = build_train_dataset(config(spec, pairs=8), GEOMETRY, seed=11)
    serial = list(build_train_loader(ds, LoaderSettings(batch_size=4, num_workers=0, seed=11)))
    parallel = list(build_train_loader(ds, LoaderSettings(batch_size=4, num_workers=2, seed=11)))
    assert len(serial) == len(parallel) == 2
    for a, b in zip(serial, parallel, strict=True):
        assert_same(a, b)
    assert serial[0]["x"].shape == (4, 3, 128, 128) and serial[0]["x_box"].shape == (4, 4)
    # Two ranks split the epoch; each rank's items are the very same as the single-process ones.
    ranks = [list(build_train_loader(ds, LoaderSettings(2, 0, 11, rank=r, world_size=2))) for r in range(2)]
    assert [len(r) for r in ranks] == [2, 2]
    rank1_first = ranks[1][0]
    for k in ("z1", "x_box"):
        assert torch.equal(rank1_first[k][0], ds[1][k]) and torch.equal(rank1_first[k][1], ds[3][k])


def corrupt(root, every: int) -> list[str]:
    frames = sorted(root.rglob("*.jpg"))
    bad = frames[::every]
    for path in bad:
        path.write_bytes(b"not a jpeg")
    return [str(p) for p in bad]


def test_bad_images_are_logged_and_skipped(synth_root, tmp_path, caplog):
    root = tmp_path / "copy"
    shutil.copytree(synth_root, root)
    bad = corrupt(root / "train", every=25)
    ds = build_train_dataset(config(DatasetSpec(name="synthetic_train", root=str(root)), pairs=40), GEOMETRY, seed=0)
    ds.images.max_bad_rate = 0.5
    with caplog.at_level(logging.WARNING, logger="sbmvtrack.data"):
        items = [ds[i] for i in range(40)]
    assert len(items) == 40 and ds.images.bad > 0
    assert any(p in caplog.text for p in bad)
    assert set(ds.images.bad_paths) <= set(bad)


def test_too_many_bad_images_stop_with_a_clear_error(synth_root, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(synth_root, root)
    corrupt(root / "train", every=1)
    ds = build_train_dataset(config(DatasetSpec(name="synthetic_train", root=str(root)), pairs=40), GEOMETRY, seed=0)
    with pytest.raises(BadImageRateError, match="max_bad_image_rate"):
        for i in range(40):
            ds[i]


def test_roots_from_the_paths_file_and_ratio_zero(synth_root, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(synth_root, broken)
    corrupt(broken / "train", every=1)
    paths = tmp_path / "paths.yaml"
    paths.write_text(f"synthetic_train: {synth_root}\ngot10k: {broken}\n")
    specs = [DatasetSpec(name="synthetic_train", root=None), DatasetSpec(name="got10k", root=None, ratio=0.0)]
    ds = build_train_dataset(config(*specs, pairs=30), GEOMETRY, seed=0, paths_file=str(paths))
    for i in range(30):
        ds[i]
    assert ds.images.reads > 0 and ds.images.bad == 0  # the ratio-0 dataset is never drawn


def test_persistent_workers_load_the_epoch_the_sampler_asks_for(synth_root):
    spec = DatasetSpec(name="synthetic_train", root=str(synth_root))
    ds = build_train_dataset(config(spec, pairs=8), GEOMETRY, seed=2)
    loader = build_train_loader(ds, LoaderSettings(batch_size=2, num_workers=2, seed=2, rank=1, world_size=2))
    assert loader.persistent_workers and loader.prefetch_factor == 4
    for epoch in (0, 1, 0):  # set_epoch only in this process: the epoch travels with each key
        loader.sampler.set_epoch(epoch)
        batches = list(loader)
        assert len(batches) == 2
        for b, batch in enumerate(batches):
            for j in range(2):
                assert torch.equal(batch["x"][j], ds[(epoch, 1 + 2 * (2 * b + j))]["x"])  # rank 1: 1, 3, 5, 7
    assert not torch.equal(ds[(0, 1)]["x"], ds[(1, 1)]["x"])
    loader.sampler.set_epoch(1, skip=2)  # a resumed epoch starts at its third key, same workers
    (batch,) = list(loader)
    assert torch.equal(batch["x"][0], ds[(1, 5)]["x"]) and torch.equal(batch["x"][1], ds[(1, 7)]["x"])
    loader._iterator = None  # stop the workers now


def test_epoch_sampler_checks_its_share():
    from sbmvtrack.data.loader import EpochSampler

    assert list(EpochSampler(5, rank=0, world_size=2)) == [(0, 0), (0, 2)]
    assert len(EpochSampler(12, rank=1, world_size=3, num_items=2)) == 2
    with pytest.raises(ValueError, match="3 items per rank x 2 ranks > 5 items"):
        EpochSampler(5, rank=0, world_size=2, num_items=3)


def test_negative_pairs_take_their_templates_from_another_sequence(synth_root):
    spec = DatasetSpec(name="synthetic_train", root=str(synth_root))
    plain = build_train_dataset(config(spec), GEOMETRY, seed=3)
    everyone = DataConfig(datasets=[spec], pairs_per_epoch=16, negative_prob=1.0)
    negatives = build_train_dataset(everyone, GEOMETRY, seed=3)
    assert "negative" not in plain[0]  # off: batches are what they were
    compared = 0
    for i in range(16):
        pos, neg = plain[i], negatives[i]
        assert bool(neg["negative"])
        if torch.equal(pos["x"], neg["x"]):  # the first draw was kept: same search crop, other templates
            compared += 1
            assert not torch.equal(pos["z1"], neg["z1"]) and not torch.equal(pos["z2"], neg["z2"])
    assert compared >= 4
    mixed = build_train_dataset(DataConfig(datasets=[spec], pairs_per_epoch=64, negative_prob=0.25), GEOMETRY, seed=3)
    share = np.mean([bool(mixed[i]["negative"]) for i in range(64)])
    assert 0.1 < share < 0.45
