"""Behaviour of the Social-Transmotion baseline: its own token-wise fusion, primary-only prediction."""

from __future__ import annotations

import attrs
import pytest
import torch

from socialpose_core.engine.trainer import make_batch
from socialpose_core.testing import build, random_scenes


@pytest.fixture(scope="module")
def scenes():
    return random_scenes(6, seed=9)


@pytest.mark.parametrize("pose", ["2d", "3d"])
def test_all_joints_missing_predicts_what_the_trajectory_only_twin_predicts(scenes, pose):
    with_pose, config = build("social_transmotion", pose)
    plain, plain_config = build("social_transmotion", "none")
    result = plain.load_state_dict(with_pose.state_dict(), strict=False)
    assert not result.missing_keys  # the trajectory-only model is a subset of the pose model
    assert result.unexpected_keys and all("pose" in k or "joint" in k for k in result.unexpected_keys)
    with_pose.eval(), plain.eval()
    batch = make_batch(config, scenes)
    blind = attrs.evolve(batch, pose_mask=torch.zeros_like(batch.pose_mask))
    with torch.no_grad():
        a = with_pose(blind)
        b = plain(make_batch(plain_config, scenes))
        seen = with_pose(batch)
    torch.testing.assert_close(a.traj, b.traj, atol=1e-5, rtol=0)
    assert not torch.allclose(seen.traj, b.traj, atol=1e-5)


def test_the_adapters_pose_encoder_is_not_part_of_the_model():
    model, _ = build("social_transmotion", "3d")
    assert model.pose_encoder is None
    assert not any("pose_encoder" in name for name, _ in model.named_parameters())
    assert model.inner.num_joints == 17 and model.inner.coord_dim == 3


def test_a_neighbour_reaches_the_primary_through_the_social_transformer(scenes):
    model, config = build("social_transmotion", "none")
    model.eval()
    batch = make_batch(config, scenes)
    i = int(torch.nonzero(batch.agent_valid.sum(1) >= 2)[0, 0])
    moved = batch.obs_traj.clone()
    moved[i, 1] += torch.tensor([0.6, 0.2])
    with torch.no_grad():
        a = model(batch).traj[i, 0]
        b = model(attrs.evolve(batch, obs_traj=moved)).traj[i, 0]
    assert not torch.allclose(a, b)


def test_token_masking_happens_only_in_training(scenes):
    model, config = build("social_transmotion", "3d")
    batch = make_batch(config, scenes)
    model.train()
    torch.manual_seed(0)
    a = model(batch).traj
    torch.manual_seed(1)
    b = model(batch).traj
    assert not torch.allclose(a, b)  # different tokens dropped (dropout is 0 in the smoke model)
    model.eval()
    with torch.no_grad():
        assert torch.equal(model(batch).traj, model(batch).traj)


def test_a_joint_enters_as_its_motion_since_its_last_observed_frame():
    """The reference's input (dataset_jta.py:33): each joint minus itself at the last observed frame;
    in 3D the body's displacement is part of it, a joint missing there takes its last known frame."""
    from socialpose_plugin_transmotion.model import relative_to_last_frame

    b, n, t, j = 1, 2, 4, 3
    local = torch.randn(b, n, t, j, 3)
    traj = torch.randn(b, n, t, 2)
    valid = torch.ones(b, n, t, j, dtype=torch.bool)
    valid[0, 1, 3, 2] = False  # agent 1's joint 2 missing at the last frame: its last known is frame 2
    rel = relative_to_last_frame(local, valid, traj)
    expected = local - local[:, :, 3:]
    expected[..., :2] += traj[:, :, :, None] - traj[:, :, 3:, None]
    torch.testing.assert_close(rel[0, 0], expected[0, 0])
    want = local[0, 1, :, 2] - local[0, 1, 2, 2]
    want[:, :2] += traj[0, 1] - traj[0, 1, 2]
    torch.testing.assert_close(rel[0, 1, :3, 2], want[:3])
    assert (rel[0, 1, 3, 2] == 0).all()  # unknown: zero, and masked in the model
    flat = relative_to_last_frame(local[..., :2], valid, traj)  # 2D pixels: no ground-plane motion to add
    torch.testing.assert_close(flat[0, 0], (local - local[:, :, 3:])[0, 0, ..., :2])


def test_encodings_are_unit_bounded_and_split_frame_and_agent_channels():
    """nn.Embedding(max_norm=True) as the reference: every row read has norm <= 1; the frame
    encoding sits on the even channels and the agent encoding on the odd ones (model_jta.py:75-76)."""
    model, config = build("social_transmotion", "3d")
    model.eval()
    batch = make_batch(config, random_scenes(2, seed=1))
    with torch.no_grad():
        model(batch)
    inner = next(m for m in model.modules() if type(m).__name__ == "SocialTransmotionModel")
    frames = inner.obs_len + inner.pred_len
    assert (inner.frame_encoding.weight[:frames].norm(dim=-1) <= 1 + 1e-5).all()
    assert (inner.pose_encoding.weight.norm(dim=-1) <= 1 + 1e-5).all()
    d = inner.config.hidden
    with torch.no_grad():
        inner.agent_encoding.weight.zero_()
        inner.traj_embed.weight.zero_()
        inner.traj_embed.bias.zero_()
        seen = []
        inner.cmt.register_forward_pre_hook(lambda m, args: seen.append(args[0][:, :frames]))
        inner(batch)
    traj_tokens = seen[0]  # [B*N, F, d]: the trajectory tokens are the frame and agent encodings only
    assert d % 2 == 0 and torch.equal(traj_tokens[..., 1::2], torch.zeros_like(traj_tokens[..., 1::2]))
    torch.testing.assert_close(traj_tokens[0, :, 0::2], inner.frame_encoding.weight[:frames])
