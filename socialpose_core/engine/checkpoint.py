"""Checkpoints: safetensors files with the resolved config and the training state in metadata.

One file holds the model's weights, every optimiser's tensors and, as JSON metadata, the config,
the optimisers' and schedulers' other state, the training position and a SHA-256 of the tensors
(names, dtypes, shapes, bytes) and of every other metadata field. Writes go to a temporary file
that replaces the target atomically. Per model folder: ``best`` (best on validation) and the last
two rolling ``last-<step>`` files.

A loaded file is untrusted input: every metadata field is checked for its type and range, and the
model its config describes is first built on the meta device (no memory, and no values:
``checkpoint_checks.shapes_only``) and compared with the stored weights, so a crafted width fails
as a CheckpointError before anything big is allocated.
Files of the first format (``socialpose-checkpoint-1``, whose checksum covers the tensors alone)
still load: their metadata goes through the same checks, only an edit of it is not detected.
The checks of the training state live in ``checkpoint_checks.py``. ``resolve_checkpoint_path``
also takes ``scheme:name`` of an installed checkpoint source (the model zoo's ``zoo:NAME``).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
import warnings
from pathlib import Path
from typing import Callable, Optional

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from socialpose_core.engine import checkpoint_checks as checks
from socialpose_core.engine.config import short_repr

FORMAT = "socialpose-checkpoint-2"
LEGACY_FORMAT = "socialpose-checkpoint-1"  # checksum over the tensors alone
BEST = "best.safetensors"
KEEP_LAST = 2


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and the reason."""


def _bytes(tensor: torch.Tensor) -> bytes:
    return tensor.contiguous().reshape(-1).view(torch.uint8).numpy().tobytes()


def checksum(tensors: dict[str, torch.Tensor], metadata: Optional[dict] = None) -> str:
    """SHA-256 of the tensors and (``metadata`` given: the current format) of every other metadata field."""
    h = hashlib.sha256()
    if metadata is None:  # LEGACY_FORMAT
        for key in sorted(tensors):
            h.update(key.encode())
            h.update(_bytes(tensors[key]))
        return h.hexdigest()

    def field(text: str):
        data = text.encode()
        h.update(len(data).to_bytes(8, "little") + data)

    for key in sorted(tensors):
        field(f"{key} {tensors[key].dtype} {list(tensors[key].shape)}")
        data = _bytes(tensors[key])
        h.update(len(data).to_bytes(8, "little") + data)
    for key in sorted(k for k in metadata if k != "checksum"):
        field(key)
        field(metadata[key])
    return h.hexdigest()


def _split_optimizer(index: int, state: dict, tensors: dict) -> dict:
    """Optimizer state_dict -> JSON-able dict, its tensors moved into ``tensors``."""
    plain = {"param_groups": state["param_groups"], "state": {}}
    for param_id, values in state["state"].items():
        entry = {}
        for key, value in values.items():
            if isinstance(value, torch.Tensor):
                name = f"optim/{index}/{param_id}/{key}"
                tensors[name] = value.detach().cpu().contiguous()
                entry[key] = {"tensor": name}
            else:
                entry[key] = value
        plain["state"][str(param_id)] = entry
    return plain


def _join_optimizer(plain: dict, tensors: dict) -> dict:
    state = {}
    for param_id, values in plain["state"].items():
        state[int(param_id)] = {
            k: (tensors[v["tensor"]] if isinstance(v, dict) and "tensor" in v else v) for k, v in values.items()
        }
    return {"param_groups": plain["param_groups"], "state": state}


