"""Inference backends (tracking/backends.py), ONNX export (export.py) and the speed comparison."""

import json
import os
import time

import numpy as np
import pytest
import torch

from sbmvtrack.cli import main
from sbmvtrack.foundation import runtime
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.models.checkpoint import save_inference_model
from sbmvtrack.models.neuron import NILIF
from sbmvtrack.tracking import backends as backends_mod
from sbmvtrack.tracking.backends import BackendError, build_backend
from sbmvtrack.tracking.online import OnlineTracker
from sbmvtrack.tracking.onnx_graph import open_session, run_session
from sbmvtrack.tracking.speed import synthetic_clip
from tests._ties import assert_layerwise_equal, one_tie_explains, reference_taps, verify_spikes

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


# Backends run other kernels than the training graph; in float32 a pre-activation at x.5 can then round
# the other way, and the flip changes every later layer (one moves these maps by up to 0.4). Comparing
# outputs end to end would assume no flip on this CPU. So each backend run is checked layer by layer
# (tests/_ties.py): the training graph is fed the spikes the backend's own network computed, and must
# round like it but at genuine ties and give its maps. `spikes_of(inputs)` -> (spikes, maps) is that network.


def _eager_spikes(net):
    """spikes_of for a torch network (an eager backend's fused network): its neurons' outputs, recorded."""
    def run(inputs):
        taps, out = reference_taps(net, inputs)
        return {n: t.k for n, t in taps.items()}, {k: out[k] for k in MAPS}

    return run


def _onnx_spikes(session):
    """spikes_of for an ONNX Runtime session of a graph exported with_spikes."""
    def run(inputs):
        outs = run_session(session, *inputs)
        return {n.removeprefix("spike:"): v for n, v in outs.items() if n.startswith("spike:")}, \
            {k: outs[k] for k in MAPS}

    return run


@pytest.fixture(scope="module")
def onnx_spikes(calibrated, tmp_path_factory):
    """spikes_of for the fused network exported as `sbmvtrack export` does, with every neuron an output.

    The onnxruntime backends run the same graph without those outputs: the same nodes and kernels
    (Round and Clip are exact), so their maps are checked equal to this session's, and its spikes layer by layer.
    """
    pytest.importorskip("onnxruntime", reason="the onnx extra is part of `make` installs")
    from sbmvtrack.models.fuse import fuse_for_inference
    from sbmvtrack.tracking.onnx_graph import export_onnx

    cfg, model = calibrated
    path = export_onnx(fuse_for_inference(model), tmp_path_factory.mktemp("onnx") / "spikes.onnx", with_spikes=True)
    return _onnx_spikes(open_session(path, threads=1))


def _verify_run(model, inputs, maps, spikes_of):
    """One forward of a backend (its inputs and output maps) against the training graph ``model``.

    Returns the spikes that rounded the other way at a tie (0 on most CPUs and inputs)."""
    spikes, own_maps = spikes_of(inputs)
    for key in MAPS:  # spikes_of's network is the one that produced ``maps``
        assert torch.allclose(own_maps[key], maps[key], rtol=0, atol=1e-6), key
    agreement, fed = verify_spikes(model, inputs, spikes)
    assert agreement.neurons == sum(isinstance(m, NILIF) for m in model.modules())
    assert_layerwise_equal(agreement)
    for key in MAPS:  # the training graph's maps from those spikes
        assert torch.allclose(fed[key], maps[key], atol=1e-5), key
    return agreement.flips


def _assert_backend_verified(backend, model, cfg, spikes_of):
    inputs = _inputs(cfg)
    with torch.inference_mode():  # as the tracker calls it (a compiled backend would recompile for grad mode)
        got = backend(*inputs)
        _verify_run(model, inputs, {k: got[k] for k in MAPS}, spikes_of)


def _track(net, cfg, frames, box, runs=None):
    """Closed-loop boxes; ``runs`` (a list) also gets each forward's (inputs, maps)."""
    tracker = OnlineTracker(net, cfg.tracker, cfg.model, record_rates=False)
    hook = None
    if runs is not None:
        hook = net.register_forward_hook(
            lambda m, args, out: runs.append((tuple(a.clone() for a in args), {k: out[k].clone() for k in MAPS})))
    try:
        tracker.init(frames[0], box)
        return np.array([tracker.track(f)[0] for f in frames[1:]])
    finally:
        if hook is not None:
            hook.remove()


