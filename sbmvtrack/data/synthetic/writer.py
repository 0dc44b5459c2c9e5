"""Writing the synthetic benchmark: the GOT-10k and UAV123 layouts, the manifest, ``sbmvtrack data synth``."""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sbmvtrack.data.boxtext import format_boxes
from sbmvtrack.foundation.fileio import exclusive_lock, write_text_atomic
from sbmvtrack.foundation.lifetime import die_with_parent

from .sequence import FrameWriter, SequenceTask, render_sequence
from .truth import UAV123_ATTRIBUTES

DEFAULT_TRAIN = 40
DEFAULT_TEST = 8
TRAIN_FRAMES = 100
DEFAULT_TEST_FRAMES = 250
JPEG_QUALITY = 82
MANIFEST = "synthetic.json"
PARTIAL = ".synthetic-partial"  # present while a run writes: the folder's content is ours to replace
WRITE_LOCK = ".synthetic-write.lock"  # held while a process writes the folder (foundation.fileio.exclusive_lock)
EVAL_SPLITS = ("val", "test")  # UAV123 layout, evaluated with the test split's generator settings


@dataclass(frozen=True)
class Generator:
    """What renders a benchmark's sequences and how its UAV123-layout sequences are named."""

    module: str  # recorded in the manifest
    render: Callable[[SequenceTask, FrameWriter], dict]  # module-level, so worker processes can import it
    prefix: str  # sequence names PREFIX_001, ...


SYNTHETIC = Generator("sbmvtrack.data.synthetic", render_sequence, "synth")


def encode_jpeg(frame: np.ndarray) -> bytes:
    """The bytes of a frame's file (libjpeg-turbo: the same on every CPU)."""
    ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError("cannot encode a frame as JPEG")
    return data.tobytes()


def write_jpeg(path: str, frame: np.ndarray) -> None:
    """cv2.imwrite returns False on a full disk; this raises the OSError, naming the file."""
    try:
        data = encode_jpeg(frame)
    except ValueError as err:
        raise ValueError(f"cannot encode frame {path} as JPEG") from err
    try:
        with open(path, "wb") as f:
            f.write(data)
    except OSError as err:
        raise OSError(err.errno, err.strerror, path) from err


def test_name(index: int, prefix: str = SYNTHETIC.prefix) -> str:
    return f"{prefix}_{index + 1:03d}"


def train_name(index: int) -> str:
    return f"GOT-10k_Train_{index + 1:06d}"


def _make_task(out: Path, split: str, index: int, seed: int, frames: int, prefix: str) -> SequenceTask:
    if split in EVAL_SPLITS:
        folder = out / split / "data_seq" / "UAV123" / test_name(index, prefix)
        paths = [str(folder / f"{k + 1:06d}.jpg") for k in range(frames)]
    else:
        folder = out / "train" / train_name(index)
        paths = [str(folder / f"{k + 1:08d}.jpg") for k in range(frames)]
    folder.mkdir(parents=True, exist_ok=True)
    return SequenceTask(split, index, seed, frames, paths)


def write_test_annotations(out: Path, split: str, index: int, result: dict, prefix: str) -> None:
    anno = out / split / "anno" / "UAV123"
    name = test_name(index, prefix)
    write_text_atomic(anno / f"{name}.txt", format_boxes(result["truth"].box, int_boxes=True, absent_rows=True))
    flags = ",".join(str(int(result["attributes"][k])) for k in UAV123_ATTRIBUTES)
    write_text_atomic(anno / "att" / f"{name}.txt", flags + "\n")


def write_train_annotations(out: Path, index: int, result: dict) -> None:
    folder = out / "train" / train_name(index)
    truth = result["truth"]
    absent = ~np.isfinite(truth.box[:, 0])
    cover = np.where(absent, 0, np.clip(np.ceil(truth.unoccluded * 8), 1, 8)).astype(int)
    cut = (truth.in_frame < 0.999) & ~absent
    write_text_atomic(folder / "groundtruth.txt", format_boxes(truth.box, absent_rows=True))
    write_text_atomic(folder / "absence.label", "".join(f"{int(a)}\n" for a in absent))
    write_text_atomic(folder / "cover.label", "".join(f"{c}\n" for c in cover))
    write_text_atomic(folder / "cut_by_image.label", "".join(f"{int(c)}\n" for c in cut))
    w, h = result["size"]
    # The real files' line order: OSTrack's GOT-10k reader takes object_class from line index 5.
    write_text_atomic(folder / "meta_info.ini", (
        "[METAINFO]\nurl: synthetic\nbegin: 00:00:00\nend: 00:00:00\nanno_fps: 10Hz\n"
        "object_class: synthetic target\nmotion_class: moving\nmajor_class: synthetic\nroot_class: object\n"
        f"motion_adverb: smoothly\nresolution: ({w}, {h})\n"))


