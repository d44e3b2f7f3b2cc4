"""Warm start against from scratch: a pose model fine-tuned from a trajectory-only checkpoint.

    OMP_NUM_THREADS=1 python benchmarks/warm_start.py --backbones vanilla_lstm --seeds 0,1 --steps 300 [--report-only]

For each backbone and seed, on the synthetic crowd (the ``tiny`` budget's model sizes and scene
caps, ``--steps`` optimiser steps per phase):

- ``trajectory only``: trained from scratch for S steps (the warm start's source);
- ``trajectory only, 2S``: the same for 2S steps (the total a warm-started model has seen);
- ``pose, from scratch``: the pose model (``--pose 3d``) trained from scratch for S steps;
- ``pose, warm start, 0 steps``: the pose model right after ``--init-from`` (must equal the source);
- ``pose, warm start``: the pose model fine-tuned for S steps from the source (``--init-from``).

ADE/FDE on the test split (most likely mode, primary agent, metres) and the wall time of each
phase. Resumable: each finished row is stored in ``benchmarks/results/warm_start.json`` (with where
it was measured, ``rows.Rows``) and skipped on the next run unless it is stale or was measured on
other data options (then its run folder is cleared and it is trained anew; a killed run resumes).
``benchmarks/warm_start.md`` is rewritten from the rows after every row; ``--report-only`` rewrites
it from them without measuring.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rows import Rows, report  # noqa: E402

HERE = Path(__file__).resolve().parent
TABLE = "warm_start"  # the rows: benchmarks/results/warm_start.json
PHASES = ("traj", "traj_2x", "scratch", "warm0", "warm")
LABELS = {
    "traj": "trajectory only, S steps",
    "traj_2x": "trajectory only, 2S steps",
    "scratch": "pose 3d, from scratch, S steps",
    "warm0": "pose 3d, warm start, 0 steps",
    "warm": "pose 3d, warm start + S steps",
}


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
            "ade": metrics["ade"], "fde": metrics["fde"], "test_scenes": len(scenes["test"]), "data": data_options}


def row_key(backbone: str, seed: int, phase: str, steps: int, budget: str) -> str:
    return f"{backbone}/{seed}/{phase}/{steps}/{budget}"


def data_text(row: dict) -> str:
    data = row.get("data")
    text = "unrecorded" if data is None else ", ".join(f"{k}={v}" for k, v in sorted(data.items())) or "defaults"
    # rows stored before they recorded their data options: the options their report named then
    return text + (" (named by the report of the commit that stored the rows)" if "data_from" in row else "")


def write(rows: Rows):
    lines = [
        "# Warm start against from scratch", "",
        "A pose model (`--pose 3d`) fine-tuned from a trajectory-only checkpoint of the same backbone "
        "(`socialpose train --init-from`, function-preserving widening: it starts as an exact copy) against the "
        "same pose model trained from scratch for the same number of optimiser steps, on the built-in synthetic "
        "crowd.", "",
        "Regenerate: `OMP_NUM_THREADS=1 python benchmarks/warm_start.py --backbones vanilla_lstm --seeds 0,1 "
        "--steps 300` (resumes per row; `--report-only` rewrites this file from benchmarks/results/warm_start.json).",
        "",
        "One table per backbone, budget (its model sizes and scene caps), S (optimiser steps per phase) and "
        "synthetic data options, as each row records them. ADE / FDE: test split, most likely mode of the primary "
        "agent, metres. Time: wall-clock seconds of that phase alone (training with its per-epoch validation; the "
        "warm start's own cost is the source's S steps plus its S fine-tuning steps). Other jobs shared the "
        "machine, so times are indicative.", "",
    ]
    lines += report(rows, table)
    (HERE / "warm_start.md").write_text("\n".join(lines) + "\n")


def table(rows: dict) -> list[str]:
    groups: dict[tuple, list] = {}
    for key, row in rows.items():
        _, _, _, steps, budget = key.split("/")
        groups.setdefault((row["backbone"], budget, int(steps), data_text(row)), []).append(row)
    lines = []
    for (backbone, budget, steps, data), got in sorted(groups.items()):
        lines += [f"### {backbone}, budget `{budget}`, S = {steps}, data options {data}", "",
                  "| model | steps | ADE | FDE | time (s) | seeds |", "|---|---|---|---|---|---|"]
        for phase in PHASES:
            these = [r for r in got if r["phase"] == phase]
            if these:
                lines.append(f"| {LABELS[phase]} | {these[0]['steps']} | {mean_spread(these, 'ade')} | "
                             f"{mean_spread(these, 'fde')} | {sum(r['seconds'] for r in these) / len(these):.1f} | "
                             f"{len(these)} |")
        lines += ["", "Per seed (ADE / FDE):", "", "| seed | " + " | ".join(LABELS[p] for p in PHASES) + " |",
                  "|---|" + "---|" * len(PHASES)]
        for seed in sorted({r["seed"] for r in got}):
            cells = []
            for phase in PHASES:
                r = next((r for r in got if r["seed"] == seed and r["phase"] == phase), None)
                cells.append(f"{r['ade']:.3f} / {r['fde']:.3f}" if r else "–")
            lines.append(f"| {seed} | " + " | ".join(cells) + " |")
        lines.append("")
        pairs = [(w, next((t for t in got if t["seed"] == w["seed"] and t["phase"] == "traj"), None))
                 for w in got if w["phase"] == "warm0"]
        diffs = [abs(w["ade"] - t["ade"]) + abs(w["fde"] - t["fde"]) for w, t in pairs if t]
        if diffs:
            lines += [f"Warm start before fine-tuning vs its source: largest |ΔADE| + |ΔFDE| over seeds {max(diffs):.2e} "
                      "(function-preserving widening).", ""]
    return lines[:-1]


def mean_spread(rows: list[dict], field: str) -> str:
    """The mean over seeds, ± the sample standard deviation where there are several."""
    values = [r[field] for r in rows]
    mean = sum(values) / len(values)
    if len(values) == 1:
        return f"{mean:.3f}"
    return f"{mean:.3f} ± {(sum((v - mean) ** 2 for v in values) / (len(values) - 1)) ** 0.5:.3f}"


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
    parser.add_argument("--report-only", action="store_true", help="rewrite warm_start.md from the stored rows")
    args = parser.parse_args(argv)
    rows = Rows(TABLE)
    if args.report_only:
        return write(rows)

    from socialpose_core.datasets import load_dataset
    from socialpose_core.engine.config import resolve_config
    from socialpose_core.engine.trainer import split_scenes
    from socialpose_core.plugins import get_manager

    data_options = parse_data(args.data)
    dataset = None
    work = Path(args.work)
    for backbone in args.backbones.split(","):
        for seed in [int(s) for s in args.seeds.split(",")]:
            for phase in PHASES:
                key = row_key(backbone, seed, phase, args.steps, args.budget)
                if rows.done(key) and rows.rows[key].get("data") == data_options:
                    continue
                if key in rows.rows:  # stale or other data: its run folder holds what it measured, train anew
                    shutil.rmtree(run_dir(work, backbone, seed, phase), ignore_errors=True)
                source_missing = not (run_dir(work, backbone, seed, "traj") / "checkpoints" / "best.safetensors").is_file()
                if dataset is None:
                    dataset = load_dataset("synthetic", data_options)
                cls = get_manager().backbone(backbone)
                scenes = split_scenes(resolve_config(cls, budget=args.budget, seed=seed), dataset)
                if phase in ("warm", "warm0") and source_missing:  # the checkpoints were cleared: retrain the source
                    rows.add(row_key(backbone, seed, "traj", args.steps, args.budget),
                             run_row("traj", backbone, seed, args.steps, args.budget, data_options, scenes, work))
                row = run_row(phase, backbone, seed, args.steps, args.budget, data_options, scenes, work)
                rows.add(key, row)
                write(rows)
                print(f"{backbone} seed {seed} {LABELS[phase]}: ADE {row['ade']:.3f} FDE {row['fde']:.3f} "
                      f"({row['seconds']:.1f} s)", flush=True)
    write(rows)


if __name__ == "__main__":
    main()
