"""The converge budget: patience on validation ADE, step and wall-clock caps, resume, stopped_by."""

import pytest
import torch

from socialpose_core.engine.budgets import BUDGETS
from socialpose_core.engine.checkpoint import Checkpoint, rolling_paths
from socialpose_core.engine.config import resolve_config
from socialpose_core.engine.stopping import validation_interval
from socialpose_core.engine.trainer import train
from socialpose_core.plugins import get_manager
from socialpose_core.testing import random_scenes


@pytest.fixture(scope="module")
def scenes():
    data = random_scenes(40, seed=5)
    return {"train": data[:24], "val": data[24:32], "test": data[32:]}


def config(**kw):
    values = dict(max_steps=60, checkpoint_every=3, batch_size=8, epochs=1000, patience=2, val_every=2, lr=0.02)
    values.update(kw)
    return resolve_config(get_manager().backbone("vanilla_lstm"), pose="none", budget="smoke", data="contract", **values)


class StepClock:
    """A clock that moves one second per optimiser step (advanced by the progress callback)."""

    def __init__(self, start=0.0):
        self.now = start

    def __call__(self):
        return self.now

    def tick(self, step, total, logs):
        self.now += 1.0


def test_patience_stops_after_that_many_validations_without_a_better_val_ade(tmp_path, scenes):
    frozen = train(config(lr=0.0), scenes, tmp_path / "frozen")  # weights never change: no validation improves
    assert (frozen.stopped_by, frozen.steps, frozen.best_step) == ("patience", 6, 2)
    assert [h["step"] for h in frozen.history] == [2, 4, 6]
    result = train(config(), scenes, tmp_path / "learning")
    values = [h["val_ade"] for h in result.history]
    assert result.stopped_by == "patience" and result.steps < 60
    assert result.best_val == min(values) and result.best_step == result.history[values.index(min(values))]["step"]
    assert result.steps == result.best_step + 2 * 2  # patience 2, a validation every 2 steps
    best = Checkpoint(result.best_path)
    assert best.train_state["step"] == result.best_step  # the weights tested are the best validation's


def test_the_step_cap_and_the_epochs_end_a_run_and_say_so(tmp_path, scenes):
    capped = train(config(patience=100, max_steps=5), scenes, tmp_path / "steps")
    assert (capped.stopped_by, capped.steps) == ("steps", 5)
    epochs = train(config(patience=None, val_every=None, epochs=2), scenes, tmp_path / "epochs")
    assert (epochs.stopped_by, epochs.steps) == ("epochs", 6)  # 24 scenes in batches of 8, two epochs
    assert Checkpoint(rolling_paths(tmp_path / "epochs" / "checkpoints")[0]).train_state["stopped_by"] == "epochs"


def test_the_wall_clock_cap_stops_training_on_the_injected_clock(tmp_path, scenes):
    clock = StepClock()
    result = train(config(patience=100, max_seconds=5), scenes, tmp_path, progress=clock.tick, clock=clock)
    assert (result.stopped_by, result.steps) == ("time", 6)  # 5 s spent after step 5: the check at step 6 stops
    assert result.seconds == pytest.approx(6.0)


def _kill_at(step, clock=None):
    def progress(at, total, logs):
        if clock is not None:
            clock.tick(at, total, logs)
        if at == step:
            raise KeyboardInterrupt
    return progress


@pytest.mark.parametrize("kill_at", [5, 8])
def test_a_run_killed_mid_patience_resumes_to_the_same_stop_and_best(tmp_path, scenes, kill_at):
    full = train(config(), scenes, tmp_path / "full")
    assert full.stopped_by == "patience" and full.steps > kill_at
    with pytest.raises(KeyboardInterrupt):
        train(config(), scenes, tmp_path / "cut", progress=_kill_at(kill_at))
    resumed = train(config(), scenes, tmp_path / "cut", resume=True)
    assert (resumed.steps, resumed.best_step, resumed.best_val, resumed.stopped_by) == \
        (full.steps, full.best_step, full.best_val, full.stopped_by)
    assert resumed.history == full.history
    for (k, a), (_, b) in zip(full.model.state_dict().items(), resumed.model.state_dict().items()):
        assert torch.equal(a, b), k
    again = train(config(), scenes, tmp_path / "cut", resume=True)  # a finished run resumed stays finished
    assert (again.steps, again.stopped_by) == (full.steps, full.stopped_by)


