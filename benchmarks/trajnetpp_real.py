"""benchmarks/trajnetpp_real.md: every backbone, trajectory only, on the Trajnet++ real scenes, tested on whole recordings.

    OMP_NUM_THREADS=1 python benchmarks/trajnetpp_real.py [--budget converge] [--seeds 0,1,2] [--minutes 40]
        [--row-minutes 120] [--only NAME] [--report-only]

Data: ../shared/data/trajnetpp-real/trajdata/train/*.ndjson (Trajnet++'s real training scenes; its
own test split ships only observed frames). The test split here is whole recordings (TEST below),
never windows of a recording trained on; the other recordings train, and the reader draws the
validation scenes from them (a seeded tenth: validation only picks the checkpoint). The split is a
folder of links under runs/ (the data is never copied). One row of the results
(benchmarks/results/trajnetpp_real-<budget>.json) is one trained model, (backbone, seed); a killed
row resumes from its run's checkpoint, ``--row-minutes`` caps its training's wall time. ``--report-only``
rewrites the Markdown (trajnetpp_real.md at budget converge, trajnetpp_real-<budget>.md at others).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import stats  # noqa: E402
from rows import SHARED_DATA, Rows, measure_model, report, seeds_stop_text, table_errors  # noqa: E402

HERE = Path(__file__).resolve().parent
SOURCE = SHARED_DATA / "trajnetpp-real" / "trajdata" / "train"
# one recording of each site that also has a training recording, so no site is unseen
TEST = ("biwi_hotel", "crowds_students003", "crowds_zara03")
BACKBONES = ["constant_velocity", "autobots", "vanilla_lstm", "social_lstm", "directional_lstm", "dir_social_lstm",
             "social_gan", "directional_gan", "trajectory_transformer", "eqmotion", "social_transmotion"]
METRICS = ("ade", "fde", "min_ade", "min_fde", "col_ii")
BLOCK_SCENES = 100  # bootstrap blocks: 100 consecutive scene numbers of a recording (nearly time-ordered)
DEFAULT_BUDGET = "converge"
DEFAULT_SEEDS = "0,1,2"
# The official evaluator's figures: the row's model predicts the test recordings into the files
# Trajnet++'s evaluator reads (socialpose_core/datasets/trajnetpp_writer.py, as `socialpose predict
# --format trajnetpp`), scored by trajnetplusplustools as the evaluator scores them
# (trajnetpp_official.py). Without trajnetplusplustools the column says so.
# Its reader gathers a scene's rows from every overlapping scene's predictions, so its cost grows
# with the square of a file's scenes: crowds_students003 whole (4262 scenes, 256 MB of
# predictions) did not finish in 13 min, a seeded 1000 of its scenes took about 2 min; at most
# OFFICIAL_SCENES per recording are scored.
NOT_MEASURED = "not measured (trajnetplusplustools is not installed)"
OFFICIAL_SCENES = 500


def report_path(budget: str) -> Path:
    return HERE / ("trajnetpp_real.md" if budget == DEFAULT_BUDGET else f"trajnetpp_real-{budget}.md")


def split_folder(root: Path) -> Path:
    """root/split/{train,test}/: links to the recordings of each split (refreshed on each call)."""
    missing = [name for name in TEST if not (SOURCE / f"{name}.ndjson").is_file()]
    if missing:
        sys.exit(f"{SOURCE}: no {', '.join(missing)}.ndjson")
    folder = root / "split"
    for split in ("train", "test"):
        (folder / split).mkdir(parents=True, exist_ok=True)
        for link in (folder / split).glob("*.ndjson"):
            link.unlink()
    for path in sorted(SOURCE.glob("*.ndjson")):
        (folder / ("test" if path.stem in TEST else "train") / path.name).symlink_to(path.resolve())
    return folder


def measure(backbone, budget, seed, root, row_minutes):
    row = measure_model(backbone, "none", f"trajnetpp:{split_folder(root)}", {}, budget, seed, root,
                        name=f"{backbone}-seed{seed}", metrics=METRICS, block=BLOCK_SCENES, row_minutes=row_minutes)
    official_row = official(row)
    return row if official_row is None else {**row, "official": official_row}


def official_scenes(scenes: list) -> list:
    """The test scenes the official column scores: every scene of a recording of at most
    OFFICIAL_SCENES, else a seeded OFFICIAL_SCENES of them (the same for every row), in order."""
    import numpy as np

    by_file: dict[str, list[int]] = {}
    for i, scene in enumerate(scenes):
        by_file.setdefault(scene.meta.scene_id.rpartition("/")[0], []).append(i)
    rng = np.random.default_rng(0)
    keep = []
    for name in sorted(by_file):
        idx = by_file[name]
        keep += idx if len(idx) <= OFFICIAL_SCENES else rng.choice(idx, OFFICIAL_SCENES, replace=False).tolist()
    return [scenes[i] for i in sorted(keep)]


def official(row: dict):
    """The official evaluator's figures for a row's model on ``official_scenes`` ({"scenes", "ade",
    "fde", "col_i", "col_ii"} as trajnetpp_official.score_folder gives them, and "ours": our ADE and
    FDE of the same scenes), or None without trajnetplusplustools."""
    import trajnetpp_official

    try:
        trajnetpp_official.tools()
    except ImportError:
        return None
    from socialpose_core.datasets import parse_data_spec
    from socialpose_core.datasets.trajnetpp_writer import write_evaluator_files
    from socialpose_core.engine.checkpoint import Checkpoint, resolve_checkpoint_path
    from socialpose_core.engine.evaluate import evaluate, predict_batches
    from socialpose_core.engine.run import load_data
    from socialpose_core.engine.trainer import split_scenes
    from socialpose_core.metrics import primary_ade, primary_fde

    run = Path(row["run"])
    config, model = Checkpoint(resolve_checkpoint_path(run / "baseline")).build_model()
    scenes = official_scenes(split_scenes(config, load_data(config.data, config.data_options))["test"])
    split = Path(parse_data_spec(config.data)[1])
    out, truth = run / "official" / "predictions", run / "official" / "truth"
    summary = write_evaluator_files(predict_batches(model, config, scenes), out, reference=split, split="test",
                                    truth_dir=truth)
    if summary["skipped"]:
        raise RuntimeError(f"{run}: the test recordings were not predicted: {summary['skipped']}")
    truth.mkdir(parents=True, exist_ok=True)
    for path in summary["files"]:  # a recording predicted whole is scored against its own file
        if path.name not in summary["partial"]:
            (truth / path.name).unlink(missing_ok=True)
            (truth / path.name).symlink_to((split / "test" / path.name).resolve())
    ours = evaluate(model, config, scenes, {"ade": primary_ade, "fde": primary_fde})["overall"]
    return {**trajnetpp_official.score_folder(truth, out, config.obs_len, config.pred_len), "ours": ours}


def collect(rows: dict) -> dict:
    out: dict = {}
    for key, r in rows.items():
        backbone, _, seed = key.partition("/seed")
        if "error" not in r and seed:
            out.setdefault(backbone, {})[int(seed)] = r
    return out


def per_seed(seeds: dict, metric: str) -> list[dict]:
    return [r["groups"][metric] for _, r in sorted(seeds.items())]


def table(rows: dict) -> list[str]:
    lines = ["| backbone | modes | seeds | test scenes (blocks) | ADE | FDE | best-of-K ADE / FDE | Col-II % | "
             "ADE against constant velocity | official evaluator |", "|---|---|---|---|---|---|---|---|---|---|"]
    found = collect(rows)
    cv = found.get("constant_velocity", {})
    for backbone in [b for b in BACKBONES if b in found]:
        seeds = found[backbone]
        first = next(iter(seeds.values()))
        modes = max(r.get("modes", 1) for r in seeds.values())
        best = (f"{stats.mean_text(stats.bootstrap_mean(per_seed(seeds, 'min_ade'))).split(' [')[0]} / "
                f"{stats.mean_text(stats.bootstrap_mean(per_seed(seeds, 'min_fde'))).split(' [')[0]}") if modes > 1 else "–"
        col = stats.bootstrap_mean(per_seed(seeds, "col_ii"))
        common = sorted(set(seeds) & set(cv))
        against = "–" if backbone == "constant_velocity" or not common else stats.gain_text(stats.bootstrap_gain(
            [cv[s]["groups"]["ade"] for s in common], [seeds[s]["groups"]["ade"] for s in common]))
        col_text = "–" if col["mean"] is None else f"{100 * col['mean']:.1f}"
        off_text = official_text([r["official"] for r in seeds.values() if r.get("official")])
        lines.append(f"| {backbone} | {modes} | {len(seeds)} | {first.get('test_scenes', '–')} "
                     f"({len(first['groups']['ade'])}) | {stats.mean_text(stats.bootstrap_mean(per_seed(seeds, 'ade')))} | "
                     f"{stats.mean_text(stats.bootstrap_mean(per_seed(seeds, 'fde')))} | {best} | "
                     f"{col_text} | {against} | {off_text} |")
    return lines


def official_text(figures: list[dict]) -> str:
    """The evaluator's ADE / FDE and Col-I / Col-II %, means over the seeds that have them."""
    if not figures:
        return NOT_MEASURED

    def mean(key):
        values = [f[key] for f in figures]
        return None if None in values else sum(values) / len(values)

    col_i = mean("col_i")
    ours = [f["ours"] for f in figures if "ours" in f]
    ours_text = (f" (ours {sum(o['ade'] for o in ours) / len(ours):.2f} / {sum(o['fde'] for o in ours) / len(ours):.2f})"
                 if len(ours) == len(figures) else "")
    return (f"{mean('ade'):.2f} / {mean('fde'):.2f}{ours_text}, Col-I {'–' if col_i is None else f'{100 * col_i:.1f}'} %, "
            f"Col-II {100 * mean('col_ii'):.1f} %; {figures[0]['scenes']} scenes, {len(figures)} seeds")


