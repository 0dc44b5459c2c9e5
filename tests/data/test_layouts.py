"""Real datasets as the field lays them out: alternative layouts (auto-detected, named by `data verify`),
UAVTrack112's attribute order, GOT-10k's vottrain / votval position splits and the meta_info.ini line order."""

from __future__ import annotations

import hashlib
import json
import re
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from sbmvtrack.cli import main
from sbmvtrack.data.datasets import AnnotationError, DatasetLayoutError, build_dataset
from sbmvtrack.data.datasets.got10k import read_split_positions
from sbmvtrack.data.datasets.uav123_tables import UAV123_10FPS_TABLE
from sbmvtrack.data.synthetic import generate_synthetic
from sbmvtrack.data.synthetic.writer import BenchmarkPlan


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def fake_jpeg(text: str) -> bytes:
    """Bytes that say which frame they are, between JPEG start and end markers (`data verify` checks
    that a frame file is a whole image, not what it shows)."""
    return b"\xff\xd8" + text.encode() + b"\xff\xd9"


def write_frames(folder: Path, names: list[str], tag: str) -> None:
    """Frame files whose bytes say which frame they are, so two layouts can be compared by content."""
    folder.mkdir(parents=True, exist_ok=True)
    for k, name in enumerate(names):
        (folder / name).write_bytes(fake_jpeg(f"{tag} frame {k}"))


def boxes_text(n: int) -> tuple[str, np.ndarray]:
    boxes = np.array([[5 + i, 7 + 2 * i, 20 + i % 4, 12 + i % 3] for i in range(n)], dtype=float)
    return "".join(",".join(f"{v:g}" for v in b) + "\n" for b in boxes), boxes


def frame_bytes(seq) -> list[bytes]:
    return [Path(f).read_bytes() for f in seq.frames]


def verify_json(capsys, name: str, root: Path, *extra: str) -> tuple[int, dict]:
    rc = main(["data", "verify", name, "--root", str(root), "--json", *extra])
    return rc, json.loads(capsys.readouterr().out)


# ---------------------------------------------------------------------------------------------- UAVDT


def test_uavdt_toolkit_layout_reads_what_the_official_layout_reads(tmp_path, capsys):
    text, boxes = boxes_text(9)
    frames = [f"img{k:06d}.jpg" for k in range(1, 10)]
    official, toolkit = tmp_path / "official", tmp_path / "toolkit"
    write(official / "anno" / "S0301_gt.txt", text)
    write_frames(official / "UAV-benchmark-S" / "S0301", frames, "S0301")
    write(toolkit / "anno" / "S0301_gt.txt", text)  # data_seq/<seq>/ + anno/<seq>_gt.txt (UAV toolkits)
    write_frames(toolkit / "data_seq" / "S0301", frames, "S0301")

    rc, report = verify_json(capsys, "uavdt", toolkit)
    assert rc == 0 and report["ok"] and report["sequences"] == 1 and report["frames"] == 9
    assert report["layout"].startswith("toolkit (data_seq/<seq>/")
    rc, report = verify_json(capsys, "uavdt", official)
    assert rc == 0 and report["layout"].startswith("official (UAV-benchmark-S/")

    a = build_dataset("uavdt", official).get_sequence("S0301")
    b = build_dataset("uavdt", toolkit).get_sequence("S0301")
    assert frame_bytes(a) == frame_bytes(b) and len(a) == 9
    np.testing.assert_array_equal(a.boxes, boxes)
    np.testing.assert_array_equal(b.boxes, boxes)
    np.testing.assert_array_equal(a.visible, b.visible)


def test_uavdt_without_any_frame_folder_names_all_three_layouts(tmp_path):
    write(tmp_path / "anno" / "S0301_gt.txt", "1,2,3,4\n")
    with pytest.raises(DatasetLayoutError, match=r"UAV-benchmark-S/<seq>/, sequences/<seq>/ or data_seq/<seq>/"):
        build_dataset("uavdt", tmp_path)


# ---------------------------------------------------------------------------------------------- UAV123@10fps


