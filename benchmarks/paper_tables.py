"""benchmarks/paper_tables.md: every table and figure of the paper's experiments (§IV-F to §IV-K),
regenerated with ``socialpose experiment`` on the data available here.

    OMP_NUM_THREADS=1 python benchmarks/paper_tables.py [--table NAME ...] [--data synthetic|bandai]
                      [--budget small] [--backbone vanilla_lstm] [--set NAME=BUDGET ...] [--minutes 150]

Each table is its own experiment, run alone with ``--table NAME`` (repeatable); a table already
measured at the requested budget (benchmarks/results/paper_tables.json) is kept unless
``--redo``, so the script resumes per table, and trained models are cached in
runs/paper_tables/_models/ so a killed table resumes per model. ``--set main=tiny`` gives one
table its own budget. The figures are copied to benchmarks/paper_tables/.

Data: ``synthetic`` is the built-in crowd; ``bandai`` the real Bandai-Namco walks
(../shared/data/bandai-motion-2-train, split by clip). Where the paper's dataset is not here
(ACTEV, JRDB, Urban) the experiment marks its table as a stand-in.

Bandai's ``main`` table is not run: it is pose_gain.md's trajectory-only and 3D-pose rows at budget
converge (the models ``socialpose experiment main`` would train: the same data, split, budget and
seeds), laid out as the paper's table, so this report changes whenever those rows do: rewrite it
(``--report-only``) after pose_gain.py's.
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rows import HERE, SHARED_DATA, Deadline, Rows, provenance, stale_banner  # noqa: E402

DATA = {
    "synthetic": ("synthetic", {}),
    "bandai": (f"bvh:{SHARED_DATA / 'bandai-motion-2-train'}", {}),
}
# tables that need what a dataset lacks: pixel tracks (synthetic only), cyclists (none in Bandai)
NOT_FOR = {"bandai": {"pixel-space": "the Bandai walks have no camera pixel tracks",
                      "cyclists": "the Bandai walks hold no cyclists"}}
FIGURES = HERE / "paper_tables"
# The paper's analysis backbone is AutoBots: the analysis tables (noise, occlusion, joints, ablation)
# run on it, and `main` on the backbones listed here (every one on Bandai's few agents a scene; on the
# synthetic crowd those whose training fits this 2-core CPU).
BACKBONE = "autobots"
MAIN_BACKBONES = {
    "synthetic": "constant_velocity,vanilla_lstm,social_lstm,directional_lstm,dir_social_lstm,autobots",
}
# tables laid out from another benchmark's rows instead of run (module docstring)
FROM_POSE_GAIN = {"bandai": {"main"}}
# no figure of its own: the step times it refers to are speed.md's rows
MACHINE_NOTE = (
    "Each table names the backbone it ran on (`--backbone`, default AutoBots, the paper's analysis backbone) and "
    "its budget; at `--budget converge` each model trains until its validation ADE stops improving (with step "
    "and wall-clock caps, docs/training.md). Tables measured before that default name their own backbone "
    "(the vanilla LSTM at budget small, when AutoBots' training did not fit this CPU). `main` runs the "
    "backbones listed in its command; with a GPU: `python benchmarks/paper_tables.py --opt main:backbones=` "
    "(empty: every registered backbone).")
ROOT = HERE.parent / "runs" / "paper_tables"


def tables() -> list[str]:
    from socialpose_experiments import EXPERIMENTS

    return list(EXPERIMENTS)


def run_table(name: str, data_key: str, budget: str, say, backbone=None, options=None) -> dict:
    from socialpose_experiments import run_experiment

    data = DATA[data_key][0]
    out = ROOT / data_key
    start = time.perf_counter()
    info = run_experiment(name, data=data, data_options=dict(DATA[data_key][1]), budget=budget, out=out, say=say,
                          backbone=backbone, options=options)
    report = (out / name / "report.md").read_text()
    figures = []
    for png in sorted((out / name).glob("*.png")):
        target = FIGURES / data_key / name / png.name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(png, target)
        figures.append(str(target.relative_to(HERE)))
    return {"budget": budget, "backbone": info["backbone"], "options": options or {}, "report": report, "figures": figures, "seconds": time.perf_counter() - start,
            "stand_in": info["stand_in"], "dataset": info["dataset"], "protocol": info["protocol"],
            "models": {k: {"steps": v["steps"], "train_seconds": v["train_seconds"], "cached": v["cached"]}
                       for k, v in info["models"].items()}}


def main_from_pose_gain() -> list[str]:
    """Bandai's ``main`` section: pose_gain.md's current converge rows in the paper's layout."""
    import pose_gain
    import stats
    from socialpose_experiments import EXPERIMENTS
    from socialpose_experiments.accuracy import PAPER_MAIN, PAPER_ORDER
    from socialpose_experiments.common import POSE_TEXT, display, markdown_table

    rows = Rows("pose_gain-converge").current()
    found = pose_gain.collect(rows)
    ours, used = [], {}

    def mean(seeds, metric):
        return stats.mean_text(stats.bootstrap_mean([r["groups"][metric] for _, r in sorted(seeds.items())]))

    for name in ("constant_velocity", *PAPER_ORDER):
        variants = found.get((pose_gain.BANDAI, name), {})
        for variant in ("none",) if name == "constant_velocity" else ("none", "3d"):
            seeds = variants.get(variant)
            if not seeds:
                continue
            used.update({f"{pose_gain.BANDAI}/{name}/{variant}/seed{s}": rows[f"{pose_gain.BANDAI}/{name}/{variant}/seed{s}"]
                         for s in seeds})
            label = display(name) if variant == "none" else f"{display(name)} + Pose encoder (ours)"
            gains = "–"
            if variant != "none" and variants.get("none"):
                gains = " / ".join(stats.gain_text(stats.bootstrap_gain(*pose_gain.paired(seeds, variants["none"], m)))
                                   for m in ("ade", "fde"))
            ours.append([label, POSE_TEXT[variant], f"{mean(seeds, 'ade')} / {mean(seeds, 'fde')}", str(len(seeds)),
                         gains])
    if not ours:
        return []
    any_row = next(iter(used.values()))
    return [f"### main — {EXPERIMENTS['main'].paper}", "",
            "**From pose_gain.md's rows**, not trained again: each backbone's trajectory-only and 3D-pose models at "
            "budget `converge` (until validation ADE stops improving; 'capped' rows are marked there), the models "
            "`socialpose experiment main --data bvh:../shared/data/bandai-motion-2-train --budget converge` would "
            f"train, scored on all {any_row['test_scenes']} test scenes of {len(any_row['groups']['ade'])} held-out "
            "clips. ADE / FDE: the mean over the seeds measured, with its 95 % bootstrap interval over clips and "
            "seeds; gain: paired by seed and clip, 'yes' where its whole interval is below 0 (benchmarks/stats.py). "
            "A backbone without rows yet is not listed (pose_gain.md says which rows are still to measure).", "",
            *provenance(used), "",
            "#### Ours", "",
            markdown_table(["Model", "Input Modality", "Bandai ADE / FDE", "seeds", "gain ADE / FDE"], ours), "",
            "#### The paper's table (for its layout; its numbers, on its data)", "",
            markdown_table(["Model", "Input Modality", "JTA ADE/FDE", "Human3.6M ADE/FDE", "Urban ADE/FDE"], PAPER_MAIN),
            "", "Table \"Quantitative results\" of the paper (ground-truth 3D pose, metres).", ""]


