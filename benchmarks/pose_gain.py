"""benchmarks/pose_gain.md: every backbone without pose, with 2D and with 3D pose, over seeds, with intervals.

    OMP_NUM_THREADS=1 python benchmarks/pose_gain.py [--budget converge] [--seeds 0,1,2] [--minutes 40]
        [--row-minutes M] [--only NAME] [--data LABEL] [--variant none|2d|2d-first|3d] [--report-only]
    python benchmarks/pose_gain.py --controls RUNS [--budget converge]

One row of the results (benchmarks/results/pose_gain-<budget>.json) is one trained model: a
(dataset, backbone, pose variant, seed); rows already measured are kept, and a killed row resumes its
training from its run's checkpoint, so a long table fills across sessions (``--minutes``: start no new
row after this long). ``--report-only`` rewrites the Markdown (pose_gain.md at budget converge,
pose_gain-<budget>.md at others) from the stored rows without measuring.
A pose row also holds the control "pose shuffled": the same trained model scored with every test
scene's pose taken from another scene. ``--controls RUNS`` adds it to the stored pose rows that lack it,
from their trained models under the folder RUNS (found by their run folder's name; only where the
training code is still the row's).
Data: the synthetic crowd (built in) and the real Bandai walks (../shared/data/bandai-motion-2-train,
split by clip with a fixed seed, 4 + 12 steps at 5 fps; 2D from the bvh reader's virtual camera, placed
at random per clip (``camera=random``) or, for the control "+ 2D (camera from the first position)",
from each clip's first position (``camera=first``)).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import stats  # noqa: E402
from rows import (SHARED_DATA, SHUFFLED, Rows, StaleRun, measure_model, pose_control, report,  # noqa: E402
                  run_digest, seeds_stop_text, summed, table_errors, test_scenes)

HERE = Path(__file__).resolve().parent
BACKBONES = ["constant_velocity", "autobots", "vanilla_lstm", "social_lstm", "directional_lstm", "dir_social_lstm",
             "social_gan", "directional_gan", "trajectory_transformer", "eqmotion", "social_transmotion"]
# backbones with settings other than their recipe's, measured only where --only names them:
# label -> (backbone, its settings, what the report says of it)
SETTINGS = {
    "autobots-prior-steps": ("autobots", {"prior": "steps"},
                             "AutoBots with the prior `steps` (ours, not the reference's: an MLP over the encoded "
                             "observed steps added to the reference's mode prior; docs/backbones_attention.md, "
                             "\"The mode prior on Bandai, converged\")"),
}

BANDAI = "bandai-2 (real)"
DATASETS = {  # Bandai first: its rows are the question
    BANDAI: (f"bvh:{SHARED_DATA / 'bandai-motion-2-train'}", {}),
    "synthetic": ("synthetic", {}),
}
# variant: (pose, {dataset label: its extra data options}); a dataset not named is not measured. Bandai's
# 2D is named explicitly: camera=random (the reader's default, independent of the path) and
# camera=first (placed from each clip's first position: the choreography shortcut, the control).
VARIANTS = {
    "none": ("none", {BANDAI: {}, "synthetic": {}}),
    "2d": ("2d", {BANDAI: {"camera": "random"}, "synthetic": {}}),
    "2d-first": ("2d", {BANDAI: {"camera": "first"}}),
    "3d": ("3d", {BANDAI: {}, "synthetic": {}}),
}
VARIANT_LABEL = {"none": "traj. only", "2d": "+ 2D", "2d-first": "+ 2D (camera from the first position)", "3d": "+ 3D"}
# min_ade / min_fde: the best of a K-mode model's modes (rows measured before 2026-12-18 lack them)
METRICS = ("ade", "fde", "min_ade", "min_fde")
# Bandai's clips are named for their motion (dataset-2_walk-turn-left_active_023): the turns come at a
# set distance from the start, left or right, which the observed steps alone do not tell
MOTIONS = ("walk", "walk-turn-left", "walk-turn-right")
DEFAULT_BUDGET = "converge"
DEFAULT_SEEDS = "0,1,2"


def backbone_of(label: str) -> str:
    """The backbone a row label trains (a SETTINGS label's, or the label itself)."""
    return SETTINGS[label][0] if label in SETTINGS else label


def report_path(budget: str) -> Path:
    return HERE / ("pose_gain.md" if budget == DEFAULT_BUDGET else f"pose_gain-{budget}.md")


def data_of(label: str, variant: str) -> tuple[str, dict]:
    """The data and reader options of a row of dataset ``label`` and pose ``variant``."""
    data, options = DATASETS[label]
    return data, {**options, **VARIANTS[variant][1][label]}


def measure(backbone: str, variant: str, label: str, budget: str, seed: int, root: Path, row_minutes=None) -> dict:
    settings = SETTINGS[backbone][1] if backbone in SETTINGS else None
    return measure_model(backbone_of(backbone), VARIANTS[variant][0], *data_of(label, variant), budget, seed, root,
                         name=f"{backbone}-{variant}-seed{seed}", metrics=METRICS, row_minutes=row_minutes,
                         backbone_config=settings)


def add_controls(rows: Rows, runs: Path, say=print) -> list[str]:
    """Add the "pose shuffled" control to each current pose row without it, from its trained model's best
    checkpoint under ``runs``; a row whose model is not there, or whose training code changed, is left."""
    from socialpose_core.engine.checkpoint import Checkpoint

    added = []
    for key, row in sorted(rows.current().items()):
        if key.count("/") != 3:  # a row of the format before seeds
            continue
        label, backbone, variant, _ = key.split("/")
        if variant == "none" or backbone == "constant_velocity" or SHUFFLED in row or "error" in row:
            continue
        found = sorted(runs.rglob(f"{Path(row.get('run', '?')).name}/pose/checkpoints/best.safetensors"))
        if not found:
            say(f"{key}: no trained model under {runs}")
            continue
        if row.get("digest") != run_digest(row["backbone"]):
            say(f"{key}: trained by code {row.get('digest')}, not this code ({run_digest(row['backbone'])}); left")
            continue
        config, model = Checkpoint(found[0]).build_model()
        scenes = test_scenes(config, *data_of(label, variant))
        if len(scenes) != row.get("test_scenes"):
            say(f"{key}: {len(scenes)} test scenes, the row scored {row.get('test_scenes')}; left")
            continue
        rows.extend(key, summed({SHUFFLED: pose_control(model, config, scenes)}, scenes))
        added.append(key)
        say(f"{key}: pose shuffled ADE {rows.rows[key][SHUFFLED]:.3f} (own pose {row['ade']:.3f})")
    return added


# -- the table ---------------------------------------------------------------------------------


def collect(rows: dict) -> dict:
    """{(data, backbone): {variant: {seed: row}}}; a row of the single-seed format before seeds (one
    key per data/backbone holding none/2d/3d) reads as seed 0 of each variant, without groups, where
    that data and backbone have no row of the seeded format (the two are never mixed)."""
    out: dict = {}
    for key, r in rows.items():
        parts = key.split("/")
        if len(parts) == 4 and "error" not in r:
            data, backbone, variant, seed = parts
            out.setdefault((data, backbone), {}).setdefault(variant, {})[int(seed.removeprefix("seed"))] = r
    seeded = set(out)
    for key, r in rows.items():
        parts = key.split("/")
        if len(parts) == 2 and tuple(parts) not in seeded:
            for variant in ("none", "2d", "3d"):
                if variant in r:
                    n = r.get("test_scenes", 1)
                    legacy = {"groups": {m: {"all": [r[variant][m] * n, n]} for m in ("ade", "fde")},
                              "test_scenes": n, "budget": r.get("budget"), "seconds": r.get("seconds")}
                    out.setdefault(tuple(parts), {}).setdefault(variant, {})[0] = legacy
    return out


def paired(seeds: dict, base: dict, metric: str):
    common = sorted(set(seeds) & set(base))
    return ([base[s]["groups"][metric] for s in common], [seeds[s]["groups"][metric] for s in common])


def order(item):
    (data, backbone), _ = item
    if backbone in SETTINGS:  # after the backbone it configures
        return data, BACKBONES.index(backbone_of(backbone)) + 0.5
    return data, BACKBONES.index(backbone) if backbone in BACKBONES else 99


def table(rows: dict) -> list[str]:
    lines = ["| data | backbone | seeds | test scenes (clips) | traj. only ADE | against constant velocity | + 2D ADE | "
             "gain | + 2D (camera from the first position) ADE | gain | + 3D ADE | gain | + 3D FDE | gain FDE |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    found = collect(rows)
    for (data, backbone), variants in sorted(found.items(), key=order):
        base = variants.get("none", {})
        cv = found.get((data, "constant_velocity"), {}).get("none", {})
        any_row = next(iter(next(iter(variants.values())).values()))
        groups = len(any_row["groups"]["ade"])
        seeds = "/".join(str(len(variants.get(v, {}))) for v in VARIANTS if data in VARIANTS[v][1])
        cells = [data, backbone, seeds, f"{any_row.get('test_scenes', '–')} ({groups})",
                 stats.mean_text(stats.bootstrap_mean([r["groups"]["ade"] for _, r in sorted(base.items())])),
                 "–" if backbone == "constant_velocity" else stats.gain_text(stats.bootstrap_gain(*paired(base, cv, "ade")))]
        for variant in ("2d", "2d-first", "3d"):
            if data not in VARIANTS[variant][1]:
                cells += ["n/a", ""]
                continue
            mine = variants.get(variant, {})
            cells.append(stats.mean_text(stats.bootstrap_mean([r["groups"]["ade"] for _, r in sorted(mine.items())])))
            cells.append(stats.gain_text(stats.bootstrap_gain(*paired(mine, base, "ade"))))
        mine = variants.get("3d", {})
        cells.append(stats.mean_text(stats.bootstrap_mean([r["groups"]["fde"] for _, r in sorted(mine.items())])))
        cells.append(stats.gain_text(stats.bootstrap_gain(*paired(mine, base, "fde"))))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def motion_of(clip: str) -> str:
    parts = clip.split("_")
    return parts[1] if len(parts) > 1 else clip


def by_motion(rows: dict) -> list[str]:
    """Bandai's ADE per motion (its clips' groups), and a K-mode model's best of K where its rows hold it."""
    lines = ["| backbone | variant | seeds | " + " | ".join(f"{m} ADE" for m in MOTIONS) + " | best of K ADE / FDE |",
             "|---|---|---|" + "---|" * (len(MOTIONS) + 1)]
    for (data, backbone), variants in sorted(collect(rows).items(), key=order):
        if data != BANDAI or backbone == "constant_velocity":
            continue
        for variant, seeds in sorted(variants.items(), key=lambda item: list(VARIANTS).index(item[0])):
            per_seed = [r["groups"]["ade"] for _, r in sorted(seeds.items())]
            cells = [stats.mean_text(stats.bootstrap_mean([{c: v for c, v in g.items() if motion_of(c) == m}
                                                           for g in per_seed])) for m in MOTIONS]
            best = [r for _, r in sorted(seeds.items()) if "min_ade" in r.get("groups", {}) and r.get("modes", 1) > 1]
            best_text = "–" if not best else " / ".join(
                stats.mean_text(stats.bootstrap_mean([r["groups"][m] for r in best])) for m in ("min_ade", "min_fde"))
            if best:
                best_text += f" ({len(best)} seed{'s' * (len(best) > 1)}, K {best[0]['modes']})"
            lines.append(f"| {backbone} | {VARIANT_LABEL[variant]} | {len(seeds)} | " + " | ".join(cells) +
                         f" | {best_text} |")
    return lines if len(lines) > 2 else []


def controls(rows: dict) -> list[str]:
    """Does each pose model read the pose? Its ADE with its own pose against the same model with every
    scene's pose taken from another scene, paired by seed and clip, over the seeds that hold both."""
    lines = ["| data | backbone | variant | seeds | own pose ADE | pose shuffled ADE | own pose against shuffled |",
             "|---|---|---|---|---|---|---|"]
    for (data, backbone), variants in sorted(collect(rows).items(), key=order):
        for variant in VARIANTS:
            seeds = [r for _, r in sorted(variants.get(variant, {}).items()) if SHUFFLED in r.get("groups", {})]
            if variant == "none" or not seeds:
                continue
            own, shuffled = ([r["groups"][m] for r in seeds] for m in ("ade", SHUFFLED))
            lines.append(f"| {data} | {backbone} | {VARIANT_LABEL[variant]} | {len(seeds)} | "
                         f"{stats.mean_text(stats.bootstrap_mean(own))} | {stats.mean_text(stats.bootstrap_mean(shuffled))} | "
                         f"{stats.gain_text(stats.bootstrap_gain(shuffled, own))} |")
    return lines if len(lines) > 2 else []


def stops(rows: dict) -> list[str]:
    """How each trained model stopped: per (data, backbone, variant), its seeds' stop reasons and steps."""
    lines = ["| data | backbone | variant | budget | per seed: how it stopped, optimiser steps, wall time |",
             "|---|---|---|---|---|"]
    for (data, backbone), variants in sorted(collect(rows).items(), key=order):
        for variant in VARIANTS:
            seeds = variants.get(variant)
            if not seeds or backbone == "constant_velocity":
                continue
            budget = next(iter(seeds.values())).get("budget") or "unrecorded"
            each = seeds_stop_text(seeds)
            lines.append(f"| {data} | {backbone} | {VARIANT_LABEL[variant]} | {budget} | {each} |")
    return lines


def write(rows: Rows, budget: str, seeds: list[int]):
    lines = [
        "# Pose gain: each backbone without pose, with 2D and with 3D pose", "",
        f"Regenerate: `OMP_NUM_THREADS=1 python benchmarks/pose_gain.py --budget {budget} --seeds "
        f"{','.join(map(str, seeds))} --minutes 60` (one row per trained model and seed, resumed where it "
        f"stopped; results kept in benchmarks/results/pose_gain-{budget}.json; `--report-only` rewrites this "
        "file from them).", "",
        f"Budget `{budget}` for every model; the pose models and their trajectory-only twins share every "
        "setting but the pose (and, for the two cameras, the 2D data). Every test scene is scored. "
        "ADE/FDE: most likely mode of the primary agent, metres (the GANs' k modes are equally likely, so "
        "theirs is one sample, the first), the mean over the seeds (seeds column: how many of traj. only / "
        "each pose variant are measured) with its 95 % bootstrap interval in brackets: 1000 resamples of the "
        "test clips (Bandai; the synthetic crowd's scenes are independent worlds, each its own group) and of "
        "the seeds, never of scenes, since the windows of one clip overlap (benchmarks/stats.py). "
        "Gain: relative change against trajectory only, paired by seed and clip (negative is better), "
        "'yes' only where its whole interval is below 0 ('worse': above 0, 'no': it holds 0); 'against constant velocity' the same for the trajectory-only model "
        "against constant velocity (negative: the learned model is better). constant_velocity ignores pose (its rows "
        "are a check).", "",
        "Bandai: 3D from the motion capture; 2D from the bvh reader's virtual camera placed at random per clip, "
        "seeded and independent of the path (`camera=random`, the reader's default), and, as the control for a "
        "shortcut, placed from each clip's first position (`camera=first`): the clips are choreographed (walk, "
        "then turn at a set distance from the start mark), so a camera placed from the first position may tell "
        "the model where the turn comes. Both 2D variants are compared with the same trajectory-only model (the "
        "camera changes only the 2D pose).", "",
        "Which backbone is best on Bandai is the paper's Human3.6M question, not its JTA one: both hold one walker "
        "a scene and no interaction. The paper's claim that pose makes AutoBots the best is made on JTA's crowds; "
        "in its own Human3.6M column (ADE/FDE, one prediction) EqMotion + pose (0.48 / 0.79) and Vanilla-LSTM + "
        "pose (0.52 / 0.84) come before AutoBots + pose (0.53 / 0.74) in ADE, and the paper puts EqMotion ahead on "
        "small data. ADE here is AutoBots' most likely of its K = 6 joint modes; the best of them is under 'Bandai "
        "by motion' for the rows that record it.", "",
    ]
    configured = sorted({key.split("/")[1] for key in rows.rows} & set(SETTINGS))
    lines += [f"- `{name}`: {SETTINGS[name][2]}; measured only where `--only {name}` names it." for name in configured]
    lines += [""] if configured else []
    todo = [key for key, *_ in plan(budget, seeds, known=None)]
    missing = [key for key in todo if key not in rows.rows]
    motions = by_motion(rows.current())
    notes = ["", "## Bandai by motion", "", "ADE (most likely mode) on the straight walks and on the turns, the clips "
             "of each motion resampled as above; a K-mode model's best of its K modes beside it, where its rows "
             "record it. A turn comes at a set distance from the start, left or right: a model that keeps both in "
             "its modes but ranks the wrong one first pays for it in ADE, not in the best of K.", "",
             *motions] if motions else []
    checks = controls(rows.current())
    notes += ["", "## Does the model read the pose?", "", "Each pose model scored twice on the same test "
              "scenes: with each scene's own pose, and with every scene's pose taken from another test scene "
              "(a seeded permutation among scenes of the same shape). A model that reads the pose is worse "
              "with a stranger's ('yes': its own pose is better, the interval below 0); one that ignores it "
              "scores the same, whatever its gain over trajectory only says. Rows measured before this control "
              "existed have it only where their trained model was kept (`--controls RUNS`).", "",
              *checks] if checks else []
    notes += ["", "## How each training stopped", "", "'converged': validation patience ended it; 'capped': the "
              "step or wall-clock cap did (`time`: the budget's, or `--row-minutes` where the row records one); "
              "'ran its schedule': the backbone's epochs ran out first (budgets without patience).", "",
              *stops(rows.current())]
    if missing:
        per_seed = ", ".join(f"seed {s}: {sum(k.endswith(f'/seed{s}') for k in missing)}" for s in seeds)
        notes += ["", f"Not measured yet: {len(missing)} of the {len(todo)} rows at seeds {','.join(map(str, seeds))} "
                  f"({per_seed}); rerun the command to continue."]
    notes += table_errors(rows)
    lines += report(rows, table, notes)
    report_path(budget).write_text("\n".join(lines) + "\n")


def plan(budget: str, seeds: list[int], known, only=None, data_labels=None, variants=None, root=None):
    """(row key, measure arguments) of every row, seed-major so that every row has a first seed early."""
    out = []
    for seed in seeds:
        for label, (data, options) in DATASETS.items():
            if data_labels and label not in data_labels:
                continue
            for backbone in BACKBONES + [name for name in SETTINGS if only and name in only]:
                if (known is not None and backbone_of(backbone) not in known) or (only and backbone not in only):
                    continue
                for variant, (_, where) in VARIANTS.items():
                    if label not in where or (variants and variant not in variants):
                        continue
                    folder = None if root is None else root / label.split()[0]
                    out.append((f"{label}/{backbone}/{variant}/seed{seed}", (backbone, variant, label, budget, seed, folder)))
    return out


def seed_list(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds {text}: expected integers such as 0,1,2") from None
    if not seeds:
        raise argparse.ArgumentTypeError("--seeds: give at least one seed")
    return seeds


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", default=DEFAULT_BUDGET)
    parser.add_argument("--seeds", type=seed_list, default=seed_list(DEFAULT_SEEDS), help="default 0,1,2")
    parser.add_argument("--minutes", type=float, default=40.0, help="start no new row after this long")
    parser.add_argument("--row-minutes", type=float, default=None,
                        help="wall-clock cap of one row's training, counted across resumes (default: the budget's); "
                             "keep it when resuming")
    parser.add_argument("--only", action="append", help="backbone(s) to measure")
    parser.add_argument("--data", action="append", choices=list(DATASETS), help="dataset label(s) to measure")
    parser.add_argument("--variant", action="append", choices=list(VARIANTS), help="pose variant(s) to measure")
    parser.add_argument("--report-only", action="store_true", help="rewrite the report from the stored rows")
    parser.add_argument("--controls", type=Path, metavar="RUNS",
                        help="add the pose-shuffled control to the stored pose rows from their trained models under RUNS")
    args = parser.parse_args(argv)
    rows = Rows(f"pose_gain-{args.budget}")
    if args.controls:
        if not args.controls.is_dir():
            parser.error(f"--controls {args.controls}: no such folder")
        add_controls(rows, args.controls)
    if args.report_only or args.controls:
        return write(rows, args.budget, args.seeds)
    check_budget(parser, args.budget)
    from socialpose_core.plugins import get_manager

    root = Path("runs") / "benchmarks" / f"pose_gain-{args.budget}"
    todo = []
    for key, arguments in plan(args.budget, args.seeds, get_manager().backbones, args.only, args.data, args.variant,
                               root):
        data = DATASETS[arguments[2]][0]
        if data.startswith("bvh:") and not Path(data[4:]).is_dir():
            print(f"skipping {key}: {data[4:]} is absent")
            continue
        todo.append((key, (*arguments, args.row_minutes)))
    rows.fill(todo, measure, lambda r: write(r, args.budget, args.seeds), args.minutes, errors=ROW_ERRORS)


def check_budget(parser, budget: str):
    from socialpose_core.engine.budgets import get_budget

    try:
        get_budget(budget)
    except ValueError as exc:
        parser.error(str(exc))


def row_errors():
    from socialpose_core.datasets import DataError
    from socialpose_core.engine.config import ConfigError
    from socialpose_core.engine.trainer import TrainingError

    return (DataError, ConfigError, TrainingError, StaleRun)


ROW_ERRORS = row_errors


if __name__ == "__main__":
    main()
