"""Pose corruption for the robustness experiments (paper §IV-H: Tables "noisy pose" and "partial 2D pose").

Every function takes a collated :class:`~socialpose_core.batch.Batch` and returns a new one whose
``obs_pose`` / ``pose_mask`` are corrupted; trajectories are untouched. Missing keypoints are
always expressed the way the data pipeline expresses them (paper §IV-H: zero padding): the joint's
``pose_mask`` entry is False and its coordinates are 0 — never NaN.

Randomness is per scene and seeded: each scene draws from a counter-based hash of its identity
(``Batch.scene_seed``), the corruption's kind, the ``seed`` argument and the element's index
(the hash of ``modules.scene_normal``), so a scene is corrupted the same way alone or in any batch, in every
epoch and in every run with the same seed, without a Python loop over scenes.

Units: noise ``std`` is in the batch's pose units — metres for 3D pose, and for 2D pose the
dataset's ``pose2d_scale`` (about one person height in pixels), the units the encoder reads.

A corruption spec (``TrainConfig.pose_corruption``, or ``apply`` here) is a dict or a list of
dicts applied in order::

    {"kind": "gaussian", "std": 0.1, "fraction": 0.5}    # noise on 50% of the scenes (all their agents)
    {"kind": "occlude", "p": 0.5, "subsets": ["arms", "legs"]}   # each limb joint, each frame
    {"kind": "remove", "subset": "right_leg"}            # those joints in every frame
    {"kind": "drop_frames", "p": 0.5}                    # whole observed frames missing
"""

from __future__ import annotations

import math
import zlib
from typing import Optional, Sequence

import attrs
import torch

from socialpose_core.modules import _MASK, _mix

KINDS = ("gaussian", "occlude", "remove", "drop_frames")


def _salt(kind: str, seed: int) -> int:
    return (zlib.crc32(kind.encode()) + 1_000_003 * int(seed)) & 0x7FFFFFFF


def _uniform(batch, shape, kind: str, seed: int, stream: int = 0) -> torch.Tensor:
    """Per-scene uniforms [B, *shape] in (0, 1) from a counter-based hash of (scene, kind, seed, index).

    The index is the row-major position over ``shape``, so agent n's numbers do not depend on how
    many agents the batch pads to: a scene is corrupted the same way alone or in any batch.
    """
    count = 1
    for s in shape:
        count *= s
    idx = torch.arange(count, dtype=torch.int64, device=batch.scene_seed.device) + (stream << 40)
    key = (batch.scene_seed.to(torch.int64)[:, None] * 0x9E3779B1 + _salt(kind, seed) * 0x85EBCA77 + idx[None]) & _MASK
    u = ((_mix(key) >> 38).to(torch.float64) + 0.5) / float(1 << 24)
    return u.to(torch.float32).reshape(batch.scene_seed.shape[0], *shape)


def _normal(batch, shape, kind: str, seed: int) -> torch.Tensor:
    """Per-scene standard normals [B, *shape] (Box-Muller on two independent uniform streams)."""
    u1, u2 = _uniform(batch, shape, kind, seed, 0).double(), _uniform(batch, shape, kind, seed, 1).double()
    return (torch.sqrt(-2.0 * torch.log(u1)) * torch.cos(2 * math.pi * u2)).float()


def _require_pose(batch):
    if batch.obs_pose is None or batch.pose_mask is None:
        raise ValueError("pose corruption: the batch carries no pose (collate it with pose='2d' or '3d')")


def _with_mask(batch, mask: torch.Tensor, pose: Optional[torch.Tensor] = None):
    """The batch with ``mask`` as its pose mask and the hidden joints zero-filled."""
    pose = batch.obs_pose if pose is None else pose
    pose = torch.where(mask[..., None], pose, torch.zeros_like(pose))
    return attrs.evolve(batch, obs_pose=pose, pose_mask=mask)


def joint_names(batch, names: Optional[Sequence[str]] = None) -> list[str]:
    """Names of the batch's joint axis: ``names`` if given, else its skeleton's (all joints)."""
    from socialpose_core.skeletons import get_skeleton

    j = batch.obs_pose.shape[3]
    if names is not None:
        names = list(names)
        if len(names) != j:
            raise ValueError(f"pose corruption: {len(names)} joint names for a batch with {j} joints")
        return names
    skeleton = get_skeleton(batch.skeleton)
    if skeleton.num_joints != j:
        raise ValueError(f"pose corruption: the batch holds {j} of {skeleton.name}'s {skeleton.num_joints} joints; "
                         "pass the names of the kept joints")
    return list(skeleton.joints)


