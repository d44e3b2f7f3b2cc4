"""The `socialpose` command line (typer). Heavy imports (torch, models, data) happen inside commands,
so `socialpose --help` stays fast; a user mistake prints one line and exits with status 2."""

from __future__ import annotations

import contextlib
import json
import os
import sys
import warnings
from pathlib import Path
from typing import List, Optional

import typer

app = typer.Typer(
    name="socialpose",
    help="Pose-aware pedestrian trajectory prediction (Social-Pose) with pluggable backbones.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)
datasets_app = typer.Typer(help="List, inspect and convert datasets.", no_args_is_help=False,
                           invoke_without_command=True, rich_markup_mode=None)
app.add_typer(datasets_app, name="datasets")

DEFAULT_BACKBONE = "vanilla_lstm"


def _user_error_types():
    from socialpose_core.datasets import DataError
    from socialpose_core.engine.checkpoint import CheckpointError
    from socialpose_core.engine.config import ConfigError
    from socialpose_core.engine.distributed import DistributedError
    from socialpose_core.engine.trainer import TrainingError
    from socialpose_core.plugins import PluginError
    from socialpose_core.scene import SceneError

    return (DataError, CheckpointError, ConfigError, DistributedError, TrainingError, PluginError, SceneError,
            FileNotFoundError)


def _warning_line(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr if file is None else file)


@contextlib.contextmanager
def user_errors():
    """Known mistakes and bad input become one line on stderr and exit status 2; a warning
    (e.g. a damaged checkpoint skipped under --resume) is one line too."""
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _warning_line
            yield
    except KeyboardInterrupt:
        typer.echo("interrupted; resume with --resume", err=True)
        raise typer.Exit(130)
    except Exception as exc:
        if isinstance(exc, _user_error_types()):
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2)
        raise


def _console():
    from rich.console import Console

    return Console()


def _progress_factory(console):
    """A rich progress bar per trained model on a terminal; nothing in logs (CI)."""
    if not console.is_terminal:
        return None
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    progress = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                        TextColumn("{task.fields[loss]}"), TimeRemainingColumn(), console=console, transient=True)

    def for_model(label):
        task = {}

        def update(step, total, logs):
            if not task:
                progress.start()
                task["id"] = progress.add_task(label, total=total, loss="")
            loss = next(iter(logs.values()), None)
            progress.update(task["id"], completed=step, loss=f"loss {loss:.4f}" if loss is not None else "")
            if step >= total:
                progress.stop()

        return update

    return for_model


def _overrides(pose_encoder, fusion, joints, epochs, max_steps, lr, batch_size, seed, checkpoint_every=None):
    from socialpose_core.engine.config import ConfigError
    from socialpose_core.pose_encoder import POSE_ENCODER_KINDS

    if checkpoint_every is not None and checkpoint_every < 1:
        raise ConfigError(f"--checkpoint-every {checkpoint_every}: expected a number of steps >= 1")
    out = {"epochs": epochs, "max_steps": max_steps, "lr": lr, "batch_size": batch_size, "seed": seed,
           "checkpoint_every": checkpoint_every}
    if pose_encoder:
        if pose_encoder not in POSE_ENCODER_KINDS:
            raise ConfigError(f"--pose-encoder {pose_encoder!r}: expected one of {', '.join(POSE_ENCODER_KINDS)}")
        out["pose_encoder"] = {"kind": pose_encoder}
    if fusion:
        out["fusion"] = fusion
    if joints:
        out["joints"] = [j.strip() for j in joints.split(",") if j.strip()]
    return out


def _child_argv(ctx) -> list[str]:
    """This command's options as a command line, without --nproc (what each launched rank runs)."""
    args = [ctx.info_name]
    for param in ctx.command.params:
        value = ctx.params.get(param.name)
        if getattr(param, "param_type_name", "") != "option" or param.name == "nproc" or value is None:
            continue
        if param.is_flag and param.secondary_opts:
            args.append(param.opts[0] if value else param.secondary_opts[0])
        elif param.multiple:
            for v in value:
                args += [param.opts[0], str(v)]
        else:
            args += [param.opts[0], str(value)]
    return args


