"""Operations of the generators whose results do not depend on the CPU's instruction set.

OpenCV's float kernels (warps, float resizes and blurs, HSV to BGR, filter2D), Intel IPP inside OpenCV, and
numpy's transcendental functions on arrays (sin, exp, power, arctan2, on AVX-512 from SVML) each take
another code path on an AVX-512 host than on an AVX2 one, and round differently in the last bit: the
generated benchmarks then differed in pixels from one x86 machine to the next. What replaces them here is
built from operations that every implementation computes alike:

- numpy's elementwise ``+ - * /``, ``sqrt``, ``floor`` and comparisons (each correctly rounded IEEE, in
  any SIMD width), evaluated in a fixed order written out below, never a library reduction over pixels;
- integer arithmetic (exact in any order);
- Python's ``math`` on scalars (glibc's libm, which picks the same variant on every AVX2 or AVX-512 host).

Kept from OpenCV, because they were measured stable under every dispatch level and with IPP off: uint8
resize (linear, area, nearest), float32 area resize, uint8 Gaussian blur, BGR to HSV or grey, JPEG
encoding, drawing, erosion and table lookup. ``tests/data/test_dispatch.py`` generates both benchmarks under
a lower dispatch level (``tests/dispatch.py``) and compares every byte.
"""

from __future__ import annotations

import math
from functools import cache

import cv2
import numpy as np


def exp(values: np.ndarray) -> np.ndarray:
    """Elementwise e**x through ``math.exp`` (numpy's array exp is SIMD-dispatched)."""
    return np.array([math.exp(v) for v in np.asarray(values, np.float64).ravel().tolist()]).reshape(np.shape(values))


def unit_variance(x: np.ndarray) -> np.ndarray:
    """``(x - mean) / (std + 1e-9)`` with exactly rounded sums (``math.fsum``), for a 1-D float64 signal."""
    n = len(x)
    mean = math.fsum(x.tolist()) / n
    d = x - mean
    return d / (math.sqrt(math.fsum((d * d).tolist()) / n) + 1e-9)


