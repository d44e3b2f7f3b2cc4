"""ACTEV / VIRAT in pixel space, in the layout Next's preprocessing prepares (Liang et al. CVPR 2019,
google/next-prediction, ``NOTES.md`` "Prepared Data").

Files read, under ``next-data/final_annos/actev_annos/`` (the path given, or a folder holding the
same sub-folders):

- trajectories: ``virat_2.5fps_resized_allfeature/{train,val,test}/<video>.txt`` (also accepted
  under the name ``traj_2.5fps/``): one row per person and frame, ``frame_num person_id X Y``
  separated by white space, the frame number 0-indexed in the 30 fps video and stepping by 12
  (2.5 fps), X, Y in pixels of the 1920x1080 frame (Next resizes scene 0002's videos to it);
- keypoints: ``anno_kp/{train,val,test}/<video>.p`` (or ``anno_kp/<video>.p``): a pickle of a
  dict ``"{frame_num}_{person_id}" -> [17, 3]`` rows ``X Y logit`` in the 17-keypoint order of
  Detectron (COCO, ``coco_17``), logit 0..6 (AlphaPose). The pickles were written by Python 2;
  they are read with ``socialpose_core.restricted_pickle`` (builtins and numpy arrays only,
  latin-1 for Python 2 byte strings), never with ``pickle.load``.

The official ActEV splits are the folders. Windows of 8 + 12 steps at 2.5 fps in pixels
(``Protocol(units="px")``); every person fully tracked over a window is a primary, with the
people of the frame as neighbours. No Trajnet++ categorisation (its thresholds are metres).
2D pose is pelvis-relative (hips' midpoint) pixels, divided by the median keypoint height of a
person in pixels (``pose2d_scale``). Next reports ADE / FDE in pixels for the single
prediction (Top-1, k = 1) and for the best of 20 samples (minADE_20 / minFDE_20); the paper's
Table 9 uses both.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Optional

import numpy as np

from socialpose_core import restricted_pickle
from socialpose_core.datasets import DataError, DatasetSpec
from socialpose_core.datasets.cache import Problems, cached_load, skip_bad_option, with_warning
from socialpose_core.datasets.reader_checks import (EXACT_INT, PIXEL_LIMIT, number, read_text, split_where,
                                                    text_lines, within)
from socialpose_core.datasets.tracks import Tracks, tracks_to_scenes
from socialpose_core.scene import Dataset, Protocol

NAME = "actev"
VERSION = "2"  # 2: refused pickles skippable, values beyond float32 and ids beyond 2**53 refused
PROTOCOL = Protocol(obs_len=8, pred_len=12, fps=2.5, units="px")
TRAJ_DIRS = ("virat_2.5fps_resized_allfeature", "traj_2.5fps")
SPLITS = ("train", "val", "test")
MAX_GRID_CELLS = 5e6  # people x 2.5 fps steps of one video (real ones: about 1e5)

OPTIONS = {
    "frame_step": "video frames between two 2.5 fps rows: auto (default, the commonest step; Next's is 12)",
    "min_score": "keypoints with a logit below this are missing (default 0: all kept)",
    "pose": "true (default): read anno_kp keypoints; false: trajectories only",
    "stride": "window stride in 2.5 fps steps (default 1)",
    "skip_bad": "true: skip malformed rows / keypoints and report how many (default false)",
    "cache": "false: do not read or write the safetensors cache (default true)",
}


def find_layout(path: str) -> tuple[Path, dict[str, list[Path]], Optional[Path]]:
    p = Path(path)
    for base in (p, p / "final_annos" / "actev_annos", p / "actev_annos"):
        for name in TRAJ_DIRS:
            d = base / name
            if d.is_dir():
                files = {s: sorted((d / s).glob("*.txt")) for s in SPLITS if (d / s).is_dir()}
                files = {k: v for k, v in files.items() if v}
                if files:
                    kp = base / "anno_kp"
                    return d, files, kp if kp.is_dir() else None
    raise DataError(f"{path}: no Next trajectory folder; expected virat_2.5fps_resized_allfeature/{{train,val,test}}/"
                    f"<video>.txt (rows 'frame_num person_id X Y') and anno_kp/{{train,val,test}}/<video>.p")


def read_traj(path: Path, problems: Problems) -> np.ndarray:
    rows, seen = [], {}
    try:
        lines = text_lines(read_text(path, "rows 'frame_num person_id X Y'"))
    except DataError as e:
        problems.bad(*split_where(str(e), path), "not UTF-8 text")
        return np.zeros((0, 4))
    if not any(line.strip() for line in lines):
        problems.bad(str(path), "empty file; expected rows 'frame_num person_id X Y'", "empty file")
    for n, line in enumerate(lines, 1):
        parts = line.split()
        if not parts:
            continue
        where = f"{path}:{n}"
        if len(parts) != 4:
            problems.bad(where, f"expected 4 fields 'frame_num person_id X Y', got {len(parts)}", "wrong field count")
            continue
        try:
            fr, pid, x, y = (float(v) for v in parts)
        except ValueError:
            problems.bad(where, f"expected numbers 'frame_num person_id X Y', got {line.strip()!r}", "non-numeric")
            continue
        ok = (np.isfinite(fr), np.isfinite(pid), within(x, PIXEL_LIMIT), within(y, PIXEL_LIMIT))
        if not all(ok):
            i = ok.index(False)
            problems.bad(where, f"{('frame_num', 'person_id', 'X', 'Y')[i]} is {parts[i]}; expected finite "
                                f"'frame_num person_id X Y' with pixels |X|, |Y| <= 4e5", "NaN or out of range")
            continue
        if fr != int(fr) or pid != int(pid) or abs(fr) > EXACT_INT or abs(pid) > EXACT_INT:
            problems.bad(where, f"frame_num {parts[0]}, person_id {parts[1]}; expected integers of at most "
                                f"2**53", "non-integer id")
            continue
        if (int(fr), int(pid)) in seen:
            problems.bad(where, f"person {int(pid)} at frame {int(fr)} again (first at line "
                                f"{seen[int(fr), int(pid)]}); expected one row per person and frame",
                         "repeated person and frame")
            continue
        seen[int(fr), int(pid)] = n
        rows.append((int(fr), int(pid), x, y))
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4)


def kp_file(kp_dir: Optional[Path], split: str, video: str) -> Optional[Path]:
    if kp_dir is None:
        return None
    for cand in (kp_dir / split / f"{video}.p", kp_dir / f"{video}.p", kp_dir / split / f"{video}.pkl"):
        if cand.exists():
            return cand
    return None


def read_kp(path: Path, problems: Problems) -> dict[tuple[int, int], np.ndarray]:
    try:
        data = restricted_pickle.load_path(path, encoding="latin1")
    except restricted_pickle.RestrictedPickleError as e:  # refused or unreadable: a bad file like any other
        problems.bad(*split_where(str(e), path), "unreadable keypoint pickle")
        return {}
    if not isinstance(data, dict):
        problems.bad(str(path), f"expected a pickled dict '{{frame}}_{{person}}' -> [17, 3], got {type(data).__name__}",
                     "not a dict")
        return {}
    out = {}
    for key, value in data.items():
        k = key.decode("latin1") if isinstance(key, bytes) else str(key)
        fr, sep, pid = k.partition("_")
        where = f"{path}: key {k!r}"
        if not sep or not fr.lstrip("-").isdigit() or not pid.lstrip("-").isdigit():
            problems.bad(where, "expected keys '{frame_num}_{person_id}'", "bad key")
            continue
        try:
            arr = np.asarray(value)
            assert arr.dtype.kind in "biuf"  # not strings, objects or complex numbers
            arr = arr.astype(np.float64)
        except (TypeError, ValueError, AssertionError):
            problems.bad(where, "expected a [17, 3] array of real numbers 'X Y logit'", "not an array")
            continue
        if arr.shape != (17, 3):
            problems.bad(where, f"keypoints of shape {list(arr.shape)}; expected [17, 3] (COCO joints x 'X Y logit')",
                         "wrong joint count")
            continue
        if not (np.isfinite(arr).all() and within(arr[:, :2], PIXEL_LIMIT).all()):
            problems.bad(where, "NaN, inf or |x| > 4e5 in the keypoints; expected pixels and a logit", "NaN")
            continue
        out[(int(fr), int(pid))] = arr
    return out


def _frame_step(frames: np.ndarray, option) -> int:
    if option not in (None, "auto"):
        try:
            step = int(option)
        except ValueError:
            raise DataError(f"--data-opt frame_step={option}: expected auto or an integer") from None
        if step < 1:
            raise DataError(f"--data-opt frame_step={option}: expected an integer >= 1")
        return step
    u = np.unique(frames)
    d = np.diff(u)
    return int(Counter(d.tolist()).most_common(1)[0][0]) if len(d) else 12


def video_tracks(video: str, rows: np.ndarray, kps: Optional[dict], step_opt, min_score: float, where: Path):
    frames = rows[:, 0].astype(np.int64)
    step = _frame_step(frames, step_opt)
    f0 = int(frames.min())
    off = frames - f0
    on_grid = off % step == 0
    if not on_grid.all():
        raise DataError(f"{where}: frame {int(frames[~on_grid][0])} is not on the {step}-frame grid from frame {f0}; "
                        f"give --data-opt frame_step=...")
    col = off // step
    ids, pidx = np.unique(rows[:, 1].astype(np.int64), return_inverse=True)
    n, t = len(ids), int(col.max()) + 1
    if n * t > MAX_GRID_CELLS:  # one wrong frame number would allocate the whole gap
        raise DataError(f"{where}: frames {f0}..{int(frames.max())} for {n} people make {n * t:g} person-steps; "
                        f"expected at most {MAX_GRID_CELLS:g} (a wrong frame number?)")
    pos = np.full((n, t, 2), np.nan)
    pos[pidx, col] = rows[:, 2:4]
    kw = {}
    if kps is not None:
        pose = np.full((n, t, 17, 2), np.nan)
        jv = np.zeros((n, t, 17), bool)
        index = {int(p): a for a, p in enumerate(ids)}
        for (fr, pid), arr in kps.items():
            a = index.get(pid)
            c, r = divmod(fr - f0, step)
            if a is None or r or not 0 <= c < t:
                continue
            pose[a, c] = arr[:, :2]
            jv[a, c] = arr[:, 2] >= min_score
        kw = dict(pose2d=pose, joint_valid2d=jv, skeleton2d="coco_17")
    return Tracks(frames=f0 + np.arange(t) * step, positions=pos, valid=np.isfinite(pos).all(-1),
                  agent_ids=[int(i) for i in ids], fps=PROTOCOL.fps, name=video, **kw)


def _heights(tr: Tracks) -> np.ndarray:
    if tr.pose2d is None:
        return np.zeros(0)
    y = np.where(tr.joint_valid2d, tr.pose2d[..., 1], np.nan)
    ok = tr.joint_valid2d.sum(-1) >= 10
    with np.errstate(invalid="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            h = np.nanmax(y, -1) - np.nanmin(y, -1)
    h = h[ok]
    return h[np.isfinite(h) & (h > 1)]


def _load(path: str, options: dict) -> Dataset:
    from socialpose_core.datasets import option_bool

    _, files, kp_dir = find_layout(path)
    want_pose = option_bool(options, "pose", True)
    min_score = number(options, "min_score", 0.0, float)
    stride = number(options, "stride", 1, int, minimum=1)
    step_opt = options.get("frame_step", "auto")
    problems = Problems(skip_bad_option(options))
    parsed, heights, no_kp = [], [], 0
    for split, paths in files.items():
        for p in paths:
            rows = read_traj(p, problems)
            if len(rows) == 0:
                continue
            kps = None
            if want_pose:
                f = kp_file(kp_dir, split, p.stem)
                if f is None:
                    no_kp += 1
                    kps = {}
                else:
                    kps = read_kp(f, problems)
            tr = video_tracks(p.stem, rows, kps, step_opt, min_score, p)
            heights.append(_heights(tr))
            parsed.append((split, tr))
    if want_pose and no_kp == len(parsed):
        raise DataError(f"{path}: no anno_kp/<split>/<video>.p keypoint pickles found for the trajectory files; "
                        f"--data-opt pose=false reads the trajectories alone")
    h = np.concatenate(heights) if heights else np.zeros(0)
    scale = float(np.median(h)) if len(h) else 1.0
    splits: dict[str, list] = {s: [] for s in SPLITS}
    for split, tr in parsed:
        tr.pose2d_scale = scale
        splits[split].extend(tracks_to_scenes(tr, PROTOCOL, NAME, stride=stride, categorise=False))
    if not any(splits.values()):
        raise DataError(f"{path}: the ACTEV files yield no scene: no person is tracked for {PROTOCOL.seq_len} "
                        f"consecutive 2.5 fps rows")
    desc = (f"ACTEV / VIRAT (Next layout), pixels: {sum(map(len, splits.values()))} scenes"
            + (f", 2D pose coco_17, pose2d_scale {scale:.1f} px" if want_pose else ", no pose")
            + (f", {no_kp} video(s) without keypoints" if want_pose and no_kp else "")
            + "; report Top-1 (k=1) and best-of-20 (minADE_20 / minFDE_20) in pixels")
    return Dataset(name=NAME, protocol=PROTOCOL, train=splits["train"], val=splits["val"], test=splits["test"],
                   description=with_warning(desc, problems.report(NAME)))


def load(path: Optional[str], options: dict) -> Dataset:
    if not path:
        raise DataError("actev needs a path: --data actev:next-data/final_annos/actev_annos")
    _, files, kp_dir = find_layout(path)
    inputs = [p for ps in files.values() for p in ps]
    inputs += [f for s, ps in files.items() for p in ps if (f := kp_file(kp_dir, s, p.stem)) is not None]
    return cached_load(NAME, inputs, options, lambda: _load(path, options), version=VERSION)


SPEC = DatasetSpec(
    name=NAME,
    load=load,
    protocol=PROTOCOL,
    description="ACTEV / VIRAT in pixels, Next's prepared layout (virat_2.5fps_resized_allfeature/{split}/*.txt, "
                "anno_kp/{split}/*.p via the restricted unpickler), 2D COCO keypoints, 8 + 12 at 2.5 fps; "
                "metrics Top-1 and best-of-20 ADE/FDE in pixels",
    needs_path=True,
    options=OPTIONS,
    pose=("2d",),
)