def _launched(ctx, nproc: int) -> bool:
    """--nproc N > 1: run this command in N local ranks (as torchrun would) and exit with their status."""
    from socialpose_core.engine.config import ConfigError
    from socialpose_core.engine.distributed import launch

    if nproc < 1:
        raise ConfigError(f"--nproc {nproc}: expected a number of processes >= 1")
    if nproc == 1:
        return False
    status = launch(_child_argv(ctx), nproc)
    if status:
        raise typer.Exit(status)
    return True


@contextlib.contextmanager
def _process_group(runtime=None):
    """Join torchrun's (or --nproc's) process group for the command, when there is one (nccl when
    the runtime computes on CUDA, gloo on the CPU)."""
    from socialpose_core.engine import distributed

    distributed.init_from_env(None if runtime is None else runtime.device.type)
    try:
        yield distributed.is_main()
    finally:
        distributed.shutdown()


@contextlib.contextmanager
def _runtime(device, precision):
    """The command computes on --device at --precision (engine/device.py); a device this machine
    lacks is a user error (one line, exit 2)."""
    from socialpose_core.engine import device as devices

    with devices.use(devices.make_runtime(device, precision)) as runtime:
        yield runtime


def _check_pose(pose):
    from socialpose_core.batch import POSE_KINDS
    from socialpose_core.engine.config import ConfigError

    if pose not in POSE_KINDS:
        raise ConfigError(f"--pose {pose!r}: expected one of {', '.join(POSE_KINDS)}")


def _print_table(console, result):
    from rich.table import Table

    from socialpose_core.engine.run import table_rows

    header, rows = table_rows(result)
    table = Table(title=f"{next(iter(result.models.values())).config.backbone} on {result.dataset} ({result.protocol})")
    for h in header:
        table.add_column(h, justify="left" if h == "metric" else "right")
    for r in rows:
        table.add_row(*r)
    console.print(table)
    console.print(f"run folder: {result.folder}")


_PLUGIN = typer.Option(DEFAULT_BACKBONE, "--plugin", "--backbone", help="backbone name (or a plugin with one backbone)")
_POSE = typer.Option("3d", "--pose", help="none, 2d or 3d")
_DATA = typer.Option("synthetic", "--data", help="NAME[:PATH] of a registered dataset (see `socialpose datasets`)")
_DATA_OPT = typer.Option(None, "--data-opt", help="dataset option key=value (repeatable)")
_BUDGET = typer.Option("small", "--budget", help="smoke (seconds), tiny (~1 min), small (minutes), paper")
_NPROC = typer.Option(1, "--nproc", help="data-parallel processes on this machine (torch.distributed); "
                      "under torchrun leave it at 1")
_DEVICE = typer.Option("auto", "--device", help="auto (CUDA when available), cpu, cuda or cuda:N")
_PRECISION = typer.Option("32", "--precision", help="32, bf16 (autocast; CPU or CUDA) or fp16 (CUDA, with a "
                          "gradient scaler); the loss and the weights stay float32")
_CHECKPOINT_EVERY = typer.Option(None, "--checkpoint-every", help="optimiser steps between rolling checkpoints "
                                 "(also at each epoch's end; default 200)")


_NAME = typer.Option(None, help="run folder name under --out (default: from the options)")
_OUT = typer.Option(Path("runs"), help="where run folders go")
_SEED = typer.Option(0, help="seed of data sampling, initialisation and shuffling")
_EPOCHS = typer.Option(None, help="override the backbone's epochs")
_MAX_STEPS = typer.Option(None, help="override the budget's optimiser-step cap")
_LR = typer.Option(None, help="override the learning rate")
_BATCH_SIZE = typer.Option(None, help="override the batch size")
_POSE_ENCODER = typer.Option(None, help="transformer (default), joint_token or lstm")
_FUSION = typer.Option(None, help="concat (default) or another registered fusion")
_JOINTS = typer.Option(None, help="a joint subset name (e.g. arms_legs) or joint names, comma-separated")
_RESUME = typer.Option(False, help="continue the run in --name (without --name: the run of these options that "
                                   "wrote last, e.g. a killed -2 run) from its last intact checkpoint")


