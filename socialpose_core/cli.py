"""The `socialpose` command line (typer). Heavy imports (torch, models, data) happen inside commands,
so `socialpose --help` stays fast; a user mistake prints one line and exits with status 2."""

from __future__ import annotations

import contextlib
import functools
import inspect
import json
import os
import sys
from pathlib import Path
from typing import List, Optional

import typer

from socialpose_core.cli_support import (
    CONFIG,
    DATA_LIST,
    DATA_OPT,
    DEVICE,
    PRECISION,
    PRINT_CONFIG,
    SEED,
    config_options,
    data_options,
    runtime,
    user_errors,
)
from socialpose_core.engine.budgets import budget_help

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

    running = set()  # the labels whose bar is not full (two models may train at once)

    def for_model(label):
        task = {}

        def update(step, total, logs):
            if not task:
                progress.start()
                task["id"] = progress.add_task(label, total=total, loss="")
                running.add(label)
            loss = next(iter(logs.values()), None)
            progress.update(task["id"], completed=step, loss=f"loss {loss:.4f}" if loss is not None else "")
            if step >= total:
                running.discard(label)
                if not running:
                    progress.stop()

        return update

    return for_model


def _child_argv(ctx) -> list[str]:
    """This command's options as a command line, without --nproc (what each launched rank runs)."""
    args = [ctx.info_name]
    for param in ctx.command.params:
        value = ctx.params.get(param.name)
        if getattr(param, "param_type_name", "") != "option" or param.name == "nproc" or value is None:
            continue
        if param.name == "print_config":
            continue
        if param.is_flag and param.secondary_opts:
            args.append(param.opts[0] if value else param.secondary_opts[0])
        elif param.is_flag:
            args += [param.opts[0]] if value else []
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
def _process_group(active=None):
    """Join torchrun's (or --nproc's) process group for the command, when there is one (nccl when
    the active runtime computes on CUDA, gloo on the CPU)."""
    from socialpose_core.engine import distributed

    distributed.init_from_env(None if active is None else active.device.type)
    try:
        yield distributed.is_main()
    finally:
        distributed.shutdown()


def _check_pose(pose):
    from socialpose_core.batch import POSE_KINDS
    from socialpose_core.engine.config import ConfigError

    if pose not in POSE_KINDS:
        raise ConfigError(f"--pose {pose!r}: expected one of {', '.join(POSE_KINDS)}")


def _print_table(console, result):
    from rich.table import Table

    from socialpose_core.engine.report import dataset_table, table_rows

    header, rows = table_rows(result)
    table = Table(title=f"{next(iter(result.models.values())).config.backbone} on {result.dataset} ({result.protocol})")
    for h in header:
        table.add_column(h, justify="left" if h == "metric" else "right")
    for r in rows:
        table.add_row(*r)
    console.print(table)
    per_dataset = dataset_table(result)
    if per_dataset:
        table = Table(title="each test split alone")
        for h in per_dataset[0]:
            table.add_column(h, justify="left" if h == "dataset" else "right", no_wrap=h == "dataset")
        for r in per_dataset[1]:
            table.add_row(*r)
        console.print(table)
    console.print(f"run folder: {result.folder}")


# -- run and train: one option list ----------------------------------------------------------------

_RESUME_HELP = ("continue the run in --name (without --name: the run of these options that wrote last, e.g. a "
                "killed -2 run) from its last intact checkpoint")