def save_checkpoint(path, model, config: dict, train_state: dict, optimizers=(), schedulers=()):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {f"model/{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    optim = [_split_optimizer(i, o.state_dict(), tensors) for i, o in enumerate(optimizers)]
    metadata = {
        "format": FORMAT,
        "config": json.dumps(config, sort_keys=True),
        "train_state": json.dumps(train_state, sort_keys=True),
        "optimizers": json.dumps(optim),
        "schedulers": json.dumps([s.state_dict() for s in schedulers]),
    }
    metadata["checksum"] = checksum(tensors, metadata)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".safetensors")
    os.close(fd)
    try:
        save_file(tensors, tmp, metadata=metadata)
        with open(tmp, "rb") as f:  # on disk before it takes the name (a crash never leaves a torn file)
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


class Checkpoint:
    """A loaded checkpoint: ``config``, ``train_state``, and the tensors to restore."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.is_file():
            raise CheckpointError(f"{self.path}: no such checkpoint file")
        try:
            with safe_open(str(self.path), framework="pt") as f:
                meta = f.metadata() or {}
                self.tensors = {k: f.get_tensor(k) for k in f.keys()}
        except Exception as exc:
            raise CheckpointError(f"{self.path}: not a readable safetensors file ({checks.one_line(exc)})") from None
        self.format = meta.get("format")
        if self.format not in (FORMAT, LEGACY_FORMAT):
            raise CheckpointError(f"{self.path}: not a socialpose checkpoint (format {short_repr(self.format)}, expected {FORMAT})")
        if "checksum" not in meta:
            raise CheckpointError(f"{self.path}: metadata field 'checksum' is missing")
        if meta["checksum"] != checksum(self.tensors, meta if self.format == FORMAT else None):
            what = "tensors or metadata" if self.format == FORMAT else "tensors"
            raise CheckpointError(f"{self.path}: checksum mismatch, its {what} were altered or corrupted")
        self.config = self._json(meta, "config", dict)
        self.train_state = self._json(meta, "train_state", dict)
        self._optimizers = self._json(meta, "optimizers", list)
        self._schedulers = self._json(meta, "schedulers", list)

    def _json(self, meta: dict, key: str, kind: type):
        if key not in meta:
            raise CheckpointError(f"{self.path}: metadata field {key!r} is missing")
        try:
            value = json.loads(meta[key])
        except (ValueError, RecursionError) as exc:
            raise CheckpointError(f"{self.path}: metadata field {key!r} is not JSON ({checks.one_line(exc)})") from None
        if not isinstance(value, kind):
            expected = "a JSON object" if kind is dict else "a JSON list"
            raise CheckpointError(f"{self.path}: metadata field {key!r}: expected {expected}, got {type(value).__name__}")
        return value

    def error(self, text: str) -> CheckpointError:
        return CheckpointError(f"{self.path}: {text}")

    def model_state(self) -> dict:
        return {k[len("model/"):]: v for k, v in self.tensors.items() if k.startswith("model/")}

    # -- the model it describes -------------------------------------------------------------

    def train_config(self):
        """The checkpoint's TrainConfig, every field and every plugin setting checked (CheckpointError)."""
        from socialpose_core.engine.config import ConfigError, TrainConfig, check_components

        try:
            config = TrainConfig.from_dict(self.config)
            check_components(config, trained=True, max_width=self._max_width())
        except ConfigError as exc:
            raise self.error(str(exc)) from None
        return config

    def _max_width(self) -> int:
        """The largest integer setting a config may hold: the largest stored dimension (or 4096)."""
        dims = [max(t.shape) for t in self.tensors.values() if t.ndim and t.numel()]  # an empty tensor's shape costs nothing
        return max(dims + [4096])

    def build_model(self, config=None):
        """(config, model): the model the checkpoint describes with its weights, in eval mode.

        The model is built on the meta device first and its parameter shapes compared with the
        stored ones; the real one is built only when they agree.
        """
        from socialpose_core.engine.trainer import make_model

        config = config or self.train_config()
        state = self.model_state()
        budget = (2 * len(state) + 64, 2 * sum(t.numel() for t in state.values()) + (1 << 20))
        try:
            with checks.registration_limit(*budget), checks.shapes_only(), warnings.catch_warnings():
                warnings.simplefilter("ignore")  # a probe: torch's remarks on odd shapes are not the user's
                probe = make_model(config)
        except checks.TooLarge as exc:
            raise self.error(f"its config asks for a model larger than the weights it stores ({exc}); "
                             f"a width or layer count is out of range in {_describe(self.config)}") from None
        except Exception as exc:  # the settings passed their checks but the plugin refused them
            raise self.error(f"cannot build the model its config describes ({checks.one_line(exc)})") from None
        self._check_weights({k: tuple(v.shape) for k, v in probe.state_dict().items()}, config.to_dict(), probe)
        model = make_model(config)
        self.restore(model, config=config.to_dict())
        model.eval()
        return config, model

    # -- restoring ------------------------------------------------------------------------------

    def resume_state(self) -> dict:
        """The training position, checked (epoch, batch, step, best_val, validated_at, history)."""
        return checks.training_position(self.train_state, self.error)

    def restore(self, model, optimizers=(), schedulers=(), config: Optional[dict] = None):
        """Load the weights (and optimiser / scheduler states) into ``model``.

        A model whose parameter names or shapes differ (another backbone, pose setting, joint
        subset or width) is a CheckpointError naming both configurations; ``config`` is the
        model's, when the caller has it. Every state is checked before anything is loaded.
        """
        own = model.state_dict()
        self._check_weights({k: tuple(v.shape) for k, v in own.items()}, config, model)
        optimizer_states = [checks.optimizer_state(self._optimizers, i, o, self.tensors, self.error)
                            for i, o in enumerate(optimizers)]
        optimizer_states = [_join_optimizer(plain, self.tensors) for plain in optimizer_states]
        scheduler_states = [checks.scheduler_state(self._schedulers, i, s, self.error) for i, s in enumerate(schedulers)]
        model.load_state_dict(self.model_state())
        try:
            for opt, state in zip(optimizers, optimizer_states):
                opt.load_state_dict(state)
            for sched, state in zip(schedulers, scheduler_states):
                sched.load_state_dict(state)
        except (ValueError, TypeError, KeyError, IndexError, RuntimeError) as exc:
            raise self.error(f"its optimiser state does not fit ({checks.one_line(exc)})") from None

    def _check_weights(self, own: dict, config: Optional[dict], model):
        state = {k: tuple(v.shape) for k, v in self.model_state().items()}
        missing = sorted(set(own) - set(state))
        unexpected = sorted(set(state) - set(own))
        shapes = sorted(k for k in set(own) & set(state) if own[k] != state[k])
        if missing or unexpected or shapes:
            raise self.error(f"holds {_describe(self.config)}, the model is "
                             f"{_describe(config) if config else _describe_model(model)}; their weights differ "
                             f"({_differences(missing, unexpected, shapes, own, state)})")


