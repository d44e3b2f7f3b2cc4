"""Export: the written TorchScript / ONNX file, run by its own runtime, equals the Predictor."""

import importlib.util
import json
import zipfile

import numpy as np
import pytest
import torch
from torch import nn

from socialpose_core.backbone import Backbone
from socialpose_core.engine.config import TrainConfig
from socialpose_core.engine.trainer import train
from socialpose_core.export import (NOT_EXPORTABLE, ExportError, export_checkpoint, load_exported, read_metadata,
                                    scene_inputs)
from socialpose_core.features import Features, Prediction
from socialpose_core.hookspecs import hookimpl
from socialpose_core.plugins import get_manager
from socialpose_core.predictor import Predictor
from socialpose_core.testing import TEST_PROTOCOL, random_scenes, smoke_config

TOL = 1e-4
AGENTS = 8  # above AutoBots' 6 nearest agents: its neighbour selection is in the file


def _checkpoint(folder, backbone, pose="3d"):
    scenes = random_scenes(6, seed=2)
    train(smoke_config(backbone, pose, max_steps=1, batch_size=4), {"train": scenes[:4], "val": scenes[4:]},
          folder / "pose")
    return folder / "pose"


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    return {name: _checkpoint(tmp_path_factory.mktemp(name), name) for name in ("vanilla_lstm", "autobots")}


@pytest.fixture(scope="module")
def exported(checkpoints, tmp_path_factory):
    folder = tmp_path_factory.mktemp("exported")
    return {name: export_checkpoint(path, "torchscript", folder / f"{name}.pt", num_agents=AGENTS)
            for name, path in checkpoints.items()}


def assert_agrees(model, predictor, scenes):
    """Every scene of ``scenes`` (one batch) as the Predictor predicts it, to TOL; NaN where not predicted."""
    traj, probs, valid = model.predict_scenes(scenes)
    assert traj.shape[:2] == (len(scenes), AGENTS) and probs.shape == traj.shape[:3]
    for b, want in enumerate(predictor.predict_many(scenes)):
        n = len(want.valid)
        assert np.array_equal(valid[b, :n], want.valid) and not valid[b, n:].any()
        np.testing.assert_allclose(traj[b, :n][want.valid], want.traj[want.valid], atol=TOL, rtol=0)
        np.testing.assert_allclose(probs[b, :n][want.valid], want.probs[want.valid], atol=TOL, rtol=0)
        assert np.isnan(traj[b][~valid[b]]).all()
    return int(valid.sum())


@pytest.mark.parametrize("backbone", ["vanilla_lstm", "autobots"])
def test_the_torchscript_file_agrees_with_the_predictor(backbone, checkpoints, exported):
    report = exported[backbone]
    assert report.max_abs_diff <= TOL and report.runtime == "torch.jit.load" and report.scenes_checked > 0
    model = load_exported(report.path)
    predictor = Predictor.from_checkpoint(checkpoints[backbone])
    scenes = random_scenes(9, seed=21, max_agents=AGENTS)  # other scenes than the export's own check
    assert assert_agrees(model, predictor, scenes) > len(scenes)
    assert_agrees(model, predictor, scenes[:1])  # the batch dimension is not the traced one


def test_autobots_keeps_its_nearest_agents_in_the_file(checkpoints, exported):
    model = load_exported(exported["autobots"].path)
    crowd = max(random_scenes(30, seed=4, max_agents=AGENTS), key=lambda s: s.num_agents)
    assert crowd.num_agents > 6
    _, _, valid = model.predict_scenes([crowd])
    assert 0 < valid.sum() <= 6  # the others are dropped by the rule, as in the Predictor
    assert_agrees(model, Predictor.from_checkpoint(checkpoints["autobots"]), [crowd])


def test_unobserved_steps_and_joints_may_be_nan(exported):
    model = load_exported(exported["autobots"].path)
    meta = model.metadata
    inputs = scene_inputs(random_scenes(4, seed=8, max_agents=AGENTS), meta)
    expected = model.run(inputs)
    obs_traj, obs_valid, _, _, obs_pose, pose_mask = inputs
    assert not obs_valid.all() and not pose_mask.all()
    obs_traj[~obs_valid], obs_pose[~pose_mask] = np.nan, np.nan
    for got, want in zip(model.run(inputs), expected):
        np.testing.assert_array_equal(got, want)


def test_the_metadata_round_trips(checkpoints, exported):
    path = exported["autobots"].path
    meta = read_metadata(path)
    predictor = Predictor.from_checkpoint(checkpoints["autobots"])
    assert TrainConfig.from_dict(meta["config"]) == predictor.config
    assert meta["protocol"] == {"obs_len": 9, "pred_len": 12, "fps": TEST_PROTOCOL.fps, "units": "m"}
    assert [i["name"] for i in meta["inputs"]] == ["obs_traj", "obs_valid", "agent_valid", "agent_class", "obs_pose",
                                                   "pose_mask"]
    assert meta["inputs"][4]["shape"] == ["B", AGENTS, 9, 17, 3]
    assert [(o["name"], o["shape"]) for o in meta["outputs"]] == [
        ("traj", ["B", AGENTS, 3, 12, 2]), ("probs", ["B", AGENTS, 3]), ("valid", ["B", AGENTS])]
    assert "scene's own frame" in meta["frame"] and meta["num_agents"] == AGENTS
    # readable with the standard library alone: a JSON file in the TorchScript archive, no pickle
    with zipfile.ZipFile(path) as z:
        name = next(n for n in z.namelist() if n.endswith("extra/socialpose.json"))
        assert json.loads(z.read(name)) == meta
    arrays = scene_inputs(random_scenes(3, seed=1), meta)
    assert [list(a.shape[1:]) for a in arrays] == [i["shape"][1:] for i in meta["inputs"]]


