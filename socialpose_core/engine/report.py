"""What a run writes beside its checkpoints: config.json, metrics.json, training.json, report.md
and its figures, and the comparison tables the terminal shows.

Outside the training code's digest (``code_digest``): nothing here decides what a run trains.
"""

from __future__ import annotations

import json
import os
from typing import TYPE_CHECKING, Optional

if TYPE_CHECKING:
    from socialpose_core.engine.run import RunResult

POSE_LABEL = {"none": "trajectory only", "2d": "+ 2D pose", "3d": "+ 3D pose"}
TABLE_METRICS = ("ade", "fde", "min_ade", "min_fde", "col_i", "col_ii")


def fmt(value, pct: bool = False) -> str:
    if value is None:
        return "–"
    return f"{value * 100:+.1f} %" if pct else f"{value:.3f}"


def table_rows(result: RunResult) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the comparison table (shared by the terminal and report.md)."""
    labels = list(result.models)
    header = ["metric"] + [POSE_LABEL[result.models[l].config.pose] for l in labels]
    gain = result.gain()
    if gain:
        header.append("gain")
    rows = []
    single_mode = all(result.models[l].metrics.get("modes", 1) <= 1 for l in labels)
    for m in TABLE_METRICS:
        if single_mode and m.startswith("min_"):
            continue  # the best of one mode is the mode itself
        values = [result.models[l].metrics["overall"].get(m) for l in labels]
        if all(v is None for v in values):
            continue
        row = [m] + [fmt(v) for v in values]
        if gain:
            row.append(fmt(gain.get(m), pct=True))
        rows.append(row)
    return header, rows


def _markdown_table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _group_table(result: RunResult, group: str) -> str:
    labels = list(result.models)
    header = [group.replace("by_", "").replace("_", " "), "scenes"]
    for l in labels:
        header += [f"ADE ({POSE_LABEL[result.models[l].config.pose]})", f"FDE ({POSE_LABEL[result.models[l].config.pose]})"]
    first = result.models[labels[0]].metrics[group]
    rows = []
    for key in first:
        row = [key, str(first[key]["count"])]
        for l in labels:
            g = result.models[l].metrics[group][key]
            row += [fmt(g.get("ade")), fmt(g.get("fde"))]
        rows.append(row)
    return _markdown_table(header, rows)


def dataset_table(result: RunResult) -> Optional[tuple[list[str], list[list[str]]]]:
    """Header and rows of the per-dataset test table (one row per dataset, then the union), or None
    for a run on one dataset."""
    labels = list(result.models)
    first = result.models[labels[0]].metrics
    if "datasets" not in first:
        return None
    names = [POSE_LABEL[result.models[l].config.pose] for l in labels]
    header = ["dataset", "scenes"] + [f"{m.upper()} ({n})" for m in ("ade", "fde") for n in names]
    blocks = [(label, [result.models[l].metrics["datasets"][label] for l in labels]) for label in first["datasets"]]
    blocks.append(("union", [result.models[l].metrics for l in labels]))
    rows = [[label, str(ms[0]["count"])] + [fmt(m["overall"].get(k)) for k in ("ade", "fde") for m in ms]
            for label, ms in blocks]
    return header, rows


FIGURES_ENV = "SOCIALPOSE_FIGURES"


def figures_wanted() -> bool:
    """Whether runs draw their PNGs: not where ``$SOCIALPOSE_FIGURES`` is off (or 0, false, no).
    Drawing took 5.1 s of a 12.9 s smoke training run (matplotlib's import and Agg; Intel Xeon, beside two jobs):
    headless batch jobs and the test suite skip it."""
    return os.environ.get(FIGURES_ENV, "").strip().lower() not in ("off", "0", "false", "no")


def write_outputs(result: RunResult, test_scenes: list, figures: bool = True):
    """The run folder's config, metrics, training record and report; with ``figures`` also its PNGs
    (drawn once, when the last model is in: they cost more than all the rest), unless
    ``figures_wanted`` says no."""
    from socialpose_core.engine.code_digest import checkout_commit, training_code_digest

    folder = result.folder
    configs = {l: m.config.to_dict() for l, m in result.models.items()}
    (folder / "config.json").write_text(json.dumps(configs, indent=2, sort_keys=True))
    metrics = {l: m.metrics for l, m in result.models.items()}
    if result.gain():
        metrics["gain"] = result.gain()
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True))
    commit = checkout_commit()
    training = {l: {**m.training(), "commit": commit, "code_digest": training_code_digest(m.config.backbone)}
                for l, m in result.models.items()}
    (folder / "training.json").write_text(json.dumps(training, indent=2, sort_keys=True))
    header, rows = table_rows(result)
    any_config = next(iter(result.models.values())).config
    lines = [
        f"# {any_config.backbone} on {result.dataset}", "",
        f"Protocol {result.protocol}; budget `{any_config.budget}`; seed {any_config.seed}; "
        f"{next(iter(result.models.values())).metrics['count']} test scenes. "
        "ADE/FDE: most likely mode of the primary agent; Col-I/Col-II: Trajnet++ collision rates.", "",
    ]
    if result.note:
        lines += [result.note, ""]
    lines += [_markdown_table(header, rows), ""]
    per_dataset = dataset_table(result)
    if per_dataset:
        lines += ["## Per dataset", "", "Each test split scored alone (the table above: their union).", "",
                  _markdown_table(*per_dataset), ""]
    lines += ["## Per trajectory type", "", _group_table(result, "by_traj_type"), "",
              "## Per agent class", "", _group_table(result, "by_agent_class"), "", "## Training", "",
              f"- data: {result.data_seconds:.1f} s to read or generate the scenes (cached after the first "
              "load, so a second run reads them fast)"]
    for l, m in result.models.items():
        lines.append(f"- {l}: {m.steps} optimiser steps, stopped by {m.stopped_by}, {m.seconds:.1f} s "
                     f"({m.test_seconds:.1f} s of it testing), checkpoint `{m.best_path.relative_to(folder)}` "
                     f"(step {m.best_step}, val ADE {fmt(m.best_val)})")
    if result.side_by_side:
        lines.append("- the two models trained at the same time, in two processes (`--serial`: one after the other)")
    drawn = figures_wanted()
    if drawn:
        lines += ["", "![learning curves](curves.png)", "", "![test scenes](scenes.png)"]
    (folder / "report.md").write_text("\n".join(lines + [""]))
    if not (figures and drawn):
        return
    try:
        from socialpose_core.plots import draw_learning_curves, draw_run_scenes

        draw_run_scenes(result, test_scenes[:4], folder / "scenes.png")
        draw_learning_curves(folder, folder / "curves.png")
    except ImportError:  # matplotlib missing: the report stays without its figures
        pass
