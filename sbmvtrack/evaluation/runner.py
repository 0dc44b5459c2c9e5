"""The benchmark runner of `sbmvtrack test`: the online tracker over a benchmark, resumable and parallel.

Output folder (default ``results/<dataset>/<config name>``; ``sbmvtrack eval`` names the tracker
after the folder). Everything is written atomically (temp file + ``os.replace``):

- ``run_info.json``, written before any sequence runs::

      {"format": "sbmvtrack-test", "version": 1,
       "dataset": str, "root": str,
       "checkpoint": str, "checkpoint_sha256": str,
       "config": {...},              # the resolved config (sbmvtrack.foundation.config.to_dict)
       "int_boxes": bool,
       "result_names": "plain" | "pytracking",
       "rate_scale": "normalized",   # firing rates are mean(S) in 0..1 (D * rate gives SpikeTrack's 0..D)
       "neuron_levels": D, "timesteps": T,
       "layer_table": [{"name": str, "fed_by": str | null, "macs": int, "kind": str}, ...]}

  ``layer_table`` is :func:`sbmvtrack.energy.accounting.layer_table` of the model: dense MACs per frame of
  every synaptic layer and the NI-LIF neuron feeding it (``fed_by`` null: the stem, charged as MAC).
  A folder whose ``run_info.json`` names another checkpoint (by hash), config, dataset, box format or
  result-name style is refused rather than mixed.
- per sequence ``<seq>``:
  - ``<seq>_rates.json``: ``{"frames": N, "rates": {neuron: rate}, "template_updates": k}`` where
    ``rate`` is the mean over the N tracked frames (every frame but the first, which only builds
    the templates) of the neuron's normalized 0..1 firing rate, and ``k`` counts Z2 replacements;
  - ``<seq>_time.txt``: one line per frame, seconds spent in ``init`` (first line) or ``track``
    (frame decoding from disk excluded);
  - ``<seq>.txt``: one ``x,y,w,h`` line per frame (floats, or int-truncated with ``--int-boxes``);
    the first line is the initial GT box. Written last: it marks the sequence as finished.

  With ``--result-names pytracking`` all three carry pytracking's / OSTrack's sequence name
  (``uav_<seq>`` on UAV123 and UAV123@10fps, see :mod:`sbmvtrack.evaluation.results`), so their
  analysis scripts read the folder unchanged; ``result_names`` is recorded in ``run_info.json``.

A sequence counts as finished when all three of its files exist; finished sequences are skipped,
so an interrupted run resumes where it stopped, and stale temp files of a killed run are removed.

Before the first frame the device, the output folder and every selected sequence (annotation rows
against frames) are checked. Worker processes (``--workers N``) die with the command: killed with
SIGKILL, it leaves no worker running and writing (see :mod:`sbmvtrack.foundation.lifetime`).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from sbmvtrack.data.datasets.base import Sequence, SequenceDataset
from sbmvtrack.data.images import read_image_rgb
from sbmvtrack.evaluation.results import (
    RUN_INFO,
    is_finished,
    read_json,
    result_stem,
    sequence_files,
    write_boxes,
    write_json,
    write_times,
)
from sbmvtrack.foundation.config.coerce import to_dict
from sbmvtrack.foundation.config.loading import config_from_tree
from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.foundation.errors import SbmvtrackError
from sbmvtrack.foundation.fileio import remove_stale_temp_files
from sbmvtrack.foundation.identity import as_stored, file_sha256, identity_changes
from sbmvtrack.foundation.lifetime import init_pool_worker
from sbmvtrack.foundation.runtime import ThreadPolicy, cores_shared_with, init_worker, set_threads, threads_for
from sbmvtrack.tracking.api import Tracker

RUN_FORMAT = "sbmvtrack-test"
# Keys of run_info.json that must agree for a resumed run to reuse a folder.
_IDENTITY_KEYS = ("dataset", "checkpoint_sha256", "config", "int_boxes", "result_names")
# Value of an identity key in a run_info.json written before the key existed.
_IDENTITY_DEFAULTS = {"result_names": "plain"}

FrameHook = Callable[[str, int], None]


class RunnerError(SbmvtrackError, RuntimeError):
    """A benchmark run cannot start or continue; the message says why and where."""


@dataclass(frozen=True, kw_only=True)
class RunSpec:
    """Everything a worker process needs to run sequences (picklable); built by :func:`make_run_spec`."""

    checkpoint: str
    config: Config  # checked once, where it was loaded; it reaches the online tracker as this object
    dataset: str
    root: str
    out_dir: str
    int_boxes: bool = False
    device: str = "cpu"
    threads: int | None = None  # torch threads of each process that tracks (None: as the process has it)
    result_names: str = "plain"
    backend: str = "eager"  # tracking/backends.py; only eager records firing rates
    precision: str = "fp32"

    def stem(self, name: str) -> str:
        """File stem of sequence ``name``'s results under this run's name style."""
        return result_stem(self.dataset, name, self.result_names)


def make_run_spec(cfg: Config, checkpoint: str | os.PathLike, dataset: str, root: str | os.PathLike,
                  out_dir: str | os.PathLike, *, workers: int = 1, threads: int | None = None,
                  int_boxes: bool = False, device: str = "cpu", result_names: str = "plain",
                  backend: str = "eager", precision: str = "fp32") -> RunSpec:
    """The one way a benchmark run is specified (``test``, the demo, the study, the benchmarks): paths
    made absolute, and single-threaded workers unless ``threads`` says otherwise."""
    return RunSpec(checkpoint=str(Path(checkpoint).resolve()), config=cfg, dataset=dataset,
                   root=str(Path(root).resolve()), out_dir=str(Path(out_dir).resolve()), int_boxes=int_boxes,
                   device=device, threads=threads or (1 if workers > 1 else None), result_names=result_names,
                   backend=backend, precision=precision)


def track_sequence(tracker: Tracker, seq: Sequence, on_frame: FrameHook | None = None,
                   load: Callable[[str], np.ndarray] = read_image_rgb) -> tuple[np.ndarray, np.ndarray, dict]:
    """Run one sequence (``tracker`` reads RGB frames, as ``load`` gives them); returns boxes (N, 4),
    per-frame seconds (N,) and the rates record."""
    init_box = seq.boxes[0]
    if not (np.isfinite(init_box).all() and init_box[2] > 0 and init_box[3] > 0):
        raise RunnerError(f"sequence '{seq.name}': the first frame's GT box {init_box.tolist()} is not a "
                          "valid initialization")
    boxes = np.empty((len(seq), 4), dtype=np.float64)
    times = np.empty(len(seq), dtype=np.float64)
    sums: torch.Tensor | None = None  # per-neuron rate sums, kept on the device until the sequence ends
    for i, path in enumerate(seq.frames):
        frame = load(path)
        start = time.perf_counter()
        if i == 0:
            tracker.init(frame, init_box)
            boxes[0] = init_box
        else:
            boxes[i] = tracker.update(frame).box
        times[i] = time.perf_counter() - start
        if i > 0 and tracker.last_rate_vector is not None:
            frame_rates = tracker.last_rate_vector
            sums = frame_rates if sums is None else sums + frame_rates
        if on_frame is not None:
            on_frame(seq.name, i)
    tracked = len(seq) - 1
    means = [] if sums is None else (sums / tracked).tolist()
    rates = {"frames": tracked, "rates": dict(zip(tracker.rate_names, means, strict=True)),
             "template_updates": tracker.template_updates}
    return boxes, times, rates


def write_sequence(out_dir: str | Path, name: str, boxes: np.ndarray, times: np.ndarray, rates: dict,
                   int_boxes: bool) -> None:
    """Rates and times first, boxes last: the box file's presence marks a finished sequence."""
    box_path, time_path, rate_path = sequence_files(out_dir, name)
    write_json(rate_path, rates)
    write_times(time_path, times)
    write_boxes(box_path, boxes, int_boxes)