def test_a_file_without_socialpose_metadata_is_refused(tmp_path):
    plain = tmp_path / "plain.pt"
    torch.jit.save(torch.jit.trace(nn.Linear(2, 2), torch.zeros(1, 2)), str(plain))
    with pytest.raises(ExportError, match="not a socialpose export"):
        load_exported(plain)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a model")
    with pytest.raises(ExportError):  # neither format (or, without onnx, the extra it would need)
        read_metadata(garbage)


def test_an_unknown_format_is_refused(checkpoints, tmp_path):
    with pytest.raises(ExportError, match="expected one of torchscript, onnx"):
        export_checkpoint(checkpoints["vanilla_lstm"], "tflite", tmp_path / "m.tflite")
    assert not (tmp_path / "m.tflite").exists()


def test_a_backbone_listed_as_not_exportable_is_refused(checkpoints, tmp_path, monkeypatch):
    monkeypatch.setitem(NOT_EXPORTABLE["torchscript"], "vanilla_lstm", "a reason given here")
    with pytest.raises(ExportError, match="backbone vanilla_lstm does not export to torchscript: a reason given here"):
        export_checkpoint(checkpoints["vanilla_lstm"], "torchscript", tmp_path / "m.pt")
    assert not (tmp_path / "m.pt").exists()


def test_scenes_with_more_agents_than_the_slots_are_refused(exported):
    meta = read_metadata(exported["vanilla_lstm"].path)
    crowd = max(random_scenes(30, seed=4, max_agents=AGENTS), key=lambda s: s.num_agents)
    with pytest.raises(ExportError, match=f"{crowd.num_agents} agents, the exported model has 2 slots"):
        scene_inputs([crowd], dict(meta, num_agents=2))


# -- a backbone whose trace is wrong: the check catches it ----------------------------------------


class _Encoder(nn.Module):
    def __init__(self, width):
        super().__init__()
        self.net = nn.Linear(2, width)

    def forward(self, batch, pose):
        return Features.from_steps(self.net(batch.flat(batch.obs_vel)), batch.flat(batch.obs_valid))


class _BranchingDecoder(nn.Module):
    """Goes another way when every agent of the batch walks slowly: Python control flow on the
    data, which a trace freezes at the example's branch."""

    def __init__(self, width, pred_len):
        super().__init__()
        self.out = nn.Linear(width, 2 * pred_len)

    def forward(self, features, batch, pose):
        steps = self.out(features.final).view(batch.A, -1, 2)
        if bool((batch.obs_vel.abs() < 1.0).all()):
            steps = steps + 1.0
        traj = batch.unflat(batch.flat(batch.last_obs)[:, None] + steps.cumsum(1))[:, :, None]
        return Prediction(traj=traj, mode_logits=torch.zeros(batch.B, batch.N, 1),
                          pred_valid=batch.agent_valid & batch.obs_valid[:, :, -1])


class BranchingToy(Backbone):
    name = "branching_toy"
    kind = "staged"

    def traj_width(self):
        return 8

    def build_sequence_encoder(self, widths, interaction=None):
        return _Encoder(widths.traj)

    def build_decoder(self, widths, interaction=None):
        return _BranchingDecoder(widths.interaction, widths.pred_len)


class _Plugin:
    @hookimpl
    def register_backbones(self, register):
        register(BranchingToy)


@pytest.fixture
def branching_toy():
    manager = get_manager()
    manager.register(_Plugin(), name="export-test-backbones")
    yield
    manager.unregister("export-test-backbones")


def test_an_export_that_differs_from_the_predictor_is_refused_and_not_written(branching_toy, tmp_path):
    checkpoint = _checkpoint(tmp_path, "branching_toy", pose="none")
    out = tmp_path / "toy.pt"
    with pytest.raises(ExportError, match="branching_toy exported to torchscript differs from the Predictor"):
        export_checkpoint(checkpoint, "torchscript", out, num_agents=1, scenes=_toy_scenes())
    assert not out.exists()


def _toy_scenes():
    """Single-agent scenes; the first two (the traced example) take the branch, the others not."""
    from socialpose_core.scene import Scene, SceneMeta

    scenes = []
    for i, speed in enumerate([0.1, 0.2, 3.0, 4.0]):
        t = TEST_PROTOCOL.seq_len
        traj = np.stack([np.arange(t) * speed, np.zeros(t)], -1)[None] + 5.0
        scenes.append(Scene(traj=traj, valid=np.ones((1, t), bool),
                            meta=SceneMeta(dataset="toy", scene_id=f"toy-{i}", protocol=TEST_PROTOCOL)))
    return scenes


# -- ONNX (the optional extra) -----------------------------------------------------------------------

needs_onnx = pytest.mark.skipif(not (importlib.util.find_spec("onnx") and importlib.util.find_spec("onnxruntime")),
                                reason="onnx and onnxruntime are not installed (pip install 'socialpose[onnx]')")


@needs_onnx
@pytest.mark.parametrize("backbone", ["vanilla_lstm", "autobots"])
def test_the_onnx_file_agrees_with_the_predictor(backbone, checkpoints, tmp_path):
    report = export_checkpoint(checkpoints[backbone], "onnx", tmp_path / "m.onnx", num_agents=AGENTS)
    assert report.runtime.startswith("onnxruntime") and report.max_abs_diff <= TOL
    model = load_exported(report.path)
    assert read_metadata(report.path)["config"]["backbone"] == backbone
    predictor = Predictor.from_checkpoint(checkpoints[backbone])
    scenes = random_scenes(5, seed=22, max_agents=AGENTS)
    assert_agrees(model, predictor, scenes)
    assert_agrees(model, predictor, scenes[:1])
