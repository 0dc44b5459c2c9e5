"""NI-LIF: the normalized integer leaky integrate-and-fire neuron (paper Eqs. 1-3).

Training ("integer mode") emits S = clip(round(U), 0, D) / D with a straight-through gradient inside
[0, D]. Inference can instead emit the equivalent binary spike train ("spike mode"): an integer
activation k becomes k spikes out of D slots, and the following synaptic layer accumulates over the
binary train (see layers.py). In exact arithmetic both modes give the same network output; in fp32 the
two sum in a different order, so a membrane within ~1e-7 of a rounding boundary (x.5) can round the
other way, and the changed spike feeds every later layer. Measured on the demo's trained tiny model over
the 177 ground-truth search crops of the synthetic test split (benchmarks/spike_train_flips.py): 11
frames had any flip, 0.15 % of all spike values differed, 4 frames moved the box by more than 0.5 px
(at most 3.4 px in the 128-px crop). Integer mode (the tracker's default) is the reference; spike mode
shows the spike-driven computation and is exact only up to these boundary flips.

With T > 1 timesteps the input is expected as (T*B, ...) and the membrane follows
U[t] = H[t-1] + X[t], H[t] = beta * (U[t] - S[t] * D); at T = 1 no membrane carries over and the
neuron is exactly the quantizer.

Precision: the membrane, the rounding and the clip always run in fp32, also under autocast (bf16 /
fp16 training), and the output goes back in the input's dtype. k / D is exact in bf16 and fp16 for
D = 4, so the cast loses nothing; what fp32 buys is a membrane that does not round off across
timesteps (T > 1) and a quantizer decision that does not depend on the autocast dtype. For T = 1 a
bf16 input rounds to the same integer in either dtype: the spikes that still differ between bf16 and
fp32 evaluation come from the bf16 convolutions before the neuron (tests/models/test_neuron.py measures
the flip rate).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn


class SpikeTrain:
    """Binary spikes of shape (D, *activation_shape); their sum over D divided by D is the activation."""

    __slots__ = ("spikes", "levels")

    def __init__(self, spikes: Tensor, levels: int) -> None:
        self.spikes = spikes
        self.levels = levels

    def to_dense(self) -> Tensor:
        return self.spikes.sum(0) / self.levels

    @property
    def shape(self) -> torch.Size:
        return self.spikes.shape[1:]


class _RoundClipSTE(torch.autograd.Function):
    """clip(round(u), 0, D) forward; identity gradient where 0 <= u <= D, zero elsewhere."""

    @staticmethod
    def forward(ctx, u: Tensor, levels: int) -> Tensor:  # type: ignore[override]
        # Only the pass-through mask is kept for backward: 1 byte per element instead of the membrane.
        ctx.save_for_backward((u >= 0) & (u <= levels))
        return torch.clamp(torch.round(u), 0, levels)  # torch.round: half to even, as the reference

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, None]:  # type: ignore[override]
        (inside,) = ctx.saved_tensors
        return grad * inside.to(grad.dtype), None


def quantize(u: Tensor, levels: int) -> Tensor:
    """Integer activation clip(round(u), 0, levels) with the straight-through gradient."""
    if torch.compiler.is_compiling():
        # The same values and gradient from plain ops, which torch.compile traces and fuses cheaply
        # (clamp passes the gradient on 0 <= u <= D, inclusive, like the mask above).
        clipped = torch.clamp(u, 0, levels)
        return clipped + (torch.round(clipped) - clipped).detach()
    return _RoundClipSTE.apply(u, levels)


def fp32(x: Tensor) -> Tensor:
    """``x`` in fp32, or as it is if already fp32 or fp64."""
    return x if x.dtype in (torch.float32, torch.float64) else x.float()


def integrate(x: Tensor, timesteps: int, leak: float, fire: Callable[[Tensor], Tensor]) -> Tensor:
    """The NI-LIF membrane over T steps of ``x`` (T*B, ...): U[t] = H[t-1] + X[t], k[t] = fire(U[t]),
    H[t] = leak * (U[t] - k[t]); returns k like ``x``. The one statement of the recursion: the neuron, the
    fused neuron and the tests' replay of recorded spikes (tests/_ties.py) differ only in ``fire``."""
    steps = x.reshape(timesteps, -1, *x.shape[1:])
    membrane = torch.zeros_like(steps[0])
    out = []
    for t in range(timesteps):
        u = membrane + steps[t]
        k = fire(u)
        membrane = leak * (u - k)
        out.append(k)
    return torch.stack(out).reshape(x.shape)


class NILIF(nn.Module):
    """NI-LIF neuron. ``recorder`` (set by accounting.SpikeRecorder) sees every normalized output."""

    def __init__(self, levels: int = 4, timesteps: int = 1, leak: float = 0.5) -> None:
        super().__init__()
        self.levels = levels
        self.timesteps = timesteps
        self.leak = leak
        self.spike_mode = False
        self.recorder: Callable[[NILIF, Tensor], None] | None = None

    def extra_repr(self) -> str:
        return f"D={self.levels}, T={self.timesteps}, beta={self.leak}, spike_mode={self.spike_mode}"

    def fire(self, u: Tensor) -> Tensor:
        """Integer activations k = clip(round(u), 0, D) of membrane ``u`` (with the straight-through gradient)."""
        return quantize(u, self.levels)

    def activate(self, x: Tensor) -> Tensor:
        """k of input ``x`` in its own dtype: at T = 1 the quantizer alone, else the membrane recursion.

        The fused neuron (models/fuse.py) overrides :meth:`fire` only, so both run this one recursion.
        """
        if self.timesteps == 1:
            return self.fire(x)
        return integrate(x, self.timesteps, self.leak, self.fire)

    def integer_activation(self, x: Tensor) -> Tensor:
        """Integer activations k in 0..D, computed in fp32 (fp64 stays fp64), autocast or not.

        (No op in here is on an autocast list, so an fp32 input keeps every step in fp32.)
        """
        return self.activate(fp32(x))

    def forward(self, x: Tensor) -> Tensor | SpikeTrain:
        k = self.integer_activation(x).to(x.dtype)
        s = k / self.levels
        if self.recorder is not None:
            _report(self.recorder, self, s)
        if not self.spike_mode:
            return s
        slots = torch.arange(1, self.levels + 1, device=k.device, dtype=k.dtype)
        slots = slots.view(-1, *([1] * k.dim()))
        return SpikeTrain((k.unsqueeze(0) >= slots).to(k.dtype), self.levels)


def _report(recorder: Callable[[NILIF, Tensor], None], neuron: NILIF, s: Tensor) -> None:
    # Left out of torch.compile graphs: a recorder is a new Python object per forward pass, and
    # tracing into it would recompile every step. The disabled wrapper is made while a graph is traced
    # (dynamo runs it eagerly, as it would a decorated function), not at import: a decorator would load
    # torch._dynamo (about 1.4 s) in every process, most of which never compile.
    if torch.compiler.is_compiling():
        torch.compiler.disable(recorder)(neuron, s)
    else:
        recorder(neuron, s)


def set_spike_mode(module: nn.Module, enabled: bool) -> None:
    """Switch every NI-LIF neuron in ``module`` between integer and binary spike-train outputs."""
    for m in module.modules():
        if isinstance(m, NILIF):
            m.spike_mode = enabled