def open_tracker(spec: RunSpec, policy: ThreadPolicy | None = None) -> Tracker:
    """The tracker of ``spec``, loaded once per process: the one place where the command's process and
    every pool worker load it. ``policy``: the command's thread policy (its process only; a worker runs
    at the threads its initializer set)."""
    if spec.threads:
        set_threads(spec.threads)
    # the benchmark's frames are read as RGB (read_image_rgb); the tracker is the Python API's
    return Tracker.from_checkpoint(spec.checkpoint, spec.backend, color="rgb", device=spec.device,
                                   precision=spec.precision, config=spec.config, record_rates=True,
                                   thread_policy=policy)


def open_benchmark(spec: RunSpec) -> SequenceDataset:
    """The benchmark (its test split, see ``build_benchmark``) of ``spec``, as every process opens it."""
    from sbmvtrack.data.datasets import build_benchmark

    return build_benchmark(spec.dataset, spec.root)


def run_sequences(spec: RunSpec, names: list[str], tracker: Tracker, on_frame: FrameHook | None = None,
                  progress: Callable[[str, float], None] | None = None) -> None:
    """Run ``names`` in this process with ``tracker``, writing each sequence's files as it finishes."""
    dataset = open_benchmark(spec)
    for name in names:
        seq = dataset.get_sequence(name)
        boxes, times, rates = track_sequence(tracker, seq, on_frame)
        write_sequence(spec.out_dir, spec.stem(name), boxes, times, rates, spec.int_boxes)
        if progress is not None:
            progress(name, float(len(times) / max(times.sum(), 1e-9)))