def correlate_valid(signal: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """``np.convolve(signal, kernel[::-1], 'valid')`` as a tap-by-tap sum in a fixed order (np.convolve
    goes through the BLAS core, whose kernel and summation order depend on the CPU)."""
    n = len(signal) - len(kernel) + 1
    out = np.zeros(n)
    for k, weight in enumerate(kernel.tolist()):
        out += weight * signal[k : k + n]
    return out


def gaussian_kernel(sigma: float) -> np.ndarray:
    """OpenCV's float Gaussian kernel size (radius round(4 sigma)), normalised by an exact sum."""
    radius = max(1, round(4 * sigma))
    taps = [math.exp(-0.5 * (i / sigma) * (i / sigma)) for i in range(-radius, radius + 1)]
    total = math.fsum(taps)
    return np.array([t / total for t in taps])


def _reflect101(index: np.ndarray, size: int) -> np.ndarray:
    index = np.abs(index)
    return np.where(index >= size, 2 * (size - 1) - index, index)


def gaussian_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """A 2-D float image blurred by a separable Gaussian (border: reflect-101, OpenCV's default)."""
    kernel = gaussian_kernel(sigma)
    radius = len(kernel) // 2
    if min(img.shape[:2]) <= radius:  # one reflection must reach every tap
        raise ValueError(f"a {img.shape[:2]} image is too small for a Gaussian of radius {radius}")
    out = np.asarray(img, np.float64)
    for axis in (0, 1):
        size = out.shape[axis]
        padded = np.take(out, _reflect101(np.arange(-radius, size + radius), size), axis=axis)
        acc = np.zeros_like(out)
        for k, weight in enumerate(kernel.tolist()):
            acc += weight * (padded[k : k + size] if axis == 0 else padded[:, k : k + size])
        out = acc
    return out


def _cubic_taps(dst: int, src: int) -> tuple[np.ndarray, np.ndarray]:
    """Source indices (4, dst) and Keys (A = -0.75) weights (4, dst) of OpenCV's INTER_CUBIC resize along one
    axis: pixel centres aligned, borders replicated."""
    a = -0.75
    pos = (np.arange(dst) + 0.5) * (src / dst) - 0.5
    left = np.floor(pos)
    x = pos - left
    y = 1.0 - x
    w0 = ((a * (x + 1) - 5 * a) * (x + 1) + 8 * a) * (x + 1) - 4 * a
    w1 = ((a + 2) * x - (a + 3)) * x * x + 1
    w2 = ((a + 2) * y - (a + 3)) * y * y + 1
    w3 = 1.0 - w0 - w1 - w2
    index = np.clip(left.astype(np.int64) + np.arange(-1, 3)[:, None], 0, src - 1)
    return index, np.stack([w0, w1, w2, w3])


def resize_cubic(src: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """A 2-D float image resized to ``size`` (w, h) by OpenCV's bicubic interpolation (float32 out)."""
    w, h = size
    xi, xw = _cubic_taps(w, src.shape[1])
    yi, yw = _cubic_taps(h, src.shape[0])
    src = np.asarray(src, np.float64)
    rows = src[:, xi[0]] * xw[0] + src[:, xi[1]] * xw[1] + src[:, xi[2]] * xw[2] + src[:, xi[3]] * xw[3]
    rows = rows.astype(np.float32)  # the large pass in float32: each product and sum still rounds alike
    yw = yw.astype(np.float32)[:, :, None]
    out = rows[yi[0]]
    out *= yw[0]
    for k in (1, 2, 3):  # accumulated in place, in the order of the sum above
        tap = rows[yi[k]]
        tap *= yw[k]
        out += tap
    return out


def _reflect(index: np.ndarray, size: int) -> np.ndarray:
    """OpenCV's BORDER_REFLECT (the edge pixel repeated: ...cba|abc...cba|abc...), one bounce, then clamped."""
    index = index ^ (index >> 63)  # -i - 1 for a negative i (two's complement), i otherwise
    return np.maximum(np.minimum(index, 2 * size - 1 - index), 0)


def sample_affine(src: np.ndarray, m: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """A ``size`` (w, h) uint8 image whose pixel (x, y) is ``src`` (H x W x C uint8) bilinearly sampled at
    ``m @ (x, y, 1)`` (``cv2.warpAffine`` with WARP_INVERSE_MAP and BORDER_REFLECT), in float64 and rounded
    half up."""
    w, h = size
    sh, sw, channels = src.shape
    xs, ys = np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)[:, None]
    px = m[0, 0] * xs + (m[0, 1] * ys + m[0, 2])
    py = m[1, 0] * xs + (m[1, 1] * ys + m[1, 2])
    x0, y0 = np.floor(px), np.floor(py)
    # the fractions copied per channel (cv2.merge only moves bytes): a broadcast over a last axis of 3 is slow
    fx, fy = cv2.merge([px - x0] * channels), cv2.merge([py - y0] * channels)
    x0, y0 = x0.astype(np.intp), y0.astype(np.intp)
    if x0.min() >= 0 and y0.min() >= 0 and x0.max() < sw - 1 and y0.max() < sh - 1:
        top = y0 * sw + x0
        corners = (top, top + 1, top + sw, top + sw + 1)
    else:
        cols = (_reflect(x0, sw), _reflect(x0 + 1, sw))
        rows = (_reflect(y0, sh) * sw, _reflect(y0 + 1, sh) * sw)
        corners = (rows[0] + cols[0], rows[0] + cols[1], rows[1] + cols[0], rows[1] + cols[1])
    flat = src.reshape(sh * sw, channels)
    p00, p01, p10, p11 = (np.take(flat, i, axis=0).astype(np.float64) for i in corners)
    # upper = p00 + fx (p01 - p00), lower = p10 + fx (p11 - p10), upper + fy (lower - upper), in place
    # (fewer temporaries: their allocations, not the arithmetic, dominate at these sizes)
    p01 -= p00
    p01 *= fx
    p01 += p00
    p11 -= p10
    p11 *= fx
    p11 += p10
    p11 -= p01
    p11 *= fy
    p11 += p01
    p11 += 0.5
    np.floor(p11, out=p11)
    return np.minimum(np.maximum(p11, 0, out=p11), 255, out=p11).astype(np.uint8)


# OpenCV's sector table: for each sixth of the hue circle, which of (v, p, q, t) is blue, green and red
_SECTORS = np.array([[1, 3, 0], [1, 0, 2], [3, 0, 1], [0, 2, 1], [0, 1, 3], [2, 1, 0]])


def hsv_to_bgr(hsv: np.ndarray) -> np.ndarray:
    """uint8 HSV (OpenCV's 8-bit ranges: hue 0..179 in units of 2 degrees) to uint8 BGR, in float64."""
    hsv = np.asarray(hsv)
    hue = hsv[..., 0].astype(np.float64) / 30.0
    hue = np.where(hue >= 6.0, hue - 6.0, hue)
    sector = np.floor(hue)
    f = hue - sector
    s, v = hsv[..., 1].astype(np.float64), hsv[..., 2].astype(np.float64)
    # v, v(1 - s), v(1 - s f), v(1 - s (1 - f)) on the 0..255 scale of s and v
    tab = np.stack([v, v * (255.0 - s) / 255.0, v * (255.0 - s * f) / 255.0, v * (255.0 - s * (1.0 - f)) / 255.0])
    pick = _SECTORS[sector.astype(np.int64)]
    bgr = np.take_along_axis(np.moveaxis(tab, 0, -1), pick, axis=-1)
    return np.clip(np.floor(bgr + 0.5), 0, 255).astype(np.uint8)


@cache
def _root_table(p: int) -> tuple[float, float, np.ndarray]:
    """q -> q**(2/p), i.e. s -> s**(1/p) for q = sqrt(s), at uniform q over roots 0.5 to 1.5 (uniform in
    q, not s: the root is far less curved in q near its small end). Solved by Newton's method from above
    (it then decreases monotonically to the root) for a fixed number of steps: arithmetic only, no libm."""
    lo, hi = math.sqrt(ipow(0.5, p)), math.sqrt(ipow(1.5, p))
    n = 4096
    q = lo + (hi - lo) * np.arange(n + 1) / n
    s, r = q * q, np.full(n + 1, 1.5)
    for _ in range(60):  # 0.9 per step at worst while far (p = 10), then quadratic
        rp1 = ipow(r, p - 1)
        r = r - (rp1 * r - s) / (p * rp1)
    return lo, (hi - lo) / n, r


def root(s: np.ndarray, p: int) -> np.ndarray:
    """``s ** (1/p)`` for an integer p >= 2, s clipped to [0.5**p, 1.5**p]: a table in sqrt(s), its linear
    interpolation and one Newton step, all elementwise float64 (numpy's power is SVML on AVX-512). Within
    1e-9 for roots in [2/3, 4/3], the band the soft masks read."""
    q = np.sqrt(s)
    if p == 2:
        return np.minimum(np.maximum(q, 0.5, out=q), 1.5, out=q)
    lo, step, table = _root_table(p)
    q = np.minimum(np.maximum(q, lo, out=q), lo + step * (len(table) - 1), out=q)
    pos = (q - lo) / step
    i = np.minimum(pos.astype(np.intp), len(table) - 2)  # pos >= 0: truncation is floor
    r, upper = table[i], table[i + 1]
    pos -= i
    upper -= r
    upper *= pos
    r += upper
    rp1 = ipow(r, p - 1)
    return r - (rp1 * r - q * q) / (p * rp1)


def ipow(x: np.ndarray | float, p: int) -> np.ndarray | float:
    """x**p for an integer p >= 1 by squaring (multiplies only: numpy's float power is SVML on AVX-512)."""
    out = None
    base = x
    while p:
        if p & 1:
            out = base if out is None else out * base
        p >>= 1
        if p:
            base = base * base
    return out


def line_blur(frame: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """uint8 ``frame`` filtered by ``kernel`` (weights summing to 1; border reflect-101), exactly.

    The weights are rounded to integers summing to 128 (the largest remainders round up), so every
    product and partial sum is an integer below 2**15 that any implementation of filter2D computes
    exactly; the sum is then divided by 128 and rounded half up here. Kernels stay below filter2D's
    DFT size (130 taps for 8-bit input), where it would no longer be exact.
    """
    if kernel.size >= 130:
        raise ValueError(f"a {kernel.shape} kernel would go through filter2D's DFT, which is not exact")
    scaled = kernel.astype(np.float64).ravel() * 128.0
    weights = np.floor(scaled).astype(np.int64)
    short = 128 - int(weights.sum())
    order = np.argsort(-(scaled - weights), kind="stable")
    weights[order[:short]] += 1
    acc = cv2.filter2D(frame, cv2.CV_16S, weights.reshape(kernel.shape).astype(np.float32))
    return ((acc.astype(np.int32) + 64) >> 7).astype(np.uint8)
