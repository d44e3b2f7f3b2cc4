"""Long per-agent tracks of one recording, and the preprocessing that turns them into scenes.

Every reader parses its files into ``Tracks`` (one recording: N agents over T columns at one
frame rate) and then calls ``tracks_to_scenes``; the steps of paper §IV-A live here:

- ``resample``: linear interpolation to the protocol's fps (positions and keypoints);
- ``local_pose``: pelvis-relative keypoints (pelvis = mean of the skeleton's pelvis joints);
- ``tracks_to_scenes``: sliding windows of ``obs + pred`` steps, one scene per fully valid agent
  per window (the primary, index 0) with the agents seen at the last observed step as neighbours,
  optionally within a radius;
- ``categorise_trajectory``: the Trajnet++ trajectory type of a scene's primary (static, linear,
  interacting with sub-types, other), with the thresholds of trajnetplusplusdataset's
  ``get_type.py`` / ``interactions.py``;
- ``balance``: the Trajnet++ acceptance of static scenes (10 %) and an optional cap on the share
  of any one type;
- ``splits_dataset``: the reader's train/val/test scenes as its ``Dataset`` (refused when empty).

numpy only.
"""

from __future__ import annotations

import functools
from typing import Optional, Sequence

import attrs
import numpy as np

from socialpose_core.scene import Protocol, Scene, SceneError, SceneMeta

# Trajnet++ categorisation thresholds (trajnetplusplusdataset, trajnetdataset/get_type.py).
STATIC_THRESHOLD = 1.0  # metres the primary moves over the whole scene, below which it is static
LINEAR_THRESHOLD = 0.5  # final displacement error (m) of a constant-velocity Kalman prediction (0.5: the
# threshold that reproduces the tags of the published Trajnet++ real data; get_type.py once used 1.0)
INTER_POS_RANGE = 15.0  # degrees either side of the primary's heading for an interaction
INTER_DIST_THRESH = 5.0  # metres
GROUP_DIST_THRESH = 0.8  # mean distance (m) to a side neighbour for a group
GROUP_STD_THRESH = 0.2  # standard deviation (m) of that distance
VELOCITY_STRIDE = 3  # steps over which velocities are taken for the interaction angles
LEADER_FOLLOWER_STEPS = 5  # future steps a neighbour must be ahead and walking alike
STATIC_ACCEPT = 0.1  # Trajnet++ keeps one static scene in ten


def _as_float(a, dtype=np.float32):
    return None if a is None else np.asarray(a, dtype=dtype)