def _run_task(args: tuple[str, SequenceTask, Generator]) -> tuple[str, int, dict]:
    out, task, kind = args
    result = kind.render(task, write_jpeg)
    if task.split in EVAL_SPLITS:
        write_test_annotations(Path(out), task.split, task.index, result, kind.prefix)
    else:
        write_train_annotations(Path(out), task.index, result)
    return task.split, task.index, {"size": list(result["size"]), "frames": task.frames,
                                    "absent": int((~np.isfinite(result["truth"].box[:, 0])).sum()),
                                    "attributes": result["attributes"]}


def _prepare_out(out: Path) -> None:
    """Make ``out`` ready; only this tool's output (a finished set with its manifest, or an unfinished
    run's, marked by PARTIAL) is ever replaced."""
    existing = [p for p in (out / "train", *(out / s for s in EVAL_SPLITS)) if p.exists() and any(p.iterdir())]
    ours = (out / MANIFEST).is_file() or (out / PARTIAL).is_file()
    if existing and not ours:
        raise FileExistsError(f"{out} already holds {existing[0].name}/ and is not a synthetic set "
                              f"(no {MANIFEST}); choose an empty or new folder")
    if existing and not (out / MANIFEST).is_file():
        print(f"note: {out} holds the unfinished output of an earlier run; replacing it", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / PARTIAL, "sbmvtrack data synth is writing this folder\n")
    (out / MANIFEST).unlink(missing_ok=True)  # the set is unfinished from now on
    for p in existing:
        shutil.rmtree(p)


@dataclass(frozen=True)
class BenchmarkPlan:
    """How many sequences of how many frames each split gets, and the seed they are drawn from."""

    n_train: int = DEFAULT_TRAIN
    n_test: int = DEFAULT_TEST
    seed: int = 0
    test_frames: int = DEFAULT_TEST_FRAMES
    train_frames: int = TRAIN_FRAMES
    n_val: int = 0
    val_frames: int | None = None  # None: as long as a test sequence

    @property
    def val_length(self) -> int:
        """Frames of a validation sequence."""
        return self.val_frames or self.test_frames


def generate_synthetic(out: Path, plan: BenchmarkPlan, kind: Generator = SYNTHETIC,
                       workers: int | None = None) -> dict:
    """Write ``kind``'s benchmark under ``out`` (layout in the module docstring); return its manifest.

    ``plan.n_val`` validation sequences (``OUT/val``, UAV123 layout, ``plan.val_frames`` long) are drawn
    with the test split's settings from a random stream of their own, for choosing tracker settings.
    ``workers`` processes render sequences in parallel (default: up to 2). ``kind`` is the generator
    (this package's by default; :mod:`sbmvtrack.data.photo` writes the same layouts from real photos).
    """
    out = Path(out)
    if min(plan.n_train, plan.n_test, plan.n_val) < 0 or min(plan.test_frames, plan.train_frames, plan.val_length) < 2:
        raise ValueError("need n_train, n_val, n_test >= 0 and at least 2 frames per sequence")
    with exclusive_lock(out / WRITE_LOCK):  # a second writer of this folder waits, not deletes what this one writes
        return _write_benchmark(out, plan, kind, workers)


def _write_benchmark(out: Path, plan: BenchmarkPlan, kind: Generator, workers: int | None) -> dict:
    n_train, n_test, n_val, seed = plan.n_train, plan.n_test, plan.n_val, plan.seed
    test_frames, train_frames, val_frames = plan.test_frames, plan.train_frames, plan.val_length
    _prepare_out(out)
    tasks = [_make_task(out, "train", i, seed, train_frames, kind.prefix) for i in range(n_train)]
    tasks += [_make_task(out, "val", i, seed, val_frames, kind.prefix) for i in range(n_val)]
    tasks += [_make_task(out, "test", i, seed, test_frames, kind.prefix) for i in range(n_test)]
    workers = workers or min(2, os.cpu_count() or 1)
    start = time.perf_counter()
    jobs = [(str(out), t, kind) for t in tasks]
    if workers > 1 and len(tasks) > 1:
        with ProcessPoolExecutor(max_workers=workers, initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
            results = list(pool.map(_run_task, jobs))
    else:
        results = [_run_task(j) for j in jobs]
    if n_train:
        write_text_atomic(out / "train" / "list.txt", "".join(f"{train_name(i)}\n" for i in range(n_train)))
    manifest = {
        "generator": kind.module, "seed": seed,
        "train": {"layout": "GOT-10k", "dataset": "synthetic_train", "root": str(out), "sequences": n_train,
                  "frames": train_frames},
        "test": {"layout": "UAV123", "dataset": "synthetic", "root": str(out / "test"), "sequences": n_test,
                 "frames": test_frames},
        "val": {"layout": "UAV123", "dataset": "synthetic", "root": str(out / "val"), "sequences": n_val,
                "frames": val_frames},
        "sequences": {f"{split}/{train_name(i) if split == 'train' else test_name(i, kind.prefix)}": info
                      for split, i, info in results},
    }
    write_text_atomic(out / MANIFEST, json.dumps(manifest, indent=1) + "\n")
    (out / PARTIAL).unlink(missing_ok=True)
    manifest["seconds"] = round(time.perf_counter() - start, 2)
    return manifest