# (parameter, type, typer option) of every option run and train share, in --help order. --pose's
# default differs (run compares with a 3D-pose model, train trains one model); only train has --init-from.
TRAINING_OPTIONS = (
    ("config", Optional[Path], CONFIG),
    ("print_config", bool, PRINT_CONFIG),
    ("plugin", str, typer.Option(DEFAULT_BACKBONE, "--plugin", "--backbone",
                                 help="backbone name (or a plugin with one backbone)")),
    ("pose", str, None),
    ("data", List[str], DATA_LIST),
    ("data_opt", Optional[List[str]], DATA_OPT),
    ("budget", str, typer.Option("small", "--budget", help=budget_help())),
    ("name", Optional[str], typer.Option(None, help="run folder name under --out (default: from the options)")),
    ("out", Path, typer.Option(Path("runs"), help="where run folders go")),
    ("seed", int, SEED),
    ("epochs", Optional[int], typer.Option(None, help="override the backbone's epochs")),
    ("max_steps", Optional[int], typer.Option(None, help="override the budget's optimiser-step cap")),
    ("lr", Optional[float], typer.Option(None, help="override the learning rate")),
    ("batch_size", Optional[int], typer.Option(None, help="override the batch size")),
    ("pose_encoder", Optional[str], typer.Option(None, help="transformer (default), joint_token or lstm")),
    ("fusion", Optional[str], typer.Option(None, help="concat (default) or another registered fusion")),
    ("joints", Optional[str], typer.Option(None, help="a joint subset name (e.g. arms_legs) or joint names, "
                                                      "comma-separated")),
    ("resume", bool, typer.Option(False, help=_RESUME_HELP)),
    ("init_from", Optional[Path], typer.Option(None, help="a trajectory-only checkpoint of the same backbone to "
                                                          "start a pose model from")),
    ("checkpoint_every", Optional[int], typer.Option(None, "--checkpoint-every", help="optimiser steps between "
                                                     "rolling checkpoints (also at each epoch's end; default 200)")),
    ("patience", Optional[int], typer.Option(None, help="stop after this many validations without a better "
                                                        "validation ADE (budget converge: 10)")),
    ("val_every", Optional[int], typer.Option(None, "--val-every", help="optimiser steps between validations "
                                              "(default: each epoch's end; under a patience, ~5 % of the time)")),
    ("max_seconds", Optional[float], typer.Option(None, "--max-seconds", help="wall-clock cap on training, "
                                                  "counted across resumes (budget converge: 3 h)")),
    ("log", Optional[str], typer.Option(None, "--log", help="tensorboard: TensorBoard event files beside "
                                        "steps.csv (needs the tensorboard extra)")),
    ("serial", bool, typer.Option(False, "--serial", help="train the trajectory-only and the pose model one after "
                                  "the other (default where two or more cores are free to this process: side by "
                                  "side, in two processes)")),
    ("nproc", int, typer.Option(1, "--nproc", help="data-parallel processes on this machine (torch.distributed); "
                                "under torchrun leave it at 1")),
    ("device", str, DEVICE),
    ("precision", str, PRECISION),
)


def _with_options(table, skip: tuple = (), **replace):
    """Make ``func(ctx, options)`` a command taking the options of ``table`` ((parameter, type,
    typer option) rows, in --help order) less ``skip``, ``replace[parameter]`` standing for the row's
    option where the commands differ; ``options`` is a dict by parameter name (--config applied,
    cli_support.config_options), and known mistakes in the command are one line (user_errors)."""
    params = [inspect.Parameter("ctx", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=typer.Context)]
    params += [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=kind,
                                 default=replace.get(name, option))
               for name, kind, option in table if name not in skip]

    def decorate(func):
        @functools.wraps(func)
        def command(ctx: typer.Context, **options):
            options = config_options(ctx, options)  # None after --print-config
            if options is not None:
                with user_errors():
                    return func(ctx, options)

        command.__signature__ = inspect.Signature(params)
        return command

    return decorate


def _overrides(options: dict) -> dict:
    """The TrainConfig overrides the options name (None where not given)."""
    from socialpose_core.engine.config import ConfigError
    from socialpose_core.pose_encoder import POSE_ENCODER_KINDS

    every = options.get("checkpoint_every")
    if every is not None and every < 1:
        raise ConfigError(f"--checkpoint-every {every}: expected a number of steps >= 1")
    out = {key: options.get(key) for key in ("epochs", "max_steps", "lr", "batch_size", "seed", "checkpoint_every",
                                             "patience", "val_every", "max_seconds", "log")}
    kind = options.get("pose_encoder")
    if kind:
        if kind not in POSE_ENCODER_KINDS:
            raise ConfigError(f"--pose-encoder {kind!r}: expected one of {', '.join(POSE_ENCODER_KINDS)}")
        out["pose_encoder"] = {"kind": kind}
    if options.get("fusion"):
        out["fusion"] = options["fusion"]
    if options.get("joints"):
        out["joints"] = [j.strip() for j in options["joints"].split(",") if j.strip()]
    return out


