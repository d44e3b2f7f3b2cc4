from pathlib import Path

import numpy as np
import pytest

from socialpose_core.datasets import DataError
from socialpose_core.datasets import bvh

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
NAMES = ["Hips", "Spine", "Chest", "Neck", "Head", "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L", "Shoulder_R",
         "UpperArm_R", "LowerArm_R", "Hand_R", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L", "UpperLeg_R",
         "LowerLeg_R", "Foot_R", "Toes_R"]
PARENT = {"Hips": "joint_Root", "Spine": "Hips", "Chest": "Spine", "Neck": "Chest", "Head": "Neck", "Shoulder_L": "Chest",
          "UpperArm_L": "Shoulder_L", "LowerArm_L": "UpperArm_L", "Hand_L": "LowerArm_L", "Shoulder_R": "Chest",
          "UpperArm_R": "Shoulder_R", "LowerArm_R": "UpperArm_R", "Hand_R": "LowerArm_R", "UpperLeg_L": "Hips",
          "LowerLeg_L": "UpperLeg_L", "Foot_L": "LowerLeg_L", "Toes_L": "Foot_L", "UpperLeg_R": "Hips",
          "LowerLeg_R": "UpperLeg_R", "Foot_R": "LowerLeg_R", "Toes_R": "Foot_R"}
OFFSET = {"Hips": (0, 90, 0), "Spine": (0, 10, 0), "Chest": (0, 20, 0), "Neck": (0, 20, 0), "Head": (0, 10, 0),
          "Shoulder_L": (5, 15, 0), "UpperArm_L": (12, 0, 0), "LowerArm_L": (25, 0, 0), "Hand_L": (25, 0, 0),
          "Shoulder_R": (-5, 15, 0), "UpperArm_R": (-12, 0, 0), "LowerArm_R": (-25, 0, 0), "Hand_R": (-25, 0, 0),
          "UpperLeg_L": (10, 0, 0), "LowerLeg_L": (0, -42, 0), "Foot_L": (0, -42, 0), "Toes_L": (0, -5, 12),
          "UpperLeg_R": (-10, 0, 0), "LowerLeg_R": (0, -42, 0), "Foot_R": (0, -42, 0), "Toes_R": (0, -5, 12)}


def write_bandai(path: Path, frames=120, speed_cm=4.0, yaw_deg=0.0, start_cm=(0.0, 0.0)):
    """A Bandai-style clip: 6 channels per joint (positions replace offsets), order Z-X-Y, Y up, cm;
    the hips start at BVH (X, Z) = ``start_cm``."""
    out = ["HIERARCHY", "ROOT joint_Root", "{", "  OFFSET 0 0 0",
           "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    children = {}
    for n in NAMES:
        children.setdefault(PARENT[n], []).append(n)

    def emit(name, depth):
        pad = "  " * depth
        out.extend([f"{pad}JOINT {name}", f"{pad}{{", f"{pad}  OFFSET {' '.join(map(str, OFFSET[name]))}",
                    f"{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"])
        for c in children.get(name, []):
            emit(c, depth + 1)
        if name not in children:
            out.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET 0 5 0", f"{pad}  }}"])
        out.append(f"{pad}}}")

    emit("Hips", 1)
    out += ["}", "MOTION", f"Frames:\t{frames}", "Frame Time:\t0.0333333"]
    for k in range(frames):
        vals = [0, 0, 0, 0, 0, 0]
        for n in NAMES:
            ox, oy, oz = OFFSET[n]
            if n == "Hips":  # walks along BVH +Z (forward), i.e. -y on our ground plane
                vals += [ox + start_cm[0], oy, oz + start_cm[1] + speed_cm * k, 0, 0, yaw_deg]
            else:
                vals += [ox, oy, oz, 0, 0, 0]
        out.append(" ".join(f"{v:g}" for v in vals))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(out) + "\n")
    return path


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "cache"))


