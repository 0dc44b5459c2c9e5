"""The combined objective on the tiny config (CPU): end to end, ablation modes, EWSB optimization."""

import copy
import io

import pytest
import torch

from sbmvtrack.energy.accounting import SpikeRecorder, layer_table, neuron_costs
from sbmvtrack.losses.ewsb import EWSBLoss
from sbmvtrack.losses.objective import STAT_KEYS, build_objective
from sbmvtrack.models import build_model

EWSB_KEYS = ("loss_ewsb", "loss_budget", "loss_sat")
MONITOR_KEYS = ("r_ew", "saturation")  # measured in every EWSB mode, off included
MVTM_KEYS = ("loss_mvtm", "loss_rec", "loss_con", "mvtm_spread")
TRACK_KEYS = ("loss_track", "loss_cls", "loss_giou", "loss_l1")


def make_batch(cfg, batch: int = 2, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    t, s = cfg.model.template_size, cfg.model.search_size
    jitter = 0.05 * (torch.rand(batch, 2, generator=g) - 0.5)
    x_box = torch.cat([0.375 + jitter, torch.full((batch, 2), 0.25)], dim=1)
    return {
        "z1": torch.randn(batch, 3, t, t, generator=g),
        "z2": torch.randn(batch, 3, t, t, generator=g),
        "x": torch.randn(batch, 3, s, s, generator=g),
        "z1_box": torch.tensor([[0.25, 0.25, 0.5, 0.5]]).repeat(batch, 1),
        "z2_box": torch.tensor([[0.3, 0.2, 0.45, 0.55]]).repeat(batch, 1),
        "x_box": x_box,
    }


@pytest.fixture(scope="module")
def pristine_tiny():
    from sbmvtrack.foundation.config.loading import load_config

    cfg = load_config("configs/sbmvtrack_tiny.yaml")
    torch.manual_seed(0)
    model = build_model(cfg.model).train()
    return cfg, model


@pytest.fixture
def tiny(pristine_tiny):
    """A fresh copy per test: training-mode forwards move BN statistics, backward passes leave gradients."""
    cfg, model = pristine_tiny
    return copy.deepcopy(cfg), copy.deepcopy(model)


def _objective(cfg, model, ewsb="full", mvtm="both", **mvtm_fields):
    loss_cfg = copy.deepcopy(cfg.loss)
    loss_cfg.ewsb.mode, loss_cfg.mvtm.mode = ewsb, mvtm
    for key, value in mvtm_fields.items():
        setattr(loss_cfg.mvtm, key, value)
    torch.manual_seed(1)  # same projection-head init in every objective
    return build_objective(loss_cfg, model, seed=3)


def _run(objective, model, batch, seed: int = 3):
    """One objective call with its layout / mask generator reseeded; stats read as floats."""
    objective.set_seed(seed)
    loss, stats = objective(model, batch)
    assert all(isinstance(v, torch.Tensor) and v.dim() == 0 and not v.requires_grad for v in stats.values())
    return loss, {k: float(v) for k, v in stats.items()}


def test_full_forward_backward_on_tiny_config(tiny):
    cfg, model = tiny
    obj = _objective(cfg, model)
    loss, stats = _run(obj, model, make_batch(cfg))
    loss.backward()
    assert set(stats) == set(STAT_KEYS) and all(isinstance(v, float) for v in stats.values())
    assert torch.isfinite(loss)
    total = stats["loss_track"] + stats["loss_ewsb"] + stats["loss_mvtm"]
    assert stats["loss"] == pytest.approx(total, rel=1e-5)
    assert stats["loss_track"] == pytest.approx(
        stats["loss_cls"] + 2 * stats["loss_giou"] + 5 * stats["loss_l1"], rel=1e-5)
    assert stats["loss_ewsb"] == pytest.approx(stats["loss_budget"] + 0.5 * stats["loss_sat"], rel=1e-5)
    assert stats["loss_mvtm"] == pytest.approx(stats["loss_rec"] + 0.5 * stats["loss_con"], rel=1e-5)
    for part in (model.backbone, model.head, obj.proj):
        grads = [p.grad for p in part.parameters() if p.grad is not None]
        assert grads and all(torch.isfinite(g).all() for g in grads)
        assert any(g.abs().sum() > 0 for g in grads)


def test_each_mode_changes_exactly_its_terms(tiny):
    cfg, model = tiny
    batch = make_batch(cfg, seed=1)
    runs = {}
    for ewsb, mvtm in [("off", "off"), ("unweighted", "off"), ("weighted", "off"), ("full", "off"),
                       ("off", "rec"), ("off", "con"), ("off", "both")]:
        with torch.no_grad():
            runs[ewsb, mvtm] = _run(_objective(cfg, model, ewsb, mvtm), model, batch)[1]
    base = runs["off", "off"]
    for stats in runs.values():  # the tracking terms never depend on the auxiliary modes
        assert all(stats[k] == pytest.approx(base[k], rel=1e-6) for k in TRACK_KEYS)
        assert stats["loss"] == pytest.approx(stats["loss_track"] + stats["loss_ewsb"] + stats["loss_mvtm"], rel=1e-5)
    assert all(base[k] == 0.0 for k in EWSB_KEYS + MVTM_KEYS)
    # r_ew and the saturation statistic are the same measurement of the same clean branch in every mode
    assert base["r_ew"] > 0 and base["saturation"] > 0
    for stats in runs.values():
        assert all(stats[k] == pytest.approx(base[k], rel=1e-6) for k in MONITOR_KEYS)
    # EWSB modes (MVTM off)
    unw, wei, full = runs["unweighted", "off"], runs["weighted", "off"], runs["full", "off"]
    for stats in (unw, wei, full):
        assert all(stats[k] == 0.0 for k in MVTM_KEYS)
    for stats in (wei, full):
        assert stats["loss_budget"] == pytest.approx((stats["r_ew"] - 0.12) ** 2, rel=1e-4)
    # the unweighted budget reads the plain mean rate (1/L weights), not the energy-weighted r_ew
    assert unw["loss_budget"] > 0 and unw["loss_budget"] != pytest.approx((unw["r_ew"] - 0.12) ** 2, rel=1e-3)
    assert unw["loss_sat"] == 0.0 and wei["loss_sat"] == 0.0 and full["loss_sat"] > 0
    assert full["loss_sat"] == pytest.approx(full["saturation"], rel=1e-6)
    assert full["loss_ewsb"] == pytest.approx(full["loss_budget"] + 0.5 * full["loss_sat"], rel=1e-5)
    # MVTM modes (EWSB off)
    rec, con, both = runs["off", "rec"], runs["off", "con"], runs["off", "both"]
    for stats in (rec, con, both):
        assert all(stats[k] == 0.0 for k in EWSB_KEYS)
    assert rec["loss_rec"] > 0 and rec["loss_con"] == 0.0
    assert con["loss_con"] > 0 and con["loss_rec"] == 0.0
    assert both["loss_rec"] == pytest.approx(rec["loss_rec"], rel=1e-5)
    assert both["loss_con"] == pytest.approx(con["loss_con"], rel=1e-5)
    assert both["loss_mvtm"] == pytest.approx(both["loss_rec"] + 0.5 * both["loss_con"], rel=1e-5)


def test_r_ew_and_l_sat_match_recorded_spikes(tiny):
    cfg, model = tiny
    model.rpm.train_layout = "row_top"  # pin the layout so that the reference pass below matches
    batch = make_batch(cfg, seed=2)
    obj = _objective(cfg, model, "full", "off")
    plain_sat = {"sat": lambda s: torch.sigmoid(10.0 * (s - 0.9))}  # element-wise Eq. 14, alpha 10, tau 0.9
    with torch.no_grad():
        _, stats = _run(obj, model, batch)
        with SpikeRecorder(model, stats=plain_sat) as rec:
            model(batch["z1"], batch["z2"], batch["x"], layouts=["row_top"] * 2)
    costs = {n: c for n, c in neuron_costs(layer_table(model)).items() if c > 0}
    total = sum(costs.values())
    expected_r = sum(c / total * rec.rates()[n] for n, c in costs.items())
    expected_sat = sum(c / total * rec.stat("sat")[n] for n, c in costs.items())
    assert stats["r_ew"] == pytest.approx(expected_r, rel=1e-5)
    assert stats["loss_sat"] == pytest.approx(expected_sat, rel=1e-5)
    assert stats["loss_ewsb"] == pytest.approx((expected_r - 0.12) ** 2 + 0.5 * expected_sat, rel=1e-4)


def test_rec_loss_zero_when_masks_are_empty(tiny):
    cfg, model = tiny
    obj = _objective(cfg, model, "off", "rec", mask_ratio=0.0)
    with torch.no_grad():
        _, stats = _run(obj, model, make_batch(cfg, seed=4))
    assert stats["loss_rec"] == pytest.approx(0.0, abs=1e-6)


def test_masked_branch_leaves_bn_running_stats_and_model_untouched(tiny):
    cfg, model = tiny
    n_params = sum(p.numel() for p in model.parameters())
    keys = set(model.state_dict())
    obj = _objective(cfg, model, "off", "both")
    assert sum(p.numel() for p in model.parameters()) == n_params and set(model.state_dict()) == keys
    assert all(k.startswith("proj.") for k, _ in obj.named_parameters())
    batch = make_batch(cfg, seed=5)

    def running_stats(m):
        return [b.clone() for n, b in m.named_buffers() if n.endswith(("running_mean", "running_var"))]

    with torch.no_grad():
        clean_only = copy.deepcopy(model)
        _run(_objective(cfg, clean_only, "off", "off"), clean_only, batch)
        with_masked = copy.deepcopy(model)
        _run(_objective(cfg, with_masked, "off", "rec"), with_masked, batch)
    for a, b in zip(running_stats(clean_only), running_stats(with_masked), strict=True):
        assert torch.equal(a, b)
    assert any(not torch.equal(a, b) for a, b in zip(running_stats(model), running_stats(clean_only), strict=True))


def test_same_seed_same_step_and_generator_state_round_trip(tiny):
    cfg, model = tiny
    batch = make_batch(cfg, seed=6)
    a, b = _objective(cfg, model, "off", "rec"), _objective(cfg, model, "off", "rec")
    with torch.no_grad():
        first = _run(a, model, batch, seed=11)[1]
        assert _run(b, model, batch, seed=11)[1] == first
        assert _run(a, model, batch, seed=12)[1]["loss_rec"] != first["loss_rec"]
        # the state dict (projection head + generator) survives a weights-only round trip
        buf = io.BytesIO()
        torch.save(a.state_dict(), buf)
        following = a(model, batch)[1]
        buf.seek(0)
        state = torch.load(buf, weights_only=True)
        assert set(state) == {"proj.fc1.weight", "proj.fc1.bias", "proj.fc2.weight", "proj.fc2.bias",
                              "_extra_state"}
        b.load_state_dict(state)
        assert b(model, batch)[1] == following  # b continues a's mask stream


def _r_ew_steps(cfg, model, r_tar: float, steps: int) -> list[float]:
    """EWSB budget loss only (energy-weighted, no saturation term), a few Adam steps on a fixed batch."""
    ewsb_cfg = copy.deepcopy(cfg.loss.ewsb)
    ewsb_cfg.mode, ewsb_cfg.r_tar = "weighted", r_tar
    ewsb = EWSBLoss(ewsb_cfg, neuron_costs(layer_table(model)))
    batch = make_batch(cfg, seed=7)
    layouts = ["column_left"] * 2
    opt = torch.optim.Adam(model.parameters(), lr=5e-3)
    history = []
    for _ in range(steps + 1):
        with SpikeRecorder(model, differentiable=True) as rec:
            model(batch["z1"], batch["z2"], batch["x"], layouts=layouts)
        terms = ewsb(rec.rates())
        history.append(terms.r_ew.item())
        opt.zero_grad()
        terms.total.backward()
        opt.step()
    return history


@pytest.mark.parametrize("direction", ["from_above", "from_below"])
def test_optimizer_steps_move_r_ew_toward_target(tiny, direction):
    cfg, model = tiny
    start = _r_ew_steps(cfg, copy.deepcopy(model), 0.5, 0)[0]
    r_tar = start - 0.05 if direction == "from_above" else start + 0.05
    history = _r_ew_steps(cfg, model, r_tar, steps=5)
    gaps = [abs(r - r_tar) for r in history]
    assert all(later < earlier for earlier, later in zip(gaps, gaps[1:], strict=False))
    assert gaps[-1] < 0.8 * gaps[0]
    if direction == "from_above":
        assert history[-1] < history[0]
    else:
        assert history[-1] > history[0]


@pytest.mark.parametrize("section,key,value,match", [
    ("ewsb", "mode", "sometimes", "loss.ewsb.mode"),
    ("mvtm", "mode", "all", "loss.mvtm.mode"),
    ("mvtm", "search_mask", "random", "loss.mvtm.search_mask"),
    ("mvtm", "tap_sigma", 0.0, "loss.mvtm.tap_sigma"),
])
def test_bad_loss_settings_name_the_key(tiny, section, key, value, match):
    cfg, model = tiny
    loss_cfg = copy.deepcopy(cfg.loss)
    setattr(getattr(loss_cfg, section), key, value)
    with pytest.raises(ValueError, match=match):
        build_objective(loss_cfg, model)


def test_missing_batch_key_is_named(tiny):
    cfg, model = tiny
    batch = make_batch(cfg)
    del batch["z2_box"]
    with pytest.raises(KeyError, match="z2_box"):
        _objective(cfg, model, "off", "off")(model, batch)


def test_mvtm_stop_gradient_keeps_the_loss_and_changes_the_gradient(tiny):
    cfg, model = tiny
    batch = make_batch(cfg, seed=4)
    grads, stats = {}, {}
    for stop in ("none", "anchor"):
        model.zero_grad()
        loss, stats[stop] = _run(_objective(cfg, model, "off", "con", stop_grad=stop), model, batch)
        loss.backward()
        grads[stop] = torch.cat([p.grad.flatten() for p in model.backbone.parameters() if p.grad is not None])
    assert stats["anchor"]["loss"] == pytest.approx(stats["none"]["loss"], rel=1e-6)
    assert stats["none"]["mvtm_spread"] > 0
    assert not torch.allclose(grads["anchor"], grads["none"])


def test_negative_pairs_train_only_the_score_map_and_refuse_mvtm(tiny):
    cfg, model = tiny
    batch = make_batch(cfg, batch=2)
    _, plain = _run(_objective(cfg, model, "off", "off"), model, batch)
    batch["negative"] = torch.tensor([False, True])
    _, mixed = _run(_objective(cfg, model, "off", "off"), model, batch)
    assert mixed["loss_cls"] != pytest.approx(plain["loss_cls"])  # the negative's target cells are background
    with pytest.raises(ValueError, match="loss.mvtm.mode off"):
        _objective(cfg, model, "off", "both")(model, batch)
