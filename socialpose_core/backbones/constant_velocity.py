"""The constant-velocity baseline: the last observed displacement, repeated (Schöller et al. 2020)."""

from __future__ import annotations

import torch
from torch import nn

from socialpose_core.backbone import Backbone
from socialpose_core.features import Features, Prediction


class VelocityEncoder(nn.Module):
    def forward(self, batch, pose):
        vel = batch.flat(batch.obs_vel)  # [A, T, 2]
        return Features.from_steps(vel, batch.flat(batch.obs_valid))


class ExtrapolationDecoder(nn.Module):
    def forward(self, features, batch, pose):
        vel = features.final[:, :2]  # the displacement at the last observed step
        steps = torch.arange(1, batch.pred_len + 1, dtype=vel.dtype, device=vel.device)
        traj = batch.flat(batch.last_obs)[:, None] + steps[None, :, None] * vel[:, None]
        traj = batch.unflat(traj)[:, :, None]  # [B, N, 1, T_pred, 2]
        valid = batch.agent_valid & batch.obs_valid[:, :, -1]
        return Prediction(traj=traj, mode_logits=vel.new_zeros(batch.B, batch.N, 1), pred_valid=valid)


class ConstantVelocity(Backbone):
    name = "constant_velocity"
    kind = "staged"
    capabilities = frozenset({"no_parameters", "ignores_pose"})
    description = "repeat the last observed displacement (a strong sanity baseline)"

    def traj_width(self) -> int:
        return 2

    def build_sequence_encoder(self, widths, interaction=None):
        return VelocityEncoder()

    def build_decoder(self, widths, interaction=None):
        return ExtrapolationDecoder()