def _body(report: str, data_key: str, name: str) -> str:
    """The report's sections, one heading level down, figure links pointing at benchmarks/paper_tables/."""
    lines = report.splitlines()
    body = re.sub(r"/[^\s`'\"]*/shared/data", "../shared/data", "\n".join(lines[1:]))  # no title, no local paths
    body = re.sub(r"^## ", "#### ", body, flags=re.M)
    body = re.sub(r"\]\(([^)/]+\.png)\)", rf"](paper_tables/{data_key}/{name}/\1)", body)
    return body.strip()


def _budget_text(name: str) -> str:
    from socialpose_core.engine.budgets import get_budget

    try:
        b = get_budget(name)
    except ValueError:
        return "a budget this code does not define"
    if b.max_steps is None:
        return "the backbones' own epochs on every scene"
    return f"{b.max_steps} optimiser steps, at most {b.max_train} training scenes"


def _totals(rows: Rows) -> str:
    """How long each dataset's tables took, where they share one budget."""
    out = ""
    for data_key in DATA:
        ours = [r for key, r in rows.rows.items() if key.startswith(f"{data_key}/")]
        budgets = {r["budget"] for r in ours}
        if len(budgets) == 1:
            hours = sum(r["seconds"] for r in ours) / 3600
            out += f" The {data_key} tables at budget {budgets.pop()} took {hours:.1f} h in all."
    return out


def _cached(r: dict) -> str:
    models = r.get("models", {})
    n = sum(1 for m in models.values() if m.get("cached"))
    return f" ({n} of its {len(models)} models trained by an earlier table, loaded from the cache)" if n else ""


