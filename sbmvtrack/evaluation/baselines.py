"""Reference trackers that need no training, run over a benchmark like the spiking tracker.

- ``static_baseline``: every frame gets the initial box (a floor any tracker must clear).
- ``opencv_<name>``: OpenCV's classic trackers (CSRT, KCF, MIL; from ``opencv-contrib``), the trackers a
  user would reach for on a CPU. Each is initialised on frame 0 with the ground-truth box, as OPE does.
  When ``update`` reports a failure the previous box is kept, so every frame has a box.

Results are written in the runner's format (``<seq>.txt`` boxes, ``<seq>_time.txt`` per-frame seconds),
so ``sbmvtrack eval`` scores them with the same code and convention. OpenCV runs on one thread here
(``runtime.single_thread_opencv``), which is how its FPS is reported.

Each (tracker, sequence) runs in a fresh process: MIL keeps state between trackers of one process that
``cv2.setRNGSeed`` does not reset (a second identical run in the same process moved its boxes by up to
46 px), so only a fresh process makes every tracker's boxes a function of the sequence alone.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from sbmvtrack.data.datasets.base import Sequence
from sbmvtrack.evaluation.results import write_boxes, write_times
from sbmvtrack.foundation.runtime import single_thread_opencv

STATIC = "static_baseline"


def _factories() -> dict[str, Callable[[], object]]:
    # cv2.TrackerKCF / TrackerCSRT live in the contrib build; MIL is in the main module.
    return {"csrt": cv2.TrackerCSRT.create, "kcf": cv2.TrackerKCF.create, "mil": cv2.TrackerMIL.create}


OPENCV_TRACKERS = ("csrt", "kcf", "mil")


def opencv_name(tracker: str) -> str:
    return f"opencv_{tracker}"


def _int_rect(box: np.ndarray) -> tuple[int, int, int, int]:
    x, y, w, h = (float(v) for v in box)
    return int(round(x)), int(round(y)), max(1, int(round(w))), max(1, int(round(h)))


def track_opencv(tracker: str, frames: Iterable[str], init_box: np.ndarray) -> tuple[np.ndarray, list[float]]:
    """Boxes (n, 4) and per-frame seconds of one OpenCV tracker over a sequence's frame files."""
    factory = _factories().get(tracker)
    if factory is None:
        raise ValueError(f"unknown OpenCV tracker {tracker!r}; choose from {', '.join(OPENCV_TRACKERS)}")
    boxes: list[np.ndarray] = []
    times: list[float] = []
    cv2.setRNGSeed(0)  # MIL samples patches with OpenCV's RNG: the same boxes in any process, any order
    model = factory()
    for k, path in enumerate(frames):
        image = cv2.imread(path, cv2.IMREAD_COLOR)
        if image is None:
            raise OSError(f"cannot read image: {path}")
        start = time.perf_counter()
        if k == 0:
            model.init(image, _int_rect(init_box))
            box = np.asarray(init_box, dtype=np.float64)
        else:
            ok, rect = model.update(image)
            box = np.asarray(rect, dtype=np.float64) if ok else boxes[-1]
        times.append(time.perf_counter() - start)
        boxes.append(box)
    return np.stack(boxes), times


def _run_one(job: tuple[str, str, list[str], np.ndarray, str]) -> None:
    tracker, name, frames, init_box, out = job
    single_thread_opencv()
    boxes, times = track_opencv(tracker, frames, init_box)
    write_boxes(Path(out) / f"{name}.txt", boxes)
    write_times(Path(out) / f"{name}_time.txt", times)


def run_opencv(tracker: str, sequences: list[Sequence], out_dir: Path, workers: int = 1) -> float:
    """Track every sequence with one OpenCV tracker into ``out_dir``; returns its FPS (1 thread).

    Finished sequences (both files present) are not rerun, so an interrupted run resumes.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = [(tracker, s.name, list(s.frames), s.boxes[0], str(out_dir)) for s in sequences
            if not ((out_dir / f"{s.name}.txt").is_file() and (out_dir / f"{s.name}_time.txt").is_file())]
    if jobs:
        with ProcessPoolExecutor(max_workers=max(1, min(workers, len(jobs))), max_tasks_per_child=1,
                                 mp_context=multiprocessing.get_context("spawn")) as pool:
            list(pool.map(_run_one, jobs))
    return results_fps(out_dir, sequences)


def results_fps(out_dir: Path, sequences: list[Sequence]) -> float:
    """Frames per second over all tracked frames (the init frame excluded) from ``<seq>_time.txt``."""
    from sbmvtrack.evaluation.results import read_times

    seconds = frames = 0.0
    for s in sequences:
        t = read_times(out_dir / f"{s.name}_time.txt")
        seconds += float(t[1:].sum())
        frames += len(t) - 1
    return frames / seconds if seconds > 0 else float("nan")


def write_static_baseline(sequences: list[Sequence], out_dir: Path) -> None:
    """The 'box stays where it started' tracker: every frame gets the initial box."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for seq in sequences:
        write_boxes(out_dir / f"{seq.name}.txt", np.repeat(seq.boxes[:1], len(seq), axis=0))