@attrs.define(eq=False)
class Tracks:
    """One recording's agents as long tracks on a common frame grid.

    Column ``t`` is at time ``t / fps`` from the recording's start; ``frames`` labels the columns
    (seconds or the source's frame numbers) and is monotone. positions [N, T, 2], valid [N, T],
    agent_class [N]; optional pose3d [N, T, J, 3] / pose2d [N, T, J, 2] with their joint masks
    (missing joints may also be NaN). ``pose3d_local`` / ``pose2d_local`` say the keypoints are
    already pelvis-relative; otherwise ``tracks_to_scenes`` makes them so with ``local_pose``.
    """

    frames: np.ndarray
    positions: np.ndarray
    valid: np.ndarray
    agent_ids: list
    agent_class: Optional[np.ndarray] = None
    pose3d: Optional[np.ndarray] = None
    joint_valid3d: Optional[np.ndarray] = None
    pose2d: Optional[np.ndarray] = None
    joint_valid2d: Optional[np.ndarray] = None
    skeleton3d: Optional[str] = None
    skeleton2d: Optional[str] = None
    fps: Optional[float] = None
    name: str = "recording"
    pose2d_scale: float = 1.0
    pose3d_local: bool = False
    pose2d_local: bool = False

    def __attrs_post_init__(self):
        self.frames = np.asarray(self.frames, dtype=np.float64)
        self.positions = np.asarray(self.positions, dtype=np.float32)
        self.valid = np.asarray(self.valid, dtype=bool)
        self.agent_ids = list(self.agent_ids)
        where = f"tracks {self.name!r}"
        if self.positions.ndim != 3 or self.positions.shape[2] != 2:
            raise SceneError(f"{where}: positions must be [N, T, 2], got {self.positions.shape}")
        n, t, _ = self.positions.shape
        if self.frames.shape != (t,):
            raise SceneError(f"{where}: frames must be [{t}], got {self.frames.shape}")
        if t > 1 and not (np.diff(self.frames) > 0).all():
            raise SceneError(f"{where}: frames must increase monotonically")
        if self.valid.shape != (n, t):
            raise SceneError(f"{where}: valid must be [{n}, {t}], got {self.valid.shape}")
        if len(self.agent_ids) != n:
            raise SceneError(f"{where}: {len(self.agent_ids)} agent ids for {n} agents")
        self.valid = self.valid & np.isfinite(self.positions).all(-1)
        if self.agent_class is None:
            self.agent_class = np.zeros(n, dtype=np.int64)
        self.agent_class = np.asarray(self.agent_class, dtype=np.int64)
        if self.agent_class.shape != (n,):
            raise SceneError(f"{where}: agent_class must be [{n}], got {self.agent_class.shape}")
        if self.fps is None:
            if t < 2:
                raise SceneError(f"{where}: fps not given and cannot be inferred from one frame")
            self.fps = float(1.0 / np.median(np.diff(self.frames)))
        self.fps = float(self.fps)
        if not self.fps > 0:
            raise SceneError(f"{where}: fps must be > 0, got {self.fps}")
        for kind, dim in (("3d", 3), ("2d", 2)):
            pose = _as_float(getattr(self, f"pose{kind}"))
            if pose is None:
                setattr(self, f"joint_valid{kind}", None)
                continue
            if pose.ndim != 4 or pose.shape[:2] != (n, t) or pose.shape[3] != dim:
                raise SceneError(f"{where}: pose{kind} must be [{n}, {t}, J, {dim}], got {pose.shape}")
            jv = getattr(self, f"joint_valid{kind}")
            finite = np.isfinite(pose).all(-1)
            jv = finite if jv is None else (np.asarray(jv, dtype=bool) & finite)
            if jv.shape != pose.shape[:3]:
                raise SceneError(f"{where}: joint_valid{kind} must be {list(pose.shape[:3])}, got {list(jv.shape)}")
            if getattr(self, f"skeleton{kind}") is None:
                raise SceneError(f"{where}: pose{kind} given without skeleton{kind}")
            setattr(self, f"pose{kind}", pose)
            setattr(self, f"joint_valid{kind}", jv & self.valid[..., None])

    @property
    def num_agents(self) -> int:
        return self.positions.shape[0]

    @property
    def num_frames(self) -> int:
        return self.positions.shape[1]


# ---------------------------------------------------------------------------------------------
# resampling


def _resample_index(t: int, ratio: float):
    """Source positions of the new columns: (i0, w) with value = (1 - w) * x[i0] + w * x[i0 + 1]."""
    if t < 1:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    m = int(np.floor((t - 1) / ratio + 1e-6)) + 1
    s = np.arange(m) * ratio
    r = np.round(s)
    exact = np.abs(s - r) < 1e-6
    i0 = np.where(exact, r, np.floor(s)).astype(np.int64)
    w = np.where(exact, 0.0, s - np.floor(s))
    i0 = np.clip(i0, 0, t - 1)
    return i0, w


def _interp(x: np.ndarray, ok: np.ndarray, i0, w, axis_t=1):
    """Interpolate x along axis 1 (agents first); ok [..] validity of the same leading shape."""
    t = x.shape[1]
    i1 = np.minimum(i0 + 1, t - 1)
    wb = w.reshape((1, -1) + (1,) * (x.ndim - 2))
    x0 = np.take(x, i0, axis=1)
    x1 = np.take(x, i1, axis=1)
    out = np.where(wb == 0, x0, (1 - wb) * x0 + wb * x1)
    wo = w.reshape((1, -1) + (1,) * (ok.ndim - 2))
    ok0 = np.take(ok, i0, axis=1)
    ok1 = np.take(ok, i1, axis=1)
    okk = np.where(wo == 0, ok0, ok0 & ok1)
    return out.astype(np.float32), okk


