"""Training: one loop for every backbone, with budgets, seeds, checkpoints and resume.

Determinism: each epoch's shuffle comes from a generator seeded by (seed, epoch) and every step
reseeds torch with (seed, step), so a run resumed from a checkpoint takes exactly the steps an
uninterrupted one would.

Distributed (``engine/distributed.py``): under an initialised process group every rank walks the
same global batches and trains on its slice of each; gradients are averaged after every backward
pass; validation is sharded; only rank 0 writes checkpoints.

Device and precision (``engine/device.py``): the model and each batch live on the runtime's
device, the forward runs under its autocast and the loss is computed in float32 outside it (fp16
scales it with a GradScaler). On a GPU the loss reaches the host (progress, NaN check, the
ranks' mean) every ``sync_every`` steps and before each checkpoint, not after every step.
"""

from __future__ import annotations

import contextlib
import math
from pathlib import Path
from typing import Optional

import attrs
import torch

from socialpose_core.batch import augment_rotation, collate
from socialpose_core.backbone import Backbone
from socialpose_core.engine import device as devices
from socialpose_core.engine import distributed
from socialpose_core.engine import stopping
from socialpose_core.engine.checkpoint import (BEST, Checkpoint, latest_checkpoint, rolling_paths, save_checkpoint,
                                               save_rolling)
from socialpose_core.engine.config import NOT_TRAINING, ConfigError, TrainConfig
from socialpose_core.engine.logs import TrainingLog
from socialpose_core.engine.optim import Adam
from socialpose_core import pose_corruption
from socialpose_core.pose_encoder import PoseEncoderConfig


class TrainingError(RuntimeError):
    """Training cannot go on (NaN loss, incompatible resume); the message says why."""


def select_scenes(scenes: list, cap: Optional[int], seed: int) -> list:
    """At most ``cap`` scenes, a seeded sample kept in the dataset's order."""
    if cap is None or len(scenes) <= cap:
        return list(scenes)
    g = torch.Generator().manual_seed(seed)
    keep = torch.randperm(len(scenes), generator=g)[:cap].sort().values.tolist()
    return [scenes[i] for i in keep]


def split_scenes(config: TrainConfig, dataset) -> dict:
    """The train, val and test scenes of a budget's caps. Of several datasets (a DatasetUnion) the
    caps apply to each one, so its splits are each what it would give alone (under ``by_dataset``,
    by label); ``train`` follows the union's sampling rule, ``val`` and ``test`` concatenate."""
    parts = getattr(dataset, "parts", None)
    if parts is None:
        return {
            "train": select_scenes(dataset.train, config.max_train, config.seed),
            "val": select_scenes(dataset.val, config.max_val, config.seed + 1),
            "test": select_scenes(dataset.test, config.max_test, config.seed + 2),
        }
    by_dataset = {label: split_scenes(config, part) for label, part in parts.items()}
    out = {name: [s for split in by_dataset.values() for s in split[name]] for name in ("train", "val", "test")}
    if dataset.mix == "balanced":
        out["train"] = balanced(split["train"] for split in by_dataset.values())
    out["by_dataset"] = by_dataset
    return out


def balanced(splits) -> list:
    """Each list cycled to the length of the longest, concatenated: every dataset as many scenes per epoch."""
    splits = [s for s in splits if s]
    most = max((len(s) for s in splits), default=0)
    return [s[i % len(s)] for s in splits for i in range(most)]


