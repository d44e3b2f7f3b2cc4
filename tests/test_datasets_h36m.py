"""The Human3.6M reader on fixtures in the exp-map text export and in the official CDF layout.

Exp-map export (h3.6m/dataset as used by Martinez et al.): S<k>/<activity>_<n>.txt, 50 fps, 99
comma-separated numbers per line (root translation mm, root rotation exp-map, 31 joints'
exp-maps), skeleton y up. Official positions: S<k>/MyPoseFeatures/D3_Positions/<Activity>.cdf,
variable Pose [1, T, 96] in mm, z up.
"""

import numpy as np
import pytest

from socialpose_core.datasets import DataError
from socialpose_core.datasets import h36m

N_FRAMES = 500  # 10 s at 50 fps: 25 columns at 2.5 fps, 5 windows of 21


@pytest.fixture(autouse=True)
def _no_cache(monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", "off")


def walk(n=N_FRAMES, speed_mm=1400.0, turn=0.0):
    """Absolute root channels of a walk along a curve in the file frame (x, y up, z)."""
    t = np.arange(n) / 50.0
    yaw = turn * t  # heading about the vertical (y) axis
    # the rest pose faces +z; rotated by the root (row vectors: v @ R) it faces (-sin, 0, cos)
    vx, vz = -np.sin(yaw) * speed_mm / 50.0, np.cos(yaw) * speed_mm / 50.0
    x, z = np.cumsum(vx) + 300.0, np.cumsum(vz) - 200.0
    y = 920.0 + 10 * np.sin(2 * np.pi * 2 * t)  # pelvis height bobbing
    ch = np.zeros((n, 99))
    ch[:, 0], ch[:, 1], ch[:, 2] = x, y, z
    ch[:, 4] = yaw  # root rotation about y
    ch[:, 9] = 0.3 * np.sin(2 * np.pi * t)  # a little knee motion (joint 2's exp-map)
    return ch


def to_deltas(ch):
    """The same motion as per-frame body-frame increments (inverse of revert_coordinate_space)."""
    out = ch.copy()
    R = h36m.expmap_to_rotmat(ch[:, 3:6])
    R_prev, T_prev = np.eye(3), np.zeros(3)
    for t in range(len(ch)):
        dR = R[t] @ R_prev.T
        out[t, :3] = R_prev @ (ch[t, :3] - T_prev)
        out[t, 3:6] = [0.0, np.arctan2(dR[0, 2], dR[0, 0]), 0.0]  # rotation about y
        R_prev, T_prev = R[t], ch[t, :3]
    return out


def write_txt(path, ch):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(",".join(f"{v:.7f}" for v in row) for row in ch) + "\n")


@pytest.fixture(scope="module")
def expmap_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("h36m") / "dataset"
    ch = walk(turn=0.2)
    write_txt(root / "S1" / "walking_1.txt", ch)
    write_txt(root / "S5" / "walkingdog_2.txt", walk(speed_mm=1000.0))
    write_txt(root / "S9" / "walking_1.txt", ch)
    write_txt(root / "S11" / "walkingtogether_1.txt", walk())
    write_txt(root / "S1" / "eating_1.txt", walk())  # not a walking activity: ignored
    return root, ch


def test_expmap_split_trajectory_and_pose(expmap_root):
    root, ch = expmap_root
    ds = h36m.load(str(root), {})
    assert ds.protocol.obs_len == 9 and ds.protocol.pred_len == 12 and ds.protocol.fps == 2.5
    assert {s.meta.scene_id.split("/")[0] for s in ds.train} == {"S1", "S5"}
    assert {s.meta.scene_id.split("/")[0] for s in ds.val} == {"S11"}
    assert {s.meta.scene_id.split("/")[0] for s in ds.test} == {"S9"}
    assert "root absolute" in ds.description
    assert not any("eating" in s.meta.scene_id for s in ds.train)
    scene = next(s for s in ds.test if s.meta.scene_id == "S9/walking_1/0/S9/walking_1")
    assert scene.num_agents == 1
    # pelvis ground projection: file (x, z) -> ground (x, -z), metres, every 20th frame
    expect = np.stack([ch[::20, 0], -ch[::20, 2]], -1)[:21] / 1000.0
    np.testing.assert_allclose(scene.traj[0], expect, atol=1e-4)
    # 17 joints, pelvis-relative, z up; hips 0.133 m from the pelvis, head above
    p = scene.pose3d[0]
    assert p.shape == (21, 17, 3) and scene.meta.skeleton3d == "h36m_17"
    np.testing.assert_allclose(np.linalg.norm(p[:, 1], axis=-1), 0.132948591, atol=1e-5)
    assert (p[:, 10, 2] > 0.6).all()  # head
    assert (p[:, 3, 2] < -0.8).all()  # right ankle below the pelvis
    # the body turns with the root rotation: the hips axis stays perpendicular to the heading
    hips = p[:, 1, :2] - p[:, 4, :2]
    heading = np.diff(scene.traj[0], axis=0)
    cos = np.sum(hips[:-1] * heading, -1) / np.linalg.norm(hips[:-1], axis=-1) / np.linalg.norm(heading, axis=-1)
    assert np.abs(cos).max() < 0.1


def test_forward_kinematics_zero_pose():
    P = h36m.forward_kinematics(np.zeros((1, 99)))[0]
    np.testing.assert_allclose(P[3], [-132.948591, -442.894612 - 454.206447, 0], atol=1e-6)
    np.testing.assert_allclose(P[8], [132.948826, -442.894413 - 454.206590, 0], atol=1e-6)