def make_uav123_10fps_pair(tmp_path: Path, name: str = "bird1_2") -> tuple[Path, Path, np.ndarray]:
    """The same sub-sequence in the official layout (range of a long folder) and the toolkit layout."""
    folder, start, end = UAV123_10FPS_TABLE[name]
    n = end - start + 1
    text, boxes = boxes_text(n)
    text = text.splitlines(True)
    text[3] = "NaN,NaN,NaN,NaN\n"  # target absent
    text = "".join(text)
    boxes[3] = np.nan
    att = "1,0,0,1,0,0,0,0,1,0,0,0\n"
    official, toolkit = tmp_path / "official", tmp_path / "toolkit"
    # Official: the whole video folder, the sub-sequence is frames start..end of it.
    names = [f"{k:06d}.jpg" for k in range(1, end + 1)]
    write_frames(official / "data_seq" / "UAV123_10fps" / folder, names, "pre")
    for k in range(start, end + 1):
        (official / "data_seq" / "UAV123_10fps" / folder / f"{k:06d}.jpg").write_bytes(fake_jpeg(f"{name} {k}"))
    write(official / "anno" / "UAV123_10fps" / f"{name}.txt", text)
    write(official / "anno" / "UAV123_10fps" / "att" / f"{name}.txt", att)
    # Toolkit: one folder per sub-sequence holding just its frames (renumbered from 1).
    (toolkit / "data_seq" / name).mkdir(parents=True)
    for i, k in enumerate(range(start, end + 1)):
        (toolkit / "data_seq" / name / f"{i + 1:06d}.jpg").write_bytes(fake_jpeg(f"{name} {k}"))
    write(toolkit / "anno" / f"{name}.txt", text)
    write(toolkit / "anno" / "att" / f"{name}.txt", att)
    return official, toolkit, boxes


def test_uav123_10fps_toolkit_layout_reads_what_the_official_layout_reads(tmp_path, capsys):
    official, toolkit, boxes = make_uav123_10fps_pair(tmp_path)
    rc, report = verify_json(capsys, "uav123_10fps", toolkit)
    assert report["layout"] == "toolkit (data_seq/<seq>/ + anno/<seq>.txt)"
    assert report["sequences"] == 1 and report["frames"] == 235 and not report["errors"]
    assert report["absent_rows"] == 1
    # Only the other 122 table entries are missing; the one present sequence reads cleanly.
    assert rc == 1 and len(report["missing_files"]) == 2 * 122
    rc, report = verify_json(capsys, "uav123_10fps", official)
    assert report["layout"].startswith("official (data_seq/UAV123_10fps/<folder>/")

    a = build_dataset("uav123_10fps", official).get_sequence("bird1_2")
    b = build_dataset("uav123_10fps", toolkit).get_sequence("bird1_2")
    assert len(a) == len(b) == 235 and frame_bytes(a) == frame_bytes(b)
    assert frame_bytes(b)[0] == fake_jpeg("bird1_2 259")  # the official range 259-493
    np.testing.assert_array_equal(a.boxes, b.boxes)
    np.testing.assert_array_equal(b.boxes, boxes)
    np.testing.assert_array_equal(a.visible, b.visible)
    assert a.attributes == b.attributes and b.attributes["SV"] and b.attributes["FM"] and not b.attributes["LR"]


