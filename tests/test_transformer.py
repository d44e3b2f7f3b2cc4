"""Behaviour of the Trajectory Transformer backbone: no interaction, pose in the decoder's memory."""

from __future__ import annotations

import attrs
import pytest
import torch
from torch import nn

from socialpose_core.engine.trainer import make_batch
from socialpose_core.testing import build, random_scenes


@pytest.fixture(scope="module")
def scenes():
    return random_scenes(6, seed=6)


@pytest.mark.parametrize("pose", ["none", "3d"])
def test_changing_a_neighbour_leaves_the_primarys_prediction_unchanged(scenes, pose):
    model, config = build("trajectory_transformer", pose)
    model.eval()
    batch = make_batch(config, scenes)
    i = int(torch.nonzero(batch.agent_valid.sum(1) >= 2)[0, 0])
    changes = {"obs_traj": batch.obs_traj.clone()}
    changes["obs_traj"][i, 1] += torch.tensor([0.7, -0.4])
    if pose != "none":
        changes["obs_pose"] = batch.obs_pose.clone()
        changes["obs_pose"][i, 1] += 0.5
    with torch.no_grad():
        a = model(batch)
        b = model(attrs.evolve(batch, **changes))
    assert torch.equal(a.traj[:, 0], b.traj[:, 0])
    assert not torch.allclose(a.traj[i, 1], b.traj[i, 1])


def test_with_pose_the_fused_features_form_the_decoders_memory():
    plain, _ = build("trajectory_transformer", "none")
    with_pose, _ = build("trajectory_transformer", "2d")
    d = plain.widths.traj
    assert isinstance(plain.decoder.memory_projection, nn.Identity)
    projection = with_pose.decoder.memory_projection
    assert projection.in_features == d + with_pose.widths.pose == with_pose.widths.interaction
    assert projection.out_features == d


def test_zero_velocities_keep_every_agent_at_its_last_observed_position(scenes):
    model, config = build("trajectory_transformer", "none")
    model.eval()
    nn.init.zeros_(model.decoder.out.weight)
    nn.init.zeros_(model.decoder.out.bias)
    batch = make_batch(config, scenes)
    with torch.no_grad():
        pred = model(batch)
    expected = batch.last_obs[:, :, None, None].expand_as(pred.traj)
    assert torch.equal(pred.traj[pred.pred_valid], expected[pred.pred_valid])


def test_teacher_forcing_on_its_own_rollout_gives_the_rollout(scenes):
    """Autoregressive as the reference: fed its own outputs, the teacher-forced pass of training
    predicts exactly what the step-by-step rollout of evaluation predicted (smoke: no dropout)."""
    model, config = build("trajectory_transformer", "none")
    assert model.backbone.config.decoding == "autoregressive"
    batch = make_batch(config, scenes)
    model.eval()
    with torch.no_grad():
        rollout = model(batch).traj[:, :, 0]  # [B, N, T, 2]
    own = attrs.evolve(batch, fut_traj=rollout, fut_valid=torch.ones_like(batch.fut_valid))
    model.train()
    with torch.no_grad():
        forced = model(own).traj[:, :, 0]
    valid = model(own).pred_valid
    torch.testing.assert_close(forced[valid], rollout[valid], atol=1e-4, rtol=1e-4)


def test_a_teacher_forced_step_reads_only_earlier_steps(scenes):
    model, config = build("trajectory_transformer", "none")
    batch = make_batch(config, scenes)
    model.train()
    k = 5
    moved = batch.fut_traj.clone()
    moved[:, :, k:] += 1.0
    with torch.no_grad():
        a = model(batch).traj[:, :, 0]
        b = model(attrs.evolve(batch, fut_traj=moved)).traj[:, :, 0]
    valid = model(batch).pred_valid
    assert torch.equal(a[valid][:, : k + 1], b[valid][:, : k + 1])  # step k reads the truth up to k - 1
    assert not torch.allclose(a[valid][:, k + 1:], b[valid][:, k + 1:])


def test_queries_decoding_is_the_one_pass_option(scenes):
    from socialpose_core.testing import smoke_config
    from socialpose_core.engine.trainer import make_model

    config = smoke_config("trajectory_transformer", "none",
                          backbone_config={**model_smoke(), "decoding": "queries"})
    model = make_model(config)
    model.eval()
    with torch.no_grad():
        pred = model(make_batch(config, scenes))
    assert hasattr(model.decoder, "queries") and not hasattr(model.decoder, "step_embed")
    assert torch.isfinite(pred.traj[pred.pred_valid]).all()


def model_smoke():
    from socialpose_core.plugins import get_manager

    return dict(get_manager().backbone("trajectory_transformer").smoke_config)
