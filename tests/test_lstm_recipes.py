"""The LSTM family follows Trajnet++'s LSTM (trajnetbaselines/lstm/lstm.py @99a6e9d) step by step.

The reference loops scene by scene and agent by agent; ``trajnetpp_rollout`` below is that loop
written out (lstm.py:170-264) with our model's own weights, and our vectorised model must give
the same positions.
"""

import attrs
import numpy as np
import pytest
import torch

from socialpose_core.backbone import NeighbourRule
from socialpose_core.engine.trainer import make_batch
from socialpose_core.plugins import get_manager
from socialpose_core.scene import Scene, SceneMeta
from socialpose_core.testing import TEST_PROTOCOL, build, random_scenes, smoke_config
from socialpose_core.engine.trainer import make_model
from socialpose_plugin_lstm.recurrent import InputEmbedding, l2_loss, lstm_step

LSTMS = ["vanilla_lstm", "social_lstm", "directional_lstm", "dir_social_lstm"]
FAMILY = LSTMS + ["social_gan", "directional_gan"]


def walkers(count: int, seed: int, agents: int = 3) -> list[Scene]:
    """Scenes of ``agents`` fully observed walkers within a few metres of each other."""
    rng = np.random.default_rng(seed)
    t = np.arange(TEST_PROTOCOL.seq_len)[:, None] * TEST_PROTOCOL.dt
    scenes = []
    for s in range(count):
        start = rng.uniform(-1.5, 1.5, (agents, 1, 2))
        vel = rng.uniform(-1.2, 1.2, (agents, 1, 2))
        wiggle = 0.05 * rng.standard_normal((agents, TEST_PROTOCOL.seq_len, 2)).cumsum(1)
        traj = (start + vel * t[None] + wiggle).astype(np.float32)
        scenes.append(Scene(traj=traj, valid=np.ones(traj.shape[:2], bool),
                            meta=SceneMeta(dataset="walkers", scene_id=f"w{seed}-{s}", protocol=TEST_PROTOCOL)))
    return scenes


def trajnetpp_rollout(model, batch, teacher: bool):
    """lstm.py's forward for each scene alone, agent rows as the reference keeps them: [B, N, T, 2]."""
    enc, dec = model.sequence_encoder, model.decoder
    emb = enc.input_embedding
    pool = model.interaction if model.backbone.kind == "recurrent" else None
    head = dec.hidden2normal.linear

    def step(lstm, h, c, o1, o2):
        vel = o2 - o1
        x = torch.cat([torch.relu(emb.input_embeddings[0](vel * 4.0)), torch.zeros(len(vel), 2)], dim=1)
        if pool is not None:
            present = torch.ones(1, len(vel), dtype=torch.bool)
            x = torch.cat([x, pool(h[None], o2[None], vel[None], present)[0]], dim=1)
        h, c = lstm(x, (h, c))
        return h, c, head(h)[:, :2]

    out = []
    for s in range(batch.B):
        obs, fut = batch.obs_traj[s], batch.fut_traj[s]  # [N, T, 2]
        n = obs.shape[0]
        h = torch.zeros(n, enc.lstm.hidden_size)
        c = torch.zeros_like(h)
        positions = []
        for t in range(1, obs.shape[1]):
            h, c, mu = step(enc.lstm, h, c, obs[:, t - 1], obs[:, t])
            positions.append(obs[:, t] + mu)
        truth = [obs[:, -1]] + [fut[:, t] for t in range(fut.shape[1] - 1)]
        for t in range(fut.shape[1] - 1):
            if teacher:
                o1, o2 = truth[t].clone(), truth[t + 1].clone()
                o1[0], o2[0] = positions[-2][0], positions[-1][0]
            elif t == 0:  # prediction_truth starts at observed[-1]; only the primary's is replaced
                o1, o2 = obs[:, -1].clone(), positions[-1]
                o1[0] = positions[-2][0]
            else:
                o1, o2 = positions[-2], positions[-1]
            h, c, mu = step(dec.lstm, h, c, o1, o2)
            positions.append(o2 + mu)
        out.append(torch.stack(positions[-fut.shape[1]:], dim=1))
    return torch.stack(out)


@pytest.mark.parametrize("name", LSTMS)
@pytest.mark.parametrize("training", [False, True])
def test_the_vectorised_model_is_trajnetpps_step_by_step_loop(name, training):
    """(h, c) carried from encoder to decoder, ×4 and the zero tags, the pooled vector beside the
    embedding, the first decoder step from positions[-2], and (training) the neighbours' truth."""
    model, config = build(name, "none")
    batch = make_batch(config, walkers(3, seed=1))
    model.train(training)
    with torch.no_grad():
        ours = model(batch).traj[:, :, 0]
        expected = trajnetpp_rollout(model, batch, teacher=training and name != "vanilla_lstm")
    # vanilla: no teacher forcing needed, the primary's rows are the same either way; directional:
    # the neighbours' rows do not step in training (their positions are forced, the grid reads no state)
    primary_alone = name == "vanilla_lstm" or getattr(model.decoder, "primary_alone", False)
    rows = slice(0, 1) if training and primary_alone else slice(None)
    torch.testing.assert_close(ours[:, rows], expected[:, rows], atol=2e-5, rtol=0)


