"""Inference backends for `sbmvtrack track / test / profile`: eager, compile, onnxruntime, and auto.

Every backend runs the network of :func:`sbmvtrack.models.fuse.fuse_for_inference` (BN folded, fused
NI-LIF, copy-free attention) and is called like the network: ``backend(z1, z2, x)`` returns a dict
with ``score_map``, ``size_map``, ``offset_map`` (fp32 torch tensors) and ``pred_boxes``.

- ``eager``: the fused network in PyTorch eager mode (``fuse=False`` keeps the training graph, the
  baseline every speed-up is measured against).
- ``compile``: ``torch.compile`` of the fused network (inductor, weights frozen); compiled at build
  time on inputs of the tracker's shapes, and the compile time is reported apart (``setup_s``).
- ``onnxruntime``: the fused network exported to ONNX (:mod:`sbmvtrack.tracking.onnx_graph`), run by
  ONNX Runtime's CPU provider on the torch thread count, its idle threads not spinning (as the
  passive OpenMP wait of sbmvtrack.foundation.runtime).
- ``auto``: the fastest of the three *exact* (fp32, parity-tested) backends as measured on this host
  (model-only forward, alternated), the choice cached per host and config (:func:`auto_cache_path`,
  keyed by CPU model and flags, torch / onnxruntime versions, the model config and the thread count);
  a later build with the same key reuses it without measuring (``auto["reused"]``).

Threads: where the caller's thread policy leaves the count open (the CLI entry, no ``--threads``, no
user variable: :meth:`sbmvtrack.foundation.runtime.ThreadPolicy.open_to_measure`), the build times the
forward on 1 thread against all allowed cores, a few frames each, alternated, and keeps the faster (``threads_choice``).
compile's kernels fix their thread count when compiled, so it is measured on the fused eager network
first and compiled at the chosen count.

Precision: ``fp32`` (default) or ``bf16`` (spike-fed convs in bf16, NI-LIF rounding and everything else
in fp32; see fuse.py). bf16 is timed against fp32 at build and only accepted where the CPU reports
AMX-BF16 or AVX512-BF16 (the ``/proc/cpuinfo`` flags) and it is measured faster; otherwise
:class:`BackendError` gives the reason and the measured times. bf16 changes the network's rounding,
so its outputs are not the fp32 network's (the README's benchmark section gives the flip rate).

Firing rates: only the eager backend runs the PyTorch neurons, so only it can feed the spike recorder
(``records_rates``); the online tracker records no rates with the other two.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torch import Tensor, nn

from sbmvtrack.foundation import runtime
from sbmvtrack.foundation.errors import SbmvtrackError
from sbmvtrack.foundation.fileio import atomic_open
from sbmvtrack.foundation.timing import interleaved
from sbmvtrack.models.fuse import fuse_for_inference
from sbmvtrack.tracking.backend_options import BACKENDS, EXACT_BACKENDS, PRECISIONS
from sbmvtrack.tracking.inference_net import MAP_KEYS, InferenceNet, example_inputs, with_boxes
from sbmvtrack.tracking.onnx_graph import export_onnx, open_session, run_session

__all__ = ["MAP_KEYS", "Backend", "BackendError", "InferenceNet", "build_backend", "example_inputs"]
CACHE_VAR = "SBMVTRACK_CACHE_DIR"


class BackendError(SbmvtrackError, RuntimeError):
    """A backend or precision this machine or install cannot run; the message says why."""


def cpu_flags() -> set[str]:
    """The CPU feature flags of /proc/cpuinfo (empty where there is none, e.g. not Linux)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def bf16_hardware() -> list[str]:
    """The bf16 matrix features this CPU reports (AMX-BF16, AVX512-BF16); empty when none."""
    flags = cpu_flags()
    return [name for flag, name in (("amx_bf16", "AMX-BF16"), ("avx512_bf16", "AVX512-BF16")) if flag in flags]


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo 'model name'; platform.processor() where there is none)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


class Backend(nn.Module):
    """Base: an nn.Module so that the tracker can ``.to()`` / ``.eval()`` it like the network itself."""

    name = "base"
    records_rates = False

    def __init__(self, model: nn.Module, precision: str = "fp32") -> None:
        super().__init__()
        self.model = model  # the (fused) torch network: layer table, energy, rates (eager)
        self.cfg = model.cfg
        self.precision = precision
        self.setup_s = 0.0  # compile or export + session time, reported apart from the per-frame time
        self.threads_choice: dict = {}  # the thread count it runs at and where it came from
        self.auto: dict = {}  # backend 'auto': what was chosen, from which timings, reused or measured
        self.precision_check: dict = {}

    @property
    def network(self) -> nn.Module:
        """The torch network behind the backend (its module names are the layer table's)."""
        return self.model

    def describe(self) -> dict:
        out = {"backend": self.name, "precision": self.precision, "setup_s": self.setup_s,
               "fused": bool(getattr(self.model, "fused_for_inference", False)),
               "channels_last": bool(getattr(self.model, "channels_last", False)),
               "threads": self.threads_choice.get("threads", torch.get_num_threads())}
        if self.auto:
            out["auto"] = {k: v for k, v in self.auto.items() if k != "key"}
        return out


