"""Budgets name compute, not quality: caps on optimiser steps and training scenes.

Because a budget caps steps and scenes, its time does not depend on the dataset's size. Budgets cap
training, not the test: every budget but ``smoke`` (what the tests run) scores the whole test split.
Only ``smoke`` also shrinks the model (the backbone's ``smoke_config`` and a small pose encoder).

``converge`` trains until validation stops improving (``engine/stopping.py``): no better
validation ADE for ``patience`` validations, or the step cap, or the wall-clock cap, whichever
comes first. Epochs do not end it (``epochs`` is set beyond any cap).
"""

from __future__ import annotations

from typing import Optional

import attrs


@attrs.frozen
class Budget:
    name: str
    max_steps: Optional[int]  # optimiser steps over the whole run; None: the backbone's epochs
    max_train: Optional[int]  # scenes per split; None: all
    max_val: Optional[int]
    max_test: Optional[int]
    shrink: bool = False
    description: str = ""
    epochs: Optional[int] = None  # None: the backbone's schedule
    patience: Optional[int] = None  # validations without a better val ADE before stopping; None: never
    max_seconds: Optional[float] = None  # wall-clock cap on training; None: none


# The converge budget's caps. 100k steps at batch 32 are over 3M scenes, a few hundred epochs of
# any dataset here; 3 h is what issue 17 gives AutoBots on Bandai on the 2-core AMD CPU.
CONVERGE_PATIENCE = 10
CONVERGE_MAX_STEPS = 100_000
CONVERGE_MAX_SECONDS = 3 * 3600.0
CONVERGE_MAX_VAL = 1000  # a fixed seeded subset of larger validation splits keeps validation cheap
CONVERGE_EPOCHS = 1_000_000  # epochs never end a converge run

BUDGETS = {
    "smoke": Budget("smoke", 6, 48, 16, 16, shrink=True, description="seconds; what the tests run"),
    "tiny": Budget("tiny", 250, 1500, 200, None, description="about a minute per model"),
    "small": Budget("small", 1200, 4000, 400, None, description="a few minutes for `socialpose run`"),
    "paper": Budget("paper", None, None, None, None, description="the paper's schedule on all scenes"),
    "converge": Budget("converge", CONVERGE_MAX_STEPS, None, CONVERGE_MAX_VAL, None, epochs=CONVERGE_EPOCHS,
                       patience=CONVERGE_PATIENCE, max_seconds=CONVERGE_MAX_SECONDS,
                       description="until val ADE stops improving (patience 10), at most 100k steps or 3 h"),
}

DEFAULT_BUDGET = "small"

# The pose encoder under the smoke budget (the full one is PoseEncoderConfig's defaults).
SMOKE_POSE_ENCODER = {"d_pose": 16, "layers": 1, "heads": 2}


def get_budget(name: str) -> Budget:
    if name not in BUDGETS:
        raise ValueError(f"--budget {name!r}: expected one of {', '.join(BUDGETS)}")
    return BUDGETS[name]


def budget_help() -> str:
    """One line naming every budget, for command-line help."""
    return "; ".join(f"{b.name}: {b.description}" for b in BUDGETS.values())
