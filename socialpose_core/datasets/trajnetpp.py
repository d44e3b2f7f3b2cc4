"""Trajnet++ ndjson, plain and pose-extended (how JTA is distributed with keypoints).

One JSON object per line: ``{"scene": {"id", "p", "s", "e", "fps", "tag"}}`` or
``{"track": {"f", "p", "x", "y"}}``. A scene covers frames ``s..e`` of its primary ``p``: the
primary's frames in that range are the scene's time grid (so any frame step works: 10 for most
sets, 1 for lcas), every other pedestrian with a row at one of those frames is a neighbour,
valid where it has a row. A test file that holds only the observed frames gives scenes whose
predicted steps are marked unknown (the grid is continued at the scene's frame step).

Pose extension: a track row may carry ``x0..x{J-1}, y0.., z0..`` (3D joints, metres) and
``xx0.., yy0..`` (2D joints, pixels), ``null`` for a missing joint, optional ``v0..`` visibility
(1 visible, 0 occluded). J is taken from the fields present; the skeleton from J (22 -> jta_22,
17 -> h36m_17 in 3D and coco_17 in 2D) unless a scene row names it (``skeleton3d`` /
``skeleton2d``, as ``write_ndjson`` does) or an option does. 3D joints are absolute in the
recording's frame unless the scene row says ``"pose_frame": "local"``; absolute joints are made
pelvis-relative here, and ``pose_up`` says which of their axes points up. Unknown fields are
ignored.

A path may be one file, a folder of files, or a Trajnet++ folder with ``train/``, ``val/``,
``test/`` (``test_private/``, the ground truth, is preferred over ``test/`` when both exist).
A missing val (and a missing test) split is taken from train's scenes with a fixed seed.
"""

from __future__ import annotations

import itertools
import json
import math
import re
import warnings
from collections import Counter
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from socialpose_core.datasets import DataError, DatasetSpec, option_bool, option_number
from socialpose_core.datasets.cache import (Problems, cached_load, read_lines, skip_bad_option, split_indices,
                                            with_warning)
from socialpose_core.datasets.tracks import categorise_trajectory, local_pose
from socialpose_core.scene import MAX_COORD, MAX_FPS, MAX_STEPS, Dataset, Protocol, Scene, SceneError, SceneMeta

OBS, PRED, FPS = 9, 12, 2.5
SKELETON_BY_J = {("3d", 22): "jta_22", ("2d", 22): "jta_22", ("3d", 17): "h36m_17", ("2d", 17): "coco_17"}
MAX_JOINTS = 1000  # a pose field x12345678 is a typo, not a skeleton
_POSE_KEY = re.compile(r"^(x|y|z|xx|yy|v)(0|[1-9][0-9]{0,5})$")
# rotations taking a file's 3D joint axes to x, y horizontal and z up
_UP = {
    "z": np.eye(3, dtype=np.float32),
    "y": np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=np.float32),  # (x, y, z) -> (x, -z, y)
    "-y": np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], dtype=np.float32),  # camera: (x, y, z) -> (x, z, -y)
}

OPTIONS = {
    "obs": "observed steps (default 9)",
    "pred": "predicted steps (default 12)",
    "fps": "frame rate of the protocol; scenes at another fps are resampled about their last observed step "
           "(default: the most common fps of the scene rows)",
    "val_fraction": "share of train scenes split off as val where there is no val/ (default 0.1)",
    "test_fraction": "share of train scenes split off as test where there is no test/ (default 0.1)",
    "seed": "seed of those splits (default 0)",
    "categorise": "compute the Trajnet++ type of scenes whose tag is 0 or absent (default true)",
    "skeleton3d": "skeleton of the 3D joints (default: from J and the scene rows)",
    "skeleton2d": "skeleton of the 2D joints (default: from J and the scene rows)",
    "pose_up": "axis of absolute 3D joints that points up: z, y or -y (camera space) (default z)",
    "drop_occluded": "mark joints with visibility 0 as missing (default false)",
    "pose2d_scale": "divide 2D keypoints by this; 'auto' = median person height in pixels (default auto)",
    "skip_bad": "skip malformed lines and scenes, reporting how many (default false)",
    "cache": "use the safetensors cache (default true)",
}


