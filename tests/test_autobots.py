"""Behaviour of the AutoBot-Joint backbone: scene-level modes, its fusion point, the joint loss."""

from __future__ import annotations

import math

import attrs
import pytest
import torch

from socialpose_core.engine.trainer import make_batch
from socialpose_core.features import Prediction
from socialpose_core.testing import build, random_scenes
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
    # posterior all on mode 0 against a uniform prior: KL = log 2, times the recipe's weight 20
    kl_weight = model.backbone.config.kl_weight
    assert kl_weight == 20.0
    assert terms["kl"].item() == pytest.approx(kl_weight * math.log(2), abs=1e-3)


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


def test_predictions_are_positions_in_the_scene_frame_not_offsets(scenes):
    """As the reference's output model: with a zero output map every agent's mean is the origin."""
    model, config = build("autobots", "none")
    model.eval()
    batch = make_batch(config, scenes)
    decoder = next(m for m in model.modules() if type(m).__name__ == "AutoBotJointDecoder")
    with torch.no_grad():
        decoder.output[-1].weight.zero_()
        decoder.output[-1].bias.zero_()
        pred = model(batch)
    assert batch.obs_traj[:, 1:, -1].abs().sum() > 0  # neighbours away from the origin
    assert torch.equal(pred.traj[pred.pred_valid], torch.zeros_like(pred.traj[pred.pred_valid]))


def test_initialisation_follows_the_reference():
    """Stacked layers start as copies of the first (nn.TransformerEncoder clones its layer); Q and P
    are drawn with the xavier bound of the reference's [T, 1, c, 1, d] and [c, 1, 1, d] shapes."""
    from socialpose_plugin_autobots.autobot import AutoBotJointDecoder, AutoBotsConfig, TemporalBlock

    torch.manual_seed(0)
    c = AutoBotsConfig()
    block = TemporalBlock(c, 9)
    a, b = (dict(layer.named_parameters()) for layer in block.layers)
    assert all(torch.equal(a[name], b[name]) for name in a)
    decoder = AutoBotJointDecoder(c, 128, 12, 9)
    t, k, d = 12, c.modes, c.hidden
    q_bound = math.sqrt(6.0 / (k * d + t * k * d))
    p_bound = math.sqrt(6.0 / (d + k * d))
    assert q_bound * 0.98 < decoder.queries.abs().max() <= q_bound
    assert p_bound * 0.95 < decoder.mode_queries.abs().max() <= p_bound
    first, second = decoder.temporal[0]
    assert torch.equal(first.cross_attn.kv.weight, second.cross_attn.kv.weight)
    assert torch.equal(decoder.output[0].bias, torch.zeros(d))


def test_the_references_mode_biases_cancel_in_the_scene_softmax(scenes):
    """The reference's mode attention and prob_predictor have value, output and score biases; shared
    by every mode, they leave the prior unchanged, so ours leaves them out."""
    model, config = build("autobots", "none")
    model.eval()
    batch = make_batch(config, scenes)
    decoder = next(m for m in model.modules() if type(m).__name__ == "AutoBotJointDecoder")
    d = decoder.config.hidden
    with torch.no_grad():
        before = model(batch).mode_logits
        score = torch.nn.Linear(d, 1)
        score.weight.copy_(decoder.mode_score.weight)
        score.bias.fill_(3.0)
        out = torch.nn.Linear(d, d)
        out.weight.copy_(decoder.mode_attention.out.weight)
        out.bias.normal_()
        kv = torch.nn.Linear(d, 2 * d)
        kv.weight.copy_(decoder.mode_attention.kv.weight)
        kv.bias.normal_()
        decoder.mode_score, decoder.mode_attention.out, decoder.mode_attention.kv = score, out, kv
        after = model(batch).mode_logits
    torch.testing.assert_close(before, after, atol=1e-5, rtol=0)


def _with_prior(prior: str):
    from socialpose_core.engine.trainer import make_model
    from socialpose_core.testing import smoke_config

    config = smoke_config("autobots", "3d", seed=0)
    config = attrs.evolve(config, backbone_config={**config.backbone_config, "prior": prior})
    model = make_model(config)
    return model, config, next(m for m in model.modules() if type(m).__name__ == "AutoBotJointDecoder")


