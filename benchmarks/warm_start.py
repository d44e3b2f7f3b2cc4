"""Warm start against from scratch: a pose model fine-tuned from a trajectory-only checkpoint.

    OMP_NUM_THREADS=1 python benchmarks/warm_start.py --backbones vanilla_lstm --seeds 0,1 --steps 300

For each backbone and seed, on the synthetic crowd (the ``tiny`` budget's model sizes and scene
caps, ``--steps`` optimiser steps per phase):

- ``trajectory only``: trained from scratch for S steps (the warm start's source);
- ``trajectory only, 2S``: the same for 2S steps (the total a warm-started model has seen);
- ``pose, from scratch``: the pose model (``--pose 3d``) trained from scratch for S steps;
- ``pose, warm start, 0 steps``: the pose model right after ``--init-from`` (must equal the source);
- ``pose, warm start``: the pose model fine-tuned for S steps from the source (``--init-from``).

ADE/FDE on the test split (most likely mode, primary agent, metres) and the wall time of each
phase. Resumable: each finished row is stored in ``benchmarks/results/warm_start.json`` and skipped
on the next run; ``benchmarks/warm_start.md`` is rewritten from the rows after every row.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rows import cpu_name  # noqa: E402

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "warm_start.json"  # the rows, as the other benchmarks keep theirs
REPORT = HERE / "warm_start.md"
PHASES = ("traj", "traj_2x", "scratch", "warm0", "warm")
LABELS = {
    "traj": "trajectory only, S steps",
    "traj_2x": "trajectory only, 2S steps",
    "scratch": "pose 3d, from scratch, S steps",
    "warm0": "pose 3d, warm start, 0 steps",
    "warm": "pose 3d, warm start + S steps",
}


def machine() -> str:
    cpu = cpu_name()
    return f"{cpu}, {os.cpu_count()} logical CPUs, {platform.system()} {platform.release()}, Python {platform.python_version()}"


def load_results(path: Path) -> dict:
    return json.loads(path.read_text()) if path.is_file() else {}


def save_results(results: dict, path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(results, indent=2, sort_keys=True))
    os.replace(tmp, path)


def run_dir(work: Path, backbone: str, seed: int, phase: str) -> Path:
    """A phase's resumable run folder; named with the hash of the training code, so a run left by
    older code is not resumed (or reused as a warm start's source) after a change."""
    from socialpose_core.engine.code_digest import training_code_digest

    return work / f"{backbone}-s{seed}-{phase}-{training_code_digest(backbone)}"


def run_row(phase, backbone, seed, steps, budget, data_options, scenes, work: Path) -> dict:
    import attrs

    from socialpose_core.engine.config import resolve_config
    from socialpose_core.engine.evaluate import evaluate
    from socialpose_core.engine.trainer import make_model, resolve_layout, train, warm_start
    from socialpose_core.plugins import get_manager

    cls = get_manager().backbone(backbone)
    source = run_dir(work, backbone, seed, "traj")
    pose = "none" if phase.startswith("traj") else "3d"
    config = resolve_config(cls, pose=pose, budget=budget, data="synthetic", data_options=data_options,
                            max_steps=2 * steps if phase == "traj_2x" else steps, seed=seed)
    if phase in ("warm", "warm0"):
        config = attrs.evolve(config, init_from=str(source))
    start = time.perf_counter()
    if phase == "warm0":
        config = resolve_layout(config, scenes["train"])
        model = make_model(config)
        warm_start(model, config)
        model.eval()
        trained_steps = 0
    else:
        out = run_dir(work, backbone, seed, phase)
        result = train(config, scenes, out, resume=True)
        model, config, trained_steps = result.model, result.config, result.steps
    seconds = time.perf_counter() - start
    metrics = evaluate(model, config, scenes["test"])["overall"]
    return {"backbone": backbone, "seed": seed, "phase": phase, "steps": trained_steps, "seconds": round(seconds, 2),
            "ade": metrics["ade"], "fde": metrics["fde"], "test_scenes": len(scenes["test"])}


def write_report(results: dict, args, command: str, report: Path):
    import torch

    lines = [
        "# Warm start against from scratch", "",
        "A pose model (`--pose 3d`) fine-tuned from a trajectory-only checkpoint of the same backbone "
        "(`socialpose train --init-from`, function-preserving widening: it starts as an exact copy) against the "
        "same pose model trained from scratch for the same number of optimiser steps, on the built-in synthetic "
        "crowd. Written by `benchmarks/warm_start.py` (resumable per row; the rows are in `results/warm_start.json`).", "",
        f"- machine: {machine()}",
        f"- torch {torch.__version__}, {torch.get_num_threads()} thread(s) (OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')})",
        f"- command: `{command}`",
        f"- budget `{args.budget}` model sizes, S = {args.steps} optimiser steps per phase, data options "
        f"{', '.join(f'{k}={v}' for k, v in sorted(parse_data(args.data).items()))}",
        f"- written {datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}", "",
        "ADE / FDE: test split, most likely mode of the primary agent, metres. Time: wall-clock seconds of that phase "
        "alone (training with its per-epoch validation; the warm start's own cost is the source's S steps plus its "
        "S fine-tuning steps). Other jobs shared the machine, so times are indicative.", "",
    ]
    by_backbone: dict[str, list] = {}
    for row in results.values():
        by_backbone.setdefault(row["backbone"], []).append(row)
    for backbone, rows in sorted(by_backbone.items()):
        seeds = sorted({r["seed"] for r in rows})
        lines += [f"## {backbone}", "", "| model | steps | ADE | FDE | time (s) | seeds |", "|---|---|---|---|---|---|"]
        for phase in PHASES:
            got = [r for r in rows if r["phase"] == phase]
            if not got:
                continue
            mean = lambda k: sum(r[k] for r in got) / len(got)  # noqa: E731
            spread = lambda k: (f" ± {(sum((r[k] - mean(k)) ** 2 for r in got) / (len(got) - 1)) ** 0.5:.3f}"  # noqa: E731
                                if len(got) > 1 else "")
            lines.append(f"| {LABELS[phase]} | {got[0]['steps']} | {mean('ade'):.3f}{spread('ade')} | "
                         f"{mean('fde'):.3f}{spread('fde')} | {mean('seconds'):.1f} | {len(got)} |")
        lines += ["", "Per seed:", "", "| seed | " + " | ".join(LABELS[p] for p in PHASES) + " |",
                  "|---|" + "---|" * len(PHASES)]
        for seed in seeds:
            cells = []
            for phase in PHASES:
                r = next((r for r in rows if r["seed"] == seed and r["phase"] == phase), None)
                cells.append(f"{r['ade']:.3f} / {r['fde']:.3f}" if r else "–")
            lines.append(f"| {seed} | " + " | ".join(cells) + " |")
        lines.append("")
        same = [(r, next((t for t in rows if t["seed"] == r["seed"] and t["phase"] == "traj"), None))
                for r in rows if r["phase"] == "warm0"]
        diffs = [abs(w["ade"] - t["ade"]) + abs(w["fde"] - t["fde"]) for w, t in same if t]
        if diffs:
            lines += [f"Warm start before fine-tuning vs its source: largest |ΔADE| + |ΔFDE| over seeds {max(diffs):.2e} "
                      "(function-preserving widening).", ""]
    report.write_text("\n".join(lines))


def parse_data(text: str) -> dict:
    return dict(kv.split("=", 1) for kv in text.split(",") if kv)


def main(argv=None):
    parser = argparse.ArgumentParser(description="warm start vs from scratch (see the module docstring)")
    parser.add_argument("--backbones", default="vanilla_lstm")
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--budget", default="tiny")
    parser.add_argument("--data", default="train=1500,val=200,test=300", help="synthetic data options, k=v,k=v")
    parser.add_argument("--work", default=str(Path(os.environ.get("TMPDIR", "/tmp")) / "socialpose-warm-start"),
                        help="where the runs' checkpoints go")
    parser.add_argument("--fresh", action="store_true", help="forget the stored rows")
    parser.add_argument("--results", default=str(RESULTS), help="the rows (JSON)")
    parser.add_argument("--report", default=str(REPORT), help="the Markdown report written from them")
    args = parser.parse_args(argv)
    command = " ".join(["OMP_NUM_THREADS=" + os.environ.get("OMP_NUM_THREADS", "?"), "python",
                        "benchmarks/warm_start.py", *map(shlex.quote, argv if argv is not None else sys.argv[1:])])

    from socialpose_core.datasets import load_dataset
    from socialpose_core.engine.config import resolve_config
    from socialpose_core.engine.trainer import split_scenes
    from socialpose_core.plugins import get_manager

    results_path = Path(args.results)
    report = Path(args.report)
    results = {} if args.fresh else load_results(results_path)
    data_options = parse_data(args.data)
    dataset = None
    work = Path(args.work)

    def current(rows):  # the rows of this step count and budget
        return {k: v for k, v in rows.items() if k.endswith(f"/{args.steps}/{args.budget}")}

    for backbone in args.backbones.split(","):
        for seed in [int(s) for s in args.seeds.split(",")]:
            for phase in PHASES:
                key = f"{backbone}/{seed}/{phase}/{args.steps}/{args.budget}"
                if key in results:
                    continue
                source_missing = not (run_dir(work, backbone, seed, "traj") / "checkpoints" / "best.safetensors").is_file()
                if dataset is None:
                    dataset = load_dataset("synthetic", data_options)
                cls = get_manager().backbone(backbone)
                scenes = split_scenes(resolve_config(cls, budget=args.budget, seed=seed), dataset)
                if phase in ("warm", "warm0") and source_missing:  # the checkpoints were cleared: retrain the source
                    results[f"{backbone}/{seed}/traj/{args.steps}/{args.budget}"] = run_row(
                        "traj", backbone, seed, args.steps, args.budget, data_options, scenes, work)
                row = run_row(phase, backbone, seed, args.steps, args.budget, data_options, scenes, work)
                results[key] = row
                save_results(results, results_path)
                write_report(current(results), args, command, report)
                print(f"{backbone} seed {seed} {LABELS[phase]}: ADE {row['ade']:.3f} FDE {row['fde']:.3f} "
                      f"({row['seconds']:.1f} s)", flush=True)
    write_report(current(results), args, command, report)


if __name__ == "__main__":
    main()
