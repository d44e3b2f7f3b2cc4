import attrs
import pytest
import torch

from socialpose_core.pose_encoder import PoseEncoder, PoseEncoderConfig, sinusoidal_encoding


def test_sinusoidal_encoding_follows_vaswani():
    pe = sinusoidal_encoding(10, 8)
    assert torch.allclose(pe[3, 0], torch.sin(torch.tensor(3.0)))
    assert torch.allclose(pe[3, 1], torch.cos(torch.tensor(3.0)))
    assert torch.allclose(pe[3, 2], torch.sin(torch.tensor(3.0) / 10000 ** (2 / 8)))


@pytest.mark.parametrize("kind", ["transformer", "joint_token", "lstm"])
@pytest.mark.parametrize("coord", [2, 3])
def test_encoder_shapes_and_masked_frames(kind, coord):
    torch.manual_seed(0)
    enc = PoseEncoder(17, coord, PoseEncoderConfig(kind=kind, d_pose=16, layers=1, heads=2, missing_frame="masked")).eval()
    pose = torch.randn(4, 9, 17, coord)
    joint_mask = torch.ones(4, 9, 17, dtype=torch.bool)
    step_mask = torch.ones(4, 9, dtype=torch.bool)
    joint_mask[1, 8] = False  # the last frame of agent 1 is missing entirely
    f = enc(pose, joint_mask, step_mask)
    assert f.per_step.shape == (4, 9, 16) and f.final.shape == (4, 16)
    assert torch.equal(f.final[1], f.per_step[1, 7]), "final is the last frame with any known joint"
    assert torch.isfinite(f.per_step).all()


@pytest.mark.parametrize("kind", ["transformer", "joint_token"])
def test_a_masked_missing_frame_does_not_change_the_others(kind):
    torch.manual_seed(0)
    enc = PoseEncoder(17, 3, PoseEncoderConfig(kind=kind, d_pose=16, layers=2, heads=2, missing_frame="masked")).eval()
    pose = torch.randn(1, 9, 17, 3)
    mask = torch.ones(1, 9, 17, dtype=torch.bool)
    mask[0, 4] = False
    other = pose.clone()
    other[0, 4] = 100.0  # garbage in a frame flagged missing
    steps = torch.ones(1, 9, dtype=torch.bool)
    a, b = enc(pose, mask, steps), enc(other, mask, steps)
    keep = [i for i in range(9) if i != 4]
    torch.testing.assert_close(a.per_step[0, keep], b.per_step[0, keep])


@pytest.mark.parametrize("kind", ["transformer", "joint_token", "lstm"])
def test_a_frame_without_joints_is_a_zero_token_by_default(kind):
    torch.manual_seed(0)
    config = PoseEncoderConfig(kind=kind, d_pose=16, layers=2, heads=2)
    assert config.missing_frame == "zero_token"
    enc = PoseEncoder(17, 3, config).eval()
    pose = torch.randn(1, 9, 17, 3)
    mask = torch.ones(1, 9, 17, dtype=torch.bool)
    mask[0, 4] = False  # frame 4 occluded entirely
    mask[0, 8] = False  # and the last frame
    garbage = pose.clone()
    garbage[0, 4] = garbage[0, 8] = 100.0  # what sits under the mask does not matter: it is zeroed
    zeros = pose.clone()
    zeros[0, 4] = zeros[0, 8] = 0.0  # the paper's zero padding, every joint flagged known
    steps = torch.ones(1, 9, dtype=torch.bool)
    a, b, c = enc(pose, mask, steps), enc(garbage, mask, steps), enc(zeros, torch.ones_like(mask), steps)
    torch.testing.assert_close(a.per_step, b.per_step)
    if kind != "joint_token":  # joint tokens: a flagged-known zero joint is the same token as a missing one
        torch.testing.assert_close(a.per_step, c.per_step)
    assert a.mask.all() and torch.equal(a.final, a.per_step[0:1, 8])  # the occluded last frame is still a token
    masked = PoseEncoder(17, 3, attrs.evolve(config, missing_frame="masked")).eval()
    masked.load_state_dict(enc.state_dict())
    m = masked(pose, mask, steps)
    assert not m.mask[0, 4] and torch.equal(m.final, m.per_step[0:1, 7])
    keep = [0, 1, 2, 3, 5, 6, 7]
    if kind != "lstm":  # attention over the zero tokens changes the other frames' features
        assert not torch.allclose(a.per_step[0, keep], m.per_step[0, keep])


def test_unobserved_steps_stay_masked_with_zero_tokens():
    torch.manual_seed(0)
    enc = PoseEncoder(17, 3, PoseEncoderConfig(d_pose=16, layers=1, heads=2)).eval()
    pose = torch.randn(1, 9, 17, 3)
    mask = torch.ones(1, 9, 17, dtype=torch.bool)
    steps = torch.ones(1, 9, dtype=torch.bool)
    steps[0, :3] = False  # the agent enters at step 3
    other = pose.clone()
    other[0, :3] = 7.0
    torch.testing.assert_close(enc(pose, mask, steps).per_step[0, 3:], enc(other, mask, steps).per_step[0, 3:])


def test_an_unknown_missing_frame_mode_is_refused():
    with pytest.raises(ValueError, match="missing_frame"):
        PoseEncoderConfig(missing_frame="drop")


def test_joint_token_masks_single_joints():
    torch.manual_seed(0)
    enc = PoseEncoder(17, 3, PoseEncoderConfig(kind="joint_token", d_pose=16, layers=1, heads=2)).eval()
    pose = torch.randn(1, 9, 17, 3)
    mask = torch.ones(1, 9, 17, dtype=torch.bool)
    mask[0, :, 5] = False
    other = pose.clone()
    other[0, :, 5] = 50.0
    steps = torch.ones(1, 9, dtype=torch.bool)
    torch.testing.assert_close(enc(pose, mask, steps).final, enc(other, mask, steps).final)


@pytest.mark.parametrize("kind, length", [("transformer", 9), ("joint_token", 9 * 17)])
def test_attention_weights_on_request(kind, length):
    enc = PoseEncoder(17, 3, PoseEncoderConfig(kind=kind, d_pose=16, layers=2, heads=2)).eval()
    f, attention = enc(torch.randn(3, 9, 17, 3), torch.ones(3, 9, 17, dtype=torch.bool),
                       torch.ones(3, 9, dtype=torch.bool), return_attention=True)
    assert len(attention) == 2 and attention[0].shape == (3, 2, length, length)
    torch.testing.assert_close(attention[0].sum(-1), torch.ones(3, 2, length))
    plain = enc(torch.randn(3, 9, 17, 3), torch.ones(3, 9, 17, dtype=torch.bool), torch.ones(3, 9, dtype=torch.bool))
    assert plain.per_step.shape == f.per_step.shape
