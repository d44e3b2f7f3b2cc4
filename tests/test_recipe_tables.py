"""docs/backbones_lstm_gan.md's recipe tables are the backbones' defaults: every Config field and
the schedule appear there with our value, so the docs and the code cannot drift."""

import ast
import re
from pathlib import Path

import attrs
import pytest

from socialpose_core.plugins import get_manager

DOC = Path(__file__).resolve().parents[1] / "docs" / "backbones_lstm_gan.md"
# section heading -> (backbone, config overrides that select the recipe)
SECTIONS = {
    "vanilla_lstm": ("vanilla_lstm", {}),
    "social_lstm": ("social_lstm", {}),
    "directional_lstm": ("directional_lstm", {}),
    "dir_social_lstm": ("dir_social_lstm", {}),
    "social_gan": ("social_gan", {}),
    'social_gan, recipe "sgan_released"': ("social_gan", {"recipe": "sgan_released"}),
    "directional_gan": ("directional_gan", {}),
}
ROW = re.compile(r"^\|\s*`([\w.]+)`\s*\|\s*`([^`]*)`\s*\|")


def recipe_tables() -> dict:
    """{section: {name: value}} for the rows whose first two cells are code (``field``, ``value``)."""
    text = DOC.read_text().split("## Recipes", 1)[1].split("\n## ", 1)[0]
    tables = {}
    for block in text.split("\n### ")[1:]:
        heading, _, body = block.partition("\n")
        rows = {}
        for line in body.splitlines():
            match = ROW.match(line)
            if match:
                name, value = match.groups()
                assert name not in rows, f"{heading}: {name} listed twice"
                rows[name] = ast.literal_eval(value)
        tables[heading.strip()] = rows
    return tables


TABLES = recipe_tables()


def test_every_backbone_of_the_family_has_its_table():
    assert set(TABLES) == set(SECTIONS)


@pytest.mark.parametrize("section", sorted(SECTIONS))
def test_the_table_is_the_backbones_defaults(section):
    name, overrides = SECTIONS[section]
    cls = get_manager().backbone(name)
    config = cls(**overrides).config
    rows = TABLES[section]
    fields = {f.name for f in attrs.fields(type(config))}
    listed = {k for k in rows if not k.startswith("train.")}
    assert listed == fields, f"{section}: fields missing from the table {sorted(fields - listed)}, unknown {sorted(listed - fields)}"
    for key in fields:
        assert getattr(config, key) == rows[key], f"{section}: {key} is {getattr(config, key)!r} in the code, {rows[key]!r} in the docs"
    schedule = {k.split(".", 1)[1]: v for k, v in rows.items() if k.startswith("train.")}
    if overrides:  # a recipe's table lists no schedule: it is the backbone class's
        assert not schedule
        return
    defaults = attrs.asdict(cls.train_defaults)
    assert schedule == defaults, f"{section}: the schedule in the docs differs from train_defaults"
