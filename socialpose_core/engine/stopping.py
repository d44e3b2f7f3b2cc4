"""When training stops: patience on validation ADE, a cap in optimiser steps, a cap in wall-clock time.

The training state (saved in every checkpoint) carries what these need, so a run killed at any
point and resumed stops where an uninterrupted one would: ``stale`` (validations since the best
one), ``best_val``/``best_step``, ``seconds`` (wall-clock time spent training, counted on from the
checkpoint a resume starts from) and ``stopped_by`` once the run has ended.
"""

from __future__ import annotations

import math
import time
from typing import Callable, Optional

STOPPED_BY = ("patience", "steps", "time", "epochs")

# A validation (forward passes only) costs about a third of a training step per scene; every
# ``interval`` steps of ``batch_size`` scenes it then costs VAL_SHARE of the training time or less.
VAL_SHARE = 0.05
FORWARD_SHARE = 1 / 3
MIN_INTERVAL = 20
# Patience counts validations that do not beat the best by this relative margin: once the
# learning rate has decayed, val ADE drifts by 1e-4 and would reset the count for ever.
MIN_IMPROVEMENT = 1e-3


def validation_interval(config, val_scenes: int) -> Optional[int]:
    """Optimiser steps between validations: ``config.val_every``, or under a patience one sized so
    that validating ``val_scenes`` costs at most VAL_SHARE of training; None: at each epoch's end."""
    if config.val_every is not None:
        return config.val_every
    if config.patience is None:
        return None
    return max(MIN_INTERVAL, math.ceil(val_scenes * FORWARD_SHARE / (VAL_SHARE * config.batch_size)))


def new_position() -> dict:
    return {"epoch": 0, "batch": 0, "step": 0, "best_val": None, "best_step": None, "validated_at": -1,
            "history": [], "stale": 0, "seconds": 0.0, "stopped_by": None}


def check_position(state: dict, fail) -> dict:
    """The stopping fields of a saved training state, checked; a state saved before they existed
    gets their starting values (``fail(text)`` builds the error to raise)."""
    for key, value in new_position().items():
        state.setdefault(key, value)
    if not (isinstance(state["stale"], int) and not isinstance(state["stale"], bool) and 0 <= state["stale"] < 2**63):
        raise fail(f"metadata field 'train_state.stale': expected an integer >= 0, got {state['stale']!r}")
    seconds = state["seconds"]
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not (0 <= seconds < math.inf):
        raise fail(f"metadata field 'train_state.seconds': expected a finite number >= 0, got {seconds!r}")
    best_step = state["best_step"]
    if not (best_step is None or (isinstance(best_step, int) and not isinstance(best_step, bool) and best_step >= 0)):
        raise fail(f"metadata field 'train_state.best_step': expected an integer >= 0 or null, got {best_step!r}")
    if state["stopped_by"] not in (None,) + STOPPED_BY:
        raise fail(f"metadata field 'train_state.stopped_by': expected one of {', '.join(STOPPED_BY)} or null, "
                   f"got {state['stopped_by']!r}")
    return state


def record_validation(state: dict, value: float, patience: Optional[int]) -> bool:
    """Count a validation of ``value``; True when it is the best so far (the caller keeps its weights).
    Only a value MIN_IMPROVEMENT below the best resets the patience."""
    best = state["best_val"]
    improved = best is None or value < best
    if improved:
        state["best_val"], state["best_step"] = value, state["step"]
    state["stale"] = 0 if best is None or value < best * (1 - MIN_IMPROVEMENT) else state["stale"] + 1
    if patience is not None and state["stale"] >= patience and state["stopped_by"] is None:
        state["stopped_by"] = "patience"
    return improved


def cap_reached(config, epochs_total: int) -> str:
    """What ended a run that ran out of steps: the step cap or the backbone's epochs."""
    if config.max_steps is not None and config.max_steps <= epochs_total:
        return "steps"
    return "epochs"


class Stopwatch:
    """Wall-clock seconds spent training, continuing from ``spent`` (a resumed run's checkpoint)."""

    def __init__(self, spent: float = 0.0, clock: Optional[Callable[[], float]] = None):
        self.clock = clock or time.monotonic
        self.spent = float(spent)
        self.start = self.clock()

    def elapsed(self) -> float:
        return self.spent + (self.clock() - self.start)
