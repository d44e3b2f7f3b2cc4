"""What the attention backbones share: they learn, and padded or unpredicted agents cost nothing.

On the CPU (``neighbours.PACK_DEVICES``) the parts run on the real agents only (``AgentRows``);
elsewhere they run on every slot under masks. Both must give the same numbers on the same batch.
"""

from __future__ import annotations

import attrs
import pytest
import torch

from socialpose_core import neighbours
from socialpose_core.engine.trainer import make_batch
from socialpose_core.testing import build, random_scenes, training_step

PACKED = ["autobots", "trajectory_transformer", "social_transmotion"]


def crowd_batch(config):
    """Scenes of 1 to 6 agents (padded slots), one real agent unseen at the last observed step (not predicted)."""
    batch = make_batch(config, random_scenes(6, seed=11, max_agents=6))
    scene = int(torch.nonzero(batch.agent_valid.sum(1) >= 3)[0, 0])
    obs_valid = batch.obs_valid.clone()
    obs_valid[scene, 2, -1] = False
    batch = attrs.evolve(batch, obs_valid=obs_valid)
    predicted = batch.agent_valid & batch.obs_valid[:, :, -1]
    assert (~batch.agent_valid).any() and (batch.agent_valid & ~predicted).any()
    return batch


@pytest.mark.parametrize("name, seed, lr", [("autobots", 5, 1e-3), ("eqmotion", 7, 3e-3),
                                            ("trajectory_transformer", 6, 3e-3)])
def test_training_lowers_the_loss(name, seed, lr):
    model, config = build(name, "none")
    batch = make_batch(config, random_scenes(6, seed=seed))
    model.eval()
    with torch.no_grad():
        before = model.backbone.loss(model(batch), batch).item()
    for step in range(8):
        training_step(model, config, batch, step, lr=lr)
    model.eval()
    with torch.no_grad():
        after = model.backbone.loss(model(batch), batch).item()
    assert after < before


def _outputs_and_grads(model, batch):
    model.eval()
    with torch.no_grad():
        pred = model(batch)
    model.train()
    model.zero_grad()
    torch.manual_seed(0)
    model.backbone.loss(model(batch), batch).backward()
    grads = {k: p.grad.clone() for k, p in model.named_parameters() if p.grad is not None}
    return pred, grads


@pytest.mark.parametrize("name", PACKED)
@pytest.mark.parametrize("pose", ["none", "3d"])
def test_packing_the_real_agents_changes_no_number(name, pose, monkeypatch):
    model, config = build(name, pose)  # smoke sizes: no dropout, so train mode is deterministic
    batch = crowd_batch(config)
    packed, packed_grads = _outputs_and_grads(model, batch)
    monkeypatch.setattr(neighbours, "PACK_DEVICES", frozenset())
    masked, masked_grads = _outputs_and_grads(model, batch)
    ok = masked.pred_valid
    assert torch.equal(packed.pred_valid, ok) and ok.any()
    torch.testing.assert_close(packed.traj[ok], masked.traj[ok], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(packed.mode_logits[ok], masked.mode_logits[ok], atol=1e-5, rtol=1e-5)
    assert packed_grads.keys() == masked_grads.keys()
    for key, grad in masked_grads.items():
        torch.testing.assert_close(packed_grads[key], grad, atol=1e-5, rtol=1e-4, msg=key)


def _rows_seen(module):
    seen = []
    module.register_forward_pre_hook(lambda m, args: seen.append(args[0].shape[0]))
    return seen


def test_autobots_computes_only_real_agents_and_decodes_only_predicted_ones():
    model, config = build("autobots", "none")
    model.train()
    batch = crowd_batch(config)
    encoded = _rows_seen(model.sequence_encoder.embed)
    social = _rows_seen(model.interaction.social[0].layer.ff)
    decoded = _rows_seen(model.decoder.output)
    model.backbone.loss(model(batch), batch).backward()
    real, predicted = int(batch.agent_valid.sum()), int((batch.agent_valid & batch.obs_valid[:, :, -1]).sum())
    assert batch.A > real > predicted
    assert encoded == [real] and social == [real] and decoded == [predicted]


def test_the_trajectory_transformer_encodes_real_agents_and_decodes_predicted_ones():
    model, config = build("trajectory_transformer", "none")
    model.train()
    batch = crowd_batch(config)
    encoded, decoded = _rows_seen(model.sequence_encoder.embed), _rows_seen(model.decoder.out)
    model.backbone.loss(model(batch), batch).backward()
    assert encoded == [int(batch.agent_valid.sum())]
    assert decoded == [int((batch.agent_valid & batch.obs_valid[:, :, -1]).sum())]