def write(rows: Rows, budget_default: str):
    from socialpose_experiments import EXPERIMENTS

    lines = ["# The paper's tables, regenerated", "",
             "Every table and figure of the Social-Pose paper's experiments (§IV-F to §IV-K), each from its own "
             "`socialpose experiment NAME` run. Each section gives the command that regenerates it, the budget it "
             "ran at, our table, and the paper's table beside it for its layout (the paper's numbers are on its "
             "datasets — JTA, Human3.6M, Urban, JRDB, ACTEV — not on ours). Budgets name compute, not quality: "
             f"at `{budget_default}` ({_budget_text(budget_default)}) the models are not trained to the paper's "
             "schedule, so compare rows within a table, not with the paper's values.", "",
             f"Regenerate: `OMP_NUM_THREADS=1 python benchmarks/paper_tables.py --budget {budget_default} --data DATA` "
             "with DATA `synthetic` or `bandai` (resumes per table; `--table NAME` reruns one; `--redo` "
             "measures again; `--report-only` rewrites this file from benchmarks/results/paper_tables.json)."
             + _totals(rows), "", *provenance(rows.rows), "", MACHINE_NOTE, ""]
    stale = rows.stale()
    if stale:
        lines += [f"**{len(stale)} of the {len(rows.rows)} tables below are stale** (each says so under its heading, "
                  "with the reason and the commit it was measured at); rerun them to replace them.", ""]
    missing = []
    for data_key in DATA:
        present = [n for n in EXPERIMENTS if f"{data_key}/{n}" in rows.rows]
        if not present:
            continue
        lines += [f"## Data: {data_key}", ""]
        for name in EXPERIMENTS:
            key = f"{data_key}/{name}"
            if name in FROM_POSE_GAIN.get(data_key, ()):
                lines += main_from_pose_gain()
                continue
            r = rows.rows.get(key)
            if r is None:
                if name not in NOT_FOR.get(data_key, {}):
                    missing.append(key)
                continue
            data, _ = DATA[data_key]
            data_arg = "" if data == "synthetic" else f" --data {data.replace(str(SHARED_DATA), '../shared/data')}"
            opts = "".join(f" --opt {k}={v}" for k, v in r.get("options", {}).items())
            banner = stale_banner(r)
            lines += [f"### {name} — {EXPERIMENTS[name].paper}" + " (stale)" * bool(banner), "",
                      *([banner, ""] if banner else []),
                      f"`socialpose experiment {name}{data_arg} --budget {r['budget']} --backbone {r['backbone']}{opts}` "
                      f"— budget **{r['budget']}**, "
                      f"{r['seconds']:.0f} s of wall time" + _cached(r) + ".", "",
                      _body(r["report"], data_key, name), ""]
        for name, why in NOT_FOR.get(data_key, {}).items():
            lines += [f"### {name} — not run on {data_key}", "", why + ".", ""]
    if missing:
        lines += ["## Not run yet", "", "These tables have no result yet (run out of the time box): "
                  + ", ".join(f"`{m}`" for m in missing) + ".", ""]
    (HERE / "paper_tables.md").write_text("\n".join(lines))


def table_options(name: str, data_key: str, given: dict) -> dict | None:
    defaults = {"backbones": MAIN_BACKBONES[data_key]} if name == "main" and data_key in MAIN_BACKBONES else {}
    return {**defaults, **given.get(name, {})} or None


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--table", action="append", help="a table (experiment name); repeatable; default all")
    parser.add_argument("--data", action="append", choices=sorted(DATA), help="default: synthetic")
    parser.add_argument("--budget", default="small")
    parser.add_argument("--set", action="append", default=[], help="NAME=BUDGET: one table's own budget")
    parser.add_argument("--backbone", default=BACKBONE, help=f"the analysis tables' model (default {BACKBONE})")
    parser.add_argument("--opt", action="append", default=[],
                        help="NAME:key=value: an experiment option (main:backbones defaults to MAIN_BACKBONES)")
    parser.add_argument("--minutes", type=float, default=150.0, help="start no new table after this long")
    parser.add_argument("--redo", action="store_true", help="run tables already measured at their budget again")
    parser.add_argument("--report-only", "--write-only", dest="report_only", action="store_true",
                        help="only rewrite paper_tables.md from the stored results")
    args = parser.parse_args(argv)
    rows = Rows("paper_tables")
    own = dict(s.split("=", 1) for s in args.set)
    opts: dict = {}
    for o in args.opt:
        table, _, kv = o.partition(":")
        opts.setdefault(table, {}).update([kv.split("=", 1)])
    if not args.report_only:
        deadline = Deadline(args.minutes)
        names = args.table or tables()
        for data_key in args.data or ["synthetic"]:
            for name in names:
                if name in NOT_FOR.get(data_key, {}):
                    continue
                if name in FROM_POSE_GAIN.get(data_key, ()):
                    print(f"{data_key}/{name}: laid out from pose_gain.md's rows (run benchmarks/pose_gain.py)")
                    continue
                key, budget = f"{data_key}/{name}", own.get(name, args.budget)
                same = rows.done(key) and rows.rows[key]["budget"] == budget and rows.rows[key].get("backbone") == args.backbone
                if same and not args.redo:
                    print(f"{key}: kept ({budget})")
                    continue
                if deadline.passed():
                    print(f"{key}: past the time box; rerun to continue")
                    continue
                print(f"{key}: running at {budget} ...", flush=True)
                value = run_table(name, data_key, budget, say=lambda s: print("   ", s, flush=True),
                                  backbone=args.backbone, options=table_options(name, data_key, opts))
                rows.add(key, value)  # merges tables another invocation added meanwhile
                write(rows, args.budget)
    write(rows, args.budget)


if __name__ == "__main__":
    main()