def _describe(config) -> str:
    from socialpose_core.engine.trainer import describe_config

    return describe_config(config) if isinstance(config, dict) else "an unreadable configuration"


def _describe_model(model) -> str:
    backbone = getattr(getattr(model, "backbone", None), "name", type(model).__name__)
    return f"{backbone} with pose {getattr(model, 'pose', '?')}"


def _differences(missing, unexpected, shapes, own, state) -> str:
    parts = []
    if missing:
        parts.append(f"{len(missing)} missing from the checkpoint, e.g. {missing[0]}")
    if unexpected:
        parts.append(f"{len(unexpected)} not in the model, e.g. {unexpected[0]}")
    if shapes:
        k = shapes[0]
        parts.append(f"{len(shapes)} of another shape, e.g. {k} {list(state[k])} vs {list(own[k])}")
    return "; ".join(parts)


def rolling_paths(folder) -> list[Path]:
    """The folder's ``last-<step>`` checkpoints, newest first."""
    folder = Path(folder)
    found = []
    for p in folder.glob("last-*.safetensors"):
        try:
            found.append((int(p.stem.split("-", 1)[1]), p))
        except ValueError:
            continue
    return [p for _, p in sorted(found, reverse=True)]


def save_rolling(folder, step: int, **kwargs):
    folder = Path(folder)
    save_checkpoint(folder / f"last-{step:08d}.safetensors", **kwargs)
    for old in rolling_paths(folder)[KEEP_LAST:]:
        old.unlink(missing_ok=True)


