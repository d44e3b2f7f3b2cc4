"""The attention backbones' defaults equal the recipe tables of docs/backbones_attention.md.

Each backbone's section has a table under ``### Recipe: `name` ``: rows named `` `field` `` (its
Config), `` `train.field` `` (its TrainDefaults) and `` `optim.field` `` (the optimiser it builds),
with the value here, the reference's and the source. Every Config and TrainDefaults field has a
row, each row's value is the code's default, and a row whose reference value differs says why.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import attrs
import pytest
import torch

from socialpose_core.engine.optim import Adam
from socialpose_core.plugins import get_manager

DOC = Path(__file__).resolve().parents[1] / "docs" / "backbones_attention.md"
BACKBONES = ["autobots", "trajectory_transformer", "eqmotion", "social_transmotion"]
NAMED = re.compile(r"^`([a-z_.]+)`$")


def recipe(name: str) -> tuple[str, list[dict]]:
    """The section's reference line and its table rows (named ones only), as cells."""
    lines = DOC.read_text().splitlines()
    start = lines.index(f"### Recipe: `{name}`")
    reference, rows, in_table = "", [], False
    for line in lines[start + 1:]:
        if line.startswith("#"):
            break
        if line.startswith("Reference:"):
            reference = line
        if line.startswith("|"):
            in_table = True
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if len(cells) != 4:
                raise AssertionError(f"{DOC.name}: a {name} recipe row has {len(cells)} cells, not 4: {line}")
            match = NAMED.match(cells[0])
            if match:
                rows.append({"name": match.group(1), "ours": cells[1], "reference": cells[2], "source": cells[3]})
        elif in_table:
            break
    return reference, rows


def optimiser_defaults(backbone) -> dict:
    train = backbone.train_defaults
    optimisers = backbone.configure_optimizers(torch.nn.Linear(1, 1), train.lr, train.weight_decay)
    if optimisers is None:  # the engine's default
        return Adam(torch.nn.Linear(1, 1).parameters(), lr=train.lr).defaults
    (optimiser,) = optimisers
    return optimiser.defaults


def code_value(backbone, name: str):
    kind, _, field = name.rpartition(".")
    if kind == "train":
        return getattr(backbone.train_defaults, field)
    if kind == "optim":
        value = optimiser_defaults(backbone)[field]
        return tuple(value) if isinstance(value, (list, tuple)) else value
    if kind:
        raise AssertionError(f"recipe row `{name}`: unknown prefix {kind!r}")
    return getattr(backbone.config, field)


@pytest.mark.parametrize("name", BACKBONES)
def test_the_defaults_equal_the_recipe_table(name):
    backbone = get_manager().backbone(name)()
    reference, rows = recipe(name)
    assert re.search(r"at `[0-9a-f]{40}`", reference), f"{name}: the recipe names no reference commit"
    named = {row["name"] for row in rows}
    config_fields = {f.name for f in attrs.fields(type(backbone.config))}
    train_fields = {f"train.{f.name}" for f in attrs.fields(type(backbone.train_defaults))}
    assert not config_fields - named, f"{name}: Config fields without a recipe row: {sorted(config_fields - named)}"
    assert not train_fields - named, f"{name}: TrainDefaults fields without a recipe row: {sorted(train_fields - named)}"
    for row in rows:
        ours = ast.literal_eval(row["ours"])
        assert code_value(backbone, row["name"]) == ours, f"{name}: `{row['name']}` is not the recipe's {row['ours']}"
        if row["reference"] != "—":
            theirs = ast.literal_eval(row["reference"])
            if theirs != ours:
                assert "differs" in row["source"], f"{name}: `{row['name']}` differs from the reference without saying why"
        assert row["source"], f"{name}: `{row['name']}` has no source"


def test_a_drifted_default_fails_the_check():
    """The check can fail: a Config whose default moved from its row is caught."""
    backbone = get_manager().backbone("autobots")(entropy_weight=1.0)
    _, rows = recipe("autobots")
    row = next(r for r in rows if r["name"] == "entropy_weight")
    assert code_value(backbone, row["name"]) != ast.literal_eval(row["ours"])
