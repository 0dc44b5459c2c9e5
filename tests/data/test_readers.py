"""Every dataset reader on a fixture written in that dataset's real on-disk layout."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sbmvtrack.data.boxtext import read_boxes
from sbmvtrack.data.datasets import DATASET_NAMES, AnnotationError, DatasetLayoutError, build_dataset
from sbmvtrack.data.datasets.lasot import LASOT_TEST
from sbmvtrack.data.datasets.textfiles import FrameCountError, list_images
from sbmvtrack.data.datasets.uav123_tables import UAV20L_TABLE, UAV123_10FPS_TABLE, UAV123_TABLE


def touch_frames(folder: Path, names: list[str]) -> None:
    # Readers only list frame files, they never decode them: empty files are enough here.
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        (folder / name).write_bytes(b"")


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def box_rows(n: int, sep: str = ",") -> tuple[str, np.ndarray]:
    boxes = np.array([[10 + i, 20 + 2 * i, 30 + i % 3, 40] for i in range(n)], dtype=float)
    return "".join(sep.join(f"{v:g}" for v in b) + "\n" for b in boxes), boxes


# ---------------------------------------------------------------------------------------------- tables


def test_lasot_test_protocol_has_four_sequences_of_each_of_70_classes():
    assert len(LASOT_TEST) == 280 and len({n.rsplit("-", 1)[0] for n in LASOT_TEST}) == 70
    assert {"airplane-1", "volleyball-19", "rubicCube-14"} <= LASOT_TEST


def test_uav123_tables_match_the_official_counts_and_examples():
    assert len(UAV123_TABLE) == 123 and len({v[0] for v in UAV123_TABLE.values()}) == 91
    assert len(UAV123_10FPS_TABLE) == 123 and len(UAV20L_TABLE) == 20
    assert UAV123_TABLE["person19_1"] == ("person19", 1, 1243)
    assert UAV123_TABLE["person19_2"] == ("person19", 1243, 2791)
    assert UAV123_TABLE["person19_3"] == ("person19", 2791, 4357)
    assert UAV123_TABLE["bird1_2"] == ("bird1", 775, 1477)
    assert UAV123_TABLE["car1_s"] == ("car1_s", 1, 1475)
    # The 10 fps table is its own (not the 30 fps one divided by three).
    assert UAV123_10FPS_TABLE["bird1_2"] == ("bird1", 259, 493)
    assert UAV123_10FPS_TABLE["uav1_3"] == ("uav1", 825, 1157)


def test_numeric_frame_sort(tmp_path):
    touch_frames(tmp_path, ["img10.jpg", "img2.jpg", "img1.jpg", "notes.txt"])
    assert [Path(p).name for p in list_images(tmp_path)] == ["img1.jpg", "img2.jpg", "img10.jpg"]


def test_read_boxes_errors_name_file_and_line(tmp_path):
    path = write(tmp_path / "gt.txt", "1,2,3,4\n1,2,x,4\n")
    with pytest.raises(AnnotationError, match=r"gt.txt:2: 'x' is not a number"):
        read_boxes(path)
    path = write(tmp_path / "gt2.txt", "1,2,3,4\n1,2,3\n")
    with pytest.raises(AnnotationError, match=r"gt2.txt:2: expected 4 values"):
        read_boxes(path)


# ---------------------------------------------------------------------------------------------- training sets


def make_lasot(root: Path) -> np.ndarray:
    for name in ("airplane-1", "airplane-2", "bird-3"):
        folder = root / name.split("-")[0] / name
        text, boxes = box_rows(12)
        text = text.splitlines(True)
        text[7] = "5,5,0,9\n"  # w = 0: not visible
        write(folder / "groundtruth.txt", "".join(text))
        flags_occ = ["0"] * 12
        flags_occ[2] = "1"
        flags_oov = ["0"] * 12
        flags_oov[4] = "1"
        write(folder / "full_occlusion.txt", ",".join(flags_occ) + "\n")
        write(folder / "out_of_view.txt", ",".join(flags_oov) + "\n")
        touch_frames(folder / "img", [f"{k:08d}.jpg" for k in range(1, 13)])
    write(root / "testing_set.txt", "bird-3\n")
    return boxes


def test_lasot(tmp_path):
    boxes = make_lasot(tmp_path)
    with pytest.raises(ValueError, match=r"lasot: choose a split: 'train' .* or 'test'"):
        build_dataset("lasot", tmp_path)  # as OSTrack: never train and test sets mixed by default
    ds = build_dataset("lasot", tmp_path, split="all")
    assert ds.sequence_names() == ["airplane-1", "airplane-2", "bird-3"]
    seq = ds.get_sequence("airplane-2")
    assert len(seq) == 12 and Path(seq.frames[9]).name == "00000010.jpg"
    np.testing.assert_array_equal(seq.boxes[0], boxes[0])
    assert seq.boxes[7, 2] == 0
    expected = np.ones(12, bool)
    expected[[2, 4, 7]] = False  # occluded, out of view, w = 0
    np.testing.assert_array_equal(seq.visible, expected)
    assert build_dataset("lasot", tmp_path, split="test").sequence_names() == ["bird-3"]  # the names file
    (tmp_path / "testing_set.txt").unlink()  # without one: the official 280-sequence test protocol
    assert build_dataset("lasot", tmp_path, split="test").sequence_names() == ["airplane-1", "bird-3"]
    assert build_dataset("lasot", tmp_path, split="train").sequence_names() == ["airplane-2"]
    with pytest.raises(DatasetLayoutError, match="names file"):
        build_dataset("lasot", tmp_path, split=str(tmp_path / "nope.txt"))


def make_got10k(root: Path) -> None:
    folder = root / "train" / "GOT-10k_Train_000001"
    text, _ = box_rows(11)
    lines = text.splitlines(True)
    lines[6] = "4,4,8,0\n"
    write(folder / "groundtruth.txt", "".join(lines))
    write(folder / "absence.label", "".join("1\n" if k == 2 else "0\n" for k in range(11)))
    write(folder / "cover.label", "".join("0\n" if k == 4 else "8\n" for k in range(11)))
    write(folder / "meta_info.ini", "[METAINFO]\nobject_class: car\n")
    touch_frames(folder, [f"{k:08d}.jpg" for k in range(1, 12)])
    write(root / "train" / "list.txt", "GOT-10k_Train_000001\n")
    test = root / "test" / "GOT-10k_Test_000001"
    write(test / "groundtruth.txt", "1,2,3,4\n")
    touch_frames(test, [f"{k:08d}.jpg" for k in range(1, 6)])
    write(root / "test" / "list.txt", "GOT-10k_Test_000001\n")


def test_got10k(tmp_path):
    make_got10k(tmp_path)
    seq = build_dataset("got10k", tmp_path)[0]
    assert seq.name == "GOT-10k_Train_000001" and len(seq) == 11
    expected = np.ones(11, bool)
    expected[[2, 4, 6]] = False  # absent, cover 0, h = 0
    np.testing.assert_array_equal(seq.visible, expected)
    # The split folder itself also works as the root.
    assert build_dataset("got10k", tmp_path / "train").sequence_names() == ["GOT-10k_Train_000001"]
    test = build_dataset("got10k", tmp_path, split="test")[0]
    assert len(test) == 5 and test.visible.tolist() == [True, False, False, False, False]
    assert np.isnan(test.boxes[1:]).all()


def test_trackingnet_numeric_frames_and_chunks(tmp_path):
    for chunk, video in ((0, "vidA"), (1, "vidB")):
        text, _ = box_rows(12)
        write(tmp_path / f"TRAIN_{chunk}" / "anno" / f"{video}.txt", text)
        touch_frames(tmp_path / f"TRAIN_{chunk}" / "frames" / video, [f"{k}.jpg" for k in range(12)])
    ds = build_dataset("trackingnet", tmp_path)
    assert ds.sequence_names() == ["TRAIN_0/vidA", "TRAIN_1/vidB"]
    seq = ds.get_sequence("TRAIN_0/vidA")
    assert [Path(f).name for f in seq.frames[8:12]] == ["8.jpg", "9.jpg", "10.jpg", "11.jpg"]
    assert seq.visible.all()
    assert build_dataset("trackingnet", tmp_path, chunks=[1]).sequence_names() == ["TRAIN_1/vidB"]
    with pytest.raises(DatasetLayoutError, match="TRAIN_5/anno"):
        build_dataset("trackingnet", tmp_path, chunks=[5])
    write(tmp_path / "TEST" / "anno" / "vidC.txt", "1,2,3,4\n")  # the test chunk: first frame only
    touch_frames(tmp_path / "TEST" / "frames" / "vidC", [f"{k}.jpg" for k in range(11)])
    test = build_dataset("trackingnet", tmp_path, split="test").get_sequence("TEST/vidC")
    assert len(test) == 11 and test.visible.sum() == 1 and Path(test.frames[10]).name == "10.jpg"


def test_coco_non_crowd_annotations_are_one_frame_sequences(tmp_path):
    data = {
        "images": [{"id": 1, "file_name": "000000000001.jpg"}, {"id": 2, "file_name": "000000000002.jpg"}],
        "annotations": [
            {"id": 10, "image_id": 1, "bbox": [1.5, 2.0, 30.0, 40.0], "iscrowd": 0},
            {"id": 11, "image_id": 2, "bbox": [0, 0, 100, 90], "iscrowd": 1},
            {"id": 12, "image_id": 2, "bbox": [5, 6, 0, 7], "iscrowd": 0},
        ],
    }
    write(tmp_path / "annotations" / "instances_train2017.json", json.dumps(data))
    (tmp_path / "train2017").mkdir()
    ds = build_dataset("coco", tmp_path)
    assert not ds.is_video and ds.sequence_names() == ["10", "12"]
    seq = ds.get_sequence("10")
    assert len(seq) == 1 and seq.frames[0].endswith("train2017/000000000001.jpg")
    np.testing.assert_array_equal(seq.boxes[0], [1.5, 2.0, 30.0, 40.0])
    assert seq.visible.tolist() == [True] and ds.get_sequence("12").visible.tolist() == [False]
    assert build_dataset("coco", tmp_path, split="train2017").sequence_names() == ["10", "12"]
    with pytest.raises(DatasetLayoutError, match="instances_val2017.json"):
        build_dataset("coco", tmp_path, split="val")


# ---------------------------------------------------------------------------------------------- benchmarks


def make_uav123_bird(root: Path, sub: str = "UAV123", last: int = 2437) -> None:
    touch_frames(root / "data_seq" / sub / "bird1", [f"{k:06d}.jpg" for k in range(1, last + 1)])


def test_uav123_subsequence_ranges_nan_and_attributes(tmp_path):
    make_uav123_bird(tmp_path)
    anno = tmp_path / "anno" / "UAV123"
    rows = ["10,20,30,40"] * (2437 - 1573 + 1)
    rows[5] = "NaN,NaN,NaN,NaN"
    write(anno / "bird1_3.txt", "\n".join(rows) + "\n")
    write(anno / "bird1_1.txt", "1,2,3,4\n" * 253)
    write(anno / "att" / "bird1_3.txt", "1,0,0,1,0,0,1,0,0,0,1,0\n")
    ds = build_dataset("uav123", tmp_path)
    assert ds.sequence_names() == ["bird1_1", "bird1_3"]  # table order, only annotated ones
    seq = ds.get_sequence("bird1_3")
    assert len(seq) == 865
    assert Path(seq.frames[0]).name == "001573.jpg" and Path(seq.frames[-1]).name == "002437.jpg"
    assert np.isnan(seq.boxes[5]).all() and not seq.visible[5] and seq.visible[0] and seq.visible.sum() == 864
    assert seq.attributes["SV"] and seq.attributes["FM"] and seq.attributes["OV"] and not seq.attributes["LR"]
    assert len(ds.get_sequence("bird1_1")) == 253
    assert str(anno / "bird1_2.txt") in ds.missing_entries()
    write(anno / "bird1_2.txt", "1,2,3,4\n" * 10)  # the official range is 775-1477: 703 rows
    with pytest.raises(AnnotationError, match="frames 775-1477"):
        ds.get_sequence("bird1_2")


def test_uav123_10fps_and_uav20l_use_their_own_tables(tmp_path):
    make_uav123_bird(tmp_path, "UAV123_10fps", last=813)
    write(tmp_path / "anno" / "UAV123_10fps" / "bird1_2.txt", "1,2,3,4\n" * (493 - 259 + 1))
    seq = build_dataset("uav123_10fps", tmp_path).get_sequence("bird1_2")
    assert len(seq) == 235 and Path(seq.frames[0]).name == "000259.jpg"
    make_uav123_bird(tmp_path)
    write(tmp_path / "anno" / "UAV20L" / "bird1.txt", "1,2,3,4\n" * 2437)
    assert len(build_dataset("uav20l", tmp_path).get_sequence("bird1")) == 2437


def test_uav123_missing_frames_and_wrong_layout(tmp_path):
    touch_frames(tmp_path / "data_seq" / "UAV123" / "bike2", [f"{k:06d}.jpg" for k in range(1, 553) if k != 100])
    write(tmp_path / "anno" / "UAV123" / "bike2.txt", "1,2,3,4\n" * 553)
    with pytest.raises(FrameCountError, match="first 100"):
        build_dataset("uav123", tmp_path).get_sequence("bike2")
    with pytest.raises(DatasetLayoutError, match=r"expected anno/UAV123/\*\.txt under"):
        build_dataset("uav123", tmp_path / "data_seq")


def test_uavdt_both_layouts(tmp_path):
    text, boxes = box_rows(12)
    for frames_dir in ("UAV-benchmark-S", "sequences"):
        root = tmp_path / frames_dir
        write(root / "anno" / "S0101_gt.txt", text)
        write(root / "anno" / "att" / "S0101_att.txt", "1,0,0,1,0,0,0,0,1\n")
        touch_frames(root / frames_dir / "S0101", [f"img{k:06d}.jpg" for k in range(1, 13)])
        seq = build_dataset("uavdt", root).get_sequence("S0101")
        assert len(seq) == 12 and Path(seq.frames[10]).name == "img000011.jpg"
        np.testing.assert_array_equal(seq.boxes, boxes)
        assert seq.attributes["BC"] and seq.attributes["SO"] and seq.attributes["LO"] and not seq.attributes["CM"]
    with pytest.raises(DatasetLayoutError, match="_gt.txt"):
        build_dataset("uavdt", tmp_path)


def test_visdrone_sot_and_the_mot_format_error(tmp_path):
    text, boxes = box_rows(12)
    write(tmp_path / "annotations" / "uav0000011_00000_s.txt", text)
    touch_frames(tmp_path / "sequences" / "uav0000011_00000_s", [f"img{k:07d}.jpg" for k in range(1, 13)])
    for name in ("visdrone2018", "visdrone2019"):
        seq = build_dataset(name, tmp_path).get_sequence("uav0000011_00000_s")
        assert len(seq) == 12 and Path(seq.frames[-1]).name == "img0000012.jpg"
        np.testing.assert_array_equal(seq.boxes, boxes)
    write(tmp_path / "annotations" / "uav0000013_00000_s.txt", "1,1,10,20,30,40,1,4,0,0\n" * 12)
    touch_frames(tmp_path / "sequences" / "uav0000013_00000_s", [f"img{k:07d}.jpg" for k in range(1, 13)])
    with pytest.raises(AnnotationError, match="VisDrone MOT annotation format"):
        build_dataset("visdrone2018", tmp_path).get_sequence("uav0000013_00000_s")


@pytest.mark.parametrize("sep", [",", "\t", " ", ", "])
def test_uavtrack112_separators(tmp_path, sep):
    text, boxes = box_rows(12, sep)
    write(tmp_path / "anno" / "car 1.txt", text)
    write(tmp_path / "att" / "car 1.txt", sep.join(["1"] + ["0"] * 12) + "\n")
    touch_frames(tmp_path / "data_seq" / "car 1", [f"{k:05d}.jpg" for k in range(1, 13)])
    seq = build_dataset("uavtrack112", tmp_path).get_sequence("car 1")
    np.testing.assert_array_equal(seq.boxes, boxes)
    assert seq.visible.all() and sum(seq.attributes.values()) == 1 and len(seq.attributes) == 13


def test_uavtrack112_long_term_subset(tmp_path):
    text, _ = box_rows(12)
    write(tmp_path / "anno" / "bike1.txt", text)
    write(tmp_path / "anno_l" / "group1.txt", text)
    for name in ("bike1", "group1"):
        touch_frames(tmp_path / "data_seq" / name, [f"{k:05d}.jpg" for k in range(1, 13)])
    assert build_dataset("uavtrack112", tmp_path).sequence_names() == ["bike1"]
    assert build_dataset("uavtrack112_l", tmp_path).sequence_names() == ["group1"]


def test_frame_count_shortfall_is_an_error(tmp_path):
    text, _ = box_rows(12)
    write(tmp_path / "annotations" / "s.txt", text)
    touch_frames(tmp_path / "sequences" / "s", [f"img{k:07d}.jpg" for k in range(1, 10)])
    with pytest.raises(FrameCountError, match="9 images"):
        build_dataset("visdrone2018", tmp_path).get_sequence("s")


def test_registry_names_and_unknown_name(tmp_path):
    for name in ("lasot", "got10k", "trackingnet", "coco", "uav123", "uav123_10fps", "uavdt", "visdrone2018",
                 "visdrone2019", "uavtrack112", "uavtrack112_l", "synthetic", "synthetic_train"):
        assert name in DATASET_NAMES
    with pytest.raises(ValueError, match="unknown dataset 'otb'"):
        build_dataset("otb", tmp_path)
    with pytest.raises(DatasetLayoutError, match="does not exist"):
        build_dataset("uav123", tmp_path / "nowhere")
