"""Batches: scenes padded to the batch's largest N, normalised, with masks and the inverse transform.

Coordinates in a Batch are in the *normalised* frame: the primary agent's last observed position
is the origin and, with ``rotate=True``, its last observed heading is +x. ``x_norm = (x - origin)
@ rotation.T`` and exactly ``x = x_norm @ rotation + origin``. 3D pose turns with the horizontal
axes; 2D pixel pose is never rotated, only divided by its dataset's ``pose2d_scale``.
"""

from __future__ import annotations

import math
import zlib
from typing import Optional, Sequence

import attrs
import numpy as np
import torch

from socialpose_core.scene import Scene, SceneError, SceneMeta

POSE_KINDS = ("none", "2d", "3d")
# the Batch fields with an agent dimension (dim 1); the others are per scene or per batch
AGENT_FIELDS = ("obs_traj", "fut_traj", "obs_valid", "fut_valid", "agent_valid", "agent_class", "obs_pose", "pose_mask")


@attrs.define(eq=False)
class Batch:
    obs_traj: torch.Tensor  # [B, N, T_obs, 2]
    fut_traj: torch.Tensor  # [B, N, T_pred, 2]
    obs_valid: torch.Tensor  # [B, N, T_obs] bool
    fut_valid: torch.Tensor  # [B, N, T_pred] bool
    agent_valid: torch.Tensor  # [B, N] bool: a real agent, not padding
    agent_class: torch.Tensor  # [B, N] int64
    origin: torch.Tensor  # [B, 2]
    rotation: torch.Tensor  # [B, 2, 2]
    meta: list[SceneMeta]
    dt: float
    pose_kind: str = "none"
    obs_pose: Optional[torch.Tensor] = None  # [B, N, T_obs, J, C]
    pose_mask: Optional[torch.Tensor] = None  # [B, N, T_obs, J] bool
    skeleton: Optional[str] = None
    scene_seed: Optional[torch.Tensor] = None  # [B] int64, hash of dataset and scene id (seeded noise)

    @property
    def B(self) -> int:
        return self.obs_traj.shape[0]

    @property
    def N(self) -> int:
        return self.obs_traj.shape[1]

    @property
    def A(self) -> int:
        return self.B * self.N

    @property
    def obs_len(self) -> int:
        return self.obs_traj.shape[2]

    @property
    def pred_len(self) -> int:
        return self.fut_traj.shape[2]

    @property
    def device(self) -> torch.device:
        return self.obs_traj.device

    def flat(self, x: torch.Tensor) -> torch.Tensor:
        """[B, N, ...] -> [A, ...] (scene-major)."""
        return x.reshape(self.A, *x.shape[2:])

    def unflat(self, x: torch.Tensor) -> torch.Tensor:
        """[A, ...] -> [B, N, ...]."""
        return x.reshape(self.B, self.N, *x.shape[1:])

    @property
    def obs_vel(self) -> torch.Tensor:
        """[B, N, T_obs, 2] displacements per step (zero at the first step and next to gaps)."""
        d = self.obs_traj[:, :, 1:] - self.obs_traj[:, :, :-1]
        ok = self.obs_valid[:, :, 1:] & self.obs_valid[:, :, :-1]
        d = torch.where(ok[..., None], d, torch.zeros_like(d))
        return torch.cat([torch.zeros_like(d[:, :, :1]), d], dim=2)

    @property
    def last_obs(self) -> torch.Tensor:
        """[B, N, 2] position at the last observed step."""
        return self.obs_traj[:, :, -1]

    def fut_traj_original(self) -> torch.Tensor:
        return self.fut_traj @ self.rotation[:, None] + self.origin[:, None, None]

    def obs_traj_original(self) -> torch.Tensor:
        return self.obs_traj @ self.rotation[:, None] + self.origin[:, None, None]

    def to(self, device=None, dtype: Optional[torch.dtype] = None, non_blocking: bool = False) -> "Batch":
        """The batch on ``device``, its floating fields cast to ``dtype`` (masks, classes and seeds
        keep theirs); ``non_blocking`` copies from pinned memory asynchronously."""

        def move(x: torch.Tensor) -> torch.Tensor:
            cast = dtype if dtype is not None and x.is_floating_point() else None
            return x.to(device=device, dtype=cast, non_blocking=non_blocking)

        return attrs.evolve(self, **{name: move(x) for name, x in self._tensors().items()})

    def pin_memory(self) -> "Batch":
        """The batch in page-locked host memory, so ``to(cuda, non_blocking=True)`` overlaps."""
        return attrs.evolve(self, **{name: x.pin_memory() for name, x in self._tensors().items()})

    def _tensors(self) -> dict:
        return {f.name: getattr(self, f.name) for f in attrs.fields(Batch)
                if isinstance(getattr(self, f.name), torch.Tensor)}

    def select(self, index) -> "Batch":
        """The sub-batch of the scenes at ``index`` (a list or slice of scene positions)."""
        idx = list(range(self.B))[index] if isinstance(index, slice) else list(index)
        t = torch.as_tensor(idx, dtype=torch.long, device=self.device)
        changes = {
            f.name: getattr(self, f.name).index_select(0, t)
            for f in attrs.fields(Batch)
            if isinstance(getattr(self, f.name), torch.Tensor)
        }
        return attrs.evolve(self, meta=[self.meta[i] for i in idx], **changes)

    def gather_agents(self, index: torch.Tensor, slot_valid: torch.Tensor) -> "Batch":
        """The batch of agents ``index`` [B, M] (positions in each scene), slots where ``slot_valid``
        [B, M] is False padded exactly as ``collate`` pads (zeros, every mask False)."""
        rows = torch.arange(self.B, device=self.device)[:, None]
        changes = {}
        for name in AGENT_FIELDS:
            x = getattr(self, name)
            if x is None:
                continue
            x = x[rows, index]
            keep = slot_valid.reshape(*slot_valid.shape, *([1] * (x.dim() - 2)))
            changes[name] = x & keep if x.dtype == torch.bool else torch.where(keep, x, torch.zeros_like(x))
        return attrs.evolve(self, **changes)


