"""JTA (Joint Track Auto, Fabbri et al. ECCV 2018) from its raw per-sequence annotations.

Files read (the layout of the JTA-Dataset repository's README, fabbrimatteo/JTA-Dataset):
``annotations/{train,val,test}/seq_<k>.json``. Each file is one JSON matrix of N rows and 10
columns, one row per joint: ``[frame, person_id, joint_type, x2D, y2D, x3D, y3D, z3D, occluded,
self_occluded]``; frames count from 1 at 30 fps; 2D in pixels of the 1920x1080 frame from its top
left corner; 3D in metres in the standard camera frame (x right, y down, z forward); joint types
0..21 in the order of the ``jta_22`` skeleton. The path may be the dataset root, its
``annotations`` folder, one split folder or one ``.json`` file (a lone file or split folder is
cut by time into train/val/test, 80/10/10 %).

Preprocessing (paper §IV-A):

- static-camera sequences only: ``static=auto`` keeps a sequence when its ground plane, fitted
  to the ankle joints in camera coordinates, stays put over the sequence (normal within
  ``plane_tol_deg`` and offset within ``plane_tol_m`` between 5-second chunks); a moving
  camera moves that plane. A camera that only pans about the vertical axis or slides parallel
  to the ground leaves the plane where it is and is not detected: name the sequences with
  ``sequences=seq_1,seq_7,...`` where that matters. ``static=all`` keeps every sequence.
- camera to ground plane: the plane fitted (least squares, one round of outlier rejection)
  to all ankles of the sequence defines z (up, oriented toward the heads); x is the camera's x
  axis projected on the plane; the origin is the camera's foot point. Positions are the hips'
  midpoint (the ``jta_22`` pelvis) on that plane, 3D pose is expressed in those axes (metres,
  z up) and made pelvis-relative; 2D pose is pelvis-relative pixels, divided at use by the
  loaded data's median person height in pixels (``pose2d_scale``: head_top to lowest ankle).
- resampled from 30 to 2.5 fps (every 12th frame), windows of 9 + 12, Trajnet++ types and
  balancing (``balance=true``: 10 % of static scenes kept).
- the occlusion flags: ``occluded=keep`` (default) keeps occluded joints (JTA's ground truth is
  known behind occluders); ``occluded=drop`` flags occluded and self-occluded joints invalid.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Optional

import numpy as np

from socialpose_core.datasets import DataError, DatasetSpec, option_bool
from socialpose_core.datasets.cache import Problems, cached_load, skip_bad_option, with_warning
from socialpose_core.datasets.reader_checks import EXACT_INT, PIXEL_LIMIT, load_json, number, within
from socialpose_core.datasets.tracks import Tracks, balance, tracks_to_scenes
from socialpose_core.scene import Dataset, Protocol
from socialpose_core.skeletons import get_skeleton

NAME = "jta"
VERSION = "2"  # 2: frames and ids beyond 2**53 and coordinates beyond float32 refused
PROTOCOL = Protocol(obs_len=9, pred_len=12, fps=2.5, units="m")
SOURCE_FPS = 30.0
NUM_JOINTS = 22
SPLITS = ("train", "val", "test")
COLUMNS = "[frame, person_id, joint_type, x2D, y2D, x3D, y3D, z3D, occluded, self_occluded]"
ANKLES = (18, 21)  # right_ankle, left_ankle
HEAD_TOP = 0
# a joint just in front of or behind the camera projects to millions of pixels (JTA writes such
# values): beyond PIXEL_LIMIT its 2D keypoint is missing; beyond this the row is not plausible
MAX_PIXELS_WRITTEN = 1e15

OPTIONS = {
    "static": "auto (default): keep sequences whose ground plane stays put; all: keep every sequence",
    "sequences": "comma-separated sequence names to read (e.g. seq_1,seq_42), taken as static-camera "
                 "without the plane check; default all found",
    "occluded": "keep (default) or drop joints flagged occluded / self-occluded",
    "plane_tol_deg": "static=auto: largest change of the ground-plane normal between chunks, degrees (default 2)",
    "plane_tol_m": "static=auto: largest change of the ground-plane offset between chunks, metres (default 0.15)",
    "stride": "window stride in 2.5 fps steps (default 1)",
    "neighbour_radius": "only neighbours within this many metres at the last observed step (default: all)",
    "balance": "Trajnet++ balancing: keep 10 % of static scenes (default true)",
    "seed": "seed of the balancing and of nothing else (default 0)",
    "skip_bad": "true: skip malformed rows / person-frames and report how many (default false)",
    "cache": "false: do not read or write the safetensors cache (default true)",
}


class _Opts:
    def __init__(self, options: dict):
        static = options.get("static", "auto").lower()
        if static not in ("auto", "all"):
            raise DataError(f"--data-opt static={static}: expected auto or all")
        occluded = options.get("occluded", "keep").lower()
        if occluded not in ("keep", "drop"):
            raise DataError(f"--data-opt occluded={occluded}: expected keep or drop")
        self.static = static
        self.occluded = occluded
        seqs = options.get("sequences")
        self.sequences = None if not seqs else {s.strip() for s in seqs.split(",") if s.strip()}
        self.tol_deg = number(options, "plane_tol_deg", 2.0, float, minimum=0)
        self.tol_m = number(options, "plane_tol_m", 0.15, float, minimum=0)
        self.stride = number(options, "stride", 1, int, minimum=1)
        self.radius = number(options, "neighbour_radius", None, float, minimum=0)
        self.balance = option_bool(options, "balance", True)
        self.seed = number(options, "seed", 0, int, minimum=0)
        self.skip_bad = skip_bad_option(options)


# ---------------------------------------------------------------------------------------------
# files


def find_files(path: str) -> dict[str, list[Path]]:
    """Split -> annotation files. A split folder or one file goes to the key ``"all"``."""
    p = Path(path)
    if p.is_file():
        if p.suffix.lower() != ".json":
            raise DataError(f"{p}: expected a JTA annotation file seq_<k>.json")
        return {"all": [p]}
    root = p / "annotations" if (p / "annotations").is_dir() else p
    found = {s: sorted((root / s).glob("*.json"), key=_seq_key) for s in SPLITS if (root / s).is_dir()}
    found = {k: v for k, v in found.items() if v}
    if found:
        return found
    files = sorted(root.glob("*.json"), key=_seq_key)
    if files:
        return {"all": files}
    raise DataError(f"{path}: no JTA annotations found; expected annotations/{{train,val,test}}/seq_<k>.json "
                    f"(or a folder of seq_<k>.json files)")


def _seq_key(p: Path):
    m = re.search(r"(\d+)", p.stem)
    return (int(m.group(1)) if m else -1, p.name)


# ---------------------------------------------------------------------------------------------
# parsing


def parse_matrix(path: Path, problems: Problems) -> np.ndarray:
    """The annotation matrix [R, 10] as float64, rows checked; bad rows raise or are skipped."""
    data = load_json(path, f"a list of rows {COLUMNS}", ints_as_floats=True)  # a float64 matrix below
    if not isinstance(data, list):
        raise DataError(f"{path}: expected a JSON list of rows {COLUMNS}, got {type(data).__name__}")
    try:
        mat = np.asarray(data)  # numbers only: a string "1" or a null goes through the checks below
        ok_shape = mat.ndim == 2 and mat.shape[1] == 10 and mat.dtype.kind in "biuf"
        mat = mat.astype(np.float64)
    except (ValueError, TypeError):
        mat, ok_shape = None, False
    if not ok_shape:  # find the bad rows one by one
        rows = []
        for i, row in enumerate(data):
            if not isinstance(row, list) or len(row) != 10:
                n = len(row) if isinstance(row, list) else type(row).__name__
                problems.bad(f"{path}: row {i}", f"expected 10 numbers {COLUMNS}, got {n}", "row of wrong length")
                continue
            try:
                rows.append([_number(v) for v in row])
            except (TypeError, ValueError):
                problems.bad(f"{path}: row {i}", f"expected 10 numbers {COLUMNS}, got {row!r}", "non-numeric value")
        mat = np.asarray(rows, dtype=np.float64).reshape(-1, 10)
        index = np.arange(len(mat))  # row numbers are approximate after skipping; messages above are exact
    else:
        index = np.arange(len(mat))
    bad = ~(np.isfinite(mat).all(1) & within(mat[:, 3:5], MAX_PIXELS_WRITTEN).all(1) & within(mat[:, 5:8]).all(1))
    jt = mat[:, 2]
    bad_joint = ~bad & ((jt != np.round(jt)) | (jt < 0) | (jt >= NUM_JOINTS))
    ids = mat[:, :2]
    bad_ids = ~bad & ((ids != np.round(ids)) | (np.abs(ids) > EXACT_INT)).any(1)
    for mask, why, reason in ((bad, "NaN, inf or a coordinate beyond 1e15 px / 1e5 m in the row", "NaN"),
                              (bad_joint, f"joint type must be an integer 0..{NUM_JOINTS - 1}", "bad joint type"),
                              (bad_ids, "frame and person id must be integers of at most 2**53", "bad frame or id")):
        for i in np.flatnonzero(mask)[:1000]:
            got = "[" + ", ".join(f"{v:g}" for v in mat[i]) + "]"  # as written: 1e+300, not an int64 overflow
            problems.bad(f"{path}: row {int(index[i])}", f"{why}; expected {COLUMNS}, got {got}", reason)
        if mask.sum() > 1000:  # only reached with skip_bad: count the rest without formatting
            for _ in range(int(mask.sum()) - 1000):
                problems.bad(f"{path}", why, reason)
    return mat[~(bad | bad_joint | bad_ids)]


def _number(v) -> float:
    if not isinstance(v, (int, float)):  # float("1") would pass a string
        raise TypeError(v)
    return float(v)


MAX_GRID_CELLS = 5e6  # people x frames of one sequence (real ones: about 1e5)


def matrix_to_tracks(path: Path, mat: np.ndarray, problems: Problems, occluded: str) -> Optional[dict]:
    """Per-person arrays on the 30 fps frame grid: camera-frame 3D [N, T, 22, 3], 2D, flags."""
    if len(mat) == 0:
        return None
    span, people = float(mat[:, 0].max() - mat[:, 0].min()) + 1, len(np.unique(mat[:, 1]))
    if span * people > MAX_GRID_CELLS:  # a wrong frame number would allocate the whole gap
        raise DataError(f"{path}: frames {mat[:, 0].min():g}..{mat[:, 0].max():g} for {people} people make "
                        f"{span * people:g} person-frames; expected at most {MAX_GRID_CELLS:g} (a wrong frame number?)")
    frame = mat[:, 0].astype(np.int64)
    pid = mat[:, 1].astype(np.int64)
    joint = mat[:, 2].astype(np.int64)
    f0, f1 = int(frame.min()), int(frame.max())
    ids, pidx = np.unique(pid, return_inverse=True)
    n, t = len(ids), f1 - f0 + 1
    col = frame - f0
    p3 = np.full((n, t, NUM_JOINTS, 3), np.nan, dtype=np.float64)
    p2 = np.full((n, t, NUM_JOINTS, 2), np.nan, dtype=np.float64)
    occ = np.zeros((n, t, NUM_JOINTS), dtype=bool)
    count = np.zeros((n, t, NUM_JOINTS), dtype=np.int64)
    np.add.at(count, (pidx, col, joint), 1)
    p3[pidx, col, joint] = mat[:, 5:8]
    p2[pidx, col, joint] = mat[:, 3:5]
    occ[pidx, col, joint] = (mat[:, 8] != 0) | (mat[:, 9] != 0)
    present = count.sum(-1) > 0
    dup = (count > 1).any(-1)
    partial = present & (count == 0).any(-1)
    for mask, why, reason in ((dup, "a joint type appears more than once", "duplicated joint"),
                              (partial, f"has fewer than {NUM_JOINTS} joints", "wrong joint count")):
        for a, c in zip(*np.nonzero(mask)):
            got = int((count[a, c] > 0).sum())
            problems.bad(f"{path}: person {int(ids[a])} frame {int(c + f0)}",
                         f"{why} (expected the {NUM_JOINTS} joints 0..{NUM_JOINTS - 1} once each, got {got} distinct)",
                         reason)
    valid = present & ~dup & ~partial
    p3[~valid] = np.nan
    p2[~valid] = np.nan
    p2[~within(p2, PIXEL_LIMIT).all(-1)] = np.nan  # at or behind the camera plane: no pixel to speak of
    jv = np.broadcast_to(valid[..., None], occ.shape).copy()
    if occluded == "drop":
        jv &= ~occ
    return {"ids": ids, "frames": np.arange(f0, f1 + 1), "pose3d_cam": p3, "pose2d": p2, "valid": valid,
            "joint_valid": jv}


# ---------------------------------------------------------------------------------------------
# ground plane


def fit_plane(points: np.ndarray) -> Optional[tuple[np.ndarray, float]]:
    """Least-squares plane n.x + d = 0 through points [M, 3] with one round of outlier rejection."""
    pts = points[np.isfinite(points).all(1)]
    if len(pts) < 10:
        return None
    for _ in range(2):
        c = pts.mean(0)
        _, s, vt = np.linalg.svd(pts - c, full_matrices=False)
        if s[1] < 1e-3 * max(s[0], 1e-9):  # collinear: the plane is not determined
            return None
        n = vt[2]
        r = (pts - c) @ n
        mad = np.median(np.abs(r - np.median(r))) + 1e-6
        keep = np.abs(r) <= max(3 * 1.4826 * mad, 0.02)
        if keep.all() or keep.sum() < 10:
            break
        pts = pts[keep]
    return n, float(-n @ c)


def _ankles(pose3d_cam: np.ndarray, valid: np.ndarray, cols=slice(None)) -> np.ndarray:
    a = pose3d_cam[:, cols][:, :, list(ANKLES)]
    v = valid[:, cols]
    return a[v].reshape(-1, 3)


def ground_frame(pose3d_cam: np.ndarray, valid: np.ndarray, where: str):
    """(R [3, 3], origin [3]) with world = (cam - origin) @ R.T: z up from the ankles' plane."""
    fit = fit_plane(_ankles(pose3d_cam, valid))
    if fit is None:
        raise DataError(f"{where}: cannot fit the ground plane (fewer than 10 ankle points or all on one line)")
    n, d = fit
    heads = pose3d_cam[:, :, HEAD_TOP][valid]
    ank = pose3d_cam[:, :, ANKLES[0]][valid]
    if np.nanmean((heads - ank) @ n) < 0:
        n, d = -n, -d
    x = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, 0.0, 1.0]) - n[2] * n
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    R = np.stack([x, y, n])
    origin = -d * n  # the camera centre's foot point on the plane
    return R, origin


