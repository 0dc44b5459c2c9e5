"""Atomic file writes: a temp file in the target folder, fsync, then ``os.replace``.

Every result, config, plot and checkpoint goes through :func:`atomic_open`, so a reader (or a resumed
run) sees either the old file or the complete new one, never a half-written file. A write that fails
(a full disk, a read-only folder) raises ``OSError`` carrying the target's path, also when the writer
is a library that hides the OS error behind its own (``torch.save`` reports a full disk as
``RuntimeError: ... unexpected pos``).
"""

from __future__ import annotations

import errno
import fcntl
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

TEMP_SUFFIX = ".tmp"  # atomic_open's temp files are ".<target name>.<random>.tmp" beside the target


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def default_file_mode() -> int:
    """The mode ``open()`` gives a new file here (0666 less the umask); ``mkstemp`` gives 0600."""
    return 0o666 & ~_umask()


def _fsync_dir(folder: Path) -> None:
    # Makes the rename itself durable; not every platform can open a directory.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class _RecordingFile:
    """A file proxy that remembers the OSError of a failed write, for writers that swallow it."""

    def __init__(self, file: IO, path: Path) -> None:
        self._file = file
        self.path = path  # the target the temp file will replace
        self.os_error: OSError | None = None

    def write(self, data: Any) -> int:
        try:
            return self._file.write(data)
        except OSError as err:
            self.os_error = err
            raise

    def __getattr__(self, name: str) -> Any:  # everything else is the file's own
        return getattr(self._file, name)


def _naming(err: OSError, path: Path, tmp: str | None) -> OSError:
    """``err`` naming the target ``path``: a failed write or fsync names no file, and the temp file's
    name means nothing to a user."""
    if err.errno is None or (err.filename is not None and err.filename != tmp):
        return err
    return OSError(err.errno, err.strerror, str(path))


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w") -> Iterator[IO]:
    """Open a temp file beside ``path`` ('w' text or 'wb' binary); it replaces ``path`` on success."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = None
    recorder = None
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TEMP_SUFFIX)
        os.chmod(tmp, default_file_mode())  # mkstemp makes 0600 files; outputs get the usual mode
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if mode == "w" else {})) as f:
            recorder = _RecordingFile(f, path)
            yield recorder
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
        cause = err if isinstance(err, OSError) else recorder.os_error if recorder is not None else None
        if cause is None:  # not an I/O failure
            raise
        named = _naming(cause, path, tmp)
        if named is err:
            raise
        raise named from err
    _fsync_dir(path.parent)


def remove_stale_temp_files(folder: str | os.PathLike) -> list[Path]:
    """Delete the temp files that a process killed in the middle of :func:`atomic_open` left in
    ``folder`` (never a finished file: those carry no leading dot and no temp suffix); returns them."""
    folder = Path(folder)
    stale = sorted(p for p in folder.glob(f".*{TEMP_SUFFIX}") if p.is_file()) if folder.is_dir() else []
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    with atomic_open(path, "w") as f:
        f.write(text)


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    with atomic_open(path, "wb") as f:
        f.write(data)


# What a user should read for the OS errors a run meets most (the errno name stays for searching).
_REASONS = {
    errno.ENOSPC: "the disk is full",
    errno.EDQUOT: "the disk quota is exceeded",
    errno.EROFS: "the file system is read-only",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EISDIR: "is a folder, not a file",
    errno.ENOTDIR: "a part of the path is a file, not a folder",
    errno.ENOENT: "no such file or folder",
    errno.EEXIST: "already exists",
    errno.ENAMETOOLONG: "the file name is too long",
    errno.EMFILE: "too many open files",
    errno.EIO: "input/output error (a failing disk or network file system)",
}


@contextmanager
def exclusive_lock(lock_file: str | os.PathLike) -> Iterator[None]:
    """Hold an exclusive advisory lock on ``lock_file`` (created if missing) for the block: another process
    asking for the same lock waits until this one leaves. The lock dies with its process, so a killed
    writer never leaves it held. Not reentrant: a process must not take the same lock twice."""
    lock_file = Path(lock_file)
    lock_file.parent.mkdir(parents=True, exist_ok=True)
    with open(lock_file, "a+b") as handle:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)


def os_error_reason(err: OSError) -> str:
    """What went wrong, in words, with the errno name: 'the disk is full (no space left on device) (ENOSPC)'."""
    reason = _REASONS.get(err.errno) or err.strerror or str(err)
    if err.errno is not None and err.errno in errno.errorcode:
        reason = f"{reason} ({errno.errorcode[err.errno]})"
    return reason


def describe_os_error(err: OSError) -> str:
    """'PATH: reason (ENAME)' for an OSError; the path is left out when the error names none."""
    if err.errno is None:  # OSError("message") of our own: the message says it all
        return str(err)
    names = [str(n) for n in (err.filename, err.filename2) if n is not None]
    return f"{' -> '.join(names)}: {os_error_reason(err)}" if names else os_error_reason(err)
