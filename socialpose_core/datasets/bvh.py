"""BVH motion capture of any skeleton, as single-walker scenes with 3D and 2D pose.

Parser: HIERARCHY (ROOT / JOINT / End Site, OFFSET, CHANNELS in any order, position channels
replacing the offset where present) and MOTION (Frames, Frame Time, one line of channel values
per frame). Forward kinematics: a joint's rotation is the product of its rotation channels in
the order listed (``Zrotation Xrotation Yrotation`` -> Rz @ Rx @ Ry), applied to column vectors.

Units and axes: BVH centimetres (``scale``, default 0.01 m per unit), Y up; converted to metres
with z up by (X, Y, Z) -> (X, -Z, Y). The ground-plane trajectory is the ``root_joint``'s
(default: the joint mapped to the pelvis, ``Hips``) horizontal position, since in the Bandai
clips the top joint ``joint_Root`` stays still. pose3d is the mapped h36m_17 joints relative to
the pelvis, in those world axes.

Joint map to h36m_17: for the Bandai 22-joint skeleton pelvis=Hips, hips=UpperLeg_*,
knees=LowerLeg_*, ankles=Foot_*, spine=Spine, thorax=Chest, neck=Neck, head=Head,
shoulders=UpperArm_*, elbows=LowerArm_*, wrists=Hand_*; other skeletons by name matching
(CMU / Mixamo style: LeftUpLeg, LeftLeg, LeftFoot, LeftArm, LeftForeArm, LeftHand, Spine1, ...,
prefixes such as ``mixamorig:`` dropped, case and ``_`` / ``.`` ignored). A skeleton missing a
mapped joint is refused with the names it has.

Virtual camera for 2D keypoints (pixels): a static pinhole camera per clip, 1920x1080, focal
1000 px, principal point (960, 540), no roll; joints less than 0.5 m in front of it are missing.
Where it stands (``camera``):

- ``first``: 1.6 m above the ground, looking horizontally along +y from 30 m before the clip's
  *first* position. Never placed from later frames (the mean or extent of the clip would let the
  perspective of an observed pose tell where the walker is going), but it moves with the start
  mark and always looks the same way: on choreographed clips (Bandai: walk, turn after a set
  distance) the pose's size and view angle tell how far the walker is from the start and which
  way it heads in the capture room (on Bandai-2, a quadratic fit of four such numbers of the
  observed 2D pose explains 88 % of the variance of the distance walked from the start; 3 %
  under ``random``).
- ``random`` (default): drawn per clip from a generator seeded by the file's name and
  ``camera_seed``, never from its motion: it stands at a uniform azimuth 10-20 m (horizontally)
  from a point within 1 m of the capture volume's origin, 1.2-4 m above the ground (a robot's to
  a surveillance camera's height), aimed at that point 1 m above the ground (pitched 0.5-17
  degrees down). On Bandai (walkers within 5.5 m of the origin) the walker is in front of it and
  in the image for the whole clip; clips with joints behind their camera are reported in one
  line. The default, since it is no shortcut: a view that is unrelated to the path, as a real
  camera's is.

Either way the 2D keypoints are divided by the dataset's median person height in pixels
(pose2d_scale).

Protocol: 4 + 12 at 5 fps by default (30 fps resampled exactly); windows slide by ``stride``
steps; train / val / test split BY CLIP with a fixed seed (windows of one clip overlap).
"""

from __future__ import annotations

import hashlib
import re
import sys
from pathlib import Path
from typing import NamedTuple, Optional

import numpy as np

from socialpose_core.datasets import DataError, DatasetSpec
from socialpose_core.datasets.cache import Problems, cached_load, skip_bad_option, split_indices, with_warning
from socialpose_core.datasets.reader_checks import (PIXEL_LIMIT, number, protocol, read_text, split_where,
                                                    text_lines, within)
from socialpose_core.datasets.tracks import Tracks, tracks_to_scenes
from socialpose_core.scene import Dataset, Protocol, SceneError

