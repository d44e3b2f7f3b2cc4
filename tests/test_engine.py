import warnings

import attrs
import pytest
import torch

from socialpose_core.engine.checkpoint import Checkpoint, CheckpointError, latest_checkpoint, rolling_paths
from socialpose_core.engine.config import resolve_config
from socialpose_core.engine.evaluate import evaluate
from socialpose_core.engine.trainer import TrainingError, train
from socialpose_core.plugins import get_manager
from socialpose_core.testing import random_scenes


@pytest.fixture(scope="module")
def scenes():
    data = random_scenes(40, seed=5)
    return {"train": data[:24], "val": data[24:32], "test": data[32:]}


def config(pose="3d", **kw):
    cls = get_manager().backbone("vanilla_lstm")
    values = dict(max_steps=9, checkpoint_every=2, batch_size=8, epochs=3)
    values.update(kw)
    return resolve_config(cls, pose=pose, budget="smoke", data="contract", **values)


def test_training_keeps_best_and_last_two_checkpoints(tmp_path, scenes):
    result = train(config(), scenes, tmp_path)
    ckdir = tmp_path / "checkpoints"
    assert (ckdir / "best.safetensors").is_file()
    assert len(rolling_paths(ckdir)) == 2
    ck = Checkpoint(ckdir / "best.safetensors")
    assert ck.config["backbone"] == "vanilla_lstm" and ck.config["skeleton"] == "h36m_17"
    assert result.steps == 9 and len(result.history) >= 3


def test_resume_after_interruption_equals_an_uninterrupted_run(tmp_path, scenes):
    full = train(config(), scenes, tmp_path / "full")
    # the "killed" run: stop after 5 steps (as a kill after the step-4 checkpoint would), then resume
    # checkpoints written with max_steps=5 cannot be resumed by a run with other options
    train(config(max_steps=5), scenes, tmp_path / "cut")
    with pytest.raises(TrainingError, match="different configuration"):
        train(config(), scenes, tmp_path / "cut", resume=True)
    part = tmp_path / "part"
    calls = []

    def stop_after(step, total, logs):
        calls.append(step)
        if step == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(config(), scenes, part, progress=stop_after)
    resumed = train(config(), scenes, part, resume=True)
    for (k, a), (_, b) in zip(full.model.state_dict().items(), resumed.model.state_dict().items()):
        assert torch.equal(a, b), k
    assert evaluate(full.model, full.config, scenes["test"]) == evaluate(resumed.model, resumed.config, scenes["test"])


def test_a_corrupted_checkpoint_is_detected_and_the_previous_one_used(tmp_path, scenes):
    train(config(), scenes, tmp_path)
    newest, older = rolling_paths(tmp_path / "checkpoints")
    data = bytearray(newest.read_bytes())
    data[-20:] = b"\x00" * 20
    newest.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="checksum|readable"):
        Checkpoint(newest)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ck = latest_checkpoint(tmp_path / "checkpoints")
    assert ck.path == older and any("previous checkpoint" in str(w.message) for w in caught)


def test_checkpoint_of_another_file_is_refused(tmp_path):
    bad = tmp_path / "x.safetensors"
    bad.write_text("not a checkpoint")
    with pytest.raises(CheckpointError, match="x.safetensors"):
        Checkpoint(bad)


def test_constant_velocity_needs_no_training(tmp_path, scenes):
    cls = get_manager().backbone("constant_velocity")
    result = train(resolve_config(cls, budget="smoke", data="contract"), scenes, tmp_path)
    assert result.steps == 0 and (tmp_path / "checkpoints" / "best.safetensors").is_file()


def test_pose_on_data_without_that_pose_kind_is_a_clear_error(tmp_path, scenes):
    from socialpose_core.engine.config import ConfigError

    no_pose = [attrs.evolve(s, pose2d=None, joint_valid2d=None) for s in scenes["train"]]
    with pytest.raises(ConfigError, match="--pose 2d: the data 'contract' has 3d pose"):
        train(config(pose="2d"), {**scenes, "train": no_pose}, tmp_path)