@pytest.fixture(scope="module")
def clip_and_reference(calibrated):
    cfg, model = calibrated
    frames, box = synthetic_clip(CLIP_FRAMES, size=(320, 240))
    return frames, box, _track(model, cfg, frames, box)


def _assert_tracks_like(backend, model, cfg, clip_and_reference, spikes_of):
    """The backend's closed loop, each frame's forward checked layer by layer; its boxes equal the training
    graph's closed loop where no spike rounded the other way (after a flip at a tie the two loops may part)."""
    frames, box, reference = clip_and_reference
    runs = []
    boxes = _track(backend, cfg, frames, box, runs)
    assert len(runs) == len(frames) - 1 and boxes.shape == reference.shape
    with torch.inference_mode():
        flips = [_verify_run(model, inputs, maps, spikes_of) for inputs, maps in runs]
    assert np.ptp(reference[:, 0]) > 1.0  # the boxes move over the clip: equal boxes are not a static tracker's
    if not any(flips):
        assert np.abs(boxes - reference).max() < 1e-2, np.abs(boxes - reference).max()
    print(f"spikes rounded the other way at a tie, per frame: {flips}")


def test_eager_backend_tracks_like_the_training_graph(calibrated, clip_and_reference):
    cfg, model = calibrated
    backend = build_backend(model, "eager")
    assert backend.records_rates and backend.describe()["fused"]
    _assert_tracks_like(backend, model, cfg, clip_and_reference, _eager_spikes(backend.network))


def test_onnx_export_runs_in_onnxruntime_and_matches(calibrated, clip_and_reference, onnx_spikes, tmp_path, capsys):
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
    _assert_backend_verified(backend, model, cfg, onnx_spikes)
    _assert_tracks_like(backend, model, cfg, clip_and_reference, onnx_spikes)


def test_onnxruntime_spikes_equal_eager(calibrated, onnx_spikes):
    cfg, model = calibrated
    inputs = _inputs(cfg)
    spikes, maps = onnx_spikes(inputs)
    agreement, fed = verify_spikes(model, inputs, spikes)
    assert agreement.neurons == len(spikes) > 0
    assert_layerwise_equal(agreement)
    for key in MAPS:
        assert torch.allclose(fed[key], maps[key], atol=1e-5), key
    print(f"onnxruntime spike flips: {agreement.flips} of {agreement.elements} (ties {agreement.ties})")


def _assert_compiled_like(backend, inputs, maps):
    """The compiled graph (no spikes to expose) against the fused network it compiled: equal maps, or the
    maps of that network with one tie rounded the other way. Returns whether a tie explained them."""
    with torch.inference_mode():
        eager = backend.network(*inputs)
    if all(torch.allclose(maps[k], eager[k], atol=1e-5) for k in MAPS):
        return False
    with torch.inference_mode():
        tie = one_tie_explains(backend.network, inputs, maps)
    assert tie is not None, "the compiled maps differ from the fused network's by more than one tie"
    return True


def test_compile_backend_tracks_like_eager(calibrated, clip_and_reference, monkeypatch):
    # torch.compile (inductor, C++ codegen) of the tiny network: 40-160 s on 2 busy cores the first
    # time, seconds when inductor's cache in /tmp has the kernels. The one compile test of the suite.
    if os.environ.get("ATEN_CPU_CAPABILITY") == "default":  # make test-lowisa
        # inductor then picks no vector ISA, yet (torch 2.13) still emits at::vec code for the freezing
        # transposes, which does not build; AVX2 code is still not what the host would dispatch on AVX-512.
        from torch._inductor import config as inductor_config

        monkeypatch.setattr(inductor_config.cpp, "simdlen", 256)
    cfg, model = calibrated
    frames, box, _ = clip_and_reference
    start = time.perf_counter()
    backend = build_backend(model, "compile")
    print(f"compile backend built in {time.perf_counter() - start:.1f} s (setup_s {backend.setup_s:.1f})")
    assert not backend.records_rates and backend.setup_s > 0
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    inputs = _inputs(cfg)
    with torch.inference_mode():
        got = backend(*inputs)
    _assert_compiled_like(backend, inputs, got)
    runs = []
    boxes = _track(backend, cfg, frames, box, runs)
    explained = [_assert_compiled_like(backend, inputs, maps) for inputs, maps in runs]
    if not any(explained):  # the same spikes on every frame: the fused network's own closed loop
        assert np.abs(boxes - _track(backend.network, cfg, frames, box)).max() < 1e-2
    # compiled at build for the tracker's shapes and mode: neither the check nor tracking compiles again
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == graphs


