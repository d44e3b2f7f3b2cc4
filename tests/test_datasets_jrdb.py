"""The JRDB / JRDB-Pose reader on fixtures in the JRDB training-set layout.

labels/labels_3d/<scene>.json: {"labels": {"000000.pcd": [{"label_id": "pedestrian:N", "box": {cx, cy, cz,
l, w, h, rot_z}}]}}; labels/labels_2d_pose_stitched_coco/<scene>.json: COCO images / annotations
(track_id, keypoints 17 x [x, y, v], bbox [x, y, w, h]) / categories[0].keypoints.
"""

import json

import numpy as np
import pytest

from socialpose_core.datasets import DataError
from socialpose_core.datasets import jrdb

SCENE = "bytes-cafe-2019-02-07_0"
NAMES = ["head", "right eye", "left eye", "right shoulder", "center shoulder", "left shoulder", "right elbow",
         "left elbow", "center hip", "right wrist", "right hip", "left hip", "left wrist", "right knee",
         "left knee", "right foot", "left foot"]


@pytest.fixture(autouse=True)
def _no_cache(monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", "off")


def write_scene(root, scene=SCENE, n_frames=1500, no_pose=(), reorder=False):
    labels3d, images, anns = {}, [], []
    names = list(reversed(NAMES)) if reorder else NAMES
    for f in range(n_frames):
        boxes = []
        images.append({"id": 1000 + f, "file_name": f"image_stitched/{scene}/{f:06d}.jpg"})
        for pid in (1, 2, 3):
            cx, cy = -4.0 + 1.2 * f / 15.0 * (1 if pid != 2 else -0.5), 2.0 * pid
            boxes.append({"label_id": f"pedestrian:{pid}", "box": {"cx": cx, "cy": cy, "cz": 0.0, "l": 0.5,
                                                                "w": 0.5, "h": 1.7, "rot_z": 0.0},
                          "attributes": {}, "observation_angle": 0.0})
            if (pid, f) in no_pose or pid in no_pose:
                continue
            u = 1000.0 + 30 * pid + f * 0.5
            kp = []
            for j, name in enumerate(names):
                k = NAMES.index(name)
                kp += [u + (k % 3) * 5.0, 400.0 + 10.0 * k, 2 if k != 6 else 0]  # right elbow never annotated
            anns.append({"id": len(anns), "image_id": 1000 + f, "track_id": pid, "category_id": 1,
                         "keypoints": kp, "bbox": [u - 20, 380.0, 40.0, 180.0], "num_keypoints": 16})
        labels3d[f"{f:06d}.pcd"] = boxes
    d3 = root / "labels" / "labels_3d"
    d2 = root / "labels" / "labels_2d_pose_stitched_coco"
    d3.mkdir(parents=True, exist_ok=True)
    d2.mkdir(parents=True, exist_ok=True)
    (d3 / f"{scene}.json").write_text(json.dumps({"labels": labels3d}))
    (d2 / f"{scene}.json").write_text(json.dumps({"images": images, "annotations": anns,
                                                    "categories": [{"id": 1, "name": "person", "keypoints": names}]}))


def test_positions_keypoints_and_time_split(tmp_path):
    write_scene(tmp_path, no_pose={(3, f) for f in range(0, 1500, 7)})
    ds = jrdb.load(str(tmp_path), {})
    assert (ds.protocol.obs_len, ds.protocol.pred_len, ds.protocol.fps) == (9, 12, 2.5)
    assert ds.train and ds.val and ds.test
    frames = lambda split: {int(s.meta.scene_id.split("/")[1]) for s in split}  # noqa: E731
    assert max(frames(ds.train)) < min(frames(ds.val)) <= max(frames(ds.val)) < min(frames(ds.test))
    s = next(x for x in ds.train if x.meta.scene_id.endswith("/1"))
    np.testing.assert_allclose(np.diff(s.traj[0, :, 0]), 1.2 * 6 / 15, atol=1e-4)  # 6 frames per step
    assert s.meta.skeleton2d == "jrdb_17" and s.pose2d.shape[2] == 17 and s.pose3d is None
    sk = jrdb.JRDB_17
    # pelvis-relative pixels: the head 80 px above the centre hip (pelvis)
    assert s.pose2d[0, 0, sk.index("head"), 1] == pytest.approx(-80.0)
    assert not s.joint_valid2d[0, :, sk.index("right_elbow")].any()
    assert s.meta.pose2d_scale == pytest.approx(180.0)
    # agent 3 misses keypoints every 7th frame: its windows that sample such frames in their
    # observed steps are dropped under require_pose
    n3 = sum(x.meta.scene_id.endswith("/3") for x in ds.train)
    n1 = sum(x.meta.scene_id.endswith("/1") for x in ds.train)
    assert n3 < n1
    loose = jrdb.load(str(tmp_path), {"require_pose": "false"})
    assert sum(x.meta.scene_id.endswith("/3") for x in loose.train) == n1


def test_keypoint_names_reorder_and_scene_options(tmp_path):
    write_scene(tmp_path, reorder=True)
    write_scene(tmp_path, scene="huang-lane-2019-02-12_0", n_frames=600)
    ds = jrdb.load(str(tmp_path), {"test_scenes": "huang-lane-2019-02-12_0"})
    assert {x.meta.scene_id.split("/")[0] for x in ds.test} == {"huang-lane-2019-02-12_0"}
    assert {x.meta.scene_id.split("/")[0] for x in ds.train} == {SCENE}
    s = ds.train[0]
    assert s.pose2d[0, 0, jrdb.JRDB_17.index("head"), 1] == pytest.approx(-80.0)
    only = jrdb.load(str(tmp_path), {"scenes": SCENE})
    assert {x.meta.scene_id.split("/")[0] for x in only.train + only.test} == {SCENE}


def test_bad_records(tmp_path):
    write_scene(tmp_path, n_frames=400)
    f = tmp_path / "labels" / "labels_2d_pose_stitched_coco" / f"{SCENE}.json"
    data = json.loads(f.read_text())
    data["annotations"][4]["keypoints"] = data["annotations"][4]["keypoints"][:48]
    f.write_text(json.dumps(data))
    with pytest.raises(DataError, match=r"annotations\[4\]: keypoints has 48 numbers; expected 17 joints"):
        jrdb.load(str(tmp_path), {})
    ds = jrdb.load(str(tmp_path), {"skip_bad": "true"})
    assert "skipped 1 bad input item(s)" in ds.description
    write_scene(tmp_path, n_frames=400)
    g = tmp_path / "labels" / "labels_3d" / f"{SCENE}.json"
    data = json.loads(g.read_text())
    del data["labels"]["000010.pcd"][0]["box"]["cy"]
    g.write_text(json.dumps(data))
    with pytest.raises(DataError, match=r"labels\['000010.pcd'\]\[0\]: expected"):
        jrdb.load(str(tmp_path), {"skip_bad": "false"})
    with pytest.raises(DataError, match="no labels/labels_3d"):
        jrdb.load(str(tmp_path / "labels" / "labels_3d"), {})


def _edit(path, change):
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def test_ill_typed_fields_and_huge_values_are_one_line(tmp_path):
    write_scene(tmp_path, n_frames=300)
    d3 = tmp_path / "labels" / "labels_3d" / f"{SCENE}.json"
    d2 = tmp_path / "labels" / "labels_2d_pose_stitched_coco" / f"{SCENE}.json"
    clean3, clean2 = d3.read_text(), d2.read_text()
    cases = [  # (file, change, message); each was a traceback or a silent change before
        (d2, lambda d: d.update(images=5), "field 'images' or 'annotations' missing or not a list"),
        (d2, lambda d: d.update(categories={"keypoints": NAMES}), "field 'categories' is dict"),
        (d2, lambda d: d["categories"][0].update(keypoints=[1] * 17), r"categories\[0\]\.keypoints \[1, 1"),
        (d2, lambda d: d["annotations"][0].update(track_id=float("inf")), r"annotations\[0\]: track_id inf"),
        (d2, lambda d: d["annotations"][0].update(track_id=1.5), r"annotations\[0\]: track_id 1.5; expected an int"),
        (d2, lambda d: d["annotations"][0]["keypoints"].__setitem__(0, 1e300), r"annotations\[0\]: NaN, inf or"),
        (d3, lambda d: d["labels"]["000000.pcd"][0]["box"].update(cx=1e300), r"labels\['000000.pcd'\]\[0\]: expected"),
        (d3, lambda d: d["labels"]["000000.pcd"][0]["box"].update(cx="1.0"), r"labels\['000000.pcd'\]\[0\]: expected"),
        (d3, lambda d: d["labels"].update({"999999999999.pcd": d["labels"]["000000.pcd"]}),
         "person-frames; expected at most"),
        (d3, lambda d: d.update(labels=[]), "field 'labels' missing or not an object"),
    ]
    for path, change, message in cases:
        d3.write_text(clean3)
        d2.write_text(clean2)
        _edit(path, change)
        with pytest.raises(DataError, match=message) as exc:
            jrdb.load(str(tmp_path), {})
        assert path.name in str(exc.value) and "\n" not in str(exc.value)
    d3.write_text(clean3)
    d2.write_bytes(b"\xef\xbb\xbf" + clean2.encode())  # a BOM: the same data
    assert jrdb.load(str(tmp_path), {}).train
    d2.write_text(clean2[:100])
    with pytest.raises(DataError, match=rf"{SCENE}\.json:1: not valid JSON"):
        jrdb.load(str(tmp_path), {})
    with pytest.raises(DataError, match="neighbour_radius=nan: expected a finite number >= 0"):
        jrdb.load(str(tmp_path), {"neighbour_radius": "nan"})
    with pytest.raises(DataError, match="is not a scene name"):  # was: OSError, file name too long
        jrdb.load(str(tmp_path), {"scenes": "1" * 400})
    d2.write_text(json.dumps({**json.loads(clean2), "annotations": []}))
    with pytest.raises(DataError, match="field 'annotations' is empty"):  # was: scenes without any pose
        jrdb.load(str(tmp_path), {"require_pose": "false"})


def test_repeated_person_and_frame(tmp_path):
    write_scene(tmp_path, n_frames=300)
    d3 = tmp_path / "labels" / "labels_3d" / f"{SCENE}.json"
    d2 = tmp_path / "labels" / "labels_2d_pose_stitched_coco" / f"{SCENE}.json"
    clean3, clean2 = d3.read_text(), d2.read_text()
    _edit(d3, lambda d: d["labels"]["000004.pcd"].append({**d["labels"]["000004.pcd"][0], "box": {"cx": 9, "cy": 9}}))
    with pytest.raises(DataError, match=r"labels\['000004.pcd'\]\[3\]: pedestrian:1 twice in frame"):  # was: last won
        jrdb.load(str(tmp_path), {})
    d3.write_text(clean3)
    _edit(d2, lambda d: d["annotations"].append(d["annotations"][0]))
    with pytest.raises(DataError, match=r"track 1 twice in image 1000"):
        jrdb.load(str(tmp_path), {})
    d2.write_text(clean2)
    _edit(d2, lambda d: d["images"][5].update(file_name="image_stitched/no_number.jpg"))  # was: pose silently dropped
    with pytest.raises(DataError, match=r"images\[5\]: expected"):
        jrdb.load(str(tmp_path), {})