class EagerBackend(Backend):
    name = "eager"
    records_rates = True

    def forward(self, z1: Tensor, z2: Tensor, x: Tensor) -> dict[str, Tensor]:
        out = self.model(z1, z2, x)
        return with_boxes(*(out[k].float() for k in MAP_KEYS))


class CompileBackend(Backend):
    name = "compile"

    def __init__(self, model: nn.Module, precision: str = "fp32") -> None:
        super().__init__(model, precision)
        # Frozen weights let inductor constant-fold them and pre-pack the conv weights (inference only).
        self.compiled = torch.compile(InferenceNet(model), dynamic=False, options={"freezing": True})

    def forward(self, z1: Tensor, z2: Tensor, x: Tensor) -> dict[str, Tensor]:
        return with_boxes(*self.compiled(z1, z2, x))


class OnnxRuntimeBackend(Backend):
    name = "onnxruntime"

    def __init__(self, model: nn.Module, onnx_path: str | Path, threads: int | None = None) -> None:
        super().__init__(model, "fp32")
        try:
            import onnxruntime  # noqa: F401
        except ImportError as err:
            raise BackendError("backend 'onnxruntime' needs the onnx extra: pip install -e '.[onnx]'") from err
        self.session = open_session(onnx_path, threads)

    def forward(self, z1: Tensor, z2: Tensor, x: Tensor) -> dict[str, Tensor]:
        outs = run_session(self.session, z1, z2, x)
        return with_boxes(*(outs[k] for k in MAP_KEYS))


def _best_ms(first, second, runs: int = 7, warmup: bool = True) -> tuple[float, float]:
    """Best-of-``runs`` ms of two calls timed alternately: on a shared machine the best run of each is
    the least disturbed one, and alternating exposes both to the same load."""
    times = interleaved({"first": first, "second": second}, runs, warmup=int(warmup))
    return min(times["first"]), min(times["second"])


def check_bf16(model: nn.Module, fp32_model: nn.Module, runs: int = 7) -> dict:
    """Time the bf16 network against fp32 (alternately, best of ``runs``); refuse bf16 unless the CPU
    reports a bf16 matrix unit and bf16 is measured faster. Either refusal gives the measured times;
    without the instructions one forward each (emulated bf16 is many times slower: no need for more)."""
    hardware = bf16_hardware()
    inputs = example_inputs(model.cfg)
    with torch.inference_mode():
        fp32_ms, bf16_ms = _best_ms(lambda: fp32_model(*inputs), lambda: model(*inputs),
                                    runs if hardware else 1, warmup=bool(hardware))
    measured = (f"measured {bf16_ms:.1f} ms per forward against {fp32_ms:.1f} ms in fp32 "
                f"({fp32_ms / bf16_ms:.2f}x, {'best of ' + str(runs) if hardware else 'one forward each'}, "
                f"{torch.get_num_threads()} threads, {cpu_model()})")
    if not hardware:
        raise BackendError("precision bf16 refused: this CPU reports neither AMX-BF16 nor AVX512-BF16 "
                           f"(/proc/cpuinfo flags amx_bf16, avx512_bf16), so bf16 runs emulated; {measured}")
    if bf16_ms >= fp32_ms:
        raise BackendError(f"precision bf16 refused: {measured} on this CPU ({', '.join(hardware)})")
    return {"bf16_hardware": hardware, "bf16_ms": bf16_ms, "fp32_ms": fp32_ms}


# ----------------------------------------------------------------------------------------------
# Threads: measured at build where the process leaves the count open
# ----------------------------------------------------------------------------------------------

THREAD_ROUNDS = 5  # timed calls per thread count (after one warm-up each), alternated
THREAD_BUDGET_S = 3.0  # a slow network stops after 3 rounds once this much is spent


def measure_thread_counts(calls: dict[int, Callable[[], object]], rounds: int = THREAD_ROUNDS,
                          budget_s: float = THREAD_BUDGET_S) -> dict[int, float]:
    """Median ms per call for each thread count, the counts alternated call by call so that a load
    that comes and goes hits them alike; the threads are set before each call (torch and OpenCV)."""
    times = interleaved(calls, rounds, warmup=1, before=runtime.set_threads, budget_s=budget_s)
    return {n: statistics.median(v) for n, v in times.items()}


