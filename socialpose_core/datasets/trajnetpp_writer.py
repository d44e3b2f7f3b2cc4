"""Prediction files that Trajnet++'s official evaluator scores unchanged.

The evaluator (trajnetplusplusbaselines ``evaluator/trajnet_evaluator.py``) pairs each prediction
file with the ground-truth file of the same name and its scenes by position; per scene it reads
the scene row and, per mode, track rows with ``prediction_number`` and ``scene_id`` at the
primary's predicted frames. Mode 0 gives ADE, FDE and the collisions, modes 0..2 the Top-3. Col-I
is scored only when a file gives, for every scene, exactly the neighbours the evaluator keeps
(those seen before the first predicted frame); a neighbour the model does not predict is
written as NaN (it never collides), as Trajnet++'s own writer does. Positions are written at full
precision (Trajnet++'s writer rounds to 2 decimals, which moves ADE by ~5e-5 and can flip a
collision at the 0.2 m threshold).

Ids, frames and neighbour order come from the Trajnet++ files the scenes were read from; each
file is parsed once per process and content version (path, size, mtime).
"""

from __future__ import annotations

import bisect
import json
import math
import os
from pathlib import Path
from typing import Iterable, Optional

import numpy as np

from socialpose_core.datasets import DataError
from socialpose_core.datasets.cache import read_lines

DEFAULT_FPS = 2.5  # a scene row without fps (trajnetpp.FPS)


class ReferenceScene:
    """One scene row of a reference file and what the writer needs of it."""

    def __init__(self, index, row, line, grid, agents, first_frame):
        self.index = index  # position in the file
        self.row = row  # the scene row as written
        self.line = line  # its text, for a ground-truth copy
        self.grid = grid  # the primary's frames in s..e, sorted (the reader's time grid)
        self.agents = agents  # pedestrian ids, primary first, neighbours in the reader's order
        self.first_frame = first_frame  # pedestrian key -> its first frame in s..e
        self.fps = float(row["fps"]) if row.get("fps") is not None else DEFAULT_FPS

    def frames(self, obs: int, pred: int, fps: float) -> list:
        """The predicted frames at ``fps`` (the file's own frames when fps is the file's)."""
        step = self.grid[1] - self.grid[0] if len(self.grid) > 1 else 1
        if abs(fps - self.fps) > 1e-9:  # resampled about the last observed step
            last, step = self.grid[obs - 1], step * self.fps / fps
            frames = [last + step * (k + 1) for k in range(pred)]
        else:
            known = self.grid[obs:obs + pred]
            frames = known + [self.grid[-1] + step * (k + 1) for k in range(pred - len(known))]
        return [_frame(f) for f in frames]

    def observed(self, first_predicted) -> list[int]:
        """Indices (into ``agents``) of the neighbours the evaluator keeps: first seen before the
        first predicted frame (trajnet_evaluator.py ``drop_post_obs``)."""
        return [a for a in range(1, len(self.agents)) if self.first_frame[str(self.agents[a])] < first_predicted]


class ReferenceFile:
    """A Trajnet++ file's scenes (in order) and its track lines by frame."""

    def __init__(self, path: Path):
        self.path = path
        lines = read_lines(path, "Trajnet++ ndjson")
        scene_rows, by_frame = [], {}
        for lineno, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
                if "scene" in obj:
                    row = obj["scene"]
                    float(row["s"]), float(row["e"]), row["id"], row["p"]
                    scene_rows.append((row, line))
                elif "track" in obj:
                    t = obj["track"]
                    by_frame.setdefault(float(t["f"]), []).append((t["p"], line))
            except (ValueError, KeyError, TypeError):
                raise DataError(f"{path}:{lineno}: expected a Trajnet++ scene row (id, p, s, e) or track row (f, p, x, y)"
                                "; read the file with the trajnetpp reader to see what is wrong") from None
        self.by_frame = by_frame
        self.frames = sorted(by_frame)
        self.scenes = [self._scene(i, row, line) for i, (row, line) in enumerate(scene_rows)]
        self.by_id = {str(s.row["id"]): s for s in self.scenes}

    def _scene(self, index, row, line) -> ReferenceScene:
        lo = bisect.bisect_left(self.frames, float(row["s"]))
        hi = bisect.bisect_right(self.frames, float(row["e"]))
        primary = str(row["p"])
        first: dict[str, float] = {}
        ids: dict[str, object] = {}
        grid = []
        for f in self.frames[lo:hi]:
            for p, _ in self.by_frame[f]:
                first.setdefault(str(p), f)
                ids.setdefault(str(p), p)
                if str(p) == primary:
                    grid.append(f)
        # neighbours as trajnetpp._Reader orders them: first row at a grid frame, file order within a frame
        order: dict[str, None] = {}
        for f in grid:
            for p, _ in self.by_frame[f]:
                if str(p) != primary:
                    order.setdefault(str(p))
        return ReferenceScene(index, row, line, grid, [row["p"]] + [ids[k] for k in order], first)

    def track_lines(self, scenes: list[ReferenceScene]) -> list[str]:
        """Every track line in the frames the scenes cover, once each, in frame order."""
        wanted = set()
        for s in scenes:
            lo = bisect.bisect_left(self.frames, float(s.row["s"]))
            hi = bisect.bisect_right(self.frames, float(s.row["e"]))
            wanted.update(self.frames[lo:hi])
        return [line for f in sorted(wanted) for _, line in self.by_frame[f]]


