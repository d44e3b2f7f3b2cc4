"""The resolved configuration of one trained model, saved with the run and in every checkpoint."""

from __future__ import annotations

import json
import math
from typing import Optional

import attrs

from socialpose_core.batch import POSE_KINDS
from socialpose_core.engine.budgets import BUDGETS, SMOKE_POSE_ENCODER, get_budget


# Extra training logs beside steps.csv and validation.jsonl (engine/logs.py).
LOG_KINDS = ("tensorboard",)
# Fields that change what a run writes, not what it trains: a resume may change them.
NOT_TRAINING = ("log",)


class ConfigError(ValueError):
    """A bad option; the message names it and what was expected."""


@attrs.define
class TrainConfig:
    backbone: str
    backbone_config: dict = attrs.field(factory=dict)
    pose: str = "none"
    pose_encoder: dict = attrs.field(factory=dict)  # PoseEncoderConfig fields
    fusion: str = "concat"
    joints: Optional[list] = None  # joint names or a named subset; None: all joints
    skeleton: Optional[str] = None  # the pose layout, filled in from the data when training starts
    obs_len: int = 0  # the data's protocol, filled in from the data when training starts
    pred_len: int = 0
    fps: float = 0.0
    data: str = "synthetic"
    data_options: dict = attrs.field(factory=dict)
    budget: str = "small"
    seed: int = 0
    epochs: int = 0
    max_steps: Optional[int] = None
    max_train: Optional[int] = None
    max_val: Optional[int] = None
    max_test: Optional[int] = None
    lr: float = 1e-3
    lr_step: int = 10
    lr_gamma: float = 0.5
    lr_decays: Optional[int] = None  # the rate stays after this many decays; None: it keeps decaying
    batch_size: int = 32
    eval_batch_size: int = 64
    weight_decay: float = 0.0
    grad_clip: Optional[float] = 1.0
    warmup_steps: int = 0  # optimiser steps of linear learning-rate warm-up (engine/trainer.py)
    normalise_heading: bool = True  # rotate each scene so the primary's last heading is +x
    augment_rotation: bool = False  # random rotation of whole scenes during training
    checkpoint_every: int = 200  # optimiser steps between rolling checkpoints (also each epoch end)
    init_from: Optional[str] = None  # a trajectory-only checkpoint to start a pose model from (warm start)
    pose_corruption: Optional[dict] = None  # corrupt training pose (pose_corruption.py), e.g. noisy-pose training
    patience: Optional[int] = None  # stop after this many validations without a better val ADE; None: never
    val_every: Optional[int] = None  # optimiser steps between validations; None: each epoch's end (sized under patience)
    max_seconds: Optional[float] = None  # wall-clock cap on training (resumes count on); None: none
    log: Optional[str] = None  # "tensorboard": TensorBoard event files too (engine/logs.py)

    def to_dict(self) -> dict:
        return attrs.asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "TrainConfig":
        """A config from JSON values, each field's type and range checked (a ConfigError names the field)."""
        if not isinstance(values, dict):
            raise ConfigError(f"config: expected a JSON object, got {type(values).__name__}")
        names = {f.name for f in attrs.fields(cls)}
        unknown = sorted(set(values) - names, key=str)
        if unknown:
            raise ConfigError(f"config: unknown field {unknown[0]!r}")
        if "backbone" not in values:
            raise ConfigError("config field 'backbone' is missing")
        for name, value in values.items():
            problem = _FIELDS[name](value)
            if problem:
                raise ConfigError(f"config field {name!r}: expected {problem}, got {short_repr(value)}")
        check_pose_encoder(values.get("pose_encoder", {}))
        return cls(**values)

    def dumps(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


# The longest protocol a config may describe (observed or predicted steps); far beyond any dataset's.
MAX_STEPS = 10_000


def short_repr(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def is_finite_number(value) -> bool:
    """A finite float, or an integer a float holds (10**400 is JSON, but no setting)."""
    if isinstance(value, float):
        return math.isfinite(value)
    return _is_int(value) and abs(value) < 2**63


def _integer(low: int, high: Optional[int] = None, optional: bool = False):
    text = f"an integer >= {low}" + (f" and <= {high}" if high is not None else "") + (" or null" if optional else "")

    def check(value):
        if value is None and optional:
            return None
        ok = _is_int(value) and low <= value <= (2**63 - 1 if high is None else high)
        return None if ok else text
    return check


def _number(low: float, optional: bool = False, above: bool = False):
    bound = "" if low == -math.inf else f" {'>' if above else '>='} {low:g}"
    text = f"a finite number{bound}" + (" or null" if optional else "")

    def check(value):
        if value is None and optional:
            return None
        ok = is_finite_number(value) and (value > low if above else value >= low)
        return None if ok else text
    return check


def _string(choices=(), optional: bool = False):
    text = (f"one of {', '.join(choices)}" if choices else "a non-empty string") + (" or null" if optional else "")

    def check(value):
        if value is None and optional:
            return None
        ok = isinstance(value, str) and bool(value) and (not choices or value in choices)
        return None if ok else text
    return check


def _boolean(value):
    return None if isinstance(value, bool) else "true or false"


def _object(optional: bool = False):
    def check(value):
        if value is None and optional:
            return None
        if isinstance(value, dict) and all(isinstance(k, str) for k in value):
            return None
        return "a JSON object" + (" or null" if optional else "")
    return check


def _data_options(value):
    if _object()(value) is None and all(v is None or isinstance(v, (str, bool, int, float)) for v in value.values()):
        return None
    return "a JSON object of strings and numbers"


def _joints(value):
    if value is None or (isinstance(value, list) and value and all(isinstance(j, str) and j for j in value)):
        return None
    return "a non-empty list of joint or subset names, or null"


_FIELDS = {
    "backbone": _string(),
    "backbone_config": _object(),
    "pose": _string(POSE_KINDS),
    "pose_encoder": _object(),
    "fusion": _string(),
    "joints": _joints,
    "skeleton": _string(optional=True),
    "obs_len": _integer(0, MAX_STEPS),
    "pred_len": _integer(0, MAX_STEPS),
    "fps": _number(0),
    "data": _string(),
    "data_options": _data_options,
    "budget": _string(tuple(BUDGETS)),
    "seed": _integer(0, 2**32 - 1),
    "epochs": _integer(0),
    "max_steps": _integer(0, optional=True),
    "max_train": _integer(0, optional=True),
    "max_val": _integer(0, optional=True),
    "max_test": _integer(0, optional=True),
    "lr": _number(0),
    "lr_step": _integer(1),
    "lr_gamma": _number(0, above=True),
    "lr_decays": _integer(0, optional=True),
    "batch_size": _integer(1),
    "eval_batch_size": _integer(1),
    "weight_decay": _number(0),
    "grad_clip": _number(0, optional=True),
    "warmup_steps": _integer(0),
    "normalise_heading": _boolean,
    "augment_rotation": _boolean,
    "checkpoint_every": _integer(1),
    "init_from": _string(optional=True),
    "pose_corruption": _object(optional=True),
    "patience": _integer(1, optional=True),
    "val_every": _integer(1, optional=True),
    "max_seconds": _number(0, optional=True, above=True),
    "log": _string(LOG_KINDS, optional=True),
}


def check_pose_encoder(values: dict):
    """The pose-encoder settings of a config: known fields, their types and ranges."""
    from socialpose_core.pose_encoder import MISSING_FRAME_MODES, POSE_ENCODER_KINDS, PoseEncoderConfig

    known = {f.name for f in attrs.fields(PoseEncoderConfig)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"config field 'pose_encoder': unknown setting {unknown[0]!r}; it has {', '.join(sorted(known))}")
    checks = {"kind": _string(POSE_ENCODER_KINDS), "d_pose": _integer(1), "layers": _integer(1),
              "heads": _integer(1), "ff_mult": _integer(1), "dropout": _number(0),
              "missing_frame": _string(MISSING_FRAME_MODES)}
    for name, value in values.items():
        problem = checks[name](value)
        if not problem and name == "dropout" and value >= 1:
            problem = "a number >= 0 and < 1"
        if problem:
            raise ConfigError(f"config field 'pose_encoder.{name}': expected {problem}, got {short_repr(value)}")
    merged = {**attrs.asdict(PoseEncoderConfig()), **values}
    if merged["d_pose"] % merged["heads"]:
        raise ConfigError(f"config field 'pose_encoder': width d_pose={merged['d_pose']} is not divisible by "
                          f"its heads={merged['heads']}")


def check_components(config: TrainConfig, trained: bool = False, max_width: Optional[int] = None):
    """What the plugins must agree to: a registered backbone, its settings (type and range), a
    known skeleton and joints it has. ``trained``: the config of a trained model (a checkpoint's),
    whose skeleton is filled in; ``max_width`` bounds every integer setting (widths, counts)."""
    from socialpose_core.plugins import PluginError, get_manager
    from socialpose_core.skeletons import get_skeleton

    try:
        cls = get_manager().backbone(config.backbone)
    except PluginError as exc:
        raise ConfigError(f"config field 'backbone': {exc}") from None
    check_backbone_config(cls, config.backbone_config, max_width)
    if max_width is not None:
        for name, value in config.pose_encoder.items():
            if _is_int(value) and value > max_width:
                raise ConfigError(f"config field 'pose_encoder.{name}': expected an integer <= {max_width} "
                                  f"(the largest stored dimension), got {short_repr(value)}")
    if config.pose == "none":
        return
    if config.skeleton is None and not trained:
        return
    try:
        skeleton = get_skeleton(config.skeleton)
    except KeyError as exc:
        raise ConfigError(f"config field 'skeleton': {exc.args[0]}") from None
    if config.joints:
        try:
            skeleton.indices(list(config.joints) if len(config.joints) > 1 else config.joints[0])
        except KeyError as exc:
            raise ConfigError(f"config field 'joints': {exc.args[0]}") from None


def check_backbone_config(cls, values: dict, max_width: Optional[int] = None):
    """A backbone's settings: known names, each of its default's kind (bool, integer >= 0, finite
    number, string), integers at most ``max_width``; then the backbone's own validators."""
    fields = {f.name: f for f in attrs.fields(cls.Config)}
    for name, value in values.items():
        if name not in fields:
            raise ConfigError(f"config field 'backbone_config': {cls.name} has no setting {name!r}; "
                              f"it has {', '.join(sorted(fields)) or 'none'}")
        default = fields[name].default
        if isinstance(default, bool):
            problem = _boolean(value)
        elif _is_int(default):
            problem = _integer(0, max_width)(value)
        elif isinstance(default, float):
            problem = _number(-math.inf)(value)
        elif isinstance(default, str):
            problem = None if isinstance(value, str) else "a string"
        else:
            problem = None if value is None or isinstance(value, (str, bool, int, float, list)) else "a JSON value"
        if problem:
            raise ConfigError(f"config field 'backbone_config.{name}': expected {problem}, got {short_repr(value)}")
    try:
        cls.from_dict(values)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"config field 'backbone_config': {exc}") from None


def resolve_config(backbone_cls, pose: str = "none", budget: str = "small", gpu: Optional[bool] = None,
                   **overrides) -> TrainConfig:
    """A TrainConfig from a backbone's defaults, the budget's caps and explicit overrides.

    ``gpu`` (default: whether the runtime computes on CUDA, ``engine/device.py``) picks the
    backbone's ``gpu_batch_size`` where it declares one; an explicit ``batch_size`` still wins."""
    if pose not in POSE_KINDS:
        raise ConfigError(f"--pose {pose!r}: expected one of {', '.join(POSE_KINDS)}")
    try:
        b = get_budget(budget)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    d = backbone_cls.train_defaults
    if gpu is None:
        from socialpose_core.engine.device import current

        gpu = current().on_cuda
    batch_size = d.gpu_batch_size if gpu and d.gpu_batch_size else d.batch_size
    values = dict(
        backbone=backbone_cls.name, pose=pose, budget=budget,
        epochs=d.epochs, lr=d.lr, lr_step=d.lr_step, lr_gamma=d.lr_gamma, lr_decays=d.lr_decays,
        batch_size=batch_size, weight_decay=d.weight_decay, grad_clip=d.grad_clip, warmup_steps=d.warmup_steps,
        max_steps=b.max_steps, max_train=b.max_train, max_val=b.max_val, max_test=b.max_test,
        patience=b.patience, max_seconds=b.max_seconds,
    )
    if b.epochs is not None:
        values["epochs"] = b.epochs
    if b.shrink:
        values["backbone_config"] = dict(backbone_cls.smoke_config)
        values["pose_encoder"] = dict(SMOKE_POSE_ENCODER)
        values["batch_size"] = min(batch_size, 8)
        values["eval_batch_size"] = 8
    for key, value in overrides.items():
        if value is None:
            continue
        if key in ("backbone_config", "pose_encoder"):
            values[key] = {**values.get(key, {}), **value}
        else:
            values[key] = value
    return TrainConfig.from_dict(values)
