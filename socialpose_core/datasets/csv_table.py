"""Users' own tables (CSV, TSV, whitespace): frame or time, agent id, x, y, optional keypoints.

The columns are named by a small mapping: ``columns=FRAME,ID,X,Y`` gives the four header names
(or 0-based indices for a table without header) that hold the frame number (or the time in
seconds with ``time=true``), the agent id and the position. Optional: ``class=COL``
(pedestrian/cyclist or 0/1), ``pose3d=PATTERN`` with ``skeleton3d=NAME`` (pattern such as
``j{i}_{c}`` expands to ``j0_x, j0_y, j0_z, ...``; ``{name}`` gives the skeleton's joint names),
``pose2d=PATTERN`` with ``skeleton2d=NAME``. Empty cells and ``nan`` in keypoint columns are
missing joints; in frame, id, x, y columns they are bad rows.

Rows are placed on a frame grid of step ``frame_step`` (default: the most common difference
between an agent's consecutive frames, so that a stray row off the grid is named, not a halved step), read at ``fps`` (frames per second of the source, i.e. of one frame step:
default 2.5), resampled to the protocol's fps and cut into windows of ``obs + pred`` steps.
Splits are contiguous blocks of time (``split=0.8,0.1,0.1``; windows never cross a block), so
train and test windows never overlap. A table that yields no scene raises an error saying why
(too short, gaps, frame step).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Optional

import numpy as np

from socialpose_core.datasets import DataError, DatasetSpec, option_bool, option_number
from socialpose_core.datasets.cache import Problems, cached_load, read_lines, skip_bad_option, with_warning
from socialpose_core.datasets.tracks import Tracks, tracks_to_scenes
from socialpose_core.scene import CYCLIST, MAX_COORD, MAX_FPS, MAX_STEPS, PEDESTRIAN, Dataset, Protocol

CLASS_NAMES = {"pedestrian": PEDESTRIAN, "ped": PEDESTRIAN, "0": PEDESTRIAN, "cyclist": CYCLIST, "bike": CYCLIST,
               "biker": CYCLIST, "1": CYCLIST}

OPTIONS = {
    "columns": "the frame (or time), id, x and y columns, by header name or 0-based index (default frame,id,x,y)",
    "time": "the first of those columns is time in seconds, not a frame number (default false)",
    "header": "the first row is a header: true, false or auto (default auto)",
    "delimiter": "field separator: ',', 'tab', ';', 'space' or auto (default auto)",
    "fps": "frames per second of one frame step of the table (default 2.5; ignored with time=true)",
    "frame_step": "frame numbers between consecutive samples (default: the most common step of an agent's frames)",
    "obs": "observed steps (default 8)",
    "pred": "predicted steps (default 12)",
    "protocol_fps": "fps of the windows; the table is resampled to it (default: the table's fps)",
    "units": "m or px (default m)",
    "stride": "steps between window starts (default 1)",
    "neighbour_radius": "only neighbours within this distance at the last observed step (default: all)",
    "class": "column of the agent class (pedestrian/cyclist or 0/1)",
    "pose3d": "pattern of 3D keypoint columns, e.g. j{i}_{c} or {name}_{c}",
    "skeleton3d": "skeleton of the 3D keypoints (a registered name, e.g. h36m_17)",
    "pose2d": "pattern of 2D keypoint columns, e.g. kp{i}_{c}",
    "skeleton2d": "skeleton of the 2D keypoints (e.g. coco_17)",
    "split": "train,val,test shares of the time line (default 0.8,0.1,0.1)",
    "skip_bad": "skip bad rows, reporting how many (default false)",
    "cache": "use the safetensors cache (default true)",
}


MAX_GRID_CELLS = 2e7  # agents x frame-grid steps of one recording


def rows_to_tracks(frames: np.ndarray, ids: list, xy: np.ndarray, *, name: str, fps: float, problems: Problems,
                   where: list[str], frame_step: Optional[float] = None, classes: Optional[np.ndarray] = None,
                   pose3d=None, skeleton3d=None, pose2d=None, skeleton2d=None, pose2d_scale: float = 1.0) -> Tracks:
    """Tracks on the frame grid from table rows (frame, id, x, y per row; optional per-row pose).

    A row whose frame is off the grid ``f0 + k * frame_step``, that repeats an (id, frame), or
    whose position is not finite or beyond ``MAX_COORD``, is bad input (``where[i]`` names it)."""
    frames = np.asarray(frames, dtype=np.float64)
    if len(frames) == 0:
        raise DataError(f"{name}: no rows")
    if frame_step is not None and not (math.isfinite(frame_step) and frame_step > 0):
        raise DataError(f"{name}: frame step {frame_step}; expected a number > 0")
    keep = np.ones(len(frames), dtype=bool)
    with np.errstate(invalid="ignore"):
        far = ~(np.isfinite(frames) & (np.abs(xy) <= MAX_COORD).all(-1))
    for i in np.flatnonzero(far):
        problems.bad(where[i], f"frame {frames[i]:g} at position ({xy[i, 0]:g}, {xy[i, 1]:g}); expected finite numbers, "
                     f"coordinates within ±{MAX_COORD:g}", "frame or position not finite")
        keep[i] = False
    uniq = np.unique(frames[keep])
    if not len(uniq):
        raise DataError(f"{name}: no usable row")
    if frame_step is None:
        frame_step = usual_step(frames[keep], [a for a, k in zip(ids, keep) if k])
    f0 = uniq[0]
    with np.errstate(invalid="ignore", over="ignore"):
        k = (frames - f0) / frame_step
    kr = np.where(keep, np.round(k), 0.0)
    for i in np.flatnonzero(keep & ~(np.abs(k - kr) <= 1e-6)):
        problems.bad(where[i], f"frame {frames[i]:g} is off the frame step {frame_step:g} (frames start at {f0:g}); "
                     "expected frames on one grid (set frame_step)", "frame off the frame step")
        keep[i] = False
    agent_keys = {}
    col = np.zeros(len(frames), dtype=np.int64)
    for i, a in enumerate(ids):
        col[i] = agent_keys.setdefault(a, len(agent_keys))
    t = int(min(kr[keep].max(), MAX_GRID_CELLS)) + 1 if keep.any() else 1
    n = len(agent_keys)
    if n * t > MAX_GRID_CELLS:  # a wrong frame number (1e308, a timestamp in another unit) would allocate it all
        last = int(np.flatnonzero(keep)[np.argmax(kr[keep])])
        raise DataError(f"{where[last]}: frame {frames[last]:g} puts {n} agents on a grid of {t} steps of {frame_step:g} "
                        f"(from frame {f0:g}); expected at most {MAX_GRID_CELLS:g} agent-steps (a wrong frame number?)")
    positions = np.zeros((n, t, 2), np.float32)
    valid = np.zeros((n, t), bool)
    first = np.full((n, t), -1, np.int64)  # the row that holds each (agent, step)
    idx = np.flatnonzero(keep)
    kk = kr[idx].astype(np.int64)
    for i, ki in zip(idx, kk):
        j = first[col[i], ki]
        if j >= 0:
            problems.bad(where[i], f"agent {ids[i]!r} has a second row at frame {frames[i]:g} (the first is line "
                         f"{where[j].rsplit(':', 1)[-1]}); expected one row per agent and frame", "duplicated agent and frame")
            keep[i] = False
        else:
            first[col[i], ki] = i
    idx = np.flatnonzero(keep)
    kk = kr[idx].astype(np.int64)
    positions[col[idx], kk] = xy[idx]
    valid[col[idx], kk] = True
    agent_class = np.zeros(n, np.int64)
    if classes is not None:
        agent_class[col[idx]] = classes[idx]
    kw = {}
    for kind, pose, skel in (("3d", pose3d, skeleton3d), ("2d", pose2d, skeleton2d)):
        if pose is None:
            continue
        arr = np.full((n, t) + pose.shape[1:], np.nan, np.float32)
        arr[col[idx], kk] = pose[idx]
        kw[f"pose{kind}"] = arr
        kw[f"skeleton{kind}"] = skel
    return Tracks(frames=f0 + np.arange(t) * frame_step, positions=positions, valid=valid,
                  agent_ids=list(agent_keys), agent_class=agent_class, fps=fps, name=name,
                  pose2d_scale=pose2d_scale, **kw)


def usual_step(frames: np.ndarray, ids: list) -> float:
    """The most common difference between an agent's consecutive frames (the smallest of equals).

    Not the smallest difference of any two frames: one stray row at frame 3 of a table sampled
    every 2 frames would halve the step, so that every track has gaps and, where scenes still fit,
    the time scale doubles; with the usual step that row is off the grid and named."""
    codes = {a: i for i, a in enumerate(dict.fromkeys(ids))}
    agent = np.array([codes[a] for a in ids], dtype=np.int64)
    order = np.lexsort((frames, agent))
    f, a = frames[order], agent[order]
    d = np.diff(f)[np.diff(a) == 0]
    d = np.round(d[d > 0], 9)  # time columns in seconds: 0.4 and 0.39999999 are one step
    if not len(d):
        u = np.diff(np.unique(frames))
        return float(u.min()) if len(u) else 1.0
    values, counts = np.unique(d, return_counts=True)
    return float(values[np.argmax(counts)])


def explain_no_scenes(tracks: Tracks, protocol: Protocol, source: str) -> str:
    """Why a table yields no window: too short, gaps, or a frame step that does not fit."""
    from socialpose_core.datasets.tracks import resample

    r = resample(tracks, protocol.fps)
    need = protocol.seq_len
    best, gaps = 0, 0
    for v in r.valid:
        run = longest = 0
        for x in v:
            run = run + 1 if x else 0
            longest = max(longest, run)
        best = max(best, longest)
        on = np.flatnonzero(v)
        if len(on):
            gaps += int((~v[on[0]:on[-1] + 1]).sum() > 0)
    dur = need / protocol.fps
    parts = [f"{source}: no scene of {protocol.seq_len} steps ({protocol.describe()}, {dur:g} s)"]
    parts.append(f"the longest gap-free track has {best} steps at {protocol.fps:g} fps "
                 f"({tracks.num_agents} agents, {tracks.num_frames} frames at {tracks.fps:g} fps)")
    if r.num_frames < need:
        parts.append(f"the recording is too short: {r.num_frames} steps")
    if gaps:
        parts.append(f"{gaps} agent(s) have gaps (missing frames) that cut their tracks")
    if tracks.fps != protocol.fps and best < need:
        parts.append("check fps / frame_step: the table's frame step sets its time scale")
    return "; ".join(parts)


DELIMITERS = {"tab": "\t", "space": None, "comma": ",", "semicolon": ";"}


def table_options(options: dict) -> dict:
    """The csv reader's options, each checked (one DataError naming the option); ``load`` runs this
    before the cache is consulted."""
    from socialpose_core.skeletons import get_skeleton

    value = options.get("delimiter", "auto")
    if value != "auto" and value not in DELIMITERS and (len(value) != 1 or value in '"\r\n' or value.isalnum()):
        raise DataError(f"--data-opt delimiter={value}: expected one character (not a letter, digit or quote), "
                        f"or {', '.join(DELIMITERS)} or auto")
    cols = [c.strip() for c in options.get("columns", "frame,id,x,y").split(",")]
    if len(cols) != 4 or not all(cols) or len(set(cols)) != 4:
        raise DataError(f"--data-opt columns={options.get('columns')}: expected four different columns: "
                        "frame (or time), id, x, y")
    header = options.get("header", "auto")
    out = {
        "delimiter": value, "columns": cols, "header": header if header == "auto" else option_bool(options, "header", True),
        "time": option_bool(options, "time", False),
        "fps": option_number(options, "fps", 2.5, float, low=0, low_open=True, high=MAX_FPS),
        "frame_step": option_number(options, "frame_step", None, float, low=0, low_open=True),
        "protocol_fps": option_number(options, "protocol_fps", None, float, low=0, low_open=True, high=MAX_FPS),
        "obs": option_number(options, "obs", 8, low=1, high=MAX_STEPS),
        "pred": option_number(options, "pred", 12, low=1, high=MAX_STEPS),
        "stride": option_number(options, "stride", 1, low=1),
        "neighbour_radius": option_number(options, "neighbour_radius", None, float, low=0),
        "units": options.get("units", "m"), "shares": _shares(options), "class": options.get("class"), "pose": {},
    }
    if out["units"] not in ("m", "px"):
        raise DataError(f"--data-opt units={out['units']}: expected m or px")
    for kind, comps in (("3d", "xyz"), ("2d", "xy")):
        pattern = options.get(f"pose{kind}")
        if not pattern:
            continue
        skel_name = options.get(f"skeleton{kind}")
        if not skel_name:
            raise DataError(f"--data-opt pose{kind}={pattern}: also name its skeleton with skeleton{kind}=NAME")
        try:
            skel = get_skeleton(skel_name)
        except KeyError as e:
            raise DataError(f"--data-opt skeleton{kind}={skel_name}: {e.args[0]}") from None
        try:
            names = [[pattern.format(i=j, c=c, name=skel.joints[j]) for c in comps] for j in range(skel.num_joints)]
        except (KeyError, IndexError, ValueError, AttributeError) as e:
            raise DataError(f"--data-opt pose{kind}={pattern}: expected a pattern with {{i}} (joint index) or {{name}} "
                            f"(joint name) and {{c}} (x, y, z), e.g. j{{i}}_{{c}} ({type(e).__name__}: {e})") from None
        if len({n for row in names for n in row}) != skel.num_joints * len(comps):
            raise DataError(f"--data-opt pose{kind}={pattern}: expected {{i}} or {{name}}, and {{c}}, in the pattern "
                            "(it names the same column for several joints or axes)")
        out["pose"][kind] = (names, skel_name)
    return out


def _delimiter(value: str, first_line: str) -> Optional[str]:
    if value != "auto":
        return DELIMITERS.get(value, value)
    for d in ("\t", ",", ";"):
        if d in first_line:
            return d
    return None  # whitespace


def _split_line(line: str, delim: Optional[str]) -> list[str]:
    if delim is None:
        return line.split()
    # a list of one line, not a StringIO: a stray carriage return inside the row must be an error
    # (csv.Error), not the end of the record that silently drops the rest of the row
    return [c.strip() for c in next(csv.reader([line], delimiter=delim))] if line else []


def _float(text: str) -> float:
    t = text.strip().lower()
    if t in ("", "nan", "null", "none", "na"):
        return math.nan
    return float(t)


def _cell(text: str, column: str, limit: Optional[float], missing_ok: bool = False) -> tuple[float, str]:
    """(value, '') or (nan, what is wrong): a number, finite, within ``limit``; empty/NaN only if ``missing_ok``."""
    try:
        value = _float(text)
    except ValueError:
        return math.nan, f"column {column} is {text!r}; expected a number"
    if math.isnan(value):
        return (value, "") if missing_ok else (value, f"column {column} is {text!r}; expected a number, not empty or NaN")
    if not math.isfinite(value) or (limit is not None and abs(value) > limit):
        expected = f"a coordinate within ±{limit:g}" if limit is not None else "a finite number"
        return math.nan, f"column {column} is {text!r}; expected {expected}"
    return value, ""


def read_table(path: Path, options: dict, problems: Problems) -> Tracks:
    opts = table_options(options)
    lines = [(i + 1, ln) for i, ln in enumerate(read_lines(path, "a table of frame, id, x, y rows"))
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise DataError(f"{path}: the table is empty")
    delim = _delimiter(opts["delimiter"], lines[0][1])
    cols = opts["columns"]
    try:
        first = _split_line(lines[0][1], delim)
    except csv.Error as e:
        raise DataError(f"{path}:{lines[0][0]}: cannot split the first row ({e})") from None
    if opts["header"] == "auto":
        try:
            [float(c) for c in first[:1]]
            has_header = not all(c.isdigit() for c in cols) and any(c in first for c in cols)
        except ValueError:
            has_header = True
    else:
        has_header = opts["header"]
    header = first if has_header else [str(i) for i in range(len(first))]
    body = lines[1:] if has_header else lines

    def col_index(name: str, what: str) -> int:
        if name in header:
            return header.index(name)
        if name.isdigit() and int(name) < len(header):
            return int(name)
        raise DataError(f"{path}: no column {name!r} for {what}; the table's columns are {header}")

    ci = [col_index(c, w) for c, w in zip(cols, ("frame", "id", "x", "y"))]
    names = [f"{header[c]!r} ({role})" for c, role in zip(ci, ("frame", "id", "x", "y"))]
    class_col = col_index(opts["class"], "class") if opts["class"] else None
    pose_cols = {kind: (np.array([[col_index(n, f"{kind} joint {j}") for n in row] for j, row in enumerate(rows)]), skel)
                 for kind, (rows, skel) in opts["pose"].items()}
    frames, ids, xy, where, classes = [], [], [], [], []
    poses = {k: [] for k in pose_cols}
    ncol = len(header)
    for lineno, line in body:
        w = f"{path}:{lineno}"
        try:
            cells = _split_line(line, delim)
        except csv.Error as e:
            problems.bad(w, f"cannot split the row ({e})", "unreadable row")
            continue
        if len(cells) != ncol:
            problems.bad(w, f"{len(cells)} fields; expected {ncol} ({', '.join(header)})", "row with a wrong field count")
            continue
        f, bad = _cell(cells[ci[0]], names[0], None)
        if not bad:
            x, bad = _cell(cells[ci[2]], names[2], MAX_COORD)
        if not bad:
            y, bad = _cell(cells[ci[3]], names[3], MAX_COORD)
        if bad:
            problems.bad(w, bad, "frame, x or y not a finite number")
            continue
        agent = cells[ci[1]].strip()
        if not agent:
            problems.bad(w, f"column {names[1]} is empty; expected an agent id", "empty agent id")
            continue
        row_pose = {}
        for kind, (idx, _) in pose_cols.items():
            values = np.empty(idx.shape, np.float32)
            for j, jc in enumerate(idx):
                for k, c in enumerate(jc):
                    values[j, k], bad = _cell(cells[c], repr(header[c]), MAX_COORD, missing_ok=True)
                    if bad:
                        break
                if bad:
                    break
            if bad:
                break
            row_pose[kind] = values
        if bad:
            problems.bad(w, bad + " (empty or nan for a missing joint)", "keypoint not a number")
            continue
        if class_col is not None:
            c = cells[class_col].strip().lower()
            if c not in CLASS_NAMES:
                problems.bad(w, f"class {cells[class_col]!r}; expected pedestrian or cyclist (0 or 1)", "unknown class")
                continue
            classes.append(CLASS_NAMES[c])
        frames.append(f)
        ids.append(agent)
        xy.append((x, y))
        where.append(w)
        for k, v in row_pose.items():
            poses[k].append(v)
    if not frames:
        raise DataError(f"{path}: no usable row")
    fps, step = opts["fps"], opts["frame_step"]
    frames_arr = np.asarray(frames)
    if opts["time"]:
        if step is None:
            step = usual_step(frames_arr, ids)
        fps = 1.0 / step
        if not fps <= MAX_FPS:
            raise DataError(f"{path}: time steps of {step:g} s are {fps:g} fps; expected at most {MAX_FPS:g} "
                            "(is the time column in seconds? frame_step sets the step)")
    kw = {}
    for kind, (idx, skel_name) in pose_cols.items():
        kw[f"pose{kind}"] = np.stack(poses[kind])
        kw[f"skeleton{kind}"] = skel_name
    return rows_to_tracks(frames_arr, ids, np.asarray(xy, np.float32), name=path.stem, fps=fps, problems=problems,
                          where=where, frame_step=step, classes=np.asarray(classes) if classes else None, **kw)


def _shares(options: dict) -> tuple[float, float, float]:
    text = options.get("split", "0.8,0.1,0.1")
    try:
        parts = [float(v) for v in text.split(",")]
    except ValueError:
        parts = []
    if len(parts) != 3 or not all(math.isfinite(p) and p >= 0 for p in parts) or sum(parts) <= 0:
        raise DataError(f"--data-opt split={text}: expected three shares train,val,test such as 0.8,0.1,0.1")
    s = sum(parts)
    return tuple(p / s for p in parts)


def _block(tracks: Tracks, a: int, b: int, tag: str) -> Tracks:
    sl = slice(a, b)
    kw = {}
    for kind in ("3d", "2d"):
        p = getattr(tracks, f"pose{kind}")
        kw[f"pose{kind}"] = None if p is None else p[:, sl]
        kw[f"joint_valid{kind}"] = None if p is None else getattr(tracks, f"joint_valid{kind}")[:, sl]
    return Tracks(frames=tracks.frames[sl], positions=tracks.positions[:, sl], valid=tracks.valid[:, sl],
                  agent_ids=tracks.agent_ids, agent_class=tracks.agent_class, skeleton3d=tracks.skeleton3d,
                  skeleton2d=tracks.skeleton2d, fps=tracks.fps, name=tracks.name, pose2d_scale=tracks.pose2d_scale,
                  pose3d_local=tracks.pose3d_local, pose2d_local=tracks.pose2d_local, **kw)


def time_split(tracks: Tracks, shares: tuple[float, float, float]) -> dict[str, Tracks]:
    t = tracks.num_frames
    a = int(round(shares[0] * t))
    b = int(round((shares[0] + shares[1]) * t))
    return {"train": _block(tracks, 0, a, "train"), "val": _block(tracks, a, b, "val"), "test": _block(tracks, b, t, "test")}


def _table_files(root: Path) -> list[Path]:
    if root.is_file():
        return [root]
    files = sorted(p for p in root.iterdir() if p.is_file() and p.suffix.lower() in (".csv", ".tsv", ".txt"))
    if not files:
        raise DataError(f"{root}: no .csv, .tsv or .txt table")
    return files


def load(path, options: dict) -> Dataset:
    options = dict(options or {})
    root = Path(path)
    files = _table_files(root)
    opts = table_options(options)  # checked before the cache is consulted

    def loader() -> Dataset:
        problems = Problems(skip_bad_option(options))
        splits = {"train": [], "val": [], "test": []}
        protocol = None
        reasons = []
        for f in files:
            tracks = read_table(f, options, problems)
            protocol = Protocol(opts["obs"], opts["pred"], opts["protocol_fps"] or tracks.fps, opts["units"])
            before = sum(len(v) for v in splits.values())
            for split, block in time_split(tracks, opts["shares"]).items():
                splits[split] += tracks_to_scenes(block, protocol, "csv", stride=opts["stride"],
                                                  neighbour_radius=opts["neighbour_radius"])
            if sum(len(v) for v in splits.values()) == before:
                reasons.append(explain_no_scenes(tracks, protocol, str(f)))
        if not any(splits.values()):
            raise DataError(" | ".join(reasons))
        warning = problems.report("csv")
        return Dataset(name="csv", protocol=protocol, train=splits["train"], val=splits["val"], test=splits["test"],
                       description=with_warning(f"table(s) from {root}", warning))

    return cached_load("csv", files, options, loader)


SPEC = DatasetSpec(
    name="csv",
    load=load,
    protocol=Protocol(8, 12, 2.5),
    description="your own tables: frame (or time), agent id, x, y and optional keypoint columns",
    needs_path=True,
    options=OPTIONS,
    pose=("3d", "2d"),
)
