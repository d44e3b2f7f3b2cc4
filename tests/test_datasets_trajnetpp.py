import json
import re
from pathlib import Path

import numpy as np
import pytest

from socialpose_core.datasets import DataError
from socialpose_core.datasets import trajnetpp

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "cache"))


def _write(path, rows):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(r if isinstance(r, str) else json.dumps(r) for r in rows) + "\n")
    return path


def _pose_rows(j=22, null_joint=None, extra=None):
    rows = [{"scene": {"id": 0, "p": 1, "s": 0, "e": 200, "fps": 2.5, "tag": [2, []]}}]
    for k in range(21):
        for p, y0 in ((1, 0.0), (2, 2.0)):
            tr = {"f": k * 10, "p": p, "x": 0.4 * k, "y": y0}
            for i in range(j):
                # absolute camera-free joints: pelvis (hips 16, 19) at the track + height i/10
                tr[f"x{i}"] = 0.4 * k + (0.1 if i == 16 else -0.1 if i == 19 else 0.0)
                tr[f"y{i}"] = y0
                tr[f"z{i}"] = 1.0 + i / 100.0
                tr[f"xx{i}"] = 100.0 + i
                tr[f"yy{i}"] = 200.0 + 3 * i
                tr[f"v{i}"] = 1
            if null_joint is not None and k == 3 and p == 1:
                for c in ("x", "y", "z"):
                    tr[f"{c}{null_joint}"] = None
            if extra:
                tr.update(extra)
            rows.append({"track": tr})
    return rows


def test_plain_scene_grid_neighbours_and_tag(tmp_path):
    rows = [{"scene": {"id": 7, "p": 1, "s": 0, "e": 20, "fps": 2.5, "tag": [3, [1, 3]]}}]
    rows += [{"track": {"f": k, "p": 1, "x": k * 0.1, "y": 0.0}} for k in range(21)]
    rows += [{"track": {"f": k, "p": 9, "x": k * 0.1, "y": 1.0}} for k in range(5, 21)]  # frame step 1 like lcas
    f = _write(tmp_path / "one.ndjson", rows)
    d = trajnetpp.load(str(f), {"val_fraction": "0", "test_fraction": "0"})
    (s,) = d.train
    assert s.meta.scene_id == "one/7" and s.meta.traj_type == 3 and s.meta.traj_subtypes == (1, 3)
    assert s.num_agents == 2 and s.valid[1].sum() == 16 and not s.valid[1, :5].any()
    np.testing.assert_allclose(s.traj[0, 20], [2.0, 0.0], atol=1e-6)


def test_pose_extended_fields_nulls_and_unknown_fields(tmp_path):
    f = _write(tmp_path / "train" / "jta.ndjson", _pose_rows(null_joint=5, extra={"bbox": [1, 2], "zz": 3}))
    d = trajnetpp.load(str(tmp_path), {})
    s = (d.train + d.val + d.test)[0]
    assert s.meta.skeleton3d == "jta_22" and s.pose3d.shape == (2, 21, 22, 3) and s.pose2d.shape == (2, 21, 22, 2)
    np.testing.assert_allclose(s.pose3d[0, 0, [16, 19]].mean(0), 0.0, atol=1e-6)  # pelvis-relative
    np.testing.assert_allclose(s.pose3d[0, 0, 0, 2], 1.0 - 1.175, atol=1e-5)
    assert not s.joint_valid3d[0, 3, 5] and s.joint_valid3d[0, 3, 4]
    assert s.meta.pose2d_scale == pytest.approx(63.0)  # median person height in pixels
    np.testing.assert_allclose(s.pose2d[0, 0, 0], [100 - 117.5, -52.5], atol=1e-4)


def test_joint_count_from_fields_and_skeleton_option(tmp_path):
    f = _write(tmp_path / "h.ndjson", _pose_rows(j=17))
    d = trajnetpp.load(str(f), {"pose_up": "z", "skeleton3d": "h36m_17", "skeleton2d": "coco_17",
                                "val_fraction": "0", "test_fraction": "0"})
    assert d.train[0].pose3d.shape[2] == 17 and d.train[0].meta.skeleton2d == "coco_17"