def resample(tracks: Tracks, fps: float) -> Tracks:
    """Tracks at ``fps`` by linear interpolation of positions and keypoints.

    A new column between two source columns is valid when both are; a column that falls on a
    source column (always when the source fps is a multiple of ``fps``) copies it exactly.
    """
    fps = float(fps)
    if not fps > 0:
        raise SceneError(f"resample: fps must be > 0, got {fps}")
    if abs(fps - tracks.fps) < 1e-9 * max(fps, 1.0):
        return tracks
    ratio = tracks.fps / fps
    i0, w = _resample_index(tracks.num_frames, ratio)
    frames = np.take(tracks.frames, i0) * (1 - w) + np.take(tracks.frames, np.minimum(i0 + 1, tracks.num_frames - 1)) * w
    pos = np.where(tracks.valid[..., None], tracks.positions, 0.0)
    positions, valid = _interp(pos, tracks.valid, i0, w)
    kw = {}
    for kind in ("3d", "2d"):
        pose = getattr(tracks, f"pose{kind}")
        if pose is None:
            kw[f"pose{kind}"], kw[f"joint_valid{kind}"] = None, None
            continue
        jv = getattr(tracks, f"joint_valid{kind}")
        p, j = _interp(np.where(jv[..., None], pose, 0.0), jv, i0, w)
        kw[f"pose{kind}"], kw[f"joint_valid{kind}"] = p, j
    return Tracks(
        frames=frames, positions=positions, valid=valid, agent_ids=list(tracks.agent_ids),
        agent_class=tracks.agent_class.copy(), skeleton3d=tracks.skeleton3d, skeleton2d=tracks.skeleton2d,
        fps=fps, name=tracks.name, pose2d_scale=tracks.pose2d_scale, pose3d_local=tracks.pose3d_local,
        pose2d_local=tracks.pose2d_local, **kw,
    )


# ---------------------------------------------------------------------------------------------
# pose


def local_pose(pose: np.ndarray, joint_valid: Optional[np.ndarray], skeleton_name: str) -> np.ndarray:
    """Keypoints relative to the pelvis (the mean of the skeleton's pelvis joints), ``pose [..., J, C]``.

    Joints that are invalid, and every joint of a frame whose pelvis joints are not all valid,
    come back NaN; callers take ``joint_valid & isfinite(result).all(-1)`` as the new mask.
    """
    from socialpose_core.skeletons import get_skeleton

    skeleton = get_skeleton(skeleton_name)
    pose = np.asarray(pose, dtype=np.float32)
    if pose.shape[-2] != skeleton.num_joints:
        raise SceneError(f"local_pose: pose has {pose.shape[-2]} joints, skeleton {skeleton_name!r} has {skeleton.num_joints}")
    jv = np.isfinite(pose).all(-1)
    if joint_valid is not None:
        jv = jv & np.asarray(joint_valid, dtype=bool)
    pel = skeleton.pelvis_indices
    pelvis_ok = jv[..., pel].all(-1)
    with np.errstate(invalid="ignore"):
        pelvis = pose[..., pel, :].mean(-2, keepdims=True)
        out = pose - pelvis
    ok = jv & pelvis_ok[..., None]
    return np.where(ok[..., None], out, np.nan).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Trajnet++ categorisation


def _kalman_filter_final(obs: np.ndarray, pred_len: int) -> np.ndarray:
    """Final position of a constant-velocity Kalman prediction from the observed points [T_obs, 2].

    Transition and observation covariances as trajnetplusplusdataset's kalman.py (1e-5 and
    0.05^2); a deterministic filter + RTS smoother on the observed steps, then the mean
    prediction (the original also runs EM and averages 5 random samples).
    """
    F = np.array([[1, 1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1], [0, 0, 0, 1]], dtype=np.float64)
    H = np.array([[1, 0, 0, 0], [0, 0, 1, 0]], dtype=np.float64)
    Q = 1e-5 * np.eye(4)
    R = 0.05 ** 2 * np.eye(2)
    v0 = obs[1] - obs[0] if len(obs) > 1 else np.zeros(2)
    x = np.array([obs[0, 0], v0[0], obs[0, 1], v0[1]], dtype=np.float64)
    P = np.eye(4)
    for k, z in enumerate(obs):
        if k > 0:
            x = F @ x
            P = F @ P @ F.T + Q
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ (z - H @ x)
        P = (np.eye(4) - K @ H) @ P
    for _ in range(pred_len):
        x = F @ x
    return np.array([x[0], x[2]])


