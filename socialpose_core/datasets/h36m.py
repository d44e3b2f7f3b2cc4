"""Human3.6M walking activities (Ionescu et al. TPAMI 2014), one person per scene.

Two sources, found under the path given (``source=auto`` takes the official position files when
both are present):

(a) the exponential-map text export used across motion-prediction work (Fragkiadaki et al.
    2015; Jain et al. 2016; Martinez et al. 2017, ``h3.6m/dataset/``): ``S<k>/<activity>_<n>.txt``
    with ``<activity>`` in ``walking``, ``walkingtogether``, ``walkingdog``; one frame per line at
    50 fps, 99 comma-separated numbers: the root's translation (3, mm) and rotation (3), then
    the exponential maps of the other 31 joints of the 32-joint H3.6M skeleton. Joint positions
    come from forward kinematics on that skeleton's parents and bone offsets (mm) as published
    with Martinez et al.'s code (``src/forward_kinematics.py``, ``_some_variables``), in its
    convention: rotation matrices by Rodrigues' formula, row vectors, ``x_i = o_i R_parent +
    x_parent`` and ``R_i = r_i R_parent``. (That code also adds each joint's own exp-map values to
    its bone offset, a port slip of a few mm; here only the root moves by its channels.) The
    skeleton's frame is y up (the legs' offsets point to -y), so positions map to the ground
    frame (x, y, z up) as (x, -z, y) / 1000 — a proper rotation, not a mirror.

    Root columns: ``root=absolute`` reads them as the root's position (mm) and orientation in
    the capture frame; ``root=delta`` as per-frame increments in the body frame, integrated the
    way Martinez et al.'s ``revert_coordinate_space`` does (``R_t = dR_t R_{t-1}``, ``T_t =
    T_{t-1} + R_{t-1}^T dT_t``). ``root=auto`` (default) decides per file from the data: an
    absolute root translation carries the pelvis height (about 900 mm) in its vertical (y)
    column throughout, a per-frame increment of level walking is near 0 mm; median |y| above
    300 mm means absolute. The ground-truth export is commonly taken as absolute (mm, absolute
    rotation); the rule does not assume it, and the dataset description says what it found.

(b) the official D3_Positions files: ``S<k>/MyPoseFeatures/D3_Positions/<Activity>[ <n>].cdf``
    (``Walking``, ``WalkDog``, ``WalkTogether``), variable ``Pose`` of shape [1, T, 96]: the 32
    joints' positions in mm in the capture's world frame (z up), read with cdflib (optional:
    ``pip install cdflib``).

Both are reduced to the 17 joints of ``h36m_17`` (32-joint indices 0, 1, 2, 3, 6, 7, 8, 12,
13, 14, 15, 17, 18, 19, 25, 26, 27, as Martinez et al. 2017). The trajectory is the pelvis
(joint 0) projected on the ground plane; 3D pose is pelvis-relative in metres, z up. Resampled
from 50 to 2.5 fps (every 20th frame), 9 + 12 steps; the paper's split: train S1, S5, S6, S7,
S8, validation S11, test S9.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Optional

import numpy as np

from socialpose_core.datasets import DataError, DatasetSpec
from socialpose_core.datasets.cache import Problems, cached_load, skip_bad_option, with_warning
from socialpose_core.datasets.reader_checks import number, read_text, split_where, text_lines, within
from socialpose_core.datasets.tracks import Tracks, tracks_to_scenes
from socialpose_core.scene import Dataset, Protocol

NAME = "h36m"
VERSION = "2"  # 2: empty files, bytes that are not UTF-8 and values beyond float32 refused
PROTOCOL = Protocol(obs_len=9, pred_len=12, fps=2.5, units="m")
SOURCE_FPS = 50.0
ACTIVITIES = ("walking", "walkingtogether", "walkingdog")
SPLIT = {"train": ("S1", "S5", "S6", "S7", "S8"), "val": ("S11",), "test": ("S9",)}
H36M_17_FROM_32 = (0, 1, 2, 3, 6, 7, 8, 12, 13, 14, 15, 17, 18, 19, 25, 26, 27)

PARENTS = np.array([-1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 9, 0, 11, 12, 13, 14, 12, 16, 17, 18, 19, 20, 19, 22,
                    12, 24, 25, 26, 27, 28, 27, 30])
OFFSETS = np.array([
    [0, 0, 0], [-132.948591, 0, 0], [0, -442.894612, 0], [0, -454.206447, 0], [0, 0, 162.767078],
    [0, 0, 74.999437], [132.948826, 0, 0], [0, -442.894413, 0], [0, -454.206590, 0], [0, 0, 162.767426],
    [0, 0, 74.999948], [0, 0.1, 0], [0, 233.383263, 0], [0, 257.077681, 0], [0, 121.134938, 0],
    [0, 115.002227, 0], [0, 257.077681, 0], [0, 151.034226, 0], [0, 278.882773, 0], [0, 251.733451, 0],
    [0, 0, 0], [0, 0, 99.999627], [0, 100.000188, 0], [0, 0, 0], [0, 257.077681, 0], [0, 151.031437, 0],
    [0, 278.892924, 0], [0, 251.728680, 0], [0, 0, 0], [0, 0, 99.999888], [0, 137.499922, 0], [0, 0, 0],
], dtype=np.float64)
# file frame (x, y up, z) -> ground frame (x, y, z up): a rotation of +90 deg about x
Y_UP_TO_Z_UP = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
ROOT_HEIGHT_MM = 300.0

OPTIONS = {
    "source": "auto (default: the .cdf position files if present, else the exp-map text), expmap or cdf",
    "root": "exp-map root columns: auto (default, decided per file from the data), absolute or delta",
    "activities": "comma-separated activities (default walking,walkingtogether,walkingdog)",
    "train": "comma-separated training subjects (default S1,S5,S6,S7,S8)",
    "val": "comma-separated validation subjects (default S11)",
    "test": "comma-separated test subjects (default S9)",
    "stride": "window stride in 2.5 fps steps (default 1)",
    "skip_bad": "true: skip malformed lines and report how many (default false)",
    "cache": "false: do not read or write the safetensors cache (default true)",
}


def _activity(stem: str) -> Optional[str]:
    """``walking_1``, ``Walking 1``, ``WalkDog``, ``walkingdog_2`` -> walking / walkingdog / ..."""
    key = re.sub(r"[^a-z]", "", stem.lower())
    key = key.replace("walkdog", "walkingdog").replace("walktogether", "walkingtogether")
    return key if key in ACTIVITIES else None


def _subject(path: Path) -> Optional[str]:
    for part in reversed(path.parts):
        if re.fullmatch(r"S\d+", part):
            return part
    return None


# ---------------------------------------------------------------------------------------------
# rotations and forward kinematics


def expmap_to_rotmat(r: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, r [..., 3] -> [..., 3, 3] (the convention of the H3.6M exp-map code)."""
    r = np.asarray(r, dtype=np.float64)
    theta = np.linalg.norm(r, axis=-1, keepdims=True)
    axis = r / (theta + np.finfo(np.float64).eps)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    K = np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2)
    th = theta[..., None]
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def integrate_root_deltas(channels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Absolute root (translation [T, 3], rotation [T, 3, 3]) from per-frame body-frame increments."""
    n = len(channels)
    trans, rots = np.zeros((n, 3)), np.zeros((n, 3, 3))
    R_prev, T_prev = np.eye(3), np.zeros(3)
    dR = expmap_to_rotmat(channels[:, 3:6])
    for t in range(n):
        R = dR[t] @ R_prev
        T = T_prev + R_prev.T @ channels[t, :3]
        trans[t], rots[t] = T, R
        R_prev, T_prev = R, T
    return trans, rots


def forward_kinematics(channels: np.ndarray, root_trans: Optional[np.ndarray] = None,
                       root_rot: Optional[np.ndarray] = None) -> np.ndarray:
    """[T, 99] exp-map channels -> [T, 32, 3] joint positions, mm, file frame (y up).

    The root's absolute translation and rotation are the channels 0-5 unless given.
    """
    T = channels.shape[0]
    rot = expmap_to_rotmat(channels[:, 3:].reshape(T, 32, 3))
    if root_rot is not None:
        rot[:, 0] = root_rot
    trans = channels[:, :3] if root_trans is None else root_trans
    Rw = np.zeros((T, 32, 3, 3))
    P = np.zeros((T, 32, 3))
    for i in range(32):
        p = PARENTS[i]
        if p < 0:
            Rw[:, i] = rot[:, i]
            P[:, i] = OFFSETS[i] + trans
        else:
            P[:, i] = np.einsum("k,tkl->tl", OFFSETS[i], Rw[:, p]) + P[:, p]
            Rw[:, i] = rot[:, i] @ Rw[:, p]
    return P


def root_is_absolute(channels: np.ndarray) -> bool:
    return float(np.median(np.abs(channels[:, 1]))) > ROOT_HEIGHT_MM


# ---------------------------------------------------------------------------------------------
# readers


def read_expmap(path: Path, problems: Problems) -> tuple[np.ndarray, list[int]]:
    """The channels [T, 99] of one exp-map file and the file line of each row."""
    try:
        lines = text_lines(read_text(path, "99 comma-separated numbers per line"))
    except DataError as e:
        problems.bad(*split_where(str(e), path), "not UTF-8 text")
        return np.zeros((0, 99)), []
    rows, numbers, seen = [], [], 0
    for n, line in enumerate(lines, 1):
        text = line.strip()
        if not text:
            continue
        seen += 1
        parts = text.split(",")
        if len(parts) != 99:
            problems.bad(f"{path}:{n}", f"expected 99 comma-separated numbers (root translation 3, root "
                                        f"rotation 3, 31 joints x 3 exp-map), got {len(parts)}", "wrong column count")
            continue
        try:
            vals = [float(v) for v in parts]
        except ValueError:
            col = next(i for i, v in enumerate(parts) if not _is_number(v))
            problems.bad(f"{path}:{n}", f"column {col + 1} is {parts[col].strip()[:20]!r}; expected 99 numbers",
                         "non-numeric value")
            continue
        fits = np.isfinite(vals)
        if not fits.all():
            col = int(np.flatnonzero(~fits)[0])
            problems.bad(f"{path}:{n}", f"column {col + 1} is {parts[col].strip()}; expected 99 finite numbers",
                         "NaN or out of range")
            continue
        rows.append(vals)
        numbers.append(n)
    if not seen:
        problems.bad(str(path), "empty file; expected one line of 99 comma-separated numbers per frame (50 fps)",
                     "empty file")
    return np.asarray(rows, dtype=np.float64).reshape(-1, 99), numbers


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def read_cdf(path: Path, problems: Problems) -> np.ndarray:
    try:
        import cdflib
    except ImportError:
        raise DataError(f"{path}: reading the official Human3.6M .cdf files needs cdflib "
                        f"(pip install cdflib, or pip install 'socialpose[h36m]')") from None
    try:
        pose = np.asarray(cdflib.CDF(str(path)).varget("Pose"), dtype=np.float64)
    except Exception as exc:  # cdflib raises several kinds for a bad file
        raise DataError(f"{path}: cannot read variable 'Pose' of the CDF file ({type(exc).__name__}: {exc})") from None
    if pose.size == 0 or pose.shape[-1] != 96:
        raise DataError(f"{path}: variable 'Pose' has shape {pose.shape}; expected [1, T, 96] (32 joints x 3, mm)")
    pose = pose.reshape(-1, 32, 3)
    bad = ~np.isfinite(pose).all((1, 2))
    for t in np.flatnonzero(bad):
        problems.bad(f"{path}: frame {int(t)}", "NaN or inf in the joint positions; expected finite mm", "NaN")
    pose[bad] = np.nan
    return pose


def discover(path: str, source: str, activities: set[str]) -> tuple[str, list[tuple[str, str, Path]]]:
    root = Path(path)
    if root.is_file():
        candidates = [root]
    else:
        candidates = sorted(root.rglob("*.txt")) + sorted(root.rglob("*.cdf"))
    txt, cdf = [], []
    for p in candidates:
        act, subj = _activity(p.stem), _subject(p)
        if act is None or subj is None or act not in activities:
            continue
        if p.suffix.lower() == ".txt":
            txt.append((subj, act, p))
        elif p.suffix.lower() == ".cdf" and (p.parent.name == "D3_Positions" or root.is_file()):
            cdf.append((subj, act, p))
    if source == "auto":
        source = "cdf" if cdf else "expmap"
    files = cdf if source == "cdf" else txt
    if not files:
        want = ("S<k>/MyPoseFeatures/D3_Positions/Walking.cdf" if source == "cdf"
                else "S<k>/walking_1.txt (99 comma-separated columns)")
        raise DataError(f"{path}: no Human3.6M walking files found; expected {want} for activities "
                        f"{', '.join(sorted(activities))}")
    return source, files


def joints_to_tracks(joints_m: np.ndarray, name: str) -> Tracks:
    """[T, 32, 3] metres, ground frame (z up) -> one-agent Tracks at 50 fps with h36m_17 pose."""
    j17 = joints_m[:, list(H36M_17_FROM_32)]
    ok = np.isfinite(j17).all((-1, -2))
    return Tracks(frames=np.arange(len(j17)), positions=j17[None, :, 0, :2], valid=ok[None], agent_ids=[name],
                  pose3d=j17[None], skeleton3d="h36m_17", fps=SOURCE_FPS, name=name)


def _subjects(options: dict, key: str) -> tuple[str, ...]:
    value = options.get(key)
    if value is None:
        return SPLIT[key]
    out = tuple(s.strip() for s in value.split(",") if s.strip())
    for s in out:
        if not re.fullmatch(r"S\d+", s):
            raise DataError(f"--data-opt {key}={value}: expected subjects like S1,S5")
    return out


def _load(path: str, options: dict) -> Dataset:
    source = options.get("source", "auto").lower()
    if source not in ("auto", "expmap", "cdf"):
        raise DataError(f"--data-opt source={source}: expected auto, expmap or cdf")
    root_mode = options.get("root", "auto").lower()
    if root_mode not in ("auto", "absolute", "delta"):
        raise DataError(f"--data-opt root={root_mode}: expected auto, absolute or delta")
    acts = {a.strip().lower() for a in options.get("activities", ",".join(ACTIVITIES)).split(",") if a.strip()}
    unknown = sorted(acts - set(ACTIVITIES))
    if unknown:
        raise DataError(f"--data-opt activities: unknown {', '.join(unknown)}; expected some of {', '.join(ACTIVITIES)}")
    stride = number(options, "stride", 1, int, minimum=1)
    split_of = {}
    for split in ("train", "val", "test"):
        for s in _subjects(options, split):
            if s in split_of:  # one subject in two splits is a leak
                raise DataError(f"--data-opt {split}: subject {s} is also in {split_of[s]}; expected each subject "
                                f"in one split")
            split_of[s] = split
    problems = Problems(skip_bad_option(options))
    source, files = discover(path, source, acts)
    splits: dict[str, list] = {"train": [], "val": [], "test": []}
    modes = []
    for subj, act, p in files:
        split = split_of.get(subj)
        if split is None:
            continue
        name = f"{subj}/{p.stem.replace(' ', '_')}"
        if source == "expmap":
            ch, lines = read_expmap(p, problems)
            if len(ch) == 0:
                continue
            mode = root_mode if root_mode != "auto" else ("absolute" if root_is_absolute(ch) else "delta")
            modes.append(mode)
            root = integrate_root_deltas(ch) if mode == "delta" else (None, None)
            with np.errstate(over="ignore", invalid="ignore"):
                joints = forward_kinematics(ch, *root) @ Y_UP_TO_Z_UP.T / 1000.0
            fits = within(joints).all((1, 2))
            if not fits.all():
                problems.bad(f"{p}:{lines[int(np.flatnonzero(~fits)[0])]}", f"joint positions beyond 1e5 m "
                             f"(root {mode}); expected millimetres of a plausible size", "out of range")
                continue
        else:
            joints = read_cdf(p, problems) / 1000.0
        splits[split].extend(tracks_to_scenes(joints_to_tracks(joints, name), PROTOCOL, NAME, stride=stride))
    if not any(splits.values()):
        raise DataError(f"{path}: the Human3.6M files yield no scene: none of subjects "
                        f"{', '.join(sorted(split_of))} has a walking sequence of {PROTOCOL.seq_len / PROTOCOL.fps:.1f} s")
    desc = f"Human3.6M walking ({source}"
    if modes:
        desc += ", root " + "/".join(sorted(set(modes)))
    desc += f"): {sum(map(len, splits.values()))} scenes, 3D pose h36m_17, one person per scene"
    warning = problems.report(NAME)
    return Dataset(name=NAME, protocol=PROTOCOL, train=splits["train"], val=splits["val"], test=splits["test"],
                   description=with_warning(desc, warning))


def load(path: Optional[str], options: dict) -> Dataset:
    if not path:
        raise DataError("h36m needs a path: --data h36m:PATH (the exp-map dataset folder or the H3.6M root)")
    src = options.get("source", "auto").lower()
    acts = {a.strip().lower() for a in options.get("activities", ",".join(ACTIVITIES)).split(",") if a.strip()}
    try:
        _, files = discover(path, src if src in ("auto", "expmap", "cdf") else "auto", acts & set(ACTIVITIES) or set(ACTIVITIES))
        paths = [p for _, _, p in files]
    except DataError:
        return _load(path, options)  # raises the same error with the options checked
    return cached_load(NAME, paths, options, lambda: _load(path, options), version=VERSION)


SPEC = DatasetSpec(
    name=NAME,
    load=load,
    protocol=PROTOCOL,
    description="Human3.6M walking / walkingtogether / walkingdog from the exp-map text export "
                "(S<k>/walking_1.txt) or the official D3_Positions .cdf; 17 joints; "
                "train S1,S5,S6,S7,S8 / val S11 / test S9; 50 -> 2.5 fps, 9 + 12",
    needs_path=True,
    options=OPTIONS,
    pose=("3d",),
)
