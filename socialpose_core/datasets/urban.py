"""Pedestrians and Cyclists in Road Traffic (Kress et al. 2022, the "Urban" / Aschaffenburg Pose
Dataset), and its ASWAEE metric.

Files read: a folder of JSON files, one per track (the dataset on Zenodo, doi
10.5281/zenodo.5724486; keys as its loader ``APD/APD.py`` in
CooperativeAutomatedTrafficSystemsLab/Aschaffenburg-Pose-Dataset reads them):

- ``vru_type``: ``"ped"`` or ``"bike"`` (pedestrian / cyclist -> ``agent_class``);
- ``set``: ``"train"``, ``"validation"`` (or ``"valid"`` / ``"val"``) or ``"test"``;
- ``timestamps``: one integer per frame; the unit is inferred (``time_unit=auto``: the median
  step read as s, ms, us or ns must fall between 5 ms and 1 s; the data are at 25 Hz);
- ``head_smoothed``: [T, 3] head position, metres — the trajectory is its x, y (the dataset's
  ground plane; its own example plots x, y in a bird's eye view);
- ``pose3d``: a dict of 14 joints, each [T, 3] metres: ``head, thorax, lshoulder, rshoulder,
  lelbow, relbow, lwrist, rwrist, lhip, rhip, lknee, rknee, lfoot, rfoot`` (registered as the
  ``urban_14`` skeleton; pelvis = the hips' midpoint). ``pose2d`` and ``motion_primitives`` are
  not read. A joint whose value is ``null`` (or ``[null, null, null]``) is missing.

Frames are put on the 25 Hz grid from the timestamps (a gap leaves missing columns), resampled
to 5 fps, and cut into windows of 4 + 12 steps (paper §IV-A); one agent per scene.

``aswaee`` computes Kress et al.'s ASWAEE (below).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from socialpose_core.datasets import DataError, DatasetSpec, option_bool
from socialpose_core.datasets.cache import Problems, cached_load, skip_bad_option
from socialpose_core.datasets.reader_checks import json_number, json_numbers, load_json, number, split_where, within
from socialpose_core.datasets.tracks import Tracks, splits_dataset, tracks_to_scenes
from socialpose_core.scene import CYCLIST, PEDESTRIAN, Dataset, Protocol
from socialpose_core.skeletons import Skeleton, _limb_subsets, register_skeleton

NAME = "urban"
VERSION = "2"  # 2: coordinates beyond float32, non-number values and absurd time steps refused
PROTOCOL = Protocol(obs_len=4, pred_len=12, fps=5.0, units="m")
SOURCE_JOINTS = ("head", "thorax", "lshoulder", "rshoulder", "lelbow", "relbow", "lwrist", "rwrist",
                 "lhip", "rhip", "lknee", "rknee", "lfoot", "rfoot")
VRU_CLASS = {"ped": PEDESTRIAN, "bike": CYCLIST}
SET_SPLIT = {"train": "train", "validation": "val", "valid": "val", "val": "val", "test": "test"}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
STEP_RANGE = (0.005, 1.0)  # seconds between samples: 1 to 200 Hz

URBAN_14 = register_skeleton(
    Skeleton(
        name="urban_14",
        description="the 14 joints of the Pedestrians and Cyclists in Road Traffic dataset (Kress et al. 2022)",
        joints=("head", "thorax", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist",
                "right_wrist", "left_hip", "right_hip", "left_knee", "right_knee", "left_foot", "right_foot"),
        edges=(("head", "thorax"), ("thorax", "left_shoulder"), ("thorax", "right_shoulder"),
               ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"), ("right_shoulder", "right_elbow"),
               ("right_elbow", "right_wrist"), ("thorax", "left_hip"), ("thorax", "right_hip"),
               ("left_hip", "right_hip"), ("left_hip", "left_knee"), ("left_knee", "left_foot"),
               ("right_hip", "right_knee"), ("right_knee", "right_foot")),
        pelvis=("left_hip", "right_hip"),
        subsets={
            **_limb_subsets("left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_knee", "right_knee",
                            "left_foot", "right_foot", "left_hip", "right_hip"),
            "head": ("head",),
            "torso": ("thorax", "left_shoulder", "right_shoulder", "left_hip", "right_hip"),
        },
    )
)

OPTIONS = {
    "vru_types": "comma-separated VRU types to read: ped, bike (default both)",
    "time_unit": "unit of the timestamps: auto (default), s, ms, us or ns",
    "nan_as_missing": "true: a NaN joint coordinate is a missing joint instead of an error (default false)",
    "stride": "window stride in 5 fps steps (default 1)",
    "skip_bad": "true: skip malformed tracks and report how many (default false)",
    "cache": "false: do not read or write the safetensors cache (default true)",
}


def _time_scale(ts: np.ndarray, unit: str, where: str) -> float:
    step = float(np.median(np.diff(ts)))
    lo, hi = STEP_RANGE
    if unit != "auto":
        if not lo <= step * TIME_UNITS[unit] <= hi:
            raise ValueError(f"timestamps: step {step:g} {unit}; expected {lo:g} to {hi:g} s between samples "
                             f"(1 to 200 Hz) in the time_unit given")
        return TIME_UNITS[unit]
    for name in ("s", "ms", "us", "ns"):
        if lo <= step * TIME_UNITS[name] <= hi:
            return TIME_UNITS[name]
    raise ValueError(f"timestamps: step {step:g}; cannot tell their unit (s, ms, us, ns at 1-200 Hz); "
                     f"give --data-opt time_unit=...")


def _coords(value, length: int, where: str, field: str, allow_null: bool) -> np.ndarray:
    """[T, 3] float array from a JSON list; null entries (if allowed) become NaN."""
    if not isinstance(value, list) or len(value) != length:
        n = len(value) if isinstance(value, list) else type(value).__name__
        raise ValueError(f"{field}: expected a list of {length} [x, y, z] (one per timestamp), got {n}")
    out = np.full((length, 3), np.nan)
    for i, v in enumerate(value):
        if v is None or (isinstance(v, list) and all(c is None for c in v) and allow_null):
            if not allow_null:
                raise ValueError(f"{field}[{i}]: null; expected [x, y, z]")
            continue
        if not isinstance(v, list) or len(v) != 3:
            raise ValueError(f"{field}[{i}]: expected [x, y, z], got {v!r}")
        try:
            out[i] = [json_number(c) for c in v]
        except TypeError:
            raise ValueError(f"{field}[{i}]: expected 3 numbers, got {str(v)[:60]}") from None
        if not (within(out[i]) | np.isnan(out[i])).all():
            raise ValueError(f"{field}[{i}]: {str(v)[:60]}; expected metres, |x| <= 1e5")
    return out


def read_track(path: Path, opts: dict):
    """(split, agent_class, Tracks) of one track file; raises ValueError with the reason."""
    data = load_json(path, "one JSON object per track with vru_type, set, timestamps, head_smoothed, pose3d")
    if not isinstance(data, dict):
        raise ValueError("expected a JSON object with vru_type, set, timestamps, head_smoothed, pose3d")
    for key in ("vru_type", "set", "timestamps", "head_smoothed", "pose3d"):
        if key not in data:
            raise ValueError(f"missing field {key!r} (expected vru_type, set, timestamps, head_smoothed, pose3d)")
    vru = data["vru_type"]
    if not isinstance(vru, str) or vru not in VRU_CLASS:
        raise ValueError(f"vru_type {vru!r}: expected 'ped' or 'bike'")
    split = SET_SPLIT.get(str(data["set"]).lower())
    if split is None:
        raise ValueError(f"set {data['set']!r}: expected train, validation or test")
    try:
        ts = json_numbers(data["timestamps"])
    except TypeError:
        raise ValueError("timestamps: expected a list of numbers") from None
    if ts.ndim != 1 or len(ts) < 2 or not np.isfinite(ts).all() or not (np.diff(ts) > 0).all():
        raise ValueError("timestamps: expected at least 2 finite, increasing numbers")
    T = len(ts)
    head = _coords(data["head_smoothed"], T, str(path), "head_smoothed", allow_null=False)
    if not np.isfinite(head).all():
        raise ValueError("head_smoothed: NaN or inf; expected finite metres")
    pose_in = data["pose3d"]
    if not isinstance(pose_in, dict):
        raise ValueError("pose3d: expected an object with one [T, 3] list per joint")
    missing = [j for j in SOURCE_JOINTS if j not in pose_in]
    if missing:
        raise ValueError(f"pose3d: {len(pose_in)} joints, missing {missing}; expected the 14 joints {list(SOURCE_JOINTS)}")
    pose = np.stack([_coords(pose_in[j], T, str(path), f"pose3d.{j}", allow_null=True) for j in SOURCE_JOINTS], 1)
    raw_nan = np.array([[isinstance(v, list) and any(isinstance(c, float) and c != c for c in v)
                         for v in pose_in[j]] for j in SOURCE_JOINTS]).T
    if raw_nan.any() and not opts["nan_as_missing"]:
        t, j = map(int, np.argwhere(raw_nan)[0])
        raise ValueError(f"pose3d.{SOURCE_JOINTS[j]}[{t}]: NaN; expected finite metres or null for a missing joint "
                         f"(--data-opt nan_as_missing=true reads NaN as missing)")
    scale = _time_scale(ts, opts["time_unit"], str(path))
    sec = (ts - ts[0]) * scale
    dt = float(np.median(np.diff(sec)))
    steps = sec / dt
    if not np.isfinite(steps).all() or steps[-1] > 100 * T + 1000:  # one wrong timestamp would allocate the gap
        raise ValueError(f"timestamps: {T} samples span {steps[-1]:g} steps of {dt:g} s; expected a track without "
                         "huge gaps (a wrong timestamp?)")
    col = np.round(steps).astype(np.int64)
    if len(np.unique(col)) != len(col):
        raise ValueError("timestamps: two frames fall on the same time step")
    n = int(col[-1]) + 1
    positions = np.full((1, n, 2), np.nan)
    positions[0, col] = head[:, :2]
    p3 = np.full((1, n, len(SOURCE_JOINTS), 3), np.nan)
    p3[0, col] = pose
    valid = np.zeros((1, n), dtype=bool)
    valid[0, col] = True
    tracks = Tracks(frames=np.arange(n) * dt, positions=positions, valid=valid, agent_ids=[path.stem],
                    agent_class=[VRU_CLASS[vru]], pose3d=p3, skeleton3d="urban_14", fps=1.0 / dt, name=path.stem)
    return split, vru, tracks


def _load(path: str, files: list[Path], options: dict) -> Dataset:
    vrus = {v.strip() for v in options.get("vru_types", "ped,bike").split(",") if v.strip()}
    bad = sorted(vrus - set(VRU_CLASS))
    if bad:
        raise DataError(f"--data-opt vru_types: unknown {', '.join(bad)}; expected ped and/or bike")
    unit = options.get("time_unit", "auto").lower()
    if unit not in ("auto", *TIME_UNITS):
        raise DataError(f"--data-opt time_unit={unit}: expected auto, s, ms, us or ns")
    opts = {"time_unit": unit, "nan_as_missing": option_bool(options, "nan_as_missing", False)}
    stride = number(options, "stride", 1, int, minimum=1)
    problems = Problems(skip_bad_option(options))
    splits: dict[str, list] = {"train": [], "val": [], "test": []}
    counts = {"ped": 0, "bike": 0}
    for p in files:
        try:
            split, vru, tracks = read_track(p, opts)
        except DataError as exc:  # the file itself: not UTF-8 or not JSON
            problems.bad(*split_where(str(exc), p), "not a JSON file")
            continue
        except ValueError as exc:
            problems.bad(str(p), str(exc), str(exc).split(":")[0])
            continue
        if vru not in vrus:
            continue
        counts[vru] += 1
        splits[split].extend(tracks_to_scenes(tracks, PROTOCOL, NAME, stride=stride))
    return splits_dataset(
        NAME, PROTOCOL, splits,
        f"Pedestrians and Cyclists in Road Traffic: {counts['ped']} pedestrian and {counts['bike']} cyclist "
        f"tracks, {{scenes}} scenes, 3D pose urban_14; metric ASWAEE", problems.report(NAME),
        empty=f"{path}: the tracks yield no scene; each needs {PROTOCOL.seq_len} steps at {PROTOCOL.fps:g} fps "
              f"({PROTOCOL.seq_len / PROTOCOL.fps:.1f} s) without gaps")


def load(path: Optional[str], options: dict) -> Dataset:
    if not path:
        raise DataError("urban needs a path: --data urban:FOLDER_OF_TRACK_JSON_FILES")
    p = Path(path)
    files = [p] if p.is_file() else sorted(p.rglob("*.json"))
    if not files:
        raise DataError(f"{path}: no track .json files found (one JSON object per track with vru_type, set, "
                        f"timestamps, head_smoothed, pose3d)")
    return cached_load(NAME, files, options, lambda: _load(path, files, options), version=VERSION)


SPEC = DatasetSpec(
    name=NAME,
    load=load,
    protocol=PROTOCOL,
    description="Pedestrians and Cyclists in Road Traffic (Kress et al. 2022): one JSON per track, "
                "head trajectory, 14-joint 3D pose, pedestrians and cyclists; 4 + 12 at 5 fps; ASWAEE",
    needs_path=True,
    options=OPTIONS,
    pose=("3d",),
)


# ---------------------------------------------------------------------------------------------
# ASWAEE

ASWAEE_TIMES = (0.44, 0.96, 1.48, 2.00, 2.52)


def _np(x):
    if x is None:
        return None
    if hasattr(x, "detach"):  # a torch tensor, without importing torch here
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _at_times(path: np.ndarray, ok: np.ndarray, dt: float, times: np.ndarray, start, beyond: str):
    """Positions [..., K, 2] of ``path [..., T, 2]`` (step i at (i + 1) * dt) at ``times`` by linear
    interpolation, and a mask [..., K] of the times that could be evaluated."""
    T = path.shape[-2]
    if start is not None:  # t = 0: the last observed position
        path = np.concatenate([start[..., None, :], path], -2)
        ok = np.concatenate([np.ones(ok.shape[:-1] + (1,), bool), ok], -1)
        grid = np.arange(T + 1) * dt
    else:
        grid = (np.arange(T) + 1) * dt
    out = np.zeros(path.shape[:-2] + (len(times), 2))
    mask = np.zeros(path.shape[:-2] + (len(times),), bool)
    for k, t in enumerate(times):
        i = np.searchsorted(grid, t - 1e-9)
        if i < len(grid) and abs(grid[i] - t) < 1e-9:
            out[..., k, :], mask[..., k] = path[..., i, :], ok[..., i]
            continue
        if 0 < i < len(grid):
            lo, hi = i - 1, i
        elif i >= len(grid) and beyond == "extrapolate" and len(grid) >= 2:
            lo, hi = len(grid) - 2, len(grid) - 1  # constant velocity of the last step
        else:
            continue  # before the first point (without ``start``) or past the horizon: not evaluated
        w = (t - grid[lo]) / (grid[hi] - grid[lo])
        out[..., k, :] = (1 - w) * path[..., lo, :] + w * path[..., hi, :]
        mask[..., k] = ok[..., lo] & ok[..., hi]
    return out, mask


def aswaee_points(pred, truth, fut_valid=None, dt: float = 0.2, times: Sequence[float] = ASWAEE_TIMES,
                  last_obs=None, truth_dt: Optional[float] = None, beyond: str = "drop"):
    """Per-time-point weighted errors ``|pred(t) - truth(t)| / t`` [..., K] (NaN where not evaluated).

    ``pred`` and ``truth`` are future paths ``[..., T, 2]`` (numpy arrays or torch tensors; any
    leading dims, e.g. [B, T, 2] or [B, N, T, 2]) whose step i lies at time (i + 1) * dt after the
    last observation; ``truth`` may have its own step ``truth_dt`` (e.g. the dataset's 25 Hz,
    which reaches 2.52 s exactly). ``fut_valid [..., T]`` masks the truth. ``last_obs [..., 2]``
    (optional) is the position at t = 0 for times before the first step.

    Past the horizon: at 5 fps a 12-step horizon ends at 2.40 s, before the last point 2.52 s.
    ``beyond="drop"`` (default) leaves such a point out (NaN), so the score averages the points
    that lie within both paths and says so rather than inventing data; ``beyond="extrapolate"``
    continues both paths at their last step's velocity (for comparison with numbers published
    at five points).
    """
    if beyond not in ("drop", "extrapolate"):
        raise ValueError(f"aswaee: beyond must be 'drop' or 'extrapolate', got {beyond!r}")
    pred, truth = _np(pred), _np(truth)
    tv = np.ones(truth.shape[:-1], bool) if fut_valid is None else _np(fut_valid).astype(bool)
    times = np.asarray(times, dtype=np.float64)
    start = _np(last_obs)
    p, pm = _at_times(pred, np.ones(pred.shape[:-1], bool), dt, times, start, beyond)
    g, gm = _at_times(truth, tv, truth_dt or dt, times, start, beyond)
    err = np.linalg.norm(p - g, axis=-1) / times
    return np.where(pm & gm, err, np.nan)


def aswaee(pred, truth, fut_valid=None, dt: float = 0.2, times: Sequence[float] = ASWAEE_TIMES,
           last_obs=None, truth_dt: Optional[float] = None, beyond: str = "drop", reduce: bool = True):
    """Average Specific Weighted Average Euclidean Error (Kress et al. 2022; Zernetsch et al. 2016).

    The Euclidean error at each specified time point t_k, weighted by the forecast horizon (divided
    by t_k, giving metres per second of horizon: "the average displacement error per second for
    some specific time points", Social-Pose §IV-B), averaged over the points t = 0.44, 0.96, 1.48,
    2.00, 2.52 s and then over samples. Positions at t_k come from linear interpolation of the
    predicted (and true) path; see ``aswaee_points`` for the arguments and for points past the
    horizon. ``reduce=False`` returns the per-sample value [...] (NaN where no point was evaluated).
    """
    pts = aswaee_points(pred, truth, fut_valid, dt, times, last_obs, truth_dt, beyond)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows give NaN, on purpose
        per = np.nanmean(pts, axis=-1)
    if not reduce:
        return per
    per = per[np.isfinite(per)]
    return float(per.mean()) if per.size else float("nan")