def _number(value, where, field, problems: Problems, allow_null=False, limit=None):
    """A JSON number as a finite float (``limit``: largest magnitude); None after reporting a bad one."""
    if value is None and allow_null:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        problems.bad(where, f"field {field!r} is {_show(value)}; expected a number", f"{field} not a number")
        return None
    try:
        number = float(value)
    except OverflowError:  # an integer with hundreds of digits
        number = math.inf
    if not math.isfinite(number):
        expected = f"a finite coordinate within ±{limit:g}" if limit is not None else "a finite number"
        problems.bad(where, f"field {field!r} is {_show(value)}; expected {expected}"
                     + (" (null marks a missing joint)" if allow_null else ""), "NaN or infinite value")
        return None
    if limit is not None and abs(number) > limit:
        problems.bad(where, f"field {field!r} is {_show(value)}; expected a coordinate within ±{limit:g}",
                     "coordinate out of range")
        return None
    return number


def _show(value) -> str:
    """A field's value as JSON, shortened."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


SCENE_KEYS = ("id", "p", "s", "e")
TAG_HELP = "expected a type 0..4 or [type, [sub-types 1..4]]"


def _scene_row(row, where: str, problems: Problems) -> Optional[dict]:
    """A scene row's fields checked and normalised (fps None when absent); None after reporting."""
    if not isinstance(row, dict):
        problems.bad(where, f"scene row is {_show(row)}; expected an object with id, p, s, e", "scene row not an object")
        return None
    missing = [k for k in SCENE_KEYS if k not in row]
    if missing:
        problems.bad(where, f"scene row lacks {missing}; expected id, p, s, e (fps, tag optional)",
                     "scene row missing a field")
        return None
    for key in ("id", "p"):
        if isinstance(row[key], bool) or not isinstance(row[key], (int, str)):
            problems.bad(where, f"field {key!r} is {_show(row[key])}; expected an integer or a string",
                         f"scene {key} not an id")
            return None
    s, e = (_number(row[k], where, k, problems) for k in ("s", "e"))
    if s is None or e is None:
        return None
    if s > e:
        problems.bad(where, f"fields 's', 'e' are {row['s']}, {row['e']}; expected s <= e", "scene s > e")
        return None
    out = {"id": row["id"], "p": row["p"], "s": s, "e": e, "fps": None, "pose2d_scale": None}
    if row.get("fps") is not None:
        fps = row["fps"]
        ok = not isinstance(fps, bool) and isinstance(fps, (int, float)) and 0 < fps <= MAX_FPS
        if not ok:
            problems.bad(where, f"field 'fps' is {_show(fps)}; expected a number > 0 and <= {MAX_FPS:g}",
                         "scene fps not a frame rate")
            return None
        out["fps"] = float(fps)
    tag = _tag(row.get("tag"))
    if tag is None:
        problems.bad(where, f"field 'tag' is {_show(row.get('tag'))}; {TAG_HELP}", "scene tag malformed")
        return None
    out["tag"] = tag
    if row.get("pose2d_scale") is not None:
        scale = _number(row["pose2d_scale"], where, "pose2d_scale", problems, limit=MAX_COORD)
        if scale is None:
            return None
        if not scale > 0:
            problems.bad(where, f"field 'pose2d_scale' is {_show(row['pose2d_scale'])}; expected a number > 0",
                         "pose2d_scale not > 0")
            return None
        out["pose2d_scale"] = scale
    for key in ("skeleton3d", "skeleton2d"):
        if row.get(key) is not None and not isinstance(row[key], str):
            problems.bad(where, f"field {key!r} is {_show(row[key])}; expected a skeleton name", f"{key} not a name")
            return None
        out[key] = row.get(key)
    frame = row.get("pose_frame", "absolute")
    if frame not in ("absolute", "local"):
        problems.bad(where, f"field 'pose_frame' is {_show(frame)}; expected \"absolute\" or \"local\"",
                     "pose_frame unknown")
        return None
    out["local"] = frame == "local"
    return out


def _is_int(value, low, high) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and low <= value <= high


def _tag(tag) -> Optional[tuple[int, tuple[int, ...]]]:
    """A scene tag as (type, sub-types): ``3``, ``[3]`` or ``[3, [1, 2]]``; absent is (0, ()); None if malformed."""
    if tag is None:
        return 0, ()
    if _is_int(tag, 0, 4):
        return tag, ()
    if not isinstance(tag, list) or not 1 <= len(tag) <= 2 or not _is_int(tag[0], 0, 4):
        return None
    subs = tag[1] if len(tag) == 2 else []
    if not isinstance(subs, list) or not all(_is_int(v, 1, 4) for v in subs):
        return None
    return tag[0], tuple(subs)


