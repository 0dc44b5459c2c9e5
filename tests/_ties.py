"""Layer-by-layer spike comparison of two float32 networks, for the tests only.

Two correct float32 implementations of one network (eager and fused, PyTorch and ONNX Runtime, one
CPU's kernels and another's) differ by ulps; a pre-activation within those ulps of a rounding boundary
(x.5) rounds the other way, and run end to end, that one flip changes every later layer's input: a
cascade whose size depends on the CPU, not on the code. So every neuron of the candidate is fed the
*reference's* spikes (its own are recorded, then replaced by the reference's before the next layer
sees them), and each neuron is judged on its own:

- its input must equal the reference's input to ``INPUT_TOL`` (ulp noise; a wrong fold or weight is
  orders of magnitude more),
- it may round the other way only where the reference pre-activation is a genuine tie, within
  ``TIE_EPS`` of x.5 (``INPUT_TOL`` < ``TIE_EPS``, so no other element can flip), and
- ties are rare (``tie_fraction``; the tests bound it), so the allowance cannot hide a real change.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from sbmvtrack.models.fuse import FusedNILIF
from sbmvtrack.models.neuron import NILIF

TIE_EPS = 1e-4  # a reference pre-activation this close to x.5 may round either way
# Largest |candidate - reference| of a neuron's input, relative to max(1, |input|): inside the rounding
# range [-0.5, D + 0.5] (D = 4) that is < 4.5 * INPUT_TOL < TIE_EPS. Measured: 4.4e-6 (fused, ONNX Runtime;
# AVX2 and the lower dispatch level alike).
INPUT_TOL = 2e-5
# Ties are a property of the reference alone: about 2 * TIE_EPS of the elements inside the rounding range
# (measured 1.1e-4 of all), far below this bound unless TIE_EPS grows into an allowance for real changes.
MAX_TIE_FRACTION = 1e-3


@dataclass
class Tap:
    """One neuron's integer activations k (0..D) and its input, flattened, as one network computed them."""

    k: Tensor
    input: Tensor
    levels: int
    timesteps: int
    leak: float


@dataclass
class LayerAgreement:
    neurons: int
    elements: int  # integer activations compared
    flips: int  # of them, how many differ from the reference
    ties: int  # reference pre-activations within TIE_EPS of x.5
    max_input_diff: float  # largest input difference, relative to max(1, |input|)
    untied_flips: dict[str, int] = field(default_factory=dict)  # flips away from any tie: must be empty
    silent_neurons: list[str] = field(default_factory=list)  # never fire in the reference
    by_neuron: dict[str, tuple[int, int]] = field(default_factory=dict)  # name -> (flips, elements)

    @property
    def tie_fraction(self) -> float:
        return self.ties / max(self.elements, 1)


def assert_layerwise_equal(a: LayerAgreement) -> None:
    """The candidate is the reference up to float rounding: no flip but at a tie, inputs equal to ulp noise."""
    assert a.neurons > 0 and a.silent_neurons == [], "every neuron must fire for the comparison to mean anything"
    assert a.max_input_diff < INPUT_TOL, f"a neuron's input differs by {a.max_input_diff:.3g} (relative)"
    assert a.untied_flips == {}, f"flips away from any tie (at most {TIE_EPS} from x.5): {a.untied_flips}"
    assert a.tie_fraction < MAX_TIE_FRACTION, a.tie_fraction


def _integers(module: NILIF, out) -> Tensor:
    if isinstance(module, FusedNILIF):
        return out.detach().float()
    return torch.round(out.detach().float() * module.levels)


def _neurons(model: nn.Module) -> dict[str, NILIF]:
    return {n: m for n, m in model.named_modules() if isinstance(m, NILIF)}


def _tap(module: NILIF, x: Tensor, k: Tensor) -> Tap:
    return Tap(k.reshape(-1).clone(), x.detach().float().reshape(-1).clone(), module.levels, module.timesteps,
               module.leak)