def _worker(spec: RunSpec, names: list[str]) -> list[tuple[str, float]]:
    """A chunk of sequences in a pool worker, by the serial path: the model and the benchmark are opened
    once per chunk, so a worker keeps nothing between tasks (no process-wide cache to go stale)."""
    done: list[tuple[str, float]] = []
    run_sequences(spec, names, open_tracker(spec), progress=lambda name, rate: done.append((name, rate)))
    return done


# Chunks per worker: enough that a slow chunk does not leave the other workers idle at the end, few
# enough that the model load (well under a second) is paid a handful of times per run.
CHUNKS_PER_WORKER = 3


def chunk_sequences(names: list[str], workers: int) -> list[list[str]]:
    """``names`` dealt round-robin into at most ``CHUNKS_PER_WORKER * workers`` non-empty chunks."""
    count = max(1, min(len(names), CHUNKS_PER_WORKER * max(workers, 1)))
    return [names[i::count] for i in range(count) if names[i::count]]


class TrackingPool(ProcessPoolExecutor):
    """``workers`` processes, each with ``threads`` torch threads (default 1) and 1 OpenCV thread, that
    exit when this process does; the pool knows its worker count (to deal the sequences into chunks)."""

    def __init__(self, workers: int, threads: int | None = None) -> None:
        # spawn: a forked copy of a process that already ran torch threads can deadlock.
        # init_pool_worker (light module) arms die_with_parent before the worker imports torch: a SIGKILLed
        # command leaves no worker tracking on and writing results
        super().__init__(max_workers=workers, mp_context=get_context("spawn"), initializer=init_pool_worker,
                         initargs=(os.getpid(), init_worker, threads or 1))
        self.workers = workers


@contextmanager
def tracking_pool(workers: int, threads: int | None = 1) -> Iterator[TrackingPool | None]:
    """One worker pool that several :func:`run_benchmark` calls share (``pool=``), or None for
    ``workers`` <= 1. A spawned worker spends seconds importing torch; a pool kept for a whole sweep pays
    that once, not once per run. This process's torch threads are lowered while the pool lives."""
    if workers <= 1:
        yield None
        return
    with cores_shared_with(workers), TrackingPool(workers, threads) as pool:
        yield pool


def _run_in_pool(pool: TrackingPool, spec: RunSpec, pending: list[str],
                 progress: Callable[[str, float], None]) -> None:
    futures = [pool.submit(_worker, spec, chunk) for chunk in chunk_sequences(pending, pool.workers)]
    try:
        for fut in as_completed(futures):
            for name, rate in fut.result():
                progress(name, rate)
    except BrokenProcessPool as err:
        raise RunnerError(f"a worker process died (killed, or out of memory?) while tracking; the "
                          f"finished sequences in {spec.out_dir} are kept and a rerun resumes") from err
    except BaseException:
        for fut in futures:  # a shared pool outlives this run: stop only this run's work
            fut.cancel()
        raise


