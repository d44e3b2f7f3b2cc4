"""Behaviour of the AutoBot-Joint backbone: scene-level modes, its fusion point, the joint loss."""

from __future__ import annotations

import math

import attrs
import pytest
import torch

from socialpose_core.engine.trainer import make_batch
from socialpose_core.features import Prediction
from socialpose_core.testing import build, random_scenes, training_step
from socialpose_plugin_autobots.autobot import joint_loss


@pytest.fixture(scope="module")
def scenes():
    return random_scenes(6, seed=5)


def _multi_agent_scene(batch) -> int:
    return int(torch.nonzero(batch.agent_valid.sum(1) >= 2)[0, 0])


def test_mode_probabilities_sum_to_one_and_are_shared_by_the_scenes_agents(scenes):
    model, config = build("autobots", "none")
    model.eval()
    batch = make_batch(config, scenes)
    with torch.no_grad():
        pred = model(batch)
    assert pred.joint_modes and pred.num_modes == 3  # smoke K
    probs = pred.mode_logits.exp()
    torch.testing.assert_close(probs.sum(-1), torch.ones(batch.B, batch.N))
    assert torch.equal(pred.mode_logits, pred.mode_logits[:, :1].expand_as(pred.mode_logits))
    assert (pred.scale > 0).all() and (pred.corr.abs() < 0.9).all()
    assert pred.scale.shape == pred.traj.shape and pred.corr.shape == pred.traj.shape[:-1]


def test_pose_is_fused_before_the_first_social_layer_and_projected_back_to_128(scenes):
    model, config = build("autobots", "3d")
    w = model.widths
    assert (w.traj, w.fused, w.interaction) == (128, 128, 128)
    assert model.projection.in_features == 128 + w.pose and model.projection.out_features == 128
    plain, _ = build("autobots", "none")
    assert plain.projection is None and plain.widths.fused == 128


def test_a_neighbour_changes_the_primarys_prediction(scenes):
    model, config = build("autobots", "none")
    model.eval()
    batch = make_batch(config, scenes)
    i = _multi_agent_scene(batch)
    moved = batch.obs_traj.clone()
    moved[i, 1] += torch.tensor([0.5, -0.3])
    with torch.no_grad():
        a = model(batch).traj[i, 0]
        b = model(attrs.evolve(batch, obs_traj=moved)).traj[i, 0]
    assert not torch.allclose(a, b)


def test_joint_loss_posterior_picks_the_mode_that_explains_the_scene(scenes):
    model, config = build("autobots", "none")
    batch = make_batch(config, scenes)
    b, n, t = batch.B, batch.N, batch.pred_len
    truth = batch.fut_traj
    traj = torch.stack([truth, truth + 5.0], dim=2)  # mode 0 is the truth, mode 1 far off
    pred = Prediction(
        traj=traj, mode_logits=torch.full((b, n, 2), math.log(0.5)),
        pred_valid=batch.agent_valid & batch.obs_valid[:, :, -1], joint_modes=True,
        scale=torch.full((b, n, 2, t, 2), 0.1), corr=torch.zeros(b, n, 2, t),
    )
    terms = joint_loss(pred, batch, model.backbone.config)
    assert all(torch.isfinite(v) for v in terms.values())
    assert terms["adefde"].item() == pytest.approx(0.0, abs=1e-6)  # the best mode is exact
    # posterior all on mode 0 against a uniform prior: KL = log 2
    assert terms["kl"].item() == pytest.approx(math.log(2), abs=1e-4)


def test_training_lowers_the_joint_loss(scenes):
    model, config = build("autobots", "none")
    batch = make_batch(config, scenes)
    model.eval()
    with torch.no_grad():
        before = model.backbone.loss(model(batch), batch).item()
    for step in range(8):
        training_step(model, config, batch, step, lr=1e-3)
    model.eval()
    with torch.no_grad():
        after = model.backbone.loss(model(batch), batch).item()
    assert after < before


def test_recomputing_the_decoder_in_backward_gives_the_same_gradients_with_dropout(scenes):
    from socialpose_core.engine.trainer import make_model
    from socialpose_core.testing import smoke_config

    grads = []
    for recompute in (False, True):
        config = smoke_config("autobots", "3d", seed=0)
        config = attrs.evolve(config, backbone_config={**config.backbone_config, "dropout": 0.2,
                                                       "checkpoint_decoder": recompute})
        model = make_model(config)
        model.train()
        batch = make_batch(config, scenes)
        torch.manual_seed(3)
        model.backbone.loss(model(batch), batch).backward()
        grads.append(torch.cat([p.grad.flatten() for p in model.parameters() if p.grad is not None]))
    assert grads[0].abs().max() > 0
    torch.testing.assert_close(grads[0], grads[1], rtol=0, atol=0)