VERSION = "4"  # 2: the virtual camera is placed from the clip's first frame only; 3: options and values checked;
# 4: camera=random (default) | first
FRAME_TIME_RANGE = (1e-4, 10.0)  # seconds: 10 kHz to 0.1 fps; outside it the resampling grid is absurd
BANDAI_MAP = {
    "pelvis": "Hips", "right_hip": "UpperLeg_R", "right_knee": "LowerLeg_R", "right_ankle": "Foot_R",
    "left_hip": "UpperLeg_L", "left_knee": "LowerLeg_L", "left_ankle": "Foot_L", "spine": "Spine",
    "thorax": "Chest", "neck": "Neck", "head": "Head", "left_shoulder": "UpperArm_L", "left_elbow": "LowerArm_L",
    "left_wrist": "Hand_L", "right_shoulder": "UpperArm_R", "right_elbow": "LowerArm_R", "right_wrist": "Hand_R",
}
# candidates by normalised name (lower case, no '_', '.', ' ', prefix before ':' dropped)
GENERIC = {
    "pelvis": ["hips", "pelvis", "hip", "root"],
    "right_hip": ["upperlegr", "rightupleg", "rightthigh", "rthigh", "rhip", "righthip", "rupleg"],
    "right_knee": ["lowerlegr", "rightleg", "rightshin", "rshin", "rknee", "rightknee", "rightlowerleg"],
    "right_ankle": ["footr", "rightfoot", "rfoot", "rankle", "rightankle"],
    "left_hip": ["upperlegl", "leftupleg", "leftthigh", "lthigh", "lhip", "lefthip", "lupleg"],
    "left_knee": ["lowerlegl", "leftleg", "leftshin", "lshin", "lknee", "leftknee", "leftlowerleg"],
    "left_ankle": ["footl", "leftfoot", "lfoot", "lankle", "leftankle"],
    "spine": ["spine", "spine1", "abdomen", "lowerback", "chest"],
    "thorax": ["chest", "spine2", "spine1", "thorax", "upperchest", "chest2"],
    "neck": ["neck", "neck1"],
    "head": ["head"],
    "left_shoulder": ["upperarml", "leftarm", "lshldr", "leftshoulder", "lshoulder", "leftupperarm"],
    "left_elbow": ["lowerarml", "leftforearm", "lforearm", "leftelbow", "lelbow", "leftlowerarm"],
    "left_wrist": ["handl", "lefthand", "lhand", "leftwrist", "lwrist"],
    "right_shoulder": ["upperarmr", "rightarm", "rshldr", "rightshoulder", "rshoulder", "rightupperarm"],
    "right_elbow": ["lowerarmr", "rightforearm", "rforearm", "rightelbow", "relbow", "rightlowerarm"],
    "right_wrist": ["handr", "righthand", "rhand", "rightwrist", "rwrist"],
}
Y_UP_TO_Z_UP = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=np.float64)  # (X, Y, Z) -> (X, -Z, Y)
CAMERA = {"width": 1920, "height": 1080, "focal": 1000.0, "cx": 960.0, "cy": 540.0, "height_m": 1.6, "margin_m": 30.0}
RANDOM_CAMERA = {"distance_m": (10.0, 20.0), "height_m": (1.2, 4.0), "aim_radius_m": 1.0, "aim_height_m": 1.0}
CAMERA_MODES = ("first", "random")

OPTIONS = {
    "obs": "observed steps (default 4)",
    "pred": "predicted steps (default 12)",
    "fps": "protocol fps (0 < fps <= 1000); the clips are resampled to it (default 5)",
    "stride": "steps between window starts (default 1)",
    "scale": "metres per BVH unit, > 0 (default 0.01: centimetres)",
    "root_joint": "joint whose horizontal motion is the trajectory (default: the pelvis joint, Hips)",
    "split": "train,val,test shares of the clips (default 0.7,0.15,0.15)",
    "seed": "seed of the split by clip (default 0)",
    "limit": "read only the first N >= 1 clips, sorted by name (default: all)",
    "skip_bad": "skip unreadable clips, reporting how many (default false)",
    "cache": "use the safetensors cache (default true)",
    "camera": "random (default: per clip, seeded by its file name and camera_seed, independent of its motion) "
              "or first (30 m before the clip's first position, looking along +y)",
    "camera_seed": "seed of the random cameras, an integer >= 0 (default 0; only with camera=random)",
}


