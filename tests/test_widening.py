"""Function-preserving widening and the warm start of a pose model from a trajectory-only checkpoint."""

import json

import pytest
import torch
from torch import nn

from socialpose_adapters.widening import UnsupportedConsumer, WideningError, warm_start_model, widen
from socialpose_core.backbone import Backbone
from socialpose_core.engine.trainer import make_batch
from socialpose_core.features import Features
from socialpose_core.hookspecs import hookimpl
from socialpose_core.plugins import get_manager
from socialpose_core.testing import build, random_scenes, training_step

TOL = 1e-6


# -- one consumer ------------------------------------------------------------------------------


def _consumers():
    torch.manual_seed(0)
    return {
        "Linear": (nn.Linear(12, 5), lambda m, x: m(x), (4, 12)),
        "LSTM": (nn.LSTM(12, 6, num_layers=2, batch_first=True), lambda m, x: m(x)[0], (3, 7, 12)),
        "LSTM-bidirectional": (nn.LSTM(12, 6, bidirectional=True), lambda m, x: m(x)[0], (7, 3, 12)),
        "LSTMCell": (nn.LSTMCell(12, 6), lambda m, x: m(x)[0], (4, 12)),
        "MultiheadAttention": (nn.MultiheadAttention(12, 3, batch_first=True), lambda m, x: m(x, x, x)[0], (3, 5, 12)),
        "TransformerEncoderLayer": (nn.TransformerEncoderLayer(12, 3, 24, dropout=0.0, batch_first=True),
                                    lambda m, x: m(x), (3, 5, 12)),
    }


@pytest.mark.parametrize("kind", list(_consumers()))
def test_a_widened_consumer_computes_what_it_did(kind):
    module, call, shape = _consumers()[kind]
    module.eval()
    x = torch.randn(*shape)
    extra = torch.randn(*shape[:-1], 7) * 10
    wide = widen(module, 7).eval()
    with torch.no_grad():
        before, after = call(module, x), call(wide, torch.cat([x, extra], -1))
    torch.testing.assert_close(after, before, atol=TOL, rtol=0)
    assert any(p.requires_grad for p in wide.parameters())


def test_an_unsupported_consumer_is_named_with_the_supported_ones():
    for module in (nn.GRU(4, 4), nn.Conv1d(4, 4, 3), nn.LayerNorm(4)):
        with pytest.raises(UnsupportedConsumer, match=type(module).__name__) as info:
            widen(module, 3)
        assert "nn.Linear, nn.LSTM, nn.LSTMCell, nn.MultiheadAttention, nn.TransformerEncoderLayer" in str(info.value)


# -- warm start of every built-in backbone that uses the adapter -------------------------------


def _reason_to_skip(name):
    cls = get_manager().backbone(name)
    if cls.has("own_fusion"):
        return f"{name} declares own_fusion: its pose model is not a widened trajectory-only model"
    if cls.has("no_parameters"):
        return f"{name} declares no_parameters: there is nothing to load"
    return None


@pytest.mark.parametrize("name", sorted(get_manager().backbones))
def test_warm_start_preserves_the_trajectory_only_function(name):
    reason = _reason_to_skip(name)
    if reason:
        pytest.skip(reason)
    source, source_config = build(name, "none", seed=1)
    data = random_scenes(6, seed=3)
    training_step(source, source_config, make_batch(source_config, data))  # a trained, not a fresh, state
    model, config = build(name, "3d", seed=2)
    pose_encoder = {k: v.clone() for k, v in model.pose_encoder.state_dict().items()}
    assert get_manager().hook.warm_start(model=model, state=source.state_dict(), source_config=source_config.to_dict())

    scenes = random_scenes(5, seed=11)
    source.eval(), model.eval()
    with torch.no_grad():
        expected = source(make_batch(source_config, scenes))
        got = model(make_batch(config, scenes))
    valid = expected.pred_valid
    assert torch.equal(got.pred_valid, valid)
    torch.testing.assert_close(got.traj[valid], expected.traj[valid], atol=TOL, rtol=0)
    torch.testing.assert_close(got.mode_logits[valid], expected.mode_logits[valid], atol=TOL, rtol=0)
    for key, value in model.pose_encoder.state_dict().items():  # the pose encoder keeps its fresh initialisation
        assert torch.equal(value, pose_encoder[key]), key


