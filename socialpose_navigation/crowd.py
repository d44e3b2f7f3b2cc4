"""Recorded crowds the robot drives through: long pedestrian tracks replayed as they were.

A ``Crowd`` is N pedestrians on one uniform time grid (positions, validity, optional pelvis-
relative pose). The simulation reads pedestrian positions at any time by linear interpolation
(``states``) and cuts the predictor's observed window ending at any time (``window``): the
observed steps at the predictor's own frame rate, the future steps left unknown, so a predictor
never sees what is ahead. Pedestrians do not react to the robot (as in the paper).

Sources:

- ``synthetic_crowds``: the built-in synthetic crowd's long episodes (``generate_episodes``:
  20 agents in 20 m x 20 m at 10 fps, 3D and 2D pose);
- ``bandai_crowds``: several real Bandai-Namco motion-capture walkers placed in one space. Each
  clip holds one walker for 3.5-10 s, so each walker of a crowd is a chain of clips of the test
  split (by clip, the split of the ``bvh`` reader), each clip rotated and moved to continue where
  and in the heading the previous one ended; a walker far from the centre and walking away
  continues with a turning clip toward the centre, so the crowd stays around (see the function).
  Walkers replay their clips and do not avoid each other (the clips were recorded alone).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional, Sequence

import attrs
import numpy as np

from socialpose_core.scene import PEDESTRIAN, Protocol, Scene, SceneError, SceneMeta


@attrs.define(eq=False)
class Crowd:
    """positions [N, T, 2] metres on a grid of ``fps``; valid [N, T]; pose3d [N, T, J, 3]
    pelvis-relative (z up) with joint_valid3d [N, T, J]; pose2d [N, T, J, 2] pelvis-relative
    pixels with joint_valid2d; agent_class [N]."""

    name: str
    fps: float
    positions: np.ndarray
    valid: np.ndarray
    agent_class: Optional[np.ndarray] = None
    pose3d: Optional[np.ndarray] = None
    joint_valid3d: Optional[np.ndarray] = None
    skeleton3d: Optional[str] = None
    pose2d: Optional[np.ndarray] = None
    joint_valid2d: Optional[np.ndarray] = None
    skeleton2d: Optional[str] = None
    pose2d_scale: float = 1.0
    dataset: str = "crowd"

    def __attrs_post_init__(self):
        self.positions = np.asarray(self.positions, np.float32)
        self.valid = np.asarray(self.valid, bool) & np.isfinite(self.positions).all(-1)
        self.positions = np.where(self.valid[..., None], self.positions, 0.0).astype(np.float32)
        n, t = self.valid.shape
        if self.agent_class is None:
            self.agent_class = np.full(n, PEDESTRIAN, np.int64)
        if self.positions.shape != (n, t, 2):
            raise SceneError(f"crowd {self.name}: positions must be [N, T, 2], got {self.positions.shape}")

    @property
    def num_agents(self) -> int:
        return self.positions.shape[0]

    @property
    def duration_s(self) -> float:
        return (self.positions.shape[1] - 1) / self.fps

    def _index(self, times: np.ndarray):
        s = np.asarray(times, np.float64) * self.fps
        t = self.positions.shape[1]
        i0 = np.floor(s + 1e-6).astype(np.int64)
        w = np.clip(s - i0, 0.0, 1.0)
        inside = (i0 >= 0) & (i0 <= t - 1) & ((i0 < t - 1) | (w < 1e-6))
        i0c = np.clip(i0, 0, t - 1)
        i1c = np.clip(i0 + 1, 0, t - 1)
        return i0c, i1c, w, inside

    def _interp(self, a: np.ndarray, ok: np.ndarray, times, agents=None):
        """``a`` [N, T, ...] at ``times`` (seconds): values [n, len, ...] and validity [n, len]."""
        i0, i1, w, inside = self._index(times)
        if agents is not None:
            a, ok = a[agents], ok[agents]
        wb = w.reshape((1, -1) + (1,) * (a.ndim - 2))
        x0, x1 = a[:, i0], a[:, i1]
        exact = (w < 1e-6).reshape((1, -1) + (1,) * (ok.ndim - 2))
        out = np.where(wb < 1e-6, x0, (1 - wb) * x0 + wb * x1)
        good = np.where(exact, ok[:, i0], ok[:, i0] & ok[:, i1]) & inside.reshape((1, -1) + (1,) * (ok.ndim - 2))
        return out.astype(np.float32), good

    def states(self, times) -> tuple[np.ndarray, np.ndarray]:
        """Every pedestrian's position at ``times`` [S]: positions [N, S, 2] and valid [N, S]."""
        return self._interp(self.positions, self.valid, times)

    def window(self, t_end: float, protocol: Protocol, agents: Sequence[int], scene_id: str = "") -> Scene:
        """The observed window of ``protocol`` ending at ``t_end`` for ``agents`` (the first is the
        primary and must be present at ``t_end``); the future steps are unknown (invalid)."""
        agents = np.asarray(agents, np.int64)
        obs, total = protocol.obs_len, protocol.seq_len
        times = t_end - (obs - 1 - np.arange(obs)) / protocol.fps
        pos, ok = self._interp(self.positions, self.valid, times, agents)
        n = len(agents)

        def pad(a, fill=0):
            extra = np.full((n, total - obs) + a.shape[2:], fill, dtype=a.dtype)
            return np.concatenate([a, extra], 1)

        kw, meta_kw = {}, {}
        for kind in ("3d", "2d"):
            pose = getattr(self, f"pose{kind}")
            if pose is None:
                continue
            p, jv = self._interp(pose, getattr(self, f"joint_valid{kind}"), times, agents)
            kw[f"pose{kind}"], kw[f"joint_valid{kind}"] = pad(p), pad(jv & ok[..., None], False)
            meta_kw[f"skeleton{kind}"] = getattr(self, f"skeleton{kind}")
        meta = SceneMeta(dataset=self.dataset, scene_id=scene_id or f"{self.name}/t{t_end:.2f}", protocol=protocol,
                         pose2d_scale=self.pose2d_scale, **meta_kw)
        return Scene(traj=pad(np.where(ok[..., None], pos, 0.0)), valid=pad(ok, False), meta=meta,
                     agent_class=self.agent_class[agents], **kw)