def test_the_steps_prior_starts_as_the_references_prior(scenes):
    steps, config, _ = _with_prior("steps")
    reference, _, _ = _with_prior("reference")
    state = {k: v for k, v in steps.state_dict().items() if ".mode_steps." not in k}
    reference.load_state_dict(state)  # strict: the reference has every other weight
    batch = make_batch(config, scenes)
    with torch.no_grad():
        a, b = steps.eval()(batch), reference.eval()(batch)
    torch.testing.assert_close(a.mode_logits, b.mode_logits, atol=1e-6, rtol=0)
    torch.testing.assert_close(a.traj, b.traj, atol=0, rtol=0)


@pytest.mark.parametrize("prior", ["reference", "steps"])
def test_only_the_steps_prior_reads_what_every_encoded_step_shares(scenes, prior):
    """The reference's mode logits differ only through how the encoded steps differ from their mean
    (docs/backbones_attention.md, "The mode prior on Bandai, converged")."""
    model, config, decoder = _with_prior(prior)
    model.eval()
    if decoder.mode_steps is not None:
        torch.nn.init.normal_(decoder.mode_steps[-1].weight)  # as trained, not its zero start
    batch = make_batch(config, scenes)
    seen = {}
    hook = decoder.register_forward_pre_hook(lambda m, args: seen.update(features=args[0]))
    with torch.no_grad():
        model(batch)
        hook.remove()
        f = seen["features"]
        shifted = attrs.evolve(f, per_step=f.per_step + 3.0 * torch.randn(f.per_step.shape[-1]))
        before, after = decoder(f, batch, None).mode_logits, decoder(shifted, batch, None).mode_logits
    if prior == "reference":
        torch.testing.assert_close(before, after, atol=1e-4, rtol=0)
    else:
        assert (before - after).abs().max() > 1e-2


def test_the_scene_keeps_the_six_nearest_agents_by_default_through_the_neighbour_rule():
    from socialpose_plugin_autobots.autobot import AutoBots

    assert AutoBots().neighbour_rule().nearest == 6  # the reference's TrajNet++ scenes: 1 + 5 agents
    assert AutoBots(nearest=None).neighbour_rule().keeps_all(training=True)


def test_with_nearest_two_only_the_closest_neighbour_is_predicted():
    from socialpose_core.engine.trainer import make_model
    from socialpose_core.testing import smoke_config

    scenes = random_scenes(4, seed=2, max_agents=4)
    config = smoke_config("autobots", "none", backbone_config={**_smoke("autobots"), "nearest": 2})
    model = make_model(config)
    model.eval()
    batch = make_batch(config, scenes)
    with torch.no_grad():
        pred = model(batch)
    kept = pred.pred_valid.sum(1)
    assert (kept <= 2).all() and (kept == 2).any()
    assert pred.pred_valid[:, 0].all()


def _smoke(name):
    from socialpose_core.plugins import get_manager

    return dict(get_manager().backbone(name).smoke_config)


def _reference_style_joint_loss(traj, scale, corr, log_prior, truth, entropy_weight, kl_weight, known=None):
    """The reference's loop formulation (utils/train_helpers.py:130-206) with torch.distributions:
    traj [B, N, K, T, 2] over N agent slots, truth [B, N, T, 2], ``known`` [B, N, T] the slots' known
    future steps (its ``agents_masks``; None: every one). An empty slot's entropy is taken as 0 (ours
    predicts nothing there; the reference's is that of whatever it predicts for the empty slot)."""
    from torch.distributions import Laplace, MultivariateNormal

    b, n, k, t, _ = traj.shape
    known = torch.ones(b, n, t) if known is None else known.float()
    nll = []
    for mode in range(k):  # per mode: the sum over steps of the mean over the known agents of -log p
        lap = Laplace(traj[:, :, mode], scale[:, :, mode])
        nll.append(((-lap.log_prob(truth).sum(-1) * known).sum(1) / known.sum(1)).sum(-1))  # [B]
    nll = torch.stack(nll, dim=1)  # [B, K]
    with torch.no_grad():
        post = torch.softmax(log_prior - nll, dim=-1)
    loss = sum((nll[:, mode] * post[:, mode]).mean() for mode in range(k))
    entropies = []
    filled = known.any(-1, keepdim=True).float()  # [B, N, 1] slots holding an agent
    for mode in range(k):
        sx, sy, rho = scale[:, :, mode, :, 0], scale[:, :, mode, :, 1], corr[:, :, mode]
        cov = torch.stack([torch.stack([sx**2, rho * sx * sy], -1), torch.stack([rho * sx * sy, sy**2], -1)], -2)
        entropies.append(MultivariateNormal(traj[:, :, mode], covariance_matrix=cov).entropy() * filled)  # [B, N, T]
    entropy = torch.stack(entropies, 1).sum(-1).mean(-1).max(1).values.mean()  # [B, K, N, T] -> scalar
    loss = loss + entropy_weight * entropy
    kl = kl_weight * torch.nn.KLDivLoss(reduction="batchmean")(log_prior, post)
    dist = (traj - truth[:, :, None]).norm(dim=-1)  # [B, N, K, T]
    fde = (dist[..., -1] * known[:, :, None, -1]).mean(1)  # [B, K]: over the N slots, an empty one 0
    ade = (dist * known[:, :, None]).mean(1).mean(-1)
    adefde = 100.0 * (ade + fde).min(-1).values.mean()
    return loss + kl + adefde


