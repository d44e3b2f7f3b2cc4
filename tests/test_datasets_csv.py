import re

import numpy as np
import pytest

from socialpose_core.datasets import DataError
from socialpose_core.datasets import csv_table


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "cache"))


def _table(path, frames=200, agents=2, sep=",", header=("frame", "agent", "px", "py"), gap=None, pose=False):
    cols = list(header) + ([f"j{i}_{c}" for i in range(17) for c in "xyz"] if pose else [])
    lines = [sep.join(cols)]
    for k in range(frames):
        for a in range(agents):
            if gap is not None and a == 0 and k == gap:
                continue
            row = [str(k * 2), f"id{a}", f"{0.5 * k:.3f}", f"{a * 1.5:.3f}"]
            if pose:
                row += [("" if (i == 3 and k == 5) else f"{0.5 * k + 0.01 * i:.3f}") if c == "x" else f"{0.02 * i:.3f}"
                        for i in range(17) for c in "xyz"]
            lines.append(sep.join(row))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_column_mapping_fps_and_time_split(tmp_path):
    f = _table(tmp_path / "t.csv")
    d = csv_table.load(str(f), {"columns": "frame,agent,px,py", "fps": "2.5"})
    n = len(d.train) + len(d.val) + len(d.test)
    assert d.protocol.obs_len == 8 and n > 0 and len(d.train) > len(d.test) > 0
    s = d.train[0]
    np.testing.assert_allclose(np.diff(s.traj[0, :, 0]), 0.5, atol=1e-5)  # frame step 2 detected
    assert s.meta.scene_id.startswith("t/0/id")
    last_train = max(int(x.meta.scene_id.split("/")[1]) for x in d.train)
    first_test = min(int(x.meta.scene_id.split("/")[1]) for x in d.test)
    assert first_test > last_train + 2 * 19  # contiguous blocks: no overlap


def test_tab_no_header_and_keypoints(tmp_path):
    f = _table(tmp_path / "k.tsv", sep="\t", pose=True)
    d = csv_table.load(str(f), {"columns": "frame,agent,px,py", "pose3d": "j{i}_{c}", "skeleton3d": "h36m_17",
                                "delimiter": "tab", "obs": "4", "pred": "4", "split": "1,0,0"})
    s = d.train[0]
    assert s.pose3d.shape == (s.num_agents, 8, 17, 3)
    np.testing.assert_allclose(s.pose3d[0, 0, 1], [0.01, 0.02, 0.02], atol=1e-5)
    assert not s.joint_valid3d[0, 5, 3] and s.joint_valid3d[0, 5, 4]


def test_no_scene_explains_why(tmp_path):
    short = _table(tmp_path / "short.csv", frames=10)
    with pytest.raises(DataError, match="too short"):
        csv_table.load(str(short), {"columns": "frame,agent,px,py", "split": "1,0,0"})
    gaps = _table(tmp_path / "gaps.csv", frames=30, agents=1, gap=15)
    with pytest.raises(DataError, match="gaps"):
        csv_table.load(str(gaps), {"columns": "frame,agent,px,py", "split": "1,0,0"})
    with pytest.raises(DataError, match="no column 'id'"):
        csv_table.load(str(gaps), {})


def test_bad_rows_named_and_skipped(tmp_path):
    f = _table(tmp_path / "b.csv")
    f.write_text(f.read_text() + "3,id0,1.0,nan\n4,id0\n")
    with pytest.raises(DataError, match=r"b.csv:402: .*NaN"):
        csv_table.load(str(f), {"columns": "frame,agent,px,py"})
    d = csv_table.load(str(f), {"columns": "frame,agent,px,py", "skip_bad": "true"})
    assert "skipped 2" in d.description


# -- issue 18: silent garbage and tracebacks ----------------------------------------------------

COLS = {"columns": "frame,agent,px,py"}