class BVH:
    """A parsed BVH file: joint names, parents, offsets, channels, the motion [F, C] and the file
    line of each frame (for error messages)."""

    def __init__(self, names, parents, offsets, channels, motion, frame_time, frame_lines=None):
        self.names, self.parents, self.offsets = names, parents, np.asarray(offsets, np.float64)
        self.channels, self.motion, self.frame_time = channels, motion, frame_time
        self.frame_lines = list(frame_lines) if frame_lines is not None else list(range(1, len(motion) + 1))

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time


def parse_bvh(path: Path) -> BVH:
    lines = text_lines(read_text(path, "a BVH text file (HIERARCHY, then MOTION)"))
    names, parents, offsets, channels = [], [], [], []
    stack: list[int] = []
    i = 0
    pending_end = False
    while i < len(lines):
        line = lines[i].strip()
        w = f"{path}:{i + 1}"
        tok = line.split()
        i += 1
        if not tok or tok[0] == "HIERARCHY":
            continue
        if tok[0] in ("ROOT", "JOINT"):
            if len(tok) < 2:
                raise DataError(f"{w}: {tok[0]} without a name; expected '{tok[0]} NAME'")
            names.append(" ".join(tok[1:]))
            parents.append(stack[-1] if stack else -1)
            offsets.append([0.0, 0.0, 0.0])
            channels.append([])
            pending_end = False
        elif tok[0] == "End":
            pending_end = True
        elif tok[0] == "{":
            stack.append(-2 if pending_end else len(names) - 1)
        elif tok[0] == "}":
            if not stack:
                raise DataError(f"{w}: '}}' without an open joint")
            stack.pop()
            pending_end = False
        elif tok[0] in ("OFFSET", "CHANNELS") and not names:
            raise DataError(f"{w}: {tok[0]} before any ROOT or JOINT")
        elif tok[0] == "OFFSET":
            if pending_end:
                continue
            try:
                offsets[-1] = [float(v) for v in tok[1:4]]
                assert len(tok) >= 4 and np.isfinite(offsets[-1]).all()
            except (ValueError, AssertionError):
                raise DataError(f"{w}: OFFSET {' '.join(tok[1:])}; expected three finite numbers") from None
        elif tok[0] == "CHANNELS":
            try:
                n = int(tok[1])
            except (ValueError, IndexError):
                raise DataError(f"{w}: CHANNELS without a count; expected 'CHANNELS n name...'") from None
            ch = tok[2:]
            if len(ch) != n or any(c.lower() not in ("xposition", "yposition", "zposition", "xrotation", "yrotation",
                                                      "zrotation") for c in ch):
                raise DataError(f"{w}: CHANNELS {n} {' '.join(ch)}; expected {n} of X/Y/Z position/rotation")
            channels[-1] = [c.lower() for c in ch]
        elif tok[0] == "MOTION":
            break
        else:
            raise DataError(f"{w}: unexpected {tok[0]!r} in HIERARCHY; expected ROOT, JOINT, End Site, OFFSET, "
                            "CHANNELS, braces or MOTION")
    else:
        raise DataError(f"{path}: no MOTION section")
    if not names:
        raise DataError(f"{path}: no ROOT joint in HIERARCHY")
    nframes = frame_time = None
    while i < len(lines) and (nframes is None or frame_time is None):
        line = lines[i].strip()
        i += 1
        if line.lower().startswith("frames:"):
            try:
                nframes = int(line.split(":", 1)[1])
                assert nframes >= 0
            except (ValueError, AssertionError):
                raise DataError(f"{path}:{i}: {line!r}; expected 'Frames: n' (n >= 0)") from None
        elif line.lower().startswith("frame time:"):
            try:
                frame_time = float(line.split(":", 1)[1])
            except ValueError:
                raise DataError(f"{path}:{i}: {line!r}; expected 'Frame Time: seconds'") from None
            lo, hi = FRAME_TIME_RANGE
            if not lo <= frame_time <= hi:
                raise DataError(f"{path}:{i}: Frame Time {line.split(':', 1)[1].strip()}; expected seconds per frame "
                                f"between {lo:g} and {hi:g}")
        elif line:
            raise DataError(f"{path}:{i}: {line[:40]!r}; expected 'Frames:' and 'Frame Time:'")
    if nframes is None or frame_time is None:
        raise DataError(f"{path}: MOTION without 'Frames:' and 'Frame Time:'")
    nch = sum(len(c) for c in channels)
    body = [(k + i + 1, ln) for k, ln in enumerate(lines[i:]) if ln.strip()]
    if len(body) < nframes:
        raise DataError(f"{path}: {len(body)} motion lines; 'Frames: {nframes}' expected {nframes}")
    body = body[:nframes]
    try:
        motion = np.array(" ".join(ln for _, ln in body).split(), dtype=np.float64)
    except ValueError:
        for lineno, ln in body:
            try:
                np.array(ln.split(), dtype=np.float64)
            except ValueError:
                raise DataError(f"{path}:{lineno}: a motion value is not a number; expected {nch} numbers") from None
        raise
    if motion.size != nframes * nch:
        for lineno, ln in body:
            if len(ln.split()) != nch:
                raise DataError(f"{path}:{lineno}: {len(ln.split())} values; expected {nch} (one per channel)")
    motion = motion.reshape(nframes, nch)
    if not np.isfinite(motion).all():
        r = int(np.flatnonzero(~np.isfinite(motion).all(1))[0])
        raise DataError(f"{path}:{body[r][0]}: NaN or infinite value; expected {nch} finite numbers")
    return BVH(names, parents, offsets, channels, motion, frame_time, [n for n, _ in body])