@torch.no_grad()
def reference_taps(model: nn.Module, inputs: tuple[Tensor, ...]) -> tuple[dict[str, Tap], dict]:
    """(every neuron's tap, the output dict) of one eval-mode forward of the reference."""
    taps: dict[str, Tap] = {}
    handles = [m.register_forward_hook(lambda mod, i, o, n=n: taps.__setitem__(n, _tap(mod, i[0], _integers(mod, o))))
               for n, m in _neurons(model).items()]
    try:
        out = model.eval()(*inputs)
    finally:
        for h in handles:
            h.remove()
    return taps, out


def _as_output(module: NILIF, own: Tensor, k_ref: Tensor) -> Tensor:
    """The reference's integers in the form ``module`` emits them (k or k/D; its dtype and memory format)."""
    out = torch.empty_like(own)
    out.copy_(k_ref.reshape(own.shape) if isinstance(module, FusedNILIF) else k_ref.reshape(own.shape) / module.levels)
    return out


@torch.no_grad()
def fed_taps(model: nn.Module, inputs: tuple[Tensor, ...], reference: dict[str, Tap]) -> tuple[dict[str, Tap], dict]:
    """Every neuron's own tap, each neuron fed the reference's spikes; and the output dict of that run."""
    taps: dict[str, Tap] = {}

    def hook(mod, i, o, n):
        taps[n] = _tap(mod, i[0], _integers(mod, o))
        return _as_output(mod, o, reference[n].k)

    neurons = _neurons(model)
    if set(neurons) != set(reference):
        raise ValueError(f"the networks have different neurons: {sorted(set(neurons) ^ set(reference))[:5]}")
    handles = [m.register_forward_hook(lambda mod, i, o, n=n: hook(mod, i, o, n)) for n, m in neurons.items()]
    try:
        out = model.eval()(*inputs)
    finally:
        for h in handles:
            h.remove()
    return taps, out


def _membranes(tap: Tap) -> Tensor:
    """The reference's pre-activations U (T, N): the input itself at T = 1, else the NI-LIF recursion."""
    steps = tap.input.double().reshape(tap.timesteps, -1)
    if tap.timesteps == 1:
        return steps
    k = tap.k.double().reshape(tap.timesteps, -1)
    membrane = torch.zeros_like(steps[0])
    out = []
    for t in range(tap.timesteps):
        u = membrane + steps[t]
        out.append(u)
        membrane = tap.leak * (u - k[t])
    return torch.stack(out)


def agreement(reference: dict[str, Tap], got: dict[str, Tap]) -> LayerAgreement:
    """Compare neuron by neuron (see the module docstring)."""
    if set(reference) != set(got):
        raise ValueError(f"the networks have different neurons: {sorted(set(reference) ^ set(got))[:5]}")
    result = LayerAgreement(len(reference), 0, 0, 0, 0.0)
    for name, ref in reference.items():
        mine = got[name]
        if ref.k.shape != mine.k.shape:
            raise ValueError(f"neuron '{name}': shapes differ ({tuple(ref.k.shape)} vs {tuple(mine.k.shape)})")
        u = _membranes(ref)
        # Ties inside the clip range only: beyond it both sides clip to 0 or D.
        tied = ((u - torch.floor(u) - 0.5).abs() < TIE_EPS) & (u > -0.5) & (u < ref.levels + 0.5)
        # At T > 1 a flip moves the membrane of that element's later steps: tied at any step counts.
        tied = tied.any(0, keepdim=True).expand_as(u).reshape(-1)
        differ = ref.k != mine.k
        result.elements += ref.k.numel()
        result.flips += int(differ.sum())
        result.by_neuron[name] = (int(differ.sum()), ref.k.numel())
        result.ties += int(tied.sum())
        untied = int((differ & ~tied).sum())
        if untied:
            result.untied_flips[name] = untied
        diff = (mine.input.double() - ref.input.double()).abs() / ref.input.double().abs().clamp(min=1.0)
        result.max_input_diff = max(result.max_input_diff, float(diff.max()))
        if not bool((ref.k > 0).any()):
            result.silent_neurons.append(name)
    return result


