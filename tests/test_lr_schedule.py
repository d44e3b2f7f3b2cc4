"""The learning-rate schedule: the warm-up (the rate rises linearly over the first steps, the epoch
decay on top) and the decay's end (``lr_decays``: after that many decays the rate stays, as AutoBots'
MultiStepLR milestones 10 20 30 40 50 do; without it the step decay keeps going)."""

import csv

import pytest

from socialpose_core.engine.config import ConfigError, TrainConfig, resolve_config
from socialpose_core.engine.trainer import train, warmup_factor
from socialpose_core.plugins import get_manager
from socialpose_core.testing import random_scenes


@pytest.fixture(scope="module")
def scenes():
    data = random_scenes(24, seed=3)
    return {"train": data[:16], "val": data[16:20], "test": data[20:]}


def config(**kw):
    values = dict(max_steps=8, batch_size=8, epochs=100, lr=0.01, lr_step=2, lr_gamma=0.5, warmup_steps=4,
                  checkpoint_every=1)
    values.update(kw)
    return resolve_config(get_manager().backbone("vanilla_lstm"), pose="none", budget="smoke", data="contract", **values)


def logged_rates(folder):
    with open(folder / "steps.csv") as f:
        return [float(row["lr"]) for row in csv.DictReader(f)]


def test_the_factor_rises_linearly_then_stays_one():
    assert [warmup_factor(s, 4) for s in range(6)] == [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
    assert warmup_factor(0, 0) == 1.0


def test_each_step_runs_at_the_warmed_rate_and_the_decay_is_unchanged(tmp_path, scenes):
    train(config(), scenes, tmp_path / "run")
    # 2 steps an epoch (16 scenes, batch 8), halving every 2 epochs: 0.01 for steps 1-4, 0.005 for 5-8
    assert logged_rates(tmp_path / "run") == pytest.approx([0.0025, 0.005, 0.0075, 0.01, 0.005, 0.005, 0.005, 0.005])
    train(config(warmup_steps=0), scenes, tmp_path / "plain")
    assert logged_rates(tmp_path / "plain") == pytest.approx([0.01] * 4 + [0.005] * 4)


def test_autobots_warms_up_and_others_do_not():
    backbones = get_manager().backbones
    assert backbones["autobots"].train_defaults.warmup_steps == 500
    assert backbones["vanilla_lstm"].train_defaults.warmup_steps == 0


def decaying(**kw):
    """One step an epoch (16 scenes, batch 16), a decay after every epoch, no warm-up."""
    return config(**{"max_steps": 5, "batch_size": 16, "lr_step": 1, "warmup_steps": 0, **kw})


def test_the_rate_stays_after_the_last_decay(tmp_path, scenes):
    train(decaying(lr_decays=2), scenes, tmp_path / "ended")
    assert logged_rates(tmp_path / "ended") == pytest.approx([0.01, 0.005, 0.0025, 0.0025, 0.0025])
    train(decaying(), scenes, tmp_path / "endless")
    assert logged_rates(tmp_path / "endless") == pytest.approx([0.01, 0.005, 0.0025, 0.00125, 0.000625])


def test_a_run_killed_after_the_last_decay_resumes_at_the_rate_it_had(tmp_path, scenes):
    def kill_after_three(step, total, logs):
        if step == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(decaying(lr_decays=2), scenes, tmp_path / "run", progress=kill_after_three)
    train(decaying(lr_decays=2), scenes, tmp_path / "run", resume=True)
    assert logged_rates(tmp_path / "run") == pytest.approx([0.01, 0.005, 0.0025, 0.0025, 0.0025])


def test_autobots_ends_after_five_decays_and_the_lstms_do_not():
    manager = get_manager()
    assert resolve_config(manager.backbone("autobots"), pose="none", budget="smoke", data="contract").lr_decays == 5
    assert resolve_config(manager.backbone("vanilla_lstm"), pose="none", budget="smoke", data="contract").lr_decays is None


def test_a_negative_count_names_the_field():
    values = {**decaying().to_dict(), "lr_decays": -1}
    with pytest.raises(ConfigError, match="lr_decays"):
        TrainConfig.from_dict(values)
