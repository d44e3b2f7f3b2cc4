"""Trajectory Transformer (Giuliari et al., ICPR 2020): an encoder-decoder Transformer on velocities.

Staged and interaction-free: each agent is encoded and decoded on its own.

    sequence encoder   observed velocities / velocity_scale -> Linear * sqrt(d) + sinusoidal time
                       encoding -> pre-norm Transformer encoder            H_traj [A, T_obs, d]
    interaction        identity (the fused H_traj ⊕ H_pose per step *is* the decoder's memory)
    decoder            one learned query per future step + time encoding -> pre-norm Transformer
                       decoder (self-attention over the future steps, cross-attention to the
                       memory) -> velocities -> positions by summation

Decoding is non-autoregressive (all future steps at once from learned queries, as in DETR-style
decoders) where the reference decodes autoregressively from a start token at test time: one
decoder pass instead of T_pred, no exposure bias, the same model in training and evaluation.
Velocities are per second divided by ``velocity_scale`` (the reference standardises by the
training set's mean and std, which a model built before the data cannot know). Loss: MSE.
"""

from __future__ import annotations

import math

import attrs
import torch
import torch.nn.functional as F
from torch import nn

from socialpose_core.backbone import Backbone, TrainDefaults
from socialpose_core.features import Features, Prediction
from socialpose_core.pose_encoder import sinusoidal_encoding


@attrs.frozen
class TrajectoryTransformerConfig:
    """The Trajectory Transformer's recipe (docs/backbones_attention.md). The paper §IV-D states only
    its loss (MSE, "the standard MSE loss for the remaining methods"); everything else is
    FGiuliari/Trajectory-Transformer at baec1a1fe33f3c04bacb7ba563ae9cdac110d049.

    d_model 512: train_individualTF.py:28 (``--emb_size``). layers 6: :30. heads 8: :29.
    ff 2048: :110 (``d_ff=2048``). dropout 0.1: :31 (the attention's own dropout is 0.1 too,
    individual_TF.py:26 -> transformer/multihead_attention.py:10).
    velocity_scale 1.0: ours; the reference standardises velocities by the training set's mean and
        std (train_individualTF.py:127-138), which a model built before the data cannot know.
    """

    d_model: int = 512
    layers: int = 6
    heads: int = 8
    ff: int = 2048
    dropout: float = 0.1
    velocity_scale: float = 1.0


def never_empty(allowed: torch.Tensor) -> torch.Tensor:
    """A query row with no key to read reads all of them (its output is never used), instead of NaN."""
    return allowed | ~allowed.any(dim=-1, keepdim=True)