def resolve_layout(config: TrainConfig, scenes: list) -> TrainConfig:
    """Fill in the protocol and the skeleton of the chosen pose kind from the data (and check them)."""
    if scenes:
        protocol = scenes[0].meta.protocol
        if config.obs_len and (config.obs_len, config.pred_len) != (protocol.obs_len, protocol.pred_len):
            raise ConfigError(f"the model is built for {config.obs_len} + {config.pred_len} steps, "
                              f"the data has {protocol.obs_len} + {protocol.pred_len}")
        config = attrs.evolve(config, obs_len=protocol.obs_len, pred_len=protocol.pred_len, fps=protocol.fps)
    if config.pose == "none":
        return attrs.evolve(config, skeleton=None)
    kinds = [k for k in ("3d", "2d") if scenes and scenes[0].has_pose(k)]
    if config.pose not in kinds:
        have = " and ".join(kinds) or "no"
        raise ConfigError(f"--pose {config.pose}: the data {config.data!r} has {have} pose")
    skeleton = getattr(scenes[0].meta, f"skeleton{config.pose}")
    if config.skeleton is not None and config.skeleton != skeleton:
        raise ConfigError(f"the model reads skeleton {config.skeleton!r}, the data has {skeleton!r}")
    resolved = attrs.evolve(config, skeleton=skeleton)
    joint_indices(resolved)
    return resolved


def joint_indices(config: TrainConfig) -> Optional[list[int]]:
    if config.pose == "none" or not config.joints:
        return None
    from socialpose_core.skeletons import get_skeleton

    try:
        return get_skeleton(config.skeleton).indices(list(config.joints) if len(config.joints) > 1 else config.joints[0])
    except KeyError as exc:
        raise ConfigError(f"--joints: {exc.args[0]}") from None


def config_joint_names(config: TrainConfig) -> Optional[list[str]]:
    """The names of the joints a config's batches carry (None: all of the skeleton's)."""
    from socialpose_core.skeletons import get_skeleton

    idx = joint_indices(config)
    if idx is None or config.skeleton is None:
        return None
    joints = get_skeleton(config.skeleton).joints
    return [joints[i] for i in idx]


def apply_pose_corruption(batch, config: TrainConfig):
    """``config.pose_corruption`` on a training batch (noisy-pose training); unchanged without it."""
    if not config.pose_corruption or batch.obs_pose is None:
        return batch
    return pose_corruption.apply(batch, config.pose_corruption, seed=config.seed, names=config_joint_names(config))


def make_model(config: TrainConfig):
    """The model a config describes, built through the plugins (``build_model`` hook)."""
    from socialpose_core.plugins import PluginError, get_manager
    from socialpose_core.skeletons import get_skeleton

    manager = get_manager()
    backbone = manager.backbone(config.backbone).from_dict(config.backbone_config)
    num_joints, coord_dim = 0, 0
    if config.pose != "none":
        indices = joint_indices(config)
        num_joints = len(indices) if indices else get_skeleton(config.skeleton).num_joints
        coord_dim = 3 if config.pose == "3d" else 2
    torch.manual_seed(config.seed)
    model = manager.hook.build_model(
        backbone=backbone, pose=config.pose, pose_encoder=PoseEncoderConfig(**config.pose_encoder),
        fusion=config.fusion, num_joints=num_joints, coord_dim=coord_dim,
        obs_len=config.obs_len or 9, pred_len=config.pred_len or 12,
    )
    if model is None:
        raise PluginError("no plugin builds models: the socialpose adapters are not installed or are disabled")
    return model


def make_batch(config: TrainConfig, scenes: list):
    return collate(scenes, pose=config.pose, rotate=config.normalise_heading, joints=joint_indices(config))


def iterate_batches(config: TrainConfig, scenes: list, batch_size: Optional[int] = None):
    size = batch_size or config.eval_batch_size
    for start in range(0, len(scenes), size):
        yield make_batch(config, scenes[start:start + size])


def describe_config(values: dict) -> str:
    """One phrase naming a configuration, for errors about mismatched checkpoints."""
    differing = ("backbone", "pose", "pose_encoder", "fusion", "joints", "budget", "seed", "backbone_config")
    parts = [f"{values.get('backbone')} with pose {values.get('pose')}"]
    parts += [f"{k}={values.get(k)}" for k in differing[2:] if values.get(k) not in (None, {}, [])]
    return ", ".join(parts)