def _random_joint_prediction(b, n, k, t, seed):
    g = torch.Generator().manual_seed(seed)
    truth = torch.randn(b, n, t, 2, generator=g)
    traj = truth[:, :, None] + 0.5 * torch.randn(b, n, k, t, 2, generator=g)
    scale = 0.05 + torch.rand(b, n, k, t, 2, generator=g)
    corr = 0.8 * (2 * torch.rand(b, n, k, t, generator=g) - 1)
    log_prior = torch.log_softmax(torch.randn(b, k, generator=g), dim=-1)
    return truth, traj, scale, corr, log_prior


def test_the_vectorised_joint_loss_equals_the_references_loop_form_on_full_scenes():
    from types import SimpleNamespace

    from socialpose_plugin_autobots.autobot import AutoBotsConfig

    b, n, k, t = 3, 4, 6, 12
    truth, traj, scale, corr, log_prior = _random_joint_prediction(b, n, k, t, seed=0)
    everyone = torch.ones(b, n, dtype=torch.bool)
    pred = Prediction(traj=traj, mode_logits=log_prior[:, None].expand(b, n, k), pred_valid=everyone,
                      joint_modes=True, scale=scale, corr=corr)
    batch = SimpleNamespace(agent_valid=everyone, fut_valid=torch.ones(b, n, t, dtype=torch.bool), fut_traj=truth)
    theirs = _reference_style_joint_loss(traj, scale, corr, log_prior, truth, 40.0, 20.0)
    for average_over in ("slots", "agents"):  # the same where every slot holds an agent
        c = AutoBotsConfig(nearest=n, average_over=average_over)
        torch.testing.assert_close(sum(joint_loss(pred, batch, c).values()), theirs, rtol=1e-5, atol=1e-4)


def test_on_padded_scenes_the_slot_average_is_the_references():
    """Empty slots and unknown future steps count 0 in the reference's entropy and ADE/FDE means over
    its 6 slots; ``average_over="agents"`` divides by the agents there instead (a larger loss)."""
    from types import SimpleNamespace

    from socialpose_plugin_autobots.autobot import AutoBotsConfig

    b, n, k, t = 3, 6, 6, 12
    truth, traj, scale, corr, log_prior = _random_joint_prediction(b, n, k, t, seed=1)
    agents = torch.tensor([[1, 1, 1, 0, 0, 0], [1, 1, 1, 1, 1, 0], [1, 0, 0, 0, 0, 0]], dtype=torch.bool)
    fut_valid = agents[..., None].expand(b, n, t).clone()
    fut_valid[0, 2, 7:] = False  # an agent leaving before the horizon
    pred = Prediction(traj=traj, mode_logits=log_prior[:, None].expand(b, n, k), pred_valid=agents,
                      joint_modes=True, scale=scale, corr=corr)
    batch = SimpleNamespace(agent_valid=agents, fut_valid=fut_valid, fut_traj=truth)
    theirs = _reference_style_joint_loss(traj, scale, corr, log_prior, truth, 40.0, 20.0, known=fut_valid)
    slots = AutoBotsConfig()
    assert (slots.average_over, slots.nearest) == ("slots", 6)
    torch.testing.assert_close(sum(joint_loss(pred, batch, slots).values()), theirs, rtol=1e-5, atol=1e-4)
    per_agent = joint_loss(pred, batch, AutoBotsConfig(average_over="agents"))
    assert per_agent["adefde"] > joint_loss(pred, batch, slots)["adefde"]
