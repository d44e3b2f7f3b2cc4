"""--device and --precision: the CPU paths, the clear errors, and checkpoints that stay float32."""

from __future__ import annotations

import json

import attrs
import pytest
import torch
from inprocess_cli import socialpose  # the commands in this process: no torch import per call

from socialpose_core.engine import device as devices

SMOKE = ["--budget", "smoke", "--data-opt", "train=24", "--data-opt", "val=8", "--data-opt", "test=8"]
NO_CUDA = pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error of a machine without CUDA")


@NO_CUDA
@pytest.mark.parametrize("command", [
    ["train", *SMOKE, "--device", "cuda"],
    ["run", *SMOKE, "--device", "cuda:1"],
    ["evaluate", "--checkpoint", "x", "--device", "cuda"],
    ["predict", "--checkpoint", "x", "--device", "cuda"],
    ["navigate", "--checkpoint", "x", "--device", "cuda"],
    ["experiment", "pose_encoders", "--device", "cuda"],
])
def test_cuda_without_a_gpu_is_one_line_and_exit_2(command, tmp_path):
    out = socialpose(*command, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "no CUDA device is available" in lines[0], out.stderr


@pytest.mark.parametrize("args, message", [
    (["--device", "gpu"], "--device 'gpu': expected auto, cpu, cuda or cuda:N"),
    (["--device", "cpu", "--precision", "fp16"], "--precision fp16 needs a CUDA device"),
    (["--precision", "64"], "--precision '64': expected 32, bf16 or fp16"),
])
def test_bad_device_or_precision_is_one_line_and_exit_2(args, message, tmp_path):
    out = socialpose("train", *SMOKE, *args, cwd=tmp_path)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1 and lines[0].startswith(f"error: {message}"), out.stderr


def test_auto_is_the_cpu_without_cuda():
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert devices.make_runtime("auto", "32").device.type == expected
    runtime = devices.make_runtime("cpu", "bf16")
    assert runtime.sync_every == 1 and runtime.scaler() is None


def test_bf16_trained_checkpoint_is_float32_and_portable(tmp_path):
    """Trained under CPU bf16 autocast: the checkpoint holds float32 weights; evaluated with
    --device cpu at the same precision it gives the run's metrics (within 1e-4), and at 32 close."""
    from safetensors import safe_open

    out = socialpose("train", "--plugin", "autobots", "--pose", "3d", *SMOKE, "--device", "cpu",
                     "--precision", "bf16", "--out", str(tmp_path), "--name", "r")
    assert out.returncode == 0, out.stderr
    best = tmp_path / "r" / "pose" / "checkpoints" / "best.safetensors"
    with safe_open(str(best), "pt") as f:
        assert {f.get_tensor(k).dtype for k in f.keys() if k.startswith("model/")} == {torch.float32}
    run = json.loads((tmp_path / "r" / "metrics.json").read_text())["pose"]["overall"]
    for precision, tolerance in (("bf16", 1e-4), ("32", 0.1)):
        target = tmp_path / f"eval-{precision}.json"
        out = socialpose("evaluate", "--checkpoint", str(tmp_path / "r" / "pose"), "--device", "cpu",
                         "--precision", precision, "--out", str(target))
        assert out.returncode == 0, out.stderr
        again = json.loads(target.read_text())["overall"]
        for key in ("ade", "fde", "min_ade", "min_fde"):
            assert abs(again[key] - run[key]) <= tolerance * max(1.0, abs(run[key])), (precision, key)


def _train(runtime, backbone="autobots", pose="3d", steps=3, tmp_path=None, **overrides):
    from socialpose_core.engine.run import load_data
    from socialpose_core.engine.trainer import split_scenes, train
    from socialpose_core.testing import smoke_config

    config = attrs.evolve(smoke_config(backbone, pose, **overrides), data="synthetic", obs_len=0, pred_len=0,
                          skeleton=None, max_steps=steps, max_train=16, max_val=8, max_test=8)
    scenes = split_scenes(config, load_data("synthetic", {"train": 16, "val": 8, "test": 8}))
    with devices.use(runtime):
        return train(config, scenes, tmp_path)


def test_fp16_gradient_scaler_path_runs_on_the_cpu(tmp_path):
    """The fp16 branch (GradScaler: scale, unscale before clipping, step, update) on CPU autocast,
    which the CLI refuses (CUDA only) but torch supports: the code path a GPU takes."""
    from socialpose_core.testing import smoke_config

    narrow = {**smoke_config("autobots", "3d").backbone_config, "hidden": 32}  # CPU fp16 matmuls are slow: 6x faster
    result = _train(devices.Runtime(torch.device("cpu"), "fp16"), tmp_path=tmp_path, batch_size=4, backbone_config=narrow)
    assert result.steps == 3
    assert all(p.dtype == torch.float32 and torch.isfinite(p).all() for p in result.model.parameters())


def test_fp16_refuses_a_backbone_with_its_own_step(tmp_path):
    with pytest.raises(devices.DeviceError, match="takes its own optimiser steps"):
        _train(devices.Runtime(torch.device("cpu"), "fp16"), backbone="social_gan", pose="none", tmp_path=tmp_path)


def test_deferred_loss_reads_still_catch_a_nan(tmp_path, monkeypatch):
    """With the GPU's sync interval on the CPU, a NaN loss is still reported (at the next read)."""
    from socialpose_core.engine.trainer import TrainingError
    from socialpose_core.plugins import get_manager

    monkeypatch.setattr(devices.Runtime, "sync_every", property(lambda self: 4))
    cls = get_manager().backbone("autobots")
    monkeypatch.setattr(cls, "loss", lambda self, prediction, batch: prediction.traj.sum() * float("nan"))
    with pytest.raises(TrainingError, match="became nan"):
        _train(devices.Runtime(), backbone="autobots", pose="none", steps=6, tmp_path=tmp_path)


def test_gpu_batch_size_is_a_device_default_that_batch_size_overrides():
    from socialpose_core.engine.config import resolve_config
    from socialpose_core.plugins import get_manager

    base = get_manager().backbone("autobots")
    cls = type("WideAutobots", (base,), {"train_defaults": attrs.evolve(base.train_defaults, gpu_batch_size=512)})
    assert resolve_config(cls, budget="small", gpu=True).batch_size == 512
    assert resolve_config(cls, budget="small", gpu=False).batch_size == base.train_defaults.batch_size
    assert resolve_config(cls, budget="small", gpu=True, batch_size=7).batch_size == 7
    assert resolve_config(base, budget="small", gpu=True).batch_size == base.train_defaults.batch_size


def test_predictor_takes_a_device(tmp_path):
    from socialpose_core.predictor import Predictor

    result = _train(devices.Runtime(), steps=1, tmp_path=tmp_path)
    predictor = Predictor.from_checkpoint(result.best_path, device="cpu")
    assert predictor.device == torch.device("cpu")
    if not torch.cuda.is_available():
        with pytest.raises(devices.DeviceError, match="no CUDA device"):
            Predictor.from_checkpoint(result.best_path, device="cuda")


def test_commands_flush_denormals_before_torchs_threads_start():
    """A fresh process: a denormal is kept until the runtime is entered, read as zero inside it,
    also by torch's intra-op threads (started inside it) in a 2-thread matmul, and kept again by
    the caller's own arithmetic after it."""
    import subprocess
    import sys

    code = """
import numpy as np, torch
torch.set_num_threads(2)
tiny = torch.from_numpy(np.full((512, 256), 1e-39, np.float32))
smallest = 5e-324
kept = bool((tiny[0, :4] * 1.0 != 0).all()) and smallest * 1.0 != 0  # a few elements: no thread starts
from socialpose_core.engine import device as devices
with devices.use(devices.make_runtime("cpu", "32")):
    product = tiny @ torch.ones(256, 64)
    inside = bool((tiny[0, :4] * 1.0 == 0).all()) and smallest * 1.0 == 0
print(kept, inside, float(product.abs().max()), smallest * 1.0 != 0)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["True", "True", "0.0", "True"]


def test_training_flushes_denormals_for_python_callers(tmp_path, monkeypatch):
    import contextlib

    entered = []

    @contextlib.contextmanager
    def recording():
        entered.append(True)
        yield

    monkeypatch.setattr(devices, "denormals_flushed", recording)
    _train(devices.Runtime(torch.device("cpu"), "32"), tmp_path=tmp_path)
    assert entered == [True, True]  # the runtime's block and train's own
    assert 5e-324 * 1.0 != 0  # the caller's arithmetic keeps its denormals
