"""JRDB / JRDB-Pose (Martin-Martin et al. 2021; Vendrow et al. 2023): fixed-camera scenes with
ground-truth 2D body keypoints.

Files read, under the JRDB training set (``train_dataset/``, or its ``labels/`` folder):

- positions: ``labels/labels_3d/<scene>.json`` — ``{"labels": {"000000.pcd": [{"label_id":
  "pedestrian:12", "box": {"cx", "cy", "cz", "l", "w", "h", "rot_z"}, ...}, ...], ...}}``; the
  trajectory is the box centre (cx, cy) in metres, in the frame of the robot's sensors (which is
  a fixed world frame in the scenes where the robot stands still);
- keypoints: ``labels/labels_2d_pose_stitched_coco/<scene>.json`` (JRDB-Pose, COCO layout) —
  ``images`` (``id``, ``file_name`` ending in the 6-digit frame number), ``annotations``
  (``image_id``, ``track_id`` = the number of the 3D ``label_id``, ``keypoints`` 17 x [x, y, v]
  in pixels of the stitched panorama, ``bbox`` [x, y, w, h]), ``categories[0].keypoints`` (the
  joint names, used to order the joints when present). Visibility v = 0 marks a keypoint not
  annotated (missing); 1 (occluded) and 2 (visible) are kept. The layout is registered as
  ``jrdb_17`` (JRDB-Pose's head, eyes, shoulders, neck, elbows, pelvis, wrists, hips, knees,
  feet; pelvis = its centre-hip joint).

Scenes: the robot-stationary ones of VITA's JRDB trajectory extraction (vita-epfl/JRDB-Traj,
``train_traj_extractor.py``), or ``scenes=`` a comma-separated list. JRDB is annotated at
15 fps; every 6th frame gives 2.5 fps, windows of 9 + 12. ``require_pose=true`` (default, as the
paper: "samples with trajectory and ground truth 2D pose annotations") keeps a scene only when its
primary has keypoints at every observed step. The official test labels are hidden, so the
training scenes are split by time within each scene: the first 80 % of frames train, the next
10 % validation, the last 10 % test (``test_scenes=`` instead puts whole scenes in test). 2D pose
is pelvis-relative pixels divided by the median box height in pixels.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Optional

import numpy as np

from socialpose_core.datasets import DataError, DatasetSpec, option_bool
from socialpose_core.datasets.cache import Problems, cached_load, skip_bad_option
from socialpose_core.datasets.reader_checks import (EXACT_INT, PIXEL_LIMIT, json_number, json_numbers, load_json,
                                                    number, within)
from socialpose_core.datasets.tracks import Tracks, splits_dataset, tracks_to_scenes
from socialpose_core.scene import Dataset, Protocol
from socialpose_core.skeletons import Skeleton, _limb_subsets, register_skeleton

NAME = "jrdb"
VERSION = "2"  # 2: ill-typed fields, values beyond float32 and frame numbers that span a huge grid refused
MAX_GRID_CELLS = 5e6  # people x 15 fps frames of one scene (real ones: about 1e6)
PROTOCOL = Protocol(obs_len=9, pred_len=12, fps=2.5, units="m")
SOURCE_FPS = 15.0
STATIC_SCENES = (
    "bytes-cafe-2019-02-07_0", "huang-lane-2019-02-12_0", "gates-basement-elevators-2019-01-17_1",
    "hewlett-packard-intersection-2019-01-24_0", "jordan-hall-2019-04-22_0", "packard-poster-session-2019-03-20_2",
    "stlc-111-2019-04-19_0", "svl-meeting-gates-2-2019-04-08_0", "svl-meeting-gates-2-2019-04-08_1",
    "tressider-2019-03-16_1", "gates-ai-lab-2019-02-08_0", "packard-poster-session-2019-03-20_1",
    "tressider-2019-03-16_0",
)
JOINTS = ("head", "right_eye", "left_eye", "right_shoulder", "neck", "left_shoulder", "right_elbow", "left_elbow",
          "pelvis", "right_wrist", "right_hip", "left_hip", "left_wrist", "right_knee", "left_knee", "right_foot",
          "left_foot")

JRDB_17 = register_skeleton(
    Skeleton(
        name="jrdb_17",
        description="JRDB-Pose's 17 keypoints (Vendrow et al. 2023), in its annotation order",
        joints=JOINTS,
        edges=(("head", "right_eye"), ("head", "left_eye"), ("head", "neck"), ("neck", "right_shoulder"),
               ("neck", "left_shoulder"), ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
               ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"), ("neck", "pelvis"),
               ("pelvis", "right_hip"), ("pelvis", "left_hip"), ("right_hip", "right_knee"),
               ("right_knee", "right_foot"), ("left_hip", "left_knee"), ("left_knee", "left_foot")),
        pelvis=("pelvis",),
        subsets={
            **_limb_subsets("left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_knee", "right_knee",
                            "left_foot", "right_foot", "left_hip", "right_hip"),
            "head": ("head", "right_eye", "left_eye"),
            "torso": ("neck", "right_shoulder", "left_shoulder", "pelvis", "right_hip", "left_hip"),
        },
    )
)

OPTIONS = {
    "scenes": "comma-separated scene names (default: the 13 robot-stationary training scenes)",
    "test_scenes": "comma-separated scenes that form the test split whole (default: split each scene by time)",
    "require_pose": "keep only scenes whose primary has keypoints at every observed step (default true)",
    "stride": "window stride in 2.5 fps steps (default 1)",
    "neighbour_radius": "only neighbours within this many metres at the last observed step (default: all)",
    "skip_bad": "true: skip malformed records and report how many (default false)",
    "cache": "false: do not read or write the safetensors cache (default true)",
}


def _norm_joint(name: str) -> str:
    n = name.lower().replace(" ", "_").replace("-", "_")
    return {"center_shoulder": "neck", "centre_shoulder": "neck", "center_hip": "pelvis", "centre_hip": "pelvis",
            "nose": "head", "right_ankle": "right_foot", "left_ankle": "left_foot"}.get(n, n)


def _frame_of(name: str) -> Optional[int]:
    m = re.search(r"(\d+)(?:\.\w+)?$", str(name))
    return int(m.group(1)) if m else None


def _label_number(label_id) -> Optional[int]:
    m = re.fullmatch(r"[A-Za-z_]+:(\d+)", str(label_id))
    return int(m.group(1)) if m else None


def find_dirs(path: str) -> tuple[Path, Optional[Path]]:
    p = Path(path)
    for labels in (p / "labels", p):
        if (labels / "labels_3d").is_dir():
            pose = labels / "labels_2d_pose_stitched_coco"
            return labels / "labels_3d", pose if pose.is_dir() else None
    raise DataError(f"{path}: no labels/labels_3d/ folder; expected the JRDB train_dataset layout "
                    f"(labels/labels_3d/<scene>.json and labels/labels_2d_pose_stitched_coco/<scene>.json)")


def read_positions(path: Path, problems: Problems) -> dict[int, dict[int, tuple[float, float]]]:
    """person -> frame -> (cx, cy) of the pedestrian boxes."""
    expected = 'a JSON object {"labels": {"000000.pcd": [boxes], ...}}'
    data = load_json(path, expected)
    labels = data.get("labels") if isinstance(data, dict) else None
    if not isinstance(labels, dict):
        raise DataError(f"{path}: field 'labels' missing or not an object; expected {expected}")
    out: dict[int, dict[int, tuple[float, float]]] = {}
    for key, boxes in labels.items():
        frame = _frame_of(Path(key).stem)
        if frame is None or not isinstance(boxes, list):
            problems.bad(f"{path}: labels[{key!r}]", "expected a frame key like '000123.pcd' and a list of boxes",
                         "bad frame entry")
            continue
        for i, b in enumerate(boxes):
            where = f"{path}: labels[{key!r}][{i}]"
            try:
                pid = _label_number(b["label_id"])
                cx, cy = json_number(b["box"]["cx"]), json_number(b["box"]["cy"])
            except (KeyError, TypeError, ValueError):
                problems.bad(where, "expected {\"label_id\": \"pedestrian:N\", \"box\": {\"cx\": .., \"cy\": ..}}",
                             "missing field")
                continue
            if pid is None or not within([cx, cy]).all():
                problems.bad(where, f"expected label_id 'pedestrian:N' and finite cx, cy (|x| <= 1e5 m), got "
                                    f"{str(b.get('label_id'))[:40]!r}, {cx:g}, {cy:g}", "bad box")
                continue
            if frame in out.get(pid, {}):
                problems.bad(where, f"pedestrian:{pid} twice in frame {key!r}; expected one box per person and frame",
                             "repeated person and frame")
                continue
            out.setdefault(pid, {})[frame] = (cx, cy)
    return out


def read_keypoints(path: Path, problems: Problems):
    """(person -> frame -> [17, 3] array, box heights) from a JRDB-Pose stitched COCO file."""
    expected = "a COCO-style JSON object with lists 'images' and 'annotations'"
    data = load_json(path, expected)
    images = data.get("images") if isinstance(data, dict) else None
    anns = data.get("annotations") if isinstance(data, dict) else None
    if not isinstance(images, list) or not isinstance(anns, list):
        raise DataError(f"{path}: field 'images' or 'annotations' missing or not a list; expected {expected}")
    if not anns:  # a JRDB-Pose file holds the poses of its scene; none at all is a broken file
        raise DataError(f"{path}: field 'annotations' is empty; expected the scene's 2D poses")
    order = list(range(17))
    cats = data.get("categories") or []
    if not isinstance(cats, list):
        raise DataError(f"{path}: field 'categories' is {type(cats).__name__}; expected a list of objects")
    names = cats[0].get("keypoints") if cats and isinstance(cats[0], dict) else None
    if names:
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise DataError(f"{path}: categories[0].keypoints {str(names)[:60]}; expected the 17 joint names")
        mapped = [_norm_joint(n) for n in names]
        if len(mapped) != 17 or set(mapped) != set(JOINTS):
            raise DataError(f"{path}: categories[0].keypoints {names} do not name the 17 JRDB-Pose joints {list(JOINTS)}")
        order = [mapped.index(j) for j in JOINTS]
    frame_of = {}
    for i, im in enumerate(images):
        try:
            frame = _frame_of(Path(im["file_name"]).stem)
            assert frame is not None and im["id"] not in frame_of
            frame_of[im["id"]] = frame
        except (KeyError, TypeError, AssertionError):
            problems.bad(f"{path}: images[{i}]", "expected {\"id\": (not seen before), \"file_name\": "
                                                 "\".../000123.jpg\"}", "bad image")
    out: dict[int, dict[int, np.ndarray]] = {}
    heights = []
    for i, a in enumerate(anns):
        where = f"{path}: annotations[{i}]"
        try:
            frame = frame_of[a["image_id"]]
            pid = json_number(a["track_id"])
            kp = json_numbers(a["keypoints"])
        except (KeyError, TypeError, ValueError):
            problems.bad(where, "expected image_id (of a listed image), a numeric track_id and a list of numbers "
                                "keypoints", "missing field")
            continue
        if not (abs(pid) <= EXACT_INT and pid == int(pid)):
            problems.bad(where, f"track_id {pid:g}; expected an integer of at most 2**53", "bad track id")
            continue
        pid = int(pid)
        if kp.size != 51:
            problems.bad(where, f"keypoints has {kp.size} numbers; expected 17 joints x [x, y, v] = 51",
                         "wrong joint count")
            continue
        kp = kp.reshape(17, 3)[order]
        if not (np.isfinite(kp).all() and within(kp[:, :2], PIXEL_LIMIT).all()):
            problems.bad(where, "NaN, inf or |x| > 4e5 in keypoints; expected pixels and visibility 0/1/2", "NaN")
            continue
        box = a.get("bbox")
        if box is not None and not (isinstance(box, list) and len(box) == 4 and type(box[3]) in (int, float)
                                    and 0 <= box[3] <= PIXEL_LIMIT):
            problems.bad(where, f"bbox {str(box)[:60]}; expected [x, y, w, h] with a height >= 0 in pixels", "bad bbox")
            continue
        if frame in out.get(pid, {}):
            problems.bad(where, f"track {pid} twice in image {a['image_id']!r}; expected one pose per person and "
                                f"image", "repeated person and frame")
            continue
        out.setdefault(pid, {})[frame] = kp
        if box is not None and box[3] > 0:
            heights.append(float(box[3]))
    return out, heights


def scene_tracks(scene: str, pos: dict, kps: dict, where: str = "") -> Optional[Tracks]:
    if not pos:
        return None
    frames = sorted({f for d in pos.values() for f in d})
    f0, f1 = frames[0], frames[-1]
    ids = sorted(pos)
    n, t = len(ids), f1 - f0 + 1
    if n * t > MAX_GRID_CELLS:  # one wrong frame number would allocate the whole gap
        raise DataError(f"{where or scene}: frames {f0}..{f1} for {n} people make {n * t:g} person-frames; expected "
                        f"at most {MAX_GRID_CELLS:g} (a wrong frame number?)")
    positions = np.full((n, t, 2), np.nan)
    pose = np.full((n, t, 17, 2), np.nan)
    jv = np.zeros((n, t, 17), bool)
    for a, pid in enumerate(ids):
        for f, xy in pos[pid].items():
            positions[a, f - f0] = xy
        for f, kp in kps.get(pid, {}).items():
            if f0 <= f <= f1:
                pose[a, f - f0] = kp[:, :2]
                jv[a, f - f0] = kp[:, 2] > 0
    valid = np.isfinite(positions).all(-1)
    return Tracks(frames=np.arange(f0, f1 + 1), positions=positions, valid=valid, agent_ids=ids, pose2d=pose,
                  joint_valid2d=jv, skeleton2d="jrdb_17", fps=SOURCE_FPS, name=scene)


def _cut(tr: Tracks, a: int, b: int) -> Tracks:
    sl = slice(a, b)
    return Tracks(frames=tr.frames[sl], positions=tr.positions[:, sl], valid=tr.valid[:, sl], agent_ids=tr.agent_ids,
                  pose2d=tr.pose2d[:, sl], joint_valid2d=tr.joint_valid2d[:, sl], skeleton2d=tr.skeleton2d,
                  fps=tr.fps, name=tr.name, pose2d_scale=tr.pose2d_scale)


def _list(options, key, default):
    v = options.get(key)
    out = tuple(default) if v is None else tuple(s.strip() for s in v.split(",") if s.strip())
    bad = [s for s in out if not re.fullmatch(r"[\w.-]{1,200}", s)]
    if bad:  # a name is also a file name: one of 400 characters made Path.exists raise OSError
        raise DataError(f"--data-opt {key}={str(v)[:60]}: {bad[0][:40]!r} is not a scene name; expected names "
                        f"like bytes-cafe-2019-02-07_0")
    return out


def _load(path: str, options: dict) -> Dataset:
    pos_dir, pose_dir = find_dirs(path)
    scenes = _list(options, "scenes", STATIC_SCENES)
    test_scenes = set(_list(options, "test_scenes", ()))
    require_pose = option_bool(options, "require_pose", True)
    stride = number(options, "stride", 1, int, minimum=1)
    radius = number(options, "neighbour_radius", None, float, minimum=0)
    problems = Problems(skip_bad_option(options))
    if pose_dir is None:
        raise DataError(f"{path}: no labels/labels_2d_pose_stitched_coco/ folder (JRDB-Pose keypoints)")
    unknown = sorted(test_scenes - set(scenes))
    if unknown:
        raise DataError(f"--data-opt test_scenes: {', '.join(unknown)} not among the scenes read")
    parsed, heights, missing = [], [], []
    for scene in scenes:
        f3, f2 = pos_dir / f"{scene}.json", pose_dir / f"{scene}.json"
        if not f3.exists() or not f2.exists():
            missing.append(scene)
            continue
        kps, h = read_keypoints(f2, problems)
        heights += h
        tr = scene_tracks(scene, read_positions(f3, problems), kps, str(f3))
        if tr is not None:
            parsed.append(tr)
    if not parsed:
        raise DataError(f"{path}: none of the scenes {', '.join(scenes[:4])}... has both labels_3d/<scene>.json "
                        f"and labels_2d_pose_stitched_coco/<scene>.json")
    scale = float(np.median(heights)) if heights else 1.0
    splits: dict[str, list] = {"train": [], "val": [], "test": []}
    for tr in parsed:
        tr.pose2d_scale = scale
        t = tr.num_frames
        if test_scenes:
            parts = {"test" if tr.name in test_scenes else "train": tr}
        else:
            a, b = int(round(0.8 * t)), int(round(0.9 * t))
            parts = {"train": _cut(tr, 0, a), "val": _cut(tr, a, b), "test": _cut(tr, b, t)}
        for split, part in parts.items():
            got = tracks_to_scenes(part, PROTOCOL, NAME, stride=stride, neighbour_radius=radius)
            if require_pose:
                obs = PROTOCOL.obs_len
                got = [s for s in got if s.joint_valid2d[0, :obs].any(-1).all()]
            splits[split].extend(got)
    return splits_dataset(
        NAME, PROTOCOL, splits,
        f"JRDB-Pose fixed-camera scenes ({len(parsed)}{'; missing ' + ', '.join(missing) if missing else ''}): "
        f"{{scenes}} scenes, 2D pose jrdb_17, pose2d_scale {scale:.1f} px", problems.report(NAME),
        empty=f"{path}: the JRDB scenes yield no scene: no pedestrian is tracked for {PROTOCOL.seq_len} steps at "
              f"2.5 fps{' with keypoints at every observed step' if require_pose else ''}")


def load(path: Optional[str], options: dict) -> Dataset:
    if not path:
        raise DataError("jrdb needs a path: --data jrdb:PATH/TO/train_dataset")
    pos_dir, pose_dir = find_dirs(path)
    scenes = _list(options, "scenes", STATIC_SCENES)
    files = [d / f"{s}.json" for s in scenes for d in (pos_dir, pose_dir) if d is not None and (d / f"{s}.json").exists()]
    return cached_load(NAME, files, options, lambda: _load(path, options), version=VERSION)


SPEC = DatasetSpec(
    name=NAME,
    load=load,
    protocol=PROTOCOL,
    description="JRDB / JRDB-Pose fixed-camera training scenes: labels_3d positions + stitched COCO "
                "keypoints (17 joints, 2D); 15 -> 2.5 fps, 9 + 12",
    needs_path=True,
    options=OPTIONS,
    pose=("2d",),
)
