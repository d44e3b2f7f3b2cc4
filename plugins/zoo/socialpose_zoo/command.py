"""``socialpose zoo``: list the zoo's models, show one, build one from a trained model folder."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

zoo_app = typer.Typer(help="The model zoo: pretrained models used as --checkpoint zoo:NAME (no download).",
                      invoke_without_command=True, no_args_is_help=False, rich_markup_mode=None)


def _metric(value) -> str:
    return "-" if value is None else f"{value:.3f}"


def list_rows() -> list[list[str]]:
    """Header and one row per entry: name, backbone, pose, data, test ADE / FDE, recipe, status."""
    from socialpose_zoo.entries import entries

    rows = [["name", "backbone", "pose", "data", "test ADE", "test FDE", "recipe", "status"]]
    for name, entry in entries().items():
        metrics = entry.get("test_metrics") or {}
        status = entry.recipe_status() + ("" if entry.converged else ", unconverged")
        rows.append([name, entry["backbone"], entry["pose"], (entry.get("data") or {}).get("name", "?"),
                     _metric(metrics.get("ade")), _metric(metrics.get("fde")), entry["code_digest"], status])
    return rows


@zoo_app.callback()
def zoo(ctx: typer.Context):
    """Without a subcommand: list the zoo's models (name, backbone, pose, data, test metrics,
    recipe digest, and whether the code that trains the backbone changed since: stale)."""
    if ctx.invoked_subcommand is not None:
        return
    from socialpose_core.cli import user_errors
    from socialpose_zoo.entries import zoo_folders

    with user_errors():
        rows = list_rows()
        if len(rows) == 1:
            typer.echo("the zoo holds no models (searched " + ", ".join(str(f) for f in zoo_folders())
                       + "); docs/zoo.md says how to build one")
            return
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        for r in rows:
            typer.echo("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())


@zoo_app.command("show")
def show(name: str = typer.Argument(..., help="the entry's name (see `socialpose zoo`)")):
    """An entry's metadata as JSON, with its recipe status and the file its weights are in."""
    from socialpose_core.cli import user_errors
    from socialpose_zoo.entries import get

    with user_errors():
        entry = get(name)
        out = dict(entry.metadata, recipe_status=entry.recipe_status(), path=str(entry.weights_path))
        typer.echo(json.dumps(out, indent=2, sort_keys=True))


@zoo_app.command("build")
def build(
    model_dir: Path = typer.Argument(..., help="a trained model folder: RUN/pose or RUN/baseline"),
    name: str = typer.Option(..., "--name", help="the entry's name, e.g. vanilla_lstm-3d-bandai"),
    command: str = typer.Option(..., "--command", help="the command that trained the model (recorded)"),
    zoo_dir: Optional[Path] = typer.Option(None, "--zoo-dir", help="the zoo folder to write into "
                                           "(default: the one shipped in socialpose_zoo)"),
    allow_unconverged: bool = typer.Option(False, "--allow-unconverged", help="build a model not trained at "
                                           "budget converge (the entry is marked unconverged)"),
    licence: Optional[str] = typer.Option(None, "--licence", help="SPDX id of the training data's licence "
                                          "(known for Bandai and the synthetic crowd)"),
    attribution: Optional[str] = typer.Option(None, "--attribution", help="with --licence: the data's attribution"),
    replace: bool = typer.Option(False, "--replace", help="rebuild an entry the folder already holds"),
):
    """Write a zoo entry (weights + config, metadata, manifest) from a trained model folder."""
    from socialpose_core.cli import user_errors
    from socialpose_zoo.build import build_entry

    with user_errors():
        entry = build_entry(model_dir, name, zoo_dir=zoo_dir, command=command, allow_unconverged=allow_unconverged,
                            licence=licence, attribution=attribution, replace=replace)
        size = entry["weights"]["bytes"] / 2**20
        typer.echo(f"wrote {entry.weights_path} ({size:.2f} MiB) and {entry.metadata_path}; "
                   f"test ADE {_metric(entry['test_metrics'].get('ade'))}"
                   + ("" if entry.converged else "; marked unconverged"))