def test_parser_and_forward_kinematics(tmp_path):
    f = write_bandai(tmp_path / "a.bvh", frames=10, yaw_deg=90.0)
    b = bvh.parse_bvh(f)
    assert b.names[0] == "joint_Root" and len(b.names) == 22 and b.fps == pytest.approx(30.0, rel=1e-4)
    pos = bvh.forward_kinematics(b)
    hips, ul = b.names.index("Hips"), b.names.index("UpperLeg_L")
    # yaw 90 deg about Y turns the +X hip offset to -Z
    np.testing.assert_allclose(pos[0, ul] - pos[0, hips], [0, 0, -10], atol=1e-6)


def test_scenes_units_axes_pose_and_camera(tmp_path):
    for i in range(6):
        write_bandai(tmp_path / "clips" / f"c{i}.bvh", frames=120)
    d = bvh.load(str(tmp_path / "clips"), {})
    assert d.protocol.obs_len == 4 and d.protocol.pred_len == 12 and d.protocol.fps == 5.0
    scenes = d.train + d.val + d.test
    # 120 frames at 30 fps -> 20 steps at 5 fps -> 5 windows per clip
    assert len(scenes) == 30 and all(s.num_agents == 1 for s in scenes)
    clips = [{s.meta.scene_id.split("/")[0] for s in part} for part in (d.train, d.val, d.test)]
    assert not (clips[0] & clips[1]) and not (clips[0] & clips[2]) and not (clips[1] & clips[2])  # split by clip
    s = scenes[0]
    step = np.diff(s.traj[0], axis=0)
    np.testing.assert_allclose(step, np.tile([0.0, -0.24], (15, 1)), atol=1e-5)  # 4 cm/frame * 6 -> m, +Z -> -y
    assert s.meta.skeleton3d == "h36m_17" and s.pose3d.shape == (1, 16, 17, 3)
    head = s.pose3d[0, 0, 10]
    np.testing.assert_allclose(head, [0, 0, 0.6], atol=1e-5)  # Y up -> z up, pelvis-relative metres
    np.testing.assert_allclose(s.pose3d[0, 0, 4], [0.1, 0, 0], atol=1e-5)  # left hip at +x
    assert s.pose2d.shape == (1, 16, 17, 2) and s.joint_valid2d.all()
    assert s.pose2d[0, 0, 10, 1] < 0  # the head is above the pelvis in the image (v grows downwards)
    assert 20 < s.meta.pose2d_scale < 400


def test_bad_bvh_errors(tmp_path):
    f = write_bandai(tmp_path / "bad.bvh", frames=10)
    lines = f.read_text().splitlines()
    lines[-1] = " ".join(lines[-1].split()[:-2])
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=rf"bad.bvh:{len(lines)}: 130 values; expected 132"):
        bvh.parse_bvh(f)
    with pytest.raises(DataError, match="no clip long enough"):
        bvh.load(str(f), {"skip_bad": "true"})
    g = write_bandai(tmp_path / "g.bvh", frames=10)
    g.write_text(g.read_text().replace("JOINT Head", "JOINT Kopf"))
    with pytest.raises(DataError, match="no joint for h36m_17 'head'"):
        bvh.clip_tracks(g, {})


@pytest.mark.skipif(not (DATA / "bandai-motion-1").is_dir(), reason="../shared/data/bandai-motion-1 is absent")
def test_real_bandai_1():
    d = bvh.load(str(DATA / "bandai-motion-1"), {"limit": "8"})
    scenes = d.train + d.val + d.test
    assert scenes and all(s.pose3d.shape[2] == 17 for s in scenes)
    heads = np.array([s.pose3d[0, 0, 10, 2] for s in scenes])
    ankles = np.array([s.pose3d[0, 0, [3, 6], 2].mean() for s in scenes])
    assert (heads > 0.3).all() and (ankles < -0.6).all()  # z up, metres
    speed = np.median([np.linalg.norm(np.diff(s.traj[0], axis=0), axis=1).mean() * 5 for s in scenes])
    assert 0.3 < speed < 2.5  # walking speed in m/s


