"""The raw JTA reader on fixtures written in JTA's published annotation format.

Format (fabbrimatteo/JTA-Dataset README): annotations/{train,val,test}/seq_<k>.json, one JSON
matrix, a row per joint: [frame, person_id, joint_type, x2D, y2D, x3D, y3D, z3D, occluded,
self_occluded]; frames from 1 at 30 fps; 3D in metres in camera coordinates (x right, y down,
z forward); 2D pixels with K = [[1158, 0, 960], [0, 1158, 540], [0, 0, 1]].
"""

import itertools
import json

import numpy as np
import pytest

from socialpose_core.datasets import DataError
from socialpose_core.datasets import jta

K = np.array([[1158.0, 0, 960], [0, 1158, 540], [0, 0, 1]])

# a standing body in world coordinates (x forward, y left, z up), relative to the hips' midpoint
BODY = {
    0: (0, 0, 0.80), 1: (0, 0, 0.70), 2: (0, 0, 0.55), 3: (0, -0.08, 0.52), 4: (0, -0.18, 0.50),
    5: (0, -0.22, 0.25), 6: (0, -0.24, 0.02), 7: (0, 0.08, 0.52), 8: (0, 0.18, 0.50), 9: (0, 0.22, 0.25),
    10: (0, 0.24, 0.02), 11: (0, 0, 0.45), 12: (0, 0, 0.35), 13: (0, 0, 0.25), 14: (0, 0, 0.15), 15: (0, 0, 0.05),
    16: (0, -0.1, 0), 17: (0, -0.1, -0.45), 18: (0, -0.1, -0.85), 19: (0, 0.1, 0), 20: (0, 0.1, -0.45),
    21: (0, 0.1, -0.85),
}
HIP_HEIGHT = 0.95


def camera(tilt_deg: float, height: float = 6.0):
    """World -> camera rotation and camera centre for a camera looking along world +x, tilted down."""
    a = np.radians(tilt_deg)
    # camera axes expressed in world coordinates: x right (-y world), y down, z forward
    fwd = np.array([np.cos(a), 0, -np.sin(a)])
    right = np.array([0, -1.0, 0])
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])
    return R, np.array([0.0, 0.0, height])


def people(num_frames, seed):
    rng = np.random.default_rng(seed)
    tracks = []
    for k in range(3):
        start = np.array([8.0 + 3 * k, -3.0 + 3 * k])
        heading = rng.uniform(-np.pi, np.pi)
        vel = 1.2 * np.array([np.cos(heading), np.sin(heading)]) / 30.0
        tracks.append(start + np.arange(num_frames)[:, None] * vel)
    return np.stack(tracks)  # [3, T, 2] world xy of the hips' midpoint


def write_sequence(path, seed=0, num_frames=300, tilt=lambda f: 20.0, drop=None):
    xy = people(num_frames, seed)
    offsets = np.array(list(BODY.values()))  # [J, 3]
    rotations, centres = zip(*(camera(tilt(f)) for f in range(num_frames)))
    R, c = np.stack(rotations), np.stack(centres)  # [F, 3, 3], [F, 3]
    world = np.empty((num_frames, xy.shape[0], len(BODY), 3))
    world[..., :2] = xy.transpose(1, 0, 2)[:, :, None, :] + offsets[:, :2]
    world[..., 2] = HIP_HEIGHT + offsets[:, 2]
    cam = np.einsum("fab,fpjb->fpja", R, world - c[:, None, None, :])
    uv = cam @ K.T
    pixels = (uv[..., :2] / uv[..., 2:]).reshape(-1, 2).tolist()
    cam = cam.reshape(-1, 3).tolist()
    order = itertools.product(range(num_frames), range(xy.shape[0]), BODY)
    rows = [[f + 1, p + 10, j, *pixels[i], *cam[i], int(j == 6), 0] for i, (f, p, j) in enumerate(order)]
    if drop is not None:
        rows = [r for r in rows if not drop(r)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rows))
    return xy