def test_root_delta_convention_auto_detected(tmp_path):
    ch = walk(turn=0.3)
    write_txt(tmp_path / "S9" / "walking_1.txt", to_deltas(ch))
    ds = h36m.load(str(tmp_path), {})
    assert "root delta" in ds.description
    expect = np.stack([ch[::20, 0], -ch[::20, 2]], -1)[:21] / 1000.0
    np.testing.assert_allclose(ds.test[0].traj[0], expect, atol=1e-3)
    forced = h36m.load(str(tmp_path), {"root": "absolute"})
    assert not np.allclose(forced.test[0].traj[0], expect, atol=1e-2)


def test_bad_lines(tmp_path):
    ch = walk()
    path = tmp_path / "S9" / "walking_1.txt"
    write_txt(path, ch)
    lines = path.read_text().splitlines()
    lines[6] = ",".join(lines[6].split(",")[:98])
    lines[8] = lines[8].replace(lines[8].split(",")[5], "nan", 1)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"walking_1\.txt:7: expected 99 comma-separated numbers"):
        h36m.load(str(tmp_path), {})
    ds = h36m.load(str(tmp_path), {"skip_bad": "true"})
    assert "skipped 2 bad input item(s)" in ds.description and ds.test
    with pytest.raises(DataError, match="root=sideways"):
        h36m.load(str(tmp_path), {"root": "sideways"})
    with pytest.raises(DataError, match="no Human3.6M walking files"):
        h36m.load(str(tmp_path / "S9"), {"activities": "walkingdog"})


def test_official_cdf_positions(tmp_path):
    cdflib = pytest.importorskip("cdflib")
    from cdflib.cdfwrite import CDF

    ch = walk(turn=-0.2)
    world = h36m.forward_kinematics(ch) @ h36m.Y_UP_TO_Z_UP.T  # mm, z up, as D3_Positions
    for subj, name in (("S1", "Walking"), ("S1", "WalkDog 1"), ("S9", "Walking"), ("S11", "WalkTogether")):
        d = tmp_path / subj / "MyPoseFeatures" / "D3_Positions"
        d.mkdir(parents=True, exist_ok=True)
        c = CDF(str(d / f"{name}.cdf"), cdf_spec={"Majority": "row_major"}, delete=True)
        c.write_var({"Variable": "Pose", "Data_Type": CDF.CDF_FLOAT, "Num_Elements": 1, "Rec_Vary": True,
                     "Dim_Sizes": [len(world), 96]}, var_attrs={},
                    var_data=world.reshape(1, len(world), 96).astype(np.float32))
        c.close()
    write_txt(tmp_path / "S9" / "walking_1.txt", walk())  # the cdf files win under source=auto
    ds = h36m.load(str(tmp_path), {})
    assert ds.description.startswith("Human3.6M walking (cdf")
    assert {s.meta.scene_id.split("/")[1] for s in ds.train} == {"Walking", "WalkDog_1"}
    expect = world[::20, 0, :2][:21] / 1000.0
    np.testing.assert_allclose(ds.test[0].traj[0], expect, atol=1e-3)
    assert ds.test[0].pose3d.shape == (1, 21, 17, 3)
    assert cdflib is not None


def _three_subjects(root):
    for s in ("S1", "S11", "S9"):
        write_txt(root / s / "walking_1.txt", walk())


def test_empty_file_is_an_error_not_a_smaller_split(tmp_path):
    # an empty file used to vanish: the test split shrank with no word
    _three_subjects(tmp_path)
    clean = h36m.load(str(tmp_path), {})
    (tmp_path / "S9" / "walking_2.txt").write_text("\n\n")
    with pytest.raises(DataError, match=r"S9/walking_2\.txt: empty file; expected one line of 99"):
        h36m.load(str(tmp_path), {})
    skipped = h36m.load(str(tmp_path), {"skip_bad": "true"})
    assert "1 x empty file" in skipped.description and len(skipped.test) == len(clean.test)


def test_binary_file_names_the_line(tmp_path):
    _three_subjects(tmp_path)
    (tmp_path / "S9" / "walking_2.txt").write_bytes(b"1,2\n" + bytes(range(256)))  # was: UnicodeDecodeError
    with pytest.raises(DataError, match=r"S9/walking_2\.txt:3: byte 0x80 at column 118 is not UTF-8 text"):
        h36m.load(str(tmp_path), {})


def test_values_out_of_range_and_bom(tmp_path):
    _three_subjects(tmp_path)
    clean = h36m.load(str(tmp_path), {})
    f = tmp_path / "S1" / "walking_1.txt"
    lines = f.read_text().splitlines()
    lines[7] = "1e300," + lines[7].split(",", 1)[1]
    f.write_text("\n".join(lines) + "\n")
    # finite in float64, inf in a float32 scene (was: the frame silently missing)
    with pytest.raises(DataError, match=r"walking_1\.txt:8: joint positions beyond 1e5 m"):
        h36m.load(str(tmp_path), {})
    lines[7] = "1," + ",".join(["0"] * 50 + ["nan"] + ["0"] * 47)
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"walking_1\.txt:8: column 52 is nan; expected 99 finite numbers"):
        h36m.load(str(tmp_path), {})
    write_txt(f, walk())
    f.write_bytes(b"\xef\xbb\xbf" + f.read_bytes())  # a BOM: the same data
    same = h36m.load(str(tmp_path), {})
    np.testing.assert_array_equal(same.train[0].traj, clean.train[0].traj)
    with pytest.raises(DataError, match="stride=0: expected an integer >= 1"):
        h36m.load(str(tmp_path), {"stride": "0"})


def test_subject_in_two_splits(tmp_path):
    _three_subjects(tmp_path)
    with pytest.raises(DataError, match="--data-opt test: subject S1 is also in train"):  # was: silently test
        h36m.load(str(tmp_path), {"test": "S9,S1"})