def test_bf16_refused_without_bf16_hardware(calibrated, monkeypatch):
    cfg, model = calibrated
    monkeypatch.setattr(backends_mod, "cpu_flags", lambda: {"avx2", "avx512f"})
    monkeypatch.setattr(backends_mod, "_best_ms", lambda fp32, bf16, runs=7, warmup=True: (10.0, 8.0))
    # refused on the missing instructions even where bf16 timed faster, and the timing is in the reason
    with pytest.raises(BackendError, match=r"neither AMX-BF16 nor AVX512-BF16.*measured 8\.0 ms per forward against "
                                           r"10\.0 ms in fp32 \(1\.25x"):
        build_backend(model, "eager", "bf16")


def test_bf16_refused_when_measured_slower(calibrated, monkeypatch):
    cfg, model = calibrated
    monkeypatch.setattr(backends_mod, "cpu_flags", lambda: {"amx_bf16", "avx512_bf16"})
    monkeypatch.setattr(backends_mod, "_best_ms", lambda fp32, bf16, runs=7, warmup=True: (10.0, 12.0))
    with pytest.raises(BackendError, match=r"measured 12\.0 ms per forward against 10\.0 ms in fp32"):
        build_backend(model, "eager", "bf16")


def test_bad_backend_combinations_are_refused(calibrated):
    cfg, model = calibrated
    with pytest.raises(BackendError, match="unknown backend"):
        build_backend(model, "tensorrt")
    with pytest.raises(BackendError, match="backend 'onnxruntime' runs the exact fp32 network only"):
        build_backend(model, "onnxruntime", "bf16")


def test_profile_compares_backends_and_reports_the_measured_threads(capsys):
    pytest.importorskip("onnxruntime", reason="the onnx extra is part of `make` installs")
    before = torch.get_num_threads()
    try:
        assert main(["profile", "configs/sbmvtrack_tiny.yaml", "--json", "--runs", "2", "--tracking-frames", "2",
                     "--backend", "eager", "onnxruntime"]) == 0
    finally:
        runtime.set_threads(before)
    report = json.loads(capsys.readouterr().out)
    speed = report["speed"]
    assert set(speed["backends"]) == {"eager-unfused", "eager", "onnxruntime"}
    for row in speed["backends"].values():
        for key in ("model_latency", "tracking_latency"):
            assert {"fps_mean", "fps_median", "fps_p95"} <= set(row[key])
        assert row["threads"] == speed["threads"]  # one count for every backend of the comparison
    assert report["model_fps"] == speed["backends"]["eager"]["model_fps"]  # the first backend named
    assert report["tracking_fps"] == speed["backends"]["eager"]["tracking_fps"]
    choice = report["threads_choice"]
    assert choice["threads"] == speed["threads"] == report["hardware"]["threads"]
    if report["hardware"]["thread_policy"]["threads_measured"]:  # more than one core, no --threads
        ms = {int(n): v for n, v in choice["ms_per_frame"].items()}
        assert set(ms) == {1, report["hardware"]["thread_policy"]["threads"]}
        assert choice["threads"] == min(ms, key=ms.get)


# -- threads: measured at build where the policy leaves them open --------------------------------------


@pytest.fixture
def policy_of_4_cores(monkeypatch):
    """The CLI entry's policy on a 4-core mask, no --threads: the count is left to a backend's measurement."""
    before = torch.get_num_threads()
    monkeypatch.setattr(runtime, "available_cores", lambda: 4)
    policy = runtime.apply_policy(None, environ={})
    assert policy.threads_measured and policy.open_to_measure(torch.get_num_threads())
    yield policy
    runtime.set_threads(before)