def _train_and_report(ctx, nproc, plugin, pose, data, data_opt, budget, name, out, resume, overrides, device="auto",
                      precision="32", **kwargs):
    """What run and train share: the checks, the --nproc launch, compare() and the results table."""
    from socialpose_core.datasets import parse_options
    from socialpose_core.engine import device as devices
    from socialpose_core.engine.run import compare

    _check_pose(pose)
    devices.make_runtime(device, precision)  # a device this machine lacks fails here, before any rank starts
    if _launched(ctx, nproc):
        return
    console = _console()
    with _runtime(device, precision) as runtime, _process_group(runtime) as main:
        result = compare(plugin, pose=pose, data=data, data_options=parse_options(data_opt), budget=budget, name=name,
                         root=out, resume=resume, say=console.print, progress=_progress_factory(console),
                         **kwargs, **overrides)
        if main:
            _print_table(console, result)


@app.command()
def run(
    ctx: typer.Context,
    plugin: str = _PLUGIN,
    pose: str = _POSE,
    data: str = _DATA,
    data_opt: Optional[List[str]] = _DATA_OPT,
    budget: str = _BUDGET,
    name: Optional[str] = _NAME,
    out: Path = _OUT,
    seed: int = _SEED,
    epochs: Optional[int] = _EPOCHS,
    max_steps: Optional[int] = _MAX_STEPS,
    lr: Optional[float] = _LR,
    batch_size: Optional[int] = _BATCH_SIZE,
    pose_encoder: Optional[str] = _POSE_ENCODER,
    fusion: Optional[str] = _FUSION,
    joints: Optional[str] = _JOINTS,
    resume: bool = _RESUME,
    checkpoint_every: Optional[int] = _CHECKPOINT_EVERY,
    nproc: int = _NPROC,
    device: str = _DEVICE,
    precision: str = _PRECISION,
):
    """Train a backbone with pose and without, test both on the same scenes and print the gain."""
    with user_errors():
        overrides = _overrides(pose_encoder, fusion, joints, epochs, max_steps, lr, batch_size, seed, checkpoint_every)
        _train_and_report(ctx, nproc, plugin, pose, data, data_opt, budget, name, out, resume, overrides,
                          device=device, precision=precision)


@app.command()
def train(
    ctx: typer.Context,
    plugin: str = _PLUGIN,
    pose: str = typer.Option("none", "--pose", help="none, 2d or 3d"),
    data: str = _DATA,
    data_opt: Optional[List[str]] = _DATA_OPT,
    budget: str = _BUDGET,
    name: Optional[str] = _NAME,
    out: Path = _OUT,
    seed: int = _SEED,
    epochs: Optional[int] = _EPOCHS,
    max_steps: Optional[int] = _MAX_STEPS,
    lr: Optional[float] = _LR,
    batch_size: Optional[int] = _BATCH_SIZE,
    pose_encoder: Optional[str] = _POSE_ENCODER,
    fusion: Optional[str] = _FUSION,
    joints: Optional[str] = _JOINTS,
    resume: bool = _RESUME,
    init_from: Optional[Path] = typer.Option(None, help="a trajectory-only checkpoint of the same backbone to start a pose model from"),
    checkpoint_every: Optional[int] = _CHECKPOINT_EVERY,
    nproc: int = _NPROC,
    device: str = _DEVICE,
    precision: str = _PRECISION,
):
    """Train one model (no trajectory-only comparison) and evaluate it on the test split.

    With --nproc N (or under torchrun) the global batch is split over N data-parallel processes;
    the result equals the single-process run's.
    """
    with user_errors():
        overrides = _overrides(pose_encoder, fusion, joints, epochs, max_steps, lr, batch_size, seed, checkpoint_every)
        _train_and_report(ctx, nproc, plugin, pose, data, data_opt, budget, name, out, resume, overrides,
                          baseline=False, init_from=str(init_from) if init_from else None, device=device,
                          precision=precision)


