"""Trajectory Transformer (Giuliari et al., ICPR 2020): an encoder-decoder Transformer on velocities.

Staged and interaction-free: each agent is encoded and decoded on its own.

    sequence encoder   observed velocities / velocity_scale -> Linear * sqrt(d) + sinusoidal time
                       encoding -> pre-norm Transformer encoder            H_traj [A, T_obs, d]
    interaction        identity (the fused H_traj ⊕ H_pose per step *is* the decoder's memory)
    decoder            autoregressive, as the reference: a start token, then each step's velocity
                       -> Linear * sqrt(d) + time encoding -> pre-norm Transformer decoder (causal
                       self-attention, cross-attention to the memory) -> the next velocity;
                       teacher-forced in training, its own outputs fed back in evaluation;
                       positions by summation from the last observed one

``decoding="queries"`` decodes every step in one pass from learned per-step queries instead (one
decoder pass instead of T_pred, no exposure bias). Velocities are per second divided by
``velocity_scale`` (the reference standardises by the training set's mean and std, which a model
built before the data cannot know). Loss: MSE (paper §IV-D); teacher-forced, each step's position
is predicted from the true previous one, so it is the reference's per-step velocity error squared.
"""

from __future__ import annotations

import math

import attrs
import torch
import torch.nn.functional as F
from torch import nn