def latest_checkpoint(folder, use: Optional[Callable[[Checkpoint], None]] = None) -> Optional[Checkpoint]:
    """The newest rolling checkpoint that reads and that ``use`` accepts (``use(ck)`` restores it).

    A file that does not read, or that ``use`` refuses with a CheckpointError, is skipped with a
    one-line warning for the previous one.
    """
    paths = rolling_paths(folder)
    for i, path in enumerate(paths):
        try:
            ck = Checkpoint(path)
            if use is not None:
                use(ck)
            return ck
        except CheckpointError as exc:
            tail = "using the previous checkpoint" if i + 1 < len(paths) else "no earlier checkpoint: starting afresh"
            warnings.warn(f"{exc}; {tail}", stacklevel=2)
    return None


# Installed checkpoint sources: an entry point named after its scheme (``zoo`` for ``zoo:NAME``)
# whose object, called with the part after the colon, returns the checkpoint file. The core
# finds them by group, so it never imports a source (the model zoo is one) by name.
CHECKPOINT_SOURCES = "socialpose.checkpoint_sources"
_SCHEME = re.compile(r"([A-Za-z][A-Za-z0-9_+-]+):(.*)", re.DOTALL)


def checkpoint_source(text: str) -> Optional[tuple[str, str]]:
    """(scheme, name) of a ``scheme:name`` checkpoint location; None for a path (one existing on
    disk, or a drive letter like ``C:``, is always a path)."""
    match = _SCHEME.fullmatch(text)
    if match is None or Path(text).exists():
        return None
    return match.group(1), match.group(2)


def resolve_source(scheme: str, name: str) -> Path:
    """The file an installed checkpoint source gives for ``scheme:name`` (CheckpointError: none
    is installed for the scheme, or it refuses the name)."""
    from importlib import metadata

    disabled = {n.strip() for n in os.environ.get("SOCIALPOSE_DISABLE_PLUGINS", "").split(",") if n.strip()}
    sources = {ep.name: ep for ep in metadata.entry_points(group=CHECKPOINT_SOURCES) if ep.name not in disabled}
    if scheme not in sources:
        have = ", ".join(f"{s}:" for s in sorted(sources)) or "none"
        raise CheckpointError(f"{scheme}:{name}: no installed plugin resolves {scheme}: checkpoints "
                              f"(entry-point group {CHECKPOINT_SOURCES}; installed: {have})")
    try:
        resolver = sources[scheme].load()
    except Exception as exc:
        raise CheckpointError(f"{scheme}:{name}: the {scheme}: checkpoint source does not load "
                              f"({checks.one_line(exc)})") from None
    found = resolver(name)
    if not isinstance(found, (str, os.PathLike)):
        raise CheckpointError(f"{scheme}:{name}: the {scheme}: source returned {type(found).__name__}, not a path")
    return Path(found)


def resolve_checkpoint_path(path) -> Path:
    """A checkpoint file, a model folder (its best checkpoint), or ``scheme:name`` of an installed
    checkpoint source (``zoo:vanilla_lstm-3d-bandai`` with the model zoo installed)."""
    source = checkpoint_source(str(path))
    path = resolve_source(*source) if source else Path(path)
    if path.is_dir():
        if (path / BEST).is_file():
            return path / BEST
        if (path / "checkpoints" / BEST).is_file():
            return path / "checkpoints" / BEST
        raise CheckpointError(f"{path}: folder holds no {BEST}")
    return path
