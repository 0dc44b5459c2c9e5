"""Thread and wait policy of every command: how many CPU threads torch and OpenCV use, and how idle
OpenMP threads wait. Applied once at the CLI entry (:func:`apply_policy`), before torch is imported.

Why. OpenMP's idle threads spin before they sleep (``OMP_WAIT_POLICY``: OpenMP API 5.0 section 6.7,
4.8 in 4.5, the version torch's libgomp reports; the GCC libgomp manual's ``GOMP_SPINCOUNT``; Intel /
LLVM OpenMP's ``KMP_BLOCKTIME``).
On a CPU shared with another busy process a spinning thread holds a core that the thread it waits for
needs, and every parallel region stalls for whole scheduler slices; the tiny tracker ran 25x slower
beside one 2-thread torch job on 2 cores. A passive policy makes waiting threads sleep at once.

The policy, each part only where the user has not set it (their environment always wins):

- wait: ``OMP_WAIT_POLICY=PASSIVE``, plus the spin setting of the OpenMP runtime torch ships
  (``GOMP_SPINCOUNT=0`` for libgomp, ``KMP_BLOCKTIME=0`` for libiomp5 / libomp). A user's
  ``OMP_WAIT_POLICY`` (ACTIVE or PASSIVE) leaves every wait variable alone. The variables are put in
  ``os.environ`` so that worker processes inherit them; in this process they take effect only when
  torch was not imported yet (the OpenMP runtime reads them once, when it loads).
- threads: intra-op threads = the cores in this process's affinity mask (``os.sched_getaffinity``),
  divided by ``LOCAL_WORLD_SIZE`` under torchrun, capped by ``--threads``; OpenCV the same. When
  neither ``--threads`` nor a user variable fixes the count, a tracking backend measures 1 thread
  against that many when it is built and keeps the faster (:func:`threads_left_to_measure`,
  :func:`choose_threads`; sbmvtrack.tracking.backends): a batch-1 forward of a small network often
  runs faster on 1 thread than on 2, and beside another busy process far faster. A user's
  ``OMP_NUM_THREADS`` / ``MKL_NUM_THREADS`` is kept (torch reads it itself), except torchrun's own
  default ``OMP_NUM_THREADS=1`` (torchrun sets it for its workers when the launcher's environment has
  none; a rank cannot tell it from a user's 1, so under torchrun pass ``--threads 1`` to force one).
- workers: DataLoader and ``test --workers`` processes run 1 torch and 1 OpenCV thread each
  (:func:`init_worker`), and the main process gives up a torch thread per worker
  (:func:`share_cores_with_workers`) so that workers plus main never exceed the cores; a process
  about to fork loader workers drops to 1 OpenCV thread itself (:func:`single_thread_opencv`).
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import sys
from collections.abc import Iterator, Mapping, MutableMapping
from dataclasses import dataclass, field, replace
from pathlib import Path

WAIT_POLICY = "OMP_WAIT_POLICY"
# The spin setting of each OpenMP runtime, by the library file name torch ships it under.
RUNTIME_SPIN_VAR = {"libgomp": "GOMP_SPINCOUNT", "libiomp5": "KMP_BLOCKTIME", "libomp": "KMP_BLOCKTIME"}
USER_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")
TORCHRUN_DEFAULT_THREADS = "1"


def available_cores() -> int:
    """CPUs this process may run on (its affinity mask; ``os.cpu_count()`` where there is none)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no sched_getaffinity on macOS / Windows
        return max(1, os.cpu_count() or 1)


def openmp_runtime() -> str:
    """The OpenMP runtime torch links ('libgomp', 'libiomp5', 'libomp' or 'unknown'), found from the
    libraries in torch's package folder without importing torch (importing it would load the runtime)."""
    spec = importlib.util.find_spec("torch")
    if spec is None or spec.origin is None:
        return "unknown"
    lib = Path(spec.origin).parent / "lib"
    names = [p.name for p in lib.iterdir()] if lib.is_dir() else []
    for runtime in ("libgomp", "libiomp5", "libomp"):
        # libgomp.so.1, libgomp-<hash>.so.1 (a renamed wheel copy), libiomp5md.dll, libomp.dylib
        if any(n.startswith((runtime + ".", runtime + "-", runtime + "md.")) for n in names):
            return runtime
    return "unknown"


def wait_settings(environ: Mapping[str, str], runtime: str) -> dict[str, str]:
    """The wait variables to add to ``environ``: none when the user chose a wait policy, and never one
    the user has set."""
    if WAIT_POLICY in environ:
        return {}
    wanted = {WAIT_POLICY: "PASSIVE"}
    if runtime in RUNTIME_SPIN_VAR:
        wanted[RUNTIME_SPIN_VAR[runtime]] = "0"
    return {k: v for k, v in wanted.items() if k not in environ}