@pytest.mark.parametrize("key, value, expected", [
    ("frame_step", "0", "a finite number > 0"),
    ("frame_step", "nan", "a finite number > 0"),
    ("frame_step", "-2", "a finite number > 0"),  # was reported as a duplicated row
    ("delimiter", "ab", "one character"),
    ("delimiter", '"', "one character"),
    ("pose3d", "{k}", "a pattern with"),  # KeyError before
    ("pose3d", "j{i", "a pattern with"),
    ("pose3d", "j{i}", r"\{i\} or \{name\}, and \{c\}, in the pattern \(it names the same column"),
    ("fps", "inf", r"a finite number in \(0, 10000\]"),
    ("fps", "1e308", r"a finite number in \(0, 10000\]"),
    ("protocol_fps", "nan", r"a finite number in \(0, 10000\]"),
    ("split", "nan,0,0", "three shares"),
    ("split", "inf,1,1", "three shares"),
    ("columns", "frame,frame,px,py", "four different columns"),
    ("obs", "0", r"an integer in \[1, 10000\]"),
    ("stride", "-1", "an integer >= 1"),
    ("neighbour_radius", "-1", "a finite number >= 0"),
    ("units", "km", "m or px"),
])
def test_a_bad_option_is_one_line_naming_it(tmp_path, key, value, expected):
    f = _table(tmp_path / "t.csv", frames=60, pose=True)
    options = {**COLS, "obs": "4", "pred": "4", key: value}
    if key == "pose3d":
        options["skeleton3d"] = "h36m_17"
    with pytest.raises(DataError, match=rf"^--data-opt {re.escape(key)}={re.escape(value)}: expected {expected}") as err:
        csv_table.load(str(f), options)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("cell, column, expected", [
    ("1e300", "'px' \\(x\\)", "a coordinate within"),  # inf after the float32 cast, then quietly invalid
    ("-inf", "'py' \\(y\\)", "a coordinate within"),
    ("abc", "'px' \\(x\\)", "a number"),
    ("", "'frame' \\(frame\\)", "a number, not empty or NaN"),
])
def test_a_bad_cell_is_named_at_its_line_and_column(tmp_path, cell, column, expected):
    f = _table(tmp_path / "t.csv", frames=60)
    lines = f.read_text().split("\n")
    cells = lines[5].split(",")
    cells[{"'px' \\(x\\)": 2, "'py' \\(y\\)": 3, "'frame' \\(frame\\)": 0}[column]] = cell
    lines[5] = ",".join(cells)
    f.write_text("\n".join(lines))
    with pytest.raises(DataError, match=rf"t.csv:6: column {column} is '{re.escape(cell)}'; expected {expected}"):
        csv_table.load(str(f), COLS)


def test_a_keypoint_beyond_range_is_named_and_an_extra_field_is_refused(tmp_path):
    f = _table(tmp_path / "t.csv", frames=60, pose=True)
    options = {**COLS, "pose3d": "j{i}_{c}", "skeleton3d": "h36m_17", "obs": "4", "pred": "4"}
    lines = f.read_text().split("\n")
    cells = lines[3].split(",")
    cells[4 + 3 * 2 + 1] = "inf"  # j2_y
    f.write_text("\n".join(lines[:3] + [",".join(cells)] + lines[4:]))
    with pytest.raises(DataError, match=r"t.csv:4: column 'j2_y' is 'inf'; expected a coordinate within"):
        csv_table.load(str(f), options)
    f.write_text("\n".join(lines[:3] + [lines[3] + ",7"] + lines[4:]))
    with pytest.raises(DataError, match=r"t.csv:4: 56 fields; expected 55"):
        csv_table.load(str(f), options)


def test_an_excel_export_with_a_byte_order_mark_and_crlf_reads_like_the_plain_table(tmp_path):
    plain = _table(tmp_path / "plain.csv", frames=60)
    excel = tmp_path / "excel.csv"
    excel.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes().replace(b"\n", b"\r\n"))
    a, b = (csv_table.load(str(p), COLS) for p in (plain, excel))
    assert len(a.train) == len(b.train) > 0 and len(a.test) == len(b.test)
    for x, y in zip(a.train + a.test, b.train + b.test):
        np.testing.assert_array_equal(x.traj, y.traj)
        assert x.meta.scene_id.split("/", 1)[1] == y.meta.scene_id.split("/", 1)[1]


def test_a_duplicated_row_names_both_lines(tmp_path):
    f = _table(tmp_path / "t.csv", frames=60)
    lines = f.read_text().split("\n")
    f.write_text("\n".join(lines[:9] + [lines[4]] + lines[9:]))
    with pytest.raises(DataError, match=r"t.csv:10: agent 'id1' has a second row at frame 2 \(the first is line 5\)"):
        csv_table.load(str(f), COLS)


def test_a_nul_byte_is_named_at_its_line(tmp_path):
    f = _table(tmp_path / "t.csv", frames=60)
    lines = f.read_text().split("\n")
    lines[6] = lines[6].replace("id1", "id\x001")  # would be another agent
    f.write_text("\n".join(lines))
    with pytest.raises(DataError, match=r"t.csv:7: a NUL byte; expected a table"):
        csv_table.load(str(f), COLS)


def test_a_carriage_return_inside_a_row_is_refused_not_the_end_of_the_row(tmp_path):
    f = _table(tmp_path / "t.csv", frames=60)
    lines = f.read_text().split("\n")
    f.write_text("\n".join(lines[:5] + [lines[5] + "\r" + lines[6]] + lines[7:]))  # the second half was dropped
    with pytest.raises(DataError, match=r"t.csv:6: cannot split the row"):
        csv_table.load(str(f), COLS)


def test_a_stray_frame_is_named_not_taken_as_the_frame_step(tmp_path):
    f = _table(tmp_path / "t.csv", frames=60)  # frames 0, 2, 4, ...
    lines = f.read_text().split("\n")
    lines[20] = "3" + lines[20][lines[20].index(","):]  # the frame step became 1: every track had gaps
    f.write_text("\n".join(lines))
    with pytest.raises(DataError, match=r"t.csv:21: frame 3 is off the frame step 2"):
        csv_table.load(str(f), COLS)
    d = csv_table.load(str(f), {**COLS, "skip_bad": "true"})
    assert "skipped 1" in d.description and d.protocol.fps == 2.5
