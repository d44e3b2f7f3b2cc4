"""A checkpoint loaded into another backbone or pose setting is an error naming both configurations.

The one sanctioned exception is ``--init-from``: a trajectory-only checkpoint of the same backbone
warm-starts a pose model (function-preserving widening).
"""

import json
import sys

import attrs
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from socialpose_core.engine.checkpoint import Checkpoint, CheckpointError, checksum, save_checkpoint
from socialpose_core.engine.config import ConfigError
from socialpose_core.engine.trainer import TrainingError, make_model, train
from socialpose_core.testing import random_scenes, smoke_config


def _saved(tmp_path, backbone="vanilla_lstm", pose="3d", **kw):
    config = smoke_config(backbone, pose, **kw)
    path = tmp_path / f"{backbone}-{pose}.safetensors"
    save_checkpoint(path, make_model(config), config=config.to_dict(), train_state={})
    return Checkpoint(path), config


@pytest.mark.parametrize("other, words", [
    (dict(backbone="social_lstm", pose="3d"), ["vanilla_lstm with pose 3d", "social_lstm with pose 3d"]),
    (dict(backbone="vanilla_lstm", pose="none"), ["vanilla_lstm with pose 3d", "vanilla_lstm with pose none"]),
    (dict(backbone="vanilla_lstm", pose="2d"), ["vanilla_lstm with pose 3d", "vanilla_lstm with pose 2d"]),
    (dict(backbone="vanilla_lstm", pose="3d", joints=["arms_legs"]), ["vanilla_lstm with pose 3d", "joints=['arms_legs']"]),
])
def test_restore_into_another_configuration_names_both(tmp_path, other, words):
    ck, _ = _saved(tmp_path)
    backbone, pose = other.pop("backbone"), other.pop("pose")
    config = smoke_config(backbone, pose, **other)
    model = make_model(config)
    with pytest.raises(CheckpointError) as err:
        ck.restore(model, config=config.to_dict())
    message = str(err.value)
    assert ck.path.name in message and all(w in message for w in words), message
    assert "e.g." in message  # which weights differ
    with pytest.raises(CheckpointError, match="the model is .* with pose"):
        ck.restore(model)  # without the model's config: named from the model itself


def test_evaluate_a_checkpoint_whose_weights_do_not_fit_its_config_is_one_line(tmp_path):
    from typer.testing import CliRunner

    from socialpose_core.cli import app

    ck, _ = _saved(tmp_path)
    with safe_open(str(ck.path), framework="pt") as f:
        meta, tensors = f.metadata(), {k: f.get_tensor(k) for k in f.keys()}
    meta["config"] = json.dumps({**json.loads(meta["config"]), "pose": "none", "skeleton": None})  # a doctored file
    save_file(tensors, str(ck.path), metadata=meta)
    result = CliRunner().invoke(app, ["evaluate", "--checkpoint", str(ck.path)])
    assert result.exit_code == 2
    assert "checksum mismatch" in result.output and "Traceback" not in result.output  # the checksum covers the config
    meta["checksum"] = checksum(tensors, meta)  # doctored and signed again: the weights still tell
    save_file(tensors, str(ck.path), metadata=meta)
    result = CliRunner().invoke(app, ["evaluate", "--checkpoint", str(ck.path)])
    assert result.exit_code == 2
    assert "vanilla_lstm with pose none" in result.output and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1


def test_resume_with_another_configuration_is_refused(tmp_path):
    data = random_scenes(16, seed=2)
    scenes = {"train": data[:8], "val": data[8:], "test": data[8:]}
    train(smoke_config("vanilla_lstm", "3d", max_steps=2, checkpoint_every=1), scenes, tmp_path)
    with pytest.raises(TrainingError, match="vanilla_lstm with pose 3d.*different configuration.*pose '3d' vs 'none'"):
        train(smoke_config("vanilla_lstm", "none", max_steps=2, checkpoint_every=1), scenes, tmp_path, resume=True)


def test_init_from_trajectory_only_into_pose_is_the_one_exception(tmp_path):
    data = random_scenes(16, seed=2)
    scenes = {"train": data[:8], "val": data[8:], "test": data[8:]}
    base = train(smoke_config("vanilla_lstm", "none", max_steps=2), scenes, tmp_path / "base")
    warm = smoke_config("vanilla_lstm", "3d", max_steps=2, init_from=str(base.best_path))
    assert train(warm, scenes, tmp_path / "pose").steps == 2
    pose_ck = tmp_path / "pose" / "checkpoints" / "best.safetensors"
    with pytest.raises(ConfigError, match="vanilla_lstm with pose 3d.*this run is vanilla_lstm with pose 3d"):
        train(attrs.evolve(warm, init_from=str(pose_ck)), scenes, tmp_path / "again")
    with pytest.raises(ConfigError, match="vanilla_lstm with pose none.*social_lstm with pose 3d"):
        train(smoke_config("social_lstm", "3d", max_steps=2, init_from=str(base.best_path)), scenes, tmp_path / "other")


@pytest.mark.parametrize("backbone", ["autobots", "social_transmotion"])
def test_loading_a_pose_checkpoint_fills_no_values_into_its_shape_probe(tmp_path, monkeypatch, backbone):
    """The meta-device probe skips nn.init's initialisers (xavier-normal, nn.Embedding) and the
    time encoding is computed on the CPU: torch's meta ``normal_`` and ``arange`` would import
    torch._dynamo (4.7 s on the first load in a process)."""
    ck, config = _saved(tmp_path, backbone=backbone)
    reference = make_model(config).state_dict()
    monkeypatch.setitem(sys.modules, "torch._dynamo", None)  # `import torch._dynamo` now raises ImportError
    _, model = ck.build_model()
    loaded = model.state_dict()
    assert loaded.keys() == reference.keys() and all(torch.equal(loaded[k], v) for k, v in reference.items())


def test_the_shape_probe_skips_every_initialiser_without_importing_torch_dynamo(monkeypatch):
    from socialpose_core.engine.checkpoint_checks import shapes_only

    monkeypatch.setitem(sys.modules, "torch._dynamo", None)
    init = torch.nn.init
    with shapes_only():
        tensors = [torch.empty(6, 4) for _ in range(8)]
        for fill, t in zip([init.xavier_normal_, init.eye_, init.trunc_normal_, init.orthogonal_, init.kaiming_normal_,
                            init.normal_, init.uniform_, init.zeros_], tensors):
            assert fill(t) is t
        modules = [torch.nn.Embedding(5, 3), torch.nn.Linear(4, 2), torch.nn.LSTM(4, 8), torch.nn.LayerNorm(3)]
    assert all(t.is_meta and t.shape == (6, 4) for t in tensors)
    assert all(p.is_meta for m in modules for p in m.parameters())
    assert torch.nn.Linear(2, 2).weight.device.type == "cpu"  # only inside