# ---------------------------------------------------------------------------------------------
# synthetic crowds


def synthetic_crowds(count: int, duration_s: float = 60.0, seed: int = 1000, agents: int = 20,
                     arena_m: float = 20.0, cyclists: float = 0.0) -> list[Crowd]:
    """``count`` long episodes of the synthetic crowd (``generate_episodes``) as crowds.

    ``seed`` 1000 by default: a stream the training scenes (seeds 0, 1, …) never draw from.
    ``cyclists`` 0 by default: the robot crosses a pedestrian crowd, as in the paper (JTA), and
    every agent has the pedestrian radius.
    """
    from socialpose_core.datasets.synthetic import SKELETON, CrowdConfig, generate_episodes

    out = []
    for ep in generate_episodes(count, duration_s=duration_s, seed=seed, agents=agents, arena_m=arena_m,
                                config=CrowdConfig(cyclists=cyclists)):
        out.append(Crowd(name=ep.episode_id, fps=ep.fps, positions=ep.positions, valid=ep.valid,
                         agent_class=ep.agent_class, pose3d=ep.pose3d, joint_valid3d=ep.joint_valid3d,
                         skeleton3d=SKELETON, pose2d=ep.pose2d, joint_valid2d=ep.joint_valid2d, skeleton2d=SKELETON,
                         pose2d_scale=ep.pose2d_scale, dataset="synthetic"))
    return out


# ---------------------------------------------------------------------------------------------
# Bandai walkers composed into crowds


@attrs.define(eq=False)
class _Clip:
    name: str
    kind: str  # "walk", "left" or "right"
    style: str
    positions: np.ndarray  # [T, 2]
    pose3d: np.ndarray  # [T, 17, 3] pelvis-relative


def _clip_kind(stem: str) -> tuple[str, str]:
    # dataset-2_walk-turn-left_active_001
    parts = stem.split("_")
    content = parts[1] if len(parts) > 1 else stem
    kind = "left" if "left" in content else "right" if "right" in content else "walk"
    return kind, parts[2] if len(parts) > 2 else ""


def load_clips(path, split: str = "test", fps: float = 10.0, seed: int = 0,
               shares: tuple[float, float, float] = (0.7, 0.15, 0.15), limit: Optional[int] = None) -> list[_Clip]:
    """The BVH clips of one split (the ``bvh`` reader's split by clip, same seed and shares),
    resampled to ``fps``, with pelvis-relative h36m_17 pose."""
    from socialpose_core.datasets import DataError
    from socialpose_core.datasets.bvh import clip_files, clip_tracks
    from socialpose_core.datasets.cache import split_indices
    from socialpose_core.datasets.tracks import local_pose, resample

    files = clip_files(Path(path), {})
    total = sum(shares)
    iv, it, itr = split_indices(len(files), (shares[1] / total, shares[2] / total), seed)
    pick = {"train": itr, "val": iv, "test": it, "all": np.arange(len(files))}
    if split not in pick:
        raise DataError(f"bandai: split {split!r}; expected train, val, test or all")
    chosen = [files[i] for i in pick[split]] or files
    clips = []
    for f in chosen[:limit]:
        tracks = resample(clip_tracks(f, {}), fps)
        pose = local_pose(tracks.pose3d[0], None, "h36m_17")
        kind, style = _clip_kind(f.stem)
        clips.append(_Clip(f.stem, kind, style, tracks.positions[0].astype(np.float64), np.nan_to_num(pose)))
    if not clips:
        raise DataError(f"{path}: no BVH clip in the {split} split")
    return clips