from socialpose_core.backbone import Backbone, TrainDefaults
from socialpose_core.engine.optim import Adam
from socialpose_core.features import Features, Prediction
from socialpose_core.neighbours import AgentRows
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
    decoding autoregressive: train_individualTF.py:150-164 (teacher forcing from the start token
        [0, 0, 1]), :194-203 (its outputs fed back one step at a time); "queries" is ours.
    """

    d_model: int = 512
    layers: int = 6
    heads: int = 8
    ff: int = 2048
    dropout: float = 0.1
    velocity_scale: float = 1.0
    decoding: str = attrs.field(default="autoregressive", validator=attrs.validators.in_(("autoregressive", "queries")))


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

    def forward(self, x, context, allowed=None, causal: bool = False):
        b, lq, d = x.shape
        lk, h = context.shape[1], self.heads
        q = self.q(x).view(b, lq, h, d // h).transpose(1, 2)
        k, v = self.kv(context).view(b, lk, 2, h, d // h).permute(2, 0, 3, 1, 4)
        mask = None if allowed is None else allowed[:, None]
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0,
                                           is_causal=causal)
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

    def forward(self, x, memory, memory_allowed, causal: bool = False):
        h = self.norm1(x)
        x = x + self.drop(self.self_attn(h, h, causal=causal))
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
        rows = AgentRows(batch.agent_valid)  # every agent alone: padded slots are never computed
        mask = velocity_mask(batch)  # [A, T]
        vel = rows.take(batch.flat(batch.obs_vel)) / (batch.dt * c.velocity_scale)
        # the reference's first token is the first velocity (src[:, 1:]) at time 0: step k reads k - 1
        steps = (torch.arange(vel.shape[1], device=vel.device) - 1).clamp_min(0)
        x = self.embed(vel) * math.sqrt(c.d_model) + self.time_encoding[steps]
        x = self.drop(x)
        allowed = never_empty(rows.take(mask))[:, None, :]
        for layer in self.layers:
            x = layer(x, allowed)
        return Features.from_steps(rows.put(self.norm(x)), mask)


def forward_fill(pos: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """[A, L, 2]: an unknown step takes the last known position before it (step 0 is always known)."""
    steps = torch.arange(pos.shape[1], device=pos.device).expand_as(valid)
    last = torch.where(valid, steps, torch.zeros_like(steps)).cummax(dim=1).values
    return pos.gather(1, last[..., None].expand_as(pos))


class VelocityDecoder(nn.Module):
    """The (fused) memory -> future velocities -> positions summed from the last observed one.

    ``autoregressive`` (the reference): the input is the start token (0, 0, 1), then each step's
    velocity with a 0 flag; in training the true velocities (teacher forcing), in evaluation its own.
    ``queries``: one learned query per future step, every step in one pass.
    """

    def __init__(self, c: TrajectoryTransformerConfig, in_dim: int, obs_len: int, pred_len: int):
        super().__init__()
        self.config = c
        self.obs_len, self.pred_len = obs_len, pred_len
        # with pose the fused memory (d_model + d_pose) is projected to the decoder's width
        self.memory_projection = nn.Identity() if in_dim == c.d_model else nn.Linear(in_dim, c.d_model)
        if c.decoding == "autoregressive":
            self.step_embed = nn.Linear(3, c.d_model)  # (vx, vy, start flag), train_individualTF.py:152-156
        else:
            self.queries = nn.Parameter(torch.randn(pred_len, c.d_model) * 0.02)
        self.register_buffer("time_encoding", sinusoidal_encoding(obs_len + pred_len, c.d_model), persistent=False)
        self.layers = nn.ModuleList(DecoderLayer(c) for _ in range(c.layers))
        self.norm = nn.LayerNorm(c.d_model)
        self.drop = nn.Dropout(c.dropout)
        # velocities only: the reference's third output channel is trained toward 0 (its loss's
        # mean |c|, train_individualTF.py:167) and fed back as the flag; 0 is fed back here
        self.out = nn.Linear(c.d_model, 2)
        reference_init(self)

    def decode(self, steps, memory, allowed):
        """[A, L, 3] velocity tokens -> [A, L, 2] the velocity after each (causal)."""
        c = self.config
        x = self.drop(self.step_embed(steps) * math.sqrt(c.d_model) + self.time_encoding[: steps.shape[1]])
        for layer in self.layers:
            x = layer(x, memory, allowed, causal=True)
        return self.out(self.norm(x))

    def forward(self, features, batch, pose):
        c = self.config
        t_obs, t = batch.obs_len, batch.pred_len
        if (t_obs, t) != (self.obs_len, self.pred_len):
            raise ValueError(f"trajectory_transformer was built for {self.obs_len} + {self.pred_len} steps, "
                             f"the batch has {t_obs} + {t}")
        valid = batch.agent_valid & batch.obs_valid[:, :, -1]
        rows = AgentRows(valid)  # only the predicted agents are decoded
        memory = self.memory_projection(rows.take(features.per_step))  # [P, T_obs, d]
        allowed = never_empty(rows.take(features.mask))[:, None, :]
        scale = batch.dt * c.velocity_scale
        start = rows.take(Features.from_steps(batch.flat(batch.obs_traj), batch.flat(batch.obs_valid)).final)  # [P, 2]
        a = memory.shape[0]
        if c.decoding == "queries":
            x = (self.queries + self.time_encoding[t_obs:]).expand(a, t, c.d_model)
            for layer in self.layers:
                x = layer(x, memory, allowed)
            positions = start[:, None] + (self.out(self.norm(x)) * scale).cumsum(dim=1)
        else:
            token = memory.new_tensor([0.0, 0.0, 1.0]).expand(a, 1, 3)
            if self.training:
                # teacher forcing: the true velocities in, each step's position from the true previous one
                fut_valid, fut_traj = rows.take(batch.flat(batch.fut_valid)), rows.take(batch.flat(batch.fut_traj))
                known = torch.cat([torch.ones_like(fut_valid[:, :1]), fut_valid], 1)
                path = forward_fill(torch.cat([start[:, None], fut_traj], dim=1), known)
                truth = (path[:, 1:] - path[:, :-1]) / scale  # [A, T, 2]
                steps = torch.cat([token, F.pad(truth[:, :-1], (0, 1))], dim=1)
                positions = path[:, :-1] + self.decode(steps, memory, allowed) * scale
            else:
                steps = token
                for _ in range(t):
                    nxt = self.decode(steps, memory, allowed)[:, -1:]
                    steps = torch.cat([steps, F.pad(nxt, (0, 1))], dim=1)
                positions = start[:, None] + (steps[:, 1:, :2] * scale).cumsum(dim=1)
        traj = batch.unflat(rows.put(positions))[:, :, None]  # [B, N, 1, T_pred, 2]
        return Prediction(traj=traj, mode_logits=traj.new_zeros(batch.B, batch.N, 1), pred_valid=valid)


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
        return VelocityDecoder(self.config, widths.interaction, widths.obs_len, widths.pred_len)

    def configure_optimizers(self, model, lr: float, weight_decay: float):
        params = [p for p in model.parameters() if p.requires_grad]
        # betas (0.9, 0.98), eps 1e-9: train_individualTF.py:121
        return [Adam(params, lr=lr, betas=(0.9, 0.98), eps=1e-9, weight_decay=weight_decay)]
