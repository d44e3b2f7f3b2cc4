"""benchmarks/eth_ucy.md: the ETH/UCY leave-one-out protocol, trajectory only, over seeds, beside published figures.

    OMP_NUM_THREADS=1 python benchmarks/eth_ucy.py [--budget converge] [--seeds 0,1,2] [--minutes 40]
        [--row-minutes 120] [--only NAME] [--scene NAME] [--report-only]

``--only`` and ``--scene`` (each repeatable) pick rows, so two processes can fill one table.

Observe 8, predict 12 at 2.5 fps; ADE/FDE averaged over all agents of the test scenes (as published);
models with K > 1 modes are reported both by their most likely mode and as the best of their K modes
per agent (the published protocol; Social-GAN: best of 20). One row of the results
(benchmarks/results/eth_ucy-<budget>.json) is one trained model, (backbone, left-out scene, seed). A
killed row resumes its training from its run's checkpoint; ``--row-minutes`` caps a row's training
wall time (the trainer's max_seconds, counted across resumes; keep it when resuming): a row that
reaches it is scored at its best checkpoint and marked 'capped'. ``--report-only`` rewrites the Markdown (eth_ucy.md at budget converge, eth_ucy-<budget>.md
at others) from the stored rows.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import stats  # noqa: E402
from rows import SHARED_DATA, Rows, machine_text, measure_model, report, seeds_stop_text, table_errors  # noqa: E402

HERE = Path(__file__).resolve().parent
SCENES = ["eth", "hotel", "univ", "zara1", "zara2"]
BACKBONES = ["constant_velocity", "autobots", "vanilla_lstm", "social_lstm", "directional_lstm", "social_gan",
             "trajectory_transformer", "eqmotion"]
# Averages over the five scenes, 8 + 12: Social-GAN paper (Gupta et al. 2018) Table 1; Transformer TF
# (Giuliari et al. 2020) Table 1.
PUBLISHED = {
    "vanilla_lstm": ("LSTM", 0.70, 1.52),
    "social_lstm": ("S-LSTM", 0.72, 1.54),
    "social_gan": ("S-GAN best of 20", 0.58, 1.18),
    "trajectory_transformer": ("Transformer TF", 0.54, 1.17),
}
# The primary's errors: every pedestrian fully seen over a window is the primary of one scene, so their
# mean over scenes is Social-GAN's mean over the pedestrians of every window (its loader keeps only those
# seen over all 20 frames). The *_all metrics also count the neighbours seen at the last observed step
# with a known future, partially observed ones included, which the published protocol never scores.
METRICS = ("ade", "fde", "min_ade", "min_fde")
BLOCK_FRAMES = 800  # bootstrap blocks: 80 steps (32 s) of a recording, four windows' length
DEFAULT_BUDGET = "converge"
DEFAULT_SEEDS = "0,1,2"


def report_path(budget: str) -> Path:
    return HERE / ("eth_ucy.md" if budget == DEFAULT_BUDGET else f"eth_ucy-{budget}.md")


def measure(backbone, scene, budget, seed, root, row_minutes):
    return measure_model(backbone, "none", f"eth_ucy:{SHARED_DATA / 'eth-ucy'}", {"test": scene}, budget, seed, root,
                         name=f"{backbone}-{scene}-seed{seed}", metrics=METRICS, block=BLOCK_FRAMES,
                         row_minutes=row_minutes)


def collect(rows: dict) -> dict:
    """{(backbone, scene): {seed: row}}; a row of the single-seed format before seeds (key
    backbone/scene, its ade/fde already the best of K for K > 1 modes) reads as seed 0, one group,
    where that cell has no row of the seeded format. Those rows scored every agent with a known
    future, not the primaries: all are stale, shown in the stale table with that reason."""
    out: dict = {}
    for key, r in rows.items():
        parts = key.split("/")
        if len(parts) == 3 and "error" not in r:
            out.setdefault((parts[0], parts[1]), {})[int(parts[2].removeprefix("seed"))] = r
    seeded = set(out)  # the two formats are never mixed in one cell
    for key, r in rows.items():
        parts = key.split("/")
        if len(parts) == 2 and "ade" in r and tuple(parts) not in seeded:
            n, prefix = r.get("test_scenes", 1), "min_" if r.get("modes", 1) > 1 else ""
            groups = {f"{prefix}{m}": {"all": [r[m] * n, n]} for m in ("ade", "fde")}
            out.setdefault(tuple(parts), {})[0] = {**r, "groups": groups}
    return out


def cell(seeds: dict, metric: str) -> str:
    per_seed = [r["groups"][metric] for _, r in sorted(seeds.items()) if metric in r.get("groups", {})]
    return stats.mean_text(stats.bootstrap_mean(per_seed)).split(" [")[0] if per_seed else "–"


def average(by_scene: dict, metric: str) -> str:
    rows = [[r["groups"][metric] for _, r in sorted(by_scene[s].items()) if metric in r.get("groups", {})]
            for s in SCENES if s in by_scene]
    if len(rows) < len(SCENES) or any(not r for r in rows):
        return "(partial)"
    return stats.mean_text(stats.bootstrap_average(rows))


def table(rows: dict) -> list[str]:
    lines = ["| backbone | modes | seeds | " + " | ".join(SCENES) + " | average ADE | average FDE | "
             "published (ADE / FDE) |", "|---|---|---|" + "---|" * (len(SCENES) + 3)]
    found = collect(rows)
    for backbone in BACKBONES:
        by_scene = {s: found[(backbone, s)] for s in SCENES if (backbone, s) in found}
        if not by_scene:
            continue
        modes = max(r.get("modes", 1) for seeds in by_scene.values() for r in seeds.values())
        seeds = "/".join(str(len(by_scene.get(s, {}))) for s in SCENES)
        kinds = [("", "most likely")] + ([("min_", f"best of {modes}")] if modes > 1 else [])
        for prefix, label in kinds:
            ade, fde = f"{prefix}ade", f"{prefix}fde"
            cells = [f"{cell(by_scene[s], ade)} / {cell(by_scene[s], fde)}" if s in by_scene else "–" for s in SCENES]
            pub = PUBLISHED.get(backbone)
            published = f"{pub[0]}: {pub[1]:.2f} / {pub[2]:.2f}" if pub and (modes == 1 or prefix) else "–"
            name = backbone if modes == 1 else f"{backbone} ({label})"
            lines.append(f"| {name} | {modes} | {seeds} | " + " | ".join(cells)
                         + f" | {average(by_scene, ade)} | {average(by_scene, fde)} | {published} |")
    return lines


def stops(rows: dict) -> list[str]:
    lines = ["| backbone | left-out scene | per seed: how it stopped, optimiser steps, wall time |", "|---|---|---|"]
    found = collect(rows)
    for backbone in BACKBONES:
        for scene in SCENES:
            seeds = found.get((backbone, scene))
            if not seeds or backbone == "constant_velocity":
                continue
            each = seeds_stop_text(seeds)
            lines.append(f"| {backbone} | {scene} | {each} |")
    return lines


def write(rows: Rows, budget: str, seeds: list[int]):
    lines = [
        "# ETH/UCY leave-one-out, trajectory only", "",
        f"Regenerate: `OMP_NUM_THREADS=1 python benchmarks/eth_ucy.py --budget {budget} --seeds "
        f"{','.join(map(str, seeds))} --minutes 60 --row-minutes 120` (one row per trained model, resumed "
        f"where it stopped; `--report-only` rewrites this file from benchmarks/results/eth_ucy-{budget}.json).", "",
        f"Budget `{budget}`; observe 8, predict 12 at 2.5 fps; ADE/FDE in metres over every pedestrian fully "
        "seen over a window of a test recording (the published protocol), each cell the mean over the seeds "
        "(seeds column: how many are measured per left-out scene); "
        "models with K > 1 modes on two lines, their most likely mode and each agent's best of K (the "
        "published protocol). Averages: the mean of the five scenes with its 95 % bootstrap interval "
        f"(1000 resamples of blocks of {BLOCK_FRAMES} frames, {BLOCK_FRAMES // 25} s, of each test recording, "
        "and of the seeds; each scene resampled on its own; benchmarks/stats.py). Data: ../shared/data/eth-ucy "
        "(as redistributed by the Social-GAN authors).", "",
        "Each window of a recording gives one scene per pedestrian fully seen over it (its primary), with the "
        "others seen at its last observed step as its neighbours; a scene's ADE is its primary's, and the "
        "table averages the scenes, so each fully seen pedestrian of each window counts once, as in "
        "Social-GAN's loader, which keeps only the pedestrians seen over all 20 frames. Neighbours seen only "
        "in part are inputs, never scored (their errors, `ade_all` in socialpose's metrics, are not the "
        "published protocol: a model trained on fully seen primaries predicts them from a partial history).", "",
    ]
    todo = [f"{b}/{s}/seed{seed}" for seed in seeds for b in BACKBONES for s in SCENES]
    missing = [k for k in todo if k not in rows.rows]
    notes = ["", "## How each row's training stopped, and its wall time", "",
             "'converged': validation patience ended it; 'capped': a cap did (`time`: this script's "
             "`--row-minutes`, the training's wall-clock cap; `steps`: the budget's step cap), scored at the "
             "best validation checkpoint reached; 'ran its schedule': the backbone's epochs ran out. Wall time: "
             "the whole row (reading the data, training, testing), counted across resumes.", "", *stops(rows.current())]
    machines = sorted({machine_text(r) for r in rows.current().values() if "machine" in r})
    if machines:
        notes += ["", "Machine(s): " + "; ".join(machines) + " (shared with other jobs)."]
    if missing:
        notes += ["", f"Not measured yet: {len(missing)} of the {len(todo)} rows at seeds "
                  f"{','.join(map(str, seeds))}; rerun the command to continue."]
    notes += table_errors(rows)
    lines += report(rows, table, notes)
    report_path(budget).write_text("\n".join(lines) + "\n")


def seed_list(text: str) -> list[int]:
    from pose_gain import seed_list as parse

    return parse(text)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", default=DEFAULT_BUDGET)
    parser.add_argument("--seeds", type=seed_list, default=DEFAULT_SEEDS, help="default 0,1,2")
    parser.add_argument("--minutes", type=float, default=40.0, help="start no new row after this long")
    parser.add_argument("--row-minutes", type=float, default=120.0,
                        help="wall-clock cap of one row's training, counted across resumes; keep it when resuming")
    parser.add_argument("--only", action="append", help="a backbone; repeatable")
    parser.add_argument("--scene", action="append", choices=SCENES, help="a left-out scene; repeatable")
    parser.add_argument("--report-only", action="store_true", help="rewrite the report from the stored rows")
    args = parser.parse_args(argv)
    rows = Rows(f"eth_ucy-{args.budget}")
    if args.report_only:
        return write(rows, args.budget, args.seeds)
    if not (SHARED_DATA / "eth-ucy").is_dir():
        sys.exit(f"{SHARED_DATA / 'eth-ucy'} is absent")
    from pose_gain import ROW_ERRORS, check_budget
    from socialpose_core.plugins import get_manager

    check_budget(parser, args.budget)
    known = get_manager().backbones
    root = Path("runs") / "benchmarks" / f"eth_ucy-{args.budget}"
    todo = [(f"{backbone}/{scene}/seed{seed}", (backbone, scene, args.budget, seed, root, args.row_minutes))
            for seed in args.seeds for backbone in BACKBONES for scene in SCENES
            if backbone in known and not (args.only and backbone not in args.only)
            and not (args.scene and scene not in args.scene)]
    rows.fill(todo, measure, lambda r: write(r, args.budget, args.seeds), args.minutes, errors=ROW_ERRORS)


if __name__ == "__main__":
    main()
