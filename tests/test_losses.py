"""The shared losses: their scope (every predicted agent, or the primary alone as Trajnet++ trains)."""

import pytest
import torch

from socialpose_core.batch import collate
from socialpose_core.features import Prediction
from socialpose_core.losses import best_of_k_loss, mse_loss
from socialpose_core.testing import random_scenes


def _batch_and_prediction(k=1):
    batch = collate(random_scenes(6, seed=7, max_agents=4), rotate=True)
    g = torch.Generator().manual_seed(0)
    traj = batch.fut_traj[:, :, None] + torch.randn(batch.B, batch.N, k, batch.pred_len, 2, generator=g)
    return batch, Prediction(traj=traj, mode_logits=torch.zeros(batch.B, batch.N, k), pred_valid=batch.agent_valid.clone())


@pytest.mark.parametrize("loss", [mse_loss, best_of_k_loss])
def test_primary_only_reads_the_primary_alone(loss):
    batch, pred = _batch_and_prediction(k=3)
    assert batch.N > 1
    primary = loss(pred, batch, primary_only=True)
    moved = Prediction(traj=pred.traj.clone(), mode_logits=pred.mode_logits, pred_valid=pred.pred_valid)
    moved.traj[:, 1:] += 5.0  # the neighbours' predictions do not matter
    assert torch.equal(loss(moved, batch, primary_only=True), primary)
    assert loss(moved, batch) > loss(pred, batch)  # but they do for the all-agent loss

    err = ((pred.traj[:, 0] - batch.fut_traj[:, 0, None]) ** 2).sum(-1)  # [B, K, T]
    mask = batch.fut_valid[:, 0].float()
    per_mode = (err * mask[:, None]).sum(-1)
    expected = (per_mode[:, 0] if loss is mse_loss else per_mode.min(-1).values).sum() / mask.sum()
    torch.testing.assert_close(primary, expected)


def test_the_default_scope_is_every_predicted_agent_with_a_known_future():
    batch, pred = _batch_and_prediction()
    err = ((pred.traj[:, :, 0] - batch.fut_traj) ** 2).sum(-1)
    mask = (batch.fut_valid & batch.agent_valid[..., None]).float()
    torch.testing.assert_close(mse_loss(pred, batch), (err * mask).sum() / mask.sum())
    pred.pred_valid[:, 1:] = False  # what a neighbour rule marks dropped does not count
    torch.testing.assert_close(mse_loss(pred, batch), mse_loss(pred, batch, primary_only=True))