@functools.lru_cache(maxsize=None)
def _kalman_weights(obs_len: int, pred_len: int) -> np.ndarray:
    """[2, obs_len * 2]: the filter's covariances and gains do not depend on the points, so its
    final position is linear in them; the filter run on each unit input gives the matrix."""
    basis = np.eye(obs_len * 2).reshape(obs_len * 2, obs_len, 2)
    weights = np.stack([_kalman_filter_final(b, pred_len) for b in basis], axis=1)
    weights.flags.writeable = False
    return weights


def _kalman_final(obs: np.ndarray, pred_len: int) -> np.ndarray:
    """``_kalman_filter_final(obs, pred_len)`` as one matrix product (the same to rounding)."""
    return _kalman_weights(len(obs), pred_len) @ np.asarray(obs, dtype=np.float64).reshape(-1)


def _angles(path: np.ndarray, neigh: np.ndarray, obs_len: int, stride: int):
    """Angles (degrees in [0, 360)) over the future steps: neighbour direction and neighbour
    velocity relative to the primary's velocity; distances. path [T, 2], neigh [T, M, 2]."""
    with np.errstate(invalid="ignore"):
        prim_vel = path[obs_len:] - path[obs_len - stride:-stride]
        theta1 = np.arctan2(prim_vel[:, 1], prim_vel[:, 0])[:, None]
        neigh_vel = neigh[obs_len:] - neigh[obs_len - stride:-stride]
        vel = (np.degrees(np.arctan2(neigh_vel[..., 1], neigh_vel[..., 0]) - theta1)) % 360
        rel = neigh[obs_len:] - path[obs_len:][:, None, :]
        pos = (np.degrees(np.arctan2(rel[..., 1], rel[..., 0]) - theta1)) % 360
        dist = np.linalg.norm(rel, axis=-1)
    return pos, vel, dist


def _in_range(theta: np.ndarray, dist: np.ndarray, angle: float, angle_range: float, dist_thresh: float):
    theta = theta.copy()
    if angle - angle_range < 0:
        theta = np.where(theta > 180, theta - 360, theta)
    with np.errstate(invalid="ignore"):
        return (angle - angle_range < theta) & (theta <= angle + angle_range) & (dist < dist_thresh)