def _load_checkpoint(path):
    from socialpose_core.engine.checkpoint import Checkpoint, resolve_checkpoint_path

    ck = Checkpoint(resolve_checkpoint_path(path))
    config, model = ck.build_model()
    return ck, config, model


def _scenes_for(config, data, data_opt, split):
    from socialpose_core.datasets import parse_options
    from socialpose_core.engine.config import ConfigError
    from socialpose_core.engine.run import load_data
    from socialpose_core.engine.trainer import resolve_layout, split_scenes

    if split not in ("train", "val", "test"):
        raise ConfigError(f"--split {split!r}: expected train, val or test")
    if data:
        import attrs

        config = attrs.evolve(config, data=data, data_options=parse_options(data_opt))
    dataset = load_data(config.data, config.data_options)
    scenes = split_scenes(config, dataset)[split]
    resolve_layout(config, scenes)
    return config, scenes


@app.command()
def evaluate(
    checkpoint: Path = typer.Option(..., help="a checkpoint file, or a model folder (its best checkpoint)"),
    data: Optional[str] = typer.Option(None, help="evaluate on other data (default: the checkpoint's)"),
    data_opt: Optional[List[str]] = _DATA_OPT,
    split: str = typer.Option("test", help="train, val or test"),
    out: Optional[Path] = typer.Option(None, help="write the metrics as JSON here"),
    device: str = _DEVICE,
    precision: str = _PRECISION,
):
    """Evaluate a checkpoint; with its own data and split this reproduces the run's metrics.json."""
    with user_errors(), _runtime(device, precision) as runtime:
        from socialpose_core.engine.evaluate import evaluate as run_evaluation

        ck, config, model = _load_checkpoint(checkpoint)
        model = model.to(runtime.device)
        config, scenes = _scenes_for(config, data, data_opt, split)
        metrics = run_evaluation(model, config, scenes)
        text = json.dumps(metrics, indent=2, sort_keys=True)
        if out:
            out.write_text(text)
        typer.echo(text)


@app.command()
def predict(
    checkpoint: Path = typer.Option(..., help="a checkpoint file or model folder"),
    data: Optional[str] = typer.Option(None, help="NAME[:PATH] (default: the checkpoint's data)"),
    data_opt: Optional[List[str]] = _DATA_OPT,
    split: str = typer.Option("test", help="train, val or test"),
    out: Path = typer.Option(Path("predictions.ndjson"), help="one JSON object per scene"),
    device: str = _DEVICE,
    precision: str = _PRECISION,
):
    """Write predictions (original frame, every predicted agent, every mode with its probability)."""
    with user_errors(), _runtime(device, precision) as runtime:
        import torch

        from socialpose_core.engine.evaluate import predict_batches

        _, config, model = _load_checkpoint(checkpoint)
        model = model.to(runtime.device)
        config, scenes = _scenes_for(config, data, data_opt, split)
        count = 0
        with open(out, "w") as f:
            for batch, pred in predict_batches(model, config, scenes):
                probs = torch.softmax(pred.mode_logits, -1).cpu()  # one copy per batch, not one per agent
                traj, valid = pred.traj.cpu(), pred.pred_valid.cpu()
                for b, meta in enumerate(batch.meta):
                    agents = [
                        {"agent": n, "modes": traj[b, n].tolist(), "probabilities": probs[b, n].tolist()}
                        for n in range(batch.N) if valid[b, n]
                    ]
                    f.write(json.dumps({"scene_id": meta.scene_id, "dataset": meta.dataset, "agents": agents}) + "\n")
                    count += 1
        typer.echo(f"wrote {count} scenes to {out}")


