"""Checks every command runs before its first frame or step: the device exists, the outputs can be written.

A run that fails after an hour because ``--output`` is a file, the folder is read-only or the GPU is
missing wastes that hour; these checks make it fail in the first second, naming the option and path.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from sbmvtrack.foundation.errors import SbmvtrackError
from sbmvtrack.foundation.fileio import os_error_reason


class PreflightError(SbmvtrackError, ValueError):
    """An output path or a device named by the user is unusable; the message names the option."""


def _nearest_existing(path: Path) -> Path:
    path = path.absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _check_can_create_in(folder: Path, option: str, target: Path) -> None:
    """``folder`` (or its nearest existing ancestor) must be a folder this process can write in."""
    base = _nearest_existing(folder)
    if not base.is_dir():
        raise PreflightError(f"{option} {target}: {base} is a file, not a folder")
    try:  # the only test that is right for root, ACLs and read-only mounts alike
        fd, probe = tempfile.mkstemp(dir=base, prefix=".sbmvtrack-write-test.")
    except OSError as err:
        raise PreflightError(f"{option} {target}: cannot write in {base}: {os_error_reason(err)}") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def check_output_dir(path: str | os.PathLike, option: str) -> Path:
    """``path`` is, or can become, a folder this process writes in."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise PreflightError(f"{option} {path}: is a file; a folder is needed here")
    _check_can_create_in(path, option, path)
    return path


def check_output_file(path: str | os.PathLike, option: str) -> Path:
    """``path`` names a file (not a folder) that this process can create or replace."""
    path = Path(path)
    if path.is_dir():
        raise PreflightError(f"{option} {path}: is a folder; a file name is needed here")
    _check_can_create_in(path.parent, option, path)
    return path


def check_device(name: str, option: str = "--device") -> str:
    """``name`` ('auto', 'cpu', 'cuda', 'cuda:N', 'mps') is usable on this machine; returns it."""
    import torch

    if name == "auto":
        return name
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise PreflightError(f"{option} '{name}': not a device name (use auto, cpu, cuda or cuda:N)") from None
    if device.type == "cpu":
        return name
    if device.type == "cuda":
        if not torch.cuda.is_available():
            why = "this torch build has no CUDA" if torch.version.cuda is None else "no CUDA GPU is visible"
            raise PreflightError(f"{option} {name}: CUDA is not available ({why}); use cpu")
        count = torch.cuda.device_count()
        if device.index is not None and device.index >= count:
            raise PreflightError(f"{option} {name}: this machine has {count} CUDA device(s), cuda:0 to "
                                 f"cuda:{count - 1}")
        return name
    if device.type == "mps" and torch.backends.mps.is_available():
        return name
    raise PreflightError(f"{option} {name}: '{device.type}' devices are not available here (use cpu or cuda)")