def warm_start(model, config: TrainConfig):
    """Start a pose model from a trajectory-only checkpoint of the same backbone (``--init-from``)."""
    from socialpose_core.engine.checkpoint import Checkpoint, resolve_checkpoint_path
    from socialpose_core.plugins import get_manager

    ck = Checkpoint(resolve_checkpoint_path(config.init_from))
    ck.build_model()  # its config checked and its model built once, bounded by the weights it stores
    source = ck.config
    if source.get("backbone") != config.backbone or source.get("pose") != "none" or config.pose == "none":
        raise ConfigError(f"--init-from {config.init_from}: it holds {describe_config(source)}; a warm start loads a "
                          f"trajectory-only checkpoint of the same backbone into a pose model, this run is "
                          f"{describe_config(config.to_dict())}")
    if source.get("backbone_config") != config.backbone_config:
        raise ConfigError(f"--init-from {config.init_from}: backbone settings {source.get('backbone_config')} "
                          f"differ from this run's {config.backbone_config}")
    if not get_manager().hook.warm_start(model=model, state=ck.model_state(), source_config=source):
        raise ConfigError(f"--init-from: no plugin can warm-start {config.backbone} (the adapters implement warm_start)")


def _snapshot(model, optimizers, schedulers) -> tuple:
    import copy

    return copy.deepcopy((model.state_dict(), [o.state_dict() for o in optimizers], [s.state_dict() for s in schedulers]))


def _load_snapshot(snapshot, model, optimizers, schedulers):
    weights, optimizer_states, scheduler_states = snapshot
    model.load_state_dict(weights)
    for o, state in zip(optimizers, optimizer_states):
        o.load_state_dict(state)
    for s, state in zip(schedulers, scheduler_states):
        s.load_state_dict(state)


def _training_fields(values: dict) -> dict:
    """The fields of a config that decide its training; one saved before a field existed has its default."""
    defaults = {f.name: f.default for f in attrs.fields(TrainConfig)
                if f.default is not attrs.NOTHING and not isinstance(f.default, attrs.Factory)}
    return {k: v for k, v in {**defaults, **values}.items() if k not in NOT_TRAINING}


def _check_resumable(ck, config: TrainConfig):
    """A checkpoint that ``--resume`` may continue: this run's configuration, its position readable.

    A config that is not a valid one is bad metadata (a CheckpointError: the previous checkpoint is
    tried); a valid but different one means other options (a TrainingError).
    """
    ck.resume_state()
    now, saved = _training_fields(config.to_dict()), _training_fields(ck.config)
    if saved == now:
        return
    ck.train_config()
    diff = ", ".join(f"{k} {saved.get(k)!r} vs {now.get(k)!r}" for k in sorted(set(now) | set(saved), key=str)
                     if saved.get(k) != now.get(k))
    raise TrainingError(f"--resume: {ck.path} holds {describe_config(ck.config)}, a different configuration "
                        f"from this run ({diff}); start a new run or resume with the same options")


def _average_logs(logs: dict, weight: float, dist) -> dict:
    """A ``training_step``'s logged values as global-batch means (weighted like the gradients)."""
    keys = sorted(logs)
    sums = distributed.all_reduce_sum([float(logs[k]) * weight for k in keys] + [weight], dist)
    return {k: (v / sums[-1] if sums[-1] else 0.0) for k, v in zip(keys, sums)}


@attrs.define
class TrainResult:
    model: object
    config: TrainConfig
    best_path: Path
    history: list
    steps: int
    stopped_by: str = ""  # stopping.STOPPED_BY: patience, steps, time or epochs
    seconds: float = 0.0  # wall-clock time spent training, over every resume
    best_step: Optional[int] = None
    best_val: Optional[float] = None


def _generator(*seeds: int) -> torch.Generator:
    return torch.Generator().manual_seed(hash(seeds) & 0x7FFFFFFF)