def threads_choice(ms_per_frame: dict[int, float], on: str) -> dict:
    """The measured choice as reported (``threads``, the timings, what was timed)."""
    chosen = runtime.choose_threads(ms_per_frame)
    calls = f"{len(ms_per_frame)} counts alternated, median of up to {THREAD_ROUNDS} forwards each"
    return {"threads": chosen, "from": f"measured at backend build ({on} forward, {calls})",
            "ms_per_frame": {str(n): round(v, 3) for n, v in sorted(ms_per_frame.items())}}


def _given_threads(policy: runtime.ThreadPolicy | None) -> dict:
    if policy is not None and policy.measured is not None:  # an earlier backend of this process measured it
        return {**policy.measured, "from": f"{policy.measured['from']}; measured once per process"}
    return {"threads": torch.get_num_threads(), "from": policy.threads_from if policy else "as set in this process"}


def _settle_threads(calls_at: Callable[[int], Callable[[], object]], on: str,
                    policy: runtime.ThreadPolicy | None) -> dict:
    """Measure 1 thread against all allowed ones and set the faster, where ``policy`` leaves the count
    open; the choice is returned (the caller hands it on with ``policy.after``), never kept here."""
    if policy is None or not policy.open_to_measure(torch.get_num_threads()):
        return _given_threads(policy)
    choice = threads_choice(measure_thread_counts({n: calls_at(n) for n in (1, policy.threads)}), on)
    runtime.set_threads(choice["threads"])
    return choice


# ----------------------------------------------------------------------------------------------
# auto: the fastest exact backend on this host, cached per host and config
# ----------------------------------------------------------------------------------------------

AUTO_ROUNDS = 5
CACHE_FILE = "backend_choice.json"


def auto_cache_path() -> Path:
    """``$SBMVTRACK_CACHE_DIR`` or the user's cache dir (``$XDG_CACHE_HOME``, else ~/.cache) / sbmvtrack."""
    root = os.environ.get(CACHE_VAR) or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "sbmvtrack"
    return Path(root) / CACHE_FILE


def _onnxruntime_version() -> str | None:
    try:
        import onnxruntime
    except ImportError:
        return None
    return onnxruntime.__version__


def auto_key_fields(cfg, threads: int) -> dict:
    """What the measured order of the backends depends on: the host, the libraries, the network, threads."""
    identity = json.dumps(dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else repr(cfg), sort_keys=True,
                          default=str)
    return {"cpu": cpu_model(), "cpu_flags": hashlib.sha256(" ".join(sorted(cpu_flags())).encode()).hexdigest()[:16],
            "torch": torch.__version__, "onnxruntime": _onnxruntime_version(),
            "config": hashlib.sha256(identity.encode()).hexdigest()[:16], "threads": threads, "precision": "fp32"}


def auto_key(fields: dict) -> str:
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:24]


