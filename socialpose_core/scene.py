"""Scenes, protocols and datasets: the data model every reader produces and every model reads.

A scene is one sample: the primary agent (index 0) and its neighbours over ``T = obs + pred``
steps. Arrays are numpy so readers and the synthetic crowd need no torch; ``collate`` in
``socialpose_core.batch`` turns a list of scenes into a padded torch Batch.
"""

from __future__ import annotations

from typing import Optional

import attrs
import numpy as np

AGENT_CLASSES = ("pedestrian", "cyclist")
PEDESTRIAN, CYCLIST = 0, 1

# Coordinates beyond this (metres or pixels; pelvis-relative pose too) are refused: no scene is that
# large, and squared errors of such values overflow float32 into inf.
MAX_COORD = 1e6
# Frame rates beyond this are a wrong number (a time unit mixed up, 1e308): no recording of people
# walking is sampled that fast, and the resampling ratio of such a rate is meaningless.
MAX_FPS = 1e4
# Observed or predicted steps beyond this are a wrong number: readers build time grids of that length.
MAX_STEPS = 10_000

# Trajnet++ trajectory types (scene tag); 0 when a dataset does not categorise its scenes.
TRAJ_TYPES = {0: "unknown", 1: "static", 2: "linear", 3: "interacting", 4: "other"}


class SceneError(ValueError):
    """A scene or dataset that breaks the data model; the message names the field and what was expected."""


@attrs.frozen
class Protocol:
    """What a dataset's windows look like: observed and predicted steps, frame rate, units."""

    obs_len: int
    pred_len: int
    fps: float
    units: str = "m"  # "m" for metres on the ground plane, "px" for pixel-space data

    def __attrs_post_init__(self):
        if not (1 <= self.obs_len <= MAX_STEPS and 1 <= self.pred_len <= MAX_STEPS):
            raise SceneError(f"protocol: obs_len and pred_len must be in 1..{MAX_STEPS}, got {self.obs_len} + {self.pred_len}")
        if not 0 < self.fps <= MAX_FPS:
            raise SceneError(f"protocol: fps must be > 0 and <= {MAX_FPS:g}, got {self.fps}")
        if self.units not in ("m", "px"):
            raise SceneError(f"protocol: units must be 'm' or 'px', got {self.units!r}")

    @property
    def seq_len(self) -> int:
        return self.obs_len + self.pred_len

    @property
    def dt(self) -> float:
        return 1.0 / self.fps

    def describe(self) -> str:
        return f"{self.obs_len} + {self.pred_len} steps at {self.fps:g} fps, {self.units}"


@attrs.frozen
class SceneMeta:
    """Where a scene comes from and how to read its numbers."""

    dataset: str
    scene_id: str
    protocol: Protocol
    skeleton3d: Optional[str] = None
    skeleton2d: Optional[str] = None
    # 2D keypoints are divided by this (e.g. the dataset's median person height in pixels) so
    # the values the pose encoder sees are O(1).
    pose2d_scale: float = 1.0
    traj_type: int = 0
    traj_subtypes: tuple[int, ...] = ()


def _check(cond: bool, scene_id, message: str):
    if not cond:
        raise SceneError(f"scene {scene_id}: {message}")