def test_bad_input_names_file_and_line_and_skip_bad(tmp_path):
    rows = _pose_rows()
    rows.insert(3, "{not json")
    bad = dict(rows[5]["track"])
    del bad["x0"]
    rows[5] = {"track": bad}
    f = _write(tmp_path / "bad.ndjson", rows)
    with pytest.raises(DataError, match=r"bad.ndjson:4: not valid JSON"):
        trajnetpp.load(str(f), {})
    d = trajnetpp.load(str(f), {"skip_bad": "true", "val_fraction": "0", "test_fraction": "0"})
    assert len(d.train) == 1 and "skipped 2" in d.description
    nan = _write(tmp_path / "nan.ndjson", ['{"scene": {"id": 0, "p": 1, "s": 0, "e": 20}}', '{"track": {"f": 0, "p": 1, "x": NaN, "y": 0}}'])
    with pytest.raises(DataError, match=r"nan.ndjson:2: .*'x'.*finite"):
        trajnetpp.load(str(nan), {})
    wrong = _pose_rows(j=22)
    wrong[4] = {"track": {k: v for k, v in wrong[4]["track"].items() if not k[-2:] == "21" or k[0] == "v"}}
    f2 = _write(tmp_path / "wrong.ndjson", wrong)
    with pytest.raises(DataError, match=r"wrong.ndjson:5: wrong joint count"):
        trajnetpp.load(str(f2), {})


def test_write_ndjson_round_trips_pose(tmp_path):
    f = _write(tmp_path / "a.ndjson", _pose_rows(null_joint=5))
    d = trajnetpp.load(str(f), {"val_fraction": "0", "test_fraction": "0"})
    out = trajnetpp.write_ndjson(d.train, tmp_path / "out" / "b.ndjson")
    d2 = trajnetpp.load(str(out), {"val_fraction": "0", "test_fraction": "0"})
    a, b = d.train[0], d2.train[0]
    np.testing.assert_allclose(a.traj, b.traj, atol=1e-4)
    np.testing.assert_allclose(a.pose3d, b.pose3d, atol=1e-4)
    np.testing.assert_array_equal(a.joint_valid3d, b.joint_valid3d)
    np.testing.assert_allclose(a.pose2d, b.pose2d, atol=1e-4)
    assert b.meta.pose2d_scale == pytest.approx(a.meta.pose2d_scale) and b.meta.traj_type == a.meta.traj_type


def test_write_predictions_format(tmp_path):
    f = _write(tmp_path / "test" / "c.ndjson", _pose_rows())
    d = trajnetpp.load(str(tmp_path), {})
    s = d.test[0]
    pred = np.zeros((3, 12, 2))
    out = trajnetpp.write_predictions([s], [pred], tmp_path / "pred.ndjson", reference=tmp_path)
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    assert rows[0]["scene"]["id"] == 0 and rows[0]["scene"]["p"] == 1
    tracks = [r["track"] for r in rows[1:]]
    # the primary's 3 modes, and its observed neighbour (not predicted: NaN) in each mode
    assert len(tracks) == 3 * 12 * 2 and {t["prediction_number"] for t in tracks} == {0, 1, 2}
    assert tracks[0]["f"] == 90 and tracks[0]["p"] == 1 and tracks[0]["scene_id"] == 0
    neighbour = [t for t in tracks if t["p"] == 2]
    assert len(neighbour) == 3 * 12 and all(np.isnan(t["x"]) and np.isnan(t["y"]) for t in neighbour)


@pytest.mark.skipif(not (DATA / "trajnetpp-real").is_dir(), reason="../shared/data/trajnetpp-real is absent")
def test_real_trajnetpp_files():
    root = DATA / "trajnetpp-real"
    lcas = trajnetpp.load(str(root / "trajdata" / "train" / "lcas.ndjson"), {})
    s = lcas.train[0]
    assert s.traj.shape[1] == 21 and lcas.protocol.fps == 2.5
    wild = trajnetpp.load(str(root / "trajdata" / "train" / "wildtrack.ndjson"), {})
    assert wild.protocol.fps == 2.0
    both = (lcas.train + lcas.val + lcas.test)
    assert sum(x.meta.traj_type == 1 for x in both) > 0
    coll = trajnetpp.load(str(root / "collision_test"), {})
    assert len(coll.test) == 1 and coll.test[0].meta.traj_type == 3  # test_private is preferred: its tag
    public = trajnetpp.load(str(root / "collision_test" / "test" / "collision_test.ndjson"), {})
    (t,) = public.test
    assert t.valid[:, :9].all() and not t.valid[:, 9:].any()  # observed-only test file
    assert t.meta.traj_type == 0  # tag 0 and no future: not categorised