def plane_is_static(pose3d_cam: np.ndarray, valid: np.ndarray, tol_deg: float, tol_m: float,
                    chunk: int = int(5 * SOURCE_FPS)) -> tuple[bool, str]:
    """Whether the ankle plane stays put between 5-second chunks (see module doc)."""
    t = valid.shape[1]
    fits = []
    for s in range(0, t, chunk):
        fit = fit_plane(_ankles(pose3d_cam, valid, slice(s, s + chunk)))
        if fit is not None:
            fits.append(fit)
    if len(fits) < 2:
        return True, "too few ankle points to judge; kept"
    n0, d0 = fits[0]
    worst_a, worst_d = 0.0, 0.0
    for n, d in fits[1:]:
        if n @ n0 < 0:
            n, d = -n, -d
        worst_a = max(worst_a, float(np.degrees(np.arccos(np.clip(n @ n0, -1, 1)))))
        worst_d = max(worst_d, abs(d - d0))
    ok = worst_a <= tol_deg and worst_d <= tol_m
    return ok, f"ground plane moves {worst_a:.2f} deg / {worst_d:.3f} m between chunks"


# ---------------------------------------------------------------------------------------------
# load


def _person_heights(pose2d: np.ndarray, valid: np.ndarray) -> np.ndarray:
    top = pose2d[:, :, HEAD_TOP, 1][valid]
    bottom = pose2d[:, :, list(ANKLES), 1].max(-1)[valid]
    h = bottom - top
    return h[np.isfinite(h) & (h > 1)]


