"""torch's Adam without the import of torch._dynamo that its methods make on first call.

``torch.optim.Adam.step`` imports ``torch._dynamo`` on every call (to mark graph breaks for
``torch.compile``), and ``zero_grad``, ``add_param_group``, ``state_dict`` and ``load_state_dict``
import it once to wrap themselves in ``torch._dynamo.disable``. That import took 4.5 s on the 2-core
Intel Xeon beside two jobs, paid by every process that trains, and socialpose never compiles. This ``Adam`` runs
the very functions those wrappers call (``inspect.unwrap``): the same arithmetic, state and
checkpoint format, bit for bit (tests/test_optim.py). Where a torch version lacks the wrapper, its
own method is used.

It steps every parameter at once (``foreach=True``, torch's default on GPUs; on the CPU torch
defaults to a Python loop over the parameters): the same values bit for bit, the step of the vanilla
LSTM's 40 tensors 1.5-1.9x faster (Intel Xeon, beside two jobs). A checkpoint saved without it
(``foreach`` null) resumes on the loop, to the same values.
"""

from __future__ import annotations

import inspect

import torch


def _unwrapped(name: str):
    # through every functools.wraps layer: an Adam built earlier may have wrapped `step` in its hooks
    return inspect.unwrap(getattr(torch.optim.Adam, name))


class Adam(torch.optim.Adam):
    def __init__(self, params, *args, foreach=None, fused=None, **kwargs):
        super().__init__(params, *args, foreach=not fused if foreach is None else foreach, fused=fused, **kwargs)

    # step's wrapper also turns gradients off for the update (unless `differentiable`, never set here)
    step = torch.no_grad()(_unwrapped("step"))
    zero_grad = _unwrapped("zero_grad")
    add_param_group = _unwrapped("add_param_group")
    state_dict = _unwrapped("state_dict")
    load_state_dict = _unwrapped("load_state_dict")