def test_choose_threads_takes_the_measured_faster():
    assert runtime.choose_threads({1: 10.0, 2: 7.0}) == 2
    assert runtime.choose_threads({1: 5.0, 2: 9.0}) == 1
    assert runtime.choose_threads({2: 6.0, 1: 6.0}) == 1  # a tie leaves the other cores free
    with pytest.raises(ValueError):
        runtime.choose_threads({})


@pytest.mark.parametrize(("timings", "expected"), [({1: 9.0, 4: 4.0}, 4), ({1: 3.0, 4: 8.0}, 1)])
def test_backend_build_sets_the_measured_faster_thread_count(calibrated, policy_of_4_cores, monkeypatch,
                                                             timings, expected):
    cfg, model = calibrated
    asked = []

    def fake(calls, rounds=5, budget_s=3.0):
        asked.append(sorted(calls))
        return timings

    monkeypatch.setattr(backends_mod, "measure_thread_counts", fake)
    backend = build_backend(model, "eager", policy=policy_of_4_cores)
    assert asked == [[1, 4]]  # 1 thread against all the policy's cores
    assert torch.get_num_threads() == expected == backend.threads_choice["threads"]
    assert backend.threads_choice["ms_per_frame"] == {str(n): v for n, v in timings.items()}
    # The choice is returned, not kept: the caller hands it on, and a second backend runs at it.
    settled = policy_of_4_cores.after(backend.threads_choice)
    assert settled.threads == expected and policy_of_4_cores.measured is None
    second = build_backend(model, "eager", fuse=False, policy=settled)
    assert asked == [[1, 4]] and second.threads_choice["threads"] == expected
    assert "measured once per process" in second.threads_choice["from"]


def test_threads_given_by_the_user_are_not_measured(calibrated, monkeypatch):
    cfg, model = calibrated
    before = torch.get_num_threads()
    monkeypatch.setattr(backends_mod, "measure_thread_counts", lambda *a, **k: pytest.fail("measured"))
    try:
        policy = runtime.apply_policy(1, environ={})
        assert not policy.threads_measured
        backend = build_backend(model, "eager", policy=policy)
        assert backend.threads_choice == {"threads": 1, "from": "--threads 1"}
        policy = runtime.apply_policy(None, environ={})
        runtime.set_threads(1)  # set by the caller after the CLI entry (as a runner's --threads): kept
        assert build_backend(model, "eager", policy=policy).threads_choice["threads"] == 1
        backend = build_backend(model, "eager")  # a library caller (no policy): its own count, never measured
        assert backend.threads_choice["from"] == "as set in this process"
    finally:
        runtime.set_threads(before)


def test_onnxruntime_threads_measured_on_its_own_sessions(calibrated, policy_of_4_cores, monkeypatch, onnx_spikes):
    pytest.importorskip("onnxruntime", reason="the onnx extra is part of `make` installs")
    cfg, model = calibrated

    def fake(calls, rounds=5, budget_s=3.0):
        for fn in calls.values():
            fn()  # each count's session runs
        return {1: 2.0, 4: 5.0}

    monkeypatch.setattr(backends_mod, "measure_thread_counts", fake)
    backend = build_backend(model, "onnxruntime", policy=policy_of_4_cores)
    assert backend.threads_choice["threads"] == 1
    assert backend.session.get_session_options().intra_op_num_threads == 1
    _assert_backend_verified(backend, model, cfg, onnx_spikes)


# -- auto: the fastest exact backend measured on this host, cached per host and config ------------------


@pytest.fixture
def auto_host(monkeypatch, tmp_path):
    """auto among eager and onnxruntime (compile's build is the slow one; its choice logic is the same),
    a fixed host name, the cache in tmp_path, and injected timings."""
    pytest.importorskip("onnxruntime", reason="the onnx extra is part of `make` installs")
    monkeypatch.setattr(backends_mod, "_exact_candidates", lambda: ["eager", "onnxruntime"])
    monkeypatch.setattr(backends_mod, "cpu_model", lambda: "Test CPU A")
    timings = {}
    calls = []

    def fake(built, inputs, rounds=5):
        calls.append(sorted(built))
        return dict(timings)

    monkeypatch.setattr(backends_mod, "time_backends", fake)
    return tmp_path / "cache" / "choice.json", timings, calls, monkeypatch


