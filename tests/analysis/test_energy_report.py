"""`sbmvtrack energy`: rates averaged per sequence then over sequences, energy by hand, plots, errors."""

import json

import cv2
import numpy as np
import pytest

from sbmvtrack.analysis.energy_analysis import analyze_run, paper_points
from sbmvtrack.analysis.plots import power_accuracy_plot, write_energy_plots
from sbmvtrack.analysis.scoring import evaluate_results_dir
from sbmvtrack.cli import main
from sbmvtrack.energy.accounting import layer_table
from sbmvtrack.energy.formula import estimate_energy
from sbmvtrack.evaluation.results import read_json, write_boxes, write_json, write_times
from sbmvtrack.foundation.config.coerce import to_dict
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.tracking.online import OnlineTracker

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# A hand-made layer table: the stem (MAC) and three AC layers fed by two neurons; n3 feeds nothing.
M = 1_000_000
TABLE = [
    {"name": "stem", "fed_by": None, "macs": 1000 * M, "kind": "conv2d"},
    {"name": "l1", "fed_by": "n1", "macs": 2000 * M, "kind": "conv2d"},
    {"name": "l2", "fed_by": "n2", "macs": 500 * M, "kind": "conv1d"},
    {"name": "kv", "fed_by": "n1", "macs": 100 * M, "kind": "kv_product"},
]


def _write_sequence(folder, name, frames, rates, updates, finished=True):
    write_json(folder / f"{name}_rates.json", {"frames": frames, "rates": rates, "template_updates": updates})
    if finished:
        write_times(folder / f"{name}_time.txt", [0.01] * (frames + 1))
        write_boxes(folder / f"{name}.txt", np.array([[1.0, 1.0, 5.0, 5.0]] * (frames + 1)))


def _hand_folder(tmp_path, e_mac=5.0, e_ac=1.0, timesteps=2):
    cfg = to_dict(load_config("configs/sbmvtrack_tiny.yaml"))
    cfg["energy"] = {"e_mac_pj": e_mac, "e_ac_pj": e_ac}
    cfg["model"]["timesteps"] = timesteps
    folder = tmp_path / "hand_run"
    write_json(folder / "run_info.json", {
        "format": "sbmvtrack-test", "version": 1, "dataset": "synthetic", "root": str(tmp_path / "absent"),
        "config": cfg, "rate_scale": "normalized", "neuron_levels": 4, "timesteps": timesteps,
        "layer_table": TABLE})
    # 10 and 30 frames: equal weight per sequence gives n1 = 0.3, a frame-weighted mean would give 0.35.
    _write_sequence(folder, "seqA", 10, {"n1": 0.2, "n2": 0.1, "n3": 0.5}, 1)
    _write_sequence(folder, "seqB", 30, {"n1": 0.4, "n2": 0.3, "n3": 0.1}, 2)
    _write_sequence(folder, "seqC", 8, {"n1": 0.9, "n2": 0.9, "n3": 0.9}, 0, finished=False)  # interrupted
    _write_sequence(folder, "seqD", 0, {}, 0)  # a one-frame sequence: nothing tracked
    return folder