def compare_fed(reference: nn.Module, candidate: nn.Module, inputs: tuple[Tensor, ...]
                ) -> tuple[LayerAgreement, dict, dict]:
    """(agreement, reference outputs, candidate outputs): the candidate runs fed the reference's spikes."""
    ref_taps, ref_out = reference_taps(reference, inputs)
    got_taps, got_out = fed_taps(candidate, inputs, ref_taps)
    return agreement(ref_taps, got_taps), ref_out, got_out


class _FedGraph(nn.Module):
    """(z1, z2, x, reference k of each neuron) -> (maps, each neuron's own k, each neuron's input), for ONNX."""

    def __init__(self, fused: nn.Module, names: list[str]) -> None:
        super().__init__()
        self.fused = fused
        self.names = names

    def forward(self, z1: Tensor, z2: Tensor, x: Tensor, *k_ref: Tensor) -> tuple[Tensor, ...]:
        modules = dict(self.fused.named_modules())
        own: dict[str, tuple[Tensor, Tensor]] = {}

        def hook(mod, i, o, n, k):
            own[n] = (o, i[0])
            return k.reshape(o.shape).to(o.dtype)

        handles = [modules[n].register_forward_hook(lambda mod, i, o, n=n, k=k: hook(mod, i, o, n, k))
                   for n, k in zip(self.names, k_ref, strict=True)]
        try:
            out = self.fused(z1, z2, x)
        finally:
            for h in handles:
                h.remove()
        return (out["score_map"], out["size_map"], out["offset_map"],
                *(own[n][0] for n in self.names), *(own[n][1] for n in self.names))


def onnxruntime_fed_taps(fused: nn.Module, inputs: tuple[Tensor, ...], reference: dict[str, Tap]
                         ) -> tuple[dict[str, Tap], dict[str, Tensor]]:
    """:func:`fed_taps` for the fused network exported to ONNX and run by ONNX Runtime (1 thread).

    The graph takes every neuron's reference spikes as inputs, and its Round/Clip outputs and the
    neurons' inputs are graph outputs; the export is the exporter `sbmvtrack export` uses (TorchScript).
    """
    import onnxruntime as ort

    neurons = _neurons(fused)
    names = list(neurons)
    shapes: dict[str, torch.Size] = {}
    handles = [neurons[n].register_forward_hook(lambda mod, i, o, n=n: shapes.__setitem__(n, o.shape)) for n in names]
    try:
        with torch.no_grad():
            fused(*inputs)
    finally:
        for h in handles:
            h.remove()
    k_ref = tuple(reference[n].k.reshape(shapes[n]) for n in names)
    in_names = ["z1", "z2", "x", *(f"kref:{n}" for n in names)]
    out_names = ["score_map", "size_map", "offset_map", *(f"k:{n}" for n in names), *(f"u:{n}" for n in names)]
    buffer = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
        torch.onnx.export(_FedGraph(fused, names).eval(), (*inputs, *k_ref), buffer, dynamo=False, opset_version=17,
                          input_names=in_names, output_names=out_names, do_constant_folding=True)
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(buffer.getvalue(), options, providers=["CPUExecutionProvider"])
    feeds = dict(zip(in_names, (t.contiguous().numpy() for t in (*inputs, *k_ref)), strict=True))
    values = dict(zip(out_names, (torch.from_numpy(v) for v in session.run(out_names, feeds)), strict=True))
    taps = {n: Tap(values[f"k:{n}"].float().reshape(-1), values[f"u:{n}"].float().reshape(-1), m.levels,
                   m.timesteps, m.leak) for n, m in neurons.items()}
    return taps, {k: values[k] for k in ("score_map", "size_map", "offset_map")}