def _train_and_report(ctx, options: dict, **kwargs):
    """What run and train share: the checks, the --nproc launch, compare() and the results table."""
    from socialpose_core.engine import device as devices
    from socialpose_core.engine.run import compare

    _check_pose(options["pose"])
    overrides = _overrides(options)
    device, precision = options["device"], options["precision"]
    devices.make_runtime(device, precision)  # a device this machine lacks fails here, before any rank starts
    if _launched(ctx, options["nproc"]):
        return
    if options.get("init_from"):
        kwargs["init_from"] = str(options["init_from"])
    console = _console()
    with runtime(device, precision) as active, _process_group(active) as main:
        result = compare(options["plugin"], pose=options["pose"], data=options["data"],
                         data_options=data_options(options["data_opt"]), budget=options["budget"],
                         name=options["name"], root=options["out"], resume=options["resume"], say=console.print,
                         progress=_progress_factory(console), parallel=False if options.get("serial") else None,
                         **kwargs, **overrides)
        if main:
            _print_table(console, result)


@app.command()
@_with_options(TRAINING_OPTIONS, skip=("init_from",), pose=typer.Option("3d", "--pose", help="none, 2d or 3d"))
def run(ctx, options):
    """Train a backbone with pose and without, test both on the same scenes and print the gain."""
    _train_and_report(ctx, options)


@app.command()
@_with_options(TRAINING_OPTIONS, skip=("serial",), pose=typer.Option("none", "--pose", help="none, 2d or 3d"))
def train(ctx, options):
    """Train one model (no trajectory-only comparison) and evaluate it on the test split.

    With --nproc N (or under torchrun) the global batch is split over N data-parallel processes;
    the result equals the single-process run's.
    """
    _train_and_report(ctx, options, baseline=False)


# -- checkpoints: evaluate and predict -------------------------------------------------------------

def _model_and_splits(options: dict, device):
    """The model of --checkpoint on ``device`` and the split_scenes of its own data (unless --data
    names other data), its layout resolved against the scenes of --split."""
    import attrs

    from socialpose_core.datasets import DataError, check_skeletons, join_data_specs
    from socialpose_core.engine.checkpoint import Checkpoint, resolve_checkpoint_path
    from socialpose_core.engine.config import ConfigError
    from socialpose_core.engine.run import load_data
    from socialpose_core.engine.trainer import resolve_layout, split_scenes

    config, model = Checkpoint(resolve_checkpoint_path(options["checkpoint"])).build_model()
    split = options["split"]
    if split not in ("train", "val", "test"):
        raise ConfigError(f"--split {split!r}: expected train, val or test")
    data = options["data"]
    if data:
        data = join_data_specs([data] if isinstance(data, str) else data)
        config = attrs.evolve(config, data=data, data_options=data_options(options["data_opt"]))
    try:
        dataset = load_data(config.data, config.data_options)
    except DataError as error:
        if data or "no such file" not in str(error):
            raise
        raise DataError(f"{error} (the data this model was trained on, as its checkpoint records it; pass "
                        "--data NAME:PATH where that data lies on this machine)") from None
    check_skeletons(dataset, config.pose)
    splits = split_scenes(config, dataset)
    resolve_layout(config, splits[split])
    return config, model.to(device), splits


def _model_and_scenes(options: dict, device):
    """The model of --checkpoint on ``device`` and the scenes of --split (every dataset's, in order)."""
    config, model, splits = _model_and_splits(options, device)
    return config, model, splits[options["split"]]


CHECKPOINT_OPTIONS = (
    ("checkpoint", Path, typer.Option(..., help="a checkpoint file, a model folder (its best checkpoint) or "
                                                "zoo:NAME (`socialpose zoo`)")),
    ("data", Optional[List[str]], typer.Option(None, "--data", help="NAME[:PATH] of other data (default: the "
                                                                    "checkpoint's); repeatable, as for train")),
    ("data_opt", Optional[List[str]], DATA_OPT),
    ("split", str, typer.Option("test", help="train, val or test")),
    ("out", Optional[Path], None),
    ("device", str, DEVICE),
    ("precision", str, PRECISION),
)
PREDICT_OPTIONS = CHECKPOINT_OPTIONS + (
    ("format", str, typer.Option("socialpose", "--format", help="socialpose (one JSON object per scene) or "
                                 "trajnetpp (the files Trajnet++'s evaluator reads, one per ground-truth file)")),
    ("truth_out", Optional[Path], typer.Option(None, "--truth-out", help="trajnetpp: where the ground truth of "
                                               "files predicted in part goes (the evaluator's test_private/)")),
)