class Attention(nn.Module):
    """Multi-head attention; ``allowed`` [batch, Lq or 1, Lk] (bool) names the keys each query reads."""

    def __init__(self, dim: int, heads: int, dropout: float):
        super().__init__()
        if dim % heads:
            raise ValueError(f"trajectory_transformer: width {dim} is not divisible by {heads} heads")
        self.heads, self.dropout = heads, dropout
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x, context, allowed=None):
        b, lq, d = x.shape
        lk, h = context.shape[1], self.heads
        q = self.q(x).view(b, lq, h, d // h).transpose(1, 2)
        k, v = self.kv(context).view(b, lk, 2, h, d // h).permute(2, 0, 3, 1, 4)
        mask = None if allowed is None else allowed[:, None]
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0)
        return self.out(y.transpose(1, 2).reshape(b, lq, d))


def feed_forward(c: TrajectoryTransformerConfig) -> nn.Module:
    return nn.Sequential(nn.Linear(c.d_model, c.ff), nn.ReLU(), nn.Dropout(c.dropout), nn.Linear(c.ff, c.d_model))


class EncoderLayer(nn.Module):
    """Pre-norm: x + attn(norm(x)), x + ff(norm(x)) (the reference's annotated-Transformer layers)."""

    def __init__(self, c: TrajectoryTransformerConfig):
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(c.d_model), nn.LayerNorm(c.d_model)
        self.attn = Attention(c.d_model, c.heads, c.dropout)
        self.ff = feed_forward(c)
        self.drop = nn.Dropout(c.dropout)

    def forward(self, x, allowed):
        h = self.norm1(x)
        x = x + self.drop(self.attn(h, h, allowed))
        return x + self.drop(self.ff(self.norm2(x)))


class DecoderLayer(nn.Module):
    def __init__(self, c: TrajectoryTransformerConfig):
        super().__init__()
        self.norm1, self.norm2, self.norm3 = (nn.LayerNorm(c.d_model) for _ in range(3))
        self.self_attn = Attention(c.d_model, c.heads, c.dropout)
        self.cross_attn = Attention(c.d_model, c.heads, c.dropout)
        self.ff = feed_forward(c)
        self.drop = nn.Dropout(c.dropout)

    def forward(self, x, memory, memory_allowed):
        h = self.norm1(x)
        x = x + self.drop(self.self_attn(h, h))
        x = x + self.drop(self.cross_attn(self.norm2(x), memory, memory_allowed))
        return x + self.drop(self.ff(self.norm3(x)))


def reference_init(module: nn.Module) -> nn.Module:
    """Every weight of more than one dimension xavier-uniform, as the reference (individual_TF.py:41-43)."""
    for p in module.parameters():
        if p.dim() > 1:
            nn.init.xavier_uniform_(p)
    return module


def velocity_mask(batch) -> torch.Tensor:
    """[A, T_obs] steps with a known displacement (the step and the one before it observed)."""
    valid = batch.flat(batch.obs_valid)
    return torch.cat([torch.zeros_like(valid[:, :1]), valid[:, 1:] & valid[:, :-1]], dim=1)


class VelocityEncoder(nn.Module):
    """Observed velocities -> Transformer encoder states at every observed step."""

    def __init__(self, c: TrajectoryTransformerConfig, obs_len: int):
        super().__init__()
        self.config = c
        self.embed = nn.Linear(2, c.d_model)
        self.register_buffer("time_encoding", sinusoidal_encoding(obs_len, c.d_model), persistent=False)
        self.layers = nn.ModuleList(EncoderLayer(c) for _ in range(c.layers))
        self.norm = nn.LayerNorm(c.d_model)
        self.drop = nn.Dropout(c.dropout)
        reference_init(self)

    def forward(self, batch, pose):
        c = self.config
        mask = velocity_mask(batch)  # [A, T]
        vel = batch.flat(batch.obs_vel) / (batch.dt * c.velocity_scale)
        x = self.embed(vel) * math.sqrt(c.d_model) + self.time_encoding[: vel.shape[1]]
        x = self.drop(x)
        allowed = never_empty(mask)[:, None, :]
        for layer in self.layers:
            x = layer(x, allowed)
        return Features.from_steps(self.norm(x), mask)


class QueryDecoder(nn.Module):
    """Learned future-step queries cross-attend to the (fused) memory; velocities summed to positions."""

    def __init__(self, c: TrajectoryTransformerConfig, in_dim: int, obs_len: int, pred_len: int):
        super().__init__()
        self.config = c
        # with pose the fused memory (d_model + d_pose) is projected to the decoder's width
        self.memory_projection = nn.Identity() if in_dim == c.d_model else nn.Linear(in_dim, c.d_model)
        self.queries = nn.Parameter(torch.randn(pred_len, c.d_model) * 0.02)
        self.register_buffer("time_encoding", sinusoidal_encoding(obs_len + pred_len, c.d_model), persistent=False)
        self.layers = nn.ModuleList(DecoderLayer(c) for _ in range(c.layers))
        self.norm = nn.LayerNorm(c.d_model)
        self.out = nn.Linear(c.d_model, 2)
        reference_init(self)

    def forward(self, features, batch, pose):
        c = self.config
        t_obs, t = batch.obs_len, batch.pred_len
        if (t_obs, t) != (self.time_encoding.shape[0] - self.queries.shape[0], self.queries.shape[0]):
            raise ValueError(f"trajectory_transformer was built for {self.time_encoding.shape[0] - self.queries.shape[0]} + "
                             f"{self.queries.shape[0]} steps, the batch has {t_obs} + {t}")
        memory = self.memory_projection(features.per_step)  # [A, T_obs, d]
        allowed = never_empty(features.mask)[:, None, :]
        x = (self.queries + self.time_encoding[t_obs:]).expand(memory.shape[0], t, c.d_model)
        for layer in self.layers:
            x = layer(x, memory, allowed)
        vel = self.out(self.norm(x)) * (batch.dt * c.velocity_scale)  # [A, T_pred, 2]
        start = Features.from_steps(batch.flat(batch.obs_traj), batch.flat(batch.obs_valid)).final
        traj = batch.unflat(start[:, None] + vel.cumsum(dim=1))[:, :, None]  # [B, N, 1, T_pred, 2]
        valid = batch.agent_valid & batch.obs_valid[:, :, -1]
        return Prediction(traj=traj, mode_logits=torch.zeros(batch.B, batch.N, 1, device=traj.device), pred_valid=valid)


class TrajectoryTransformer(Backbone):
    name = "trajectory_transformer"
    kind = "staged"
    Config = TrajectoryTransformerConfig
    smoke_config = {"d_model": 32, "layers": 1, "heads": 2, "ff": 64, "dropout": 0.0}
    # batch 100, 240 epochs: README.md:32, the authors' command (train_individualTF.py:35-36's 1500
    # and 70 are the argparse defaults); no gradient clipping, no weight decay: train_individualTF.py:
    # 120-121, 168-169. The reference's Noam schedule (warm-up over 10 epochs, :43 and :120, factor 1,
    # peak d^-0.5 (10 epochs' steps)^-0.5, 8e-4 at 300 steps an epoch) is a per-step rate the engine's
    # per-epoch step decay cannot express: lr 5e-4 halved every 10 epochs here (a deliberate difference)
    train_defaults = TrainDefaults(lr=5e-4, lr_step=10, lr_gamma=0.5, batch_size=100, epochs=240,
                                   weight_decay=0.0, grad_clip=None)
    description = "Trajectory Transformer: encoder-decoder Transformer on velocities, no interaction"

    def traj_width(self) -> int:
        return self.config.d_model

    def build_sequence_encoder(self, widths, interaction=None):
        return VelocityEncoder(self.config, widths.obs_len)

    def build_decoder(self, widths, interaction=None):
        return QueryDecoder(self.config, widths.interaction, widths.obs_len, widths.pred_len)

    def configure_optimizers(self, model, lr: float, weight_decay: float):
        params = [p for p in model.parameters() if p.requires_grad]
        # betas (0.9, 0.98), eps 1e-9: train_individualTF.py:121
        return [torch.optim.Adam(params, lr=lr, betas=(0.9, 0.98), eps=1e-9, weight_decay=weight_decay)]
