"""`socialpose experiment NAME`: the typer command (registered by plugin.py through
``register_commands``). Imports nothing heavy until it runs."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from socialpose_core.cli_support import (
    CONFIG,
    DATA_OPT,
    DEVICE,
    PRINT_CONFIG,
    config_options,
    data_options,
    runtime,
    user_errors,
)
from socialpose_core.engine.budgets import budget_help
from socialpose_experiments import EXPERIMENTS

_NAMES = ", ".join(EXPERIMENTS)


def experiment(
    ctx: typer.Context,
    name: str = typer.Argument(..., help=f"the experiment: {_NAMES}"),
    config: Optional[Path] = CONFIG,
    print_config: bool = PRINT_CONFIG,
    data: str = typer.Option("synthetic", help="dataset NAME[:PATH] (default: the built-in synthetic crowd)"),
    data_opt: Optional[List[str]] = DATA_OPT,
    budget: str = typer.Option("small", help=budget_help()),
    backbone: Optional[str] = typer.Option(None, "--backbone", "--plugin",
                                           help="the model of the analysis tables (default autobots, else vanilla_lstm)"),
    opt: Optional[List[str]] = typer.Option(None, "--opt", help="experiment option key=value (docs/experiments.md)"),
    out: Path = typer.Option(Path("runs/experiments"), help="reports go to OUT/NAME/, trained models to OUT/_models/"),
    seed: int = typer.Option(0, help="seed of data sampling, initialisation, shuffling and pose corruption"),
    retrain: bool = typer.Option(False, help="train every model again instead of loading it from OUT/_models/"),
    device: str = DEVICE,
    precision: str = typer.Option("32", "--precision", help="32, bf16 or fp16 (CUDA); the loss stays float32"),
):
    """Run one of the paper's experiments; writes report.md, results.json and figures to OUT/NAME/."""
    options = config_options(ctx, ctx.params)  # None after --print-config
    if options is None:
        return
    data_opt, opt = options["data_opt"], options["opt"]
    with user_errors(), runtime(device, precision):
        from socialpose_core.datasets import parse_options
        from socialpose_experiments import run_experiment

        info = run_experiment(name, data=data, data_options=data_options(data_opt), budget=budget, out=out,
                              backbone=backbone, seed=seed, options=parse_options(opt, flag="--opt"), retrain=retrain,
                              say=typer.echo)
        typer.echo((Path(out) / name / "report.md").read_text() if info else "")