def _rot(axis: str, deg: np.ndarray) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    if axis == "x":
        m = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == "y":
        m = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        m = [[c, -s, z], [s, c, z], [z, z, o]]
    return np.stack([np.stack(r, -1) for r in m], -2)


def forward_kinematics(bvh: BVH) -> np.ndarray:
    """World positions of every joint [F, J, 3] in the file's units and axes."""
    f = bvh.motion.shape[0]
    j = len(bvh.names)
    pos = np.zeros((f, j, 3))
    rot = np.zeros((f, j, 3, 3))
    col = 0
    for k in range(j):
        t = np.broadcast_to(bvh.offsets[k], (f, 3)).copy()
        r = np.broadcast_to(np.eye(3), (f, 3, 3)).copy()
        for ch in bvh.channels[k]:
            v = bvh.motion[:, col]
            col += 1
            if ch.endswith("position"):
                t[:, "xyz".index(ch[0])] = v
            else:
                r = r @ _rot(ch[0], v)
        p = bvh.parents[k]
        if p < 0:
            pos[:, k], rot[:, k] = t, r
        else:
            pos[:, k] = pos[:, p] + np.einsum("fij,fj->fi", rot[:, p], t)
            rot[:, k] = rot[:, p] @ r
    return pos


def _norm(name: str) -> str:
    name = name.split(":")[-1]
    return re.sub(r"[_.\s-]", "", name).lower()


def joint_map(names: list[str], path: Path) -> list[int]:
    """Index of the BVH joint for each h36m_17 joint (the Bandai map, else name matching)."""
    from socialpose_core.skeletons import get_skeleton

    h36m = get_skeleton("h36m_17").joints
    if all(v in names for v in BANDAI_MAP.values()):
        return [names.index(BANDAI_MAP[j]) for j in h36m]
    normed = [_norm(n) for n in names]
    out, used = [], set()
    for j in h36m:
        idx = next((normed.index(c) for c in GENERIC[j] if c in normed and normed.index(c) not in used), None)
        if idx is None:
            raise DataError(f"{path}: no joint for h36m_17 {j!r} (tried {GENERIC[j]}); the file has {names}")
        used.add(idx)
        out.append(idx)
    return out


class Camera(NamedTuple):
    """A pinhole camera's pose: ``position`` [3] in world metres (z up) and ``rotation`` [3, 3],
    world to camera, whose rows are the image's right, the image's down and the optical axis."""

    position: np.ndarray
    rotation: np.ndarray


def look_at(position, target) -> Camera:
    """The upright camera (no roll) at ``position`` whose optical axis passes through ``target``."""
    position, target = np.asarray(position, np.float64), np.asarray(target, np.float64)
    forward = target - position
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right)
    return Camera(position, np.stack([right, np.cross(forward, right), forward]))


def first_camera(world: np.ndarray) -> Camera:
    """``camera=first``: margin_m before the first position of joint 0 of ``world`` [F, J, 3],
    looking horizontally along +y."""
    x, y = world[0, 0, :2] if len(world) else np.zeros(2)
    h = CAMERA["height_m"]
    return look_at([x, y - CAMERA["margin_m"], h], [x, y, h])


