"""Inference backends (tracking/backends.py), ONNX export (export.py) and the speed comparison."""

import json
import time

import numpy as np
import pytest
import torch

from sbmvtrack.cli import main
from sbmvtrack.config import load_config
from sbmvtrack.tracking import backends as backends_mod
from sbmvtrack.tracking.backends import BackendError, build_backend
from sbmvtrack.tracking.online import OnlineTracker
from sbmvtrack.tracking.speed import synthetic_clip
from sbmvtrack.training.checkpoint import save_inference_model

MAPS = ("score_map", "size_map", "offset_map")
CLIP_FRAMES = 10


@pytest.fixture(scope="module")
def calibrated(calibrated_tiny_model):
    cfg = load_config("configs/sbmvtrack_tiny.yaml")
    return cfg, calibrated_tiny_model(cfg)


def _inputs(cfg, seed=3):
    g = torch.Generator().manual_seed(seed)
    t, s = cfg.model.template_size, cfg.model.search_size
    return tuple(torch.randn(1, 3, n, n, generator=g) for n in (t, t, s))


def _assert_maps_equal_eager(backend, model, cfg):
    inputs = _inputs(cfg)
    with torch.no_grad():
        ref = model(*inputs)
    got = backend(*inputs)
    for key in MAPS:
        assert torch.allclose(got[key], ref[key], atol=1e-5), key


def _track(net, cfg, frames, box):
    tracker = OnlineTracker(net, cfg.tracker, cfg.model, record_rates=False)
    tracker.init(frames[0], box)
    return np.array([tracker.track(f)[0] for f in frames[1:]])


@pytest.fixture(scope="module")
def clip_and_reference(calibrated):
    cfg, model = calibrated
    frames, box = synthetic_clip(CLIP_FRAMES, size=(320, 240))
    return frames, box, _track(model, cfg, frames, box)


def _assert_boxes_close(boxes, reference):
    assert boxes.shape == reference.shape
    # The boxes move over the clip, so equal boxes are not a static tracker's.
    assert np.ptp(reference[:, 0]) > 1.0
    assert np.abs(boxes - reference).max() < 0.5, np.abs(boxes - reference).max()


def test_eager_backend_tracks_like_the_training_graph(calibrated, clip_and_reference):
    cfg, model = calibrated
    frames, box, reference = clip_and_reference
    backend = build_backend(model, "eager")
    assert backend.records_rates and backend.describe()["fused"]
    _assert_boxes_close(_track(backend, cfg, frames, box), reference)


def test_onnx_export_runs_in_onnxruntime_and_matches(calibrated, clip_and_reference, tmp_path, capsys):
    onnx = pytest.importorskip("onnx", reason="the onnx extra is part of `make` installs")
    cfg, model = calibrated
    ckpt = save_inference_model(tmp_path / "tiny.pt", model, cfg)
    path = tmp_path / "tiny.onnx"
    assert main(["export", str(ckpt), "--onnx", str(path)]) == 0
    assert "onnxruntime vs PyTorch" in capsys.readouterr().err
    graph = onnx.load(str(path)).graph
    ops = {node.op_type for node in graph.node}
    assert {"Round", "Clip", "Conv"} <= ops and "BatchNormalization" not in ops
    assert [i.name for i in graph.input] == ["z1", "z2", "x"]
    assert [o.name for o in graph.output] == list(MAPS)
    backend = backends_mod.OnnxRuntimeBackend(model, path, threads=1)
    _assert_maps_equal_eager(backend, model, cfg)
    frames, box, reference = clip_and_reference
    _assert_boxes_close(_track(backend, cfg, frames, box), reference)


def test_onnxruntime_spikes_equal_eager(calibrated, tmp_path):
    ort = pytest.importorskip("onnxruntime", reason="the onnx extra is part of `make` installs")
    from sbmvtrack.models.fuse import fuse_for_inference, reference_activations, spike_agreement
    from sbmvtrack.tracking.onnx_graph import export_onnx

    cfg, model = calibrated
    path = export_onnx(fuse_for_inference(model), tmp_path / "spikes.onnx", with_spikes=True)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    inputs = _inputs(cfg)
    names = [o.name for o in session.get_outputs()]
    outs = session.run(None, {n: t.numpy() for n, t in zip(("z1", "z2", "x"), inputs, strict=True)})
    got = {n.removeprefix("spike:"): torch.from_numpy(v) for n, v in zip(names, outs, strict=True)
           if n.startswith("spike:")}
    ref_k, ref_u = reference_activations(model, inputs)
    agreement = spike_agreement(ref_k, ref_u, got)
    assert agreement.neurons == len(ref_k) > 0 and agreement.silent_neurons == []
    assert agreement.flip_fraction < 1e-4, agreement.flips_by_neuron
    assert agreement.flips == 0 or agreement.max_flip_margin < 1e-5
    print(f"onnxruntime spike flips: {agreement.flips} of {agreement.elements}")


