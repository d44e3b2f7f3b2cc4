"""Data-parallel training: two CPU ranks (gloo) give the single-process result for the same global batch and seed.

Tolerance: every parameter within 2e-6 after the steps, except the key third of an attention
``qkv.bias``. Softmax is invariant to a key bias, so its true gradient is zero and what autograd
returns is rounding noise (~1e-10) that Adam divides by its own scale and turns into steps of up
to ``lr``; those entries differ between any two summation orders, distributed or not. Without
the per-rank weighting by valid future steps (``distributed.loss_weight``) the parameters differ
by ~2e-3 on the same data, so the tolerance does tell the weighting apart.

This file is also the torchrun worker: ``torchrun --nproc-per-node 2 tests/test_distributed.py OUT``.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import attrs
import numpy as np
import pytest
import torch

from socialpose_core.engine import distributed
from socialpose_core.engine.checkpoint import Checkpoint, rolling_paths
from socialpose_core.engine.trainer import train
from socialpose_core.testing import random_scenes, smoke_config

PY = sys.executable
TOL = 2e-6
CASES = (("vanilla_lstm", False), ("social_gan", True))  # (backbone, fully observed futures)
DATA = ["--data-opt", "train=48", "--data-opt", "val=16", "--data-opt", "test=16"]


def _scenes(full: bool):
    data = random_scenes(24, seed=3)  # agents appear mid-window and leave early: ranks differ in valid steps
    if full:
        data = [attrs.evolve(s, valid=np.ones_like(s.valid)) for s in data]
    return {"train": data[:16], "val": data[16:], "test": data[16:]}


def _train(out, backbone: str, full: bool) -> dict:
    """The weights after the last step (its rolling checkpoint; the returned model is the best one)."""
    config = smoke_config(backbone, "3d", max_steps=4, batch_size=6, checkpoint_every=100)
    train(config, _scenes(full), out)
    return _last(out)


def _last(out) -> dict:
    return Checkpoint(rolling_paths(Path(out) / "checkpoints")[0]).model_state()


def _env():
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join(sys.path)}


def assert_close(single: dict, dist: dict, tol: float = TOL):
    assert single.keys() == dist.keys()
    for key, a in single.items():
        diff = (a.double() - dist[key].double()).abs()
        if key.endswith("attn.qkv.bias"):  # the key part: zero true gradient (see the module docstring)
            third = diff.numel() // 3
            diff = torch.cat([diff[:third], diff[2 * third:]])
        assert diff.max().item() <= tol, f"{key}: {diff.max().item():.2e}"


@pytest.mark.slow  # two ranks and one single process train: ~12 CPU s
def test_two_ranks_under_torchrun_match_one_process(tmp_path):
    """The engine path (masked MSE, weighted ranks) and a GAN's own training_step (its two optimisers)."""
    proc = subprocess.run([PY, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", __file__,
                           str(tmp_path / "dist")], env=_env(), capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for backbone, full in CASES:
        single = _train(tmp_path / "single" / backbone, backbone, full)
        assert_close(single, _last(tmp_path / "dist" / backbone))  # written by rank 0


@pytest.mark.slow  # two CLI ranks, then the same run in this process: ~15 CPU s
def test_nproc_command_matches_the_single_process_command(tmp_path):
    from socialpose_core.datasets import parse_options
    from socialpose_core.engine.run import compare

    args = ["train", "--budget", "smoke", "--pose", "3d", *DATA, "--out", str(tmp_path), "--name", "dist", "--nproc", "2"]
    proc = subprocess.run([PY, "-m", "socialpose_core.cli", *args], env=_env(), capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("run folder:") == 1  # rank 0 alone reports
    single = compare("vanilla_lstm", pose="3d", data_options=parse_options(DATA[1::2]), budget="smoke", name="single",
                     root=tmp_path, baseline=False, say=lambda _: None)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dist", "single"]  # no second folder from rank 1
    last = [rolling_paths(tmp_path / n / "pose" / "checkpoints")[0] for n in ("single", "dist")]
    assert [p.name for p in last] == ["last-00000006.safetensors"] * 2
    assert_close(Checkpoint(last[0]).model_state(), Checkpoint(last[1]).model_state(), tol=1e-5)
    ours = json.loads((tmp_path / "dist" / "metrics.json").read_text())["pose"]["overall"]
    theirs = single.models["pose"].metrics["overall"]
    for name, value in theirs.items():
        assert (value is None) == (ours[name] is None) and (value is None or abs(value - ours[name]) <= 1e-5 * (1 + abs(value))), name


def test_shards_cover_the_global_batch_in_order():
    items = list(range(7))
    parts = [distributed.shard(items, distributed.Context(r, 3, r, "gloo")) for r in range(3)]
    assert parts == [[0, 1, 2], [3, 4], [5, 6]]
    assert distributed.shard([1], distributed.Context(1, 2, 1, "gloo")) == []  # steps with weight 0
    assert distributed.shard(items, None) == items


def test_a_bad_torchrun_environment_is_one_clear_error(monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.delenv("RANK", raising=False)
    with pytest.raises(distributed.DistributedError, match="RANK is not set"):
        distributed.init_from_env()
    monkeypatch.setenv("RANK", "two")
    with pytest.raises(distributed.DistributedError, match="RANK='two' is not an integer"):
        distributed.init_from_env()
    with pytest.raises(distributed.DistributedError, match="--nproc inside a torchrun"):
        distributed.launch(["train"], 2)
    monkeypatch.setenv("WORLD_SIZE", "1")
    assert distributed.init_from_env() is None


if __name__ == "__main__":  # the torchrun worker of the first test
    out = Path(sys.argv[1])
    distributed.init_from_env()
    try:
        for backbone, full in CASES:
            _train(out / backbone, backbone, full)
    finally:
        distributed.shutdown()