@app.command()
@_with_options(CHECKPOINT_OPTIONS, out=typer.Option(None, help="write the metrics as JSON here"))
def evaluate(ctx, options):
    """Evaluate a checkpoint; with its own data and split this reproduces the run's metrics.json."""
    with runtime(options["device"], options["precision"]) as active:
        from socialpose_core.engine.run import test_metrics

        config, model, splits = _model_and_splits(options, active.device)
        text = json.dumps(test_metrics(model, config, splits, options["split"]), indent=2, sort_keys=True)
        if options["out"]:
            options["out"].write_text(text)
        typer.echo(text)


@app.command()
@_with_options(PREDICT_OPTIONS, out=typer.Option(None, help="--format socialpose: the file (default "
                                                  "predictions.ndjson); trajnetpp: the folder (default predictions)"))
def predict(ctx, options):
    """Write predictions (original frame, every predicted agent, every mode with its probability)."""
    from socialpose_core.engine.config import ConfigError

    if options["format"] not in ("socialpose", "trajnetpp"):
        raise ConfigError(f"--format {options['format']!r}: expected socialpose or trajnetpp")
    with runtime(options["device"], options["precision"]) as active:
        from socialpose_core.engine.evaluate import predict_batches

        config, model, scenes = _model_and_scenes(options, active.device)
        pairs = predict_batches(model, config, scenes)
        if options["format"] == "trajnetpp":
            _write_trajnetpp(config, pairs, options)
        else:
            _write_ndjson(pairs, options["out"] or Path("predictions.ndjson"))


def _write_ndjson(pairs, out: Path):
    import torch

    count = 0
    with open(out, "w") as f:
        for batch, pred in pairs:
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


def _write_trajnetpp(config, pairs, options: dict):
    from socialpose_core.datasets import DATA_JOIN, DataError, parse_data_spec
    from socialpose_core.datasets.trajnetpp_writer import write_evaluator_files

    name, path = parse_data_spec(config.data)
    if name != "trajnetpp" or not path or DATA_JOIN in config.data:
        raise DataError(f"--format trajnetpp: the data is {config.data}; expected trajnetpp:PATH")
    out = options["out"] or Path("predictions")
    summary = write_evaluator_files(pairs, out, reference=path, split=options["split"], truth_dir=options["truth_out"])
    for line in summary["skipped"].values():
        typer.echo(f"skipped {line}", err=True)
    typer.echo(f"wrote {summary['scenes']} scenes in {len(summary['files'])} files to {out}")
    if summary["partial"] and not options["truth_out"]:
        typer.echo(f"{len(summary['partial'])} files were predicted in part: give --truth-out DIR for the ground "
                   "truth the evaluator needs for them", err=True)


@app.command()
def export(
    checkpoint: Path = typer.Option(..., help="a checkpoint file, a model folder or zoo:NAME"),
    format: str = typer.Option("torchscript", "--format", help="torchscript or onnx (onnx needs the onnx extra)"),
    out: Path = typer.Option(..., help="the file to write (e.g. model.pt or model.onnx)"),
    agents: int = typer.Option(8, help="agent slots per scene: scenes with fewer are padded, more are refused"),
    data: Optional[str] = typer.Option(None, help="check on NAME[:PATH]'s test split (default: synthetic scenes "
                                                  "at the checkpoint's protocol and skeleton)"),
    data_opt: Optional[List[str]] = DATA_OPT,
    check_scenes: int = typer.Option(16, help="test scenes the written file is checked on"),
    atol: float = typer.Option(1e-4, help="the largest difference from the Predictor accepted"),
):
    """Write a self-contained TorchScript or ONNX predictor, checked against the Predictor."""
    with user_errors():
        from socialpose_core.export import export_checkpoint

        scenes = None
        if data:
            _, _, scenes = _model_and_scenes({"checkpoint": checkpoint, "data": data, "data_opt": data_opt,
                                              "split": "test"}, "cpu")
        report = export_checkpoint(checkpoint, format, out, num_agents=agents, scenes=scenes,
                                   check_scenes=check_scenes, atol=atol)
        typer.echo(report.describe())


