"""Where models compute and at which precision: ``--device`` and ``--precision``.

The runtime is a process setting, as the process group is (``distributed.current()``): the CLI
sets it once per command (``use``) and the engine reads it (``current()``) when it builds a
model, moves a batch or opens an autocast region, so every command that trains, evaluates or
predicts (run, train, evaluate, predict, navigate, experiment) follows the same two flags.

- device: ``auto`` (CUDA when available, else the CPU), ``cpu``, ``cuda`` or ``cuda:N``; under a
  process group ``cuda`` means the rank's GPU (``cuda:LOCAL_RANK``).
- precision: ``32`` (float32 everywhere), ``bf16`` or ``fp16`` (autocast of the forward; fp16
  with a gradient scaler). On the CPU only ``32`` and ``bf16`` (CPU autocast) are allowed. The
  loss is always computed in float32, and the weights stay float32, so every checkpoint is a
  float32 one whatever device or precision trained it.

Batches are built on the CPU (collate) and copied to a CUDA device from pinned memory with
``non_blocking=True``, so the copy overlaps the previous step's kernels.
"""

from __future__ import annotations

import contextlib
import os
from typing import Optional

import attrs
import torch

from socialpose_core.engine.config import ConfigError

PRECISIONS = ("32", "bf16", "fp16")
AUTOCAST_DTYPE = {"bf16": torch.bfloat16, "fp16": torch.float16}
# Optimiser steps between the host reads of the loss (progress bar, log, NaN check) on a GPU; each
# read waits for the device to finish the step. On the CPU there is nothing to wait for: every step.
GPU_SYNC_EVERY = 25


class DeviceError(ConfigError):
    """A device or precision that this machine or run cannot use (one line, exit status 2)."""


@attrs.frozen
class Runtime:
    device: torch.device = torch.device("cpu")
    precision: str = "32"

    @property
    def on_cuda(self) -> bool:
        return self.device.type == "cuda"

    @property
    def sync_every(self) -> int:
        return GPU_SYNC_EVERY if self.on_cuda else 1

    def autocast(self):
        """The forward's autocast region (a no-op at precision 32)."""
        if self.precision == "32":
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=AUTOCAST_DTYPE[self.precision])

    def scaler(self):
        """A gradient scaler for fp16 (None otherwise)."""
        if self.precision != "fp16":
            return None
        return torch.amp.GradScaler(self.device.type)

    def batch(self, batch):
        """``batch`` on this device: pinned and copied non-blocking to a GPU, unchanged on the CPU."""
        if batch.device == self.device:
            return batch
        if self.on_cuda and batch.device.type == "cpu":
            return batch.pin_memory().to(self.device, non_blocking=True)
        return batch.to(self.device)


def resolve_device(spec: Optional[str] = "auto") -> torch.device:
    """``auto``, ``cpu``, ``cuda`` or ``cuda:N`` -> a torch.device this machine has (DeviceError otherwise)."""
    spec = (spec or "auto").strip().lower()
    if spec == "auto":
        spec = "cuda" if torch.cuda.is_available() else "cpu"
    if spec == "cpu":
        return torch.device("cpu")
    if spec != "cuda" and not (spec.startswith("cuda:") and spec[5:].isdigit()):
        raise DeviceError(f"--device {spec!r}: expected auto, cpu, cuda or cuda:N")
    if not torch.cuda.is_available():
        raise DeviceError(f"--device {spec}: no CUDA device is available here (torch {torch.__version__}, "
                          f"CUDA build {torch.version.cuda or 'none'}); use --device cpu or auto")
    count = torch.cuda.device_count()
    if spec == "cuda":
        local_rank = os.environ.get("LOCAL_RANK")
        index = int(local_rank) if local_rank and local_rank.isdigit() and int(os.environ.get("WORLD_SIZE", "1")) > 1 else 0
    else:
        index = int(spec[5:])
    if index >= count:
        raise DeviceError(f"--device {spec}: this machine has {count} CUDA device(s), cuda:0..cuda:{count - 1}")
    return torch.device("cuda", index)


def make_runtime(device: Optional[str] = "auto", precision: Optional[str] = "32") -> Runtime:
    """The checked pair of ``--device`` and ``--precision``."""
    resolved = resolve_device(device)
    precision = str(precision or "32").lower()
    if precision not in PRECISIONS:
        raise DeviceError(f"--precision {precision!r}: expected 32, bf16 or fp16")
    if precision == "fp16" and resolved.type == "cpu":
        raise DeviceError("--precision fp16 needs a CUDA device; on the CPU use 32 or bf16")
    if precision == "bf16" and resolved.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise DeviceError(f"--precision bf16: {torch.cuda.get_device_name(resolved)} has no bfloat16; use fp16 or 32")
    return Runtime(resolved, precision)


_CURRENT = [Runtime()]


@contextlib.contextmanager
def denormals_flushed():
    """Inside the block, the CPU reads and writes float denormals (float32 magnitudes below 1.2e-38)
    as zero; after it, as before.

    An x86 core computes on a denormal about 100x slower than on a normal float, and AutoBots'
    backward meets many (docs/backbones_attention.md, "Cost on Bandai"). A denormal is below
    anything a loss of ours can feel: flushing changes results as little as another CPU's rounding
    does. The mode belongs to each thread and threads inherit it when created, so the commands
    enter it (``use``) before torch's intra-op threads exist; ``train`` enters it again for Python
    callers, where it reaches the threads started inside it (those keep it: they run torch's
    kernels only). The calling thread's mode is restored, so a caller's own arithmetic after the
    block keeps IEEE denormals.
    """
    before = _flushing()
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(before)


def _flushing() -> bool:
    """Whether this thread flushes denormals now (the smallest double then reads as zero)."""
    smallest = float.fromhex("0x0.0000000000001p-1022")
    return smallest * 1.0 == 0.0


def current() -> Runtime:
    """The runtime the engine computes with (the CPU at float32 unless ``use`` set another)."""
    return _CURRENT[-1]


@contextlib.contextmanager
def use(runtime: Runtime):
    """Compute with ``runtime`` inside the block (CUDA: its device is also torch's current one)."""
    _CURRENT.append(runtime)
    try:
        if runtime.on_cuda:
            torch.cuda.set_device(runtime.device)
        with denormals_flushed():
            yield runtime
    finally:
        _CURRENT.pop()


def model_device(model) -> torch.device:
    """Where ``model`` computes: its first parameter's or buffer's device, else the runtime's."""
    for tensor in model.parameters():
        return tensor.device
    for tensor in model.buffers():
        return tensor.device
    return current().device


def as_float32(prediction):
    """A prediction's floating fields in float32 (what losses and metrics read after autocast)."""
    changes = {name: getattr(prediction, name).float() for name in ("traj", "mode_logits", "scale", "corr")
               if getattr(prediction, name) is not None and getattr(prediction, name).dtype in (torch.float16, torch.bfloat16)}
    return attrs.evolve(prediction, **changes) if changes else prediction