def stops(rows: dict) -> list[str]:
    lines = ["| backbone | per seed: how it stopped, optimiser steps, wall time |", "|---|---|"]
    for backbone, seeds in collect(rows).items():
        if backbone != "constant_velocity":
            lines.append(f"| {backbone} | {seeds_stop_text(seeds)} |")
    return lines


def write(rows: Rows, budget: str, seeds: list[int]):
    lines = [
        "# Trajnet++ real scenes, trajectory only, tested on whole recordings", "",
        f"Regenerate: `OMP_NUM_THREADS=1 python benchmarks/trajnetpp_real.py --budget {budget} --seeds "
        f"{','.join(map(str, seeds))} --minutes 60 --row-minutes 120` (one row per trained model, resumed where it "
        f"stopped; `--report-only` rewrites this file from benchmarks/results/trajnetpp_real-{budget}.json).", "",
        f"Budget `{budget}`; Trajnet++ protocol, observe 9, predict 12 at 2.5 fps (wildtrack's 2 fps resampled by "
        f"the reader). Test: the whole recordings {', '.join(TEST)}; training: the other recordings of "
        "../shared/data/trajnetpp-real/trajdata/train, validation a seeded tenth of their scenes. Our metrics: "
        "ADE/FDE of the primary pedestrian's most likely mode, metres; best-of-K for K > 1 modes; Col-II: "
        "the share of scenes whose predicted primary comes within 0.2 m of a neighbour's true path (socialpose_core/metrics.py). Each "
        "figure the mean over the seeds with its 95 % bootstrap interval (1000 resamples of blocks of "
        f"{BLOCK_SCENES} consecutive scenes of each test recording, and of the seeds; benchmarks/stats.py). "
        "Against constant velocity: the relative ADE change, paired by seed and block (negative: better than "
        "constant velocity), 'yes' where its whole interval is below 0, 'worse' where it is above, else 'no'. "
        "Official evaluator: the model's predictions of the test recordings written as Trajnet++'s evaluator reads "
        "them (`socialpose predict --format trajnetpp`'s writer) and scored with trajnetplusplustools as it scores "
        "them (benchmarks/trajnetpp_official.py): ADE / FDE of the most likely mode (in brackets our ADE / FDE of "
        "the same scenes), Col-I and Col-II, means over the seeds. The evaluator's reader grows with the square "
        f"of a file's overlapping scenes, so it scores at most {OFFICIAL_SCENES} scenes of each test recording (a "
        "seeded subset, the same for every row; the other columns score every test scene).", "",
    ]
    todo = [f"{b}/seed{s}" for s in seeds for b in BACKBONES]
    missing = [k for k in todo if k not in rows.rows]
    notes = ["", "## How each row's training stopped, and its wall time", "", *stops(rows.current())]
    if missing:
        notes += ["", f"Not measured yet: {len(missing)} of the {len(todo)} rows at seeds "
                  f"{','.join(map(str, seeds))}; rerun the command to continue."]
    notes += table_errors(rows)
    lines += report(rows, table, notes)
    report_path(budget).write_text("\n".join(lines) + "\n")


