"""`sbmvtrack data verify` on good and broken fixtures."""

from __future__ import annotations

import json

import pytest

from sbmvtrack.cli import main
from sbmvtrack.data.synthetic import generate_synthetic
from sbmvtrack.data.synthetic.writer import BenchmarkPlan


@pytest.fixture()
def synth(tmp_path):
    plan = BenchmarkPlan(n_train=1, n_test=2, seed=1, test_frames=20, train_frames=12)
    generate_synthetic(tmp_path / "s", plan, workers=1)
    return tmp_path / "s"


def verify(capsys, *args: str) -> tuple[int, str]:
    rc = main(["data", "verify", *args])
    out, err = capsys.readouterr()  # the report on stdout, an error on stderr
    return rc, out + err


def test_good_fixtures_pass(synth, capsys):
    rc, out = verify(capsys, "synthetic", "--root", str(synth / "test"), "--json")
    report = json.loads(out)
    assert rc == 0 and report["ok"] and report["sequences"] == 2 and report["frames"] == 40
    assert report["visible_frames"] + report["absent_rows"] == 40 and not report["errors"]
    rc, out = verify(capsys, "synthetic_train", "--root", str(synth))
    assert rc == 0 and "sequences: 1" in out and "frames: 12" in out and "OK" in out
    rc, out = verify(capsys, "got10k", "--root", str(synth), "--split", "train")
    assert rc == 0 and "sequences: 1" in out


def test_wrong_layout_exits_non_zero_with_a_clear_message(synth, capsys):
    rc, out = verify(capsys, "uav123", "--root", str(synth))
    assert rc == 2 and f"expected anno/UAV123/*.txt under {synth}" in out
    rc, out = verify(capsys, "got10k", "--root", str(synth / "test"), "--json")
    assert rc == 2 and "expected train/list.txt" in json.loads(out)["layout_error"]


def test_missing_frames_and_malformed_rows_are_reported(synth, capsys):
    (synth / "test" / "data_seq" / "UAV123" / "synth_001" / "000007.jpg").unlink()
    anno = synth / "test" / "anno" / "UAV123" / "synth_002.txt"
    lines = anno.read_text().splitlines()
    lines[3] = "12,13,oops,4"
    anno.write_text("\n".join(lines) + "\n")
    rc, out = verify(capsys, "synthetic", "--root", str(synth / "test"), "--json")
    report = json.loads(out)
    assert rc == 1 and not report["ok"] and report["sequences"] == 0 and report["missing_frames"] == 1
    errors = {e["sequence"]: e["error"] for e in report["errors"]}
    assert "first 7" in errors["synth_001"]
    assert "synth_002.txt:4: 'oops' is not a number" in errors["synth_002"]
    rc, out = verify(capsys, "synthetic", "--root", str(synth / "test"))
    assert rc == 1 and "PROBLEMS FOUND" in out and "missing frames: 1" in out


def test_uav123_table_entries_without_files_and_the_visdrone_mot_mix_up(tmp_path, capsys):
    root = tmp_path / "uav"
    (root / "data_seq" / "UAV123" / "bike2").mkdir(parents=True)
    for k in range(1, 554):
        (root / "data_seq" / "UAV123" / "bike2" / f"{k:06d}.jpg").write_bytes(b"")
    (root / "anno" / "UAV123").mkdir(parents=True)
    (root / "anno" / "UAV123" / "bike2.txt").write_text("1,2,3,4\n" * 553)
    rc, out = verify(capsys, "uav123", "--root", str(root), "--json")
    report = json.loads(out)
    assert rc == 1 and report["sequences"] == 1 and report["frames"] == 553
    assert len([p for p in report["missing_files"] if p.endswith(".txt")]) == 122  # the other table entries
    vis = tmp_path / "vis"
    (vis / "annotations").mkdir(parents=True)
    (vis / "sequences" / "uav0000009_03358_s").mkdir(parents=True)
    (vis / "annotations" / "uav0000009_03358_s.txt").write_text("1,0,10,10,5,5,1,4,0,0\n")
    (vis / "sequences" / "uav0000009_03358_s" / "img0000001.jpg").write_bytes(b"")
    rc, out = verify(capsys, "visdrone2018", "--root", str(vis))
    assert rc == 1 and "MOT annotation format" in out