def read_auto_cache(path: Path) -> dict:
    """The cached choices (key -> entry); an unreadable or malformed file reads as empty (it is rewritten)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def write_auto_choice(path: Path, key: str, entry: dict) -> None:
    """Add one choice to the cache file (written to a temp file, then renamed onto it)."""
    data = read_auto_cache(path)
    data[key] = entry
    with atomic_open(path, "w") as f:
        f.write(json.dumps(data, indent=1, sort_keys=True))


def _exact_candidates() -> list[str]:
    return [n for n in EXACT_BACKENDS if n != "onnxruntime" or _onnxruntime_version() is not None]


def time_backends(built: dict[str, Backend], inputs, rounds: int = AUTO_ROUNDS) -> dict[str, float]:
    """Median ms per model-only forward of each backend, alternated (after one warm-up each)."""
    with torch.inference_mode():
        times = interleaved({n: (lambda b=b: b(*inputs)) for n, b in built.items()}, rounds, warmup=1)
    return {n: statistics.median(v) for n, v in times.items()}


def _build_auto(model: nn.Module, onnx_path, policy: runtime.ThreadPolicy | None, cache: Path | None) -> Backend:
    start = time.perf_counter()
    net = fuse_for_inference(model)
    inputs = example_inputs(net.cfg)
    with torch.inference_mode():
        threads = _settle_threads(lambda n: lambda: net(*inputs), "fused eager", policy)
    fields = auto_key_fields(net.cfg, torch.get_num_threads())
    key, path = auto_key(fields), cache or auto_cache_path()
    entry = read_auto_cache(path).get(key)
    if isinstance(entry, dict) and entry.get("backend") in _exact_candidates():
        backend = _build_one(model, entry["backend"], "fp32", True, None, onnx_path, None, None)
        backend.auto = {"backend": entry["backend"], "reused": True, "ms_per_frame": entry.get("ms_per_frame"),
                        "measured_at": entry.get("measured_at"), "cache": str(path), "key": key}
    else:
        built = {n: _build_one(model, n, "fp32", True, None, onnx_path, None, None) for n in _exact_candidates()}
        ms = time_backends(built, inputs)
        chosen = min(ms, key=ms.__getitem__)
        entry = {"backend": chosen, "ms_per_frame": {n: round(v, 3) for n, v in ms.items()}, "fields": fields,
                 "measured_at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
        backend = built[chosen]
        backend.auto = {"backend": chosen, "reused": False, "ms_per_frame": entry["ms_per_frame"],
                        "measured_at": entry["measured_at"], "cache": str(path), "key": key}
        try:
            write_auto_choice(path, key, entry)
        except OSError as err:  # a read-only home still tracks; the next build measures again
            backend.auto["cache_error"] = str(err)
    backend.threads_choice = threads
    backend.setup_s = time.perf_counter() - start
    return backend


def build_backend(model: nn.Module, name: str = "eager", precision: str = "fp32", fuse: bool = True,
                  channels_last: bool | None = None, onnx_path: str | Path | None = None,
                  threads: int | None = None, policy: runtime.ThreadPolicy | None = None,
                  cache: str | Path | None = None) -> Backend:
    """Wrap a loaded (eval-mode, unfused) tracking network in a backend; ``model`` itself is not changed.

    ``channels_last`` defaults to on for bf16 (oneDNN's bf16 convs want it) and off for fp32 (see the
    README benchmark section). ``onnx_path``: where the onnxruntime backend writes its export (default:
    a temporary file). ``threads``: the onnxruntime session's threads (default: torch's). ``policy``: the
    process's thread policy (:func:`sbmvtrack.foundation.runtime.apply_policy`); where it leaves the count open, the
    build measures it (module docstring) and reports the choice in ``threads_choice``, to be handed to
    later builds as ``policy.after(choice)``. None (a library caller): the count in force is kept.
    ``cache``: the auto choice file (default :func:`auto_cache_path`).
    """
    if name not in BACKENDS:
        raise BackendError(f"unknown backend '{name}' (known: {', '.join(BACKENDS)})")
    if precision not in PRECISIONS:
        raise BackendError(f"unknown precision '{precision}' (known: {', '.join(PRECISIONS)})")
    if precision == "bf16" and name in ("onnxruntime", "auto"):
        raise BackendError(f"precision bf16 refused: backend '{name}' runs the exact fp32 network only")
    device = next(model.parameters()).device
    if device.type != "cpu" and (name in ("onnxruntime", "auto") or precision == "bf16"):
        raise BackendError(f"backend '{name}' with precision {precision} runs on the CPU only (model on {device})")
    if not fuse and (name != "eager" or precision != "fp32"):
        raise BackendError("the unfused training graph runs only as backend 'eager' in fp32")
    if name == "auto":
        return _build_auto(model, onnx_path, policy, Path(cache) if cache else None).eval()
    return _build_one(model, name, precision, fuse, channels_last, onnx_path, threads, policy)


def _build_one(model: nn.Module, name: str, precision: str, fuse: bool, channels_last: bool | None,
               onnx_path: str | Path | None, threads: int | None, policy: runtime.ThreadPolicy | None) -> Backend:
    start = time.perf_counter()
    channels_last = precision == "bf16" if channels_last is None else channels_last
    info: dict = {}
    net = fuse_for_inference(model, channels_last=channels_last, precision=precision) if fuse else model.eval()
    inputs = example_inputs(net.cfg)
    if name == "onnxruntime":
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(onnx_path) if onnx_path else Path(tmp) / "sbmvtrack.onnx"
            export_onnx(net, path)
            if threads is None:
                sessions: dict[int, OnnxRuntimeBackend] = {}

                def session_at(n: int) -> Callable[[], object]:
                    sessions[n] = OnnxRuntimeBackend(net, path, n)
                    return lambda: sessions[n](*inputs)

                choice = _settle_threads(session_at, "onnxruntime", policy)
                backend: Backend = sessions.get(choice["threads"]) or OnnxRuntimeBackend(net, path,
                                                                                         choice["threads"])
            else:
                choice = {"threads": threads, "from": "onnxruntime session threads given by the caller"}
                backend = OnnxRuntimeBackend(net, path, threads)
    else:
        with torch.inference_mode():
            choice = _settle_threads(lambda n: lambda: net(*inputs), "fused eager" if fuse else "unfused eager",
                                     policy)
        if precision == "bf16":
            info = check_bf16(net, fuse_for_inference(model))
        if name == "eager":
            backend = EagerBackend(net, precision)
        else:
            backend = CompileBackend(net, precision)
            with torch.inference_mode():
                backend(*inputs)  # compiles now, for the tracker's shapes and the chosen thread count
    backend.setup_s = time.perf_counter() - start
    backend.precision_check = info
    backend.threads_choice = choice
    return backend.eval()
