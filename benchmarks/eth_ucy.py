"""benchmarks/eth_ucy.md: the ETH/UCY leave-one-out protocol, trajectory only, beside published figures.

    OMP_NUM_THREADS=1 python benchmarks/eth_ucy.py [--budget small] [--minutes 40] [--only NAME] [--scene NAME]
                                           [--report-only]

``--only`` and ``--scene`` (each repeatable) pick rows, so two processes can fill one table.

Observe 8, predict 12 at 2.5 fps; ADE/FDE averaged over all agents of the test scenes (as published);
multimodal models report the best of their K modes per agent (Social-GAN: best of 20). Resumes per
row from benchmarks/results/eth_ucy-<budget>.json; ``--report-only`` rewrites the Markdown from it.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rows import SHARED_DATA, Rows, fmt, report  # noqa: E402

SCENES = ["eth", "hotel", "univ", "zara1", "zara2"]
BACKBONES = ["constant_velocity", "vanilla_lstm", "social_lstm", "directional_lstm", "social_gan",
             "autobots", "trajectory_transformer", "eqmotion"]
# Social-GAN paper (Gupta et al. 2018), Table 1, 8 + 12, averages over the five scenes.
PUBLISHED = {
    "vanilla_lstm": ("LSTM", 0.70, 1.52),
    "social_lstm": ("S-LSTM", 0.72, 1.54),
    "social_gan": ("S-GAN best of 20", 0.58, 1.18),
}
SEED = 0
ALL_SCENES = 10**9  # the published protocol tests on every test scene, beyond the budget's cap


def measure(backbone, scene, budget, root):
    from socialpose_core.engine.run import compare

    start = time.perf_counter()
    result = compare(backbone, pose="none", data=f"eth_ucy:{SHARED_DATA / 'eth-ucy'}", data_options={"test": scene},
                     budget=budget, seed=SEED, name=f"{backbone}-{scene}", root=root, resume=True, say=lambda *_: None,
                     max_test=ALL_SCENES)
    m = result.models["baseline"].metrics
    o = m["overall"]
    multimodal = m.get("modes", 1) > 1
    return {"ade": o["min_ade_all"] if multimodal else o["ade_all"], "fde": o["min_fde_all"] if multimodal else o["fde_all"],
            "modes": m.get("modes", 1), "test_scenes": m["count"], "seconds": time.perf_counter() - start,
            "epochs": epochs(backbone, budget)}


def epochs(backbone: str, budget: str) -> str:
    """Passes over the kept training scenes (every leave-one-out training split has more than the cap)."""
    from socialpose_core.engine.budgets import get_budget
    from socialpose_core.plugins import get_manager

    b, cls = get_budget(budget), get_manager().backbone(backbone)
    if backbone == "constant_velocity":
        return "–"
    if b.max_steps is None or b.max_train is None:
        return str(cls.train_defaults.epochs)
    return f"{b.max_steps * cls.train_defaults.batch_size / b.max_train:.1f}"


def write(rows: Rows, budget: str):
    lines = [
        "# ETH/UCY leave-one-out, trajectory only", "",
        f"Regenerate: `OMP_NUM_THREADS=1 python benchmarks/eth_ucy.py --budget {budget}` (resumes per row; "
        f"`--report-only` rewrites this file from benchmarks/results/eth_ucy-{budget}.json).", "",
        f"Budget `{budget}` (optimiser steps and training scenes capped, see docs/design.md), "
        f"seed {SEED}; observe 8, predict 12 at 2.5 fps; ADE/FDE in metres over all agents of all test scenes; "
        "models with K > 1 modes report each agent's best of K. Data: ../shared/data/eth-ucy "
        "(as redistributed by the Social-GAN authors).", "",
        "Each window of a recording gives one scene per pedestrian fully seen over it (its primary), with the "
        "others seen at its last observed step; a scene's ADE is the mean over all its agents with a known "
        "future and the table averages the scenes, so a window counts once per fully seen pedestrian, as the "
        "published figures count every agent of every window. Epochs: passes over the training scenes the "
        "budget keeps (optimiser steps × batch / training scenes).", "",
    ]
    notes = []
    missing = [f"{b}/{s}" for b in BACKBONES for s in SCENES if f"{b}/{s}" not in rows.rows]
    if missing:
        notes += ["", f"Not measured yet ({len(missing)} rows; rerun the command to continue): " + ", ".join(missing) + "."]
    seconds = [r["seconds"] for r in rows.rows.values() if "seconds" in r]
    if seconds:
        notes += ["", f"Wall time per measured row: {min(seconds):.0f}–{max(seconds):.0f} s on a shared, loaded machine."]
    lines += report(rows, table, notes)
    (Path(__file__).resolve().parent / "eth_ucy.md").write_text("\n".join(lines) + "\n")


def table(rows: dict) -> list[str]:
    lines = ["| backbone | epochs | " + " | ".join(SCENES) + " | average | published (Social-GAN Table 1) |",
             "|---|---|" + "---|" * (len(SCENES) + 2)]
    for backbone in BACKBONES:
        cells, ades, fdes, passes = [], [], [], set()
        for scene in SCENES:
            r = rows.get(f"{backbone}/{scene}")
            if r is None:
                cells.append("–")
                continue
            cells.append(f"{fmt(r['ade'])} / {fmt(r['fde'])}")
            ades.append(r["ade"])
            fdes.append(r["fde"])
            passes.add(r.get("epochs", "unrecorded"))
        if not ades:
            continue
        avg = f"{sum(ades) / len(ades):.2f} / {sum(fdes) / len(fdes):.2f}" if len(ades) == len(SCENES) else "(partial)"
        pub = PUBLISHED.get(backbone)
        lines.append(f"| {backbone} | {' or '.join(sorted(passes))} | " + " | ".join(cells) + f" | {avg} | "
                     + (f"{pub[0]}: {pub[1]:.2f} / {pub[2]:.2f}" if pub else "–") + " |")
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", default="small")
    parser.add_argument("--minutes", type=float, default=40.0)
    parser.add_argument("--only", action="append", help="a backbone; repeatable")
    parser.add_argument("--scene", action="append", choices=SCENES, help="a left-out scene; repeatable")
    parser.add_argument("--report-only", action="store_true", help="rewrite eth_ucy.md from the stored rows")
    args = parser.parse_args()
    if args.report_only:
        return write(Rows(f"eth_ucy-{args.budget}"), args.budget)
    if not (SHARED_DATA / "eth-ucy").is_dir():
        sys.exit(f"{SHARED_DATA / 'eth-ucy'} is absent")
    from socialpose_core.plugins import get_manager

    known = get_manager().backbones
    root = Path("runs") / "benchmarks" / f"eth_ucy-{args.budget}"
    todo = [(f"{backbone}/{scene}", (backbone, scene, args.budget, root)) for backbone in BACKBONES for scene in SCENES
            if backbone in known and not (args.only and backbone not in args.only)
            and not (args.scene and scene not in args.scene)]
    Rows(f"eth_ucy-{args.budget}").fill(todo, measure, lambda rows: write(rows, args.budget), args.minutes)


if __name__ == "__main__":
    main()
