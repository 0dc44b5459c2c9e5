"""The shared annotation parsers: numpy's fast path gives exactly what the line reader gives, bad
files still fail naming the line, and numbered frame folders are built without listing them."""

from __future__ import annotations

import numpy as np
import pytest

from sbmvtrack.data import boxtext as bt
from sbmvtrack.data.boxtext import AnnotationError
from sbmvtrack.data.datasets import textfiles as tf

TABLES = {
    "comma": "1,2,3,4\n5,6,7,8\n",
    "mixed": "\ufeff12, 30\t8 9\n\n1;2;3;4\nNaN,nan,0,1e-3\n",
    "trailing": "1,2,3,4,\n5,6,7,8,\n",
    "one": "7 8 9 10",
}


@pytest.mark.parametrize("name", sorted(TABLES))
def test_fast_table_equals_the_line_reader(tmp_path, name):
    path = tmp_path / "gt.txt"
    path.write_text(TABLES[name], encoding="utf-8")
    assert bt._fast_table(path) is not None  # the fast path is taken for every clean file
    np.testing.assert_array_equal(bt.read_table(path), bt._slow_table(path, None))
    np.testing.assert_array_equal(bt.read_boxes(path), bt._slow_table(path, None).reshape(-1, 4))


def test_bad_files_still_name_the_line(tmp_path):
    path = tmp_path / "gt.txt"
    path.write_text("1,2,3,4\n5,6,x,8\n")
    with pytest.raises(AnnotationError, match=r"gt\.txt:2: 'x' is not a number"):
        bt.read_table(path)
    path.write_text("1,2,3,4\n5,6,7\n")
    with pytest.raises(AnnotationError, match=r"gt\.txt:2: expected 4 values, got 3"):
        bt.read_table(path)
    with pytest.raises(AnnotationError, match=r"gt\.txt:1: expected 5 values"):
        bt.read_table(tmp_path / "gt.txt", ncols=5)


def test_flags_fast_and_slow_agree(tmp_path):
    path = tmp_path / "flags.txt"
    for text in ("0,1,1,0,1\n", "0\n1\n2\n", "1.7\n-1.5\n"):
        path.write_text(text)
        assert bt.read_flags(path).tolist() == [int(float(t)) for t in bt.split_values(text.replace("\n", " "))]
    path.write_text("0,1\n1\n")  # ragged: the line reader takes it
    assert bt.read_flags(path).tolist() == [0, 1, 1]
    path.write_text("0\nmaybe\n")
    with pytest.raises(AnnotationError, match=r"flags\.txt:2: flag 'maybe'"):
        bt.read_flags(path)


def test_numbered_frames_follow_the_pattern_or_fall_back_to_listing(tmp_path):
    for i in range(1, 6):
        (tmp_path / f"{i:08d}.jpg").write_bytes(b"")
    named = tf.numbered_frames(tmp_path, 5, "{:08d}.jpg")
    assert named == [str(tmp_path / f"{i:08d}.jpg") for i in range(1, 6)]
    assert named == tf.list_images(tmp_path)  # the same as listing
    assert tf.numbered_frames(tmp_path, 6, "{:08d}.jpg") is None  # the last one is missing
    assert tf.numbered_frames(tmp_path, 4, "{:08d}.jpg") is None  # a frame after the last row: listing decides
    with pytest.raises(tf.FrameCountError, match="5 images, but gt.txt has 4 rows"):  # and refuses it
        tf.match_frames(tmp_path, 4, "gt.txt", pattern="{:08d}.jpg")
    (tmp_path / "00000003.jpg").unlink()  # a hole: the path stays in place (a failed read later, no shift)
    assert tf.match_frames(tmp_path, 5, "gt.txt", pattern="{:08d}.jpg")[2].endswith("00000003.jpg")
    with pytest.raises(tf.FrameCountError):  # listing would shift every later frame: it is refused
        tf.match_frames(tmp_path, 5, "gt.txt")
    (tmp_path / "00000000.jpg").write_bytes(b"")  # a frame before the first number: listing decides
    assert tf.numbered_frames(tmp_path, 4, "{:08d}.jpg") is None


def test_format_boxes_marks_absent_rows_only_when_asked():
    boxes = np.array([[1.5, -2.7, 3, 4], [np.nan, 1, 2, 3], [1, 2, np.inf, 4]])
    assert bt.format_boxes(boxes[:1]) == "1.5000,-2.7000,3.0000,4.0000\n"
    assert bt.format_boxes(boxes[:1], int_boxes=True) == "1,-2,3,4\n"  # truncated toward zero
    assert bt.format_boxes(boxes[1:]) == "nan,1.0000,2.0000,3.0000\n1.0000,2.0000,inf,4.0000\n"  # kept as they are
    assert bt.format_boxes(boxes, int_boxes=True, absent_rows=True) == f"1,-2,3,4\n{bt.ABSENT_ROW}\n{bt.ABSENT_ROW}\n"
    with pytest.raises(ValueError, match="cannot hold NaN"):
        bt.format_boxes(boxes, int_boxes=True)
