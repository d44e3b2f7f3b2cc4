"""benchmarks/navigation.md: robot crowd navigation (paper §IV-K) with and without (pose) prediction.

    OMP_NUM_THREADS=1 python benchmarks/navigation.py [--budget tiny] [--episodes 300] [--backbone vanilla_lstm]
                                              [--report-only]

Trains a trajectory-only and a 3D-pose predictor (``socialpose run``'s pair, same budget and
seed) on the synthetic crowd and on the Bandai BVH clips (train split by clip), then runs the
social-force robot on 300 episodes of each source: synthetic long crowd episodes, and crowds of
several real Bandai walkers (test-split clips) placed in one space. Rows: no prediction, the
trajectory-only predictor, the pose predictor, and two references (constant velocity, the true
futures). Trained models are kept under --root and reused when the script runs again. Each source
is a row of benchmarks/results/navigation.json (``--report-only`` rewrites the Markdown from them).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from rows import SHARED_DATA, Rows, report  # noqa: E402

BANDAI = SHARED_DATA / "bandai-motion-2-train"


def train_pair(backbone: str, data: str, budget: str, root: Path, log):
    """(trajectory-only, pose) checkpoints of one `socialpose run` pair; reused when present."""
    from socialpose_core.engine.run import compare

    name = f"{backbone}-{data.partition(':')[0]}-{budget}"
    folder = root / name
    paths = [folder / label / "checkpoints" / "best.safetensors" for label in ("baseline", "pose")]
    metrics = {}
    if not all(p.is_file() for p in paths):
        start = time.perf_counter()
        result = compare(backbone, pose="3d", data=data, budget=budget, seed=0, name=name, root=root,
                         resume=folder.exists(), say=log)
        metrics = {l: m.metrics["overall"] for l, m in result.models.items()}
        log(f"trained {name} in {time.perf_counter() - start:.0f} s")
    elif (folder / "metrics.json").is_file():
        metrics = {l: v["overall"] for l, v in json.loads((folder / "metrics.json").read_text()).items() if l != "gain"}
    return paths, metrics


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", default="tiny")
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--backbone", default="vanilla_lstm")
    parser.add_argument("--root", type=Path, default=Path("/tmp/socialpose-navigation-bench"))
    parser.add_argument("--gif", type=int, default=1, help="episodes animated per source (GIFs under --root)")
    parser.add_argument("--report-only", action="store_true", help="rewrite navigation.md from the stored rows")
    args = parser.parse_args()
    rows = Rows("navigation")
    if not args.report_only:
        measure(rows, args)
    write(rows)


def measure(rows: Rows, args):
    from socialpose_core.navigation.command import run_navigation
    from socialpose_core.predictor import Predictor

    log = lambda *a: print(*a, flush=True)  # noqa: E731
    sources = [("synthetic", "synthetic", "synthetic"),
               ("Bandai walkers", f"bvh:{BANDAI}", f"bvh:{BANDAI}")]
    for title, data, source in sources:
        start = time.perf_counter()
        (base_path, pose_path), train_metrics = train_pair(args.backbone, data, args.budget, args.root, log)
        base, pose = Predictor.from_checkpoint(base_path), Predictor.from_checkpoint(pose_path)
        predictors = {f"w/ {args.backbone}": base, f"w/ {args.backbone} + 3D Pose": pose}
        simulated = time.perf_counter()
        out = args.root / f"navigation-{source.partition(':')[0]}"
        res = run_navigation(episodes=args.episodes, source=source, gif=args.gif, out=out, seed=0,
                             extra=("cv", "oracle"), predictors=predictors, say=log)
        ade = {l: (m.get("ade"), m.get("fde")) for l, m in train_metrics.items()}
        fit = ""
        if ade:
            fit = ("Predictors' test ADE / FDE on the source's scenes: " + "; ".join(
                f"{'trajectory only' if l == 'baseline' else '3D pose'} {a:.3f} / {f:.3f} m"
                for l, (a, f) in ade.items() if a is not None) + ".")
        rows.add(title, {"backbone": args.backbone, "budget": args.budget, "episodes": res["episodes"],
                         "common_episodes": res["common_episodes"], "table": res["table"],
                         "gifs": [Path(g).name for g in res["gifs"]], "fit": fit, "protocol": pose.protocol.describe(),
                         "simulated_seconds": time.perf_counter() - simulated, "seconds": time.perf_counter() - start})
        log(res["table"])


def write(rows: Rows):
    measured = list(rows.rows.values())
    setups = sorted({(r["backbone"], r["budget"], r["episodes"]) for r in measured})
    backbones = " or ".join(f"`{b}`" for b in sorted({b for b, _, _ in setups})) or "`vanilla_lstm`"
    budgets = " or ".join(f"`{b}`" for b in sorted({b for _, b, _ in setups})) or "`tiny`"
    seconds = [r["seconds"] for r in measured if "seconds" in r]
    lines = [
        "# Robot navigation with pose-aware prediction (paper §IV-K)", "",
        "Regenerate (`--report-only` rewrites this file from benchmarks/results/navigation.json)"
        + (f"; the rows' measuring took {sum(seconds):.0f} s" if seconds else "") + ":", "",
        "    OMP_NUM_THREADS=1 python benchmarks/navigation.py", "",
        "A social-force robot (Helbing & Molnár 1995, CrowdNav's constants) crosses the episodes of each "
        "source from (x, y − 5) to (x, y + 5) around an ego pedestrian's last observed position; pedestrians replay "
        "their tracks and do not react to the robot. CrowdNav's conventions: radii 0.3 m, preferred (and top) "
        "speed 1 m/s, step 0.25 s, timeout 25 s, an episode ends at its first collision. With a predictor, each "
        "sensed pedestrian's predicted future repels the robot (docs/navigation.md); the predictor is called every "
        "step (0.25 s) on the latest observed window. The same episodes for every row.", "",
        f"Predictors: {backbones} trained with `socialpose run`'s pair (trajectory only, + 3D pose), budget "
        f"{budgets}, seed 0, on each source's own training data (synthetic scenes; Bandai clips of the "
        "reader's train split — the navigation crowds use test-split clips only). Reference rows: constant velocity "
        "(the last observed displacement repeated) and the true future positions (an upper bound on what a "
        "predictor can add to this navigator).", "",
        "Completion time: mean over each row's successful episodes (CrowdNav), the robot's start from rest "
        "included; time, common episodes: over the episodes every row completes. Min distance: mean over "
        "episodes of the closest robot–pedestrian centre distance (collisions are below 0.6 m). Changes in "
        "parentheses are relative to the row without prediction. Each collision rate is a fraction of its "
        "section's episodes, so compare rows with its sampling error in mind.", "",
        *report(rows, sections), "",
    ]
    (HERE / "navigation.md").write_text("\n".join(lines))
    print(f"wrote {HERE / 'navigation.md'}")


def sections(rows: dict) -> list[str]:
    lines = []
    for title, r in rows.items():
        lines += [f"### {title}", "",
                  f"{r['episodes']} episodes; predictor `{r['backbone']}` at budget `{r['budget']}`, protocol "
                  f"{r['protocol']}; {r['common_episodes']} episodes completed by every row; simulated in "
                  f"{r['simulated_seconds']:.0f} s. {r['fit']}".rstrip(), "", r["table"], ""]
        if r["gifs"]:
            lines += ["GIFs (written under --root, not kept in the repository): "
                      + ", ".join(f"`{g}`" for g in r["gifs"]), ""]
    return lines[:-1]


if __name__ == "__main__":
    main()
