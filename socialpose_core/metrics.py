"""Evaluation metrics: one value per scene ([B] tensors, NaN where a metric does not apply).

ADE / FDE use the most likely mode of the primary agent (Trajnet++ convention); minADE / minFDE
the best of the K modes; ``topk_ade`` / ``topk_fde`` Trajnet++'s Top-3 (the 3 most likely modes, the
FDE of the ADE-best one); ``ade_all`` / ``fde_all`` (and their best-of-K ``min_*_all``) average
over every predicted agent with a known future (the ETH/UCY convention as published). Col-I and
Col-II follow Trajnet++'s evaluator: the primary's prediction collides with a neighbour's
prediction (Col-I) or its ground truth (Col-II) when, with each step interpolated into two parts,
their centres come within 0.2 m; neighbours first seen after the observation do not count, and a
scene without neighbours counts as a scene without collision (0), whatever its batch.
"""

from __future__ import annotations

import math

import torch

COLLISION_DISTANCE = 0.2  # metres (trajnetplusplustools)
INTERPOLATION_PARTS = 2  # sub-steps per step when testing collisions (trajnetplusplustools)


def _errors(traj, truth, valid):
    """[..., T] Euclidean errors with invalid steps zeroed; returns (errors, valid float)."""
    err = (traj - truth).norm(dim=-1)
    v = valid.float()
    return err * v, v


def _nan_where(values, ok):
    return torch.where(ok, values, torch.full_like(values, math.nan))


def _last_valid_error(err, valid):
    """Error at each row's last valid future step."""
    t = valid.shape[-1]
    steps = torch.arange(t, device=valid.device).expand_as(valid)
    last = torch.where(valid, steps, torch.full_like(steps, -1)).amax(-1, keepdim=True).clamp_min(0)
    return err.gather(-1, last).squeeze(-1)


def primary_ade(prediction, batch):
    err, v = _errors(prediction.most_likely()[:, 0], batch.fut_traj_original()[:, 0], batch.fut_valid[:, 0])
    return _nan_where(err.sum(-1) / v.sum(-1).clamp_min(1), v.sum(-1) > 0)


def primary_fde(prediction, batch):
    valid = batch.fut_valid[:, 0]
    err, _ = _errors(prediction.most_likely()[:, 0], batch.fut_traj_original()[:, 0], valid)
    return _nan_where(_last_valid_error(err, valid), valid.any(-1))


def _mode_errors(prediction, batch):
    truth = batch.fut_traj_original()[:, 0, None]  # [B, 1, T, 2]
    valid = batch.fut_valid[:, 0, None].expand(-1, prediction.num_modes, -1)
    err, v = _errors(prediction.traj[:, 0], truth, valid)  # [B, K, T]
    return err, v, valid


def min_ade(prediction, batch):
    err, v, _ = _mode_errors(prediction, batch)
    ade = err.sum(-1) / v.sum(-1).clamp_min(1)
    return _nan_where(ade.min(-1).values, v[:, 0].sum(-1) > 0)


def min_fde(prediction, batch):
    err, _, valid = _mode_errors(prediction, batch)
    return _nan_where(_last_valid_error(err, valid).min(-1).values, valid[:, 0].any(-1))


TOP_K = 3  # modes of Trajnet++'s Top-3 (trajnetplusplustools.metrics.topk, k_samples=3)


def _top_k_best(prediction, batch):
    """Errors [B, K', T] of the primary's TOP_K most likely modes and the index of the one with the
    lowest ADE (the first on ties), as Trajnet++ picks it."""
    err, v, valid = _mode_errors(prediction, batch)
    order = prediction.mode_logits[:, 0].sort(dim=-1, descending=True, stable=True).indices[:, :TOP_K]
    err = err.gather(1, order[..., None].expand(-1, -1, err.shape[-1]))
    v, valid = v[:, :TOP_K], valid[:, :TOP_K]
    ade = err.sum(-1) / v.sum(-1).clamp_min(1)
    return err, valid, ade.argmin(-1, keepdim=True), ade


def topk_ade(prediction, batch):
    """Trajnet++'s Top-3 ADE: the lowest ADE of the primary's 3 most likely modes; NaN with fewer
    than 3 modes (the evaluator then reports none: trajnet_evaluator.py ``num_predictions > 1``)."""
    err, valid, best, ade = _top_k_best(prediction, batch)
    ok = valid[:, 0].any(-1) & (prediction.num_modes >= TOP_K)
    return _nan_where(ade.gather(1, best).squeeze(1), ok)


def topk_fde(prediction, batch):
    """Trajnet++'s Top-3 FDE: the FDE of the mode that gives the Top-3 ADE (not the lowest FDE)."""
    err, valid, best, _ = _top_k_best(prediction, batch)
    fde = _last_valid_error(err, valid).gather(1, best).squeeze(1)
    return _nan_where(fde, valid[:, 0].any(-1) & (prediction.num_modes >= TOP_K))


def _all_agents(prediction, batch):
    valid = batch.fut_valid & prediction.pred_valid[..., None] & batch.agent_valid[..., None]
    err, v = _errors(prediction.most_likely(), batch.fut_traj_original(), valid)
    return err, v, valid