def rotation_matrix(angle: torch.Tensor) -> torch.Tensor:
    """[...] angles -> [..., 2, 2] matrices R with ``x @ R.T`` turning x by ``angle``."""
    c, s = torch.cos(angle), torch.sin(angle)
    return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)


def collate(
    scenes: Sequence[Scene],
    pose: str = "none",
    rotate: bool = False,
    joints: Optional[Sequence[int]] = None,
) -> Batch:
    """Pad ``scenes`` to their largest N and normalise them (see the module docstring).

    ``pose`` picks the pose kind carried (both may be in the scenes); ``joints`` keeps only those
    joint indices of it (joint-subset experiments).
    """
    if pose not in POSE_KINDS:
        raise SceneError(f"pose must be one of {', '.join(POSE_KINDS)}, got {pose!r}")
    if not scenes:
        raise SceneError("cannot collate an empty list of scenes")
    protocol = scenes[0].meta.protocol
    obs, pred = protocol.obs_len, protocol.pred_len
    b, n, t = len(scenes), max(s.num_agents for s in scenes), protocol.seq_len
    traj = np.zeros((b, n, t, 2), np.float32)
    valid = np.zeros((b, n, t), bool)
    agent_valid = np.zeros((b, n), bool)
    agent_class = np.zeros((b, n), np.int64)
    pose_arr = mask_arr = None
    skeleton = None
    if pose != "none":
        first = scenes[0]
        skeleton = getattr(first.meta, f"skeleton{pose}")
        if getattr(first, f"pose{pose}") is None:
            raise SceneError(f"scene {first.meta.scene_id} of {first.meta.dataset} has no {pose} pose")
        num_joints = getattr(first, f"pose{pose}").shape[2]
        dim = 3 if pose == "3d" else 2
        pose_arr = np.zeros((b, n, obs, num_joints, dim), np.float32)
        mask_arr = np.zeros((b, n, obs, num_joints), bool)
    for i, s in enumerate(scenes):
        if s.meta.protocol != protocol:
            raise SceneError(f"scene {s.meta.scene_id}: protocol {s.meta.protocol} differs from the batch's {protocol}")
        k = s.num_agents
        traj[i, :k], valid[i, :k] = s.traj, s.valid
        agent_valid[i, :k] = True
        agent_class[i, :k] = s.agent_class
        if pose != "none":
            p = getattr(s, f"pose{pose}")
            if p is None or p.shape[2] != num_joints:
                raise SceneError(f"scene {s.meta.scene_id} of {s.meta.dataset}: expected {pose} pose with {num_joints} joints")
            pose_arr[i, :k] = p[:, :obs]
            mask_arr[i, :k] = getattr(s, f"joint_valid{pose}")[:, :obs]
            if pose == "2d":
                pose_arr[i] /= s.meta.pose2d_scale

    traj_t = torch.from_numpy(traj)
    valid_t = torch.from_numpy(valid)
    origin = traj_t[:, 0, obs - 1].clone()  # [B, 2]
    if rotate:
        before = max(obs - 2, 0)  # one observed step: no heading (obs - 2 would wrap to the future)
        heading = traj_t[:, 0, obs - 1] - traj_t[:, 0, before]
        moving = valid_t[:, 0, before] & (heading.norm(dim=-1) > 1e-6)
        angle = torch.where(moving, torch.atan2(heading[:, 1], heading[:, 0]), torch.zeros_like(heading[:, 0]))
        rotation = rotation_matrix(-angle)  # turns the heading onto +x
    else:
        rotation = torch.eye(2, dtype=traj_t.dtype).expand(b, 2, 2).clone()
    norm = (traj_t - origin[:, None, None]) @ rotation.transpose(-1, -2)[:, None]
    norm = torch.where(valid_t[..., None], norm, torch.zeros_like(norm))

    pose_t = mask_t = None
    if pose != "none":
        pose_t, mask_t = torch.from_numpy(pose_arr), torch.from_numpy(mask_arr)
        if joints is not None:
            index = torch.as_tensor(list(joints), dtype=torch.long)
            pose_t, mask_t = pose_t.index_select(3, index), mask_t.index_select(3, index)
        if pose == "3d" and rotate:
            pose_t = _rotate_pose3d(pose_t, rotation)
        pose_t = torch.where(mask_t[..., None], pose_t, torch.zeros_like(pose_t))

    return Batch(
        obs_traj=norm[:, :, :obs].contiguous(),
        fut_traj=norm[:, :, obs:].contiguous(),
        obs_valid=valid_t[:, :, :obs].contiguous(),
        fut_valid=valid_t[:, :, obs:].contiguous(),
        agent_valid=torch.from_numpy(agent_valid),
        agent_class=torch.from_numpy(agent_class),
        origin=origin,
        rotation=rotation,
        meta=[s.meta for s in scenes],
        dt=protocol.dt,
        pose_kind=pose,
        obs_pose=pose_t,
        pose_mask=mask_t,
        skeleton=skeleton,
        scene_seed=torch.tensor([scene_seed(s.meta) for s in scenes], dtype=torch.int64),
    )


