"""Social-GAN and Directional-GAN: k modes, seeded noise, the two-optimiser training step, the pooling."""

import pytest
import torch

from socialpose_adapters.widths import compute_widths
from socialpose_core.engine.trainer import make_batch
from socialpose_core.testing import build, random_scenes, training_step
from socialpose_plugin_gan.gan import DirectionalGAN, SocialGAN
from socialpose_plugin_gan.pool_hidden import PoolHiddenNet

GANS = ["social_gan", "directional_gan"]


def _evaluated(name, pose, scenes, seed):
    """The smoke-sized model in eval mode and a batch of ``scenes`` random scenes."""
    model, config = build(name, pose)
    model.eval()
    return model, make_batch(config, random_scenes(scenes, seed=seed))


def _generate(model, batch, k, salt):
    pose = model.encode_pose(batch)
    return model.decoder(model.sequence_encoder(batch, pose), batch, pose, k=k, salt=salt)


@pytest.mark.parametrize("name", GANS)
def test_k_samples_become_k_distinct_equally_likely_modes(name):
    model, batch = _evaluated(name, "3d", scenes=5, seed=5)
    with torch.no_grad():
        pred = model(batch)
    k = model.backbone.config.k
    assert pred.traj.shape[2] == k == 4 and pred.num_modes == k
    assert torch.equal(pred.mode_logits, torch.zeros_like(pred.mode_logits))
    ok = pred.pred_valid
    for a in range(k):
        for b in range(a + 1, k):
            gap = (pred.traj[:, :, a] - pred.traj[:, :, b]).norm(dim=-1).amax(-1)  # [B, N]
            assert (gap[ok] > 1e-4).all(), f"modes {a} and {b} coincide"


@pytest.mark.parametrize("name", GANS)
def test_noise_is_fixed_at_eval_and_changes_with_the_training_step(name):
    model, batch = _evaluated(name, "none", scenes=3, seed=6)
    with torch.no_grad():
        assert torch.equal(model(batch).traj, model(batch).traj)
        step1, again, step2 = (_generate(model, batch, 2, s).traj for s in (1, 1, 2))
    assert torch.equal(step1, again) and not torch.allclose(step1, step2)


def test_discriminator_is_saved_and_has_its_own_optimiser():
    model, _ = build("social_gan", "2d")
    assert any(k.startswith("decoder.discriminator.") for k in model.state_dict())
    g_opt, d_opt = model.backbone.configure_optimizers(model, 1e-3, 0.0)
    g = {id(p) for grp in g_opt.param_groups for p in grp["params"]}
    d = {id(p) for grp in d_opt.param_groups for p in grp["params"]}
    assert d == {id(p) for p in model.decoder.discriminator.parameters()}
    assert not g & d and g | d == {id(p) for p in model.parameters()}


@pytest.mark.parametrize("name", GANS)
def test_training_step_lowers_the_variety_loss_on_a_tiny_problem(name):
    model, config = build(name, "none")
    batch = make_batch(config, random_scenes(4, seed=7))

    def variety():
        model.eval()
        with torch.no_grad():
            return model.backbone.loss(_generate(model, batch, 2, 0), batch).item()

    before = variety()
    for step in range(6):  # enough: on this problem the loss is under a fifth of its start by step 6
        logs = training_step(model, config, batch, step, lr=3e-3)
    assert set(logs) == {"loss", "variety", "adversarial", "discriminator"}
    assert all(isinstance(v, float) for v in logs.values())
    assert variety() < 0.8 * before


def test_pool_hidden_net_is_the_max_over_each_scenes_agents_of_the_papers_mlp():
    torch.manual_seed(0)
    pool = PoolHiddenNet(state_dim=5, out_dim=6, embedding=4, mlp=7)
    sizes = [3, 1, 2]
    b, n = len(sizes), max(sizes)
    states, pos = torch.randn(b, n, 5), torch.randn(b, n, 2)
    present = torch.zeros(b, n, dtype=torch.bool)
    for i, size in enumerate(sizes):
        present[i, :size] = True
    out = pool(states, pos, torch.zeros(b, n, 2), present)
    # Gupta et al.'s loop: for agent i, MLP([embed(pos_j - pos_i) ⊕ h_j]) for every j, then the max
    w1 = torch.cat([pool.pre_rel.weight, pool.pre_state.weight], dim=1)
    with torch.no_grad():
        for s, size in enumerate(sizes):
            for i in range(size):
                rows = [torch.cat([pool.spatial(pos[s, j] - pos[s, i]), states[s, j]]) for j in range(size)]
                hidden = torch.relu(torch.stack(rows) @ w1.T + pool.pre_rel.bias)
                expected = torch.relu(pool.post(hidden)).amax(0)
                torch.testing.assert_close(out[s, i], expected)


def test_gan_pooling_widths_double_with_pose():
    for cls in (SocialGAN, DirectionalGAN):
        w = compute_widths(cls(), 64)
        assert (w.pooling_in, w.pooling_out) == (192, 512)
        assert compute_widths(cls(), 0).pooling_out == 256
    assert SocialGAN().config.k == 20 and SocialGAN().config.k_train == 1 and SocialGAN().config.noise_dim == 16
    with pytest.raises(ValueError, match="noise_dim"):
        SocialGAN(noise_dim=128)