def _heading(p: np.ndarray, steps: int, end: bool) -> float:
    d = p[-1] - p[-1 - steps] if end else p[steps] - p[0]
    return math.atan2(d[1], d[0])


def _rotate(xy: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return xy @ np.array([[c, s], [-s, c]])


def _walker(rng, clips: list[_Clip], frames: int, fps: float, arena_m: float):
    """One walker: a chain of clips covering ``frames`` steps, starting at a random offset."""
    by_kind = {k: [c for c in clips if c.kind == k] for k in ("walk", "left", "right")}
    style = clips[int(rng.integers(len(clips)))].style
    pos = np.array(rng.uniform(-arena_m / 2, arena_m / 2, 2))
    heading = float(rng.uniform(-math.pi, math.pi))
    head_steps = max(1, int(round(0.5 * fps)))
    out_p, out_pose = [], []
    have, first = 0, True
    step = np.zeros(2)
    while have < frames:
        to_centre = -pos
        far = np.linalg.norm(pos) > 0.35 * arena_m
        away = math.cos(heading) * to_centre[0] + math.sin(heading) * to_centre[1] < 0
        if far and away:
            left = math.cos(heading) * to_centre[1] - math.sin(heading) * to_centre[0] > 0
            kinds = ["left" if left else "right"]
        else:
            kinds = ["walk", "left", "right"]
        pool = [c for k in kinds for c in by_kind[k]] or clips
        same = [c for c in pool if c.style == style]
        clip = (same or pool)[int(rng.integers(len(same or pool)))]
        p, pose = clip.positions, clip.pose3d
        if first:
            cut = int(rng.integers(0, max(1, len(p) // 2)))
            p, pose = p[cut:], pose[cut:]
        if len(p) <= head_steps:
            continue
        angle = heading - _heading(p, head_steps, end=False)
        placed = _rotate(p - p[0], angle) + pos + step
        turned = pose.copy()
        turned[..., :2] = _rotate(pose[..., :2].reshape(-1, 2), angle).reshape(pose.shape[:-1] + (2,))
        out_p.append(placed)
        out_pose.append(turned)
        have += len(placed)
        step = placed[-1] - placed[-2]
        pos = placed[-1]
        heading = _heading(placed, head_steps, end=True)
        first = False
    return np.concatenate(out_p)[:frames], np.concatenate(out_pose)[:frames]


def bandai_crowds(path, count: int, walkers: int = 12, duration_s: float = 40.0, arena_m: float = 16.0,
                  seed: int = 1000, split: str = "test", fps: float = 10.0, clips: Optional[list] = None) -> list[Crowd]:
    """``count`` crowds of ``walkers`` Bandai walkers each in an ``arena_m`` square (12 in 16 m x
    16 m by default: about the synthetic crowd's density), ``duration_s`` long, at ``fps``.

    Every walker is a chain of clips of the ``split`` (default test: clips the predictors did not
    train on, with the reader's default split seed and shares). It starts at a random point and
    heading, a random way into its first clip; each next clip is rotated to start in the heading
    the previous one ended in (over the last 0.5 s) and placed one step on from its end, so
    position and velocity stay continuous. A walker farther than 0.35 arena sides from the
    centre and walking away from it continues with a turning clip (left or right, whichever turns
    toward the centre); otherwise the next clip's content (straight, turn left, turn right) is
    drawn at random. A walker keeps the walking style (active, elderly, …) of its first clip when
    the split has a clip of that style and content.
    """
    clips = clips if clips is not None else load_clips(path, split=split, fps=fps)
    frames = int(round(duration_s * fps)) + 1
    out = []
    for c in range(count):
        rng = np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(7, c)))
        pos, pose = zip(*[_walker(rng, clips, frames, fps, arena_m) for _ in range(walkers)])
        pos, pose = np.stack(pos).astype(np.float32), np.stack(pose).astype(np.float32)
        out.append(Crowd(name=f"bandai/crowd/seed{seed}/{c:04d}", fps=fps, positions=pos,
                         valid=np.ones(pos.shape[:2], bool), pose3d=pose, joint_valid3d=np.ones(pose.shape[:3], bool),
                         skeleton3d="h36m_17", dataset="bvh"))
    return out
