"""engine/optim.py's Adam is torch's, bit for bit, without importing torch._dynamo."""

from __future__ import annotations

import copy
import sys

import torch

from socialpose_core.engine.optim import Adam


def _train(optimiser_class, steps, state=None, **options):
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(5, 8), torch.nn.Tanh(), torch.nn.Linear(8, 3))
    optimiser = optimiser_class(model.parameters(), lr=1e-2, **options)
    if state is not None:
        model.load_state_dict(state[0])
        optimiser.load_state_dict(copy.deepcopy(state[1]))  # loading keeps the tensors it is given
    scheduler = torch.optim.lr_scheduler.StepLR(optimiser, 3, 0.5)
    data = torch.Generator().manual_seed(1)
    for _ in range(steps):
        optimiser.zero_grad()
        model(torch.randn(7, 5, generator=data)).pow(2).sum().backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimiser.step()
        scheduler.step()
    return model, optimiser


def test_the_same_weights_and_state_as_torchs_adam():
    for options in ({}, {"eps": 1e-4, "weight_decay": 0.1}, {"betas": (0.9, 0.98), "eps": 1e-9}):
        ours, our_optimiser = _train(Adam, 8, **options)
        theirs, their_optimiser = _train(torch.optim.Adam, 8, **options)
        for x, y in zip(ours.parameters(), theirs.parameters()):
            assert torch.equal(x, y), options
        ours_state, theirs_state = our_optimiser.state_dict(), their_optimiser.state_dict()
        settings = lambda groups: [{k: v for k, v in g.items() if k != "foreach"} for g in groups]  # noqa: E731
        assert settings(ours_state["param_groups"]) == settings(theirs_state["param_groups"])
        for key, value in theirs_state["state"].items():
            for name, tensor in value.items():
                assert torch.equal(ours_state["state"][key][name], tensor), (key, name)


def test_checkpoints_cross_between_the_two_and_resume_identically():
    model, optimiser = _train(torch.optim.Adam, 4, weight_decay=0.1)
    state = (model.state_dict(), optimiser.state_dict())
    ours, _ = _train(Adam, 4, state=state, weight_decay=0.1)
    theirs, _ = _train(torch.optim.Adam, 4, state=state, weight_decay=0.1)
    for x, y in zip(ours.parameters(), theirs.parameters()):
        assert torch.equal(x, y)


def test_training_with_it_does_not_import_torch_dynamo(monkeypatch):
    monkeypatch.setitem(sys.modules, "torch._dynamo", None)  # `import torch._dynamo` now raises ImportError
    model = torch.nn.Linear(3, 2)
    optimiser = Adam(model.parameters(), lr=1e-3)
    scheduler = torch.optim.lr_scheduler.StepLR(optimiser, 2)
    optimiser.zero_grad()
    model(torch.ones(4, 3)).sum().backward()
    optimiser.step()
    scheduler.step()
    optimiser.load_state_dict(optimiser.state_dict())


def test_it_steps_every_parameter_at_once_to_the_same_values():
    ours, our_optimiser = _train(Adam, 8, weight_decay=0.1)
    loop, _ = _train(torch.optim.Adam, 8, weight_decay=0.1, foreach=False)
    assert [g["foreach"] for g in our_optimiser.param_groups] == [True]
    assert all(torch.equal(x, y) for x, y in zip(ours.parameters(), loop.parameters()))
    assert Adam(torch.nn.Linear(2, 2).parameters(), fused=True).param_groups[0]["foreach"] is False