def random_camera(name: str, seed: int) -> Camera:
    """``camera=random``: the clip ``name``'s camera under ``seed`` (RANDOM_CAMERA's ranges); a
    function of these two only, so neither the clip's motion nor the other clips move it."""
    digest = hashlib.sha256(f"bvh-camera|{seed}|{name}".encode()).digest()
    rng = np.random.default_rng(int.from_bytes(digest[:8], "little"))
    r = RANDOM_CAMERA
    radius, angle = r["aim_radius_m"] * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
    aim = radius * np.array([np.cos(angle), np.sin(angle)])
    azimuth, distance, height = rng.uniform(0, 2 * np.pi), rng.uniform(*r["distance_m"]), rng.uniform(*r["height_m"])
    position = np.append(aim + distance * np.array([np.cos(azimuth), np.sin(azimuth)]), height)
    return look_at(position, np.append(aim, r["aim_height_m"]))


def camera_option(options: dict) -> tuple[str, int]:
    """(mode, seed) of the ``camera`` and ``camera_seed`` options, each refused in one line."""
    mode = options.get("camera", "random")
    if mode not in CAMERA_MODES:
        raise DataError(f"--data-opt camera={mode}: expected {' or '.join(CAMERA_MODES)}")
    seed = number(options, "camera_seed", 0, int, minimum=0)
    if "camera_seed" in options and mode != "random":
        raise DataError(f"--data-opt camera_seed={options['camera_seed']}: only with camera=random "
                        f"(camera={mode} is not drawn)")
    return mode, seed


def clip_camera(path: Path, world: np.ndarray, options: dict) -> Camera:
    """The camera of the clip at ``path`` whose mapped joints are ``world`` [F, J, 3]."""
    mode, seed = camera_option(options)
    return first_camera(world) if mode == "first" else random_camera(Path(path).name, seed)


def project(world: np.ndarray, valid: np.ndarray, camera: Camera):
    """world [F, J, 3] metres, z up -> pixels [F, J, 2] through ``camera`` (see the module doc), mask."""
    c = CAMERA
    rel = (world - camera.position) @ camera.rotation.T
    depth = rel[..., 2]
    ok = valid & (depth > 0.5)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = c["focal"] * rel[..., 0] / depth + c["cx"]
        v = c["focal"] * rel[..., 1] / depth + c["cy"]
    px = np.stack([u, v], -1)
    return np.where(ok[..., None], px, np.nan).astype(np.float32), ok


def clip_tracks(path: Path, options: dict) -> Tracks:
    bvh = parse_bvh(path)
    scale = number(options, "scale", 0.01, float, above=0)
    with np.errstate(over="ignore", invalid="ignore"):
        world = forward_kinematics(bvh) * scale @ Y_UP_TO_Z_UP.T
    jmap = joint_map(bvh.names, path)
    root_name = options.get("root_joint")
    if root_name:
        if root_name not in bvh.names:
            raise DataError(f"--data-opt root_joint={root_name}: {path} has no such joint; it has {bvh.names}")
        root = bvh.names.index(root_name)
    else:
        root = jmap[0]
    joints = world[:, jmap]  # [F, 17, 3]
    f = joints.shape[0]
    traj = world[:, root, :2]
    valid = np.ones((1, f), bool)
    px, ok = project(joints, np.ones(joints.shape[:2], bool), clip_camera(path, joints, options))
    fits = within(world).all((1, 2)) & (within(px, PIXEL_LIMIT).all(-1) | ~ok).all(-1)
    if not fits.all():
        r = int(np.flatnonzero(~fits)[0])
        raise DataError(f"{path}:{bvh.frame_lines[r]}: joint positions beyond 1e5 m (or pixels beyond 4e5) at scale "
                        f"{scale:g} m per unit; expected motion values of a plausible size")
    return Tracks(frames=np.arange(f) * bvh.frame_time, positions=traj[None].astype(np.float32), valid=valid,
                  agent_ids=[path.stem], pose3d=joints[None].astype(np.float32), pose2d=px[None],
                  joint_valid2d=ok[None], skeleton3d="h36m_17", skeleton2d="h36m_17", fps=bvh.fps, name=path.stem)


