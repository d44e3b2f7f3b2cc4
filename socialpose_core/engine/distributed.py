"""Data-parallel training through torch.distributed, launched by ``torchrun`` or ``--nproc N``.

A run is defined by its global batch and its seed, not by its number of processes: every rank
draws the same per-epoch permutation (seeded by seed and epoch), cuts the same global batches
out of it, and takes its own contiguous slice of each (``shard``). After every backward pass the
gradients are averaged over the ranks (``GradientSync``), weighted by each rank's number of known
future steps, so the step equals the single-process step on the whole global batch for losses
that are a mean over those steps (``mse_loss``, ``best_of_k_loss``) even when ranks hold
different numbers of valid steps. Only rank 0 writes checkpoints, metrics and reports;
validation is sharded and all-reduced.

The process group is set up from torchrun's environment (``RANK``, ``WORLD_SIZE``,
``LOCAL_RANK``, ``MASTER_ADDR``, ``MASTER_PORT``): gloo on CPU, nccl where CUDA is available
(``SOCIALPOSE_DIST_BACKEND`` overrides). ``launch`` is ``--nproc N``: it runs the same command in
N local processes with those variables set, as ``torchrun --standalone --nproc-per-node N``
would, so one code path serves both.

Why hooks rather than ``DistributedDataParallel``: a backbone's own ``training_step`` (the GANs)
calls its parts (``model.sequence_encoder``, the discriminator) and its optimisers itself, never
the wrapped ``forward`` that DDP synchronises on. A post-accumulate-grad hook on every parameter
queues one all-reduce at the end of each backward pass, whoever called it, before any gradient
clipping or optimiser step reads the gradients.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from datetime import timedelta
from typing import Callable, Optional, Sequence, TypeVar

import attrs

T = TypeVar("T")
ENV_VARS = ("RANK", "WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT")
TIMEOUT = timedelta(minutes=60)  # rank 0 evaluates the test split while the others wait


class DistributedError(RuntimeError):
    """The distributed setup is unusable (bad torchrun environment, a rank that failed)."""


@attrs.frozen
class Context:
    rank: int
    world_size: int
    local_rank: int
    backend: str

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def device(self):
        """Where collective tensors live: the rank's GPU under nccl, else the CPU."""
        import torch

        return torch.device(f"cuda:{self.local_rank}") if self.backend == "nccl" else torch.device("cpu")


def current() -> Optional[Context]:
    """The initialised process group of more than one rank, or None (a single-process run)."""
    import torch.distributed as dist

    if not dist.is_available() or not dist.is_initialized() or dist.get_world_size() < 2:
        return None
    rank = dist.get_rank()
    return Context(rank, dist.get_world_size(), int(os.environ.get("LOCAL_RANK", rank)), dist.get_backend())


def is_main() -> bool:
    ctx = current()
    return ctx is None or ctx.is_main


def _env_int(name: str, default: Optional[int] = None) -> int:
    value = os.environ.get(name)
    if value is None:
        if default is None:
            raise DistributedError(f"distributed run: the environment variable {name} is not set "
                                   f"(torchrun sets {', '.join(ENV_VARS)})")
        return default
    try:
        return int(value)
    except ValueError:
        raise DistributedError(f"distributed run: {name}={value!r} is not an integer") from None


def init_from_env(device_type: Optional[str] = None) -> Optional[Context]:
    """Join the process group that torchrun's (or ``launch``'s) environment describes.

    The backend: ``SOCIALPOSE_DIST_BACKEND`` if set, else nccl when the run computes on CUDA
    (``device_type``; None: whenever CUDA is available), else gloo. Returns None when
    ``WORLD_SIZE`` is unset or 1: the run is a single process.
    """
    import torch
    import torch.distributed as dist

    world = _env_int("WORLD_SIZE", 1)
    if world < 2:
        return None
    if dist.is_initialized():
        return current()
    rank = _env_int("RANK")
    local_rank = _env_int("LOCAL_RANK", rank)
    for name in ("MASTER_ADDR", "MASTER_PORT"):
        if not os.environ.get(name):
            raise DistributedError(f"distributed run: the environment variable {name} is not set")
    if not 0 <= rank < world:
        raise DistributedError(f"distributed run: RANK={rank} is outside 0..{world - 1} (WORLD_SIZE={world})")
    on_cuda = torch.cuda.is_available() if device_type is None else device_type == "cuda"
    backend = os.environ.get("SOCIALPOSE_DIST_BACKEND") or ("nccl" if on_cuda else "gloo")
    if backend not in ("gloo", "nccl"):
        raise DistributedError(f"SOCIALPOSE_DIST_BACKEND={backend!r}: expected gloo or nccl")
    if backend == "nccl":
        torch.cuda.set_device(local_rank)
    dist.init_process_group(backend, init_method="env://", rank=rank, world_size=world, timeout=TIMEOUT)
    return current()


def shutdown():
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def barrier():
    ctx = current()
    if ctx is not None:
        import torch.distributed as dist

        dist.barrier()


