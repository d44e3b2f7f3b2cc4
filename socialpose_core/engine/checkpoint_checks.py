"""The checks a checkpoint's contents pass before anything is loaded from them (engine/checkpoint.py).

A checkpoint is untrusted input: each function names the metadata field it refuses, through
``fail(text)``, which makes the CheckpointError that names the file.
"""

from __future__ import annotations

import contextlib
import math
import re

from socialpose_core.engine.config import is_finite_number, short_repr


def training_position(state: dict, fail) -> dict:
    """The training position (epoch, batch, step, best_val, validated_at, history), checked."""
    for key, low in (("epoch", 0), ("batch", 0), ("step", 0), ("validated_at", -1)):
        value = state.get(key)
        if not (isinstance(value, int) and not isinstance(value, bool) and low <= value < 2**63):
            raise fail(f"metadata field 'train_state.{key}': expected an integer >= {low}, got {short_repr(value)}")
    best = state.get("best_val", "missing")
    if not (best is None or is_finite_number(best) or best == math.inf):  # inf: validated on no scenes
        raise fail(f"metadata field 'train_state.best_val': expected a number or null, got {short_repr(best)}")
    history = state.get("history")
    if not (isinstance(history, list) and all(isinstance(h, dict) for h in history)):
        raise fail(f"metadata field 'train_state.history': expected a list of objects, got {short_repr(history)}")
    return state


def optimizer_state(saved: list, index: int, optimizer, tensors: dict, fail) -> dict:
    """The ``index``-th saved optimiser state, checked against ``optimizer`` (its groups, settings, tensors)."""
    where = f"metadata field 'optimizers[{index}]'"
    if index >= len(saved):
        raise fail(f"{where} is missing: it holds {len(saved)} optimiser states")
    plain, own = saved[index], optimizer.state_dict()
    if not (isinstance(plain, dict) and isinstance(plain.get("param_groups"), list)
            and isinstance(plain.get("state"), dict)):
        raise fail(f"{where}: expected an object with param_groups (a list) and state (an object)")
    if len(plain["param_groups"]) != len(own["param_groups"]):
        raise fail(f"{where}: {len(plain['param_groups'])} parameter groups, the optimiser has "
                         f"{len(own['param_groups'])}")
    shapes = {}
    for saved, mine, group in zip(plain["param_groups"], own["param_groups"], optimizer.param_groups):
        if not isinstance(saved, dict) or set(saved) != set(mine):
            raise fail(f"{where}: a parameter group's settings are not {sorted(mine)}")
        if saved["params"] != mine["params"]:
            raise fail(f"{where}: a parameter group lists other parameters ({short_repr(saved['params'])})")
        for key, value in saved.items():
            if key != "params" and not _same_kind(value, mine[key], non_negative=True):
                raise fail(f"{where}: setting {key!r} is {short_repr(value)}, expected the kind of {short_repr(mine[key])}")
        shapes.update({i: tuple(p.shape) for i, p in zip(mine["params"], group["params"])})
    kinds = set()
    for param_id, entry in plain["state"].items():
        if not (re.fullmatch("[0-9]+", param_id) and int(param_id) in shapes and isinstance(entry, dict)):
            raise fail(f"{where}: state for unknown parameter {short_repr(param_id)}")
        kinds.add(tuple(sorted(entry)))
        if len(kinds) > 1:
            raise fail(f"{where}: its parameters' states hold different entries ({' vs '.join(map(str, kinds))})")
        for key, value in entry.items():
            if isinstance(value, dict):
                tensor = tensors.get(value.get("tensor")) if isinstance(value.get("tensor"), str) else None
                if (tensor is None or not tensor.is_floating_point()
                        or not (tensor.numel() == 1 or tuple(tensor.shape) == shapes[int(param_id)])):
                    raise fail(f"{where}: state {key!r} of parameter {param_id} names no float tensor of its shape")
            elif not (value is None or isinstance(value, bool) or _same_kind(value, 0.0)):
                raise fail(f"{where}: state {key!r} of parameter {param_id} is {short_repr(value)}")
    return plain