def test_compile_backend_tracks_like_eager(calibrated, clip_and_reference):
    # torch.compile (inductor, C++ codegen) of the tiny network: 40-160 s on 2 busy cores the first
    # time, seconds when inductor's cache in /tmp has the kernels. The one compile test of the suite.
    cfg, model = calibrated
    frames, box, reference = clip_and_reference
    start = time.perf_counter()
    backend = build_backend(model, "compile")
    print(f"compile backend built in {time.perf_counter() - start:.1f} s (setup_s {backend.setup_s:.1f})")
    assert not backend.records_rates and backend.setup_s > 0
    _assert_maps_equal_eager(backend, model, cfg)
    _assert_boxes_close(_track(backend, cfg, frames, box), reference)


def test_bf16_refused_without_bf16_hardware(calibrated, monkeypatch):
    cfg, model = calibrated
    monkeypatch.setattr(backends_mod, "cpu_flags", lambda: {"avx2", "avx512f"})
    with pytest.raises(BackendError, match="neither AMX-BF16 nor AVX512-BF16"):
        build_backend(model, "eager", "bf16")


def test_bf16_refused_when_measured_slower(calibrated, monkeypatch):
    cfg, model = calibrated
    monkeypatch.setattr(backends_mod, "cpu_flags", lambda: {"amx_bf16", "avx512_bf16"})
    monkeypatch.setattr(backends_mod, "_best_ms", lambda fp32, bf16, runs=7: (10.0, 12.0))
    with pytest.raises(BackendError, match=r"measured 12\.0 ms per forward against 10\.0 ms in fp32"):
        build_backend(model, "eager", "bf16")


def test_bad_backend_combinations_are_refused(calibrated):
    cfg, model = calibrated
    with pytest.raises(BackendError, match="unknown backend"):
        build_backend(model, "tensorrt")
    with pytest.raises(BackendError, match="onnxruntime backend runs the fp32 export only"):
        build_backend(model, "onnxruntime", "bf16")


def test_profile_compares_backends(capsys):
    pytest.importorskip("onnxruntime", reason="the onnx extra is part of `make` installs")
    assert main(["profile", "configs/sbmvtrack_tiny.yaml", "--json", "--runs", "2", "--tracking-frames", "2",
                 "--backend", "eager", "onnxruntime"]) == 0
    report = json.loads(capsys.readouterr().out)
    speed = report["speed"]
    assert set(speed["backends"]) == {"eager-unfused", "eager", "onnxruntime"}
    assert speed["matmul_peak_gflops_fp32"] > 0
    for row in speed["backends"].values():
        for key in ("model_fps", "tracking_fps", "speedup_model", "speedup_tracking"):
            assert row[key] > 0, key
        for key in ("model_latency", "tracking_latency"):
            assert {"fps_mean", "fps_median", "fps_p95"} <= set(row[key])
    assert speed["backends"]["eager-unfused"]["speedup_model"] == pytest.approx(1.0)
    assert report["model_fps"] == speed["backends"]["eager"]["model_fps"]  # the first backend named
    assert report["tracking_fps"] == speed["backends"]["eager"]["tracking_fps"]


def test_track_command_with_onnxruntime(calibrated, tmp_path, capsys):
    pytest.importorskip("onnxruntime", reason="the onnx extra is part of `make` installs")
    import cv2

    cfg, model = calibrated
    ckpt = save_inference_model(tmp_path / "tiny.pt", model, cfg)
    frames, box = synthetic_clip(4, size=(160, 120))
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, frame in enumerate(frames):
        cv2.imwrite(str(folder / f"{i + 1:04d}.png"), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    results = tmp_path / "boxes.txt"
    init = ",".join(str(int(v)) for v in box)
    assert main(["track", str(folder), "--init", init, "--checkpoint", str(ckpt), "--results", str(results),
                 "--backend", "onnxruntime"]) == 0
    boxes = np.loadtxt(results, delimiter=",")
    assert boxes.shape == (4, 4) and np.isfinite(boxes).all()