def main(argv=None):
    from pose_gain import seed_list

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", default=DEFAULT_BUDGET)
    parser.add_argument("--seeds", type=seed_list, default=DEFAULT_SEEDS, help="default 0,1,2")
    parser.add_argument("--minutes", type=float, default=40.0, help="start no new row after this long")
    parser.add_argument("--row-minutes", type=float, default=120.0,
                        help="wall-clock cap of one row's training, counted across resumes; keep it when resuming")
    parser.add_argument("--only", action="append", help="a backbone; repeatable")
    parser.add_argument("--report-only", action="store_true", help="rewrite the report from the stored rows")
    args = parser.parse_args(argv)
    rows = Rows(f"trajnetpp_real-{args.budget}")
    if args.report_only:
        return write(rows, args.budget, args.seeds)
    if not SOURCE.is_dir():
        sys.exit(f"{SOURCE} is absent")
    from pose_gain import ROW_ERRORS, check_budget
    from socialpose_core.plugins import get_manager

    check_budget(parser, args.budget)
    known = get_manager().backbones
    root = Path("runs") / "benchmarks" / f"trajnetpp_real-{args.budget}"
    todo = [(f"{b}/seed{s}", (b, args.budget, s, root, args.row_minutes)) for s in args.seeds for b in BACKBONES
            if b in known and not (args.only and b not in args.only)]
    rows.fill(todo, measure, lambda r: write(r, args.budget, args.seeds), args.minutes, errors=ROW_ERRORS)


if __name__ == "__main__":
    main()