@attrs.define(eq=False)
class Scene:
    """One sample. Arrays (N agents, T steps, J joints):

    traj [N, T, 2] float32, valid [N, T] bool, pose3d [N, T, J3, 3] (pelvis-relative metres, z up),
    pose2d [N, T, J2, 2] (pelvis-relative pixels), joint_valid3d / joint_valid2d [N, T, J] bool,
    agent_class [N] int64. Unknown values are zero-filled and flagged false in their mask.
    """

    traj: np.ndarray
    valid: np.ndarray
    meta: SceneMeta
    agent_class: Optional[np.ndarray] = None
    pose3d: Optional[np.ndarray] = None
    joint_valid3d: Optional[np.ndarray] = None
    pose2d: Optional[np.ndarray] = None
    joint_valid2d: Optional[np.ndarray] = None

    def __attrs_post_init__(self):
        sid = self.meta.scene_id
        self.traj = np.asarray(self.traj, dtype=np.float32)
        self.valid = np.asarray(self.valid, dtype=bool)
        _check(self.traj.ndim == 3 and self.traj.shape[2] == 2, sid, f"traj must be [N, T, 2], got {self.traj.shape}")
        n, t, _ = self.traj.shape
        _check(n >= 1, sid, "traj has no agent; a scene needs at least its primary agent")
        _check(t == self.meta.protocol.seq_len, sid,
               f"traj has {t} steps, the protocol expects {self.meta.protocol.seq_len} ({self.meta.protocol.describe()})")
        _check(self.valid.shape == (n, t), sid, f"valid must be [{n}, {t}], got {self.valid.shape}")
        traj = np.where(self.valid[..., None], self.traj, np.float32(0.0))
        if not np.abs(traj).max() <= MAX_COORD:  # NaN, inf or too far, at a valid step (the max keeps a NaN)
            _check(bool(np.isfinite(traj).all()), sid, "traj has NaN or inf at a valid step")
            _check(False, sid, f"traj has a coordinate beyond {MAX_COORD:g} at a valid step")
        self.traj = traj
        obs = self.meta.protocol.obs_len
        _check(bool(self.valid[0, obs - 1]), sid, "the primary agent (index 0) must be observed at the last observed step")
        if self.agent_class is None:
            self.agent_class = np.zeros(n, dtype=np.int64)
        self.agent_class = np.asarray(self.agent_class, dtype=np.int64)
        _check(self.agent_class.shape == (n,), sid, f"agent_class must be [{n}], got {self.agent_class.shape}")
        for kind, dim in (("3d", 3), ("2d", 2)):
            pose = getattr(self, f"pose{kind}")
            if pose is None:
                _check(getattr(self, f"joint_valid{kind}") is None, sid, f"joint_valid{kind} given without pose{kind}")
                continue
            pose = np.asarray(pose, dtype=np.float32)
            _check(pose.ndim == 4 and pose.shape[:2] == (n, t) and pose.shape[3] == dim, sid,
                   f"pose{kind} must be [{n}, {t}, J, {dim}], got {pose.shape}")
            skeleton = getattr(self.meta, f"skeleton{kind}")
            _check(skeleton is not None, sid, f"pose{kind} given but meta.skeleton{kind} is not set")
            from socialpose_core.skeletons import get_skeleton

            try:
                expected = get_skeleton(skeleton).num_joints
            except KeyError as exc:
                raise SceneError(f"scene {sid}: meta.skeleton{kind}: {exc.args[0]}") from None
            _check(pose.shape[2] == expected, sid,
                   f"pose{kind} has {pose.shape[2]} joints, skeleton {skeleton!r} has {expected}")
            jv = getattr(self, f"joint_valid{kind}")
            jv = np.isfinite(pose).all(-1) if jv is None else np.asarray(jv, dtype=bool)
            _check(jv.shape == pose.shape[:3], sid, f"joint_valid{kind} must be {list(pose.shape[:3])}, got {list(jv.shape)}")
            jv = jv & self.valid[..., None]
            pose = np.where(jv[..., None], pose, np.float32(0.0))
            if pose.size and not np.abs(pose).max() <= MAX_COORD:  # NaN, inf or too far, at a valid joint
                _check(bool(np.isfinite(pose).all()), sid, f"pose{kind} has NaN or inf at a valid joint")
                _check(False, sid, f"pose{kind} has a coordinate beyond {MAX_COORD:g}")
            setattr(self, f"pose{kind}", pose)
            setattr(self, f"joint_valid{kind}", jv)

    @property
    def num_agents(self) -> int:
        return self.traj.shape[0]

    def has_pose(self, kind: str) -> bool:
        return getattr(self, f"pose{kind}") is not None


@attrs.define(eq=False)
class Dataset:
    """What a dataset plugin's loader returns: the splits and the protocol they follow."""

    name: str
    protocol: Protocol
    train: list[Scene]
    val: list[Scene]
    test: list[Scene]
    description: str = ""

    def split(self, name: str) -> list[Scene]:
        if name not in ("train", "val", "test"):
            raise SceneError(f"unknown split {name!r}; expected train, val or test")
        return getattr(self, name)

    def has_pose(self, kind: str) -> bool:
        scenes = self.train or self.test
        return bool(scenes) and all(s.has_pose(kind) for s in scenes[:50])

    def pose_kinds(self) -> list[str]:
        return [k for k in ("3d", "2d") if self.has_pose(k)]
