import math

import numpy as np
import pytest
import torch

from socialpose_core.batch import augment_rotation, collate, rotation_matrix
from socialpose_core.features import Prediction
from socialpose_core.scene import SceneError
from socialpose_core.testing import random_scenes


@pytest.fixture
def scenes():
    return random_scenes(5, seed=3, max_agents=5)


def test_collate_pads_to_largest_scene_and_masks_padding(scenes):
    batch = collate(scenes, pose="3d")
    n_max = max(s.num_agents for s in scenes)
    assert batch.obs_traj.shape == (5, n_max, 9, 2) and batch.fut_traj.shape == (5, n_max, 12, 2)
    for i, s in enumerate(scenes):
        assert batch.agent_valid[i].sum() == s.num_agents
        assert not batch.obs_valid[i, s.num_agents:].any()
    assert batch.obs_pose.shape[:4] == (5, n_max, 9, 17) and batch.obs_pose.shape[4] == 3


def test_normalisation_has_an_exact_inverse(scenes):
    batch = collate(scenes, rotate=True)
    truth = np.stack([np.pad(s.traj, ((0, batch.N - s.num_agents), (0, 0), (0, 0))) for s in scenes])
    valid = batch.fut_valid.numpy()
    back = batch.fut_traj_original().numpy()
    np.testing.assert_allclose(back[valid], truth[:, :, 9:][valid], atol=1e-5)
    # the primary sits at the origin facing +x at its last observed step
    assert torch.allclose(batch.obs_traj[:, 0, -1], torch.zeros(5, 2), atol=1e-6)
    heading = batch.obs_traj[:, 0, -1] - batch.obs_traj[:, 0, -2]
    assert torch.allclose(heading[:, 1], torch.zeros(5), atol=1e-5) and (heading[:, 0] > 0).all()


def test_prediction_to_original_inverts_normalisation(scenes):
    batch = collate(scenes, rotate=True)
    pred = Prediction(traj=batch.fut_traj[:, :, None].repeat(1, 1, 3, 1, 1),
                      mode_logits=torch.zeros(batch.B, batch.N, 3), pred_valid=batch.agent_valid)
    out = pred.to_original(batch)
    assert out.frame == "original"
    torch.testing.assert_close(out.traj[:, :, 1], batch.fut_traj_original())


def test_rotation_augmentation_turns_3d_pose_and_leaves_2d(scenes):
    b3, b2 = collate(scenes, pose="3d", rotate=True), collate(scenes, pose="2d", rotate=True)
    g = torch.Generator().manual_seed(0)
    r3 = augment_rotation(b3, torch.Generator().manual_seed(0))
    r2 = augment_rotation(b2, g)
    angle = torch.rand(b3.B, generator=torch.Generator().manual_seed(0)) * 2 * math.pi
    q = rotation_matrix(angle)
    expected = b3.obs_pose[..., :2] @ q.transpose(-1, -2)[:, None, None]
    torch.testing.assert_close(r3.obs_pose[..., :2], expected)
    torch.testing.assert_close(r3.obs_pose[..., 2], b3.obs_pose[..., 2])
    assert torch.equal(r2.obs_pose, b2.obs_pose)
    # the inverse still maps back to the original frame
    torch.testing.assert_close(r3.fut_traj_original()[r3.fut_valid], b3.fut_traj_original()[b3.fut_valid], atol=1e-5, rtol=0)


def test_2d_pose_is_divided_by_the_dataset_scale(scenes):
    batch = collate(scenes[:1], pose="2d")
    s = scenes[0]
    np.testing.assert_allclose(batch.obs_pose[0, : s.num_agents].numpy(), s.pose2d[:, :9] / 100.0, rtol=1e-6)


def test_joint_subset_keeps_only_those_joints(scenes):
    batch = collate(scenes, pose="3d", joints=[0, 4, 7])
    assert batch.obs_pose.shape[3] == 3 and batch.pose_mask.shape[3] == 3


def test_collate_refuses_mixed_protocols_and_missing_pose(scenes):
    from socialpose_core.scene import Protocol

    other = random_scenes(1, protocol=Protocol(8, 12, 2.5))
    with pytest.raises(SceneError, match="protocol"):
        collate(scenes + other)
    with pytest.raises(SceneError, match="pose must be one of"):
        collate(scenes, pose="4d")


def test_scene_seed_is_stable_per_scene(scenes):
    a = collate(scenes).scene_seed
    b = collate(scenes[2:3]).scene_seed
    assert a[2] == b[0] and len(set(a.tolist())) == len(scenes)


@pytest.mark.parametrize("pose", ["none", "2d", "3d"])
def test_gathered_agents_are_the_batch_collate_gives_for_those_agents(scenes, pose):
    import attrs

    from socialpose_core.batch import AGENT_FIELDS
    from socialpose_core.scene import Scene

    batch = collate(scenes, pose=pose, rotate=True)
    picks = [[0, s.num_agents - 1] if s.num_agents > 2 else [0] for s in scenes]  # the primary and the last agent
    width = max(len(p) for p in picks)
    index = torch.tensor([p + [batch.N - 1] * (width - len(p)) for p in picks])  # padding points at someone dropped
    slot_valid = torch.tensor([[True] * len(p) + [False] * (width - len(p)) for p in picks])
    gathered = batch.gather_agents(index, slot_valid)

    def subset(s, idx):
        fields = {f: getattr(s, f)[idx] for f in ("traj", "valid", "agent_class", "pose3d", "joint_valid3d",
                                                   "pose2d", "joint_valid2d") if getattr(s, f) is not None}
        return Scene(meta=s.meta, **fields)

    expected = collate([subset(s, p) for s, p in zip(scenes, picks)], pose=pose, rotate=True)
    for name in AGENT_FIELDS:
        a, b = getattr(gathered, name), getattr(expected, name)
        assert (a is None) == (b is None), name
        if a is not None:
            torch.testing.assert_close(a, b, msg=name)
    for f in attrs.fields(type(batch)):
        if f.name not in AGENT_FIELDS and torch.is_tensor(getattr(batch, f.name)):
            assert getattr(gathered, f.name) is getattr(batch, f.name), f.name  # per-scene fields untouched
