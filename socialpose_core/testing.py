"""The backbone contract suite (ARCHITECTURE §6), for our backbones and third-party ones.

In a plugin's tests, one line runs it against a registered backbone::

    from socialpose_core.testing import backbone_contract
    TestMyBackbone = backbone_contract("my_backbone")

Each check runs with pose none, 2d and 3d on small random scenes made here. A check that does not
apply to a backbone's declared capabilities is skipped with the reason, never silently passed.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
import pytest
import torch

from socialpose_core.engine.optim import Adam
from socialpose_core.scene import CYCLIST, PEDESTRIAN, Protocol, Scene, SceneMeta

TEST_PROTOCOL = Protocol(obs_len=9, pred_len=12, fps=2.5)


def random_scenes(count: int, seed: int = 0, protocol: Protocol = TEST_PROTOCOL, max_agents: int = 4,
                  skeleton3d: str = "h36m_17", skeleton2d: str = "coco_17") -> list[Scene]:
    """Small random scenes with both pose kinds, varying agent counts, gaps and occluded joints."""
    from socialpose_core.skeletons import get_skeleton

    rng = np.random.default_rng(seed)
    j3, j2 = get_skeleton(skeleton3d).num_joints, get_skeleton(skeleton2d).num_joints
    t = protocol.seq_len
    scenes = []
    for i in range(count):
        n = int(rng.integers(1, max_agents + 1))
        start = rng.normal(0, 3, (n, 1, 2))
        vel = rng.normal(0, 0.5, (n, 1, 2)) + rng.normal(0, 0.05, (n, t, 2)).cumsum(1)
        traj = start + (vel * protocol.dt).cumsum(1)
        valid = np.ones((n, t), bool)
        if n > 1:  # a neighbour that appears mid-window and one that leaves early
            valid[1, : int(rng.integers(0, protocol.obs_len))] = False
            if n > 2:
                valid[2, protocol.obs_len + int(rng.integers(0, protocol.pred_len)):] = False
        scenes.append(Scene(
            traj=traj, valid=valid,
            meta=SceneMeta(dataset="contract", scene_id=f"s{seed}-{i}", protocol=protocol,
                           skeleton3d=skeleton3d, skeleton2d=skeleton2d, pose2d_scale=100.0,
                           traj_type=int(rng.integers(1, 5))),
            agent_class=np.where(rng.random(n) < 0.2, CYCLIST, PEDESTRIAN),
            pose3d=rng.normal(0, 0.3, (n, t, j3, 3)),
            joint_valid3d=rng.random((n, t, j3)) > 0.1,
            pose2d=rng.normal(0, 60, (n, t, j2, 2)),
            joint_valid2d=rng.random((n, t, j2)) > 0.1,
        ))
    return scenes


def padded_scenes_batch(arrays: dict, protocol: Protocol, dataset: str):
    """The rotated batch of scenes stored padded: ``traj`` [S, N, T, 2], ``valid`` [S, N, T] and
    ``agent_class`` [S, N] tensors, each scene's agents first and its padding never valid (the parity
    pins store their scenes so)."""
    from socialpose_core.batch import collate

    scenes = []
    for i in range(arrays["traj"].shape[0]):
        k = int(arrays["valid"][i].any(-1).sum())
        scenes.append(Scene(traj=arrays["traj"][i, :k].numpy(), valid=arrays["valid"][i, :k].numpy(),
                            meta=SceneMeta(dataset=dataset, scene_id=f"pin/{i}", protocol=protocol),
                            agent_class=arrays["agent_class"][i, :k].numpy()))
    return collate(scenes, rotate=True)


def smoke_config(backbone: str, pose: str, **overrides):
    from socialpose_core.engine.config import resolve_config
    from socialpose_core.plugins import get_manager

    cls = get_manager().backbone(backbone)
    skeleton = {"none": None, "3d": "h36m_17", "2d": "coco_17"}[pose]
    return resolve_config(cls, pose=pose, budget="smoke", data="contract", skeleton=skeleton,
                          obs_len=TEST_PROTOCOL.obs_len, pred_len=TEST_PROTOCOL.pred_len, **overrides)


def build(backbone: str, pose: str, seed: int = 0):
    from socialpose_core.engine.trainer import make_model

    config = smoke_config(backbone, pose, seed=seed)
    return make_model(config), config


def training_step(model, config, batch, step: int = 0, lr: float = 1e-2):
    """One optimiser step the way the engine takes it (the backbone's training_step where it has one)."""
    backbone = model.backbone
    params = [p for p in model.parameters() if p.requires_grad]
    optimizers = backbone.configure_optimizers(model, lr, 0.0) or [Adam(params, lr=lr)]
    model.train()
    logs = backbone.training_step(model, batch, optimizers, step)
    if logs is None:
        loss = backbone.loss(model(batch), batch)
        assert loss.ndim == 0 and torch.isfinite(loss), f"loss must be a finite scalar, got {loss}"
        for o in optimizers:
            o.zero_grad()
        loss.backward()
        for o in optimizers:
            o.step()
        logs = {"loss": loss.item()}
    return logs


def _skip_unless(cls, condition: bool, reason: str):
    if not condition:
        pytest.skip(f"{cls.name}: {reason}")


def backbone_contract(name: str, scenes: Optional[list] = None):
    """A pytest test class checking the contract for backbone ``name`` with pose none, 2d, 3d."""

    def get_cls():
        from socialpose_core.plugins import get_manager

        return get_manager().backbone(name)

    class BackboneContract:
        @pytest.fixture(params=["none", "2d", "3d"])
        def pose(self, request):
            return request.param

        @pytest.fixture
        def data(self):
            return scenes if scenes is not None else random_scenes(6, seed=1)

        def _batch(self, config, data):
            from socialpose_core.engine.trainer import make_batch

            return make_batch(config, data)

        def test_prediction_shapes_and_masks(self, pose, data):
            model, config = build(name, pose)
            batch = self._batch(config, data)
            model.eval()
            with torch.no_grad():
                pred = model(batch)
            b, n, t = batch.B, batch.N, batch.pred_len
            assert pred.traj.ndim == 5 and pred.traj.shape[:2] == (b, n) and pred.traj.shape[3:] == (t, 2)
            k = pred.traj.shape[2]
            assert pred.mode_logits.shape == (b, n, k)
            assert pred.pred_valid.shape == (b, n) and pred.pred_valid.dtype == torch.bool
            assert not (pred.pred_valid & ~batch.agent_valid).any(), "padding agents must be marked invalid"
            assert pred.pred_valid[:, 0].all(), "the primary agent must always be predicted"
            if get_cls().has("primary_only"):
                assert not pred.pred_valid[:, 1:].any(), "a primary-only model must mark neighbours invalid"
            assert torch.isfinite(pred.traj[pred.pred_valid]).all()
            assert torch.isfinite(pred.mode_logits[pred.pred_valid]).all()
            original = model.predict(batch)
            assert original.frame == "original" and original.traj.shape == pred.traj.shape

        def test_widths(self, pose):
            cls = get_cls()
            model, config = build(name, pose)
            w = model.widths
            reads_pose = pose != "none" and not cls.has("ignores_pose")
            assert w.pose == (config.pose_encoder.get("d_pose", 64) if reads_pose else 0)
            if cls.model_width is None:
                assert w.fused == w.traj + w.pose
            else:
                assert w.fused == cls.model_width
            if cls.kind == "recurrent":
                assert w.pooling_in == w.traj + w.pose and w.pooling_out > 0

        def test_pose_reaches_prediction(self, pose, data):
            cls = get_cls()
            _skip_unless(cls, pose != "none", "pose none has no pose to reach the prediction")
            _skip_unless(cls, not cls.has("ignores_pose"), "declares ignores_pose")
            model, config = build(name, pose)
            batch = self._batch(config, data)
            model.eval()
            with torch.no_grad():
                a = model(batch).traj
                batch.obs_pose = batch.obs_pose + torch.randn_like(batch.obs_pose) * batch.pose_mask[..., None]
                b = model(batch).traj
            assert not torch.allclose(a, b), "changing the observed pose must change the prediction"

        def test_every_parameter_learns(self, pose, data):
            cls = get_cls()
            _skip_unless(cls, not cls.has("no_parameters"), "declares no_parameters")
            model, config = build(name, pose)
            batch = self._batch(config, data)
            before = {k: p.detach().clone() for k, p in model.named_parameters() if p.requires_grad}
            training_step(model, config, batch)
            frozen = [k for k, p in model.named_parameters() if k in before and torch.equal(before[k], p.detach())]
            assert not frozen, f"parameters that no gradient reached: {frozen[:5]}"

        def test_deterministic_under_seed(self, pose, data):
            a, config = build(name, pose, seed=3)
            b, _ = build(name, pose, seed=3)
            batch = self._batch(config, data)
            a.eval(), b.eval()
            with torch.no_grad():
                assert torch.equal(a(batch).traj, b(batch).traj)
                assert torch.equal(a(batch).traj, a(batch).traj), "eval predictions must repeat"

        def test_save_load_round_trip(self, pose, data, tmp_path):
            from socialpose_core.engine.checkpoint import Checkpoint, save_checkpoint
            from socialpose_core.engine.trainer import make_model

            model, config = build(name, pose, seed=4)
            batch = self._batch(config, data)
            if not get_cls().has("no_parameters"):
                training_step(model, config, batch)
            save_checkpoint(tmp_path / "m.safetensors", model, config.to_dict(), {"step": 1})
            ck = Checkpoint(tmp_path / "m.safetensors")
            from socialpose_core.engine.config import TrainConfig

            other = make_model(TrainConfig.from_dict(ck.config).__class__(**{**ck.config, "seed": 99}))
            ck.restore(other)
            model.eval(), other.eval()
            with torch.no_grad():
                assert torch.equal(model(batch).traj, other(batch).traj)

        def test_batch_of_one_equals_batch(self, pose, data):
            model, config = build(name, pose)
            model.eval()
            batch = self._batch(config, data)
            with torch.no_grad():
                full = model(batch)
                for i, scene in enumerate(data):
                    single = model(self._batch(config, [scene]))
                    n = scene.num_agents
                    ok = single.pred_valid[0]
                    assert torch.equal(ok, full.pred_valid[i, :n])
                    torch.testing.assert_close(single.traj[0][ok], full.traj[i, :n][ok], atol=1e-4, rtol=1e-4)
                    torch.testing.assert_close(single.mode_logits[0][ok], full.mode_logits[i, :n][ok], atol=1e-4, rtol=1e-4)

        def test_parts_see_only_the_agents_the_neighbour_rule_keeps(self, pose, data):
            from socialpose_core.backbone import NeighbourRule

            model, config = build(name, pose)
            model.backbone.neighbour_rule = lambda: NeighbourRule(nearest=2)  # this instance only
            first = model.inner if model.backbone.kind == "own_fusion" else model.sequence_encoder
            seen = []
            first.register_forward_pre_hook(lambda module, args: seen.append(args[0].N))
            batch = self._batch(config, data)
            assert batch.N > 2, "the contract scenes must have scenes of more than 2 agents"
            if not get_cls().has("no_parameters"):
                training_step(model, config, batch)
                assert seen and max(seen) <= 2, f"training ran the parts on {max(seen)} agents; the rule keeps 2 " \
                    "(a backbone's own training_step must run on model.select_neighbours(batch).batch)"
            model.eval()
            with torch.no_grad():
                pred = model(batch)
            assert max(seen) <= 2 and pred.traj.shape[1] == batch.N
            assert (pred.pred_valid.sum(1) <= 2).all(), "agents the rule drops must be marked invalid"

    BackboneContract.__name__ = f"TestContract_{name}"
    return BackboneContract


def assert_close_metrics(a: dict, b: dict, path: str = ""):
    """Two metrics.json dicts are equal (NaN/None equal to each other)."""
    assert a.keys() == b.keys(), f"{path}: keys differ"
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, dict):
            assert_close_metrics(x, y, f"{path}.{k}")
        elif isinstance(x, float) and math.isnan(x):
            assert isinstance(y, float) and math.isnan(y), f"{path}.{k}: {x} != {y}"
        else:
            assert x == y, f"{path}.{k}: {x} != {y}"