def scene_seed(meta: SceneMeta) -> int:
    """A stable 32-bit seed of a scene (its dataset and id), for per-scene seeded noise."""
    return zlib.crc32(f"{meta.dataset}/{meta.scene_id}".encode())


def _rotate_pose3d(pose: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """Turn the horizontal axes of [B, N, T, J, 3] pose by ``rotation`` [B, 2, 2] (x @ R.T)."""
    xy = pose[..., :2] @ rotation.transpose(-1, -2)[:, None, None]
    return torch.cat([xy, pose[..., 2:]], dim=-1)


def augment_rotation(batch: Batch, generator: Optional[torch.Generator] = None) -> Batch:
    """Turn every scene by a random angle about its origin, 3D pose with it; 2D pixel pose stays.

    The batch's ``rotation`` is updated so ``Prediction.to_original`` still maps back exactly.
    """
    where = generator.device if generator is not None else batch.device  # the draws stay those of the seed
    angle = torch.rand(batch.B, generator=generator, dtype=torch.float32, device=where) * (2 * math.pi)
    q = rotation_matrix(angle).to(device=batch.device, dtype=batch.obs_traj.dtype)
    qt = q.transpose(-1, -2)[:, None]
    changes = dict(
        obs_traj=torch.where(batch.obs_valid[..., None], batch.obs_traj @ qt, batch.obs_traj),
        fut_traj=torch.where(batch.fut_valid[..., None], batch.fut_traj @ qt, batch.fut_traj),
        rotation=q @ batch.rotation,
    )
    if batch.pose_kind == "3d":
        changes["obs_pose"] = _rotate_pose3d(batch.obs_pose, q)
    return attrs.evolve(batch, **changes)
