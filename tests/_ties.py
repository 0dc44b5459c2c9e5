"""Layer-by-layer spike comparison of two float32 networks, for the tests only.

Two correct float32 implementations of one network (eager and fused, PyTorch and ONNX Runtime, one
CPU's kernels and another's) differ by ulps; a pre-activation within those ulps of a rounding boundary
(x.5) rounds the other way, and run end to end, that one flip changes every later layer's input: a
cascade whose size depends on the CPU, not on the code (measured on the calibrated tiny network: one
flip moves the output maps by up to 0.4). So the networks are compared one neuron at a time, each fed
the other network's spikes:

- :func:`compare_fed`: the candidate's neurons are fed the *reference's* spikes (its own are recorded,
  then replaced before the next layer sees them);
- :func:`verify_spikes`: the reference is fed the spikes a black box (ONNX Runtime) computed end to
  end, which checks the black box's own run, layer by layer, along its own trajectory.

Either way each neuron is judged on its own: it may round the other way only where the pre-activation is a
genuine tie, within ``TIE_EPS`` of x.5; its input (where both sides expose it) must agree to ``INPUT_TOL``;
and ties must stay rare (``MAX_TIE_FRACTION``), so the allowance cannot hide a real change.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from sbmvtrack.models.fuse import FusedNILIF
from sbmvtrack.models.neuron import NILIF, integrate

TIE_EPS = 1e-4  # a pre-activation this close to x.5 may round either way
# Largest |candidate - reference| of a neuron's input, relative to max(1, |input|): between the first and
# the last boundary (0.5 .. D - 0.5, D = 4) that is < D * INPUT_TOL < TIE_EPS. Measured: 4.4e-6 (fused against
# unfused, on AVX2 and at the lower dispatch level of tests/dispatch.py alike).
INPUT_TOL = 2e-5
# Ties are a property of the pre-activations alone: about 2 * TIE_EPS of the elements inside the rounding
# range (measured 1.1e-4 of all), far below this bound unless TIE_EPS grows into an allowance for real changes.
MAX_TIE_FRACTION = 1e-3


@dataclass
class Tap:
    """One neuron's integer activations k (0..D) and (where known) its input, flattened."""

    k: Tensor
    input: Tensor | None
    levels: int
    timesteps: int
    leak: float


@dataclass
class LayerAgreement:
    neurons: int
    elements: int  # integer activations compared
    flips: int  # of them, how many differ
    ties: int  # pre-activations within TIE_EPS of x.5
    max_input_diff: float  # largest input difference, relative to max(1, |input|) (0 where one side has none)
    untied_flips: dict[str, int] = field(default_factory=dict)  # flips away from any tie: must be empty
    silent_neurons: list[str] = field(default_factory=list)  # never fire (the comparison would miss them)
    by_neuron: dict[str, tuple[int, int]] = field(default_factory=dict)  # name -> (flips, elements)

    @property
    def tie_fraction(self) -> float:
        return self.ties / max(self.elements, 1)


def assert_layerwise_equal(a: LayerAgreement) -> None:
    """The two runs are one network up to float rounding: no flip but at a tie, inputs equal to ulp noise."""
    assert a.neurons > 0 and a.silent_neurons == [], "every neuron must fire for the comparison to mean anything"
    assert a.max_input_diff < INPUT_TOL, f"a neuron's input differs by {a.max_input_diff:.3g} (relative)"
    assert a.untied_flips == {}, f"flips away from any tie (at most {TIE_EPS} from x.5): {a.untied_flips}"
    assert a.tie_fraction < MAX_TIE_FRACTION, a.tie_fraction


def _integers(module: NILIF, out: Tensor) -> Tensor:
    if isinstance(module, FusedNILIF):
        return out.detach().float()
    return torch.round(out.detach().float() * module.levels)


def _neurons(model: nn.Module) -> dict[str, NILIF]:
    return {n: m for n, m in model.named_modules() if isinstance(m, NILIF)}


def _tap(module: NILIF, k: Tensor, x: Tensor | None) -> Tap:
    return Tap(k.reshape(-1).float().clone(), None if x is None else x.detach().float().reshape(-1).clone(),
               module.levels, module.timesteps, module.leak)


@torch.no_grad()
def reference_taps(model: nn.Module, inputs: tuple[Tensor, ...]) -> tuple[dict[str, Tap], dict]:
    """(every neuron's tap, the output dict) of one eval-mode forward."""
    taps: dict[str, Tap] = {}

    def hook(mod, i, o, n):
        taps[n] = _tap(mod, _integers(mod, o), i[0])

    return taps, _run_hooked(model, inputs, _neurons(model), hook)


def _run_hooked(model: nn.Module, inputs: tuple[Tensor, ...], neurons: dict[str, NILIF], hook) -> dict:
    """One eval-mode forward with ``hook(module, inputs, output, name)`` on every neuron; its outputs."""
    handles = [m.register_forward_hook(lambda mod, i, o, n=n: hook(mod, i, o, n)) for n, m in neurons.items()]
    try:
        return model.eval()(*inputs)
    finally:
        for h in handles:
            h.remove()


