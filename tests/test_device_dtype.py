"""Device and dtype honesty: every tensor a model makes in its forward and loss follows its input.

Three checks per registered backbone, with and without 3D pose, on the CPU (the only device
here): under ``torch.autocast("cpu", bfloat16``; with the model and batch in float64; and a
forward under a function mode that records every tensor factory call (``torch.zeros``,
``arange``, ``tensor``, ...) made without ``device=`` or, for floating results, without
``dtype=``: on a GPU such a call puts a CPU or float32 tensor beside CUDA or half inputs.
"""

from __future__ import annotations

import pytest
import torch
from torch.overrides import TorchFunctionMode

from socialpose_core.plugins import get_manager
from socialpose_core.testing import build, random_scenes, training_step

BACKBONES = sorted(get_manager().backbones)
POSES = ["none", "3d"]

# Known failures in the backbones (strict: a fix shows up as an unexpected pass); none at present.
KNOWN: dict = {}


def cases(check: str) -> list:
    """(name, pose) for every backbone and pose, the KNOWN ones marked as strict expected failures."""
    out = []
    for name in BACKBONES:
        marks = [pytest.mark.xfail(reason=KNOWN[check, name], strict=True)] if (check, name) in KNOWN else []
        out += [pytest.param(name, pose, marks=marks, id=f"{name}-{pose}") for pose in POSES]
    return out


FACTORIES = {
    torch.zeros, torch.ones, torch.full, torch.empty, torch.arange, torch.tensor, torch.as_tensor,
    torch.eye, torch.linspace, torch.rand, torch.randn, torch.randint, torch.randperm,
}


class FactoryRecorder(TorchFunctionMode):
    """Records factory calls without ``device=`` (and floating ones without ``dtype=``)."""

    def __init__(self):
        super().__init__()
        self.bare = []

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        if func in FACTORIES:
            where = _caller()
            if "device" not in kwargs:
                self.bare.append(f"{func.__name__} without device= at {where}")
            elif isinstance(out, torch.Tensor) and out.is_floating_point() and "dtype" not in kwargs:
                self.bare.append(f"{func.__name__} without dtype= at {where}")
        return out


def _caller() -> str:
    import traceback

    for frame in reversed(traceback.extract_stack()[:-2]):
        if "overrides" not in frame.filename and "test_device_dtype" not in frame.filename:
            return f"{frame.filename.split('/')[-1]}:{frame.lineno}"
    return "?"


def _batch(config, dtype=None):
    from socialpose_core.engine.trainer import make_batch

    batch = make_batch(config, random_scenes(5, seed=2))
    return batch if dtype is None else batch.to(dtype=dtype)


def _loss(model, batch):
    prediction = model(batch)
    return prediction, model.backbone.loss(prediction, batch)


@pytest.mark.parametrize(("name", "pose"), cases("autocast"))
def test_autocast_bf16_forward_and_loss(name, pose):
    model, config = build(name, pose)
    batch = _batch(config)
    model.train()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        prediction, loss = _loss(model, batch)
    assert prediction.traj.dtype in (torch.float32, torch.bfloat16)
    assert prediction.traj.device == batch.device
    assert torch.isfinite(prediction.traj[prediction.pred_valid].float()).all()
    assert loss.dtype == torch.float32, f"the loss must be float32 under autocast, got {loss.dtype}"
    assert torch.isfinite(loss)
    if loss.requires_grad:
        loss.backward()
    model.eval()
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        original = model.predict(batch)
    assert torch.isfinite(original.traj[original.pred_valid].float()).all()


@pytest.mark.parametrize(("name", "pose"), cases("float64"))
def test_float64_forward_loss_and_step(name, pose):
    model, config = build(name, pose)
    model = model.double()
    batch = _batch(config, torch.float64)
    model.train()
    prediction, loss = _loss(model, batch)
    assert prediction.traj.dtype == torch.float64, f"{name}: a float64 model gave {prediction.traj.dtype}"
    assert prediction.mode_logits.dtype == torch.float64
    assert loss.dtype == torch.float64 and torch.isfinite(loss)
    assert torch.isfinite(prediction.traj[prediction.pred_valid]).all()
    if not model.backbone.has("no_parameters"):
        logs = training_step(model, config, batch)  # the backbone's own step (GANs) in float64 too
        assert all(torch.isfinite(torch.tensor(float(v))) for v in logs.values())
        assert all(p.dtype == torch.float64 for p in model.parameters())
    model.eval()
    with torch.no_grad():
        original = model.predict(batch)
    assert original.traj.dtype == torch.float64


@pytest.mark.parametrize(("name", "pose"), cases("factory"))
def test_no_bare_factory_calls_in_forward_and_loss(name, pose):
    model, config = build(name, pose)
    batch = _batch(config)
    for training in (True, False):
        model.train(training)
        recorder = FactoryRecorder()
        with recorder, torch.set_grad_enabled(training):
            prediction, loss = _loss(model, batch)
            prediction.to_original(batch)
        assert not recorder.bare, f"{name} ({'train' if training else 'eval'}): " + "; ".join(sorted(set(recorder.bare)))


def test_batch_to_dtype_casts_only_floating_fields():
    from socialpose_core.engine.trainer import make_batch
    from socialpose_core.testing import smoke_config

    batch = make_batch(smoke_config("constant_velocity", "3d"), random_scenes(3, seed=0))
    cast = batch.to(dtype=torch.float64)
    assert cast.obs_traj.dtype == cast.obs_pose.dtype == cast.rotation.dtype == torch.float64
    assert cast.obs_valid.dtype == torch.bool and cast.agent_class.dtype == torch.int64
    assert cast.scene_seed.dtype == torch.int64
    assert torch.equal(cast.obs_traj.float(), batch.obs_traj)


DATA_DEPENDENT = ("cannot be called on meta tensors", "Cannot copy out of meta tensor", "data-independent")


@pytest.mark.parametrize("name", BACKBONES)
def test_meta_device_forward_follows_the_input(name, monkeypatch):
    """A model and batch on the 'meta' device (shapes, no data): a tensor the forward makes on the
    CPU beside meta ones raises a device error. Neighbour selection and AutoBots' fast paths read
    values off the data (one host read each), which meta tensors lack: every agent is kept and
    AutoBots runs its plain path; a backbone that still reads data stops there, which is allowed."""
    from socialpose_core.backbone import KEEP_ALL
    import socialpose_plugin_autobots.autobot as autobot

    monkeypatch.setattr(autobot, "FAST", False)
    model, config = build(name, "3d")
    model.backbone.neighbour_rule = lambda: KEEP_ALL  # this instance only
    batch = _batch(config)
    model = model.to("meta")
    model.eval()
    try:
        with torch.no_grad():
            prediction = model(batch.to("meta"))
    except (RuntimeError, NotImplementedError) as error:
        if not any(text in str(error) for text in DATA_DEPENDENT):
            raise
        pytest.skip(f"{name} reads data in its forward: {str(error).splitlines()[0]}")
    assert prediction.traj.device.type == "meta"
    assert prediction.traj.shape[:2] == (batch.B, batch.N)
