"""EWSB math on given rates and weights (the model-level checks are in tests/losses/test_objective.py)."""

import math

import pytest
import torch

from sbmvtrack.foundation.config.schema import EWSBConfig
from sbmvtrack.losses.ewsb import EWSBLoss, energy_weights, saturation_fn

COSTS = {"a": 100.0, "b": 300.0, "c": 600.0, "feeds_nothing": 0.0}


def _sigmoid(x: float) -> float:
    return 1 / (1 + math.exp(-x))


def test_energy_weights_sum_to_one_and_follow_costs():
    w = energy_weights(COSTS)
    assert set(w) == {"a", "b", "c"}  # a neuron with C_l = 0 is not in L
    assert sum(w.values()) == pytest.approx(1.0)
    assert w == pytest.approx({"a": 0.1, "b": 0.3, "c": 0.6})


def test_unweighted_mode_uses_one_over_l():
    loss = EWSBLoss(EWSBConfig(mode="unweighted"), COSTS)
    assert loss.weights == pytest.approx({"a": 1 / 3, "b": 1 / 3, "c": 1 / 3})
    assert sum(loss.weights.values()) == pytest.approx(1.0)


def test_no_costly_neuron_is_an_error():
    with pytest.raises(ValueError, match="no neuron"):
        energy_weights({"x": 0.0})


def test_r_ew_and_budget_zero_at_target():
    cfg = EWSBConfig(mode="weighted", r_tar=0.12)
    loss = EWSBLoss(cfg, COSTS)
    # 0.1 * 0.3 + 0.3 * 0.1 + 0.6 * r_c = 0.12  ->  r_c = 0.1
    rates = {"a": torch.tensor(0.3), "b": torch.tensor(0.1), "c": torch.tensor(0.1)}
    terms = loss(rates)
    assert terms.r_ew.item() == pytest.approx(0.12, abs=1e-7)
    assert terms.budget.item() == pytest.approx(0.0, abs=1e-12)
    assert terms.total.item() == pytest.approx(0.0, abs=1e-12)
    assert terms.sat.item() == 0.0  # weighted mode has no saturation term


def test_budget_is_squared_distance():
    loss = EWSBLoss(EWSBConfig(mode="weighted", r_tar=0.12, lambda_budget=1.0), COSTS)
    rates = {k: torch.tensor(0.32) for k in ("a", "b", "c")}
    terms = loss(rates)
    assert terms.budget.item() == pytest.approx(0.2**2, rel=1e-5)


def test_saturation_at_one_and_half_matches_formula():
    cfg = EWSBConfig(mode="full", tau_sat=0.9, alpha=10.0, lambda_budget=1.0, lambda_sat=0.5, r_tar=0.12)
    loss = EWSBLoss(cfg, COSTS)
    fn = saturation_fn(cfg.alpha, cfg.tau_sat)
    # a: every element at S = 1, b: every element at S = 0.5, c: half at 1, half at 0.5
    spikes = {"a": torch.ones(2, 3, 4), "b": torch.full((5, 7), 0.5), "c": torch.tensor([1.0, 0.5, 1.0, 0.5])}
    sat = {k: fn(s) / s.numel() for k, s in spikes.items()}  # the recorder's sum / N_l
    rates = {k: s.mean() for k, s in spikes.items()}
    s1, s05 = _sigmoid(10 * (1 - 0.9)), _sigmoid(10 * (0.5 - 0.9))
    expected_sat = 0.1 * s1 + 0.3 * s05 + 0.6 * (s1 + s05) / 2
    r_ew = 0.1 * 1.0 + 0.3 * 0.5 + 0.6 * 0.75
    terms = loss(rates, sat)
    assert s1 == pytest.approx(0.7310586, abs=1e-6) and s05 == pytest.approx(0.0179862, abs=1e-6)
    assert terms.sat.item() == pytest.approx(expected_sat, rel=1e-5)
    assert terms.r_ew.item() == pytest.approx(r_ew, rel=1e-6)
    assert terms.total.item() == pytest.approx((r_ew - 0.12) ** 2 + 0.5 * expected_sat, rel=1e-5)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_saturation_statistic_value_and_gradient_match_plain_formula(dtype):
    torch.manual_seed(0)
    levels = torch.randint(0, 5, (3, 4, 5)).to(dtype) / 4
    s1 = levels.clone().requires_grad_(True)
    s2 = levels.clone().requires_grad_(True)
    weights = torch.rand(3, 4, 5, dtype=dtype)
    fast = saturation_fn(10.0, 0.9)(s1)
    plain = torch.sigmoid(10.0 * (s2 - 0.9)).sum()
    assert fast.dim() == 0 and fast.item() == pytest.approx(plain.item(), rel=1e-6)
    (fast * 2.0 + (s1 * weights).sum()).backward()
    (plain * 2.0 + (s2 * weights).sum()).backward()
    assert s1.grad.dtype == dtype and torch.allclose(s1.grad, s2.grad, rtol=1e-5, atol=1e-7)


def test_full_mode_without_saturation_stats_is_an_error():
    loss = EWSBLoss(EWSBConfig(mode="full"), COSTS)
    with pytest.raises(ValueError, match="sat"):
        loss({k: torch.tensor(0.1) for k in ("a", "b", "c")}, None)


def test_missing_rate_names_the_neuron():
    loss = EWSBLoss(EWSBConfig(mode="weighted"), COSTS)
    with pytest.raises(KeyError, match="'?c'?"):
        loss({"a": torch.tensor(0.1), "b": torch.tensor(0.1)})


def test_off_mode_is_zero_and_unknown_mode_is_rejected():
    terms = EWSBLoss(EWSBConfig(mode="off"), COSTS)({})
    assert terms.total.item() == terms.budget.item() == terms.sat.item() == terms.r_ew.item() == 0.0
    with pytest.raises(ValueError, match="loss.ewsb.mode"):
        EWSBLoss(EWSBConfig(mode="sometimes"), COSTS)


def test_budget_gradient_points_toward_target():
    loss = EWSBLoss(EWSBConfig(mode="weighted", r_tar=0.12), COSTS)
    for start, sign in ((0.3, 1.0), (0.02, -1.0)):
        r = torch.tensor(start, requires_grad=True)
        loss({"a": r, "b": r, "c": r}).total.backward()
        assert sign * r.grad.item() > 0  # gradient descent moves r toward r_tar