_PARSED: dict[tuple, ReferenceFile] = {}


def reference_file(path) -> ReferenceFile:
    """The parsed file, kept in memory per (path, size, mtime): a second call costs a ``stat``."""
    path = Path(path).resolve()
    st = path.stat()
    key = (str(path), st.st_size, st.st_mtime_ns)
    if key not in _PARSED:
        for old in [k for k in _PARSED if k[0] == key[0]]:
            del _PARSED[old]
        _PARSED[key] = ReferenceFile(path)
    return _PARSED[key]


def reference_scenes(reference, split: Optional[str] = None) -> dict[str, tuple[ReferenceFile, ReferenceScene]]:
    """Scene id as the reader names it (``stem/id``) -> (file, scene), over the files of ``split``
    (a split drawn from train is train's files; None: every file)."""
    from socialpose_core.datasets.trajnetpp import layout

    files = layout(Path(reference))
    if split is not None:
        paths = files.get(split) or files.get("train", [])
    else:
        paths = [p for fs in files.values() for p in fs]
    out = {}
    for p in paths:
        ref = reference_file(p)
        for scene in ref.scenes:
            out.setdefault(f"{p.stem}/{scene.row['id']}", (ref, scene))
    return out


def _frame(f):
    f = float(f)
    return int(f) if f.is_integer() else round(f, 9)


def _number(v: float):
    return float(v) if math.isfinite(v) else math.nan


def scene_lines(ref: ReferenceScene, traj: np.ndarray, logits: Optional[np.ndarray], predicted: np.ndarray,
                obs: int, pred: int, fps: float) -> list[str]:
    """The scene row and track rows of one scene.

    ``traj`` [N, K, T_pred, 2] in the scene's frame (agents in the reader's order), ``logits``
    [N, K] (None: modes already most likely first), ``predicted`` [N] the agents the model
    predicts. Each agent's modes are written by decreasing probability (stable on ties).
    """
    frames = ref.frames(obs, pred, fps)
    row = ref.row
    lines = [json.dumps({"scene": {"id": row["id"], "p": row["p"], "s": row["s"], "e": row["e"],
                                   "fps": row.get("fps", DEFAULT_FPS), "tag": row.get("tag", 0)}})]
    written = [0] + ref.observed(frames[0])
    n, k = traj.shape[:2]
    order = (np.argsort(-logits, axis=-1, kind="stable") if logits is not None
             else np.broadcast_to(np.arange(k), (n, k)))
    for rank in range(k):
        for a in written:
            ped = ref.agents[a]
            xy = traj[a, order[a, rank]] if predicted[a] else np.full((pred, 2), math.nan)
            for s in range(pred):
                lines.append(json.dumps({"track": {"f": frames[s], "p": ped, "x": _number(xy[s, 0]),
                                                   "y": _number(xy[s, 1]), "prediction_number": rank,
                                                   "scene_id": row["id"]}}))
    return lines


def _check_scene(ref_file: ReferenceFile, ref: ReferenceScene, scene_id: str, n_agents: int):
    if n_agents != len(ref.agents):
        raise DataError(f"{ref_file.path}: scene {ref.row['id']}: {len(ref.agents)} pedestrians in the file, "
                        f"{n_agents} in scene {scene_id}; expected the reference to be the file the scenes were read from")


def _resampled(ref_file: ReferenceFile, ref: ReferenceScene, fps: float) -> Optional[str]:
    """Why the evaluator cannot score this scene's file from these predictions, or None."""
    if abs(fps - ref.fps) <= 1e-9:
        return None
    return (f"{ref_file.path.name}: left out: its scenes are at {ref.fps:g} fps and were resampled to {fps:g} fps; "
            f"the Trajnet++ evaluator scores a file at its own rate: predict it alone with "
            f"--data trajnetpp:{ref_file.path} --data-opt fps={ref.fps:g}")