def _cut(tr: Tracks, a: int, b: int, name: str) -> Tracks:
    sl = slice(a, b)
    kw = {}
    for kind in ("3d", "2d"):
        p = getattr(tr, f"pose{kind}")
        kw[f"pose{kind}"] = None if p is None else p[:, sl]
        kw[f"joint_valid{kind}"] = None if p is None else getattr(tr, f"joint_valid{kind}")[:, sl]
    return Tracks(frames=tr.frames[sl], positions=tr.positions[:, sl], valid=tr.valid[:, sl], agent_ids=tr.agent_ids,
                  agent_class=tr.agent_class, skeleton3d=tr.skeleton3d, skeleton2d=tr.skeleton2d, fps=tr.fps,
                  name=name, pose2d_scale=tr.pose2d_scale, **kw)


def time_split(tr: Tracks) -> dict[str, Tracks]:
    t = tr.num_frames
    a, b = int(round(0.8 * t)), int(round(0.9 * t))
    return {"train": _cut(tr, 0, a, tr.name), "val": _cut(tr, a, b, tr.name), "test": _cut(tr, b, t, tr.name)}


def _load(path: str, files: dict[str, list[Path]], opts: _Opts) -> Dataset:
    problems = Problems(opts.skip_bad)
    skipped_moving: list[str] = []
    parsed = []  # (split, name, Tracks-kwargs)
    heights = []
    for split, paths in files.items():
        for p in paths:
            if opts.sequences is not None and p.stem not in opts.sequences:
                continue
            mat = parse_matrix(p, problems)
            arrays = matrix_to_tracks(p, mat, problems, opts.occluded)
            if arrays is None or not arrays["valid"].any():
                continue
            cam, valid = arrays["pose3d_cam"], arrays["valid"]
            if opts.static == "auto" and opts.sequences is None:
                ok, why = plane_is_static(cam, valid, opts.tol_deg, opts.tol_m)
                if not ok:
                    skipped_moving.append(f"{p.stem} ({why})")
                    continue
            R, origin = ground_frame(cam, valid, str(p))
            world = (cam - origin) @ R.T
            pel = get_skeleton("jta_22").pelvis_indices
            positions = world[:, :, pel, :2].mean(-2)
            heights.append(_person_heights(arrays["pose2d"], valid))
            parsed.append((split, p.stem, dict(
                frames=arrays["frames"], positions=positions, valid=valid, agent_ids=[int(i) for i in arrays["ids"]],
                pose3d=world, joint_valid3d=arrays["joint_valid"], pose2d=arrays["pose2d"],
                joint_valid2d=arrays["joint_valid"] & np.isfinite(arrays["pose2d"]).all(-1),
                skeleton3d="jta_22", skeleton2d="jta_22",
                fps=SOURCE_FPS, name=p.stem)))
    if opts.sequences is not None:
        missing = sorted(opts.sequences - {p.stem for ps in files.values() for p in ps})
        if missing:
            raise DataError(f"--data-opt sequences: no annotation file for {', '.join(missing)} under {path}")
    if not parsed:
        extra = f"; moving-camera sequences left out: {', '.join(skipped_moving[:5])}" if skipped_moving else ""
        raise DataError(f"{path}: no usable JTA sequence{extra}")
    h = np.concatenate(heights) if heights else np.zeros(0)
    scale = float(np.median(h)) if len(h) else 1.0
    splits: dict[str, list] = {s: [] for s in SPLITS}
    for split, name, kw in parsed:
        tr = Tracks(pose2d_scale=scale, **kw)
        parts = time_split(tr) if split == "all" else {split: tr}
        for s, part in parts.items():
            splits[s].extend(tracks_to_scenes(part, PROTOCOL, NAME, stride=opts.stride, neighbour_radius=opts.radius))
    if not any(splits.values()):
        raise DataError(f"{path}: the JTA sequences yield no scene: no person is tracked for "
                        f"{PROTOCOL.seq_len} steps at {PROTOCOL.fps:g} fps ({PROTOCOL.seq_len / PROTOCOL.fps:.1f} s)")
    if opts.balance:
        splits = {s: balance(v, seed=opts.seed) for s, v in splits.items()}
    desc = (f"JTA raw annotations: {len(parsed)} static-camera sequence(s), "
            f"{sum(map(len, splits.values()))} scenes, 3D + 2D pose (jta_22), pose2d_scale {scale:.1f} px")
    if skipped_moving:
        desc += f"; {len(skipped_moving)} moving-camera sequence(s) left out"
    warning = problems.report(NAME)
    return Dataset(name=NAME, protocol=PROTOCOL, train=splits["train"], val=splits["val"], test=splits["test"],
                   description=with_warning(desc, warning))


def load(path: Optional[str], options: dict) -> Dataset:
    if not path:
        raise DataError("jta needs a path: --data jta:PATH/TO/JTA-Dataset")
    opts = _Opts(options)
    files = find_files(path)
    all_paths = [p for ps in files.values() for p in ps]
    return cached_load(NAME, all_paths, options, lambda: _load(path, files, opts), version=VERSION)


SPEC = DatasetSpec(
    name=NAME,
    load=load,
    protocol=PROTOCOL,
    description="JTA raw annotations (annotations/{train,val,test}/seq_*.json), static cameras, "
                "22 joints 3D + 2D, ground plane from the feet, 30 -> 2.5 fps, 9 + 12",
    needs_path=True,
    options=OPTIONS,
    pose=("3d", "2d"),
)