def test_uav123_10fps_toolkit_layout_is_clean_when_complete_and_keeps_the_uav_tag(tmp_path, capsys):
    _, toolkit, boxes = make_uav123_10fps_pair(tmp_path)
    for name, (_, start, end) in UAV123_10FPS_TABLE.items():  # every other entry: tiny stand-ins
        if name != "bird1_2":
            write(toolkit / "anno" / f"{name}.txt", "1,2,3,4\n" * (end - start + 1))
            write_frames(toolkit / "data_seq" / name, [f"{k:06d}.jpg" for k in range(1, end - start + 2)], name)
    rc, report = verify_json(capsys, "uav123_10fps", toolkit)
    assert rc == 0 and report["ok"] and report["sequences"] == 123
    results = tmp_path / "gt_tracker"
    results.mkdir()
    write(results / "bird1_2.txt", "".join(",".join(f"{v:g}" for v in b) + "\n" for b in np.nan_to_num(boxes)))
    assert main(["eval", str(results), "--dataset", "uav123_10fps", "--root", str(toolkit), "--json",
                 "--sequences", "bird1_2"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["uav_tag"] and doc["convention"] == "ostrack (uav tag)"
    # The uav tag counts the NaN frame as a precision hit: 235 of 235.
    assert doc["trackers"]["gt_tracker"]["precision"] == pytest.approx(100.0)


def test_uav123_10fps_toolkit_layout_checks_rows_against_the_official_table(tmp_path):
    _, toolkit, _ = make_uav123_10fps_pair(tmp_path)
    write(toolkit / "anno" / "bird1_1.txt", "1,2,3,4\n" * 10)  # the official range 1-85 has 85 frames
    write_frames(toolkit / "data_seq" / "bird1_1", [f"{k:06d}.jpg" for k in range(1, 11)], "b")
    with pytest.raises(AnnotationError, match=r"bird1_1.txt: 10 rows, but the official range of bird1_1 is frames 1-"):
        build_dataset("uav123_10fps", toolkit).get_sequence("bird1_1")


def test_uav123_30fps_does_not_take_the_10fps_toolkit_layout(tmp_path):
    _, toolkit, _ = make_uav123_10fps_pair(tmp_path)
    with pytest.raises(DatasetLayoutError, match=r"expected anno/UAV123/\*\.txt"):
        build_dataset("uav123", toolkit)


# ---------------------------------------------------------------------------------------------- COCO


def test_coco_images_train2017_layout_reads_what_the_plain_layout_reads(tmp_path, capsys):
    data = {"images": [{"id": 1, "file_name": "000000000001.jpg"}, {"id": 2, "file_name": "000000000002.jpg"}],
            "annotations": [{"id": 10, "image_id": 1, "bbox": [1.5, 2.0, 30.0, 40.0], "iscrowd": 0},
                            {"id": 11, "image_id": 2, "bbox": [3.0, 4.0, 5.0, 6.0], "iscrowd": 0}]}
    plain, nested = tmp_path / "plain", tmp_path / "nested"
    for root, images in ((plain, plain / "train2017"), (nested, nested / "images" / "train2017")):
        write(root / "annotations" / "instances_train2017.json", json.dumps(data))
        write_frames(images, ["000000000001.jpg", "000000000002.jpg"], "coco")
    rc, report = verify_json(capsys, "coco", nested, "--split", "train2017")
    assert rc == 0 and report["ok"] and report["sequences"] == 2
    assert report["layout"] == "images (images/train2017/ + instances_train2017.json)"
    rc, report = verify_json(capsys, "coco", plain)
    assert rc == 0 and report["layout"] == "coco (train2017/ + instances_train2017.json)"
    a, b = build_dataset("coco", plain), build_dataset("coco", nested)
    assert a.sequence_names() == b.sequence_names() == ["10", "11"]
    for name in a.sequence_names():
        sa, sb = a.get_sequence(name), b.get_sequence(name)
        assert frame_bytes(sa) == frame_bytes(sb)
        np.testing.assert_array_equal(sa.boxes, sb.boxes)
    assert b.get_sequence("10").frames[0].endswith("images/train2017/000000000001.jpg")
    with pytest.raises(DatasetLayoutError, match=r"train2017/ or images/train2017/"):
        (nested / "images" / "train2017" / "000000000001.jpg").unlink()
        (nested / "images" / "train2017" / "000000000002.jpg").unlink()
        (nested / "images" / "train2017").rmdir()
        build_dataset("coco", nested)


# ---------------------------------------------------------------------------------------------- UAVTrack112

# The order stated by the benchmark's README (vision4robotics/SiamAPN, UAVTrack112/README.md).
README_ORDER = ["Fast Motion", "Low Resolution", "Long-term Tracking", "Aspect Ratio Change", "Scale Variation",
                "Partial Occlusion", "Full Occlusion", "Camera Motion", "Out-of-View", "Illumination Variation",
                "Low Illumination", "Viewpoint Change", "Similar Object"]
ABBREVIATION = {"Fast Motion": "FM", "Low Resolution": "LR", "Long-term Tracking": "LT",
                "Aspect Ratio Change": "ARC", "Scale Variation": "SV", "Partial Occlusion": "POC",
                "Full Occlusion": "FOC", "Camera Motion": "CM", "Out-of-View": "OV",
                "Illumination Variation": "IV", "Low Illumination": "LI", "Viewpoint Change": "VC",
                "Similar Object": "SOB"}


def test_uavtrack112_attribute_flags_decode_in_the_readme_order(tmp_path):
    text, _ = boxes_text(3)
    for i in range(13):
        name = f"seq{i:02d}"
        write(tmp_path / "anno" / f"{name}.txt", text)
        write(tmp_path / "att" / f"{name}.txt", ",".join("1" if k == i else "0" for k in range(13)) + "\n")
        write_frames(tmp_path / "data_seq" / name, [f"{k:05d}.jpg" for k in range(1, 4)], name)
    ds = build_dataset("uavtrack112", tmp_path)
    for i, full_name in enumerate(README_ORDER):
        attributes = ds.get_sequence(f"seq{i:02d}").attributes
        assert len(attributes) == 13
        assert [a for a, on in attributes.items() if on] == [ABBREVIATION[full_name]], full_name
    assert "BC" not in attributes and "LT" in attributes


# ---------------------------------------------------------------------------------------------- GOT-10k splits


def test_got10k_vot_split_files_counts_disjoint_in_range_and_unchanged_from_the_source():
    train, val = read_split_positions("vottrain"), read_split_positions("votval")
    assert len(train) == len(set(train)) == 7086
    assert len(val) == len(set(val)) == 1249
    assert not set(train) & set(val)
    assert min(train + val) >= 0 and max(train + val) <= 9334
    assert len(set(range(9335)) - set(train) - set(val)) == 1000  # the VOT-excluded sequences
    for split, fname in (("vottrain", "got10k_vot_train_split.txt"), ("votval", "got10k_vot_val_split.txt")):
        text = (resources.files("sbmvtrack.data") / "splits" / fname).read_text(encoding="utf-8")
        header = "".join(line for line in text.splitlines(True) if line.startswith("#"))
        body = "".join(line for line in text.splitlines(True) if not line.startswith("#"))
        claimed = re.search(r"sha256 is ([0-9a-f]{64})", header).group(1)
        assert hashlib.sha256(body.encode()).hexdigest() == claimed, fname
        assert f"'{split}'" in header


def make_got10k_list(root: Path, order: list[int]) -> list[str]:
    """A full 9335-name train/list.txt in the given order; only some sequence folders exist."""
    names = [f"GOT-10k_Train_{k + 1:06d}" for k in order]
    write(root / "train" / "list.txt", "".join(n + "\n" for n in names))
    return names


def test_got10k_vottrain_selects_by_position_in_list_txt(tmp_path):
    listing = make_got10k_list(tmp_path, list(reversed(range(9335))))  # not sorted: positions, not names
    first_train, first_val = read_split_positions("vottrain")[0], read_split_positions("votval")[0]
    for position in (first_train, first_val):
        folder = tmp_path / "train" / listing[position]
        write(folder / "groundtruth.txt", "1,2,3,4\n" * 3)
        write_frames(folder, [f"{k:08d}.jpg" for k in range(1, 4)], listing[position])
    train = build_dataset("got10k", tmp_path, split="vottrain")
    val = build_dataset("got10k", tmp_path, split="votval")
    assert len(train) == 7086 and len(val) == 1249
    assert train.sequence_names()[0] == listing[first_train] == f"GOT-10k_Train_{9335 - first_train:06d}"
    assert val.sequence_names()[0] == listing[first_val]
    excluded = sorted(set(range(9335)) - set(read_split_positions("vottrain")) - set(read_split_positions("votval")))
    assert listing[excluded[0]] not in set(train.sequence_names()) | set(val.sequence_names())
    seq = train.get_sequence(listing[first_train])
    assert len(seq) == 3 and seq.visible.all()
    assert "vottrain" in train.layout and "7086 positions" in train.layout
    assert len(build_dataset("got10k", tmp_path, split="train")) == 9335  # the folder: all of them


def test_got10k_position_split_needs_the_full_list(tmp_path):
    write(tmp_path / "train" / "list.txt", "GOT-10k_Train_000001\n")
    write(tmp_path / "train" / "GOT-10k_Train_000001" / "groundtruth.txt", "1,2,3,4\n")
    with pytest.raises(DatasetLayoutError, match=r"needs the full GOT-10k training list \(9335 names.*has 1"):
        build_dataset("got10k", tmp_path, split="vottrain")


def test_config_trains_on_got10k_vottrain():
    from sbmvtrack.foundation.config.loading import load_config

    for name in ("sbmvtrack", "sbmvtrack_s"):
        specs = {s.name: s for s in load_config(f"configs/{name}.yaml").data.datasets}
        assert specs["got10k"].split == "vottrain" and specs["lasot"].split == "train"


# ---------------------------------------------------------------------------------------------- meta_info.ini


def test_synthetic_meta_info_follows_the_real_line_order(tmp_path):
    generate_synthetic(tmp_path, BenchmarkPlan(n_train=1, n_test=0, seed=0, train_frames=2), workers=1)
    lines = (tmp_path / "train" / "GOT-10k_Train_000001" / "meta_info.ini").read_text().splitlines(True)
    keys = [line.split(":")[0] for line in lines]
    assert keys == ["[METAINFO]\n", "url", "begin", "end", "anno_fps", "object_class", "motion_class",
                    "major_class", "root_class", "motion_adverb", "resolution"]
    # OSTrack's reader: object_class = lines[5].split(': ')[-1][:-1], and so on for lines 6-9.
    assert lines[5].split(": ")[-1][:-1] == "synthetic target"
    assert lines[9].split(": ")[-1][:-1] == "smoothly"
