"""Worker processes that die with their parent.

A pool worker outlives a parent killed with SIGKILL (or by the OOM killer): nothing tells it to stop,
so it keeps its memory and goes on writing results. :func:`die_with_parent` arms two guards in the
worker: on Linux the kernel's parent-death signal (``prctl(PR_SET_PDEATHSIG, SIGKILL)``, prctl(2)),
and everywhere a daemon thread that polls ``os.getppid()`` and exits once the parent is gone (the
process is then re-parented, so its parent id changes).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
POLL_SECONDS = 1.0

_armed_for: int | None = None  # the parent pid this process already watches


def _set_parent_death_signal() -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch(parent: int) -> None:
    event = threading.Event()
    while not event.wait(POLL_SECONDS):
        if os.getppid() != parent:
            os._exit(1)  # no cleanup: atomic writes leave only temp files, which a resumed run removes


def die_with_parent(parent: int | None = None) -> None:
    """Make this (worker) process exit when ``parent`` (default: its current parent) exits. Idempotent."""
    global _armed_for
    parent = os.getppid() if parent is None else parent
    if _armed_for == parent:
        return
    _armed_for = parent
    _set_parent_death_signal()
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    threading.Thread(target=_watch, args=(parent,), name="die-with-parent", daemon=True).start()


def init_pool_worker(parent: int, then: Callable[..., Any] | None = None, *args: Any) -> None:
    """A ``ProcessPoolExecutor`` initializer: :func:`die_with_parent` first, then ``then(*args)``.

    Pass ``then`` rather than wrapping both in a function of a heavy module: the initializer is
    unpickled (its module imported) before it runs, and a worker whose parent dies while it imports
    torch must not wait for that import to learn of it.
    """
    die_with_parent(parent)
    if then is not None:
        then(*args)


# What the guarantee looks like from outside, read from Linux's process table (proc(5)): the checks that
# a SIGKILLed command leaves no worker running (tests, benchmarks/bad_input_sweep.py) use these.


def _proc_text(pid: int, name: str) -> str | None:
    try:
        with open(f"/proc/{pid}/{name}", "rb") as f:
            return f.read().decode("utf-8", "replace")
    except OSError:
        return None


def _stat_fields(pid: int) -> list[str]:
    """/proc/PID/stat after the command name (which may hold blanks and parentheses): state, ppid, ..."""
    stat = _proc_text(pid, "stat")
    return stat.rsplit(")", 1)[1].split() if stat else []


def spawned_workers(pid: int) -> list[int]:
    """The children of ``pid`` that multiprocessing's spawn start method made (their command line runs
    ``spawn_main``): a command's pool or loader workers."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            fields = _stat_fields(int(entry))
            if len(fields) > 1 and int(fields[1]) == pid and "spawn_main" in (_proc_text(int(entry), "cmdline") or ""):
                found.append(int(entry))
    return found


def is_running(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie (exited, not yet reaped)."""
    fields = _stat_fields(pid)
    return bool(fields) and fields[0] != "Z"
