"""The bvh reader's virtual cameras (``camera=first|random``): where they stand, what moves them."""

from pathlib import Path

import numpy as np
import pytest

from socialpose_core.datasets import DataError
from socialpose_core.datasets import bvh
from test_datasets_bvh import DATA, write_bandai


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "cache"))


def _clips(folder: Path, names, **kw):
    for n in names:
        write_bandai(folder / f"{n}.bvh", frames=120, **kw)
    return folder


def _pose2d(dataset) -> dict:
    """scene_id -> raw 2D keypoints (pixels, pelvis-relative), over every split."""
    return {s.meta.scene_id: s.pose2d for s in dataset.train + dataset.val + dataset.test}


def _joints(path: Path) -> np.ndarray:
    b = bvh.parse_bvh(path)
    world = bvh.forward_kinematics(b) * 0.01 @ bvh.Y_UP_TO_Z_UP.T
    return world[:, bvh.joint_map(b.names, path)]


def test_random_camera_is_a_function_of_the_clip_name_and_seed(tmp_path):
    # the same clip among other clips, read in another order, meets the same camera
    a = bvh.load(str(_clips(tmp_path / "a", ["c0", "c1", "c2", "c3"])), {"camera": "random", "cache": "false"})
    b = bvh.load(str(_clips(tmp_path / "b", ["a9", "c2", "z1"])), {"camera": "random", "cache": "false"})
    pa, pb = _pose2d(a), _pose2d(b)
    shared = [k for k in pb if k.startswith("c2/")]
    assert shared and all(np.array_equal(pa[k], pb[k], equal_nan=True) for k in shared)
    # identical motion under another name is seen by another camera
    assert not np.allclose(pa[shared[0]], pa[shared[0].replace("c2", "c1")])
    again = bvh.random_camera("c2.bvh", 0)
    np.testing.assert_array_equal(again.position, bvh.random_camera("c2.bvh", 0).position)


def test_camera_seeds_differ(tmp_path):
    folder = _clips(tmp_path / "clips", ["c0", "c1", "c2"])
    p0 = _pose2d(bvh.load(str(folder), {"camera": "random", "camera_seed": "0", "cache": "false"}))
    p1 = _pose2d(bvh.load(str(folder), {"camera": "random", "camera_seed": "1", "cache": "false"}))
    assert p0.keys() == p1.keys()
    assert all(not np.allclose(p0[k], p1[k]) for k in p0)
    cams = [bvh.random_camera("c0.bvh", seed) for seed in range(20)]
    assert len({tuple(np.round(c.position, 6)) for c in cams}) == 20


def test_random_camera_does_not_depend_on_the_path(tmp_path):
    # the same clip name, its walk moved 3 m along x and 2 m along y and turned 90 degrees
    here = write_bandai(tmp_path / "x" / "c.bvh", frames=120)
    moved = write_bandai(tmp_path / "y" / "c.bvh", frames=120, start_cm=(300.0, -200.0), yaw_deg=90.0)
    jh, jm = _joints(here), _joints(moved)
    assert not np.allclose(jh[0, 0], jm[0, 0])
    opts = {"camera": "random", "camera_seed": "4"}
    ch, cm = bvh.clip_camera(here, jh, opts), bvh.clip_camera(moved, jm, opts)
    np.testing.assert_array_equal(ch.position, cm.position)  # the camera stands still in the world...
    np.testing.assert_array_equal(ch.rotation, cm.rotation)
    fh, fm = bvh.clip_camera(here, jh, {"camera": "first"}), bvh.clip_camera(moved, jm, {"camera": "first"})
    np.testing.assert_allclose(fm.position - fh.position, np.append(jm[0, 0, :2] - jh[0, 0, :2], 0), atol=1e-9)
    # ...so the 2D pose sees the walker move, where camera=first moves with the start mark
    t = {"split": "1,0,0", "cache": "false", "camera": "first"}
    same = bvh.load(str(here), t).train[0].pose2d, bvh.load(str(write_bandai(tmp_path / "z" / "c.bvh", frames=120,
                                                                         start_cm=(300.0, -200.0))), t).train[0].pose2d
    np.testing.assert_allclose(*same, atol=1e-3)
    t = dict(t, camera="random")
    differ = bvh.load(str(here), t).train[0].pose2d, bvh.load(str(tmp_path / "z" / "c.bvh"), t).train[0].pose2d
    assert np.abs(differ[0] - differ[1]).max() > 1.0