def make_optimizers(model, config: TrainConfig) -> tuple[list, list]:
    """The backbone's optimisers (Adam by default) and a StepLR scheduler for each."""
    params = [p for p in model.parameters() if p.requires_grad]
    optimizers = (model.backbone.configure_optimizers(model, config.lr, config.weight_decay) or
                  [Adam(params, lr=config.lr, weight_decay=config.weight_decay)]) if params else []
    return optimizers, [torch.optim.lr_scheduler.StepLR(o, config.lr_step, config.lr_gamma) for o in optimizers]


def warmup_factor(step: int, warmup_steps: int) -> float:
    """The learning rate's share at optimiser step ``step`` (0-based): rising linearly over the
    first ``warmup_steps`` steps, then 1."""
    return min(1.0, (step + 1) / warmup_steps) if warmup_steps else 1.0


@contextlib.contextmanager
def warmed_up(optimizers, factor: float):
    """Every parameter group's learning rate times ``factor`` for one optimiser step, then back: the
    per-epoch scheduler keeps reading and writing the undamped rate."""
    if factor >= 1.0:
        yield
        return
    rates = [[g["lr"] for g in o.param_groups] for o in optimizers]
    for o in optimizers:
        for g in o.param_groups:
            g["lr"] *= factor
    try:
        yield
    finally:
        for o, lrs in zip(optimizers, rates):
            for g, lr in zip(o.param_groups, lrs):
                g["lr"] = lr


def train(config: TrainConfig, scenes: dict[str, list], out_dir, resume: bool = False, progress=None,
          clock=None) -> TrainResult:
    """Train one model on ``scenes`` (train/val splits) and keep its checkpoints in ``out_dir``.

    ``progress(step, total, logs)`` is called after every step when given. It stops at the first of
    the step cap, the epochs, ``config.patience`` validations without a better val ADE and
    ``config.max_seconds`` of wall-clock time measured by ``clock`` (default ``time.monotonic``).
    It computes with denormals flushed (``device.denormals_flushed``).
    """
    with devices.denormals_flushed():
        return _train(config, scenes, out_dir, resume, progress, clock)


