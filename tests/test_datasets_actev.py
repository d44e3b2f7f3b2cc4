"""The ACTEV reader on fixtures in the layout Next's preprocessing prepares (google/next-prediction
NOTES.md): virat_2.5fps_resized_allfeature/{split}/<video>.txt rows 'frame_num person_id X Y'
(frame step 12, pixels of 1920x1080) and anno_kp/{split}/<video>.p, a Python-2 style pickle of
{"frame_pid": [17, 3] 'X Y logit'} read through the restricted unpickler.
"""

import numpy as np
import pytest

from socialpose_core import restricted_pickle
from socialpose_core.datasets import DataError
from socialpose_core.datasets import actev

VIDEO = {"train": "VIRAT_S_000000", "val": "VIRAT_S_000001", "test": "VIRAT_S_000002"}


@pytest.fixture(autouse=True)
def _no_cache(monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", "off")


def body(x, y):
    """COCO-17 keypoints of a 120 px tall person whose hips' midpoint is at (x, y)."""
    dy = np.array([-60, -63, -63, -61, -61, -40, -40, -20, -20, 0, 0, 0, 0, 30, 30, 60, 60], float)
    dx = np.array([0, -3, 3, -6, 6, -12, 12, -16, 16, -18, 18, -8, 8, -8, 8, -8, 8], float)
    return np.stack([x + dx, y + dy, np.full(17, 3.5)], -1)


def write_video(root, split, video, n_steps=30, start=0, kp=True):
    tdir = root / "virat_2.5fps_resized_allfeature" / split
    tdir.mkdir(parents=True, exist_ok=True)
    lines, kps = [], {}
    for k in range(n_steps):
        frame = start + 12 * k
        for pid, (x0, vx) in {1: (100.0, 8.0), 2: (900.0, -5.0)}.items():
            x, y = x0 + vx * k, 500.0 + 2.0 * k
            lines.append(f"{frame}\t{pid}\t{x:.2f}\t{y:.2f}")
            kps[f"{frame}_{pid}"] = body(x, y)
    (tdir / f"{video}.txt").write_text("\n".join(lines) + "\n")
    if kp:
        kdir = root / "anno_kp" / split
        kdir.mkdir(parents=True, exist_ok=True)
        (kdir / f"{video}.p").write_bytes(restricted_pickle.dumps(kps, protocol=2))


@pytest.fixture
def root(tmp_path):
    for split, video in VIDEO.items():
        write_video(tmp_path, split, video, start=36)
    return tmp_path


def test_pixels_protocol_and_keypoints(root):
    ds = actev.load(str(root), {})
    p = ds.protocol
    assert (p.obs_len, p.pred_len, p.fps, p.units) == (8, 12, 2.5, "px")
    assert ds.train and ds.val and ds.test
    assert "Top-1" in ds.description and "best-of-20" in ds.description and "best-of-20" in actev.SPEC.description
    s = next(x for x in ds.train if x.meta.scene_id == "VIRAT_S_000000/36/1")
    np.testing.assert_allclose(s.traj[0, :, 0], 100.0 + 8.0 * np.arange(20), atol=1e-3)
    assert s.num_agents == 2 and s.meta.traj_type == 0  # no metre-based categorisation
    assert s.meta.skeleton2d == "coco_17" and s.pose2d.shape == (2, 20, 17, 2)
    # pelvis-relative pixels; scale = median keypoint height (120 px)
    np.testing.assert_allclose(s.pose2d[0, 0, 15], [-8.0, 60.0], atol=1e-4)
    assert s.meta.pose2d_scale == pytest.approx(123.0)
    assert len(ds.test) == 2 * (30 - 20 + 1)


def test_pose_false_and_missing_keypoints(tmp_path):
    write_video(tmp_path, "test", "VIRAT_S_000009", kp=False)
    with pytest.raises(DataError, match="no anno_kp"):
        actev.load(str(tmp_path), {})
    ds = actev.load(str(tmp_path), {"pose": "false"})
    assert ds.test and ds.test[0].pose2d is None


def test_bad_rows_and_bad_pickles(root):
    f = root / "virat_2.5fps_resized_allfeature" / "train" / f"{VIDEO['train']}.txt"
    lines = f.read_text().splitlines()
    lines[3] = "48\t2\t905.0"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"VIRAT_S_000000\.txt:4: expected 4 fields"):
        actev.load(str(root), {})
    ds = actev.load(str(root), {"skip_bad": "true"})
    assert "skipped 1 bad input item(s)" in ds.description
    write_video(root, "train", VIDEO["train"], start=36)  # repaired
    # a keypoint entry of the wrong shape
    k = root / "anno_kp" / "val" / f"{VIDEO['val']}.p"
    kps = restricted_pickle.load_path(k, encoding="latin1")
    kps["36_1"] = np.zeros((15, 3))
    k.write_bytes(restricted_pickle.dumps(kps))
    with pytest.raises(DataError, match=r"key '36_1': keypoints of shape \[15, 3\]; expected \[17, 3\]"):
        actev.load(str(root), {"skip_bad": "false", "frame_step": "12"})
    # a pickle that names code is refused as bad input: one DataError line naming the file and the
    # global (not a RestrictedPickleError the CLI does not know), and skip_bad skips it
    k.write_bytes(b"cos\nsystem\n(S'echo pwned'\ntR.")
    with pytest.raises(DataError, match=r"VIRAT_S_000001\.p: refused global os\.system") as exc:
        actev.load(str(root), {"frame_step": "12"})
    assert "\n" not in str(exc.value)
    ds = actev.load(str(root), {"skip_bad": "true"})
    assert "1 x unreadable keypoint pickle" in ds.description and ds.val and ds.train and ds.test
    assert not any(s.joint_valid2d.any() for s in ds.val)  # that video's keypoints are missing, its tracks kept


def test_empty_and_binary_trajectory_files(root):
    f = root / "virat_2.5fps_resized_allfeature" / "train" / f"{VIDEO['train']}.txt"
    f.write_text("")
    with pytest.raises(DataError, match=r"VIRAT_S_000000\.txt: empty file"):
        actev.load(str(root), {})
    f.write_bytes(b"12 1 3.0 4.0\n\xff\xfe\x00junk\n")
    with pytest.raises(DataError, match=r"VIRAT_S_000000\.txt:2: byte 0xff at column 1 is not UTF-8"):
        actev.load(str(root), {})


def test_values_beyond_float32_and_huge_ids(root):
    f = root / "virat_2.5fps_resized_allfeature" / "train" / f"{VIDEO['train']}.txt"
    lines = f.read_text().splitlines()
    lines[2] = "60\t1\t1e300\t500.0"  # finite in float64, inf in a float32 scene
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"VIRAT_S_000000\.txt:3: X is 1e300; expected finite"):
        actev.load(str(root), {})
    lines[2] = "60\t1e20\t108.0\t500.0"  # not exact as an int64 id
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"VIRAT_S_000000\.txt:3: frame_num 60, person_id 1e20; expected integers"):
        actev.load(str(root), {})


def test_repeated_person_and_frame(root):
    f = root / "virat_2.5fps_resized_allfeature" / "train" / f"{VIDEO['train']}.txt"
    lines = f.read_text().splitlines()
    f.write_text("\n".join(lines + [lines[4].replace(lines[4].split()[2], "777.0")]) + "\n")  # was: last row won
    with pytest.raises(DataError, match=rf"VIRAT_S_000000\.txt:{len(lines) + 1}: person 1 at frame 60 again "
                                        r"\(first at line 5\)"):
        actev.load(str(root), {})
