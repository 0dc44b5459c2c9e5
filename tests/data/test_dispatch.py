"""The generated benchmarks are the same bytes on every x86-64 CPU.

Both generators write a small benchmark here, and again in a subprocess at a lower dispatch level
(:data:`tests.dispatch.LOWER_DISPATCH_ENV`: numpy at its baseline SIMD, OpenCV without AVX, AVX2 or AVX-512
and without IPP, OpenBLAS on its Nehalem kernels); every file (frames and annotations) must match byte for
byte. A host with more than the lower level (AVX2 here, AVX-512 elsewhere) then shows, from one machine,
that the generators compute no pixel through a kernel whose rounding depends on the CPU
(``sbmvtrack/data/synthetic/portable.py``). The demo's own test splits are pinned by their bytes in
``tests/data/test_photo.py``.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

from sbmvtrack.data.photo import PHOTO
from sbmvtrack.data.photo import objects as photo_objects
from sbmvtrack.data.photo import sequence as photo_sequence
from sbmvtrack.data.synthetic import appearance, motion, scene
from sbmvtrack.data.synthetic.writer import MANIFEST, SYNTHETIC, BenchmarkPlan, generate_synthetic
from tests.dispatch import lower_dispatch_environ

ROOT = Path(__file__).resolve().parents[2]
# Enough sequences that every CPU-sensitive path runs (the test checks it): in the photo streams the first
# decoy (a saturation-boosted distractor) is training sequence 9 and test sequence 6.
PLAN = BenchmarkPlan(n_train=10, n_val=2, n_test=8, train_frames=10, test_frames=10)
KINDS = {"photo": PHOTO, "synthetic": SYNTHETIC}
# What replaced each CPU-dependent call, where the generators call it: each must run in the compared data.
REPLACEMENTS = [
    (photo_objects, "sample_affine"),  # the 8-bit warpAffine of photo objects
    (photo_objects, "root"),  # float32 power of the soft masks
    (photo_objects, "_saturate"),  # HSV to BGR of the decoy's saturation boost
    (photo_sequence, "line_blur"),  # filter2D of motion blur
    (photo_sequence, "_line_kernel"),  # the float32 warpAffine that drew the blur kernel
    (appearance, "resize_cubic"),  # the float32 (IPP) resize of the ground's texture
    (appearance, "gaussian_blur"),  # the float32 Gaussian blur of a canopy's tone
    (appearance, "_sin_harmonic"),  # float32 arctan2 and sin of a canopy's edge
    (appearance, "hsv_to_bgr"),  # HSV to BGR of sprite and parked-car colours
    (scene, "_grid_coordinates"),  # the float32 (IPP) resize of the varying light
    (motion, "correlate_valid"),  # np.convolve (BLAS) of every smooth random signal
]


def generate(out: Path, workers: int) -> None:
    for name, kind in KINDS.items():
        generate_synthetic(out / name, PLAN, kind, workers)


def file_digests(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root`` but the manifests (which name their own folder)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != MANIFEST}


def _dispatch_level() -> dict:
    """What this process dispatches to (the subprocess reports it, so that a lower level that did not take
    effect cannot pass unnoticed)."""
    import cv2
    from numpy._core._multiarray_umath import __cpu_features__

    # numpy lists the x86-64-v3 group (AVX2, FMA3) only while it dispatches to it; 11 is OpenCV's CV_CPU_AVX2
    return {"numpy_v3": bool(__cpu_features__.get("X86_V3")), "opencv_avx2": cv2.checkHardwareSupport(11),
            "ipp": cv2.ipp.useIPP()}


def test_both_benchmarks_are_the_same_bytes_at_a_lower_dispatch_level(tmp_path, monkeypatch):
    calls: dict[str, int] = {}
    powers: set[int] = set()

    def spy(module, name):
        real = getattr(module, name)

        def counted(*args, **kwargs):
            calls[name] = calls.get(name, 0) + 1
            if name == "root":
                powers.add(args[1])
            return real(*args, **kwargs)

        monkeypatch.setattr(module, name, counted)

    for module, name in REPLACEMENTS:
        spy(module, name)
    generate(tmp_path / "native", workers=1)  # in this process, where the spies count
    assert not [name for _, name in REPLACEMENTS if name not in calls], calls
    assert powers == {2, 3, 5, 10}  # every mask family

    child = subprocess.run([sys.executable, "-m", "tests.data.test_dispatch", str(tmp_path / "lower")], cwd=ROOT,
                           env=lower_dispatch_environ(), capture_output=True, text=True, timeout=600)
    assert child.returncode == 0, child.stderr[-3000:]
    assert json.loads(child.stdout.splitlines()[-1]) == {"numpy_v3": False, "opencv_avx2": False, "ipp": False}
    native, lower = file_digests(tmp_path / "native"), file_digests(tmp_path / "lower")
    assert native.keys() == lower.keys()
    differ = [name for name in native if native[name] != lower[name]]
    assert not differ, f"{len(differ)} of {len(native)} files differ at the lower dispatch level, e.g. {differ[:6]}"


if __name__ == "__main__":  # the subprocess: the same benchmarks at this process's dispatch level
    generate(Path(sys.argv[1]), workers=2)
    print(json.dumps(_dispatch_level()))