def _train(config: TrainConfig, scenes: dict[str, list], out_dir, resume, progress, clock) -> TrainResult:
    from socialpose_core.engine.evaluate import per_scene_metrics

    dist = distributed.current()
    runtime = devices.current()
    main = dist is None or dist.is_main
    out_dir = Path(out_dir)
    ckdir = out_dir / "checkpoints"
    config = resolve_layout(config, scenes["train"])
    model = make_model(config).to(runtime.device)
    backbone = model.backbone
    own_step = type(backbone).training_step is not Backbone.training_step
    if own_step and runtime.precision == "fp16":
        raise devices.DeviceError(f"--precision fp16: {config.backbone} takes its own optimiser steps, which a "
                                  "gradient scaler cannot reach; use bf16 or 32")
    scaler = runtime.scaler()
    params = [p for p in model.parameters() if p.requires_grad]
    optimizers, schedulers = make_optimizers(model, config)
    train_scenes = scenes["train"]
    per_epoch = math.ceil(len(train_scenes) / config.batch_size)
    total = 0 if not params else per_epoch * config.epochs
    if config.max_steps is not None:
        total = min(total, config.max_steps)
    state = stopping.new_position()
    if config.init_from:
        warm_start(model, config)

    ck = None
    if resume:
        fresh = _snapshot(model, optimizers, schedulers) if rolling_paths(ckdir) else None

        def use(ck):
            _check_resumable(ck, config)
            stopping.check_position(ck.train_state, ck.error)
            ck.restore(model, optimizers, schedulers, config=config.to_dict())

        ck = latest_checkpoint(ckdir, use=use)
        if ck is not None:
            state = stopping.check_position(ck.resume_state(), ck.error)
        elif fresh is not None:  # every checkpoint refused: start as a new run, whatever a refusal left loaded
            _load_snapshot(fresh, model, optimizers, schedulers)
        if main:  # what a killed writer left behind
            for stale in ckdir.glob(".tmp-*"):
                stale.unlink(missing_ok=True)
    sync = None
    if dist is not None:
        if distributed.on_main(lambda: state["step"], dist) != state["step"]:
            raise TrainingError(f"--resume: the ranks found different checkpoints in {ckdir}; "
                                "every rank must see the same run folder")
        distributed.broadcast_params(model, dist)
        sync = distributed.GradientSync(params, dist)

    watch = stopping.Stopwatch(state["seconds"], clock)
    log = TrainingLog(out_dir, resume_step=state["step"] if ck is not None else None, log=config.log, enabled=main)
    val_scenes = scenes["val"] or train_scenes[: config.eval_batch_size]
    interval = stopping.validation_interval(config, len(val_scenes))

    def save(kind: str):
        state["seconds"] = watch.elapsed()
        if not main:
            return
        kwargs = dict(model=model, config=config.to_dict(), train_state=state, optimizers=optimizers, schedulers=schedulers)
        if kind == "best":
            save_checkpoint(ckdir / BEST, **kwargs)
        else:
            save_rolling(ckdir, state["step"], **kwargs)

    def validate():
        from socialpose_core.metrics import primary_ade

        val = distributed.shard(val_scenes, dist)
        ade = per_scene_metrics(model, config, val, {"ade": primary_ade})[0]["ade"] if val else torch.zeros(0)
        ok = ~torch.isnan(ade)
        total, count = distributed.all_reduce_sum([float(ade[ok].sum()), float(ok.sum())], dist)
        value = total / count if count else math.inf
        state["validated_at"] = state["step"]
        state["history"].append({"epoch": state["epoch"], "step": state["step"], "val_ade": value})
        improved = stopping.record_validation(state, value, config.patience)
        log.validation({**state["history"][-1], "best_val_ade": state["best_val"], "stale": state["stale"],
                        "seconds": round(watch.elapsed(), 3)})
        if improved:
            save("best")

    def out_of_time() -> bool:
        if config.max_seconds is None:
            return False
        return distributed.on_main(lambda: watch.elapsed() >= config.max_seconds, dist)  # one decision for all ranks

    pending = {"loss": None, "weight": None, "bad": None, "logs": None}  # the steps since the last host read

    def read_losses():
        """The loss of the last step on the host (the ranks' weighted mean), after a NaN check of
        every step since the last read; None when no step is pending."""
        if pending["loss"] is None:
            return pending["logs"]
        loss, bad = pending["loss"], pending["bad"]
        if sync is not None:
            loss_sum, weight, bad_count = distributed.all_reduce_sum(
                [float(loss) * pending["weight"], pending["weight"], float(bad)], dist)
            loss_value = loss_sum / weight if weight else 0.0
            bad = bad_count > 0
        else:
            loss_value, bad = float(loss), bool(bad)
        pending.update(loss=None, bad=None)
        if bad or not math.isfinite(loss_value):
            raise TrainingError(f"the loss of {config.backbone} became {loss_value if not math.isfinite(loss_value) else 'nan'} "
                                f"at or before step {state['step'] - 1}; lower the learning rate or check the data")
        pending["logs"] = {"loss": loss_value}
        return pending["logs"]

    while state["step"] < total and state["stopped_by"] is None:
        order = torch.randperm(len(train_scenes), generator=_generator(config.seed, state["epoch"])).tolist()
        for b in range(state["batch"], per_epoch):
            if state["step"] >= total or state["stopped_by"] is not None:
                break
            chosen = order[b * config.batch_size:(b + 1) * config.batch_size]
            mine = distributed.shard(chosen, dist)
            empty = not mine  # fewer scenes than ranks: this rank steps on one of them with weight 0
            batch = make_batch(config, [train_scenes[i] for i in (mine or chosen[:1])])
            batch = apply_pose_corruption(batch, config)  # noisy-pose training; unchanged without pose_corruption
            if config.augment_rotation:
                batch = augment_rotation(batch, _generator(config.seed, state["step"], 1))
            batch = runtime.batch(batch)
            torch.manual_seed(hash((config.seed, state["step"], 2)) & 0x7FFFFFFF)
            model.train()
            if sync is not None:
                sync.weight = 0.0 if empty else distributed.loss_weight(batch, None, backbone if own_step else None)
            logs = None
            warmup = warmup_factor(state["step"], config.warmup_steps)
            if own_step:
                with runtime.autocast(), warmed_up(optimizers, warmup):
                    logs = backbone.training_step(model, batch, optimizers, state["step"])
                if logs is not None and sync is not None:
                    logs = _average_logs(logs, sync.weight, dist)
            if logs is None:
                with runtime.autocast():
                    prediction = model(batch)
                prediction = devices.as_float32(prediction)
                loss = backbone.loss(prediction, batch).float()  # float32, outside autocast
                if sync is not None:
                    sync.weight = 0.0 if empty else distributed.loss_weight(batch, prediction, backbone)
                for o in optimizers:
                    o.zero_grad(set_to_none=True)
                (scaler.scale(loss) if scaler is not None else loss).backward()
                if scaler is not None:
                    for o in optimizers:
                        scaler.unscale_(o)
                if config.grad_clip:
                    torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
                with warmed_up(optimizers, warmup):
                    for o in optimizers:
                        if scaler is not None:
                            scaler.step(o)
                        else:
                            o.step()
                if scaler is not None:
                    scaler.update()
                finite = torch.isfinite(loss.detach())
                pending["bad"] = ~finite if pending["bad"] is None else pending["bad"] | ~finite
                pending["loss"], pending["weight"] = loss.detach(), (sync.weight if sync is not None else 1.0)
            else:
                pending["logs"] = logs
            state["step"] += 1
            state["batch"] = b + 1
            log.trained(len(chosen))
            validating = interval is not None and state["step"] % interval == 0
            if out_of_time() and state["stopped_by"] is None:
                state["stopped_by"] = "time"
            checkpointing = ((state["step"] % config.checkpoint_every == 0 or validating or state["stopped_by"])
                             and state["batch"] < per_epoch)
            if state["step"] % runtime.sync_every == 0 or state["step"] >= total or checkpointing or validating:
                logs = read_losses()
                log.step(state["step"], state["epoch"], logs,
                         optimizers[0].param_groups[0]["lr"] * warmup if optimizers else None)
                if progress and main:
                    progress(state["step"], total, logs)
            if validating:
                validate()
            if checkpointing:
                save("last")
        if state["batch"] >= per_epoch:
            state["epoch"] += 1
            state["batch"] = 0
            read_losses()  # no checkpoint of a run whose loss is already NaN
            if config.lr_decays is None or state["epoch"] <= config.lr_step * config.lr_decays:
                for s in schedulers:
                    s.step()
            if interval is None:
                validate()
            save("last")
    finished = state["stopped_by"] is not None  # a finished run resumed: nothing to add
    if not finished:
        state["stopped_by"] = stopping.cap_reached(config, per_epoch * config.epochs)
    if state["validated_at"] != state["step"] or distributed.on_main(lambda: not (ckdir / BEST).is_file(), dist):
        validate()
        save("last")
    elif not finished:
        save("last")  # the last checkpoint says what ended the run
    log.close()
    if sync is not None:
        sync.remove()
    if main:  # the other ranks keep their (equal) last weights: the run folder may be rank 0's alone
        Checkpoint(ckdir / BEST).restore(model, config=config.to_dict())
    model.eval()
    return TrainResult(model=model, config=config, best_path=ckdir / BEST, history=state["history"], steps=state["step"],
                       stopped_by=state["stopped_by"], seconds=state["seconds"], best_step=state["best_step"],
                       best_val=state["best_val"])
