"""`socialpose run`: train a backbone with pose and without, test both on the same scenes, report the gain."""

from __future__ import annotations

import glob
import json
import re
import time
from pathlib import Path
from typing import Callable, Optional

import attrs

from socialpose_core.engine.config import ConfigError, TrainConfig, resolve_config
from socialpose_core.engine.trainer import split_scenes, train

POSE_LABEL = {"none": "trajectory only", "2d": "+ 2D pose", "3d": "+ 3D pose"}
TABLE_METRICS = ("ade", "fde", "min_ade", "min_fde", "col_i", "col_ii")


@attrs.define
class ModelResult:
    label: str  # "baseline" or "pose"
    config: TrainConfig
    metrics: dict
    steps: int
    seconds: float
    best_path: Path
    model: object = None  # the trained model, for figures (not saved)
    stopped_by: str = ""  # what ended training: patience, steps, time or epochs
    best_step: Optional[int] = None  # the step of the best validation, whose weights were tested
    best_val: Optional[float] = None
    test_seconds: float = 0.0  # of ``seconds``, the time spent scoring the test split

    def training(self) -> dict:
        """What training.json says about this model."""
        return {"steps": self.steps, "stopped_by": self.stopped_by, "best_step": self.best_step,
                "best_val_ade": self.best_val, "seconds": self.seconds, "test_seconds": self.test_seconds}


@attrs.define
class RunResult:
    folder: Path
    models: dict  # label -> ModelResult
    note: str = ""
    dataset: str = ""
    protocol: str = ""
    data_seconds: float = 0.0  # reading (or generating) the scenes, before any training

    def gain(self) -> dict:
        """Relative change of each headline metric, pose model against baseline (negative = better)."""
        if "pose" not in self.models or "baseline" not in self.models:
            return {}
        base, pose = self.models["baseline"].metrics["overall"], self.models["pose"].metrics["overall"]
        out = {}
        for m in TABLE_METRICS:
            if base.get(m) is not None and pose.get(m) is not None and base[m] != 0:
                out[m] = (pose[m] - base[m]) / base[m]
        return out


def run_folder(root, name: Optional[str], default: str, resume: bool) -> Path:
    """runs/<name>; a new default name never overwrites an earlier run (a -2, -3 … suffix).

    ``resume`` without a name continues the most recent run of this configuration: of the folders
    ``<default>``, ``<default>-2``, … the one that last wrote a file (a killed run's newest
    checkpoint is younger than anything its finished predecessors wrote); equal times go to the
    higher number.
    """
    root = Path(root)
    if name:
        folder = root / name
        if folder.exists() and not resume and any(folder.iterdir()):
            raise ConfigError(f"--name {name}: {folder} already holds a run; pass --resume to continue it or pick another name")
        return folder
    if resume:
        runs = series(root, default)
        return max(runs, key=lambda item: (_last_written(item[1]), item[0]))[1] if runs else root / default
    folder, i = root / default, 2
    while folder.exists():
        folder, i = root / f"{default}-{i}", i + 1
    return folder


def series(root: Path, default: str) -> list[tuple[int, Path]]:
    """(number, folder) of the existing runs named ``default`` (number 1) and ``default-<n>``."""
    pattern = re.compile(re.escape(default) + r"(?:-(\d+))?")
    found = []
    for folder in root.glob(f"{glob.escape(default)}*") if root.is_dir() else ():
        match = pattern.fullmatch(folder.name)
        if match and folder.is_dir():
            found.append((int(match.group(1) or 1), folder))
    return sorted(found)


def _last_written(folder: Path) -> float:
    times = [folder.stat().st_mtime]
    times += [p.stat().st_mtime for p in folder.rglob("*") if p.is_file()]
    return max(times)


def load_data(data: str, options: dict):
    """The dataset of a config's ``data`` (several specs joined: their DatasetUnion)."""
    from socialpose_core.datasets import load_dataset

    return load_dataset(data, options)


def test_metrics(model, config: TrainConfig, scenes: dict, split: str = "test") -> dict:
    """The metrics of ``scenes[split]`` (split_scenes); of several datasets, those of the union with
    each dataset's own under ``datasets`` (each scored alone: what evaluating on it alone gives)."""
    from socialpose_core.engine.evaluate import evaluate

    parts = scenes.get("by_dataset")
    if not parts:
        return evaluate(model, config, scenes[split])
    # each scene once: a balanced ``train`` repeats the smaller datasets' scenes
    metrics = evaluate(model, config, [s for part in parts.values() for s in part[split]])
    metrics["datasets"] = {label: evaluate(model, config, part[split]) for label, part in parts.items()}
    return metrics