@pytest.fixture(autouse=True)
def _no_cache(monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", "off")


@pytest.fixture(scope="module")
def jta_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("jta")
    ann = root / "annotations"
    xy = write_sequence(ann / "train" / "seq_1.json", seed=1)
    write_sequence(ann / "val" / "seq_2.json", seed=2)
    write_sequence(ann / "test" / "seq_3.json", seed=3)
    write_sequence(ann / "train" / "seq_4.json", seed=4, tilt=lambda f: 15.0 + f * 0.1)  # tilting camera
    return root, xy


def test_protocol_splits_and_ground_plane(jta_root):
    root, xy = jta_root
    ds = jta.load(str(root), {})
    assert ds.protocol.obs_len == 9 and ds.protocol.pred_len == 12 and ds.protocol.fps == 2.5
    assert ds.train and ds.val and ds.test
    assert "1 moving-camera sequence(s) left out" in ds.description
    assert all(s.meta.scene_id.startswith("seq_1/") for s in ds.train)  # seq_4 (moving) is gone
    scene = next(s for s in ds.train if s.meta.scene_id == "seq_1/1/10")
    # 12 frames per step at 1.2 m/s: 0.48 m per step, in the ground plane
    steps = np.linalg.norm(np.diff(scene.traj[0], axis=0), axis=-1)
    np.testing.assert_allclose(steps, 0.48, atol=2e-3)
    # distances between agents are those of the world (a rigid ground-plane transform)
    true_d = np.linalg.norm(xy[0, ::12][:21] - xy[1, ::12][:21], axis=-1)
    assert scene.num_agents == 3
    d = np.linalg.norm(scene.traj[0] - scene.traj[1], axis=-1)
    np.testing.assert_allclose(d, true_d, atol=5e-3)
    # 3D pose: pelvis-relative, z up, metres
    head = scene.pose3d[0, 0, 0]
    ankle = scene.pose3d[0, 0, 18]
    assert head[2] == pytest.approx(0.80, abs=5e-3) and ankle[2] == pytest.approx(-0.85, abs=5e-3)
    assert np.linalg.norm(head[:2]) < 5e-3
    assert scene.meta.skeleton3d == "jta_22" and scene.meta.skeleton2d == "jta_22"
    # 2D pose: pelvis-relative pixels (head above the pelvis: negative y), scale = median height px
    assert scene.pose2d[0, 0, 0, 1] < -10
    assert 30 < scene.meta.pose2d_scale < 400
    assert scene.joint_valid3d.all()


def test_static_all_keeps_moving_and_sequences_option(jta_root):
    root, _ = jta_root
    ds = jta.load(str(root), {"static": "all", "balance": "false"})
    assert any(s.meta.scene_id.startswith("seq_4/") for s in ds.train)
    only = jta.load(str(root), {"sequences": "seq_3", "balance": "false"})
    assert not only.train and not only.val and only.test
    with pytest.raises(DataError, match="seq_99"):
        jta.load(str(root), {"sequences": "seq_99"})


def test_occluded_drop_and_single_file_time_split(jta_root):
    root, _ = jta_root
    f = root / "lone" / "seq_1.json"
    write_sequence(f, seed=1, num_frames=600)
    ds = jta.load(str(f), {"occluded": "drop", "balance": "false"})
    assert ds.train and ds.val == [] and ds.test == []  # 600 frames: 480 / 60 / 60 by time
    s = ds.train[0]
    assert not s.joint_valid3d[..., 6].any()  # right wrist flagged occluded in the fixture
    assert s.joint_valid3d[..., 5].all()


def test_bad_rows(tmp_path):
    f = tmp_path / "annotations" / "train" / "seq_9.json"
    write_sequence(f, num_frames=260)
    rows = json.loads(f.read_text())
    rows[5] = rows[5][:9]
    f.write_text(json.dumps(rows))
    with pytest.raises(DataError, match=r"seq_9\.json: row 5: expected 10 numbers"):
        jta.load(str(tmp_path), {})
    ds = jta.load(str(tmp_path), {"skip_bad": "true", "balance": "false"})
    assert "skipped" in ds.description and ds.train


def test_nan_and_wrong_joint_count(tmp_path):
    f = tmp_path / "a" / "annotations" / "test" / "seq_5.json"
    write_sequence(f, num_frames=260, drop=lambda r: r[0] == 13 and r[1] == 11 and r[2] == 3)
    with pytest.raises(DataError, match=r"person 11 frame 13: has fewer than 22 joints"):
        jta.load(str(tmp_path / "a"), {})
    ds = jta.load(str(tmp_path / "a"), {"skip_bad": "true", "balance": "false"})
    assert "1 x wrong joint count" in ds.description
    assert not any(s.meta.scene_id.endswith("/11") and s.meta.scene_id.startswith("seq_5/1/") for s in ds.test)
    g = tmp_path / "b" / "annotations" / "test" / "seq_6.json"
    write_sequence(g, num_frames=260)
    text = g.read_text().replace("[1, 10, 0,", "[1, 10, NaN,", 1)
    g.write_text(text)
    with pytest.raises(DataError, match=r"row 0: NaN"):
        jta.load(str(tmp_path / "b"), {})


def test_bad_option_values(tmp_path):
    with pytest.raises(DataError, match="static=maybe"):
        jta.load(str(tmp_path), {"static": "maybe"})
    assert "bogus" not in jta.SPEC.options and "skip_bad" in jta.SPEC.options


def test_huge_ids_strings_and_values_as_written(tmp_path):
    f = tmp_path / "annotations" / "train" / "seq_9.json"
    write_sequence(f, num_frames=260)
    rows = json.loads(f.read_text())
    rows[3][1] = 1e300  # was reported as person -9223372036854775808
    f.write_text(json.dumps(rows))
    with pytest.raises(DataError, match=r"seq_9\.json: row 3: frame and person id must be integers of at most "
                                        r"2\*\*53; expected .*, got \[1, 1e\+300, 3,") as exc:
        jta.load(str(tmp_path), {})
    assert "-9223372036854775808" not in str(exc.value)
    rows[3][1] = 1e20  # within float32, not an exact int64 id
    f.write_text(json.dumps(rows))
    with pytest.raises(DataError, match=r"row 3: frame and person id must be integers of at most 2\*\*53; "
                                        r"expected .*, got \[1, 1e\+20, 3,"):
        jta.load(str(tmp_path), {})
    text = json.dumps(rows).replace("1e+20", "1" + "0" * 400, 1)  # an integer literal beyond float64
    f.write_text(text)
    with pytest.raises(DataError, match=r"row 3: NaN, inf or a coordinate beyond 1e15 px / 1e5 m in the row"):
        jta.load(str(tmp_path), {})
    rows[3][1] = 10
    rows[4][5] = 1e300  # finite in float64, inf in a float32 scene
    f.write_text(json.dumps(rows))
    with pytest.raises(DataError, match=r"row 4: NaN, inf or a coordinate beyond 1e15 px / 1e5 m"):
        jta.load(str(tmp_path), {})
    rows[4][5] = "1.5"
    f.write_text(json.dumps(rows))
    with pytest.raises(DataError, match=r"row 4: expected 10 numbers .*'1.5'"):
        jta.load(str(tmp_path), {})


def test_bom_binary_and_json_errors(tmp_path):
    f = tmp_path / "annotations" / "train" / "seq_9.json"
    write_sequence(f, num_frames=260)
    clean = jta.load(str(tmp_path), {"balance": "false"})
    f.write_bytes(b"\xef\xbb\xbf" + f.read_bytes())  # a BOM: the same file (was refused by json)
    same = jta.load(str(tmp_path), {"balance": "false"})
    assert len(same.train) == len(clean.train)
    np.testing.assert_array_equal(same.train[0].traj, clean.train[0].traj)
    f.write_text("[[1, 2,\n 3]\n")
    with pytest.raises(DataError, match=r"seq_9\.json:3: not valid JSON \(Expecting .,. delimiter"):
        jta.load(str(tmp_path), {})
    f.write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(DataError, match=r"seq_9\.json: JSON nested too deeply"):
        jta.load(str(tmp_path), {})
    f.write_bytes(b"[[1,\n\x80]]")
    with pytest.raises(DataError, match=r"seq_9\.json:2: byte 0x80 at column 1 is not UTF-8"):
        jta.load(str(tmp_path), {})
    for key, value in (("stride", "0"), ("plane_tol_deg", "nan"), ("neighbour_radius", "-1"), ("seed", "-2")):
        with pytest.raises(DataError, match=f"--data-opt {key}={value}: expected"):
            jta.load(str(tmp_path), {key: value})