class _File:
    """One parsed ndjson file: its scene rows (checked) and a table of track rows."""

    def __init__(self, path: Path, problems: Problems):
        self.path = path
        self.scenes: list[tuple[int, dict, dict]] = []  # (line number, scene row as written, checked fields)
        frames, peds, xs, ys = [], [], [], []
        pose = {"3d": [], "2d": []}
        vis = []
        self.joints: dict[str, Optional[int]] = {"3d": None, "2d": None}
        self.visible_joints: Optional[int] = None
        self.rows_with_pose = {"3d": [], "2d": []}
        lines = read_lines(path, "Trajnet++ ndjson")
        skipped_before = problems.count
        if not any(line.strip() for line in lines):
            problems.bad(str(path), "the file is empty; expected Trajnet++ ndjson ({\"scene\": ...} and {\"track\": ...} "
                         "lines)", "empty file")
        row_line: dict[tuple[str, float], int] = {}  # (pedestrian, frame) -> line of its first row
        scene_line: dict[str, int] = {}
        for lineno, line in enumerate(lines, 1):
            if not line.strip():
                continue
            where = f"{path}:{lineno}"
            try:
                obj = json.loads(line)
            except (ValueError, RecursionError) as e:
                problems.bad(where, f"not valid JSON ({str(e)[:80]}); expected {{\"scene\": ...}} or {{\"track\": ...}}",
                             "malformed JSON line")
                continue
            if not isinstance(obj, dict) or not (("scene" in obj) ^ ("track" in obj)):
                problems.bad(where, "expected an object with one key, 'scene' or 'track'", "not a scene or track row")
                continue
            if "scene" in obj:
                checked = _scene_row(obj["scene"], where, problems)
                if checked is None:
                    continue
                sid = _key(checked["id"])
                if sid in scene_line:
                    problems.bad(where, f"scene id {_show(checked['id'])} repeats the scene of line {scene_line[sid]}; "
                                 "expected one row per scene", "repeated scene id")
                    continue
                scene_line[sid] = lineno
                self.scenes.append((lineno, obj["scene"], checked))
                continue
            row = obj["track"]
            if not isinstance(row, dict):
                problems.bad(where, f"track row is {_show(row)}; expected an object with f, p, x, y", "track row not an object")
                continue
            missing = [k for k in ("f", "p", "x", "y") if k not in row]
            if missing:
                problems.bad(where, f"track row lacks {missing}; expected f, p, x, y", "track row missing a field")
                continue
            if isinstance(row["p"], bool) or not isinstance(row["p"], (int, str)):
                problems.bad(where, f"field 'p' is {_show(row['p'])}; expected an integer or a string",
                             "track p not an id")
                continue
            f = _number(row["f"], where, "f", problems)
            x = _number(row["x"], where, "x", problems, limit=MAX_COORD) if f is not None else None
            y = _number(row["y"], where, "y", problems, limit=MAX_COORD) if x is not None else None
            if y is None:
                continue
            ped_frame = (_key(row["p"]), f)
            if ped_frame in row_line:
                problems.bad(where, f"pedestrian {_show(row['p'])} has a second row at frame {row['f']} (the first is "
                             f"line {row_line[ped_frame]}); expected one row per pedestrian and frame",
                             "duplicated pedestrian and frame")
                continue
            joints = self._pose(row, where, problems) if len(row) > 4 else {}
            if joints is None:
                continue
            row_line[ped_frame] = lineno
            idx = len(frames)
            frames.append(f)
            peds.append(row["p"])
            xs.append(x)
            ys.append(y)
            for kind in ("3d", "2d"):
                if kind in joints:
                    pose[kind].append(joints[kind])
                    self.rows_with_pose[kind].append(idx)
            if "v" in joints:
                vis.append((idx, joints["v"]))
        if not self.scenes and problems.count == skipped_before and any(line.strip() for line in lines):
            problems.bad(str(path), "no scene row; expected {\"scene\": {\"id\", \"p\", \"s\", \"e\"}} lines besides "
                         "the track rows", "file without a scene row")
        self.frames = np.asarray(frames, dtype=np.float64)
        self.peds = peds
        self.xy = np.stack([np.asarray(xs, np.float32), np.asarray(ys, np.float32)], -1) if xs else np.zeros((0, 2), np.float32)
        r = len(frames)
        self.pose: dict[str, Optional[np.ndarray]] = {}
        for kind, dim in (("3d", 3), ("2d", 2)):
            j = self.joints[kind]
            if j is None:
                self.pose[kind] = None
                continue
            arr = np.full((r, j, dim), np.nan, dtype=np.float32)
            if pose[kind]:
                arr[self.rows_with_pose[kind]] = np.asarray(pose[kind], dtype=np.float32)
            self.pose[kind] = arr
        self.visible = None
        if vis:
            j = len(vis[0][1])
            self.visible = np.ones((r, j), dtype=bool)
            for idx, v in vis:
                if len(v) == j:
                    self.visible[idx] = v
        # index: frame -> row indices, (ped, frame) -> row; each row's pedestrian as a number (first seen first)
        self.by_frame: dict[float, list[int]] = {}
        self.by_ped: dict = {}
        self.ped_number: dict[str, int] = {}
        row_ped = []
        for i, (f, p) in enumerate(zip(frames, peds)):
            key = _key(p)
            self.by_frame.setdefault(f, []).append(i)
            self.by_ped.setdefault(key, {})[f] = i
            row_ped.append(self.ped_number.setdefault(key, len(self.ped_number)))
        self.row_ped = np.asarray(row_ped, dtype=np.int64)

    def _pose(self, row: dict, where: str, problems: Problems):
        fields: dict[str, dict[int, object]] = {}
        for k, v in row.items():
            m = _POSE_KEY.match(k)
            if m:
                fields.setdefault(m.group(1), {})[int(m.group(2))] = v
        out = {}
        for kind, names in (("3d", ("x", "y", "z")), ("2d", ("xx", "yy"))):
            present = [n for n in names if n in fields]
            if not present:
                continue
            j = 1 + max(i for n in present for i in fields[n])
            if j > MAX_JOINTS:
                problems.bad(where, f"{kind} joints: a field names joint {j - 1}; expected at most {MAX_JOINTS} joints",
                             f"{kind} joint index too large")
                return None
            missing = [f"{n}{i}" for n in names for i in range(j) if i not in fields.get(n, {})]
            if missing:
                desc = ", ".join(f"{n}0..{n}{j - 1}" for n in names)
                shown = ", ".join(repr(m) for m in missing[:3]) + (", ..." if len(missing) > 3 else "")
                problems.bad(where, f"{kind} joints: lacks {shown}; expected {desc}", f"{kind} joint fields incomplete")
                return None
            if self.joints[kind] is None:
                self.joints[kind] = j
            elif self.joints[kind] != j:
                problems.bad(where, f"wrong joint count: {j} {kind} joints; earlier rows of this file have "
                             f"{self.joints[kind]}", "wrong joint count")
                return None
            arr = []
            for i in range(j):
                coords = []
                for n in names:
                    c = _number(fields[n][i], where, f"{n}{i}", problems, allow_null=True, limit=MAX_COORD)
                    if c is None:
                        return None
                    coords.append(c)
                if any(math.isnan(c) for c in coords):
                    coords = [math.nan] * len(coords)
                arr.append(coords)
            out[kind] = arr
        if "v" in fields:
            v = fields["v"]
            j = len(v)
            if sorted(v) != list(range(j)) or (out and j not in {self.joints[k] for k in out}):
                problems.bad(where, f"visibility: expected v0..v{max(j, 1) - 1}, one per joint; got {j} 'v' fields",
                             "visibility fields incomplete")
                return None
            if self.visible_joints is None:
                self.visible_joints = j
            elif self.visible_joints != j:
                problems.bad(where, f"wrong joint count: {j} visibility fields; earlier rows of this file have "
                             f"{self.visible_joints}", "wrong joint count")
                return None
            bad = [f"v{i}" for i in range(j) if v[i] not in (0, 1, None)]
            if bad:
                problems.bad(where, f"field {bad[0]!r} is {_show(v[int(bad[0][1:])])}; expected 1 (visible), 0 "
                             "(occluded) or null", "visibility not 0 or 1")
                return None
            out["v"] = [v[i] != 0 for i in range(j)]
        return out