def set_wait_policy(environ: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """Add the passive wait variables to ``environ`` (default ``os.environ``); returns those added."""
    environ = os.environ if environ is None else environ
    added = wait_settings(environ, openmp_runtime())
    environ.update(added)
    return added


def local_world_size(environ: Mapping[str, str]) -> int:
    """Processes of this job on this machine (torchrun's ``LOCAL_WORLD_SIZE``; 1 outside torchrun)."""
    try:
        return max(1, int(environ.get("LOCAL_WORLD_SIZE", "1")))
    except ValueError:
        return 1


def user_thread_var(environ: Mapping[str, str]) -> str | None:
    """The user's thread-count variable, if any (torchrun's default ``OMP_NUM_THREADS=1`` is not one)."""
    under_torchrun = local_world_size(environ) > 1
    for name in USER_THREAD_VARS:
        if name in environ and not (under_torchrun and name == "OMP_NUM_THREADS"
                                    and environ[name].strip() == TORCHRUN_DEFAULT_THREADS):
            return name
    return None


def intra_op_threads(cap: int | None, environ: Mapping[str, str], cores: int) -> tuple[int | None, str]:
    """(threads, why): the intra-op threads of the main process, or None to keep the user's variable."""
    share = max(1, cores // local_world_size(environ))
    where = "affinity mask" if share == cores else f"affinity mask / LOCAL_WORLD_SIZE {local_world_size(environ)}"
    if cap is not None and cap > 0:
        return min(cap, share), f"--threads {cap}" + (f", capped by the {where}" if cap > share else "")
    name = user_thread_var(environ)
    if name is not None:
        return None, f"{name}={environ[name]} (user)"
    return share, where


def clamp_threads(threads: int | None) -> int:
    """The clamp rule, written once: at least 1 thread, at most the cores this process may use."""
    return max(1, min(int(threads or 1), available_cores()))


def _write_threads(torch_threads: int, opencv_threads: int | None = None) -> int:
    """The one writer of this process's thread counts (tests/test_threads.py: no other module calls
    ``torch.set_num_threads`` or ``cv2.setNumThreads``). Returns torch's count in force."""
    import torch

    if torch.get_num_threads() != torch_threads:
        torch.set_num_threads(torch_threads)
    if opencv_threads is not None:
        _write_opencv_threads(opencv_threads)
    return torch.get_num_threads()


def _write_opencv_threads(threads: int) -> None:
    """OpenCV's half of :func:`_write_threads`, for processes that run OpenCV only (no torch import)."""
    import cv2

    if cv2.getNumThreads() != threads:
        cv2.setNumThreads(threads)


def set_threads(threads: int) -> int:
    """Intra-op threads of torch and OpenCV in this process, clamped to the cores; returns the count."""
    return _write_threads(clamp_threads(threads), clamp_threads(threads))


@contextlib.contextmanager
def threads_for(threads: int) -> Iterator[int]:
    """Run the body with ``threads`` torch threads (clamped); the count before is restored, also on an error."""
    import torch

    before = torch.get_num_threads()
    try:
        yield _write_threads(clamp_threads(threads))
    finally:
        _write_threads(before)


@dataclass(frozen=True)
class ThreadPolicy:
    """The policy in force in this process (as printed in ``profile``'s hardware stamp)."""

    cores: int
    threads: int
    threads_from: str
    openmp: str
    wait: dict[str, str]  # the wait variables in the environment, user's or ours
    wait_from: str  # "sbmvtrack" (set at the CLI entry), "user", or "none"
    wait_applies: str  # where the wait variables act: "this process and its workers" or "workers only"
    threads_measured: bool = False  # no --threads / user variable: a tracking backend measures the count
    # The count a backend measured for this policy (``threads``, ``from``, ``ms_per_frame``), once it has:
    # a later backend of the process runs at it instead of measuring again (see :meth:`after`).
    measured: dict | None = field(default=None, compare=False)

    def open_to_measure(self, torch_threads: int) -> bool:
        """Whether a backend built now measures the count: the policy leaves it open, nothing measured it
        yet, and no caller set its own count since (a runner's ``--threads``, a worker)."""
        return self.threads_measured and self.measured is None and self.threads > 1 and torch_threads == self.threads

    def after(self, choice: dict) -> ThreadPolicy:
        """This policy once a backend measured ``choice`` and set it: what later backends are given."""
        return replace(self, threads=choice["threads"], measured=dict(choice))

    def describe(self) -> str:
        wait = ", ".join(f"{k}={v}" for k, v in self.wait.items()) or "runtime default"
        measured = "; a tracking backend measures 1 thread against these" if self.threads_measured else ""
        return (f"{self.threads} torch threads, {self.cores} cores ({self.threads_from}{measured}); {self.openmp} "
                f"wait: {wait} (set by {self.wait_from}; acts in {self.wait_applies})")

    def to_dict(self) -> dict:
        return {"cores": self.cores, "threads": self.threads, "threads_from": self.threads_from,
                "openmp": self.openmp, "wait": dict(self.wait), "wait_from": self.wait_from,
                "wait_applies": self.wait_applies, "threads_measured": self.threads_measured}


def choose_threads(ms_per_frame: Mapping[int, float]) -> int:
    """The thread count with the lowest measured ms per frame; a tie goes to fewer threads (they leave
    the other cores to other work)."""
    if not ms_per_frame:
        raise ValueError("choose_threads: no timings")
    return min(ms_per_frame, key=lambda n: (ms_per_frame[n], n))


def _wait_in_env(environ: Mapping[str, str], runtime: str) -> dict[str, str]:
    names = [WAIT_POLICY, *sorted(set(RUNTIME_SPIN_VAR.values()))]
    return {n: environ[n] for n in names if n in environ and (n == WAIT_POLICY or n == RUNTIME_SPIN_VAR.get(runtime))}


def apply_policy(threads: int | None = None, environ: MutableMapping[str, str] | None = None) -> ThreadPolicy:
    """Set the wait policy (before importing torch), then the intra-op threads; returns the policy.

    ``threads`` is the ``--threads`` cap (None: none). Call it before any other torch import so that
    the wait policy reaches this process's OpenMP runtime, and not in a library: it sets process-wide
    state (environment variables, torch's thread count).
    """
    environ = os.environ if environ is None else environ
    torch_loaded = "torch" in sys.modules
    added = set_wait_policy(environ)
    cores = available_cores()
    count, why = intra_op_threads(threads, environ, cores)
    import torch  # after the wait variables: the OpenMP runtime reads them when torch loads it

    if count is not None:
        set_threads(count)
    runtime = openmp_runtime()
    wait = _wait_in_env(environ, runtime)
    wait_from = "sbmvtrack" if added else ("user" if wait else "none")
    applies = "worker processes only (torch was loaded before the CLI entry)" if torch_loaded and added else \
        "this process and its workers"
    measured = count is not None and (threads is None or threads <= 0) and count > 1
    return ThreadPolicy(cores, torch.get_num_threads(), why, runtime, wait, wait_from, applies, measured)


def current_policy(environ: Mapping[str, str] | None = None) -> ThreadPolicy:
    """The policy as this process runs now (for a caller that did not go through the CLI entry)."""
    import torch

    environ = os.environ if environ is None else environ
    runtime = openmp_runtime()
    wait = _wait_in_env(environ, runtime)
    return ThreadPolicy(available_cores(), torch.get_num_threads(), "as set in this process", runtime, wait,
                        "environment" if wait else "none", "this process and its workers")


def init_worker(threads: int | None = 1) -> None:
    """First call in a worker process: ``threads`` torch threads (default 1; never more than the cores)
    and 1 OpenCV thread. The workers together use the cores; more threads each only oversubscribe them.

    OpenCV is only reconfigured when it is not at 1 thread already: a *forked* child that reconfigures
    an inherited OpenCV thread pool can block forever in it (the pool's threads do not exist in the
    child), so a parent that forks workers sets its own OpenCV to 1 thread first
    (:func:`single_thread_opencv`) and they inherit that; a spawned worker starts fresh and sets it here.
    """
    _write_threads(clamp_threads(threads), 1)


def single_thread_opencv() -> None:
    """One OpenCV thread in this process, before it forks workers that inherit it (see :func:`init_worker`)."""
    _write_opencv_threads(1)


def thread_counts() -> tuple[int, int]:
    """(torch intra-op threads, OpenCV threads) of the calling process."""
    import cv2
    import torch

    return torch.get_num_threads(), cv2.getNumThreads()


def cap_threads(limit: int) -> int:
    """Lower torch's intra-op threads to ``limit`` (at least 1) if above it; never raises them.
    Returns the threads in force."""
    import torch

    return _write_threads(min(torch.get_num_threads(), max(1, limit)))


def share_cores_with_workers(workers: int) -> int:
    """Lower the main process's torch threads so that ``workers`` single-threaded workers plus the main
    process fit the cores (never below 1, never raised). Returns the main process's threads."""
    if workers <= 0:
        import torch

        return torch.get_num_threads()
    return cap_threads(available_cores() - workers)


@contextlib.contextmanager
def cores_shared_with(workers: int) -> Iterator[int]:
    """:func:`share_cores_with_workers` while the block runs (its workers live), then the threads before."""
    import torch

    before = torch.get_num_threads()
    try:
        yield share_cores_with_workers(workers)
    finally:
        _write_threads(before)


def resolve_auto_device(name: str) -> str:
    """A device name with 'auto' made concrete: 'cuda' when a CUDA device is visible, else 'cpu'.

    Every other name is returned as given (checking it is preflight.check_device's job).
    """
    if name != "auto":
        return name
    import torch  # only now: the thread policy is set before torch loads

    return "cuda" if torch.cuda.is_available() else "cpu"
