"""Inference backends for `sbmvtrack track / test / profile`: eager, compile and onnxruntime.

Every backend runs the network of :func:`sbmvtrack.models.fuse.fuse_for_inference` (BN folded, fused
NI-LIF, copy-free attention) and is called like the network: ``backend(z1, z2, x)`` returns a dict
with ``score_map``, ``size_map``, ``offset_map`` (fp32 torch tensors) and ``pred_boxes``.

- ``eager``: the fused network in PyTorch eager mode (``fuse=False`` keeps the training graph, the
  baseline every speed-up is measured against).
- ``compile``: ``torch.compile`` of the fused network (inductor, weights frozen); compiled at build
  time on inputs of the tracker's shapes, and the compile time is reported apart (``setup_s``).
- ``onnxruntime``: the fused network exported to ONNX (:mod:`sbmvtrack.export`), run by ONNX Runtime's
  CPU provider with as many intra-op threads as torch uses.

Precision: ``fp32`` (default) or ``bf16`` (spike-fed convs in bf16, NI-LIF rounding and everything else
in fp32; see fuse.py). bf16 is only accepted where the CPU reports AMX-BF16 or AVX512-BF16 (the
``/proc/cpuinfo`` flags) and where a side-by-side timing at build measures it faster than fp32;
otherwise :class:`BackendError` says why. bf16 changes the network's rounding, so its outputs are not
the fp32 network's (the README's benchmark section gives the flip rate measured on the tiny config).

Firing rates: only the eager backend runs the PyTorch neurons, so only it can feed the spike recorder
(``records_rates``); the online tracker records no rates with the other two.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import torch
from torch import Tensor, nn

from sbmvtrack.models.fuse import fuse_for_inference
from sbmvtrack.models.head import decode_boxes
from sbmvtrack.models.neuron import NILIF
from sbmvtrack.tracking.backend_options import BACKENDS, PRECISIONS

MAP_KEYS = ("score_map", "size_map", "offset_map")


class BackendError(RuntimeError):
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


class InferenceNet(nn.Module):
    """(z1, z2, x) -> (score_map, size_map, offset_map): the part of the network a backend runs.

    ``with_spikes``: every neuron's integer activation follows the maps as an output, in
    ``neuron_names`` order (the export's parity check; not for tracking).
    """

    def __init__(self, model: nn.Module, with_spikes: bool = False) -> None:
        super().__init__()
        self.model = model
        self.with_spikes = with_spikes
        self.neuron_names = [n for n, m in model.named_modules() if isinstance(m, NILIF)] if with_spikes else []

    def forward(self, z1: Tensor, z2: Tensor, x: Tensor) -> tuple[Tensor, ...]:
        if not self.with_spikes:
            out = self.model(z1, z2, x)
            return tuple(out[k].float() for k in MAP_KEYS)
        modules = dict(self.model.named_modules())
        spikes: dict[str, Tensor] = {}
        handles = [modules[n].register_forward_hook(lambda m, i, o, n=n: spikes.setdefault(n, o))
                   for n in self.neuron_names]
        try:
            out = self.model(z1, z2, x)
        finally:
            for h in handles:
                h.remove()
        return tuple(out[k].float() for k in MAP_KEYS) + tuple(spikes[n].float() for n in self.neuron_names)


def _with_boxes(score: Tensor, size: Tensor, offset: Tensor) -> dict[str, Tensor]:
    return {"score_map": score, "size_map": size, "offset_map": offset,
            "pred_boxes": decode_boxes(score, size, offset)}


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

    @property
    def network(self) -> nn.Module:
        """The torch network behind the backend (its module names are the layer table's)."""
        return self.model

    def describe(self) -> dict:
        return {"backend": self.name, "precision": self.precision, "setup_s": self.setup_s,
                "fused": bool(getattr(self.model, "fused_for_inference", False)),
                "channels_last": bool(getattr(self.model, "channels_last", False))}


class EagerBackend(Backend):
    name = "eager"
    records_rates = True

    def forward(self, z1: Tensor, z2: Tensor, x: Tensor) -> dict[str, Tensor]:
        out = self.model(z1, z2, x)
        return _with_boxes(*(out[k].float() for k in MAP_KEYS))


class CompileBackend(Backend):
    name = "compile"

    def __init__(self, model: nn.Module, precision: str = "fp32") -> None:
        super().__init__(model, precision)
        # Frozen weights let inductor constant-fold them and pre-pack the conv weights (inference only).
        self.compiled = torch.compile(InferenceNet(model), dynamic=False, options={"freezing": True})

    def forward(self, z1: Tensor, z2: Tensor, x: Tensor) -> dict[str, Tensor]:
        return _with_boxes(*self.compiled(z1, z2, x))


class OnnxRuntimeBackend(Backend):
    name = "onnxruntime"

    def __init__(self, model: nn.Module, onnx_path: str | Path, threads: int | None = None) -> None:
        super().__init__(model, "fp32")
        try:
            import onnxruntime as ort
        except ImportError as err:
            raise BackendError("backend 'onnxruntime' needs the onnx extra: pip install -e '.[onnx]'") from err
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or torch.get_num_threads()
        options.inter_op_num_threads = 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.session = ort.InferenceSession(str(onnx_path), options, providers=["CPUExecutionProvider"])
        self.input_names = [i.name for i in self.session.get_inputs()]
        self.output_names = [o.name for o in self.session.get_outputs()]

    def forward(self, z1: Tensor, z2: Tensor, x: Tensor) -> dict[str, Tensor]:
        feeds = {name: t.detach().cpu().float().contiguous().numpy() for name, t in zip(self.input_names, (z1, z2, x),
                                                                                        strict=True)}
        outs = dict(zip(self.output_names, self.session.run(self.output_names, feeds), strict=True))
        return _with_boxes(*(torch.from_numpy(outs[k]) for k in MAP_KEYS))


def example_inputs(cfg, batch: int = 1, seed: int = 0) -> tuple[Tensor, Tensor, Tensor]:
    g = torch.Generator().manual_seed(seed)
    t, s = cfg.template_size, cfg.search_size
    return tuple(torch.randn(batch, 3, n, n, generator=g) for n in (t, t, s))  # type: ignore[return-value]


def _best_ms(first, second, runs: int = 7) -> tuple[float, float]:
    """Best-of-``runs`` ms of two calls timed alternately: on a shared machine the best run of each is
    the least disturbed one, and alternating exposes both to the same load."""
    first()
    second()
    best = [float("inf"), float("inf")]
    for _ in range(runs):
        for i, fn in enumerate((first, second)):
            t0 = time.perf_counter()
            fn()
            best[i] = min(best[i], (time.perf_counter() - t0) * 1e3)
    return best[0], best[1]


def check_bf16(model: nn.Module, fp32_model: nn.Module, runs: int = 7) -> dict:
    """Refuse bf16 unless the CPU reports a bf16 matrix unit and the bf16 network is measured faster."""
    hardware = bf16_hardware()
    if not hardware:
        raise BackendError("precision bf16 refused: this CPU reports neither AMX-BF16 nor AVX512-BF16 "
                           "(/proc/cpuinfo flags amx_bf16, avx512_bf16); bf16 would run emulated and slower")
    inputs = example_inputs(model.cfg)
    with torch.inference_mode():
        fp32_ms, bf16_ms = _best_ms(lambda: fp32_model(*inputs), lambda: model(*inputs), runs)
    if bf16_ms >= fp32_ms:
        raise BackendError(f"precision bf16 refused: measured {bf16_ms:.1f} ms per forward against {fp32_ms:.1f} ms "
                           f"in fp32 on this CPU ({', '.join(hardware)}, {torch.get_num_threads()} threads)")
    return {"bf16_hardware": hardware, "bf16_ms": bf16_ms, "fp32_ms": fp32_ms}


def build_backend(model: nn.Module, name: str = "eager", precision: str = "fp32", fuse: bool = True,
                  channels_last: bool | None = None, onnx_path: str | Path | None = None,
                  threads: int | None = None) -> Backend:
    """Wrap a loaded (eval-mode, unfused) tracking network in a backend; ``model`` itself is not changed.

    ``channels_last`` defaults to on for bf16 (oneDNN's bf16 convs want it) and off for fp32 (see the
    README benchmark section). ``onnx_path``: where the onnxruntime backend writes its export (default:
    a temporary file).
    """
    if name not in BACKENDS:
        raise BackendError(f"unknown backend '{name}' (known: {', '.join(BACKENDS)})")
    if precision not in PRECISIONS:
        raise BackendError(f"unknown precision '{precision}' (known: {', '.join(PRECISIONS)})")
    if precision == "bf16" and name == "onnxruntime":
        raise BackendError("precision bf16 refused: the onnxruntime backend runs the fp32 export only")
    device = next(model.parameters()).device
    if device.type != "cpu" and (name == "onnxruntime" or precision == "bf16"):
        raise BackendError(f"backend '{name}' with precision {precision} runs on the CPU only (model on {device})")
    if not fuse and (name != "eager" or precision != "fp32"):
        raise BackendError("the unfused training graph runs only as backend 'eager' in fp32")
    start = time.perf_counter()
    channels_last = precision == "bf16" if channels_last is None else channels_last
    info: dict = {}
    net = fuse_for_inference(model, channels_last=channels_last, precision=precision) if fuse else model.eval()
    if precision == "bf16":
        info = check_bf16(net, fuse_for_inference(model))
    if name == "eager":
        backend: Backend = EagerBackend(net, precision)
    elif name == "compile":
        backend = CompileBackend(net, precision)
        with torch.inference_mode():
            backend(*example_inputs(net.cfg))  # compiles now, for the tracker's shapes
    else:
        from .onnx_graph import export_onnx

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(onnx_path) if onnx_path else Path(tmp) / "sbmvtrack.onnx"
            export_onnx(net, path)
            backend = OnnxRuntimeBackend(net, path, threads)
    backend.setup_s = time.perf_counter() - start
    backend.precision_check = info
    return backend.eval()