def tracks_serially(workers: int, sequences: int, pool: TrackingPool | None = None) -> bool:
    """Whether a run tracks in this process: no shared pool, and one worker or one sequence to run."""
    return pool is None and (workers <= 1 or sequences <= 1)


def run_benchmark(spec: RunSpec, names: list[str], workers: int = 1, on_frame: FrameHook | None = None,
                  show_progress: bool = True, pool: TrackingPool | None = None,
                  tracker: Tracker | None = None, policy: ThreadPolicy | None = None) -> dict[str, float]:
    """Run every unfinished sequence of ``names``; returns sequence -> FPS of those run now. With
    ``pool`` (see :func:`tracking_pool`) the sequences run in its workers and ``workers`` is not read.
    In this process it tracks with ``tracker`` (the one :func:`begin_run` opened) or opens one now."""
    remove_stale_temp_files(spec.out_dir)
    pending = [n for n in names if not is_finished(spec.out_dir, spec.stem(n))]
    fps: dict[str, float] = {}
    bar = tqdm(total=len(names), initial=len(names) - len(pending), desc=f"test {spec.dataset}", unit="seq",
               disable=not show_progress, file=sys.stderr)

    def progress(name: str, rate: float) -> None:
        fps[name] = rate
        bar.set_postfix_str(f"{name}: {rate:.1f} fps")
        bar.update(1)

    try:
        if pool is not None:
            _run_in_pool(pool, spec, pending, progress)
        elif tracks_serially(workers, len(pending)):
            run_sequences(spec, pending, tracker or open_tracker(spec, policy), on_frame, progress)
        else:
            with tracking_pool(workers, spec.threads) as own:
                _run_in_pool(own, spec, pending, progress)
    finally:
        bar.close()
    return fps


def build_run_info(spec: RunSpec, model: torch.nn.Module) -> dict:
    from sbmvtrack.energy.accounting import layer_table

    model_cfg = spec.config.model
    return {
        "format": RUN_FORMAT, "version": 1, "dataset": spec.dataset, "root": spec.root,
        "checkpoint": spec.checkpoint, "checkpoint_sha256": file_sha256(spec.checkpoint),
        "config": to_dict(spec.config), "int_boxes": spec.int_boxes, "result_names": spec.result_names,
        "rate_scale": "normalized",
        "neuron_levels": model_cfg.neuron_levels, "timesteps": model_cfg.timesteps,
        "layer_table": [row.to_dict() for row in layer_table(model)],
    }


def prepare_output(spec: RunSpec, model: torch.nn.Module) -> dict:
    """Write ``run_info.json``, or check that an existing one describes the same run."""
    path = Path(spec.out_dir) / RUN_INFO
    info = build_run_info(spec, model)
    info = as_stored(info)
    if path.is_file():
        old = read_json(path)
        if isinstance(old.get("config"), dict):  # a folder written before a config key moved still resumes
            old["config"] = to_dict(config_from_tree(old["config"], str(path), validate=False))
        changed = identity_changes(old, info, _IDENTITY_KEYS, _IDENTITY_DEFAULTS)
        if changed:
            key = changed[0].split(".")[0]
            detail = f": {', '.join(changed)}" if key != changed[0] else ""
            raise RunnerError(f"{spec.out_dir} holds results of a different run ('{key}' differs from "
                              f"{path.name}{detail}); choose another --output or remove that folder")
    else:
        write_json(path, info)
    return info


def begin_run(spec: RunSpec, policy: ThreadPolicy | None = None, serial: bool = True) -> Tracker | None:
    """Open the tracker in this process (so a checkpoint that does not fit the config fails before any
    frame) and write or check ``run_info.json`` from its network. ``serial``: the tracker is returned for
    the serial path of :func:`run_benchmark`, so this process reads the checkpoint once; otherwise (the
    sequences go to pool workers) it is dropped and this process's thread count is left as it was."""
    if serial:
        tracker = open_tracker(spec, policy)
        prepare_output(spec, tracker.network)
        return tracker
    with threads_for(torch.get_num_threads()):
        prepare_output(spec, open_tracker(spec).network)
    return None
