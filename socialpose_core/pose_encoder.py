"""The Social-Pose pose encoder (paper §III-B) and its ablation variants.

Each agent's observed poses are encoded on their own (the social part is the backbone's
interaction encoder). Three variants share one interface, ``forward(pose, joint_mask,
step_mask) -> Features`` (+ attention on request):

- ``transformer`` (the paper's): one token per frame, embedding of the frame's keypoints plus the
  sinusoidal encoding of its time step, through a Transformer encoder;
- ``joint_token``: one token per joint per frame (joint embedding + time encoding), so attention
  weights give per-joint maps directly;
- ``lstm``: an LSTM over the frame embeddings (ablation, paper Table "pose encoders").

Missing keypoints are zero-filled, the paper's zero padding (§IV-G, "Robustness to Partial 2D
Pose Input"): a frame with no known joint is a zero-pose token like any other (``missing_frame =
"zero_token"``, the default), so the complete-frame occlusion experiment feeds the encoder what
the paper's does. ``missing_frame = "masked"`` instead drops such frames from attention and from
``final`` (the behaviour up to eca664a). Steps where the agent is not observed at
all (``step_mask`` False) are masked in both.
"""

from __future__ import annotations

import math

import attrs
import torch
import torch.nn.functional as F
from torch import nn

from socialpose_core.features import Features

POSE_ENCODER_KINDS = ("transformer", "joint_token", "lstm")
MISSING_FRAME_MODES = ("zero_token", "masked")


@attrs.frozen
class PoseEncoderConfig:
    kind: str = "transformer"
    d_pose: int = 64  # the paper gives no size; 64 = half the 128 trajectory width it keeps
    layers: int = 2  # as the AutoBots encoder the paper pairs it with
    heads: int = 4
    ff_mult: int = 2
    dropout: float = 0.0
    missing_frame: str = "zero_token"  # paper §IV-G (partial 2D pose): missing joints (and whole frames) are zero padding

    def __attrs_post_init__(self):
        if self.kind not in POSE_ENCODER_KINDS:
            raise ValueError(f"pose encoder must be one of {', '.join(POSE_ENCODER_KINDS)}, got {self.kind!r}")
        if self.missing_frame not in MISSING_FRAME_MODES:
            raise ValueError(f"pose encoder missing_frame must be one of {', '.join(MISSING_FRAME_MODES)}, "
                             f"got {self.missing_frame!r}")
        if self.d_pose % self.heads:
            raise ValueError(f"pose encoder width {self.d_pose} is not divisible by its {self.heads} heads")


