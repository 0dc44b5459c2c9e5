"""Result files: atomic writing, float / int-truncated boxes, comma / tab / space parsing, clear errors."""

import numpy as np
import pytest

from sbmvtrack.evaluation.results import (
    ResultFileError,
    read_boxes,
    read_json,
    read_times,
    write_boxes,
    write_json,
    write_times,
)

BOXES = np.array([[10.25, 20.5, 30.125, 40.0], [-3.7, 0.0, 12.9, 7.5], [1e3, 2.0, 0.5, 0.25]])


def test_float_boxes_round_trip(tmp_path):
    path = tmp_path / "seq.txt"
    write_boxes(path, BOXES)
    lines = path.read_text().splitlines()
    assert lines[0] == "10.2500,20.5000,30.1250,40.0000"
    np.testing.assert_allclose(read_boxes(path), BOXES)
    assert [p.name for p in tmp_path.iterdir()] == ["seq.txt"]  # no temp file left behind


def test_int_boxes_truncate_toward_zero(tmp_path):
    path = tmp_path / "seq.txt"
    write_boxes(path, BOXES, int_boxes=True)
    assert path.read_text().splitlines() == ["10,20,30,40", "-3,0,12,7", "1000,2,0,0"]


@pytest.mark.parametrize("sep", [",", "\t", " ", ", ", "  \t", ";"])
def test_read_accepts_common_separators(tmp_path, sep):
    path = tmp_path / "foreign.txt"
    rows = [f"1.5{sep}2{sep}3{sep}4", f"NaN{sep}NaN{sep}NaN{sep}NaN", f"5{sep}6{sep}7{sep}8"]
    path.write_text("\n".join(rows) + "\n\n")  # trailing blank lines are fine
    boxes = read_boxes(path, expected_len=3)
    np.testing.assert_allclose(boxes[0], [1.5, 2, 3, 4])
    assert np.isnan(boxes[1]).all()
    np.testing.assert_allclose(boxes[2], [5, 6, 7, 8])


def test_windows_line_endings_and_bom(tmp_path):
    path = tmp_path / "crlf.txt"
    path.write_bytes(b"\xef\xbb\xbf1,2,3,4\r\n5,6,7,8\r\n")
    np.testing.assert_allclose(read_boxes(path), [[1, 2, 3, 4], [5, 6, 7, 8]])


def test_errors_name_file_and_line(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text("1,2,3,4\n1,2,3\n")
    with pytest.raises(ResultFileError, match=r"bad\.txt:2: expected 4 values"):
        read_boxes(path)
    path.write_text("1,2,3,4\n1,2,x,4\n")
    with pytest.raises(ResultFileError, match=r"bad\.txt:2: not a number"):
        read_boxes(path)
    path.write_text("1,2,3,4\n\n1,2,3,4\n")
    with pytest.raises(ResultFileError, match=r"bad\.txt:2: expected 4 values"):
        read_boxes(path)
    path.write_text("1,2,3,4\n" * 3)
    with pytest.raises(ResultFileError, match=r"bad\.txt: 3 boxes, but the sequence has 4 frames"):
        read_boxes(path, expected_len=4)
    with pytest.raises(ResultFileError, match="result file not found: .*missing.txt"):
        read_boxes(tmp_path / "missing.txt")


def test_failed_write_keeps_the_old_file(tmp_path):
    path = tmp_path / "seq.txt"
    write_boxes(path, BOXES)
    before = path.read_text()
    with pytest.raises(ValueError):
        write_boxes(path, np.array([[np.nan, 0, 1, 1]]), int_boxes=True)
    assert path.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq.txt"]


def test_times_and_json(tmp_path):
    write_times(tmp_path / "t.txt", [0.5, 0.0125])
    np.testing.assert_allclose(read_times(tmp_path / "t.txt"), [0.5, 0.0125])
    write_json(tmp_path / "r.json", {"frames": 3, "rates": {"a": 0.25}})
    assert read_json(tmp_path / "r.json") == {"frames": 3, "rates": {"a": 0.25}}
    (tmp_path / "broken.json").write_text('{"frames": 3,\n oops}')
    with pytest.raises(ResultFileError, match=r"broken\.json:2: invalid JSON"):
        read_json(tmp_path / "broken.json")
    (tmp_path / "t2.txt").write_text("0.1\nfast\n")
    with pytest.raises(ResultFileError, match=r"t2\.txt:2"):
        read_times(tmp_path / "t2.txt")
