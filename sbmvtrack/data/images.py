"""Frame decoding with integrity checks and bad-image accounting.

OpenCV decodes a truncated JPEG without an error: libjpeg prints "Premature end of JPEG file" (with
no file name) and fills the missing rows with grey. So every frame is checked before it is decoded:
a JPEG must end with its end-of-image marker (FF D9), a PNG with its IEND chunk, a BMP must be as long
as its header says (JPEG: ITU-T T.81 Annex B; PNG: ISO/IEC 15948 section 5.6; BMP: the BITMAPFILEHEADER
bfSize field). :func:`frame_problem` reads only a file's first and last bytes, cheap enough for
`sbmvtrack data verify` to run on every frame.

In training a missing or broken image is logged with its path and counted, and the caller moves on to
another sample. Once at least ``min_reads`` images were read in this process and the bad fraction
exceeds ``max_bad_rate``, :class:`BadImageRateError` stops the run with a clear message. Tracking
and evaluation read frames through :func:`read_image_rgb`, which raises :class:`ImageReadError`.
"""

from __future__ import annotations

import logging
import os

import cv2
import numpy as np

from sbmvtrack.foundation.errors import SbmvtrackError

log = logging.getLogger("sbmvtrack.data")

_TAIL = 4096  # bytes searched for the end marker: room for trailing padding some encoders add


class BadImageRateError(SbmvtrackError, RuntimeError):
    """Too many images of a dataset could not be read."""


class ImageReadError(SbmvtrackError, OSError):
    """A frame is missing, truncated or not decodable; the message names the file and the problem."""


def bytes_problem(head: bytes, tail: bytes, size: int) -> str | None:
    """What is wrong with an image file from its first bytes, its last bytes and its size, or None."""
    if size == 0:
        return "empty file"
    if head.startswith(b"\xff\xd8"):
        return None if b"\xff\xd9" in tail else "truncated JPEG (no end-of-image marker)"
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return None if b"IEND" in tail else "truncated PNG (no IEND chunk)"
    if head.startswith(b"BM") and len(head) >= 6:
        declared = int.from_bytes(head[2:6], "little")
        return None if declared <= size else f"truncated BMP ({size} of {declared} bytes)"
    return None  # another format: only decoding can tell


_MAGIC = (b"\xff\xd8", b"\x89PNG", b"BM")


def frame_problem(path: str | os.PathLike) -> str | None:
    """'missing', 'empty file', 'truncated JPEG ...' or None, from the file's ends only (no decoding)."""
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            head = f.read(8)
            f.seek(max(0, size - _TAIL))
            tail = f.read()
    except FileNotFoundError:
        return "missing"
    except IsADirectoryError:
        return "a folder, not an image"
    except OSError as err:
        return f"unreadable ({err.strerror or err})"
    if size and not head.startswith(_MAGIC):
        return "not a JPEG, PNG or BMP image (by its first bytes)"
    return bytes_problem(head, tail, size)


def decode_bgr(path: str) -> tuple[np.ndarray | None, str | None]:
    """(BGR uint8 image, None), or (None, what is wrong) for a missing, truncated or undecodable file."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        return None, "missing"
    except OSError as err:
        return None, f"unreadable ({err.strerror or err})"
    problem = bytes_problem(data[:8].tobytes(), data[-_TAIL:].tobytes(), data.size)
    if problem:
        return None, problem
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    return (image, None) if image is not None else (None, "corrupt or not an image")


class ImageReader:
    """Reads BGR uint8 frames; counts and logs the ones that cannot be decoded."""

    def __init__(self, max_bad_rate: float = 0.05, min_reads: int = 20) -> None:
        self.max_bad_rate = max_bad_rate
        self.min_reads = min_reads
        self.reads = 0
        self.bad = 0
        self.bad_paths: list[str] = []

    def read(self, path: str) -> np.ndarray | None:
        self.reads += 1
        image, why = decode_bgr(path)
        if image is not None:
            return image
        self.bad += 1
        if len(self.bad_paths) < 100:
            self.bad_paths.append(path)
        log.warning("bad image (%s): %s [%d bad of %d read]", why, path, self.bad, self.reads)
        rate = self.bad / self.reads
        if self.reads >= self.min_reads and rate > self.max_bad_rate:
            raise BadImageRateError(
                f"{self.bad} of {self.reads} images could not be read ({rate:.1%} > "
                f"data.max_bad_image_rate = {self.max_bad_rate:.1%}); last: {path} ({why}). "
                "Check the dataset with `sbmvtrack data verify NAME --root ROOT`."
            )
        return None


def read_image_rgb(path: str) -> np.ndarray:
    """One RGB uint8 frame (what normalize_image expects); :class:`ImageReadError` when it is broken."""
    image, why = decode_bgr(path)
    if image is None:
        raise ImageReadError(f"cannot read image ({why}): {path}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