@app.command()
def plugins():
    """List each plugin: distribution, version, backbones, datasets, metrics, hooks and load errors."""
    from socialpose_core.plugins import get_manager

    manager = get_manager()
    manager.backbones  # run the register_* hooks so the lists are filled
    for info in sorted(manager.plugins.values(), key=lambda i: i.name):
        dist = f"{info.distribution} {info.version}".strip() or "registered in-process"
        typer.echo(f"{info.name}  ({dist})")
        for label, values in (("backbones", info.backbones), ("datasets", info.datasets),
                              ("metrics", info.metrics), ("hooks", info.hooks)):
            if values:
                typer.echo(f"  {label}: {', '.join(values)}")
        if info.error:
            typer.echo(f"  error: {info.error}")


@datasets_app.callback()
def datasets(ctx: typer.Context):
    """Without a subcommand: list the registered datasets with their protocols and options."""
    if ctx.invoked_subcommand is not None:
        return
    from socialpose_core.plugins import get_manager

    for name, spec in sorted(get_manager().datasets.items()):
        where = f"--data {name}:PATH" if spec.needs_path else f"--data {name} (built in)"
        typer.echo(f"{name}  {spec.protocol.describe()}; pose: {', '.join(spec.pose) or 'none'}; {where}")
        if spec.description:
            typer.echo(f"  {spec.description}")
        if spec.options:
            typer.echo(f"  options: {', '.join(spec.options)}")


@datasets_app.command("show")
def datasets_show(
    spec: str = typer.Argument(..., help="NAME[:PATH]"),
    data_opt: Optional[List[str]] = _DATA_OPT,
    png: Optional[Path] = typer.Option(None, help="draw a few scenes to this PNG"),
):
    """Counts of a dataset (scenes, agents, frames, joints, types, classes) and a few scenes drawn."""
    with user_errors():
        from socialpose_core.datasets import DataError, parse_options
        from socialpose_core.engine.run import load_data

        try:
            from socialpose_core.datasets.tools import draw_scenes, summarise
        except ImportError:
            raise DataError("`datasets show` needs socialpose_core.datasets.tools, which is missing") from None

        dataset = load_data(spec, parse_options(data_opt))
        typer.echo(json.dumps(summarise(dataset), indent=2))
        if png:
            draw_scenes(dataset, png)
            typer.echo(f"drew scenes to {png}")


@datasets_app.command("convert")
def datasets_convert(
    src: str = typer.Argument(..., help="NAME[:PATH] of any readable dataset"),
    dest: Path = typer.Argument(..., help="output folder (train/ val/ test/ ndjson files)"),
    data_opt: Optional[List[str]] = _DATA_OPT,
):
    """Write any readable dataset as pose-extended Trajnet++ ndjson."""
    with user_errors():
        from socialpose_core.datasets import DataError, parse_options

        try:
            from socialpose_core.datasets.tools import convert
        except ImportError:
            raise DataError("conversion needs the trajnetpp reader, which is not installed") from None
        convert(src, parse_options(data_opt), dest)
        typer.echo(f"wrote {dest}")


def _register_builtin_commands():
    """Commands whose modules import nothing heavy at load time (checked by tests/test_cli.py)."""
    from socialpose_core.experiments.command import experiment
    from socialpose_core.navigation.command import navigate

    app.command("experiment")(experiment)
    app.command("navigate")(navigate)


def _register_plugin_commands():
    """Plugins add commands through register_commands; a failing one is reported, not fatal."""
    from socialpose_core.plugins import get_manager

    manager = get_manager()
    for name in list(manager.plugins):
        plugin = manager.pm.get_plugin(name)
        impl = getattr(plugin, "register_commands", None) if plugin is not None else None
        if impl is None:
            continue
        try:
            impl(app=app)
        except Exception as exc:
            manager.plugins[name].error = f"register_commands: {type(exc).__name__}: {exc}"


def main():
    # One torch thread unless the user says otherwise: these models are small, and on a busy
    # 2-core machine two spinning threads make training several times slower, not faster.
    # Set before torch is imported (lazily, inside the commands); --nproc children inherit it.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _register_builtin_commands()
    _register_plugin_commands()
    app()


if __name__ == "__main__":
    sys.exit(main())
