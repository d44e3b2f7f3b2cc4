"""The GANs' two recipes: Trajnet++'s SGAN (default) and Gupta et al.'s released Social-GAN."""

import pytest
import torch

from socialpose_core.engine.trainer import make_batch, make_model
from socialpose_core.testing import build, random_scenes, smoke_config, training_step
from socialpose_plugin_gan.discriminators import LocalDiscriminator, PooledDiscriminator
from socialpose_plugin_gan.gan import SGAN_RELEASED, SocialGAN, agent_noise
from socialpose_plugin_gan.pool_hidden import HiddenStateMLPPooling, PoolHiddenNet
from socialpose_plugin_gan.released import ReleasedDecoder, ReleasedEncoder

RELEASED = {"recipe": "sgan_released"}


def released(pose="none", seed=0):
    config = smoke_config("social_gan", pose, seed=seed, backbone_config=RELEASED)
    return make_model(config), config


def test_hidden_state_mlp_pooling_equals_the_references_pair_tensor_in_values_and_gradients():
    torch.manual_seed(0)
    pool = HiddenStateMLPPooling(state_dim=6, out_dim=5, mlp_dim=16, spatial_dim=4, vel_dim=4)
    states = torch.randn(3, 4, 6, requires_grad=True)
    pos, vel = torch.randn(3, 4, 2), torch.randn(3, 4, 2)
    present = torch.tensor([[1, 1, 1, 0], [1, 0, 1, 1], [1, 1, 1, 1]], dtype=torch.bool)
    ours, dense = pool(states, pos, vel, present), pool.dense_forward(states, pos, vel, present)
    torch.testing.assert_close(ours[present], dense[present])
    g1 = torch.autograd.grad(ours[present].sum(), [states, *pool.parameters()])
    g2 = torch.autograd.grad(dense[present].sum(), [states, *pool.parameters()])
    for a, b in zip(g1, g2):
        torch.testing.assert_close(a, b)


def test_trajnetpp_discriminator_scores_the_primary_among_its_neighbours():
    model, config = build("directional_gan", "none")
    disc = model.decoder.discriminator
    assert isinstance(disc, PooledDiscriminator)
    d = model.backbone.config.d_hidden
    assert [m.out_features for m in disc.real_classifier if isinstance(m, torch.nn.Linear)] == [d // 2, d // 4, 1]
    assert SocialGAN().config.d_hidden == 128  # 128 -> 64 -> 32 -> 1 at full size
    batch = make_batch(config, random_scenes(4, seed=2))
    future = batch.fut_traj[:, None]
    with torch.no_grad():
        logits = disc(batch, future)
        moved = future.clone()
        moved[:, :, 1:] += torch.randn_like(moved[:, :, 1:])
        other = disc(batch, moved)
    assert logits.shape == (batch.B, 1)
    has_neighbour = batch.agent_valid[:, 1:].any(-1)
    assert not torch.allclose(logits[has_neighbour], other[has_neighbour])


def test_the_discriminators_pooling_is_its_own_and_reads_no_pose():
    model, _ = build("social_gan", "3d")
    disc = model.decoder.discriminator
    assert disc.pool is not model.interaction
    assert disc.pool.hidden_embedding[0].in_features == model.backbone.config.d_hidden


def test_trajnetpp_generator_first_displacement_precedes_the_noise_and_noise_is_one_per_scene():
    model, config = build("social_gan", "none")
    batch = make_batch(config, random_scenes(3, seed=4))
    model.eval()
    with torch.no_grad():
        traj = model(batch).traj  # [B, N, K, T, 2]
    ok = model(batch).pred_valid
    first = traj[:, :, :, 0]
    torch.testing.assert_close(first, first[:, :, :1].expand_as(first))  # every sample's first step
    assert (traj[:, :, 0, -1] - traj[:, :, 1, -1]).norm(dim=-1)[ok].min() > 1e-5
    z = agent_noise(batch, (2, 4), salt=1, per_agent=False).reshape(batch.B, batch.N, 2, 4)
    torch.testing.assert_close(z, z[:, :1].expand_as(z))


def test_sgan_released_recipe_sets_its_values_as_defaults_and_explicit_values_win():
    c = SocialGAN(recipe="sgan_released").config
    for key, value in SGAN_RELEASED.items():
        assert getattr(c, key) == value, key
    assert (c.embedding, c.hidden, c.pool_dim) == (64, 128, 256)  # the paper's widths
    assert SocialGAN(recipe="sgan_released", k_train=5).config.k_train == 5
    assert SocialGAN.from_dict({"recipe": "sgan_released", "noise_dim": 4}).config.noise_dim == 4
    again = SocialGAN.from_dict(SocialGAN(recipe="sgan_released").config_dict())
    assert again.config == c
    with pytest.raises(ValueError, match="recipe"):
        SocialGAN.from_dict({"recipe": "gupta"})


def test_sgan_released_builds_gupta_et_al_s_generator_and_local_discriminator():
    model, config = released("3d")
    assert isinstance(model.sequence_encoder, ReleasedEncoder) and isinstance(model.decoder, ReleasedDecoder)
    assert isinstance(model.interaction, PoolHiddenNet)
    assert isinstance(model.decoder.discriminator, LocalDiscriminator)
    assert model.backbone.neighbour_rule().within_m is None
    assert model.backbone.phases() == ["d", "d", "g"]
    batch = make_batch(config, random_scenes(4, seed=5))
    with torch.no_grad():
        logits = model.decoder.discriminator(batch, batch.fut_traj[:, None])
    assert logits.shape == (batch.B, 1, batch.N)


def test_sgan_released_trains_every_parameter_and_is_deterministic_and_batch_independent():
    model, config = released("2d")
    scenes = random_scenes(4, seed=6)
    batch = make_batch(config, scenes)
    before = {k: p.detach().clone() for k, p in model.named_parameters()}
    logs = training_step(model, config, batch, step=0, lr=1e-2)
    assert set(logs) == {"loss", "variety", "adversarial", "discriminator"}
    frozen = [k for k, p in model.named_parameters() if torch.equal(before[k], p.detach())]
    assert not frozen
    model.eval()
    with torch.no_grad():
        whole = model(batch).traj
        assert torch.equal(whole, model(batch).traj)
        alone = model(make_batch(config, scenes[1:2])).traj
    n = alone.shape[1]
    torch.testing.assert_close(whole[1:2, :n], alone, atol=1e-5, rtol=0)


def test_sgan_released_variety_picks_one_sample_for_the_whole_scene():
    model, config = released()
    batch = make_batch(config, random_scenes(2, seed=7))
    pred = model(batch)
    loss = model.backbone.loss(pred, batch)
    # the scene's best sample, not each agent's best: never below the per-agent minimum
    from socialpose_plugin_gan.gan import scene_variety_loss

    assert torch.isfinite(loss) and loss == scene_variety_loss(pred, batch)
    k = pred.traj.shape[2]
    one = [scene_variety_loss(type(pred)(traj=pred.traj[:, :, i:i + 1], mode_logits=pred.mode_logits[:, :, :1],
                                         pred_valid=pred.pred_valid), batch) for i in range(k)]
    assert loss <= min(one) + 1e-6
