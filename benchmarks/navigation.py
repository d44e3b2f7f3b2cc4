"""benchmarks/navigation.md: robot crowd navigation (paper §IV-K) with and without (pose) prediction.

    OMP_NUM_THREADS=1 python benchmarks/navigation.py [--backbone autobots] [--budget converge] [--episodes 2000]
                                              [--source synthetic|"Bandai walkers"] [--report-only]
                                              [--predictors BASELINE POSE]

Trains (or, with ``--predictors``, takes already trained: e.g. the zoo's converged models) a
trajectory-only and a 3D-pose predictor (``socialpose run``'s pair, same budget and
seed; the paper's AutoBots by default, trained to convergence) on the synthetic crowd and on the
Bandai BVH clips (train split by clip), then runs the social-force robot on ``--episodes`` episodes
of each source: synthetic long crowd episodes, and crowds of several real Bandai walkers
(test-split clips) placed in one space. Rows: no prediction, the trajectory-only predictor, the
pose predictor, and two references (constant velocity, the true futures); below each table the
pose predictor's paired difference from the trajectory-only one (and from no prediction) with two
standard errors. Trained models are kept under --root in folders named by the code's digest and
reused only by the same code. Each source is a row of benchmarks/results/navigation.json
(``--report-only`` rewrites the Markdown from them).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402
from rows import ALL_SCENES, SHARED_DATA, Rows, claim_run, report, run_digest, stopped_by  # noqa: E402

BANDAI = SHARED_DATA / "bandai-motion-2-train"


def train_pair(backbone: str, data: str, budget: str, root: Path, log):
    """(trajectory-only, pose) checkpoints of one `socialpose run` pair, trained on the current code:
    the folder is named by the code's digest (rows.run_digest), so a pair of other code is never
    reused; a killed pair resumes from its checkpoints."""
    from socialpose_core.engine.run import compare

    digest = run_digest(backbone)
    folder = claim_run(root / f"{backbone}-{data.partition(':')[0]}-{budget}-{digest}", digest)
    paths = [folder / label / "checkpoints" / "best.safetensors" for label in ("baseline", "pose")]
    metrics = {}
    if not all(p.is_file() for p in paths) or not (folder / "metrics.json").is_file():
        start = time.perf_counter()
        result = compare(backbone, pose="3d", data=data, budget=budget, seed=0, name=folder.name, root=root,
                         resume=True, say=log, max_test=ALL_SCENES)
        metrics = {l: {**m.metrics["overall"], "stopped_by": getattr(m, "stopped_by", None) or stopped_by(m.metrics, folder, l),
                       "steps": m.steps}
                   for l, m in result.models.items()}
        log(f"trained {folder.name} in {time.perf_counter() - start:.0f} s")
    else:
        saved = json.loads((folder / "metrics.json").read_text())
        metrics = {l: {**v["overall"], "stopped_by": stopped_by(v, folder, l)} for l, v in saved.items() if l != "gain"}
    return paths, metrics


def given_pair(specs: list[str], source: str):
    """(trajectory-only, pose) checkpoints named by ``--predictors`` (files, model folders or zoo:NAME)
    and what they record of their training: the test metrics and how training ended, from the zoo
    entry or the run folder. Refused unless both were trained on ``source``'s reader with its
    default options (the navigation crowds are that split's test clips) at budget converge."""
    from socialpose_core.engine.checkpoint import Checkpoint, resolve_checkpoint_path
    from socialpose_core.datasets import parse_data_spec

    paths, metrics, configs = [], {}, []
    for label, spec in zip(("baseline", "pose"), specs):
        path = resolve_checkpoint_path(spec)
        config = Checkpoint(path).train_config()
        if parse_data_spec(config.data)[0] != parse_data_spec(source)[0] or config.data_options:
            raise SystemExit(f"--predictors {spec}: trained on {config.data} {config.data_options or ''}, not on "
                             f"{source} with its default options (whose test clips the navigation crowds use)")
        want = "none" if label == "baseline" else "3d"
        if config.pose != want:
            raise SystemExit(f"--predictors {spec}: a {config.pose} model where the {label} ({want}) is expected")
        if spec.startswith("zoo:"):
            from socialpose_zoo.entries import get

            entry = get(spec[len("zoo:"):])
            found = {**entry["test_metrics"], "stopped_by": entry["training"]["stopped_by"],
                     "steps": entry["training"]["steps"]}
        else:
            run = path.parent.parent.parent  # RUN/<model>/checkpoints/best.safetensors
            model = path.parent.parent.name
            saved = json.loads((run / "metrics.json").read_text())[model]
            found = {**saved["overall"], "stopped_by": stopped_by(saved, run, model)}
        paths.append(path)
        configs.append(config)
        metrics[label] = found
    if len({(c.backbone, c.budget, c.seed) for c in configs}) != 1:
        raise SystemExit("--predictors: the two models differ in backbone, budget or seed: "
                         + ", ".join(f"{c.backbone}/{c.budget}/seed {c.seed}" for c in configs))
    return paths, metrics, configs[0]


def paired_difference(outcomes: dict, label: str, base: str) -> dict:
    """``label`` minus ``base`` on the same episodes, with two standard errors of the paired mean:
    the collision rate (per episode 1 or 0) and the completion time over the episodes both complete."""
    a, b = outcomes[label], outcomes[base]
    hit = np.array([(x["result"] == "collision") - (y["result"] == "collision") for x, y in zip(a, b)], float)
    both = [(x["time_s"], y["time_s"]) for x, y in zip(a, b) if x["result"] == y["result"] == "success"]
    dt = np.array([x - y for x, y in both], float)
    base_rate = float(np.mean([y["result"] == "collision" for y in b]))
    base_time = float(np.mean([y for _, y in both])) if both else None

    def mean_se(d):
        return (float(d.mean()), float(2 * d.std(ddof=1) / np.sqrt(len(d)))) if len(d) > 1 else (None, None)

    (dc, sc), (dtm, st) = mean_se(hit), mean_se(dt)
    return {"label": label, "base": base, "episodes": len(hit), "collision": dc, "collision_2se": sc,
            "base_collision_rate": base_rate, "time_s": dtm, "time_2se": st, "time_episodes": len(dt),
            "base_time_s": base_time}


def difference_text(d: dict) -> str:
    def one(value, se, unit, scale, base):
        if value is None:
            return "–"
        outside = "outside" if abs(value) > se else "within"
        rel = f", {value / base * 100:+.0f} % of {base * scale:.1f}{unit}" if base else ""
        return f"{value * scale:+.2f}{unit} ± {se * scale:.2f} (2 SE; {outside} two standard errors{rel})"

    return (f"{d['label']} against {d['base']}, paired over the same episodes: collision rate "
            f"{one(d['collision'], d['collision_2se'], ' pp', 100, d['base_collision_rate'])} over {d['episodes']} "
            f"episodes; completion time {one(d['time_s'], d['time_2se'], ' s', 1, d['base_time_s'])} over the "
            f"{d['time_episodes']} episodes both complete.")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", default="converge")
    parser.add_argument("--episodes", type=int, default=2000,
                        help="per source (2000: two standard errors of a paired collision-rate difference about 2 pp)")
    parser.add_argument("--backbone", default="autobots")
    parser.add_argument("--source", action="append", choices=["synthetic", "Bandai walkers"], help="default both")
    parser.add_argument("--root", type=Path, default=Path("/tmp/socialpose-navigation-bench"))
    parser.add_argument("--gif", type=int, default=1, help="episodes animated per source (GIFs under --root)")
    parser.add_argument("--predictors", nargs=2, metavar=("BASELINE", "POSE"),
                        help="use these trained models (checkpoint, model folder or zoo:NAME; trajectory only, then "
                             "3D pose) instead of training a pair; with one --source")
    parser.add_argument("--report-only", action="store_true", help="rewrite navigation.md from the stored rows")
    args = parser.parse_args()
    if args.predictors and len(args.source or []) != 1:
        parser.error("--predictors: name the one --source they were trained for")
    rows = Rows("navigation")
    if not args.report_only:
        measure(rows, args)
    write(rows)


def measure(rows: Rows, args):
    from socialpose_navigation.command import run_navigation
    from socialpose_core.predictor import Predictor

    log = lambda *a: print(*a, flush=True)  # noqa: E731
    sources = [("synthetic", "synthetic", "synthetic"),
               ("Bandai walkers", f"bvh:{BANDAI}", f"bvh:{BANDAI}")]
    for title, data, source in sources:
        if args.source and title not in args.source:
            continue
        start = time.perf_counter()
        backbone, budget = args.backbone, args.budget
        if args.predictors:
            (base_path, pose_path), train_metrics, config = given_pair(args.predictors, data)
            backbone, budget = config.backbone, config.budget
        else:
            (base_path, pose_path), train_metrics = train_pair(backbone, data, budget, args.root, log)
        base, pose = Predictor.from_checkpoint(base_path), Predictor.from_checkpoint(pose_path)
        predictors = {f"w/ {backbone}": base, f"w/ {backbone} + 3D Pose": pose}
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
        labels = list(predictors)
        differences = [paired_difference(res["outcomes"], labels[1], labels[0]),
                       paired_difference(res["outcomes"], labels[1], "w/o trajectory prediction")]
        stops = {l: m.get("stopped_by") for l, m in train_metrics.items()}
        rows.add(title, {"backbone": backbone, "budget": budget, "episodes": res["episodes"],
                         "predictors": args.predictors or "trained by this script (train_pair)",
                         "differences": differences, "stopped_by": stops,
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
        "    OMP_NUM_THREADS=1 python benchmarks/navigation.py --backbone autobots --budget converge --episodes 2000", "",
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
        if isinstance(r.get("predictors"), list):
            lines += ["Predictors given with `--predictors`: " + " and ".join(f"`{p}`" for p in r["predictors"])
                      + " (not trained by this script).", ""]
        if r.get("stopped_by"):
            lines += ["Predictors' training ended by: " + "; ".join(
                f"{'trajectory only' if l == 'baseline' else '3D pose'} {v or 'unrecorded'}"
                for l, v in r["stopped_by"].items()) + ".", ""]
        lines += [f"- {difference_text(d)}" for d in r.get("differences", [])] + ([""] if r.get("differences") else [])
        if r["gifs"]:
            lines += ["GIFs (written under --root, not kept in the repository): "
                      + ", ".join(f"`{g}`" for g in r["gifs"]), ""]
    return lines[:-1]


if __name__ == "__main__":
    main()