# -- issue 18: silent garbage and tracebacks ----------------------------------------------------

NONE_DRAWN = {"val_fraction": "0", "test_fraction": "0"}


def _plain(scene=None, tag=(2, [])):
    row = {"id": 0, "p": 1, "s": 0, "e": 20, "fps": 2.5, "tag": list(tag), **(scene or {})}
    rows = [json.dumps({"scene": row})]
    rows += [json.dumps({"track": {"f": k, "p": p, "x": k * 0.1, "y": float(p)}}) for k in range(21) for p in (1, 9)]
    return rows


def _load_one(tmp_path, rows, options=None, name="a.ndjson"):
    f = tmp_path / name
    f.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return trajnetpp.load(str(f), {**NONE_DRAWN, **(options or {})})


def test_a_repeated_pedestrian_and_frame_is_named_and_skip_bad_keeps_the_first(tmp_path):
    rows = _plain()
    moved = json.loads(rows[5])
    moved["track"]["x"] = 99.0
    rows.insert(6, json.dumps(moved))  # pedestrian 1 at frame 2 again, elsewhere
    with pytest.raises(DataError, match=r"a.ndjson:7: pedestrian 1 has a second row at frame 2 \(the first is line 6\)"):
        _load_one(tmp_path, rows)
    (s,) = _load_one(tmp_path, rows, {"skip_bad": "true"}).train
    assert s.traj[0, 2, 0] == pytest.approx(0.2)


def test_a_repeated_scene_row_is_named(tmp_path):
    rows = _plain()
    rows.append(rows[0])
    with pytest.raises(DataError, match=r"a.ndjson:44: scene id 0 repeats the scene of line 1"):
        _load_one(tmp_path, rows)


@pytest.mark.parametrize("text", ["", "\n\n", "   \n"])
def test_an_empty_file_is_an_error(tmp_path, text):
    f = tmp_path / "train" / "empty.ndjson"
    f.parent.mkdir()
    f.write_text(text)
    _write(tmp_path / "train" / "full.ndjson", _pose_rows())
    with pytest.raises(DataError, match=r"empty.ndjson: the file is empty"):
        trajnetpp.load(str(tmp_path), {})
    with pytest.raises(DataError, match=r"empty.ndjson: the file is empty"):
        trajnetpp.load(str(f), {})


def test_a_file_of_tracks_without_scene_rows_is_an_error(tmp_path):
    with pytest.raises(DataError, match=r"a.ndjson: no scene row"):
        _load_one(tmp_path, _plain()[1:])


@pytest.mark.parametrize("field, value, expected", [
    ("fps", "fast", "a number > 0 and <= 10000"),
    ("fps", [1], "a number > 0 and <= 10000"),
    ("fps", 1e308, "a number > 0 and <= 10000"),
    ("fps", 0, "a number > 0 and <= 10000"),
    ("fps", True, "a number > 0 and <= 10000"),
    ("tag", [3, ["a"]], r"a type 0..4 or \[type, \[sub-types 1..4\]\]"),
    ("tag", [3, [None]], r"a type 0..4 or \[type, \[sub-types 1..4\]\]"),
    ("tag", [7, []], r"a type 0..4"),
    ("tag", "linear", r"a type 0..4"),
    ("pose2d_scale", "big", "a number"),
    ("pose2d_scale", -3, "a number > 0"),
    ("id", [0], "an integer or a string"),
    ("p", None, "an integer or a string"),
    pytest.param("e", 10 ** 400, "a finite number", id="e-10**400"),
    ("s", "0", "a number"),
    ("s", 30, "s <= e"),
    ("pose_frame", "world", '"absolute" or "local"'),
    ("skeleton3d", 22, "a skeleton name"),
])
def test_a_bad_scene_field_is_one_line_naming_file_line_and_field(tmp_path, field, value, expected):
    with pytest.raises(DataError) as err:
        _load_one(tmp_path, _plain({field: value}))
    message = str(err.value)
    assert "\n" not in message
    assert re.search(rf"a.ndjson:1: fields? '{field}'.* (is|are) .*; expected {expected}", message), message