def sinusoidal_encoding(length: int, dim: int) -> torch.Tensor:
    """[length, dim] sin/cos encoding of Vaswani et al.: PE[t, 2i] = sin(t / 10000^(2i/D)),
    PE[t, 2i+1] = cos(t / 10000^(2i/D)). The paper's eq. 1 prints sin((t/10000)^(d/D)), a typo.

    Computed on the CPU, then moved to the default device: under ``torch.device("meta")`` (the
    checkpoint's shape probe) the first ``arange`` would import torch._dynamo, 4.7 s.
    """
    t = torch.arange(length, dtype=torch.float32, device="cpu")[:, None]
    i = torch.arange(0, dim, 2, dtype=torch.float32, device="cpu")
    angle = t / torch.pow(10000.0, i / dim)
    pe = torch.zeros(length, dim, device="cpu")
    pe[:, 0::2] = torch.sin(angle)
    pe[:, 1::2] = torch.cos(angle[:, : dim // 2])
    return pe.to(torch.get_default_device())


class SelfAttention(nn.Module):
    def __init__(self, dim: int, heads: int, dropout: float):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)
        self.dropout = dropout

    def forward(self, x, key_mask, return_attention: bool = False):
        a, length, dim = x.shape
        q, k, v = self.qkv(x).view(a, length, 3, self.heads, dim // self.heads).permute(2, 0, 3, 1, 4)
        allowed = key_mask[:, None, None, :]  # [A, 1, 1, L]
        if return_attention:
            scores = (q @ k.transpose(-1, -2)) / math.sqrt(q.shape[-1])
            weights = scores.masked_fill(~allowed, float("-inf")).softmax(dim=-1)
            y = weights @ v
        else:
            weights = None
            y = F.scaled_dot_product_attention(
                q, k, v, attn_mask=allowed, dropout_p=self.dropout if self.training else 0.0
            )
        return self.out(y.transpose(1, 2).reshape(a, length, dim)), weights


class Block(nn.Module):
    """Self-attention and feed-forward, each with a residual connection (paper eq. 3), pre-norm."""

    def __init__(self, dim: int, heads: int, ff_mult: int, dropout: float):
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn = SelfAttention(dim, heads, dropout)
        self.ff = nn.Sequential(nn.Linear(dim, ff_mult * dim), nn.GELU(), nn.Linear(ff_mult * dim, dim))
        self.drop = nn.Dropout(dropout)

    def forward(self, x, key_mask, return_attention=False):
        y, weights = self.attn(self.norm1(x), key_mask, return_attention)
        x = x + self.drop(y)
        x = x + self.drop(self.ff(self.norm2(x)))
        return x, weights


class PoseEncoder(nn.Module):
    """Pose sequence [A, T_obs, J, C] -> Features [A, T_obs, d_pose]."""

    def __init__(self, num_joints: int, coord_dim: int, config: PoseEncoderConfig = PoseEncoderConfig(), max_len: int = 64):
        super().__init__()
        self.config = config
        self.num_joints, self.coord_dim = num_joints, coord_dim
        d = config.d_pose
        self.register_buffer("time_encoding", sinusoidal_encoding(max_len, d), persistent=False)
        if config.kind == "joint_token":
            self.embed = nn.Linear(coord_dim, d)
            self.joint_embedding = nn.Parameter(torch.randn(num_joints, d) * 0.02)
        else:
            self.embed = nn.Linear(num_joints * coord_dim, d)
        if config.kind == "lstm":
            self.lstm = nn.LSTM(d, d, num_layers=config.layers, batch_first=True)
        else:
            self.blocks = nn.ModuleList(Block(d, config.heads, config.ff_mult, config.dropout) for _ in range(config.layers))
            self.norm = nn.LayerNorm(d)

    @property
    def width(self) -> int:
        return self.config.d_pose

    def forward(self, pose, joint_mask, step_mask, return_attention: bool = False):
        """pose [A, T, J, C], joint_mask [A, T, J], step_mask [A, T] -> Features (, attention).

        attention: per layer [A, heads, L, L] with L = T (transformer) or T*J (joint_token).
        """
        a, t, j, c = pose.shape
        pose = torch.where(joint_mask[..., None], pose, torch.zeros_like(pose))  # zero padding
        zero_tokens = self.config.missing_frame == "zero_token"
        frame_mask = step_mask if zero_tokens else joint_mask.any(-1) & step_mask  # [A, T] frames that are tokens
        if self.config.kind == "joint_token":
            if zero_tokens:
                joint_mask = torch.ones_like(joint_mask)  # a missing joint is a zero token too
            return self._forward_joint_tokens(pose, joint_mask, step_mask, frame_mask, return_attention)
        x = self.embed(pose.reshape(a, t, j * c)) + self.time_encoding[:t]  # [A, T, d]
        if self.config.kind == "lstm":
            x, _ = self.lstm(x)
            features = Features.from_steps(x, frame_mask)
            return (features, []) if return_attention else features
        key_mask = _never_empty(frame_mask)
        attention = []
        for block in self.blocks:
            x, weights = block(x, key_mask, return_attention)
            attention.append(weights)
        features = Features.from_steps(self.norm(x), frame_mask)
        return (features, attention) if return_attention else features

    def _forward_joint_tokens(self, pose, joint_mask, step_mask, frame_mask, return_attention):
        a, t, j, _ = pose.shape
        x = self.embed(pose) + self.joint_embedding + self.time_encoding[:t, None]  # [A, T, J, d]
        x = x.reshape(a, t * j, -1)
        token_mask = (joint_mask & step_mask[..., None]).reshape(a, t * j)
        key_mask = _never_empty(token_mask)
        attention = []
        for block in self.blocks:
            x, weights = block(x, key_mask, return_attention)
            attention.append(weights)
        x = self.norm(x).reshape(a, t, j, -1)
        w = joint_mask.float()[..., None]
        per_step = (x * w).sum(2) / w.sum(2).clamp_min(1.0)  # mean over the frame's known joints
        features = Features.from_steps(per_step, frame_mask)
        return (features, attention) if return_attention else features


def _never_empty(mask: torch.Tensor) -> torch.Tensor:
    """Rows with nothing to attend to attend to everything (zeros), instead of producing NaN."""
    return mask | ~mask.any(dim=-1, keepdim=True)