def test_a_resumed_run_counts_wall_time_on_from_its_checkpoint(tmp_path, scenes):
    capped = config(patience=100, max_seconds=9)
    clock = StepClock()
    full = train(capped, scenes, tmp_path / "full", progress=clock.tick, clock=clock)
    clock = StepClock()
    with pytest.raises(KeyboardInterrupt):
        train(capped, scenes, tmp_path / "cut", progress=_kill_at(7, clock), clock=clock)
    later = StepClock(start=1e6)  # another process, another clock origin
    resumed = train(capped, scenes, tmp_path / "cut", resume=True, progress=later.tick, clock=later)
    assert (resumed.stopped_by, resumed.steps) == (full.stopped_by, full.steps) == ("time", 10)


def test_the_converge_budget_and_every_other_budget_scores_the_whole_test_split():
    cls = get_manager().backbone("vanilla_lstm")
    c = resolve_config(cls, budget="converge")
    assert (c.patience, c.max_steps, c.max_seconds, c.max_val, c.max_train, c.max_test) == (10, 100_000, 10800.0, 1000, None, None)
    assert c.epochs >= 1_000_000 and validation_interval(c, 1000) * c.batch_size >= 20 * 1000 / 3
    assert [b.name for b in BUDGETS.values() if b.max_test is not None] == ["smoke"]
    assert resolve_config(cls, budget="small").patience is None  # the other budgets keep their meaning


def test_a_run_says_in_training_json_and_its_report_what_ended_each_model(tmp_path):
    import json

    from socialpose_core.engine.run import compare

    result = compare("vanilla_lstm", pose="none", budget="smoke", data_options={"train": "24", "val": "8", "test": "8"},
                     root=tmp_path, name="r", say=lambda _: None, patience=1, val_every=1, lr=0.0, max_steps=50)
    training = json.loads((result.folder / "training.json").read_text())["baseline"]
    assert (training["stopped_by"], training["steps"], training["best_step"]) == ("patience", 2, 1)
    assert 0 < training["test_seconds"] < training["seconds"]
    assert "stopped by patience" in (result.folder / "report.md").read_text()


def test_a_checkpoint_saved_before_the_stopping_fields_existed_resumes(tmp_path, scenes):
    from socialpose_core.engine.checkpoint import save_checkpoint
    from socialpose_core.engine.trainer import make_optimizers

    old_budget = config(patience=None, val_every=None, epochs=3, max_steps=9)
    full = train(old_budget, scenes, tmp_path / "full")
    with pytest.raises(KeyboardInterrupt):
        train(old_budget, scenes, tmp_path / "cut", progress=_kill_at(4))
    path = rolling_paths(tmp_path / "cut" / "checkpoints")[0]
    ck = Checkpoint(path)
    _, model = ck.build_model()
    optimizers, schedulers = make_optimizers(model, old_budget)
    ck.restore(model, optimizers, schedulers)
    new = ("patience", "val_every", "max_seconds", "log")
    old_position = ("epoch", "batch", "step", "best_val", "validated_at", "history")
    save_checkpoint(path, model, {k: v for k, v in ck.config.items() if k not in new},
                    {k: ck.train_state[k] for k in old_position}, optimizers, schedulers)
    resumed = train(old_budget, scenes, tmp_path / "cut", resume=True)
    assert (resumed.steps, resumed.best_val, resumed.stopped_by) == (full.steps, full.best_val, "steps")


def test_only_an_improvement_beyond_the_margin_resets_the_patience():
    from socialpose_core.engine.stopping import MIN_IMPROVEMENT, new_position, record_validation

    state = new_position()
    assert record_validation(state, 1.0, patience=2) and state["stale"] == 0
    # a drift below the margin is kept as the best weights but does not reset the count
    assert record_validation(state, 1.0 - MIN_IMPROVEMENT / 2, patience=2)
    assert state["stale"] == 1 and state["best_val"] == 1.0 - MIN_IMPROVEMENT / 2
    assert not record_validation(state, 1.2, patience=2)
    assert state["stale"] == 2 and state["stopped_by"] == "patience"
    fresh = new_position()
    record_validation(fresh, 1.0, patience=2)
    record_validation(fresh, 0.99, patience=2)  # 1 % better: a real improvement
    assert fresh["stale"] == 0