@pytest.mark.parametrize("text, field", [
    pytest.param('"x": ' + "1" + "0" * 400, "x", id="x-10**400"),  # an integer too large for a float (OverflowError)
    ('"x": 1e300', "x"),  # inf after the float32 cast
    ('"x": Infinity', "x"),
    ('"y": "1.0"', "y"),
    ('"f": null', "f"),
])
def test_a_huge_or_ill_typed_track_number_is_named_at_its_line(tmp_path, text, field):
    rows = _plain()
    key = text.split(":")[0]
    rows[3] = re.sub(key + r": [^,}]+", text, rows[3])
    with pytest.raises(DataError, match=rf"a.ndjson:4: field '{field}' is .*; expected a"):
        _load_one(tmp_path, rows)


def test_a_raw_line_separator_inside_a_json_string_is_valid(tmp_path):
    clean = _load_one(tmp_path, _plain(), name="clean.ndjson").train[0]
    rows = _plain({"note": "one\u2028two\u2029three\x85four"})  # str.splitlines splits at each
    text = "\r\n".join(rows).replace("\\u2028", "\u2028").replace("\\u2029", "\u2029")
    f = tmp_path / "odd.ndjson"
    f.write_bytes(b"\xef\xbb\xbf" + (text.replace("\\u0085", "\x85") + "\r\n").encode())
    assert "\u2028" in f.read_text(encoding="utf-8")
    (s,) = trajnetpp.load(str(f), NONE_DRAWN).train
    np.testing.assert_array_equal(s.traj, clean.traj)
    np.testing.assert_array_equal(s.valid, clean.valid)


def test_a_binary_file_is_one_line(tmp_path):
    f = tmp_path / "a.ndjson"
    f.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(DataError, match=r"a.ndjson:2: byte 0x80 at column 118 is not UTF-8 text; expected Trajnet\+\+ ndjson"):
        trajnetpp.load(str(f), {})


@pytest.mark.parametrize("options, message", [
    ({"val_fraction": "nan"}, r"val_fraction=nan: expected a finite number in \[0, 1\)"),
    ({"val_fraction": "-0.5"}, r"val_fraction=-0.5: expected a finite number in \[0, 1\)"),
    ({"val_fraction": "1.5"}, r"val_fraction=1.5: expected a finite number in \[0, 1\)"),
    ({"test_fraction": "1"}, r"test_fraction=1: expected a finite number in \[0, 1\)"),
    ({"val_fraction": "0.6", "test_fraction": "0.5"}, "val_fraction=0.6, test_fraction=0.5: expected shares of train"),
    ({"fps": "inf"}, r"fps=inf: expected a finite number in \(0, 10000\]"),
    ({"obs": "0"}, r"obs=0: expected an integer in \[1, 10000\]"),
    ({"pred": "1" + "0" * 50}, r"pred=10{50}: expected an integer in \[1, 10000\]"),  # a grid of 1e50 steps before
    ({"seed": "-1"}, "seed=-1: expected an integer >= 0"),
    ({"pose2d_scale": "big"}, "pose2d_scale=big: expected a number > 0 or auto"),
])
def test_bad_options_are_one_line_even_with_a_cache(tmp_path, options, message):
    f = _write(tmp_path / "a.ndjson", _plain())
    trajnetpp.load(str(f), {"val_fraction": "0.5", "test_fraction": "0.2"})  # a cache entry exists
    with pytest.raises(DataError, match="--data-opt " + message):
        trajnetpp.load(str(f), {"val_fraction": "0.5", "test_fraction": "0.2", **options})


def test_resampled_files_are_named_in_the_description(tmp_path):
    rows = lambda fps, step: [{"scene": {"id": 0, "p": 1, "s": 0, "e": 20 * step, "fps": fps}}] + [  # noqa: E731
        {"track": {"f": k * step, "p": 1, "x": 0.4 * k, "y": 0.0}} for k in range(21)]
    _write(tmp_path / "d" / "a.ndjson", rows(2.5, 10))
    _write(tmp_path / "d" / "b.ndjson", rows(2.5, 10))
    _write(tmp_path / "d" / "wild.ndjson", rows(2, 5))
    d = trajnetpp.load(str(tmp_path / "d"), {"val_fraction": "0", "test_fraction": "0"})
    assert d.protocol.fps == 2.5 and "resampled to 2.5 fps: wild (2 fps)" in d.description
    alone = trajnetpp.load(str(tmp_path / "d" / "wild.ndjson"), {"val_fraction": "0", "test_fraction": "0"})
    assert alone.protocol.fps == 2.0 and "resampled to" not in alone.description