def shard(items: Sequence[T], ctx: Optional[Context]) -> list[T]:
    """This rank's contiguous slice of ``items`` (sizes differ by at most one; all of it without ctx)."""
    if ctx is None:
        return list(items)
    n, w = len(items), ctx.world_size
    start = ctx.rank * (n // w) + min(ctx.rank, n % w)
    return list(items[start:start + n // w + (ctx.rank < n % w)])


def all_reduce_sum(values: Sequence[float], ctx: Optional[Context]) -> list[float]:
    """Element-wise sums over the ranks (float64)."""
    if ctx is None:
        return [float(v) for v in values]
    import torch
    import torch.distributed as dist

    t = torch.tensor([float(v) for v in values], dtype=torch.float64, device=ctx.device)
    dist.all_reduce(t)
    return t.cpu().tolist()


def broadcast_params(module, ctx: Optional[Context]):
    """Copy rank 0's parameters and buffers to every rank (they start equal; this makes sure)."""
    if ctx is None:
        return
    import torch
    import torch.distributed as dist

    with torch.no_grad():
        for t in module.state_dict().values():
            if t.numel():
                buf = t.to(ctx.device)
                dist.broadcast(buf, 0)
                t.copy_(buf)


def on_main(fn: Callable[[], T], ctx: Optional[Context]) -> T:
    """Run ``fn`` on rank 0 only and give its result (or its exception) to every rank.

    For decisions that must be taken once (the run folder's name): an error on rank 0 is raised on
    every rank instead of leaving the others waiting.
    """
    if ctx is None:
        return fn()
    import torch.distributed as dist

    box = [None]
    if ctx.is_main:
        try:
            box[0] = ("ok", fn())
        except Exception as exc:  # handed to every rank, raised there
            box[0] = ("error", exc)
    dist.broadcast_object_list(box, src=0)
    status, value = box[0]
    if status == "error":
        raise value
    return value


def loss_weight(batch, prediction=None, backbone=None) -> float:
    """A rank's share of a global-batch mean: the count its loss is normalised by.

    With ``backbone``: ``backbone.loss_weight(prediction, batch)``, the exact normaliser of its
    loss (primary-only and per-agent losses included). Without: the known future steps of
    predicted agents, the normaliser of the core's masked losses (``mse_loss``,
    ``best_of_k_loss``); before the forward (no ``prediction``) the same over every real agent,
    exact for a loss normalised otherwise only when the counts are proportional.
    """
    if backbone is not None:  # the backbone's own normaliser (e.g. primary-only, per-agent losses)
        return float(backbone.loss_weight(prediction, batch))
    if prediction is None:
        return float((batch.fut_valid & batch.agent_valid[..., None]).sum())
    from socialpose_core.losses import loss_mask

    return float(loss_mask(batch, prediction).sum())


class GradientSync:
    """Average gradients over the ranks at the end of every backward pass, weighted by ``weight``.

    Set ``weight`` to this rank's share (``loss_weight``) before the step; the gradient every rank
    ends with is ``sum_r weight_r * grad_r / sum_r weight_r``. Only the parameters that received a
    gradient in the pass on some rank take part (a missing one counts as zero), so a gradient that
    is already equal on every rank (synchronised earlier, then left alone) stays as it is.
    """

    def __init__(self, params, ctx: Context):
        import torch

        self.ctx = ctx
        self.params = list(params)
        self.weight = 1.0
        self._fired: set[int] = set()
        self._queued = False
        self._engine = torch.autograd.Variable._execution_engine
        self._handles = [p.register_post_accumulate_grad_hook(self._hook(i)) for i, p in enumerate(self.params)]

    def _hook(self, index: int):
        def hook(_param):
            self._fired.add(index)
            if not self._queued:
                self._queued = True
                self._engine.queue_callback(self._sync)

        return hook

    def _sync(self):
        import torch
        import torch.distributed as dist

        self._queued = False
        fired = torch.zeros(len(self.params), device=self.ctx.device)
        fired[sorted(self._fired)] = 1.0
        self._fired.clear()
        dist.all_reduce(fired)
        chosen = [self.params[i] for i in fired.nonzero().flatten().tolist()]
        if not chosen:
            return
        parts = [(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1) for p in chosen]
        flat = torch.cat([torch.cat(parts).to(self.ctx.device, torch.float64), torch.ones(1, dtype=torch.float64, device=self.ctx.device)])
        flat *= self.weight
        dist.all_reduce(flat)
        total = float(flat[-1])
        flat = flat[:-1] / total if total > 0 else flat[:-1]
        offset = 0
        for p in chosen:
            g = flat[offset:offset + p.numel()].view_as(p).to(p.device, p.dtype)
            offset += p.numel()
            if p.grad is None:
                p.grad = g
            else:
                p.grad.copy_(g)

    def remove(self):
        for h in self._handles:
            h.remove()
        self._handles = []


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(argv: Sequence[str], nproc: int) -> int:
    """``socialpose <argv>`` in ``nproc`` local processes (torchrun --standalone --nproc-per-node).

    Returns the first non-zero exit status (the other ranks are then stopped), else 0.
    """
    if os.environ.get("WORLD_SIZE", "1") not in ("", "1"):
        raise DistributedError("--nproc inside a torchrun (or --nproc) job: let torchrun start the processes, "
                               "or pass --nproc without torchrun")
    port = _free_port()
    base = {**os.environ, "WORLD_SIZE": str(nproc), "LOCAL_WORLD_SIZE": str(nproc),
            "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    procs = [subprocess.Popen([sys.executable, "-m", "socialpose_core.cli", *argv],
                              env={**base, "RANK": str(r), "LOCAL_RANK": str(r), "GROUP_RANK": "0"})
             for r in range(nproc)]
    status = 0
    try:
        while procs:
            for p in list(procs):
                rc = p.poll()
                if rc is None:
                    continue
                procs.remove(p)
                if rc != 0 and status == 0:
                    status = rc if rc > 0 else 1
                    for other in procs:
                        other.terminate()
            time.sleep(0.05)
    finally:
        for p in procs:
            p.kill()
            p.wait()
    return status