@app.command()
def plot(
    run: Path = typer.Argument(..., help="a run folder (runs/<name>) or one model's folder in it"),
    out: Optional[Path] = typer.Option(None, help="the PNG to write (default: RUN/curves.png)"),
):
    """Draw a run's learning curves (training loss per step, validation ADE per evaluation) to PNG."""
    with user_errors():
        from socialpose_core.engine.config import ConfigError
        from socialpose_core.plots import draw_learning_curves

        try:
            typer.echo(f"drew {draw_learning_curves(run, path=out)}")
        except ValueError as exc:
            raise ConfigError(str(exc)) from None


# -- listings ---------------------------------------------------------------------------------------

@app.command()
def plugins():
    """List each plugin: distribution, version, backbones, datasets, metrics, commands, hooks and load errors."""
    from socialpose_core.plugins import get_manager

    manager = get_manager()
    manager.backbones  # run the register_* hooks so the lists are filled
    for info in sorted(manager.plugins.values(), key=lambda i: i.name):
        dist = f"{info.distribution} {info.version}".strip() or "registered in-process"
        typer.echo(f"{info.name}  ({dist})")
        for label, values in (("backbones", info.backbones), ("datasets", info.datasets),
                              ("metrics", info.metrics), ("commands", info.commands), ("hooks", info.hooks)):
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
    data_opt: Optional[List[str]] = DATA_OPT,
    png: Optional[Path] = typer.Option(None, help="draw a few scenes to this PNG"),
):
    """Counts of a dataset (scenes, agents, frames, joints, types, classes) and a few scenes drawn."""
    with user_errors():
        from socialpose_core.datasets import DataError
        from socialpose_core.engine.run import load_data

        try:
            from socialpose_core.datasets.tools import draw_scenes, summarise
        except ImportError:
            raise DataError("`datasets show` needs socialpose_core.datasets.tools, which is missing") from None

        dataset = load_data(spec, data_options(data_opt))
        typer.echo(json.dumps(summarise(dataset), indent=2))
        if png:
            draw_scenes(dataset, png)
            typer.echo(f"drew scenes to {png}")


@datasets_app.command("convert")
def datasets_convert(
    src: str = typer.Argument(..., help="NAME[:PATH] of any readable dataset"),
    dest: Path = typer.Argument(..., help="output folder (train/ val/ test/ ndjson files)"),
    data_opt: Optional[List[str]] = DATA_OPT,
):
    """Write any readable dataset as pose-extended Trajnet++ ndjson."""
    with user_errors():
        from socialpose_core.datasets import DataError

        try:
            from socialpose_core.datasets.tools import convert
        except ImportError:
            raise DataError("conversion needs the trajnetpp reader, which is not installed") from None
        convert(src, data_options(data_opt), dest)
        typer.echo(f"wrote {dest}")


def _command_names(typer_app) -> set[str]:
    return ({c.name or c.callback.__name__ for c in typer_app.registered_commands}
            | {g.name for g in typer_app.registered_groups})


def register_plugin_commands(typer_app=app):
    """Every command comes through register_commands, the project's own (experiment, navigate)
    as any other plugin's; what each adds is recorded for `socialpose plugins`, and a failing
    one is reported there, not fatal."""
    from socialpose_core.plugins import get_manager

    manager = get_manager()
    for name in list(manager.plugins):
        plugin = manager.pm.get_plugin(name)
        impl = getattr(plugin, "register_commands", None) if plugin is not None else None
        if impl is None:
            continue
        before = _command_names(typer_app)
        try:
            impl(app=typer_app)
        except Exception as exc:
            manager.plugins[name].error = f"register_commands: {type(exc).__name__}: {exc}"
        manager.plugins[name].commands = sorted(_command_names(typer_app) - before)


def main():
    # One torch thread unless the user says otherwise: these models are small, and on a busy
    # 2-core machine two spinning threads make training several times slower, not faster.
    # Set before torch is imported (lazily, inside the commands); --nproc children inherit it.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    register_plugin_commands()
    app()


if __name__ == "__main__":
    sys.exit(main())