def test_one_input_embedding_serves_encoder_and_decoder_and_is_saved_once():
    model, _ = build("social_lstm", "3d")
    assert model.decoder.input_embedding is model.sequence_encoder.input_embedding
    keys = [k for k in model.state_dict() if "input_embedding" in k]
    assert keys == ["sequence_encoder.input_embedding.input_embeddings.0.weight",
                    "sequence_encoder.input_embedding.input_embeddings.0.bias"]


def test_parameter_names_stay_as_the_parity_check_maps_them():
    model, _ = build("social_lstm", "none")
    assert sorted(model.state_dict()) == sorted([
        "interaction.hidden_dim_encoding.weight", "interaction.hidden_dim_encoding.bias",
        "interaction.embedding.0.weight", "interaction.embedding.0.bias",
        "interaction.embedding.2.weight", "interaction.embedding.2.bias",
        "sequence_encoder.input_embedding.input_embeddings.0.weight",
        "sequence_encoder.input_embedding.input_embeddings.0.bias",
        *(f"{part}.lstm.{p}" for part in ("sequence_encoder", "decoder")
          for p in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")),
        "decoder.hidden2normal.linear.weight", "decoder.hidden2normal.linear.bias",
    ])


@pytest.mark.parametrize("name", ["social_lstm", "directional_lstm", "dir_social_lstm"])
def test_the_cell_reads_the_embedding_the_pooled_vector_and_the_own_pose_side_by_side(name):
    cls = get_manager().backbone(name)
    from socialpose_adapters.widths import compute_widths

    for d_pose, pooled, own_pose, own in ((0, 256, "input", 0), (64, 512, "input", 64), (64, 512, "grid", 0)):
        model = make_model(smoke_config(name, "none"))  # smoke sizes for the model; full widths below
        backbone = cls(own_pose=own_pose)
        widths = compute_widths(backbone, d_pose)
        assert widths.pooling_out == pooled
        encoder = backbone.build_sequence_encoder(widths, model.interaction)
        assert encoder.lstm.input_size == 64 + pooled + own and encoder.input_embedding.width == 64
        assert backbone.build_decoder(widths, model.interaction).lstm.input_size == 64 + pooled + own


@pytest.mark.parametrize("name", ["social_lstm", "directional_lstm", "dir_social_lstm", "directional_gan"])
@pytest.mark.parametrize("own_pose", ["input", "grid", "off"])
def test_a_lone_walkers_own_pose_reaches_its_prediction_unless_off(name, own_pose):
    """A grid holds neighbours only: alone in its scene, a walker's pose reaches its prediction
    through the LSTM's input ("input") or the grid embedding ("grid"), and not at all ("off")."""
    config = smoke_config(name, "3d")
    config = attrs.evolve(config, backbone_config={**config.backbone_config, "own_pose": own_pose})
    model = make_model(config)
    batch = make_batch(config, random_scenes(4, seed=6, max_agents=1))
    model.eval()
    with torch.no_grad():
        a = model(batch).traj
        batch.obs_pose = batch.obs_pose + 0.3 * torch.randn_like(batch.obs_pose)
        b = model(batch).traj
    moved = (a - b).abs().amax()
    assert moved == 0 if own_pose == "off" else moved > 1e-6


@pytest.mark.parametrize("name", ["social_lstm", "directional_gan"])
def test_a_saved_bool_own_pose_loads_as_the_path_it_meant(name):
    cls = get_manager().backbone(name)
    assert cls(own_pose=True).config.own_pose == "grid" and cls(own_pose=False).config.own_pose == "off"
    assert cls().config.own_pose == "input"
    with pytest.raises(ValueError):
        cls(own_pose="everywhere")


def test_pooled_hidden_states_keep_their_gradient_unless_detached():
    torch.manual_seed(0)
    lstm, emb = torch.nn.LSTMCell(8 + 4, 4), InputEmbedding(8)
    with torch.no_grad():
        lstm.weight_hh.zero_()  # h reaches the output through the pooled vector only
    through_pool = lambda states, pos, vel, present: states  # noqa: E731
    pos, prev, present = torch.randn(3, 2), torch.randn(3, 2), torch.ones(1, 3, dtype=torch.bool)
    for detach, expect_grad in ((False, True), (True, False)):
        h = torch.randn(3, 4, requires_grad=True)
        out, _ = lstm_step(lstm, emb, through_pool, h, torch.zeros(3, 4), pos, prev, present, detach_pooled=detach)
        (grad,) = torch.autograd.grad(out.sum(), h, allow_unused=True)
        assert (grad is not None and grad.abs().sum() > 0) == expect_grad


@pytest.mark.parametrize("name", ["social_lstm", "directional_lstm"])
def test_neighbours_are_teacher_forced_in_training_only_and_the_primary_never_reads_its_future(name):
    model, config = build(name, "none")
    batch = make_batch(config, walkers(2, seed=3))

    def primary(train, change):
        b = make_batch(config, walkers(2, seed=3))
        b.fut_traj[:, change] += 0.5
        model.train(train)
        with torch.no_grad():
            return model(b).traj[:, 0]

    with torch.no_grad():
        model.train(True)
        base_train = model(batch).traj[:, 0]
        model.eval()
        base_eval = model(batch).traj[:, 0]
    assert not torch.allclose(primary(True, slice(1, None)), base_train)  # the neighbours' truth is read
    torch.testing.assert_close(primary(True, 0), base_train)  # never the primary's own
    torch.testing.assert_close(primary(False, slice(None)), base_eval)  # at prediction nobody's
    model = make_model(smoke_config(name, "none", backbone_config={"objective": "all"}))
    model.train()
    with torch.no_grad():
        a = model(batch).traj
        changed = make_batch(config, walkers(2, seed=3))
        changed.fut_traj += 0.5
        torch.testing.assert_close(model(changed).traj, a)


def test_the_loss_is_trajnetpps_l2_of_the_primarys_displacements():
    model, config = build("directional_lstm", "none")
    batch = make_batch(config, walkers(3, seed=4))
    model.eval()
    with torch.no_grad():
        pred = model(batch)
        loss = model.backbone.loss(pred, batch)
        # loss.py:93-135 × the batch size 8 (trainer.py:263, 325): 100 · 8 · mean over (steps, primaries, xy)
        traj = pred.traj[:, 0, 0]  # [B, T, 2]
        pred_disp = traj - torch.cat([batch.last_obs[:, 0, None], traj[:, :-1]], dim=1)
        fut = batch.fut_traj[:, 0]
        true_disp = fut - torch.cat([batch.last_obs[:, 0, None], fut[:, :-1]], dim=1)
        expected = 100 * 8 * ((pred_disp - true_disp) ** 2).mean()
    torch.testing.assert_close(loss, expected)
    every = l2_loss(pred, batch, primary_only=False)
    assert not torch.isclose(every, loss)  # the neighbours' errors join with objective="all"


@pytest.mark.parametrize("name", FAMILY)
def test_every_backbone_of_the_family_drops_neighbours_never_within_6_m(name):
    cls = get_manager().backbone(name)
    options = {"objective": "all"} if name == "vanilla_lstm" else {}  # primary: below
    assert cls(**options).neighbour_rule() == NeighbourRule(within_m=6.0)
    assert cls(neighbours_within_m=None, **options).neighbour_rule() == NeighbourRule()


@pytest.mark.parametrize("pose", ["none", "3d"])
def test_vanilla_trains_on_the_primary_alone_with_the_same_loss_and_gradients(pose):
    """No interaction and the loss on the primary: the neighbours within 6 m change nothing the
    optimiser sees, so training drops them all; prediction still predicts every agent."""
    from socialpose_plugin_lstm.vanilla import PRIMARY_ALONE_IN_TRAINING

    model, config = build("vanilla_lstm", pose)
    batch = make_batch(config, random_scenes(8, seed=6))
    model.train()

    def step(rule):
        model.backbone.neighbour_rule = lambda: rule
        model.zero_grad()
        prediction = model(batch)
        loss = model.backbone.loss(prediction, batch)
        loss.backward()
        return prediction, loss.detach(), [p.grad.clone() for p in model.parameters() if p.grad is not None]

    near, near_loss, near_grads = step(NeighbourRule(within_m=6.0))
    alone, alone_loss, alone_grads = step(PRIMARY_ALONE_IN_TRAINING)
    assert near.pred_valid[:, 1:].any() and alone.pred_valid[:, 0].all() and not alone.pred_valid[:, 1:].any()
    torch.testing.assert_close(alone.traj[:, 0], near.traj[:, 0], atol=1e-6, rtol=0)
    torch.testing.assert_close(alone_loss, near_loss)
    assert len(alone_grads) == len(near_grads) and all(g.abs().sum() > 0 for g in alone_grads)
    for a, b in zip(alone_grads, near_grads):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)
    del model.backbone.neighbour_rule
    assert model.backbone.neighbour_rule() is PRIMARY_ALONE_IN_TRAINING
    model.eval()
    with torch.no_grad():
        assert torch.equal(model(batch).pred_valid, batch.agent_valid & batch.obs_valid[:, :, -1])