def _key(p):
    return str(p)


def _resample_about(arr: np.ndarray, ok: np.ndarray, src_fps: float, fps: float, obs: int):
    """Resample [N, T, ...] from src_fps to fps keeping the last observed step (index obs-1) fixed."""
    t = arr.shape[1]
    s = (obs - 1) + (np.arange(t) - (obs - 1)) * (src_fps / fps)
    r = np.round(s)
    exact = np.abs(s - r) < 1e-6
    i0 = np.where(exact, r, np.floor(s)).astype(np.int64)
    w = np.where(exact, 0.0, s - np.floor(s))
    inside = (i0 >= 0) & (i0 <= t - 1) & (exact | (i0 + 1 <= t - 1))
    i0c = np.clip(i0, 0, t - 1)
    i1c = np.clip(i0 + 1, 0, t - 1)
    wb = w.reshape((1, -1) + (1,) * (arr.ndim - 2))
    a0, a1 = arr[:, i0c], arr[:, i1c]
    out = np.where(wb == 0, a0, (1 - wb) * np.nan_to_num(a0) + wb * np.nan_to_num(a1))
    wo = w.reshape((1, -1) + (1,) * (ok.ndim - 2))
    ins = inside.reshape((1, -1) + (1,) * (ok.ndim - 2))
    okk = np.where(wo == 0, ok[:, i0c], ok[:, i0c] & ok[:, i1c]) & ins
    return out.astype(np.float32), okk


