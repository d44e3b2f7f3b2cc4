"""The Urban (Pedestrians and Cyclists in Road Traffic) reader and the ASWAEE metric.

Fixture format: one JSON object per track, as the dataset's loader (APD/APD.py) reads it:
vru_type ('ped' / 'bike'), set, timestamps (integers, here microseconds at 25 Hz),
head_smoothed [T, 3], pose3d {joint: [T, 3]} for the 14 joints.
"""

import json

import numpy as np
import pytest

from socialpose_core.datasets import DataError
from socialpose_core.datasets import urban
from socialpose_core.skeletons import get_skeleton

JOINT_OFFSETS = {  # relative to the head, metres (x forward, y left, z up)
    "head": (0, 0, 0), "thorax": (0, 0, -0.25), "lshoulder": (0, 0.2, -0.3), "rshoulder": (0, -0.2, -0.3),
    "lelbow": (0, 0.25, -0.55), "relbow": (0, -0.25, -0.55), "lwrist": (0, 0.25, -0.8), "rwrist": (0, -0.25, -0.8),
    "lhip": (0, 0.1, -0.75), "rhip": (0, -0.1, -0.75), "lknee": (0, 0.1, -1.2), "rknee": (0, -0.1, -1.2),
    "lfoot": (0, 0.1, -1.6), "rfoot": (0, -0.1, -1.6),
}


@pytest.fixture(autouse=True)
def _no_cache(monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", "off")


def track(vru="ped", split="train", n=150, speed=1.5, t0=1_600_000_000_000_000, gap=None):
    t = np.arange(n)
    keep = np.ones(n, bool) if gap is None else ~np.isin(t, gap)
    ts = (t0 + t * 40_000)[keep]  # microseconds, 25 Hz
    head = np.stack([speed * t / 25.0, 0.3 * np.sin(t / 25.0), np.full(n, 1.7)], -1)[keep]
    pose = {j: (head + np.array(o)).tolist() for j, o in JOINT_OFFSETS.items()}
    return {"vru_type": vru, "set": split, "timestamps": ts.tolist(), "head_smoothed": head.tolist(), "pose3d": pose}


def write(folder, name, obj):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.json").write_text(json.dumps(obj))


@pytest.fixture(scope="module")
def urban_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("urban")
    write(d, "ped_000", track("ped", "train"))
    write(d, "bike_001", track("bike", "train", speed=5.0))
    write(d, "ped_002", track("ped", "validation"))
    write(d, "bike_003", track("bike", "test", speed=4.0))
    write(d, "ped_004", track("ped", "test", gap=[50]))
    return d


def test_protocol_classes_and_pose(urban_dir):
    ds = urban.load(str(urban_dir), {})
    assert (ds.protocol.obs_len, ds.protocol.pred_len, ds.protocol.fps) == (4, 12, 5.0)
    assert ds.train and ds.val and ds.test
    classes = {s.meta.scene_id.split("/")[0]: int(s.agent_class[0]) for s in ds.train + ds.test}
    assert classes["ped_000"] == urban.PEDESTRIAN and classes["bike_001"] == urban.CYCLIST
    s = next(x for x in ds.train if x.meta.scene_id.startswith("bike_001/"))
    steps = np.linalg.norm(np.diff(s.traj[0], axis=0), axis=-1)
    np.testing.assert_allclose(steps, 5.0 / 5, atol=0.01)  # 5 m/s, 0.2 s steps
    assert s.meta.skeleton3d == "urban_14" and s.pose3d.shape[2] == 14
    head = get_skeleton("urban_14").index("head")
    np.testing.assert_allclose(s.pose3d[0, :, head], [[0, 0, 0.75]] * 16, atol=1e-5)  # above the hips' midpoint
    # the 25 Hz gap at frame 50 breaks the 5 fps windows that straddle it
    ids = [x.meta.scene_id for x in ds.test if x.meta.scene_id.startswith("ped_004/")]
    assert ids and len(ids) < len([x for x in ds.test if x.meta.scene_id.startswith("bike_003/")])


def test_vru_filter_and_bad_tracks(urban_dir, tmp_path):
    only = urban.load(str(urban_dir), {"vru_types": "bike"})
    assert all(int(s.agent_class[0]) == urban.CYCLIST for s in only.train + only.test)
    d = tmp_path / "u"
    write(d, "good", track("ped", "test"))
    bad = track("ped", "test")
    del bad["pose3d"]["lknee"]
    write(d, "bad_joints", bad)
    with pytest.raises(DataError, match=r"bad_joints\.json: pose3d: 13 joints, missing \['lknee'\]"):
        urban.load(str(d), {})
    ds = urban.load(str(d), {"skip_bad": "true"})
    assert "skipped 1 bad input item(s)" in ds.description and ds.test
    nan = track("ped", "test")
    nan["pose3d"]["rwrist"][3][0] = float("nan")
    write(d, "bad_joints", nan)
    with pytest.raises(DataError, match=r"pose3d\.rwrist\[3\]: NaN"):
        urban.load(str(d), {})
    ds = urban.load(str(d), {"nan_as_missing": "true"})
    assert len(ds.test) > 0
    nohead = track("ped", "test")
    del nohead["head_smoothed"]
    write(d, "bad_joints", nohead)
    with pytest.raises(DataError, match="missing field 'head_smoothed'"):
        urban.load(str(d), {})
    with pytest.raises(DataError, match="time_unit=days"):
        urban.load(str(d), {"time_unit": "days"})


def test_aswaee_definition():
    dt = 0.2
    t = (np.arange(12) + 1) * dt
    truth = np.stack([1.5 * t, np.zeros(12)], -1)[None]
    pred = truth.copy()
    pred[..., 1] += 0.5 * t  # lateral error growing 0.5 m per second
    # error / t = 0.5 at every point inside the horizon; 2.52 s > 2.4 s is dropped
    pts = urban.aswaee_points(pred, truth, dt=dt)
    np.testing.assert_allclose(pts[0, :4], 0.5)
    assert np.isnan(pts[0, 4])
    assert urban.aswaee(pred, truth, dt=dt) == pytest.approx(0.5)
    # extrapolation past the horizon keeps the five points
    pts = urban.aswaee_points(pred, truth, dt=dt, beyond="extrapolate")
    np.testing.assert_allclose(pts[0], 0.5)
    # linear interpolation of a non-linear error: at 0.44 s between steps 2 (0.4) and 3 (0.6)
    pred2 = truth.copy()
    pred2[0, :, 1] = t ** 2
    expect = (0.8 * 0.4 ** 2 + 0.2 * 0.6 ** 2) / 0.44
    assert urban.aswaee_points(pred2, truth, dt=dt)[0, 0] == pytest.approx(expect)
    # truth at its own 25 Hz step reaches 2.52 s; an invalid truth step removes the points it brackets
    fv = np.ones((1, 12), bool)
    fv[0, 2] = False
    pts = urban.aswaee_points(pred, truth, fut_valid=fv, dt=dt)
    assert np.isnan(pts[0, 0]) and np.isfinite(pts[0, 1])
    torch = pytest.importorskip("torch")
    assert urban.aswaee(torch.tensor(pred), torch.tensor(truth), dt=dt) == pytest.approx(0.5)


def test_cached_second_load_is_equal(urban_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "cache"))
    first = urban.load(str(urban_dir), {})
    assert list((tmp_path / "cache").glob("urban-*.safetensors"))
    again = urban.load(str(urban_dir), {})
    assert [s.meta.scene_id for s in again.train] == [s.meta.scene_id for s in first.train]
    np.testing.assert_array_equal(again.test[0].pose3d, first.test[0].pose3d)
    np.testing.assert_array_equal(again.test[0].agent_class, first.test[0].agent_class)
    assert again.test[0].meta.skeleton3d == "urban_14"


