"""Training losses shared by backbones (their own losses live with them).

``primary_only``: the loss covers agent 0 of each scene alone, as Trajnet++ trains ("Loss wrt
primary tracks of each scene only", trajnetbaselines/lstm/trainer.py:262-263,
vita-epfl/trajnetplusplusbaselines@99a6e9d); otherwise every agent the model predicts with a
known future.
"""

from __future__ import annotations

import torch


def loss_mask(batch, prediction, primary_only: bool = False) -> torch.Tensor:
    """[B, N, T_pred] float: steps with a known future of agents the model predicts (agent 0 alone
    with primary_only); its sum normalises both losses (a data-parallel rank's share)."""
    agents = prediction.pred_valid & batch.agent_valid
    if primary_only:
        agents = agents & (torch.arange(batch.N, device=agents.device) == 0)
    return (batch.fut_valid & agents[..., None]).float()


def mse_loss(prediction, batch, primary_only: bool = False) -> torch.Tensor:
    """Mean squared error of the most likely mode over known future steps (paper §IV-D)."""
    err = ((prediction.most_likely() - batch.fut_traj) ** 2).sum(-1)  # [B, N, T]
    mask = loss_mask(batch, prediction, primary_only)
    return (err * mask).sum() / mask.sum().clamp_min(1.0)


def best_of_k_loss(prediction, batch, primary_only: bool = False) -> torch.Tensor:
    """Variety loss: squared error of each agent's best mode (Gupta et al. 2018)."""
    err = ((prediction.traj - batch.fut_traj[:, :, None]) ** 2).sum(-1)  # [B, N, K, T]
    mask = loss_mask(batch, prediction, primary_only)
    per_mode = (err * mask[:, :, None]).sum(-1)  # [B, N, K]
    best = per_mode.min(dim=-1).values
    return best.sum() / mask.sum().clamp_min(1.0)