def categorise_trajectory(scene_traj: np.ndarray, valid: np.ndarray, obs_len: int) -> tuple[int, tuple[int, ...]]:
    """Trajnet++ type of a scene's primary (index 0): 1 static, 2 linear, 3 interacting, 4 other.

    Interacting scenes carry sub-types: 1 leader-follower, 2 collision avoidance, 3 group,
    4 other. Thresholds of trajnetplusplusdataset (see the module constants): static when the
    primary moves less than 1 m from first to last step; linear when a constant-velocity Kalman
    prediction from the observed steps ends within 0.5 m of the true end; interacting when some
    neighbour is, at some future step, within 5 m and within ±15° of the primary's heading (a
    velocity over 3 steps), or forms a group (at its side, ±45° around 90°/270°, mean distance
    < 0.8 m with standard deviation < 0.2 m). Leader-follower: a neighbour ahead (±15°) walking the
    same way (±15°) for at least 5 future steps; collision avoidance: a neighbour ahead walking
    the opposite way (180° ±15°) at some step. Returns (0, ()) when the primary is not fully
    valid or the scene is too short to categorise.
    """
    traj = np.asarray(scene_traj, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    n, t, _ = traj.shape
    if not valid[0].all() or obs_len < VELOCITY_STRIDE or t - obs_len < 1 or obs_len < 2:
        return 0, ()
    rows = np.where(valid[..., None], traj, np.nan).transpose(1, 0, 2)  # [T, N, 2]
    path = rows[:, 0]
    if np.linalg.norm(path[-1] - path[0]) < STATIC_THRESHOLD:
        return 1, ()
    final = _kalman_final(path[:obs_len], t - obs_len)
    if np.linalg.norm(final - path[-1]) < LINEAR_THRESHOLD:
        return 2, ()
    neigh = rows[:, 1:]
    if neigh.shape[1] == 0:
        return 4, ()
    pos, vel, dist = _angles(path, neigh, obs_len, VELOCITY_STRIDE)
    ahead = _in_range(pos, dist, 0.0, INTER_POS_RANGE, INTER_DIST_THRESH)
    # group: at the side at some future step, distance kept small over the whole scene
    side = (_in_range(pos, dist, 90.0, 45.0, INTER_DIST_THRESH) | _in_range(pos, dist, 270.0, 45.0, INTER_DIST_THRESH)).any(0)
    with np.errstate(invalid="ignore"):
        d_all = np.linalg.norm(neigh - path[:, None, :], axis=-1)
        mean_d, std_d = np.mean(d_all, axis=0), np.std(d_all, axis=0)
        grp = bool(((mean_d < GROUP_DIST_THRESH) & (std_d < GROUP_STD_THRESH) & side).any())
    if not (ahead.any() or grp):
        return 4, ()
    subtypes = []
    follow = ahead & _in_range(vel, dist, 0.0, INTER_POS_RANGE, INTER_DIST_THRESH)
    if (follow.sum(0) >= LEADER_FOLLOWER_STEPS).any():
        subtypes.append(1)
    avoid = ahead & _in_range(vel, dist, 180.0, INTER_POS_RANGE, INTER_DIST_THRESH)
    if avoid.any():
        subtypes.append(2)
    if grp:
        subtypes.append(3)
    return 3, tuple(subtypes) or (4,)


def balance(scenes: Sequence[Scene], seed: int = 0, max_share: Optional[float] = None,
            static_accept: float = STATIC_ACCEPT) -> list[Scene]:
    """Trajnet++-style balancing of trajectory types, seeded and order-preserving.

    Static scenes (type 1) are kept with probability ``static_accept`` (Trajnet++ keeps 0.1);
    then, when ``max_share`` is given, any type holding more than that share of the remaining
    scenes is subsampled to it. Scenes of type 0 (uncategorised) are kept.
    """
    rng = np.random.default_rng(seed)
    scenes = list(scenes)
    types = np.array([s.meta.traj_type for s in scenes], dtype=np.int64)
    keep = np.ones(len(scenes), dtype=bool)
    static = np.flatnonzero(types == 1)
    keep[static] = rng.uniform(size=len(static)) < static_accept
    if max_share is not None and 0 < max_share < 1:
        for _ in range(4):  # shares move as types are cut; a few passes settle them
            total = keep.sum()
            changed = False
            for kind in (1, 2, 3, 4):
                idx = np.flatnonzero(keep & (types == kind))
                others = total - len(idx)
                # largest count c with c / (c + others) <= max_share
                cap = int(np.floor(max_share * others / (1 - max_share))) if others else len(idx)
                if len(idx) > max(cap, 1):
                    drop = rng.choice(idx, size=len(idx) - max(cap, 1), replace=False)
                    keep[drop] = False
                    changed = True
                    total = keep.sum()
            if not changed:
                break
    return [s for s, k in zip(scenes, keep) if k]


# ---------------------------------------------------------------------------------------------
# windows


def _fmt(frame: float) -> str:
    return str(int(round(frame))) if abs(frame - round(frame)) < 1e-6 else f"{frame:g}"


def tracks_to_scenes(
    tracks: Tracks,
    protocol: Protocol,
    dataset: str,
    stride: int = 1,
    neighbour_radius: Optional[float] = None,
    min_neighbours: int = 0,
    primary_every: bool = True,
    categorise: bool = True,
) -> list[Scene]:
    """Sliding windows of ``protocol.seq_len`` steps over ``tracks`` (resampled to the protocol's fps).

    Each window start (every ``stride`` steps) gives one scene per agent fully valid over the
    window (only the first such agent when ``primary_every`` is false); that agent is index 0
    and its neighbours are the other agents valid at the last observed step, within
    ``neighbour_radius`` of the primary there when given. Scenes with fewer than
    ``min_neighbours`` neighbours are left out. Scene ids are ``"{name}/{start frame}/{agent id}"``;
    the Trajnet++ type is set by ``categorise_trajectory``. Keypoints become pelvis-relative.
    """
    if stride < 1:
        raise SceneError(f"tracks_to_scenes: stride must be >= 1, got {stride}")
    tracks = resample(tracks, protocol.fps)
    L, obs = protocol.seq_len, protocol.obs_len
    n, t = tracks.valid.shape
    if t < L:
        return []
    poses = {}
    for kind in ("3d", "2d"):
        pose = getattr(tracks, f"pose{kind}")
        if pose is None:
            continue
        jv = getattr(tracks, f"joint_valid{kind}")
        if not getattr(tracks, f"pose{kind}_local"):
            pose = local_pose(pose, jv, getattr(tracks, f"skeleton{kind}"))
            jv = jv & np.isfinite(pose).all(-1)
        poses[kind] = (np.where(jv[..., None], pose, 0.0).astype(np.float32), jv)
    pos = np.where(tracks.valid[..., None], tracks.positions, 0.0).astype(np.float32)
    # windows where each agent is fully valid: cumulative sums of validity
    csum = np.concatenate([np.zeros((n, 1), np.int64), np.cumsum(tracks.valid, axis=1)], axis=1)
    scenes: list[Scene] = []
    for start in range(0, t - L + 1, stride):
        full = np.flatnonzero(csum[:, start + L] - csum[:, start] == L)
        if len(full) == 0:
            continue
        last = start + obs - 1
        present = np.flatnonzero(tracks.valid[:, last])
        primaries = full if primary_every else full[:1]
        for p in primaries:
            neigh = present[present != p]
            if neighbour_radius is not None and len(neigh):
                d = np.linalg.norm(pos[neigh, last] - pos[p, last], axis=-1)
                neigh = neigh[d <= neighbour_radius]
            if len(neigh) < min_neighbours:
                continue
            idx = np.concatenate([[p], neigh]).astype(np.int64)
            sl = slice(start, start + L)
            traj = pos[idx, sl]
            valid = tracks.valid[idx, sl]
            ttype, sub = categorise_trajectory(traj, valid, obs) if categorise else (0, ())
            meta = SceneMeta(
                dataset=dataset,
                scene_id=f"{tracks.name}/{_fmt(tracks.frames[start])}/{tracks.agent_ids[p]}",
                protocol=protocol,
                skeleton3d=tracks.skeleton3d if "3d" in poses else None,
                skeleton2d=tracks.skeleton2d if "2d" in poses else None,
                pose2d_scale=tracks.pose2d_scale,
                traj_type=ttype,
                traj_subtypes=tuple(sub),
            )
            kw = {}
            for kind, (pose, jv) in poses.items():
                kw[f"pose{kind}"] = pose[idx, sl]
                kw[f"joint_valid{kind}"] = jv[idx, sl]
            scenes.append(Scene(traj=traj, valid=valid, meta=meta, agent_class=tracks.agent_class[idx], **kw))
    return scenes


def splits_dataset(name: str, protocol: Protocol, splits: dict[str, list], description: str, warning: str,
                   empty: str):
    """The ``Dataset`` a track reader ends with. ``splits`` maps train, val and test to their
    scenes; ``empty`` is the DataError's message when no split holds a scene; ``{scenes}`` in
    ``description`` becomes their count, and the skipped-input ``warning`` is appended to it."""
    from socialpose_core.datasets import DataError
    from socialpose_core.datasets.cache import with_warning
    from socialpose_core.scene import Dataset

    total = sum(map(len, splits.values()))
    if not total:
        raise DataError(empty)
    return Dataset(name=name, protocol=protocol, train=splits["train"], val=splits["val"], test=splits["test"],
                   description=with_warning(description.format(scenes=total), warning))
