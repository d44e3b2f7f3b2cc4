"""`socialpose run`: train a backbone with pose and without, test both on the same scenes, report the gain."""

from __future__ import annotations

import glob
import re
import time
from pathlib import Path
from typing import Callable, Optional

import attrs

from socialpose_core.engine.config import ConfigError, TrainConfig, resolve_config
from socialpose_core.engine.report import TABLE_METRICS, fmt, write_outputs
from socialpose_core.engine.side_training import start_side_training, torch_threads
from socialpose_core.engine.trainer import split_scenes, train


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
    side_by_side: bool = False  # the two models trained at the same time, in two processes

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
    parallel: Optional[bool] = False,
    **overrides,
) -> RunResult:
    """Train ``backbone`` with ``pose`` (and, with ``baseline``, without), evaluate on the test split.

    ``data`` is a ``--data`` spec or a list of them: several train on the union of their training
    splits, validate on the union of their val splits and test on each test split (and the union).

    ``progress(label)`` returns a per-step callback ``(step, total, logs)`` or None.

    ``parallel``: train the trajectory-only model in a second process beside the pose model on the
    CPU (engine/side_training.py); None: when this process may use two or more cores (what
    ``socialpose run`` does unless ``--serial``).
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
    side = start_side_training(parallel, dist, configs, folder, progress)  # None: one model after the other
    result.side_by_side = side is not None
    try:
        with torch_threads(side.threads if side else None):
            for label in ("pose", "baseline") if side else configs:
                beside = side is not None and label == "baseline"
                if beside:
                    side.wait()  # the train() below then only loads its finished run
                start = time.perf_counter()
                trained = train(configs[label], scenes, folder / label, resume=resume or beside,
                                progress=progress(label) if progress and not beside else None)
                if not distributed.is_main():
                    continue
                tested = time.perf_counter()
                metrics = test_metrics(trained.model, trained.config, scenes)
                test_seconds = time.perf_counter() - tested
                seconds = (trained.seconds if beside else tested - start) + test_seconds
                result.models[label] = ModelResult(label, trained.config, metrics, trained.steps, seconds,
                                                   trained.best_path, trained.model, stopped_by=trained.stopped_by,
                                                   best_step=trained.best_step, best_val=trained.best_val,
                                                   test_seconds=test_seconds)
                say(f"{label}: {trained.steps} steps in {seconds:.1f} s (stopped by {trained.stopped_by}"
                    + (f"; in a second process beside the pose model, {side.threads} thread(s) each" if beside else "")
                    + f"), test ADE {fmt(metrics['overall'].get('ade'))} FDE {fmt(metrics['overall'].get('fde'))}")
                result.models = {k: result.models[k] for k in configs if k in result.models}  # baseline first
                write_outputs(result, scenes["test"], figures=len(result.models) == len(configs))
    finally:
        if side:
            side.stop()
    distributed.barrier()  # every rank returns once rank 0 has written the run
    return result