class _Reader:
    def __init__(self, options: dict, dataset_name: str = "trajnetpp"):
        self.options = options
        self.name = dataset_name
        self.obs = option_number(options, "obs", OBS, low=1, high=MAX_STEPS)
        self.pred = option_number(options, "pred", PRED, low=1, high=MAX_STEPS)
        self.fps = option_number(options, "fps", None, float, low=0, low_open=True, high=MAX_FPS)
        self.seed = option_number(options, "seed", 0, low=0)
        self.fractions = {split: option_number(options, f"{split}_fraction", 0.1, float, low=0, high=1, high_open=True)
                          for split in ("val", "test")}
        self.categorise = option_bool(options, "categorise", True)
        self.drop_occluded = option_bool(options, "drop_occluded", False)
        up = options.get("pose_up", "z")
        if up not in _UP:
            raise DataError(f"--data-opt pose_up={up}: expected z, y or -y")
        self.up = _UP[up]
        scale = options.get("pose2d_scale", "auto")
        if scale == "auto":
            self.scale = None
        else:
            try:
                self.scale = option_number(options, "pose2d_scale", 1.0, float, low=0, low_open=True, high=MAX_COORD)
            except DataError:
                raise DataError(f"--data-opt pose2d_scale={scale}: expected a number > 0 or auto") from None
        for key in ("skeleton3d", "skeleton2d"):
            if key in options:
                from socialpose_core.skeletons import get_skeleton

                try:
                    get_skeleton(options[key])
                except KeyError as e:
                    raise DataError(f"--data-opt {key}={options[key]}: {e.args[0]}") from None
        self.problems = Problems(skip_bad_option(options))

    def read(self, path: Path) -> list[tuple[dict, dict]]:
        """Raw scenes of one file: (arrays, info) pairs, before protocol fixing."""
        f = _File(path, self.problems)
        out = []
        L = self.obs + self.pred
        skel = {}
        for kind in ("3d", "2d"):
            j = f.joints[kind]
            if j is None:
                continue
            name = self.options.get(f"skeleton{kind}")
            skel[kind] = name or SKELETON_BY_J.get((kind, j))
        for lineno, raw, row in f.scenes:
            where = f"{path}:{lineno}"
            prim = f.by_ped.get(_key(row["p"]), {})
            s, e = row["s"], row["e"]
            grid = sorted(fr for fr in prim if s <= fr <= e)
            if len(grid) < self.obs:
                self.problems.bad(where, f"scene {row['id']}: its primary {row['p']!r} has {len(grid)} track rows in "
                                  f"frames {raw['s']}..{raw['e']}; expected at least the {self.obs} observed",
                                  "scene with too few primary rows")
                continue
            if len(grid) > L:
                self.problems.bad(where, f"scene {row['id']}: {len(grid)} frames of its primary in {raw['s']}..{raw['e']}; "
                                  f"expected {L} ({self.obs} + {self.pred}; set obs/pred)", "scene longer than the protocol")
                continue
            step = (grid[1] - grid[0]) if len(grid) > 1 else max((e - s) / max(L - 1, 1), 1.0)
            if len(grid) < L:
                grid = grid + [grid[-1] + step * (k + 1) for k in range(L - len(grid))]
            rows_idx = self._scene_rows(f, grid, f.ped_number[_key(row["p"])])
            n = len(rows_idx)
            traj = np.zeros((n, L, 2), np.float32)
            valid = np.zeros((n, L), bool)
            has = rows_idx >= 0
            traj[has] = f.xy[rows_idx[has]]
            valid[has] = True
            arrays = {"traj": traj, "valid": valid}
            local = row["local"]
            for kind, dim in (("3d", 3), ("2d", 2)):
                if f.pose[kind] is None:
                    continue
                sk = row[f"skeleton{kind}"] if not self.options.get(f"skeleton{kind}") else None
                sk = sk or skel[kind]
                if sk is None:
                    raise DataError(f"{path}: {f.joints[kind]} {kind} joints match no registered skeleton; "
                                    f"name one with --data-opt skeleton{kind}=NAME")
                from socialpose_core.skeletons import get_skeleton

                try:
                    jn = get_skeleton(sk).num_joints
                except KeyError as err:
                    raise DataError(f"{where}: field 'skeleton{kind}': {err.args[0]}") from None
                if jn != f.joints[kind]:
                    self.problems.bad(where, f"wrong joint count: the file has {f.joints[kind]} {kind} joints, skeleton "
                                      f"{sk!r} has {jn}", "wrong joint count")
                    arrays = None
                    break
                p = np.full((n, L, f.joints[kind], dim), np.nan, np.float32)
                p[has] = f.pose[kind][rows_idx[has]]
                if f.visible is not None and self.drop_occluded and f.visible.shape[1] == f.joints[kind]:
                    vis = np.ones((n, L, f.joints[kind]), bool)
                    vis[has] = f.visible[rows_idx[has]]
                    p[~vis] = np.nan
                if kind == "3d" and not local:
                    p = p @ self.up.T
                if not local:
                    p = local_pose(p, None, sk)
                arrays[f"pose{kind}"] = p
                arrays[f"skeleton{kind}"] = sk
            if arrays is None:
                continue
            info = {"id": row["id"], "fps": row["fps"] or FPS, "tag": row["tag"], "where": where,
                    "pose2d_scale": row["pose2d_scale"], "stem": path.stem}
            out.append((arrays, info))
        return out

    @staticmethod
    def _scene_rows(f: _File, grid: list, primary: int) -> np.ndarray:
        """[agents, steps]: the track row of each agent at each grid frame (-1: none). The agents: the
        primary (its pedestrian number), then every pedestrian with a row at a grid frame, in the
        order their first row appears (frame by frame, in file order)."""
        per_frame = [f.by_frame.get(fr, ()) for fr in grid]
        counts = [len(r) for r in per_frame]
        rows = np.fromiter(itertools.chain.from_iterable(per_frame), np.int64, sum(counts))
        steps = np.repeat(np.arange(len(grid)), counts)
        peds = f.row_ped[rows]
        numbers, first = np.unique(peds, return_index=True)
        others = numbers[np.argsort(first)]
        order = np.concatenate([[primary], others[others != primary]])
        agent = np.empty(int(order.max()) + 1, np.int64)
        agent[order] = np.arange(len(order))
        out = np.full((len(order), len(grid)), -1, np.int64)
        out[agent[peds], steps] = rows  # one row per pedestrian and frame (_File refuses a second)
        return out

    def build(self, raw: list[tuple[dict, dict]], fps: float) -> list[Scene]:
        protocol = Protocol(self.obs, self.pred, fps)
        scale = self.scale
        if scale is None:
            heights = []
            for arrays, info in raw:
                if info["pose2d_scale"]:
                    heights = None
                    scale = float(info["pose2d_scale"])
                    break
                p = arrays.get("pose2d")
                if p is not None:
                    y = p[..., 1]
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", RuntimeWarning)
                        h = np.nanmax(y, -1) - np.nanmin(y, -1)
                    heights.append(h[np.isfinite(h)][:1000])
            if heights:
                allh = np.concatenate(heights)
                scale = float(np.median(allh)) if len(allh) and np.median(allh) > 0 else 1.0
            scale = scale or 1.0
        scenes = []
        for arrays, info in raw:
            traj, valid = arrays["traj"], arrays["valid"]
            poses = {k: arrays[f"pose{k}"] for k in ("3d", "2d") if f"pose{k}" in arrays}
            if abs(info["fps"] - fps) > 1e-9:
                traj, valid2 = _resample_about(traj, valid, info["fps"], fps, self.obs)
                for k in poses:
                    jv = np.isfinite(poses[k]).all(-1) & valid[..., None]
                    poses[k], jv2 = _resample_about(np.where(jv[..., None], poses[k], np.nan), jv,
                                                    info["fps"], fps, self.obs)
                    poses[k] = np.where(jv2[..., None], poses[k], np.nan)
                valid = valid2
            ttype, subs = info["tag"]
            if ttype == 0 and self.categorise and valid[0].all():
                ttype, subs = categorise_trajectory(traj, valid, self.obs)
            meta = SceneMeta(dataset=self.name, scene_id=f"{info['stem']}/{info['id']}", protocol=protocol,
                             skeleton3d=arrays.get("skeleton3d") if "3d" in poses else None,
                             skeleton2d=arrays.get("skeleton2d") if "2d" in poses else None,
                             pose2d_scale=scale if "2d" in poses else 1.0, traj_type=ttype, traj_subtypes=subs)
            if not valid[0, self.obs - 1]:
                self.problems.bad(info["where"], f"scene {info['id']}: the primary is not seen at the last observed step",
                                  "primary unseen at the last observed step")
                continue
            kw = {}
            for k, p in poses.items():
                kw[f"pose{k}"] = p
                kw[f"joint_valid{k}"] = np.isfinite(p).all(-1)
            try:
                scenes.append(Scene(traj=traj, valid=valid, meta=meta, **kw))
            except SceneError as err:
                self.problems.bad(info["where"], str(err), "scene breaks the data model")
        return scenes