def compare(
    backbone: str,
    pose: str = "3d",
    data="synthetic",
    data_options: Optional[dict] = None,
    budget: str = "small",
    name: Optional[str] = None,
    root="runs",
    resume: bool = False,
    baseline: bool = True,
    say: Callable[[str], None] = print,
    progress=None,
    **overrides,
) -> RunResult:
    """Train ``backbone`` with ``pose`` (and, with ``baseline``, without), evaluate on the test split.

    ``data`` is a ``--data`` spec or a list of them: several train on the union of their training
    splits, validate on the union of their val splits and test on each test split (and the union).

    ``progress(label)`` returns a per-step callback ``(step, total, logs)`` or None.
    """
    from socialpose_core.datasets import check_skeletons, join_data_specs, parse_data_spec, split_data_specs
    from socialpose_core.engine import distributed
    from socialpose_core.plugins import get_manager

    dist = distributed.current()  # under torchrun / --nproc: rank 0 names the folder, evaluates and writes
    if dist is not None and not dist.is_main:
        say, progress = (lambda _: None), None
    data_options = dict(data_options or {})
    data = data if isinstance(data, str) else join_data_specs(data)
    cls = get_manager().backbone(backbone)
    pose_config = resolve_config(cls, pose=pose, budget=budget, data=data, data_options=data_options, **overrides)
    started = time.perf_counter()
    dataset = load_data(data, data_options)
    data_seconds = time.perf_counter() - started
    kinds = dataset.pose_kinds()
    note = ""
    if pose != "none" and pose not in kinds:
        if kinds:
            raise ConfigError(f"--pose {pose}: {dataset.name} has {' and '.join(kinds)} pose, not {pose}; pass --pose {kinds[0]}")
        lacking = [label for label, part in getattr(dataset, "parts", {}).items() if pose not in part.pose_kinds()]
        note = (f"{', '.join(lacking)} has no {pose} pose" if lacking else f"{dataset.name} has no pose") + \
            ": training the trajectory-only model alone"
        say(note)
        pose = "none"
        pose_config = attrs.evolve(pose_config, pose="none")
    check_skeletons(dataset, pose)
    base_config = attrs.evolve(pose_config, pose="none", joints=None, init_from=None)
    configs = {}
    if pose == "none" or baseline:
        configs["baseline"] = base_config
    if pose != "none":
        configs["pose"] = pose_config
    names = "+".join(parse_data_spec(spec)[0] for spec in split_data_specs(data))
    slug = re.sub(r"[^A-Za-z0-9_.-]+", "-", f"{cls.name}-{pose}-{names}-{budget}")
    def make_folder():
        folder = run_folder(root, name, slug, resume)
        if resume and not name and folder.exists():
            say(f"--resume: continuing {folder}, the most recent run of {slug}")
        folder.mkdir(parents=True, exist_ok=True)
        return folder

    folder = distributed.on_main(make_folder, dist)
    scenes = split_scenes(pose_config, dataset)
    if not scenes["train"] or not scenes["test"]:
        raise ConfigError(f"{dataset.name}: {len(scenes['train'])} training and {len(scenes['test'])} test scenes; both must be non-empty")
    result = RunResult(folder=folder, models={}, note=note, dataset=dataset.name, protocol=dataset.protocol.describe(),
                       data_seconds=data_seconds)
    for label, config in configs.items():
        start = time.perf_counter()
        trained = train(config, scenes, folder / label, resume=resume, progress=progress(label) if progress else None)
        if not distributed.is_main():
            continue
        tested = time.perf_counter()
        metrics = test_metrics(trained.model, trained.config, scenes)
        seconds = time.perf_counter() - start
        result.models[label] = ModelResult(label, trained.config, metrics, trained.steps, seconds, trained.best_path,
                                           trained.model, stopped_by=trained.stopped_by, best_step=trained.best_step,
                                           best_val=trained.best_val, test_seconds=time.perf_counter() - tested)
        say(f"{label}: {trained.steps} steps in {seconds:.1f} s (stopped by {trained.stopped_by}), "
            f"test ADE {_fmt(metrics['overall'].get('ade'))} FDE {_fmt(metrics['overall'].get('fde'))}")
        _write_outputs(result, scenes["test"])
    distributed.barrier()  # every rank returns once rank 0 has written the run
    return result


def _fmt(value, pct: bool = False) -> str:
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
        row = [m] + [_fmt(v) for v in values]
        if gain:
            row.append(_fmt(gain.get(m), pct=True))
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
            row += [_fmt(g.get("ade")), _fmt(g.get("fde"))]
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
    rows = [[label, str(ms[0]["count"])] + [_fmt(m["overall"].get(k)) for k in ("ade", "fde") for m in ms]
            for label, ms in blocks]
    return header, rows


def _write_outputs(result: RunResult, test_scenes: list):
    folder = result.folder
    configs = {l: m.config.to_dict() for l, m in result.models.items()}
    (folder / "config.json").write_text(json.dumps(configs, indent=2, sort_keys=True))
    metrics = {l: m.metrics for l, m in result.models.items()}
    if result.gain():
        metrics["gain"] = result.gain()
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True))
    training = {l: m.training() for l, m in result.models.items()}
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
              f"- data: {result.data_seconds:.1f} s to read or generate the scenes (the dataset cache makes a "
              "second read fast)"]
    for l, m in result.models.items():
        lines.append(f"- {l}: {m.steps} optimiser steps, stopped by {m.stopped_by}, {m.seconds:.1f} s "
                     f"({m.test_seconds:.1f} s of it testing), checkpoint `{m.best_path.relative_to(folder)}` "
                     f"(step {m.best_step}, val ADE {_fmt(m.best_val)})")
    lines += ["", "![learning curves](curves.png)", "", "![test scenes](scenes.png)", ""]
    (folder / "report.md").write_text("\n".join(lines))
    try:
        from socialpose_core.plots import draw_learning_curves, draw_run_scenes

        draw_run_scenes(result, test_scenes[:4], folder / "scenes.png")
        draw_learning_curves(folder, folder / "curves.png")
    except ImportError:  # matplotlib missing: the report stays without its figures
        pass
