"""Training logs: steps.csv and validation.jsonl in the run folder, across kills and resumes; TensorBoard; curves."""

import sys

import pytest

from socialpose_core.engine.config import ConfigError, resolve_config
from socialpose_core.engine.logs import read_steps, read_validation
from socialpose_core.engine.trainer import train
from socialpose_core.plugins import get_manager
from socialpose_core.testing import random_scenes


@pytest.fixture(scope="module")
def scenes():
    data = random_scenes(40, seed=5)
    return {"train": data[:24], "val": data[24:32], "test": data[32:]}


def config(**kw):
    values = dict(max_steps=10, checkpoint_every=3, batch_size=8, epochs=5)
    values.update(kw)
    return resolve_config(get_manager().backbone("vanilla_lstm"), pose="none", budget="smoke", data="contract", **values)


def _kill_at(step):
    def progress(at, total, logs):
        if at == step:
            raise KeyboardInterrupt
    return progress


def _losses(rows):
    return [(r["step"], r["epoch"], r["loss"], r["lr"]) for r in rows]


def test_a_run_logs_every_step_and_every_validation(tmp_path, scenes):
    result = train(config(), scenes, tmp_path)
    rows = read_steps(tmp_path)
    assert list(rows[0]) == ["step", "epoch", "loss", "lr", "scenes_per_s"]
    assert [r["step"] for r in rows] == list(range(1, 11)) and [r["epoch"] for r in rows] == [0] * 3 + [1] * 3 + [2] * 3 + [3]
    assert all(r["loss"] > 0 and r["lr"] == pytest.approx(config().lr) and r["scenes_per_s"] > 0 for r in rows)
    val = read_validation(tmp_path)
    assert [(v["step"], v["val_ade"]) for v in val] == [(h["step"], h["val_ade"]) for h in result.history]
    assert val[-1]["best_val_ade"] == result.best_val


@pytest.mark.parametrize("kill_at", [5, 7])
def test_a_killed_and_resumed_run_logs_each_step_once(tmp_path, scenes, kill_at):
    train(config(), scenes, tmp_path / "full")
    with pytest.raises(KeyboardInterrupt):
        train(config(), scenes, tmp_path / "cut", progress=_kill_at(kill_at))
    assert [r["step"] for r in read_steps(tmp_path / "cut")] == list(range(1, kill_at + 1))
    with open(tmp_path / "cut" / "steps.csv", "a") as f:
        f.write("99,0,0.5")  # a writer killed mid-row
    train(config(), scenes, tmp_path / "cut", resume=True)
    assert _losses(read_steps(tmp_path / "cut")) == _losses(read_steps(tmp_path / "full"))
    assert [(v["step"], v["val_ade"]) for v in read_validation(tmp_path / "cut")] == \
        [(v["step"], v["val_ade"]) for v in read_validation(tmp_path / "full")]


def test_a_new_run_in_the_folder_starts_fresh_logs(tmp_path, scenes):
    train(config(), scenes, tmp_path)
    train(config(max_steps=4), scenes, tmp_path)
    assert [r["step"] for r in read_steps(tmp_path)] == [1, 2, 3, 4]


def test_tensorboard_without_the_package_is_one_clear_error(tmp_path, scenes, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # as if tensorboard were not installed
    with pytest.raises(ConfigError, match="--log tensorboard: the tensorboard package is not installed"):
        train(config(log="tensorboard"), scenes, tmp_path)
    with pytest.raises(ConfigError, match="config field 'log'"):
        config(log="wandb")


def test_tensorboard_event_files_hold_the_losses(tmp_path, scenes):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    train(config(log="tensorboard"), scenes, tmp_path)
    events = EventAccumulator(str(tmp_path / "tensorboard"))
    events.Reload()
    assert [e.step for e in events.Scalars("train/loss")] == list(range(1, 11))
    assert len(events.Scalars("val/ade")) == len(read_validation(tmp_path))


def test_resume_may_turn_tensorboard_on(tmp_path, scenes, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)
    with pytest.raises(KeyboardInterrupt):
        train(config(), scenes, tmp_path, progress=_kill_at(4))
    with pytest.raises(ConfigError, match="tensorboard package"):  # accepted as the same run, then refused for the package
        train(config(log="tensorboard"), scenes, tmp_path, resume=True)


def test_learning_curves_are_drawn_from_a_runs_logs(tmp_path, scenes):
    from socialpose_core.plots import draw_learning_curves

    train(config(), scenes, tmp_path / "run" / "baseline")
    train(config(lr=0.01), scenes, tmp_path / "run" / "pose")
    path = draw_learning_curves(tmp_path / "run")
    assert path == tmp_path / "run" / "curves.png" and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert draw_learning_curves(tmp_path / "run" / "pose", tmp_path / "one.png").is_file()
    with pytest.raises(ValueError, match="no training logs"):
        draw_learning_curves(tmp_path / "empty")