def _files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix in (".ndjson", ".json", ".jsonl"))


def layout(path: Path) -> dict[str, list[Path]]:
    """Files of each split found at ``path`` (a file, a folder of files, or a train/val/test folder)."""
    if path.is_file():
        parent = path.parent.name
        split = {"val": "val", "test": "test", "test_private": "test"}.get(parent, "train")
        return {split: [path]}
    sub = {d: path / d for d in ("train", "val", "test", "test_private") if (path / d).is_dir()}
    if not sub:
        files = _files(path)
        if not files and (path / "trajdata").is_dir():
            return layout(path / "trajdata")
        if not files:
            raise DataError(f"{path}: no .ndjson files and no train/, val/ or test/ folder")
        return {"train": files}
    out = {}
    for split in ("train", "val"):
        if split in sub:
            out[split] = _files(sub[split])
    test = sub.get("test_private") or sub.get("test")
    if test is not None:
        out["test"] = _files(test)
    return out


def load(path, options: dict) -> Dataset:
    options = dict(options or {})
    root = Path(path)
    files = layout(root)
    _Reader(options)  # the options are checked before the cache is consulted

    def loader() -> Dataset:
        reader = _Reader(options)
        raw = {split: [r for p in fs for r in reader.read(p)] for split, fs in files.items()}
        fps = reader.fps
        if fps is None:
            counts = Counter(info["fps"] for rs in raw.values() for _, info in rs)
            fps = counts.most_common(1)[0][0] if counts else FPS
        scenes = {split: reader.build(rs, fps) for split, rs in raw.items()}
        train = scenes.get("train", [])
        drawn = [split for split in ("val", "test") if scenes.get(split) is None]
        if len(drawn) == 2 and sum(reader.fractions.values()) >= 1:
            raise DataError(f"--data-opt val_fraction={reader.fractions['val']:g}, test_fraction="
                            f"{reader.fractions['test']:g}: expected shares of train that sum to less than 1")
        fracs = tuple(reader.fractions[split] if split in drawn else 0.0 for split in ("val", "test"))
        iv, it, itr = split_indices(len(train), fracs, reader.seed)
        val = scenes.get("val") if "val" not in drawn else [train[i] for i in iv]
        test = scenes.get("test") if "test" not in drawn else [train[i] for i in it]
        train = [train[i] for i in itr]
        warning = reader.problems.report("trajnetpp")
        resampled = sorted({(info["stem"], info["fps"]) for rs in raw.values() for _, info in rs
                            if abs(info["fps"] - fps) > 1e-9})
        note = ""
        if resampled:
            files_fps = ", ".join(f"{stem} ({src:g} fps)" for stem, src in resampled)
            note = (f"; resampled to {fps:g} fps: {files_fps} (Trajnet++ scores a file at its own rate: "
                    "load it alone with fps= set to it)")
        if not (train or val or test):
            why = f" ({warning})" if warning else ""
            raise DataError(f"{root}: no scene in {len(all_files(files))} file(s){why}; expected scene rows whose primary "
                            f"has the {reader.obs} + {reader.pred} steps of the protocol")
        return Dataset(name="trajnetpp", protocol=Protocol(reader.obs, reader.pred, fps), train=train, val=val,
                       test=test, description=with_warning(f"Trajnet++ ndjson from {root}{note}", warning))

    return cached_load("trajnetpp", files, options, loader)


