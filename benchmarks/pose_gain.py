"""benchmarks/pose_gain.md: every backbone without pose, with 2D and with 3D pose, same seed and budget.

    OMP_NUM_THREADS=1 python benchmarks/pose_gain.py [--budget small] [--minutes 40] [--only NAME] [--report-only]

Rows already measured (benchmarks/results/pose_gain-<budget>.json) are kept; rerun to fill the rest;
``--report-only`` rewrites the Markdown from them without measuring.
Data: the synthetic crowd (built in) and the real Bandai walks (../shared/data/bandai-motion-2-train,
split by clip with a fixed seed, 4 + 12 steps at 5 fps; 2D from the reader's virtual camera).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rows import SHARED_DATA, Rows, fmt, gain, report  # noqa: E402

BACKBONES = ["constant_velocity", "vanilla_lstm", "social_lstm", "directional_lstm", "dir_social_lstm",
             "social_gan", "directional_gan", "autobots", "trajectory_transformer", "eqmotion", "social_transmotion"]
DATASETS = {
    "synthetic": ("synthetic", {}),
    "bandai-2 (real)": (f"bvh:{SHARED_DATA / 'bandai-motion-2-train'}", {}),
}
SEED = 0


def measure(backbone: str, data: str, options: dict, budget: str, root: Path) -> dict:
    from socialpose_core.engine.run import compare

    out, start = {}, time.perf_counter()
    quiet = lambda *_: None  # noqa: E731
    three = compare(backbone, pose="3d", data=data, data_options=options, budget=budget, seed=SEED,
                    name=f"{backbone}-3d", root=root, resume=True, say=quiet)
    for label, key in (("baseline", "none"), ("pose", "3d")):
        if label in three.models:
            o = three.models[label].metrics["overall"]
            out[key] = {"ade": o["ade"], "fde": o["fde"]}
    if "3d" in out:
        two = compare(backbone, pose="2d", data=data, data_options=options, budget=budget, seed=SEED,
                      name=f"{backbone}-2d", root=root, resume=True, baseline=False, say=quiet)
        if "pose" in two.models:
            o = two.models["pose"].metrics["overall"]
            out["2d"] = {"ade": o["ade"], "fde": o["fde"]}
    out["seconds"] = time.perf_counter() - start
    out["test_scenes"] = three.models["baseline"].metrics["count"]
    return out


def write(rows: Rows, budget: str):
    lines = [
        "# Pose gain: each backbone without pose, with 2D and with 3D pose", "",
        f"Regenerate: `OMP_NUM_THREADS=1 python benchmarks/pose_gain.py --budget {budget}` (resumes per row; "
        f"results kept in benchmarks/results/pose_gain-{budget}.json; `--report-only` rewrites this file from them).", "",
        f"Budget `{budget}` for every model, seed {SEED}; the pose models and their "
        "trajectory-only twins share every setting but the pose. ADE/FDE: most likely mode of the primary agent, "
        "metres (the GANs' k modes are equally likely, so theirs is one sample, the first); gain = relative change "
        "against trajectory only (negative is better). constant_velocity ignores "
        "pose (its rows are a check). Bandai: 3D from the motion capture, 2D from the bvh reader's virtual "
        "camera, placed from each clip's first frame (docs/datasets.md).", "",
    ]
    missing = [f"{d}/{b}" for d in DATASETS for b in BACKBONES if f"{d}/{b}" not in rows.rows]
    notes = ["", f"Not measured yet ({len(missing)} rows): " + ", ".join(missing) + "."] if missing else []
    lines += report(rows, table, notes)
    (Path(__file__).resolve().parent / "pose_gain.md").write_text("\n".join(lines) + "\n")


def table(rows: dict) -> list[str]:
    lines = ["| data | backbone | test scenes | traj. only ADE/FDE | + 2D ADE/FDE | gain ADE | + 3D ADE/FDE | gain ADE | gain FDE |",
             "|---|---|---|---|---|---|---|---|---|"]
    for key in sorted(rows, key=lambda k: (k.split("/")[0], BACKBONES.index(k.split("/")[1]) if k.split("/")[1] in BACKBONES else 99)):
        r = rows[key]
        data, backbone = key.split("/", 1)
        if "error" in r:
            lines.append(f"| {data} | {backbone} | – | {r['error']} | | | | | |")
            continue
        n, d2, d3 = r.get("none", {}), r.get("2d", {}), r.get("3d", {})
        lines.append(
            f"| {data} | {backbone} | {r.get('test_scenes', '–')} | {fmt(n.get('ade'))} / {fmt(n.get('fde'))} | "
            f"{fmt(d2.get('ade'))} / {fmt(d2.get('fde'))} | {gain(n.get('ade'), d2.get('ade'))} | "
            f"{fmt(d3.get('ade'))} / {fmt(d3.get('fde'))} | {gain(n.get('ade'), d3.get('ade'))} | "
            f"{gain(n.get('fde'), d3.get('fde'))} |")
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", default="small")
    parser.add_argument("--minutes", type=float, default=40.0, help="start no new row after this long")
    parser.add_argument("--only", action="append", help="backbone(s) to measure")
    parser.add_argument("--data", action="append", help="dataset label(s) to measure")
    parser.add_argument("--report-only", action="store_true", help="rewrite pose_gain.md from the stored rows")
    args = parser.parse_args()
    if args.report_only:
        return write(Rows(f"pose_gain-{args.budget}"), args.budget)
    from socialpose_core.plugins import get_manager

    known = get_manager().backbones
    root = Path("runs") / "benchmarks" / f"pose_gain-{args.budget}"
    todo = []
    for label, (data, options) in DATASETS.items():
        if args.data and label not in args.data:
            continue
        if data.startswith("bvh:") and not Path(data[4:]).is_dir():
            print(f"skipping {label}: {data[4:]} is absent")
            continue
        todo += [(f"{label}/{backbone}", (backbone, data, options, args.budget, root / label.split()[0]))
                 for backbone in BACKBONES if backbone in known and not (args.only and backbone not in args.only)]
    Rows(f"pose_gain-{args.budget}").fill(todo, measure, lambda rows: write(rows, args.budget), args.minutes)


if __name__ == "__main__":
    main()