@pytest.mark.parametrize("pose", ["none", "3d"])
def test_directional_trains_the_primarys_rows_alone_with_the_same_loss_and_gradients(pose):
    """Its grid reads positions, velocities and pose, no hidden state, and the neighbours are
    teacher-forced: only the primaries' LSTM rows step in training, and the optimiser sees the same
    loss and gradients as when every row steps; prediction still steps every agent."""
    model, config = build("directional_lstm", pose)
    assert model.sequence_encoder.primary_alone and model.decoder.primary_alone
    batch = make_batch(config, random_scenes(8, seed=3, max_agents=5))
    model.train()

    def step(alone: bool):
        model.sequence_encoder.primary_alone = model.decoder.primary_alone = alone
        model.zero_grad()
        prediction = model(batch)
        loss = model.backbone.loss(prediction, batch)
        loss.backward()
        return prediction, loss.detach(), [p.grad.clone() for p in model.parameters() if p.grad is not None]

    every, every_loss, every_grads = step(False)
    alone, alone_loss, alone_grads = step(True)
    assert not torch.allclose(alone.traj[:, 1:], every.traj[:, 1:])  # the neighbours' rows did not step
    torch.testing.assert_close(alone.traj[:, 0], every.traj[:, 0], atol=1e-6, rtol=0)
    torch.testing.assert_close(alone_loss, every_loss)
    assert len(alone_grads) == len(every_grads) and all(g.abs().sum() > 0 for g in alone_grads)
    for a, b in zip(alone_grads, every_grads):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)
    model.eval()
    with torch.no_grad():
        predicted = model(batch).traj
        model.sequence_encoder.primary_alone = model.decoder.primary_alone = False
        torch.testing.assert_close(model(batch).traj, predicted, atol=0, rtol=0)