def _shares(options):
    text = options.get("split", "0.7,0.15,0.15")
    try:
        s = [float(v) for v in text.split(",")]
        assert len(s) == 3 and all(np.isfinite(s)) and min(s) >= 0 and sum(s) > 0
    except (ValueError, AssertionError):
        raise DataError(f"--data-opt split={text}: expected three shares train,val,test such as 0.7,0.15,0.15") from None
    return [v / sum(s) for v in s]


def clip_files(root: Path, options: dict) -> list[Path]:
    files = [root] if root.is_file() else sorted(root.rglob("*.bvh"))
    if not files:
        raise DataError(f"{root}: no .bvh file")
    limit = number(options, "limit", None, int, minimum=1)
    return files if limit is None else files[:limit]


def load(path, options: dict) -> Dataset:
    options = dict(options or {})
    files = clip_files(Path(path), options)

    def loader() -> Dataset:
        problems = Problems(skip_bad_option(options))
        proto = protocol(options, SPEC.protocol)
        stride = number(options, "stride", 1, int, minimum=1)
        shares = _shares(options)
        seed = number(options, "seed", 0, int, minimum=0)
        per_clip = []
        number(options, "scale", 0.01, float, above=0)  # refused here, not as a bad clip
        camera, camera_seed = camera_option(options)
        behind = []  # clips with a joint less than 0.5 m in front of their camera (missing in 2D)
        for f in files:
            try:
                tracks = clip_tracks(f, options)
                scenes = tracks_to_scenes(tracks, proto, "bvh", stride=stride)
            except DataError as e:
                problems.bad(*split_where(str(e), f), "unreadable BVH clip")
                continue
            except SceneError as e:  # the data model's own check names no file: name it here
                problems.bad(str(f), str(e), "clip breaks the data model")
                continue
            if not tracks.joint_valid2d.all():
                behind.append(f.name)
            per_clip.append(scenes)
        if not any(per_clip):
            raise DataError(f"{path}: no clip long enough for {proto.describe()} "
                            f"({proto.seq_len / proto.fps:g} s)")
        # the dataset's median person height in pixels
        heights = [np.zeros(0)]
        for scenes in per_clip:
            for s in scenes[:: max(1, len(scenes) // 4)]:
                seen = s.joint_valid2d[0].any(-1)  # frames with a joint in front of the camera
                v = np.where(s.joint_valid2d[0], s.pose2d[0][..., 1], np.nan)[seen]
                heights.append(np.nanmax(v, -1) - np.nanmin(v, -1))
        heights = np.concatenate(heights)
        heights = heights[heights > 0]
        scale = float(np.median(heights)) if heights.size else 1.0  # 1: no joint was ever seen
        for scenes in per_clip:
            for s in scenes:
                object.__setattr__(s, "meta", _with_scale(s.meta, scale))
        iv, it, itr = split_indices(len(per_clip), (shares[1], shares[2]), seed)
        pick = lambda idx: [s for i in idx for s in per_clip[i]]  # noqa: E731
        warning = problems.report("bvh")
        if behind:
            hidden = f"{len(behind)} of {len(per_clip)} clips (first: {behind[0]}) have joints behind their camera, " \
                     "missing in 2D"
            if camera == "random":
                hidden += "; a random camera stands 10-20 m from the file's origin"
            print(f"socialpose: bvh: {hidden}", file=sys.stderr)
            warning = "; ".join(w for w in (warning, hidden) if w)
        seeded = f" camera_seed={camera_seed}" if camera == "random" else ""
        about = f"BVH clips from {path} ({len(per_clip)} clips, split by clip, camera={camera}{seeded})"
        return Dataset(name="bvh", protocol=proto, train=pick(itr), val=pick(iv), test=pick(it),
                       description=with_warning(about, warning))

    return cached_load("bvh", files, options, loader, version=VERSION)


def _with_scale(meta, scale):
    import attrs

    return attrs.evolve(meta, pose2d_scale=scale)


SPEC = DatasetSpec(
    name="bvh",
    load=load,
    protocol=Protocol(4, 12, 5.0),
    description="BVH motion capture (any skeleton, mapped to h36m_17), one walker per scene, 4 + 12 at 5 fps",
    needs_path=True,
    options=OPTIONS,
    pose=("3d", "2d"),
)