@pytest.mark.parametrize("name", ["jta", "h36m", "urban", "jrdb", "actev"])
def test_registered_reader_refuses_unknown_option(name, tmp_path, monkeypatch):
    import socialpose_core.core_plugin as core_plugin
    from socialpose_core.datasets import load_dataset
    from socialpose_core.plugins import reset_manager

    module = f"socialpose_core.datasets.{name}"
    if module not in core_plugin.DATASET_MODULES:
        monkeypatch.setattr(core_plugin, "DATASET_MODULES", core_plugin.DATASET_MODULES + (module,))
    reset_manager()
    try:
        with pytest.raises(DataError, match=f"--data-opt bogus: {name} does not take this option"):
            load_dataset(f"{name}:{tmp_path}", {"bogus": "1"})
        with pytest.raises(DataError, match="needs a path"):
            load_dataset(name, {})
    finally:
        reset_manager()


def test_hostile_values_are_one_line_each(tmp_path):
    good = track("ped", "train")
    write(tmp_path, "ok", good)
    clean = urban.load(str(tmp_path), {})
    cases = [
        ({"vru_type": ["ped"]}, r"vru_type \['ped'\]: expected 'ped' or 'bike'"),  # was: TypeError unhashable
        ({"head_smoothed": [[1e300, 0, 1.7]] + good["head_smoothed"][1:]},
         r"head_smoothed\[0\]: \[1e\+300, 0, 1.7\]; expected metres, \|x\| <= 1e5"),  # was: silently missing
        ({"head_smoothed": [["1", 0, 1.7]] + good["head_smoothed"][1:]}, r"head_smoothed\[0\]: expected 3 numbers"),
        ({"timestamps": ["0"] + good["timestamps"][1:]}, "timestamps: expected a list of numbers"),
    ]
    for change, message in cases:
        write(tmp_path, "bad", {**good, **change})
        with pytest.raises(DataError, match=rf"bad\.json: {message}") as exc:
            urban.load(str(tmp_path), {})
        assert "\n" not in str(exc.value)
        skipped = urban.load(str(tmp_path), {"skip_bad": "true"})
        assert "skipped 1" in skipped.description and len(skipped.train) == len(clean.train)
    (tmp_path / "bad.json").write_text("")
    with pytest.raises(DataError, match=r"bad\.json:1: not valid JSON") as exc:
        urban.load(str(tmp_path), {})
    assert str(exc.value).count("bad.json") == 1
    (tmp_path / "bad.json").write_bytes(b"\xef\xbb\xbf" + json.dumps(good).encode())  # a BOM: a valid track
    assert len(urban.load(str(tmp_path), {}).train) == 2 * len(clean.train)


def test_time_unit_that_makes_an_absurd_step(tmp_path):
    write(tmp_path, "ok", track("ped", "train"))
    # microseconds read as seconds: a step of 11 hours (was: a resampling grid of 10**6 steps per sample)
    with pytest.raises(DataError, match=r"timestamps: step 40000 s; expected 0.005 to 1 s between samples"):
        urban.load(str(tmp_path), {"time_unit": "s"})
    with pytest.raises(DataError, match="stride=0: expected an integer >= 1"):
        urban.load(str(tmp_path), {"stride": "0"})