@pytest.mark.skipif(not (DATA / "bandai-motion-2-train").is_dir(), reason="../shared/data/bandai-motion-2-train is absent")
def test_real_bandai_2_turns():
    files = sorted((DATA / "bandai-motion-2-train").rglob("*walk-turn-left*.bvh"))[:3]
    assert files
    tr = bvh.clip_tracks(files[0], {})
    assert tr.fps == pytest.approx(30.0, rel=1e-3)
    v = np.diff(tr.positions[0], axis=0)
    heading = np.unwrap(np.arctan2(v[::15, 1], v[::15, 0]))
    assert heading[-1] - heading[0] > np.radians(30)  # a left turn is counter-clockwise seen from above (z up)


@pytest.mark.parametrize("key, value, expected", [
    ("limit", "-1", "limit=-1: expected an integer >= 1"),  # was: the last clip silently dropped
    ("limit", "0", "limit=0: expected an integer >= 1"),
    ("scale", "nan", "scale=nan: expected a finite number > 0"),  # was: "no clip long enough"
    ("scale", "-0.01", "scale=-0.01: expected a finite number > 0"),
    ("fps", "inf", "fps=inf: expected a finite number in \\(0, 1000\\]"),  # was: ZeroDivisionError
    ("fps", "0", r"fps=0: expected a finite number in \(0, 1000\]"),
    ("obs", "0", r"obs=0: expected an integer in \[1, 10000\]"),
    ("obs", "20000", r"obs=20000: expected an integer in \[1, 10000\]"),  # was: a protocol error naming no option
    ("stride", "0", "stride=0: expected an integer >= 1"),
    ("seed", "-1", "seed=-1: expected an integer >= 0"),
    ("split", "inf,1,1", "split=inf,1,1: expected three shares"),
])
def test_option_values_refused(tmp_path, key, value, expected):
    for i in range(3):
        write_bandai(tmp_path / "clips" / f"c{i}.bvh", frames=120)
    with pytest.raises(DataError, match=f"--data-opt {expected}"):
        bvh.load(str(tmp_path / "clips"), {key: value})


@pytest.mark.parametrize("frame_time", ["1e300", "1e-320", "0", "nan"])
def test_frame_time_out_of_range(tmp_path, frame_time):
    # 1e300 s per frame made the resampling grid absurd (ValueError: Maximum allowed size exceeded)
    f = write_bandai(tmp_path / "c.bvh", frames=120)
    f.write_text(f.read_text().replace("Frame Time:\t0.0333333", f"Frame Time: {frame_time}"))
    line = f.read_text().splitlines().index(f"Frame Time: {frame_time}") + 1
    with pytest.raises(DataError, match=rf"c\.bvh:{line}: Frame Time {frame_time}; expected seconds per frame "
                                        r"between 0.0001 and 10") as exc:
        bvh.load(str(f), {})
    assert str(exc.value).count("c.bvh") == 1  # the place once, not 'c.bvh: c.bvh:134: ...'


def test_values_beyond_float32_bom_and_line_breaks(tmp_path):
    f = write_bandai(tmp_path / "a" / "c.bvh", frames=120)
    clean = bvh.load(str(f), {})
    lines = f.read_text().splitlines()
    motion = lines.index("MOTION")
    lines[motion + 5] = lines[motion + 5].replace("0 0 0 0 0 0 ", "0 0 1e300 0 0 0 ", 1)  # was: inf, silently missing
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=rf"c\.bvh:{motion + 6}: joint positions beyond 1e5 m"):
        bvh.load(str(f), {})
    # a UTF-8 BOM and CRLF / CR line breaks are the same file
    g = write_bandai(tmp_path / "b" / "c.bvh", frames=120)
    g.write_bytes(b"\xef\xbb\xbf" + g.read_bytes().replace(b"\n", b"\r\n"))
    same = bvh.load(str(g), {})
    assert [s.meta.scene_id for s in same.train] == [s.meta.scene_id for s in clean.train]
    np.testing.assert_array_equal(same.train[0].traj, clean.train[0].traj)
    # a binary file: the line of the first byte that is not UTF-8
    g.write_bytes(b"HIERARCHY\nROOT x\n\xff\xfe\n")
    with pytest.raises(DataError, match=r"c\.bvh:3: byte 0xff at column 1 is not UTF-8 text"):
        bvh.load(str(g), {})