def scheduler_state(saved_list: list, index: int, scheduler, fail) -> dict:
    """The ``index``-th saved scheduler state: its counters in range, its settings the run's."""
    where = f"metadata field 'schedulers[{index}]'"
    if index >= len(saved_list):
        raise fail(f"{where} is missing: it holds {len(saved_list)} scheduler states")
    saved, own = saved_list[index], scheduler.state_dict()
    if not isinstance(saved, dict) or set(saved) != set(own):
        raise fail(f"{where}: expected an object with {', '.join(sorted(own))}")
    for key, value in saved.items():
        position = key in ("last_epoch", "_step_count")  # the only counters; the rest are its settings
        if position and not (isinstance(value, int) and not isinstance(value, bool) and -1 <= value < 2**63):
            raise fail(f"{where}: {key} is {short_repr(value)}, expected an integer >= -1")
        if not position and not _same_kind(value, own[key], non_negative=True):
            raise fail(f"{where}: {key} is {short_repr(value)}, expected the kind of {short_repr(own[key])}")
    for key in ("step_size", "gamma", "base_lrs"):  # the config's; they never change while training
        if key in own and saved[key] != own[key]:
            raise fail(f"{where}: {key} is {short_repr(saved[key])}, the run's is {short_repr(own[key])}")
    return saved


def _same_kind(value, template, non_negative: bool = False) -> bool:
    """``value`` (from JSON) is what ``template`` is: a bool, a finite number, a string, null, or a list of those."""
    if isinstance(template, bool) or template is None:
        return isinstance(value, bool) or value is None
    if is_finite_number(template):
        return is_finite_number(value) and (value >= 0 or not non_negative)
    if isinstance(template, str):
        return isinstance(value, str)
    if isinstance(template, (list, tuple)):
        return (isinstance(value, list) and len(value) == len(template)
                and all(_same_kind(v, t, non_negative) for v, t in zip(value, template)))
    return False


def one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


class TooLarge(Exception):
    pass


# the tensor methods that fill a tensor in place at random (what nn.init's functions call)
RANDOM_FILLS = frozenset({"normal_", "uniform_", "bernoulli_", "exponential_", "geometric_", "log_normal_",
                          "cauchy_", "random_"})


@contextlib.contextmanager
def shapes_only():
    """Build modules on the meta device without filling in values: nn.init's functions and the
    random fills are skipped on a meta tensor. A shape probe needs no values, and torch's meta
    ``normal_`` (xavier, nn.Embedding) and ``eye_`` import torch._dynamo on their first call in a
    process, 4.7 s."""
    import torch
    from torch.overrides import TorchFunctionMode

    class SkipMetaInit(TorchFunctionMode):
        def __torch_function__(self, func, types, args=(), kwargs=None):
            kwargs = kwargs or {}
            initialiser = getattr(func, "__module__", None) == "torch.nn.init"
            if func is torch.eye and "out" in kwargs:  # nn.init.eye_ fills its tensor through torch.eye
                initialiser, args = True, (kwargs["out"],)
            if initialiser or getattr(func, "__name__", None) in RANDOM_FILLS:
                tensor = args[0] if args else kwargs.get("tensor", kwargs.get("self"))  # nn.init's: by name
                if getattr(tensor, "is_meta", False):
                    return tensor
            return func(*args, **kwargs)

    with torch.device("meta"), SkipMetaInit():
        yield


@contextlib.contextmanager
def registration_limit(max_tensors: int, max_values: int):
    """Raise TooLarge as soon as the modules built inside register more tensors or values than allowed."""
    from torch.nn.modules.module import register_module_buffer_registration_hook, register_module_parameter_registration_hook

    count = [0, 0]

    def hook(module, name, tensor):
        if tensor is None:
            return None
        count[0] += 1
        count[1] += tensor.numel()
        if count[0] > max_tensors or count[1] > max_values:
            raise TooLarge(f"over {count[0] - 1} tensors and {count[1] - tensor.numel()} values when "
                            f"{type(module).__name__}.{name} asked for {list(tensor.shape)}")
        return None

    handles = [register_module_parameter_registration_hook(hook), register_module_buffer_registration_hook(hook)]
    try:
        yield
    finally:
        for h in handles:
            h.remove()