def _atomic_write(path: Path, lines: list[str]):
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def write_evaluator_files(pairs: Iterable, out_dir, reference, split: Optional[str] = None,
                          truth_dir=None) -> dict:
    """Write what ``trajnet_evaluator`` reads: one file per ground-truth file, named as it, with
    the predicted scenes in its order.

    ``pairs``: (batch, prediction) as ``engine.evaluate.predict_batches`` yields them (prediction
    in the original frame). ``reference``: the Trajnet++ file or folder the scenes were read from
    (``split``: which of its splits). The evaluator scores every scene of a ground-truth file;
    where only some were predicted (a split drawn from train), ``truth_dir`` gets the ground
    truth of those scenes (their scene rows and the track rows of their frames, as in the file).
    A file whose scenes were resampled to another fps is left out (the evaluator compares frames
    and would stop at it): ``skipped`` says which and how to predict it at its own rate.
    Returns {"files": [paths], "scenes": count, "partial": {file name: [predicted, in the file]},
    "truth": [paths], "skipped": {file name: one line saying why}}.
    """
    refs = reference_scenes(reference, split)
    per_file: dict[Path, tuple[ReferenceFile, dict[int, tuple[ReferenceScene, list[str]]]]] = {}
    skipped: dict[str, str] = {}
    for batch, prediction in pairs:
        traj = prediction.traj.detach().double().cpu().numpy()
        logits = prediction.mode_logits.detach().double().cpu().numpy()
        predicted = (prediction.pred_valid & batch.agent_valid).cpu().numpy()
        counts = batch.agent_valid.sum(1).cpu().numpy()
        for b, meta in enumerate(batch.meta):
            if meta.scene_id not in refs:
                raise DataError(f"scene {meta.scene_id}: not in {reference}; expected the Trajnet++ file or folder "
                                "the scenes were read from")
            ref_file, ref = refs[meta.scene_id]
            proto = meta.protocol
            n = int(counts[b])
            _check_scene(ref_file, ref, meta.scene_id, n)
            why = _resampled(ref_file, ref, proto.fps)
            if why:
                skipped[ref_file.path.name] = why
                continue
            lines = scene_lines(ref, traj[b, :n], logits[b, :n], predicted[b, :n], proto.obs_len, proto.pred_len,
                                proto.fps)
            per_file.setdefault(ref_file.path, (ref_file, {}))[1][ref.index] = (ref, lines)
    out_dir = Path(out_dir)
    summary = {"files": [], "scenes": 0, "partial": {}, "truth": [], "skipped": skipped}
    for path, (ref_file, scenes) in sorted(per_file.items()):
        chosen = [scenes[i] for i in sorted(scenes)]
        target = out_dir / path.name
        _atomic_write(target, [line for _, lines in chosen for line in lines])
        summary["files"].append(target)
        summary["scenes"] += len(chosen)
        if len(chosen) < len(ref_file.scenes):
            summary["partial"][path.name] = [len(chosen), len(ref_file.scenes)]
            if truth_dir is not None:
                kept = [ref for ref, _ in chosen]
                truth = Path(truth_dir) / path.name
                _atomic_write(truth, [ref.line for ref in kept] + ref_file.track_lines(kept))
                summary["truth"].append(truth)
    return summary


def write_scene_predictions(scenes, predictions, path, reference=None, split=None) -> Path:
    """One prediction file for ``scenes`` (see ``trajnetpp.write_predictions``)."""
    refs = reference_scenes(reference, split) if reference is not None else {}
    lines = []
    for i, (scene, pred) in enumerate(zip(scenes, predictions)):
        pred = np.asarray(pred, dtype=np.float64)
        primary_only = pred.ndim == 3
        if primary_only:
            pred = pred[None]
        if pred.ndim != 4 or pred.shape[-1] != 2:
            raise DataError(f"write_predictions: scene {scene.meta.scene_id}: expected [K, T_pred, 2] or "
                            f"[N, K, T_pred, 2], got {list(pred.shape)}")
        proto = scene.meta.protocol
        n = scene.num_agents
        full = np.full((n,) + pred.shape[1:], math.nan)
        full[:min(n, len(pred))] = pred[:n]
        predicted = np.zeros(n, bool)
        predicted[:min(n, len(pred))] = True
        if scene.meta.scene_id in refs:
            ref_file, ref = refs[scene.meta.scene_id]
            _check_scene(ref_file, ref, scene.meta.scene_id, n)
        else:
            ref = _numbered(i, scene)
        lines += scene_lines(ref, full, None, predicted, proto.obs_len, proto.pred_len, proto.fps)
    _atomic_write(Path(path), lines)
    return Path(path)


def _numbered(i: int, scene) -> ReferenceScene:
    """A scene without a reference: scene ``i``, frames 0..T-1, agents 0..N-1, the neighbours
    seen while observed."""
    proto = scene.meta.protocol
    t = proto.seq_len
    row = {"id": i, "p": 0, "s": 0, "e": t - 1, "fps": proto.fps,
           "tag": [int(scene.meta.traj_type), [int(s) for s in scene.meta.traj_subtypes]]}
    first = {}
    for a in range(scene.num_agents):
        seen = np.flatnonzero(scene.valid[a])
        first[str(a)] = float(seen[0]) if len(seen) else math.inf
    return ReferenceScene(i, row, json.dumps({"scene": row}), list(range(t)), list(range(scene.num_agents)), first)
