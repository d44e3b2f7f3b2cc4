"""Behaviour of the EqMotion backbone: equivariance, time resampling, the best-of-K heads."""

from __future__ import annotations

import math

import attrs
import pytest
import torch

from socialpose_core.batch import rotation_matrix
from socialpose_core.engine.trainer import make_batch
from socialpose_core.features import Prediction
from socialpose_core.scene import Protocol
from socialpose_core.testing import build, random_scenes
from socialpose_plugin_eqmotion.model import best_of_k_loss, fill_unobserved, resample_matrix


@pytest.fixture(scope="module")
def scenes():
    return random_scenes(6, seed=7)


def _moved(batch, angle: float, shift=(1.5, -2.0)):
    """The batch with every observed position turned by ``angle`` and shifted (nothing else changed)."""
    r = rotation_matrix(torch.tensor(angle))
    s = torch.tensor(shift)
    obs = torch.where(batch.obs_valid[..., None], batch.obs_traj @ r.T + s, batch.obs_traj)
    return attrs.evolve(batch, obs_traj=obs), r, s


@pytest.mark.parametrize("angle", [0.7, math.pi / 2, -2.4])
def test_rotating_and_translating_the_scene_moves_the_prediction_with_it(scenes, angle):
    model, config = build("eqmotion", "none")
    model.eval()
    batch = make_batch(config, scenes)
    moved, r, s = _moved(batch, angle)
    with torch.no_grad():
        a, b = model(batch), model(moved)
    ok = a.pred_valid
    torch.testing.assert_close(b.traj[ok], (a.traj @ r.T + s)[ok], atol=1e-4, rtol=0)
    torch.testing.assert_close(b.mode_logits[ok], a.mode_logits[ok], atol=1e-4, rtol=0)


def test_with_2d_pixel_pose_held_still_the_trajectory_part_stays_equivariant(scenes):
    # pixel pose does not turn with the ground plane, so its (invariant) features are unchanged
    model, config = build("eqmotion", "2d")
    model.eval()
    batch = make_batch(config, scenes)
    moved, r, s = _moved(batch, 1.1)
    with torch.no_grad():
        a, b = model(batch), model(moved)
    ok = a.pred_valid
    torch.testing.assert_close(b.traj[ok], (a.traj @ r.T + s)[ok], atol=1e-4, rtol=0)


def test_3d_pose_turned_with_the_scene_changes_the_invariant_features(scenes):
    # documented limitation: 3D pose in the scene frame is not rotation-invariant input
    model, config = build("eqmotion", "3d")
    model.eval()
    batch = make_batch(config, scenes)
    moved, r, s = _moved(batch, 1.1)
    xy = batch.obs_pose[..., :2] @ r.T
    moved = attrs.evolve(moved, obs_pose=torch.cat([xy, batch.obs_pose[..., 2:]], dim=-1))
    with torch.no_grad():
        a, b = model(batch), model(moved)
    ok = a.pred_valid
    assert not torch.allclose(b.traj[ok], (a.traj @ r.T + s)[ok], atol=1e-4)


def test_another_protocol_is_resampled_to_the_models_time_axes():
    model, config = build("eqmotion", "none")
    model.eval()
    batch = make_batch(config, random_scenes(3, seed=8, protocol=Protocol(obs_len=8, pred_len=10, fps=2.5)))
    with torch.no_grad():
        pred = model(batch)
    assert pred.traj.shape[3] == 10 and torch.isfinite(pred.traj[pred.pred_valid]).all()


def test_time_helpers_fill_gaps_from_observed_positions_and_resample_linearly():
    pos = torch.tensor([[0.0, 0], [1, 1], [2, 2], [3, 3]])[None]
    valid = torch.tensor([[False, True, False, True]])
    filled = fill_unobserved(pos, valid)
    assert torch.equal(filled[0], torch.tensor([[1.0, 1], [1, 1], [1, 1], [3, 3]]))
    assert torch.equal(resample_matrix(5, 5), torch.eye(5))
    line = torch.arange(4.0)
    torch.testing.assert_close(resample_matrix(4, 7) @ line, torch.linspace(0, 3, 7))


def test_best_of_k_counts_only_the_best_head_and_teaches_the_score(scenes):
    model, config = build("eqmotion", "none")
    batch = make_batch(config, scenes)
    b, n = batch.B, batch.N
    traj = torch.stack([batch.fut_traj + 3.0, batch.fut_traj, batch.fut_traj - 2.0], dim=2)
    valid = batch.agent_valid & batch.obs_valid[:, :, -1]
    right = torch.tensor([0.0, 20.0, 0.0]).expand(b, n, 3)
    loss = best_of_k_loss(Prediction(traj=traj, mode_logits=right, pred_valid=valid), batch, model.backbone.config)
    assert loss.item() == pytest.approx(0.0, abs=1e-6)  # the exact head, confidently scored
    wrong = torch.tensor([20.0, 0.0, 0.0]).expand(b, n, 3)
    assert best_of_k_loss(Prediction(traj=traj, mode_logits=wrong, pred_valid=valid), batch, model.backbone.config) > 1.0


def test_only_the_primary_is_supervised_unless_supervise_all(scenes):
    """The reference supervises the ego agent only (main_eth_diverse.py:256); --supervise_all all agents."""
    from socialpose_plugin_eqmotion.model import EqMotionConfig

    model, config = build("eqmotion", "none")
    model.eval()
    batch = make_batch(config, scenes)
    with torch.no_grad():
        pred = model(batch)
    moved = batch.fut_traj.clone()
    moved[:, 1:] += 3.0  # every neighbour's future far off
    far = attrs.evolve(batch, fut_traj=moved)
    primary, everyone = EqMotionConfig(), EqMotionConfig(supervise_all=True)
    assert not primary.supervise_all
    assert best_of_k_loss(pred, far, primary) == best_of_k_loss(pred, batch, primary)
    assert best_of_k_loss(pred, far, everyone) > best_of_k_loss(pred, batch, everyone)


def test_the_masked_loss_equals_the_references_ego_loss_on_full_scenes():
    """main_eth_diverse.py:256: mean over scenes of the ego's min over heads of its mean L2 error."""
    from types import SimpleNamespace

    from socialpose_plugin_eqmotion.model import EqMotionConfig

    g = torch.Generator().manual_seed(1)
    b, n, k, t = 4, 3, 5, 12
    truth = torch.randn(b, n, t, 2, generator=g)
    traj = truth[:, :, None] + torch.randn(b, n, k, t, 2, generator=g)
    everyone = torch.ones(b, n, dtype=torch.bool)
    pred = Prediction(traj=traj, mode_logits=torch.zeros(b, n, k), pred_valid=everyone)
    batch = SimpleNamespace(agent_valid=everyone, fut_valid=torch.ones(b, n, t, dtype=torch.bool), fut_traj=truth, N=n)
    ours = best_of_k_loss(pred, batch, EqMotionConfig(score_weight=0.0))
    per_head = (traj[:, 0] - truth[:, 0, None]).norm(dim=-1).mean(-1)  # [B, K] the ego's mean error per head
    theirs = per_head.min(dim=-1).values.mean()
    torch.testing.assert_close(ours, theirs)