def select_joints(batch, subsets: Sequence[str], names: Optional[Sequence[str]] = None) -> torch.Tensor:
    """Bool [J]: the batch's joints that belong to any of the named subsets (or are named)."""
    from socialpose_core.skeletons import get_skeleton

    skeleton = get_skeleton(batch.skeleton)
    wanted = set()
    for s in subsets:
        wanted |= set(skeleton.subsets[s]) if s in skeleton.subsets else {skeleton.joints[skeleton.index(s)]}
    have = joint_names(batch, names)
    return torch.tensor([n in wanted for n in have], dtype=torch.bool)


def add_gaussian_noise(batch, std: float, fraction: float = 1.0, seed: int = 0):
    """Zero-mean Gaussian noise of ``std`` on every known keypoint of a ``fraction`` of the scenes.

    A scene is chosen (all its agents noisy) when its own uniform falls below ``fraction``; missing
    keypoints stay missing and zero.
    """
    _require_pose(batch)
    if std < 0 or not 0.0 <= fraction <= 1.0:
        raise ValueError(f"gaussian pose noise: std {std} must be >= 0 and fraction {fraction} in [0, 1]")
    chosen = _uniform(batch, (1,), "gaussian-scenes", seed)[:, 0] < fraction  # [B]
    noise = _normal(batch, tuple(batch.obs_pose.shape[1:]), "gaussian", seed) * std
    noise = noise * chosen[:, None, None, None, None].to(noise.dtype)
    return _with_mask(batch, batch.pose_mask, batch.obs_pose + noise.to(batch.obs_pose.dtype))


def occlude_joints(batch, p: float, subsets: Sequence[str] = ("arms", "legs"), seed: int = 0,
                   names: Optional[Sequence[str]] = None):
    """Random occlusion: each joint of ``subsets``, in each observed frame of each agent, is hidden
    with probability ``p`` (the paper's "random leg and arm occlusion", 50%)."""
    _require_pose(batch)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"joint occlusion: p {p} must be in [0, 1]")
    limb = select_joints(batch, subsets, names)  # [J]
    hide = (_uniform(batch, batch.pose_mask.shape[1:], "occlude", seed) < p) & limb
    return _with_mask(batch, batch.pose_mask & ~hide)


def remove_joints(batch, subset: str | Sequence[str] = "right_leg", names: Optional[Sequence[str]] = None):
    """Structured removal: the joints of ``subset`` missing in every frame of every agent."""
    _require_pose(batch)
    subsets = [subset] if isinstance(subset, str) else list(subset)
    gone = select_joints(batch, subsets, names)
    return _with_mask(batch, batch.pose_mask & ~gone)


def drop_frames(batch, p: float, seed: int = 0):
    """Complete-frame occlusion: each observed frame of each agent loses all its keypoints with
    probability ``p`` (the trajectory of that frame stays)."""
    _require_pose(batch)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"frame dropping: p {p} must be in [0, 1]")
    hide = _uniform(batch, batch.pose_mask.shape[1:3], "drop_frames", seed) < p  # [B, N, T]
    return _with_mask(batch, batch.pose_mask & ~hide[..., None])


def apply(batch, spec, seed: int = 0, names: Optional[Sequence[str]] = None):
    """Apply a corruption spec (a dict, a list of dicts, or None) to ``batch``."""
    if not spec:
        return batch
    for one in [spec] if isinstance(spec, dict) else list(spec):
        one = dict(one)
        kind = one.pop("kind", None)
        s = int(one.pop("seed", seed))
        try:
            if kind == "gaussian":
                batch = add_gaussian_noise(batch, float(one.pop("std")), float(one.pop("fraction", 1.0)), s)
            elif kind == "occlude":
                batch = occlude_joints(batch, float(one.pop("p")), tuple(one.pop("subsets", ("arms", "legs"))), s, names)
            elif kind == "remove":
                batch = remove_joints(batch, one.pop("subset", "right_leg"), names)
            elif kind == "drop_frames":
                batch = drop_frames(batch, float(one.pop("p")), s)
            else:
                raise ValueError(f"pose corruption kind {kind!r}: expected one of {', '.join(KINDS)}")
        except KeyError as exc:
            raise ValueError(f"pose corruption {kind}: missing or unknown {exc.args[0]!r}") from None
        if one:
            raise ValueError(f"pose corruption {kind}: unknown options {sorted(one)}")
    return batch
