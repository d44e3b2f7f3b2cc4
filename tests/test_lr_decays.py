"""The epoch decay's end (``lr_decays``): after that many decays the rate stays, as AutoBots'
MultiStepLR milestones 10 20 30 40 50 do; without it the step decay keeps going."""

import csv

import pytest

from socialpose_core.engine.config import ConfigError, TrainConfig, resolve_config
from socialpose_core.engine.trainer import train
from socialpose_core.plugins import get_manager
from socialpose_core.testing import random_scenes


@pytest.fixture(scope="module")
def scenes():
    data = random_scenes(24, seed=4)
    return {"train": data[:16], "val": data[16:20], "test": data[20:]}


def config(**kw):
    # one step an epoch (16 scenes, batch 16), a decay after every epoch
    values = dict(max_steps=5, batch_size=16, epochs=100, lr=0.01, lr_step=1, lr_gamma=0.5, checkpoint_every=1)
    values.update(kw)
    return resolve_config(get_manager().backbone("vanilla_lstm"), pose="none", budget="smoke", data="contract", **values)


def logged_rates(folder):
    with open(folder / "steps.csv") as f:
        return [float(row["lr"]) for row in csv.DictReader(f)]


def test_the_rate_stays_after_the_last_decay(tmp_path, scenes):
    train(config(lr_decays=2), scenes, tmp_path / "ended")
    assert logged_rates(tmp_path / "ended") == pytest.approx([0.01, 0.005, 0.0025, 0.0025, 0.0025])
    train(config(), scenes, tmp_path / "endless")
    assert logged_rates(tmp_path / "endless") == pytest.approx([0.01, 0.005, 0.0025, 0.00125, 0.000625])


def test_a_run_killed_after_the_last_decay_resumes_at_the_rate_it_had(tmp_path, scenes):
    def kill_after_three(step, total, logs):
        if step == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(config(lr_decays=2), scenes, tmp_path / "run", progress=kill_after_three)
    train(config(lr_decays=2), scenes, tmp_path / "run", resume=True)
    assert logged_rates(tmp_path / "run") == pytest.approx([0.01, 0.005, 0.0025, 0.0025, 0.0025])


def test_autobots_ends_after_five_decays_and_the_lstms_do_not():
    manager = get_manager()
    assert resolve_config(manager.backbone("autobots"), pose="none", budget="smoke", data="contract").lr_decays == 5
    assert resolve_config(manager.backbone("vanilla_lstm"), pose="none", budget="smoke", data="contract").lr_decays is None


def test_a_negative_count_names_the_field():
    values = {**config().to_dict(), "lr_decays": -1}
    with pytest.raises(ConfigError, match="lr_decays"):
        TrainConfig.from_dict(values)