def _as_output(module: NILIF, own: Tensor, k: Tensor) -> Tensor:
    """Integers ``k`` in the form ``module`` emits them (k or k/D; its dtype and memory format)."""
    out = torch.empty_like(own)
    out.copy_(k.reshape(own.shape) if isinstance(module, FusedNILIF) else k.reshape(own.shape) / module.levels)
    return out


@torch.no_grad()
def fed_taps(model: nn.Module, inputs: tuple[Tensor, ...], feed: dict[str, Tap]) -> tuple[dict[str, Tap], dict]:
    """Every neuron's own tap, each neuron's output replaced by ``feed``'s spikes; and the outputs of that run."""
    neurons = _neurons(model)
    if set(neurons) != set(feed):
        raise ValueError(f"the networks have different neurons: {sorted(set(neurons) ^ set(feed))[:5]}")
    taps: dict[str, Tap] = {}

    def hook(mod, i, o, n):
        taps[n] = _tap(mod, _integers(mod, o), i[0])
        return _as_output(mod, o, feed[n].k)

    return taps, _run_hooked(model, inputs, neurons, hook)


def _membranes(tap: Tap) -> Tensor:
    """Pre-activations U (T, N): the input itself at T = 1, else the neuron's recursion replaying ``tap``'s k."""
    steps = tap.input.double()
    if tap.timesteps == 1:
        return steps.reshape(1, -1)
    recorded = iter(tap.k.double().reshape(tap.timesteps, -1))
    membranes: list[Tensor] = []

    def replay(u: Tensor) -> Tensor:  # the spikes the neuron emitted, not a rounding of its own
        membranes.append(u)
        return next(recorded)

    integrate(steps, tap.timesteps, tap.leak, replay)
    return torch.stack(membranes)


def tie_mask(tap: Tap) -> Tensor:
    """Which elements of ``tap`` are genuine ties (flattened like ``tap.k``)."""
    u = _membranes(tap)
    # The boundaries 0.5 .. D - 0.5 only: at -0.5 and D + 0.5 both sides clip to 0 or D.
    tied = ((u - torch.floor(u) - 0.5).abs() < TIE_EPS) & (u > 0) & (u < tap.levels)
    # At T > 1 a flip moves the membrane of that element's later steps: tied at any step counts.
    return tied.any(0, keepdim=True).expand_as(u).reshape(-1)


def agreement(reference: dict[str, Tap], got: dict[str, Tap]) -> LayerAgreement:
    """Compare neuron by neuron; ties are those of ``reference``'s pre-activations."""
    if set(reference) != set(got):
        raise ValueError(f"the networks have different neurons: {sorted(set(reference) ^ set(got))[:5]}")
    result = LayerAgreement(len(reference), 0, 0, 0, 0.0)
    for name, ref in reference.items():
        mine = got[name]
        if ref.k.shape != mine.k.shape:
            raise ValueError(f"neuron '{name}': shapes differ ({tuple(ref.k.shape)} vs {tuple(mine.k.shape)})")
        tied = tie_mask(ref)
        differ = ref.k != mine.k
        flips = int(differ.sum())
        result.elements += ref.k.numel()
        result.flips += flips
        result.ties += int(tied.sum())
        result.by_neuron[name] = (flips, ref.k.numel())
        untied = int((differ & ~tied).sum())
        if untied:
            result.untied_flips[name] = untied
        if mine.input is not None:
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


def verify_spikes(reference: nn.Module, inputs: tuple[Tensor, ...], spikes: dict[str, Tensor]
                  ) -> tuple[LayerAgreement, dict]:
    """Check a black box's end-to-end spikes (name -> integers k) against ``reference`` fed those spikes.

    Each neuron of ``reference`` sees what the black box's previous layers emitted, so a black box that
    computes the reference's network rounds like it but at ties, at every layer. Returns the agreement and
    the reference's outputs of the fed run: the maps the black box must have produced from those spikes.
    """
    neurons = _neurons(reference)
    feed = {n: _tap(m, spikes[n], None) for n, m in neurons.items() if n in spikes}
    own, out = fed_taps(reference, inputs, feed)
    return agreement(own, feed), out


@torch.no_grad()
def one_tie_explains(net: nn.Module, inputs: tuple[Tensor, ...], maps: dict[str, Tensor], atol: float = 1e-5
                     ) -> tuple[str, int] | None:
    """The tie of ``net``'s run that, rounded the other way, gives ``maps`` (neuron, element); else None.

    For a black box that exposes no spikes (the compiled backend): where its maps differ from ``net``'s,
    a correct one differs by a tie that its kernels rounded the other way. T = 1 (no membrane to replay).
    """
    taps, _ = reference_taps(net, inputs)
    assert all(t.timesteps == 1 for t in taps.values())
    neurons = _neurons(net)
    for name, tap in taps.items():
        u = _membranes(tap).reshape(-1)
        for i in torch.nonzero(tie_mask(tap)).flatten().tolist():
            k = tap.k.clone()
            k[i] = torch.floor(u[i]) + (1.0 if k[i] <= torch.floor(u[i]) else 0.0)  # the other side of x.5

            def flip(mod, args, o, k=k):
                return _as_output(mod, o, k)

            handle = neurons[name].register_forward_hook(flip)
            try:
                out = net(*inputs)
            finally:
                handle.remove()
            if all(torch.allclose(out[key].float(), maps[key].float(), atol=atol) for key in maps):
                return name, i
    return None
