"""Social-, Directional- and Dir-Social-LSTM: widths, interaction through the pooling, losses."""

import numpy as np
import pytest
import torch

from socialpose_adapters.widths import compute_widths
from socialpose_core.engine.trainer import make_batch, make_model
from socialpose_core.scene import Scene, SceneMeta
from socialpose_core.testing import TEST_PROTOCOL, build, random_scenes, smoke_config, training_step
from socialpose_plugin_lstm.social import DirectionalLSTM, DirSocialLSTM, GridLSTMConfig, SocialLSTM

GRID_LSTMS = ["social_lstm", "directional_lstm", "dir_social_lstm"]


def two_walkers(neighbour_start, neighbour_vel=(1.0, -0.2), scene_id="w"):
    """The primary walks +x at 1.2 m/s from the origin; one neighbour from ``neighbour_start``."""
    t = np.arange(TEST_PROTOCOL.seq_len)[:, None] * TEST_PROTOCOL.dt
    primary = np.array([0.0, 0.0]) + t * np.array([1.2, 0.0])
    neighbour = np.array(neighbour_start) + t * np.array(neighbour_vel)
    return Scene(traj=np.stack([primary, neighbour]), valid=np.ones((2, TEST_PROTOCOL.seq_len), bool),
                 meta=SceneMeta(dataset="walkers", scene_id=scene_id, protocol=TEST_PROTOCOL))


def _primary(model, config, scene):
    model.eval()
    with torch.no_grad():
        return model(make_batch(config, [scene])).traj[0, 0]


@pytest.mark.parametrize("cls", [SocialLSTM, DirectionalLSTM, DirSocialLSTM])
def test_pooling_is_256_wide_and_512_with_pose_reading_hidden_plus_pose(cls):
    without, with_pose = compute_widths(cls(), 0), compute_widths(cls(), 64)
    assert (without.traj, without.pooling_in, without.pooling_out) == (128, 128, 256)
    assert (with_pose.traj, with_pose.pooling_in, with_pose.pooling_out) == (128, 192, 512)
    assert GridLSTMConfig().embedding == 64 and GridLSTMConfig().cell_side == 0.6


@pytest.mark.parametrize("name", GRID_LSTMS)
def test_a_neighbour_in_the_grid_changes_the_primarys_prediction_and_a_far_one_does_not(name):
    model, config = build(name, "none")
    near = _primary(model, config, two_walkers([0.0, 1.0]))
    nearer = _primary(model, config, two_walkers([0.0, 0.5]))
    assert not torch.allclose(near, nearer)
    far = _primary(model, config, two_walkers([0.0, 50.0]))
    farther = _primary(model, config, two_walkers([0.0, 60.0]))
    alone_scene = two_walkers([0.0, 0.0])
    alone_scene = Scene(traj=alone_scene.traj[:1], valid=alone_scene.valid[:1], meta=alone_scene.meta)
    torch.testing.assert_close(far, farther)
    torch.testing.assert_close(far, _primary(model, config, alone_scene))


@pytest.mark.parametrize("name", GRID_LSTMS)
def test_decoding_pools_the_neighbours_predictions_not_their_true_future(name):
    model, config = build(name, "3d")
    batch = make_batch(config, random_scenes(4, seed=2))
    model.eval()
    with torch.no_grad():
        a = model(batch).traj
        batch.fut_traj = batch.fut_traj + torch.randn_like(batch.fut_traj)
        b = model(batch).traj
    torch.testing.assert_close(a, b, atol=0, rtol=0)


def test_gaussian_nll_option_predicts_scales_and_correlations_and_learns():
    config = smoke_config("social_lstm", "2d", backbone_config={"loss": "nll"})
    model = make_model(config)
    batch = make_batch(config, random_scenes(6, seed=3))
    model.eval()
    with torch.no_grad():
        pred = model(batch)
    b, n, t = batch.B, batch.N, batch.pred_len
    assert pred.scale.shape == (b, n, 1, t, 2) and pred.corr.shape == (b, n, 1, t)
    assert (pred.scale > 0.0099).all() and (pred.corr.abs() < 0.7).all()
    assert pred.to_original(batch).scale.shape == pred.scale.shape
    first = model.backbone.loss(pred, batch).item()
    for step in range(15):
        training_step(model, config, batch, step, lr=3e-3)
    model.eval()
    with torch.no_grad():
        assert model.backbone.loss(model(batch), batch).item() < first


def test_mse_training_lowers_the_loss_on_a_tiny_problem():
    model, config = build("dir_social_lstm", "none")
    batch = make_batch(config, random_scenes(6, seed=4))
    first = training_step(model, config, batch, 0, lr=3e-3)["loss"]
    for step in range(1, 15):
        last = training_step(model, config, batch, step, lr=3e-3)["loss"]
    assert last < first


def test_bad_settings_are_rejected_with_the_allowed_values():
    with pytest.raises(ValueError, match="loss"):
        SocialLSTM(loss="l1")
    with pytest.raises(ValueError, match="embedding_arch"):
        SocialLSTM(embedding_arch="conv")
    with pytest.raises(ValueError, match="pooling module"):
        SocialLSTM().build_sequence_encoder(compute_widths(SocialLSTM(), 0), None)


def test_the_shared_pooling_is_saved_once():
    model, _ = build("social_lstm", "3d")
    keys = list(model.state_dict())
    assert any(k.startswith("interaction.") for k in keys)
    assert not any(".pooling." in k for k in keys)
    assert model.sequence_encoder.pooling is model.interaction is model.decoder.pooling


def test_trajnetpp_reference_config_builds_the_readme_social_lstm():
    ref = SocialLSTM.from_dict(SocialLSTM.trajnetpp_reference)
    assert (ref.config.n, ref.config.embedding_arch, ref.config.layer_dim) == (16, "two_layer", 1024)
    pool = ref.build_interaction_encoder(compute_widths(ref, 0))
    assert [m.out_features for m in pool.embedding if isinstance(m, torch.nn.Linear)] == [1024, 256]
