"""Learning-rate warm-up: the rate rises linearly over the first steps, the epoch decay on top."""

import csv

import pytest

from socialpose_core.engine.config import resolve_config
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