@pytest.mark.parametrize("name", ["vanilla_lstm", "trajectory_transformer", "social_lstm"])
def test_after_the_warm_start_fine_tuning_makes_pose_matter(name):
    source, source_config = build(name, "none", seed=1)
    model, config = build(name, "2d", seed=2)
    report = warm_start_model(model, source.state_dict(), source_config.to_dict())
    assert (report["widened"] or report["projections"]) and report["max_difference"] <= TOL
    batch = make_batch(config, random_scenes(6, seed=4))
    model.eval()
    with torch.no_grad():
        a = model(batch).traj
        moved = torch.randn_like(batch.obs_pose) * batch.pose_mask[..., None]
        batch.obs_pose = batch.obs_pose + moved
        b = model(batch).traj
    torch.testing.assert_close(a, b, atol=TOL, rtol=0)  # before fine-tuning the pose is read with zero weight
    for step in range(3):
        training_step(model, config, batch, step=step)
    model.eval()
    with torch.no_grad():
        c = model(batch).traj
        batch.obs_pose = batch.obs_pose - moved
        d = model(batch).traj
    assert not torch.allclose(c, d), "fine-tuning must teach the widened columns to read pose"


class _PairInteraction(nn.Module):
    """h_i + sum_j MLP([h_i ⊕ h_j ⊕ |x_i - x_j|]) over the scene (EqMotion-like): the fused width appears twice."""

    def __init__(self, width):
        super().__init__()
        self.edge = nn.Sequential(nn.Linear(2 * width + 1, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, features, batch):
        h = batch.unflat(features.final)  # [B, N, w]
        n = h.shape[1]
        pos = batch.last_obs
        dist = (pos[:, :, None] - pos[:, None]).norm(dim=-1, keepdim=True)
        pair = torch.cat([h[:, :, None].expand(-1, -1, n, -1), h[:, None].expand(-1, n, -1, -1), dist], dim=-1)
        pairs = batch.agent_valid[:, :, None] & batch.agent_valid[:, None]
        h = h + (self.edge(pair) * pairs[..., None]).sum(2)
        final = batch.flat(h)
        return Features(per_step=final[:, None].expand(-1, features.mask.shape[1], -1), mask=features.mask, final=final)


class _FinalDecoder(nn.Module):
    def __init__(self, width, pred_len, norm=False):
        super().__init__()
        self.norm = nn.LayerNorm(width) if norm else nn.Identity()
        self.out = nn.Linear(width, 2 * pred_len)

    def forward(self, features, batch, pose):
        from socialpose_core.features import Prediction

        steps = self.out(self.norm(features.final)).view(features.final.shape[0], -1, 2)
        traj = batch.unflat(batch.flat(batch.last_obs)[:, None] + steps.cumsum(1))[:, :, None]
        return Prediction(traj=traj, mode_logits=torch.zeros(batch.B, batch.N, 1),
                          pred_valid=batch.agent_valid & batch.obs_valid[:, :, -1])


class _StepEncoder(nn.Module):
    def __init__(self, width):
        super().__init__()
        self.net = nn.Linear(2, width)

    def forward(self, batch, pose):
        return Features.from_steps(self.net(batch.flat(batch.obs_vel)), batch.flat(batch.obs_valid))


class PairwiseToy(Backbone):
    name = "pairwise_toy"
    kind = "interleaved"

    def traj_width(self):
        return 8

    def build_sequence_encoder(self, widths, interaction=None):
        return _StepEncoder(widths.traj)

    def build_interaction_encoder(self, widths):
        return _PairInteraction(widths.fused)

    def build_decoder(self, widths, interaction=None):
        return _FinalDecoder(widths.interaction, widths.pred_len)


class NormalisedFusion(PairwiseToy):
    """Reads the fused features through a LayerNorm over their whole width: no zero columns can help."""

    name = "normalised_fusion"
    kind = "staged"

    def build_interaction_encoder(self, widths):
        return Backbone.build_interaction_encoder(self, widths)

    def build_decoder(self, widths, interaction=None):
        return _FinalDecoder(widths.interaction, widths.pred_len, norm=True)


class _Plugin:
    @hookimpl
    def register_backbones(self, register):
        register(PairwiseToy)
        register(NormalisedFusion)


@pytest.fixture
def toy_backbones():
    manager = get_manager()
    manager.register(_Plugin(), name="widening-test-backbones")
    yield
    manager.unregister("widening-test-backbones")


def test_the_fused_columns_are_found_where_the_layer_reads_them(toy_backbones):
    """A pair MLP reads [h_i ⊕ h_j ⊕ d_ij]: the old columns sit in three places, not in front."""
    source, source_config = build("pairwise_toy", "none", seed=1)
    model, config = build("pairwise_toy", "3d", seed=2)
    report = warm_start_model(model, source.state_dict(), source_config.to_dict())
    assert report["max_difference"] <= TOL
    old = source.state_dict()["interaction.edge.0.weight"]
    new = model.state_dict()["interaction.edge.0.weight"]
    nf, wide = source.widths.fused, model.widths.fused
    rows = old.shape[0]
    assert torch.equal(new[:rows, :nf], old[:, :nf])  # h_i
    assert torch.equal(new[:rows, wide:wide + nf], old[:, nf:2 * nf])  # h_j
    assert torch.equal(new[:rows, 2 * wide:], old[:, 2 * nf:])  # d_ij
    assert not new[:rows, nf:wide].any() and not new[:rows, wide + nf:2 * wide].any()  # the pose columns
    scenes = random_scenes(5, seed=11)
    source.eval(), model.eval()
    with torch.no_grad():
        expected, got = source(make_batch(source_config, scenes)).traj, model(make_batch(config, scenes)).traj
    torch.testing.assert_close(got, expected, atol=TOL, rtol=0)


def test_grown_rows_keep_their_values_and_their_consumers_get_zero_columns():
    """Social-LSTM's pooling doubles 32 -> 64 with pose (smoke widths): new rows fresh, read with zero weight."""
    source, source_config = build("social_lstm", "none", seed=1)
    model, _ = build("social_lstm", "3d", seed=2)
    fresh = model.state_dict()["interaction.embedding.2.weight"].clone()  # the grid embedding's output layer
    warm_start_model(model, source.state_dict(), source_config.to_dict())
    state = model.state_dict()
    old = source.state_dict()["interaction.embedding.2.weight"]
    new = state["interaction.embedding.2.weight"]
    assert new.shape[0] == 2 * old.shape[0]
    assert torch.equal(new[old.shape[0]:], fresh[old.shape[0]:])  # the new rows
    embedded = source.state_dict()["sequence_encoder.lstm.weight_ih"].shape[1] - old.shape[0]
    for consumer in ("sequence_encoder.lstm.weight_ih", "decoder.lstm.weight_ih"):  # read [e ⊕ pooled]
        assert not state[consumer][:, embedded + old.shape[0]:].any()


# -- what cannot be warm-started ---------------------------------------------------------------


def test_a_normalisation_over_the_fused_width_is_refused_with_the_reason(toy_backbones):
    source, source_config = build("normalised_fusion", "none")
    model, _ = build("normalised_fusion", "3d")
    with pytest.raises(WideningError, match=r"decoder.norm \(LayerNorm\) works over the fused width.*model_width"):
        warm_start_model(model, source.state_dict(), source_config.to_dict())


def test_an_own_fusion_backbone_is_refused():
    source, source_config = build("social_transmotion", "none")
    model, _ = build("social_transmotion", "3d")
    with pytest.raises(WideningError, match="own_fusion"):
        warm_start_model(model, source.state_dict(), source_config.to_dict())


# -- `socialpose train --init-from` end to end -------------------------------------------------

SMOKE_DATA = ["--data-opt", "train=48", "--data-opt", "val=16", "--data-opt", "test=16"]


def test_train_init_from_a_trajectory_only_checkpoint(tmp_path):
    from typer.testing import CliRunner

    from socialpose_core.cli import app
    from socialpose_core.datasets import load_dataset
    from socialpose_core.engine.checkpoint import Checkpoint
    from socialpose_core.engine.config import TrainConfig
    from socialpose_core.engine.trainer import make_model, warm_start

    runner = CliRunner()
    common = ["--plugin", "vanilla_lstm", "--budget", "smoke", "--out", str(tmp_path), *SMOKE_DATA]
    base = runner.invoke(app, ["train", *common, "--pose", "none", "--name", "base"])
    assert base.exit_code == 0, base.output
    checkpoint = tmp_path / "base" / "baseline"
    tuned = runner.invoke(app, ["train", *common, "--pose", "3d", "--name", "tuned", "--init-from", str(checkpoint)])
    assert tuned.exit_code == 0, tuned.output
    config = json.loads((tmp_path / "tuned" / "config.json").read_text())["pose"]
    assert config["init_from"] == str(checkpoint) and config["pose"] == "3d"
    assert (tmp_path / "tuned" / "metrics.json").is_file()

    # the fine-tuning started from an exact copy of the trajectory-only model
    ck = Checkpoint(checkpoint / "checkpoints" / "best.safetensors")
    source = make_model(TrainConfig.from_dict(ck.config))
    ck.restore(source)
    pose_config = TrainConfig.from_dict(config)
    model = make_model(pose_config)
    warm_start(model, pose_config)
    scenes = load_dataset("synthetic", {"train": "48", "val": "16", "test": "16"}).test[:8]
    source.eval(), model.eval()
    with torch.no_grad():
        a = source(make_batch(TrainConfig.from_dict(ck.config), scenes)).traj
        b = model(make_batch(pose_config, scenes)).traj
    torch.testing.assert_close(a, b, atol=TOL, rtol=0)

    wrong = runner.invoke(app, ["train", *common, "--pose", "3d", "--name", "wrong",
                                "--init-from", str(tmp_path / "tuned" / "pose")])
    assert wrong.exit_code == 2 and "a warm start loads a trajectory-only checkpoint" in wrong.output