def test_auto_picks_the_measured_fastest_and_reuses_the_cached_choice(calibrated, auto_host, onnx_spikes):
    cfg, model = calibrated
    cache, timings, calls, monkeypatch = auto_host
    timings.update({"eager": 4.0, "onnxruntime": 1.5})
    first = build_backend(model, "auto", cache=cache)
    assert first.name == "onnxruntime" and calls == [["eager", "onnxruntime"]]
    assert first.auto["reused"] is False and first.auto["ms_per_frame"] == {"eager": 4.0, "onnxruntime": 1.5}
    stored = json.loads(cache.read_text())
    assert list(stored) == [first.auto["key"]] and stored[first.auto["key"]]["backend"] == "onnxruntime"
    assert not list(cache.parent.glob(".*"))  # written to a temp file and renamed: none left behind
    _assert_backend_verified(first, model, cfg, onnx_spikes)

    timings.update({"eager": 1.0, "onnxruntime": 9.0})  # would change the choice, if it were measured
    again = build_backend(model, "auto", cache=cache)
    assert again.name == "onnxruntime" and again.auto["reused"] is True and len(calls) == 1

    monkeypatch.setattr(backends_mod, "cpu_model", lambda: "Test CPU B")  # another host: its own entry
    other = build_backend(model, "auto", cache=cache)
    assert other.name == "eager" and other.auto["reused"] is False and len(calls) == 2
    assert len(json.loads(cache.read_text())) == 2


def test_auto_key_follows_host_libraries_config_and_threads(monkeypatch):
    tiny, small = (load_config(f"configs/{n}.yaml").model for n in ("sbmvtrack_tiny", "sbmvtrack_s"))
    base = backends_mod.auto_key_fields(tiny, 2)
    assert base == backends_mod.auto_key_fields(load_config("configs/sbmvtrack_tiny.yaml").model, 2)
    assert backends_mod.auto_key(base) == backends_mod.auto_key(dict(base))
    changed = [backends_mod.auto_key_fields(small, 2), backends_mod.auto_key_fields(tiny, 1)]
    monkeypatch.setattr(backends_mod, "cpu_flags", lambda: {"avx2", "fma", "amx_int8"})
    changed.append(backends_mod.auto_key_fields(tiny, 2))
    monkeypatch.setattr(backends_mod.torch, "__version__", "0.0.0")
    changed.append(backends_mod.auto_key_fields(tiny, 2))
    keys = {backends_mod.auto_key(f) for f in [base, *changed]}
    assert len(keys) == 5


def test_auto_rewrites_a_malformed_cache(calibrated, auto_host):
    cfg, model = calibrated
    cache, timings, calls, _ = auto_host
    cache.parent.mkdir(parents=True)
    cache.write_text("{not json")
    timings.update({"eager": 1.0, "onnxruntime": 2.0})
    backend = build_backend(model, "auto", cache=cache)
    assert backend.name == "eager" and not backend.auto["reused"]
    assert json.loads(cache.read_text())[backend.auto["key"]]["backend"] == "eager"


def test_auto_tracks_when_the_cache_cannot_be_written(calibrated, auto_host, tmp_path):
    cfg, model = calibrated
    _, timings, calls, _ = auto_host
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    timings.update({"eager": 2.0, "onnxruntime": 1.0})
    backend = build_backend(model, "auto", cache=blocker / "choice.json")
    assert backend.name == "onnxruntime" and "cache_error" in backend.auto


def test_auto_is_exact_only(calibrated):
    cfg, model = calibrated
    with pytest.raises(BackendError, match="runs the exact fp32 network only"):
        build_backend(model, "auto", "bf16")


def test_onnx_graph_does_not_import_the_backends():
    # backends imports onnx_graph (its onnxruntime backend); the shared pieces live in inference_net.
    import ast
    from pathlib import Path

    tree = ast.parse(Path(backends_mod.__file__).with_name("onnx_graph.py").read_text())
    imported = {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not any(m.endswith("backends") for m in imported), imported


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