def ade_all(prediction, batch):
    err, v, _ = _all_agents(prediction, batch)
    return _nan_where(err.sum((1, 2)) / v.sum((1, 2)).clamp_min(1), v.sum((1, 2)) > 0)


def fde_all(prediction, batch):
    err, _, valid = _all_agents(prediction, batch)
    agent_ok = valid.any(-1)
    fde = _last_valid_error(err, valid) * agent_ok
    return _nan_where(fde.sum(1) / agent_ok.sum(1).clamp_min(1), agent_ok.any(1))


def _all_agent_modes(prediction, batch):
    valid = batch.fut_valid & prediction.pred_valid[..., None] & batch.agent_valid[..., None]  # [B, N, T]
    vk = valid[:, :, None].expand(-1, -1, prediction.num_modes, -1)
    err, v = _errors(prediction.traj, batch.fut_traj_original()[:, :, None], vk)  # [B, N, K, T]
    return err, v, vk, valid.any(-1)


def min_ade_all(prediction, batch):
    """Each agent's best of K, averaged over agents (Social-GAN's best-of-20 on ETH/UCY)."""
    err, v, _, agent_ok = _all_agent_modes(prediction, batch)
    best = (err.sum(-1) / v.sum(-1).clamp_min(1)).min(-1).values * agent_ok
    return _nan_where(best.sum(1) / agent_ok.sum(1).clamp_min(1), agent_ok.any(1))


def min_fde_all(prediction, batch):
    err, _, vk, agent_ok = _all_agent_modes(prediction, batch)
    best = _last_valid_error(err, vk).min(-1).values * agent_ok
    return _nan_where(best.sum(1) / agent_ok.sum(1).clamp_min(1), agent_ok.any(1))


def _collision(primary, others, valid):
    """1.0 per scene where the primary [B, T, 2] comes within 0.2 m of any of ``others`` [B, M, T, 2].

    As trajnetplusplustools.metrics.collision (@39d56e0, metrics.py:21-50): only the steps where
    the other is known (``valid`` [B, M, T]) are compared, consecutive ones among them (across a
    gap too) cut into INTERPOLATION_PARTS with both ends tested; fewer than two such steps: none.
    """
    b, m, t = valid.shape
    order = (~valid).to(torch.uint8).argsort(dim=-1, stable=True)  # each other's known steps first, in order
    at = order[..., None].expand(b, m, t, 2)
    p = primary[:, None].expand(b, m, t, 2).gather(2, at)
    o = others.gather(2, at)
    known = valid.gather(2, order)
    segment = known[..., :-1] & known[..., 1:]  # [B, M, T-1]
    w = torch.linspace(0, 1, INTERPOLATION_PARTS + 1, dtype=primary.dtype, device=primary.device)[:, None]

    def points(x):  # [B, M, T-1, parts + 1, 2]
        return x[..., :-1, None, :] + (x[..., 1:, None, :] - x[..., :-1, None, :]) * w

    close = ((points(p) - points(o)).norm(dim=-1) <= COLLISION_DISTANCE).any(-1) & segment
    return close.flatten(1).any(-1).to(primary.dtype)


def _neighbours_seen(batch) -> torch.Tensor:
    """[B, N-1] real neighbours seen by the end of the observation (Trajnet++ drops the others:
    evaluator/trajnet_evaluator.py:98, 190-193 for the ground truth, write_utils.py:32-39 before
    prediction; trajnetplusplusbaselines@99a6e9d)."""
    return batch.agent_valid[:, 1:] & batch.obs_valid[:, 1:].any(-1)


def col_i(prediction, batch):
    """Col-I: the primary's prediction against the predicted neighbours, at every predicted step.

    The neighbours are those seen by the end of the observation that the model predicts
    (``pred_valid``): one it did not predict (a primary-only model, a neighbour rule that dropped
    it) never counts. A scene without neighbours is 0, as Trajnet++ counts it (a scene with no
    collision, in the denominator: trajnet_evaluator.py:121-128, evaluator_helpers.py:43-45); a
    scene with neighbours none of which was predicted is NaN (Col-I does not apply).
    """
    traj = prediction.most_likely()
    seen = _neighbours_seen(batch)
    predicted = seen & prediction.pred_valid[:, 1:]
    steps = predicted[..., None].expand(-1, -1, batch.pred_len)
    value = _collision(traj[:, 0], traj[:, 1:], steps)
    return _nan_where(value, predicted.any(-1) | ~seen.any(-1))


def col_ii(prediction, batch):
    """Col-II: the primary's prediction against the ground truth of the neighbours seen by the end
    of the observation, at the steps where that truth is known. A scene without such neighbours
    is 0, as in Trajnet++ (trajnet_evaluator.py:98-107)."""
    truth = batch.fut_traj_original()
    steps = _neighbours_seen(batch)[..., None] & batch.fut_valid[:, 1:]
    return _collision(prediction.most_likely()[:, 0], truth[:, 1:], steps)


BUILTIN_METRICS = {
    "ade": primary_ade,
    "fde": primary_fde,
    "min_ade": min_ade,
    "min_fde": min_fde,
    "ade_all": ade_all,
    "fde_all": fde_all,
    "min_ade_all": min_ade_all,
    "min_fde_all": min_fde_all,
    "col_i": col_i,
    "col_ii": col_ii,
    "topk_ade": topk_ade,
    "topk_fde": topk_fde,
}
