"""`sbmvtrack test --workers 2` on a fixture of every testable dataset, written in its reader's on-disk layout
(the builders of tests/data/test_readers.py, with real frames): the pool workers open the same split as the
serial path and give the same boxes as ``--workers 1``.

UAV20L is left out: it is the UAV123 reader with another table, and its shortest official sequence has 1717
frames (about 40 s to track twice here); uav123 and uav123_10fps run that reader's code.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from sbmvtrack.cli import main
from sbmvtrack.data.datasets import TESTABLE_NAMES, build_benchmark
from sbmvtrack.evaluation.results import read_boxes, result_stem
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.models import build_model
from sbmvtrack.models.checkpoint import save_inference_model
from tests.data.test_readers import box_rows, make_got10k, make_lasot, touch_frames, write
from tests.evaluation.test_runner import TINY, write_uav123_layout

FRAME_SIZE = (120, 160)


def _lasot(root: Path) -> None:
    make_lasot(root)
    # without the names file the official test protocol applies: airplane-1 and bird-3, two sequences, so
    # --workers 2 runs the pool (one pending sequence runs serially)
    (root / "testing_set.txt").unlink()


def _got10k(root: Path) -> None:
    make_got10k(root)
    train = root / "train"
    shutil.copytree(train / "GOT-10k_Train_000001", train / "GOT-10k_Train_000002")
    write(train / "list.txt", "GOT-10k_Train_000001\nGOT-10k_Train_000002\n")


def _uav123_family(sub: str, lengths: dict[str, int]) -> Callable[[Path], None]:
    def build(root: Path) -> None:
        for name, n in lengths.items():  # sequences that are whole videos: frames 1..n in the official table
            touch_frames(root / "data_seq" / sub / name, [f"{k:06d}.jpg" for k in range(1, n + 1)])
            write(root / "anno" / sub / f"{name}.txt", box_rows(n)[0])
    return build


def _uavdt(root: Path) -> None:
    for name in ("S0101", "S0102"):
        write(root / "anno" / f"{name}_gt.txt", box_rows(8)[0])
        touch_frames(root / "sequences" / name, [f"img{k:06d}.jpg" for k in range(1, 9)])


def _visdrone(root: Path) -> None:
    for name in ("uav0000011_00000_s", "uav0000013_00000_s"):
        write(root / "annotations" / f"{name}.txt", box_rows(8)[0])
        touch_frames(root / "sequences" / name, [f"img{k:07d}.jpg" for k in range(1, 9)])


def _uavtrack112(anno: str) -> Callable[[Path], None]:
    def build(root: Path) -> None:
        for name in ("bike1", "car 1"):  # a name with a space, as the benchmark has
            write(root / anno / f"{name}.txt", box_rows(8, "\t")[0])
            touch_frames(root / "data_seq" / name, [f"{k:05d}.jpg" for k in range(1, 9)])
    return build


BUILDERS = {
    "synthetic": lambda root: write_uav123_layout(root, {"seq_a": 6, "seq_b": 7}),
    "uav123": _uav123_family("UAV123", {"uav6": 109, "uav2": 133}),
    "uav123_10fps": _uav123_family("UAV123_10fps", {"uav6": 37, "uav2": 45}),
    "uavdt": _uavdt,
    "visdrone2018": _visdrone,
    "visdrone2019": _visdrone,
    "uavtrack112": _uavtrack112("anno"),
    "uavtrack112_l": _uavtrack112("anno_l"),
    "lasot": _lasot,
    "got10k": _got10k,
}
LEFT_OUT = {"uav20l"}


def fill_frames(root: Path, seed: int = 0) -> None:
    """Every empty frame file the layout builders touched becomes a JPEG: a bright square moving on noise."""
    rng = np.random.default_rng(seed)
    for k, path in enumerate(sorted(p for p in root.rglob("*.jpg") if p.stat().st_size == 0)):
        img = rng.integers(0, 80, (*FRAME_SIZE, 3), dtype=np.uint8)
        x, y = 10 + k % 12, 20 + 2 * (k % 12)
        img[y:y + 40, x:x + 30] = (230, 200, 40)
        cv2.imwrite(str(path), img)


def test_every_testable_dataset_has_a_fixture():
    assert set(BUILDERS) | LEFT_OUT == set(TESTABLE_NAMES)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    cfg = load_config(TINY)
    torch.manual_seed(0)
    return save_inference_model(tmp_path_factory.mktemp("ckpt") / "tiny.pt", build_model(cfg.model).eval(), cfg)


@pytest.mark.parametrize("dataset", sorted(BUILDERS))
def test_workers_give_the_serial_boxes(dataset, checkpoint, tmp_path):
    root = tmp_path / "data"
    BUILDERS[dataset](root)
    fill_frames(root)
    names = build_benchmark(dataset, root).sequence_names()
    assert len(names) >= 2  # one pending sequence would run serially, not in the pool
    runs = {}
    for workers in (1, 2):
        out = tmp_path / f"workers{workers}"
        assert main(["test", TINY, "--checkpoint", str(checkpoint), "--dataset", dataset, "--root", str(root),
                     "--output", str(out), "--threads", "1", "--device", "cpu", "--workers", str(workers)]) == 0
        runs[workers] = {n: read_boxes(out / f"{result_stem(dataset, n)}.txt") for n in names}
    for name in names:
        np.testing.assert_array_equal(runs[2][name], runs[1][name], err_msg=f"{dataset} {name}")
