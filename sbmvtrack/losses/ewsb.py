"""Energy-Weighted Spike Budgeting (EWSB, Sec. 3.3, Eqs. 12-15).

    r_l      = mean(S_l)                       (normalized 0..1 scale, from the differentiable SpikeRecorder)
    omega_l  = C_l / sum_j C_j
    r_ew     = sum_l omega_l r_l
    L_budget = (r_ew - r_tar)^2
    L_sat    = sum_l (omega_l / N_l) sum_i sigmoid(alpha (S_{l,i} - tau_sat))
    L_EWSB   = lambda_budget L_budget + lambda_sat L_sat

Which neurons form L in Eq. 12: every NI-LIF neuron of the inference network (backbone and head) that
feeds at least one synaptic layer, i.e. every neuron that ``accounting.neuron_costs(layer_table(model))``
lists with C_l > 0. C_l is the dense MACs (per frame) of all the synaptic layers that neuron feeds,
attention products included, exactly the quantity that multiplies r_l in the energy estimate, so r_ew is
the spike-driven share of the energy up to a constant. The stem convolution sees real pixels and has no
neuron in front of it, so it is not in L. A neuron the accounting charges nothing is not in L either:
at present the SDSA value neurons (``attn.v_spike``), because the accounting charges the k^T v product at
the key neuron's rate. L is therefore exactly the set of rates that the energy estimate multiplies.

Rates come only from the clean (inference) branch of a training step: the MVTM masked branch is run
outside the recorder, because it does not exist at inference.

Modes (Table 3):
- ``off``: no loss term (every EWSB loss is 0);
- ``unweighted``: omega_l = 1/L, budget term only (the budget reads the plain mean rate);
- ``weighted``: energy weights, budget term only;
- ``full``: energy weights, budget and saturation terms.

Monitoring, in every mode (so runs with and without EWSB compare from their logs): ``r_ew`` is always the
energy-weighted rate of Eq. 12 and ``saturation`` always Eq. 14's energy-weighted saturation statistic. Where
the loss does not use them (EWSB off, or L_sat outside ``full``) they are computed from a non-differentiable
recording of the same clean branch, so they add no gradient.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import torch
from torch import Tensor

from sbmvtrack.foundation.config.schema import EWSB_MODES, EWSBConfig


def energy_weights(costs: Mapping[str, float], weighted: bool = True) -> dict[str, float]:
    """omega_l over the neurons with C_l > 0: C_l / sum C (``weighted``) or 1/L."""
    active = {name: float(c) for name, c in costs.items() if c > 0}
    if not active:
        raise ValueError("EWSB: no neuron feeds a synaptic layer (all neuron costs are 0)")
    if not weighted:
        return {name: 1.0 / len(active) for name in active}
    total = sum(active.values())
    return {name: c / total for name, c in active.items()}


class _SaturationSum(torch.autograd.Function):
    """sum_i sigmoid(alpha (S_i - tau)) with one temporary and a one-kernel backward.

    This runs on every neuron output of a training step, so it avoids autograd's chain of full-size
    temporaries (sub, mul, sigmoid forward; sigmoid_backward, mul backward); gradients are identical.
    """

    @staticmethod
    def forward(ctx, s: Tensor, alpha: float, tau: float) -> Tensor:  # type: ignore[override]
        f = s.to(torch.float32).mul(alpha).sub_(alpha * tau).sigmoid_()
        ctx.save_for_backward(f)
        ctx.alpha = alpha
        ctx.in_dtype = s.dtype
        return f.sum()

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, None, None]:  # type: ignore[override]
        (f,) = ctx.saved_tensors
        # d/dS sigmoid(alpha (S - tau)) = alpha f (1 - f); the scalar is expanded, not materialized.
        out = torch.ops.aten.sigmoid_backward((grad * ctx.alpha).expand_as(f), f)
        return out.to(ctx.in_dtype), None, None


def saturation_fn(alpha: float, tau: float) -> Callable[[Tensor], Tensor]:
    """The recorder statistic of L_sat: S -> sum_i sigmoid(alpha (S_i - tau)), as a 0-d tensor.

    The SpikeRecorder sums ``fn(S)`` and divides by the element count N_l, so returning the sum (whose
    own sum is itself) yields (1/N_l) sum_i sigmoid(alpha (S_{l,i} - tau)) per neuron, as Eq. 14 needs.
    """

    def sat(s: Tensor) -> Tensor:
        return _SaturationSum.apply(s, alpha, tau)

    return sat


@dataclass
class EWSBTerms:
    total: Tensor
    budget: Tensor
    sat: Tensor  # the L_sat loss term (0 outside full mode)
    r_ew: Tensor  # Eq. 12, energy-weighted, in every mode
    saturation: Tensor  # Eq. 14's statistic, energy-weighted, in every mode


class EWSBLoss:
    """EWSB on recorded rates; built once per model from its neuron costs."""

    def __init__(self, cfg: EWSBConfig, costs: Mapping[str, float]) -> None:
        if cfg.mode not in EWSB_MODES:
            raise ValueError(f"loss.ewsb.mode: unknown mode '{cfg.mode}' (choose from {', '.join(EWSB_MODES)})")
        self.cfg = cfg
        self.mode = cfg.mode
        self.energy_weights = energy_weights(costs, weighted=True)
        self.weights = energy_weights(costs, weighted=False) if cfg.mode == "unweighted" else self.energy_weights

    @property
    def enabled(self) -> bool:
        return self.mode != "off"

    @property
    def uses_saturation(self) -> bool:
        return self.mode == "full"

    def recorder_stats(self) -> dict[str, Callable[[Tensor], Tensor]]:
        """The ``stats`` argument for the SpikeRecorder: the saturation statistic (a loss term in full mode,
        monitored otherwise)."""
        return {"sat": saturation_fn(self.cfg.alpha, self.cfg.tau_sat)}

    def r_ew(self, rates: Mapping[str, Tensor]) -> Tensor:
        """Eq. 12: the energy-weighted firing rate."""
        return _weighted_sum(self.energy_weights, rates, "rate")

    def __call__(self, rates: Mapping[str, Tensor], sat: Mapping[str, Tensor] | None = None) -> EWSBTerms:
        """The loss terms and the monitored statistics (``sat``: the recorder's saturation statistic)."""
        if not self.enabled and not rates:  # nothing recorded, nothing to monitor
            zero = torch.zeros(())
            return EWSBTerms(zero, zero, zero, zero, zero)
        if sat is None and self.uses_saturation:
            raise ValueError("EWSB full mode needs the recorder's 'sat' statistics")
        r_ew = self.r_ew(rates)
        zero = torch.zeros((), device=r_ew.device)
        saturation = zero if sat is None else _weighted_sum(self.energy_weights, sat, "saturation statistic")
        if not self.enabled:
            return EWSBTerms(zero, zero, zero, r_ew.detach(), saturation.detach())
        r_budget = r_ew if self.mode != "unweighted" else _weighted_sum(self.weights, rates, "rate")
        budget = (r_budget - self.cfg.r_tar) ** 2
        total = self.cfg.lambda_budget * budget
        l_sat = zero
        if self.uses_saturation:
            l_sat = saturation
            total = total + self.cfg.lambda_sat * l_sat
        return EWSBTerms(total, budget, l_sat, r_ew, saturation)


def _weighted_sum(weights: Mapping[str, float], values: Mapping[str, Tensor], what: str) -> Tensor:
    missing = [name for name in weights if name not in values]
    if missing:
        raise KeyError(f"EWSB: no {what} recorded for neuron(s) {', '.join(missing[:5])}"
                       f"{' ...' if len(missing) > 5 else ''}; did the forward pass run inside the recorder?")
    terms = [w * torch.as_tensor(values[name]).float() for name, w in weights.items()]
    return torch.stack([t.reshape(()) for t in terms]).sum()
