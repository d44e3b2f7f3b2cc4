"""`socialpose run` trains the trajectory-only model in a second process beside the pose model:
the same models as one after the other, resumable after a kill, a failing second process one line."""

import json

import pytest
import torch
from inprocess_cli import socialpose

from socialpose_core.engine import side_training
from socialpose_core.engine.checkpoint import save_checkpoint
from socialpose_core.engine.config import TrainConfig
from socialpose_core.engine.run import compare
from socialpose_core.engine.side_training import LOG, SideTraining, start_side_training, worth_a_process
from socialpose_core.engine.trainer import TrainingError

OPTIONS = dict(pose="3d", budget="smoke", data_options={"train": "24", "val": "8", "test": "8"}, checkpoint_every=2)


def _quiet(_):
    pass


def _overall(result):
    return {label: m.metrics["overall"] for label, m in result.models.items()}


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    return compare("vanilla_lstm", root=tmp_path_factory.mktemp("serial"), parallel=False, say=_quiet, **OPTIONS)


@pytest.mark.slow
def test_socialpose_run_trains_side_by_side_the_models_of_one_after_the_other(tmp_path, serial, monkeypatch):
    monkeypatch.setattr(side_training, "available_cores", lambda: 2)
    monkeypatch.setattr(side_training, "MIN_STEPS", 0)  # the smoke budget's 6 steps would not repay a process
    args = ["run", "--budget", "smoke", "--pose", "3d", "--checkpoint-every", "2", "--out", str(tmp_path)]
    args += [f"--data-opt={k}={v}" for k, v in OPTIONS["data_options"].items()]
    side = socialpose(*args, "--name", "side")
    assert side.returncode == 0, side.stderr
    assert "in a second process beside the pose model" in " ".join(side.stdout.split())  # rich wraps lines
    assert "step 6/6" in (tmp_path / "side" / "baseline" / LOG).read_text()
    assert "two processes" in (tmp_path / "side" / "report.md").read_text()
    alone = socialpose(*args, "--name", "alone", "--serial")
    assert alone.returncode == 0, alone.stderr
    assert not (tmp_path / "alone" / "baseline" / LOG).exists()
    for name in ("side", "alone"):
        written = json.loads((tmp_path / name / "metrics.json").read_text())
        assert {label: written[label]["overall"] for label in ("baseline", "pose")} == _overall(serial), name


def test_two_processes_train_the_models_of_one_after_the_other(tmp_path, serial):
    side = compare("vanilla_lstm", root=tmp_path, name="side", parallel=True, say=_quiet, **OPTIONS)
    assert side.side_by_side and "step 6/6" in (tmp_path / "side" / "baseline" / LOG).read_text()
    assert _overall(side) == _overall(serial)


@pytest.mark.slow
def test_a_killed_side_by_side_run_resumes_to_the_same_models(tmp_path, serial):

    def stopper(label):
        def stop(step, total, logs):
            if label == "pose" and step == 3:
                raise KeyboardInterrupt
        return stop

    with pytest.raises(KeyboardInterrupt):
        compare("vanilla_lstm", root=tmp_path, name="killed", parallel=True, say=_quiet, progress=stopper, **OPTIONS)
    assert not (tmp_path / "killed" / "metrics.json").exists()
    resumed = compare("vanilla_lstm", root=tmp_path, name="killed", parallel=True, resume=True, say=_quiet, **OPTIONS)
    assert _overall(resumed) == _overall(serial)


def test_a_failing_second_process_is_one_line_naming_its_folder(tmp_path):
    config = TrainConfig(backbone="vanilla_lstm", data="no-such-dataset")
    side = SideTraining(config, tmp_path / "baseline", threads=1)
    with pytest.raises(TrainingError) as caught:
        side.wait()
    message = str(caught.value)
    assert "\n" not in message and str(tmp_path / "baseline") in message and "no-such-dataset" in message


def test_one_process_where_a_second_cannot_help(tmp_path, monkeypatch):
    configs = {"baseline": TrainConfig(backbone="vanilla_lstm"), "pose": TrainConfig(backbone="vanilla_lstm", pose="3d")}
    assert start_side_training(False, None, configs, tmp_path) is None
    assert start_side_training(True, None, {"pose": configs["pose"]}, tmp_path) is None  # one model
    assert start_side_training(True, object(), configs, tmp_path) is None  # data-parallel ranks
    assert not (tmp_path / "baseline").exists()
    monkeypatch.setattr(side_training, "available_cores", lambda: 1)
    assert start_side_training(None, None, configs, tmp_path) is None


def test_a_second_process_only_for_a_training_that_repays_its_start(tmp_path, monkeypatch):
    monkeypatch.setattr(side_training, "available_cores", lambda: 2)
    smoke = {"baseline": TrainConfig(backbone="vanilla_lstm", max_steps=6),
             "pose": TrainConfig(backbone="vanilla_lstm", pose="3d", max_steps=6)}
    assert start_side_training(None, None, smoke, tmp_path) is None
    assert not (tmp_path / "baseline").exists()
    long = TrainConfig(backbone="vanilla_lstm", max_steps=side_training.MIN_STEPS)
    assert worth_a_process(long, tmp_path / "new") and worth_a_process(TrainConfig(backbone="vanilla_lstm"), tmp_path)
    for name, stopped_by in (("running", None), ("finished", "patience")):
        save_checkpoint(tmp_path / name / "checkpoints" / "last-00000300.safetensors", torch.nn.Linear(1, 1), {},
                        {"step": 300, "stopped_by": stopped_by})
    assert worth_a_process(long, tmp_path / "running")  # a resumed run with steps left
    assert not worth_a_process(long, tmp_path / "finished")  # resuming it only loads its best checkpoint
    (tmp_path / "finished" / "checkpoints" / "last-00000400.safetensors").write_bytes(b"torn")
    assert worth_a_process(long, tmp_path / "finished")  # an unreadable newest file: the training decides