def test_random_cameras_stand_in_their_ranges_and_look_at_the_capture_volume():
    r = bvh.RANDOM_CAMERA
    for k in range(200):
        cam = bvh.random_camera(f"clip{k}.bvh", k % 3)
        horizontal = np.linalg.norm(cam.position[:2])
        assert r["distance_m"][0] - r["aim_radius_m"] <= horizontal <= r["distance_m"][1] + r["aim_radius_m"]
        assert r["height_m"][0] <= cam.position[2] <= r["height_m"][1]
        np.testing.assert_allclose(cam.rotation @ cam.rotation.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(cam.rotation) == pytest.approx(1.0)
        assert cam.rotation[0, 2] == pytest.approx(0, abs=1e-12)  # no roll: the image's right is horizontal
        assert cam.rotation[1, 2] < 0 and cam.rotation[2, 2] <= 0  # image down is down; it looks down, not up
        # the capture volume's origin, 1 m up, is in the middle third of the image
        px, ok = bvh.project(np.array([[[0.0, 0.0, r["aim_height_m"]]]]), np.ones((1, 1), bool), cam)
        assert ok.all() and np.abs(px[0, 0] - [bvh.CAMERA["cx"], bvh.CAMERA["cy"]]).max() < 300


def test_first_camera_is_todays(tmp_path):
    j = _joints(write_bandai(tmp_path / "c.bvh", frames=30, start_cm=(120.0, 50.0)))
    cam = bvh.first_camera(j)
    rel = j - (j[0, 0] + [0, -bvh.CAMERA["margin_m"], 0])
    rel[..., 2] = j[..., 2] - bvh.CAMERA["height_m"]
    px, ok = bvh.project(j, np.ones(j.shape[:2], bool), cam)
    f, cx, cy = bvh.CAMERA["focal"], bvh.CAMERA["cx"], bvh.CAMERA["cy"]
    expected = np.stack([f * rel[..., 0] / rel[..., 1] + cx, -f * rel[..., 2] / rel[..., 1] + cy], -1)
    assert ok.all()
    np.testing.assert_array_equal(px, expected.astype(np.float32))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_camera_sees_the_whole_walk(tmp_path, seed):
    folder = _clips(tmp_path / "clips", ["c0", "c1", "c2", "c3"], speed_cm=6.0)  # 7 m walks
    d = bvh.load(str(folder), {"camera": "random", "camera_seed": str(seed), "cache": "false"})
    assert f"camera=random camera_seed={seed}" in d.description
    for s in d.train + d.val + d.test:
        assert s.joint_valid2d.all() and np.isfinite(s.pose2d).all()
        assert s.pose2d[0, :, 10, 1].max() < 0  # the head above the pelvis: the camera is upright


@pytest.mark.skipif(not (DATA / "bandai-motion-2-train").is_dir(), reason="../shared/data/bandai-motion-2-train is absent")
def test_random_camera_sees_every_bandai_walker_in_the_frame():
    files = sorted((DATA / "bandai-motion-2-train").rglob("*.bvh"))[::25]
    assert files
    for f in files:
        j = _joints(f)
        for seed in range(3):
            px, ok = bvh.project(j, np.ones(j.shape[:2], bool), bvh.random_camera(f.name, seed))
            assert ok.all(), f  # every joint of every frame at least 0.5 m in front of the camera
            assert (px >= 0).all() and (px[..., 0] < bvh.CAMERA["width"]).all() and \
                (px[..., 1] < bvh.CAMERA["height"]).all(), f


def test_the_cache_keeps_the_cameras_apart(tmp_path):
    folder = _clips(tmp_path / "clips", ["c0", "c1", "c2"])
    first = _pose2d(bvh.load(str(folder), {"camera": "first"}))
    random = _pose2d(bvh.load(str(folder), {"camera": "random"}))
    again = _pose2d(bvh.load(str(folder), {"camera": "random"}))  # from the cache
    assert any((tmp_path / "cache").iterdir())
    assert all(not np.allclose(first[k], random[k]) for k in first)
    assert all(np.array_equal(random[k], again[k]) for k in random)
    other_seed = _pose2d(bvh.load(str(folder), {"camera": "random", "camera_seed": "7"}))
    assert all(not np.allclose(other_seed[k], random[k]) for k in random)
    default = bvh.load(str(folder), {})  # the default is the random camera, seed 0
    assert "camera=random camera_seed=0" in default.description
    assert all(np.array_equal(random[k], p) for k, p in _pose2d(default).items())


@pytest.mark.parametrize("options, expected", [
    ({"camera": "side"}, "--data-opt camera=side: expected first or random"),
    ({"camera": ""}, "--data-opt camera=: expected first or random"),
    ({"camera": "random", "camera_seed": "-1"}, "--data-opt camera_seed=-1: expected an integer >= 0"),
    ({"camera": "random", "camera_seed": "1.5"}, "--data-opt camera_seed=1.5: expected an integer >= 0"),
    ({"camera": "random", "camera_seed": "abc"}, "--data-opt camera_seed=abc: expected an integer >= 0"),
    ({"camera": "first", "camera_seed": "3"}, "--data-opt camera_seed=3: only with camera=random"),
])
def test_camera_options_refused_in_one_line(tmp_path, options, expected):
    folder = _clips(tmp_path / "clips", ["c0", "c1", "c2"])
    with pytest.raises(DataError) as exc:
        bvh.load(str(folder), dict(options, skip_bad="true"))  # an option error, never a skipped clip
    assert str(exc.value).startswith(expected) and "\n" not in str(exc.value)


def test_a_clip_that_breaks_the_data_model_is_named_and_skippable(tmp_path, monkeypatch):
    from socialpose_core.scene import SceneError

    folder = _clips(tmp_path / "clips", ["c0", "c1", "c2"])
    real = bvh.tracks_to_scenes

    def breaks_on_c1(tracks, *args, **kw):
        if tracks.name == "c1":
            raise SceneError("scene c1/0/c1: traj has a coordinate beyond 1e+06 at a valid step")
        return real(tracks, *args, **kw)

    monkeypatch.setattr(bvh, "tracks_to_scenes", breaks_on_c1)
    with pytest.raises(DataError, match=r"c1\.bvh: scene c1/0/c1: traj has a coordinate beyond"):
        bvh.load(str(folder), {"cache": "false"})
    d = bvh.load(str(folder), {"cache": "false", "skip_bad": "true"})
    assert {s.meta.scene_id.split("/")[0] for s in d.train + d.val + d.test} == {"c0", "c2"}
    assert "1 x clip breaks the data model" in d.description


def test_joints_behind_the_camera_are_reported(tmp_path):
    # a walk 30 m from the file's origin: some random cameras (10-20 m from it) have it behind them
    far = write_bandai(tmp_path / "far" / "w.bvh", frames=120, start_cm=(3000.0, 0.0))
    j = _joints(far)
    seen = set()
    for seed in range(10):
        cam = bvh.random_camera("w.bvh", seed)
        expected = bool(((j - cam.position) @ cam.rotation.T)[..., 2].min() <= 0.5)
        d = bvh.load(str(far), {"camera": "random", "camera_seed": str(seed), "cache": "false"})
        assert ("1 of 1 clips (first: w.bvh) have joints behind their camera" in d.description) == expected
        seen.add(expected)
    assert seen == {True, False}
    assert "have joints behind" not in bvh.load(str(far), {"camera": "first", "cache": "false"}).description
