"""Host synchronisations in a training forward (issue 16): counted, not timed.

A GPU can run a step's kernels ahead of the host only where the host never waits for a value
(``.item()``, ``.tolist()``, ``bool``/``int``/``float`` of a tensor). These tests count those
calls during AutoBots' training forward and loss and during ``neighbours.select``; each allowed
call is named here and documented where it is made.
"""

from __future__ import annotations

import contextlib
from collections import Counter

import pytest
import torch

from socialpose_core.backbone import NeighbourRule
from socialpose_core.engine.trainer import make_batch, make_model
from socialpose_core import neighbours
from socialpose_core.neighbours import select
from socialpose_core.testing import random_scenes, smoke_config

WAITS = ("item", "tolist", "__bool__", "__int__", "__float__")


@contextlib.contextmanager
def counted_waits():
    """Counts every call of the tensor methods that hand a value to the host."""
    calls = Counter()
    originals = {name: getattr(torch.Tensor, name) for name in WAITS}

    def counting(name, original):
        def wrapper(self, *args, **kwargs):
            calls[name] += 1
            return original(self, *args, **kwargs)
        return wrapper

    for name, original in originals.items():
        setattr(torch.Tensor, name, counting(name, original))
    try:
        yield calls
    finally:
        for name, original in originals.items():
            setattr(torch.Tensor, name, original)


def test_the_counter_sees_every_kind_of_wait():
    x = torch.ones(2)
    with counted_waits() as calls:
        x.sum().item(), x.tolist(), bool(x[0]), int(x[0]), float(x[0])
        if x.all():
            pass
    assert calls == Counter(item=1, tolist=1, __bool__=2, __int__=1, __float__=1)


@pytest.mark.parametrize("packed", [True, False], ids=["packed (CPU)", "masked (accelerator)"])
def test_an_autobots_training_forward_and_loss_wait_for_nothing(packed, monkeypatch):
    monkeypatch.setattr(neighbours, "PACK_DEVICES", frozenset({"cpu"}) if packed else frozenset())
    config = smoke_config("autobots", "3d", backbone_config={"nearest": 3, "dropout": 0.1})
    model = make_model(config).train()
    batch = make_batch(config, random_scenes(6, seed=3, max_agents=6))
    assert batch.N > 3 and (~batch.agent_valid).any()  # neighbours dropped, padded slots
    with counted_waits() as calls:
        loss = model.backbone.loss(model(batch), batch)
    assert calls == Counter(), dict(calls)
    assert torch.isfinite(loss)


def test_the_nearest_rule_selects_without_waiting_and_within_m_waits_once():
    batch = make_batch(smoke_config("autobots", "none"), random_scenes(6, seed=3, max_agents=6))
    with counted_waits() as calls:
        selection = select(batch, NeighbourRule(nearest=3), training=True)
    assert calls == Counter() and selection.batch.N == 3
    with counted_waits() as calls:
        select(batch, NeighbourRule(within_m=2.0), training=True)
    assert calls == Counter(tolist=1)  # the compact width: the widest kept count, known only to the data