def all_files(files: dict[str, list[Path]]) -> list[Path]:
    return [p for fs in files.values() for p in fs]


# ---------------------------------------------------------------------------------------------
# writing


def _r(v: float, nd: int = 5):
    return round(float(v), nd)


def write_ndjson(scenes: Sequence[Scene], path) -> Path:
    """Write scenes as pose-extended Trajnet++ ndjson that ``load`` reads back.

    Each scene gets its own frame range (scene i starts at frame i * (T + 1), frame step 1) and
    its own pedestrian ids, so scenes never share rows. Scene rows carry ``fps``, ``tag``,
    ``pose_frame: "local"`` (joints are the scenes' pelvis-relative ones), ``skeleton3d`` /
    ``skeleton2d`` and ``pose2d_scale``; a joint or step that is unknown is ``null`` or absent.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = []
    ped = 0
    for i, scene in enumerate(scenes):
        n, t, _ = scene.traj.shape
        base = i * (t + 1)
        m = scene.meta
        row = {"id": i, "p": ped, "s": base, "e": base + t - 1, "fps": m.protocol.fps,
               "tag": [int(m.traj_type), [int(s) for s in m.traj_subtypes]], "pose_frame": "local",
               "source_id": m.scene_id}
        if scene.pose3d is not None:
            row["skeleton3d"] = m.skeleton3d
        if scene.pose2d is not None:
            row["skeleton2d"] = m.skeleton2d
            row["pose2d_scale"] = m.pose2d_scale
        lines.append(json.dumps({"scene": row}))
        for a in range(n):
            for k in range(t):
                if not scene.valid[a, k]:
                    continue
                tr = {"f": base + k, "p": ped + a, "x": _r(scene.traj[a, k, 0]), "y": _r(scene.traj[a, k, 1])}
                for kind, names in (("3d", ("x", "y", "z")), ("2d", ("xx", "yy"))):
                    pose = getattr(scene, f"pose{kind}")
                    if pose is None:
                        continue
                    jv = getattr(scene, f"joint_valid{kind}")[a, k]
                    for c, nm in enumerate(names):
                        for j in range(pose.shape[2]):
                            tr[f"{nm}{j}"] = _r(pose[a, k, j, c]) if jv[j] else None
                lines.append(json.dumps({"track": tr}))
        ped += n
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    return path


def write_predictions(scenes: Sequence[Scene], predictions, path, reference=None, split=None) -> Path:
    """Write predictions in the Trajnet++ prediction format (``trajnetpp_writer``).

    ``predictions``: per scene an array ``[K, T_pred, 2]`` (the primary's K modes, most likely
    first; the observed neighbours are then written as NaN) or ``[N, K, T_pred, 2]`` (all
    agents), in the scene's frame. Each scene gives its scene row and, per mode ``k``, track rows
    of the primary and of the neighbours seen while observed at the predicted frames, with
    ``prediction_number: k`` and ``scene_id``, at full precision. Scene ids, frames and
    pedestrian ids come from ``reference`` (the Trajnet++ file or folder the scenes were read
    from, parsed once per file version; ``split`` picks its files); a resampled scene gets the
    frames of its resampled steps. Without a reference the scenes are numbered in order, frames
    count from 0 at the scene's first step and agents are numbered 0..N-1. For files the
    official evaluator scores, see ``trajnetpp_writer.write_evaluator_files``.
    """
    from socialpose_core.datasets.trajnetpp_writer import write_scene_predictions

    return write_scene_predictions(scenes, predictions, path, reference, split)


SPEC = DatasetSpec(
    name="trajnetpp",
    load=load,
    protocol=Protocol(OBS, PRED, FPS),
    description="Trajnet++ ndjson scenes, plain or pose-extended (x0.., y0.., z0.. 3D and xx0.., yy0.. 2D joints)",
    needs_path=True,
    options=OPTIONS,
    pose=("3d", "2d"),
)