@pytest.mark.parametrize("name", ["social_lstm", "dir_social_lstm", "social_gan", "directional_gan"])
def test_backbones_whose_neighbours_matter_step_every_row(name):
    """A grid of hidden states (social, dir-social) reads the neighbours' states; the GANs' losses
    and discriminators read every agent: nobody's rows are skipped."""
    model, _ = build(name, "none")
    assert not getattr(model.sequence_encoder, "primary_alone", False)
    assert not getattr(model.decoder, "primary_alone", False)


def test_stepping_the_primary_alone_is_refused_where_the_pooling_reads_hidden_states():
    from socialpose_plugin_lstm.grid_pooling import GridPooling
    from socialpose_plugin_lstm.recurrent import PooledDecoder, PooledEncoder

    social = GridPooling("social", hidden=8, d_pose=0, out_dim=8)
    with pytest.raises(ValueError, match="hidden states"):
        PooledEncoder(social, 8, 8, 8, primary_alone=True)
    directional = GridPooling("directional", hidden=8, d_pose=0, out_dim=8)
    with pytest.raises(ValueError, match="teacher-forced"):
        PooledDecoder(directional, 8, 8, 8, teacher_forcing=False, primary_alone=True)


@pytest.mark.parametrize("name", FAMILY)
def test_the_schedule_is_trajnetpps_trainer(name):
    d = get_manager().backbone(name).train_defaults
    assert (d.lr, d.lr_step, d.lr_gamma, d.weight_decay, d.batch_size, d.epochs, d.grad_clip) == \
        (1e-3, 10, 0.1, 1e-4, 8, 25, None)


def test_social_lstm_is_trajnetpps_readme_run_and_the_others_the_trainer_defaults():
    cls = get_manager().backbone
    social = cls("social_lstm")().config
    assert (social.n, social.embedding_arch, social.layer_dim) == (16, "two_layer", 1024)
    for name in ("directional_lstm", "dir_social_lstm"):
        c = cls(name)().config
        assert (c.n, c.embedding_arch) == (12, "one_layer")


def test_vanilla_pose_reaches_the_first_displacement_and_every_decoder_step():
    model, config = build("vanilla_lstm", "3d")
    d_pose = model.widths.pose
    assert model.decoder.hidden2normal.linear.in_features == model.widths.traj + d_pose
    assert model.decoder.lstm.input_size == config.backbone_config["embedding"] + d_pose
    batch = make_batch(config, random_scenes(3, seed=5))
    ok = model(batch).pred_valid
    model.eval()
    with torch.no_grad():
        a = model(batch).traj[:, :, 0]
        batch.obs_pose = batch.obs_pose + 0.3 * torch.randn_like(batch.obs_pose)
        b = model(batch).traj[:, :, 0]
    assert ((a[:, :, 0] - b[:, :, 0]).norm(dim=-1)[ok] > 1e-6).all()  # the first step already