def test_hand_computed_energy_report(tmp_path, capsys):
    folder = _hand_folder(tmp_path)
    assert main(["energy", str(folder), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    run = doc["datasets"]["synthetic"]["runs"]["hand_run"]
    assert run["sequences"] == 2 and run["tracked_frames"] == 40
    assert run["unfinished_sequences"] == ["seqC"] and run["sequences_without_tracked_frames"] == ["seqD"]
    assert run["neuron_rates"] == pytest.approx({"n1": 0.3, "n2": 0.2, "n3": 0.3})
    assert run["avg_sfr"] == pytest.approx((0.3 + 0.2 + 0.3) / 3)
    assert run["avg_sfr_0_to_D"] == pytest.approx(4 * (0.3 + 0.2 + 0.3) / 3)
    # E = 5.0 pJ * 1000M + 1.0 pJ * T(2) * D(4) * (0.3 * 2000M + 0.2 * 500M + 0.3 * 100M) = 5.0 + 5.84 mJ
    assert run["energy_mac_mj"] == pytest.approx(5.0)
    assert run["energy_ac_mj"] == pytest.approx(5.84)
    assert run["energy_mj"] == pytest.approx(10.84)
    assert run["dense_ann_mj"] == pytest.approx(5.0 * 3.6)  # 3600M MACs at 5.0 pJ
    assert run["macs_total"] == 3600 * M and run["e_mac_pj"] == 5.0 and run["e_ac_pj"] == 1.0
    layers = {l["name"]: l for l in run["layers"]}
    assert layers["stem"]["firing_rate"] is None and layers["l2"]["firing_rate"] == pytest.approx(0.2)
    assert layers["l1"]["energy_mj"] == pytest.approx(8 * 0.3 * 2.0)
    # per sequence: seqA 5 + 8 * (0.4 + 0.05 + 0.02) mJ, seqB 5 + 8 * (0.8 + 0.15 + 0.04) mJ; their mean is E
    seqs = run["per_sequence"]
    assert seqs["seqA"]["energy_mj"] == pytest.approx(8.76)
    assert seqs["seqB"]["energy_mj"] == pytest.approx(12.92)
    assert run["template_updates"] == 3 and run["template_update_macs"] == 0
    assert run["success_auc"] is None  # the recorded dataset root does not exist
    assert "E_MAC" in doc["energy_formula"] and "0..1" in doc["rate_scale"]
    assert "no extra forward pass" in doc["template_accounting"]


def test_human_report_states_formula_constants_and_templates(tmp_path, capsys):
    folder = _hand_folder(tmp_path, e_mac=4.6, e_ac=0.9, timesteps=1)
    assert main(["energy", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "E = E_MAC * MACs_stem + E_AC * sum_l T * D * r_l * MACs_l" in out
    assert "E_MAC=4.6 pJ, E_AC=0.9 pJ, T=1, D=4" in out
    assert "Avg SFR 0.2667 (normalized 0..1" in out
    # 4.6 pJ * 1000M + 0.9 pJ * 4 * 730M = 4.6 + 2.628 mJ; dense 4.6 pJ * 3600M = 16.56 mJ
    assert "energy 7.2280 mJ/frame = 4.6000 mJ MAC (stem) + 2.6280 mJ AC" in out
    assert "dense ANN equivalent 16.5600 mJ/frame" in out
    assert "0 extra MACs" in out and "1 unfinished sequence(s) left out" in out


def test_bad_folders_give_clear_errors(tmp_path, capsys):
    assert main(["energy", str(tmp_path / "missing")]) == 2
    assert "results folder not found" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["energy", str(tmp_path / "empty")]) == 2
    assert "run_info.json" in capsys.readouterr().err

    folder = _hand_folder(tmp_path)
    _write_sequence(folder, "seqE", 5, {"n1": 1.5, "n2": 0.1, "n3": 0.1}, 0)
    assert main(["energy", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "seqE_rates.json" in err and "rates.n1" in err

    _write_sequence(folder, "seqE", 5, {"n1": 0.1, "n2": 0.1}, 0)
    assert main(["energy", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "seqE_rates.json" in err and "n3" in err

    (folder / "seqE_rates.json").write_text('{"frames": 3, "rates": {')
    assert main(["energy", str(folder)]) == 2
    assert "seqE_rates.json:1: invalid JSON" in capsys.readouterr().err

    assert main(["energy", str(_hand_folder(tmp_path / "x")), "--dataset", "synthetic"]) == 2
    assert "--dataset and --root" in capsys.readouterr().err


def test_power_accuracy_plot_with_paper_points(tmp_path):
    run = analyze_run(_hand_folder(tmp_path))
    run.dataset, run.success_auc = "visdrone2018", 0.5
    points = paper_points("visdrone2018")
    assert {label for label, _, _ in points} == {"SBMVTrack (paper)", "SBMVTrack-S (paper)", "SpikeTrack (paper)"}
    assert ("SBMVTrack (paper)", 4.4, 70.0) in points  # paper Table 1: 4.4 mJ, VisDrone2018 success 70.0
    assert paper_points("synthetic") == []
    power_accuracy_plot([run], "visdrone2018", tmp_path / "pa.png", with_paper=True)
    assert (tmp_path / "pa.png").read_bytes().startswith(PNG_MAGIC)


# ----------------------------------------------------------------------------------------------
# On a real `sbmvtrack test` output
# ----------------------------------------------------------------------------------------------


def _benchmark(root, lengths=(6, 4)):
    """Two sequences in the UAV123 layout (dataset 'synthetic'): a red square drifting right."""
    for s, n in enumerate(lengths):
        name = f"seq{s}"
        (root / "data_seq" / "UAV123" / name).mkdir(parents=True)
        rows = []
        for i in range(1, n + 1):
            img = np.full((120, 160, 3), 40, np.uint8)
            x, y = 30 + 4 * i + 10 * s, 40 + 2 * i
            cv2.rectangle(img, (x, y), (x + 19, y + 19), (0, 0, 255), -1)
            cv2.imwrite(str(root / "data_seq" / "UAV123" / name / f"{i:06d}.jpg"), img)
            rows.append(f"{x},{y},20,20")
        (root / "anno" / "UAV123").mkdir(parents=True, exist_ok=True)
        (root / "anno" / "UAV123" / f"{name}.txt").write_text("\n".join(rows) + "\n")


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory, tiny_checkpoint):
    tmp = tmp_path_factory.mktemp("energy_run")
    cfg, model, ckpt = tiny_checkpoint
    _benchmark(tmp / "bench")
    out = tmp / "results" / "tiny"
    assert main(["test", "configs/sbmvtrack_tiny.yaml", "--checkpoint", str(ckpt), "--dataset", "synthetic",
                 "--root", str(tmp / "bench"), "--output", str(out), "--device", "cpu"]) == 0
    return tmp, out, model


def test_report_on_runner_output_matches_an_independent_computation(tiny_run, capsys):
    tmp, out, model = tiny_run
    capsys.readouterr()
    plots = tmp / "plots"
    assert main(["energy", str(out), "--json", "--plots", str(plots), "--dataset", "synthetic",
                 "--root", str(tmp / "bench"), "--output", str(tmp / "energy.json")]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert read_json(tmp / "energy.json") == doc
    run = doc["datasets"]["synthetic"]["runs"]["tiny"]
    per_seq = [read_json(out / f"seq{i}_rates.json") for i in range(2)]
    assert [r["frames"] for r in per_seq] == [5, 3]
    mean = {n: (per_seq[0]["rates"][n] + per_seq[1]["rates"][n]) / 2 for n in per_seq[0]["rates"]}
    cfg = load_config("configs/sbmvtrack_tiny.yaml")
    expected = estimate_energy(layer_table(model), mean, cfg.energy.e_mac_pj, cfg.energy.e_ac_pj, 4, 1)
    assert run["energy_mj"] == pytest.approx(expected.energy_mj, rel=1e-9)
    assert run["dense_ann_mj"] == pytest.approx(expected.dense_ann_mj, rel=1e-9)
    assert run["avg_sfr"] == pytest.approx(sum(mean.values()) / len(mean), rel=1e-9)
    assert 0 < run["energy_mj"] < run["dense_ann_mj"]
    from sbmvtrack.data.datasets import build_dataset

    ev = evaluate_results_dir(out, list(build_dataset("synthetic", tmp / "bench")), "ostrack")
    assert run["success_auc"] == pytest.approx(100 * ev.summary.success_auc)
    for name in ("firing_rates_synthetic_tiny.png", "power_accuracy_synthetic.png"):
        assert (plots / name).read_bytes().startswith(PNG_MAGIC)


def test_runs_on_another_dataset_get_no_accuracy(tiny_run, tmp_path):
    tmp, out, _ = tiny_run
    run = analyze_run(out)
    from sbmvtrack.analysis.energy_analysis import add_accuracy

    add_accuracy(run, "uav123", str(tmp / "bench"))
    assert run.success_auc is None and "not --dataset 'uav123'" in run.accuracy_note
    written = write_energy_plots([run], tmp_path)
    assert [p.name for p in written] == ["firing_rates_synthetic_tiny.png"]


def test_template_update_adds_no_forward_pass(tiny_run):
    """The report's accounting claim: one forward pass per tracked frame, also on update frames."""
    _, _, model = tiny_run
    cfg = load_config("configs/sbmvtrack_tiny.yaml", ["tracker.update_interval=1", "tracker.update_threshold=0.0"])
    calls = []
    handle = model.register_forward_hook(lambda *_: calls.append(1))
    try:
        tracker = OnlineTracker(model, cfg.tracker, cfg.model)
        frame = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
        tracker.init(frame, np.array([60.0, 50.0, 20.0, 20.0]))
        assert not calls  # init crops the templates only
        for _ in range(4):
            tracker.track(frame)
    finally:
        handle.remove()
    assert tracker.template_updates == 4 and len(calls) == 4
