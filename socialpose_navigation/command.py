"""`socialpose navigate`: the social-force navigator without prediction, with a trajectory-only
predictor and with a pose predictor, on the same episodes; the paper's table and GIFs.

``run_navigation`` is the Python entry point; ``navigate`` is the typer command (registered by
plugin.py through ``register_commands``). Heavy imports happen inside the functions.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Callable, Optional, Sequence

import typer

from socialpose_core.cli_support import runtime, user_errors

EPISODES_PER_CROWD = 5  # trials drawn from each recorded crowd (different egos and start times)
EXTRA_ROWS = ("cv", "oracle")
OUTCOMES = "outcomes"  # under --out: each method's outcomes, so a killed run resumes
CHUNK_EPISODES = 200  # episodes simulated in one batch and stored together: a killed run resumes per chunk


def load_source(source: str, count: int, seed: int = 1000):
    """Crowds for ``source``: "synthetic" or "bvh:PATH" (Bandai-style BVH walkers composed into crowds)."""
    from socialpose_core.datasets import DataError
    from socialpose_navigation.crowd import bandai_crowds, synthetic_crowds

    name, _, path = source.partition(":")
    if name == "synthetic":
        return synthetic_crowds(count, duration_s=60.0, seed=seed)
    if name in ("bvh", "bandai"):
        if not path:
            raise DataError(f"--source {source!r}: expected bvh:PATH to a folder of BVH clips")
        if not Path(path).exists():
            raise DataError(f"--source {source!r}: no such file or folder {path!r}")
        return bandai_crowds(path, count, duration_s=40.0, seed=seed)
    raise DataError(f"--source {source!r}: expected synthetic or bvh:PATH")


def _find_baseline(checkpoint) -> Optional[Path]:
    """The trajectory-only model next to a pose model of a `socialpose run` folder (run/baseline)."""
    from socialpose_core.engine.checkpoint import CheckpointError, resolve_checkpoint_path

    path = resolve_checkpoint_path(checkpoint).resolve()
    for parent in path.parents:
        if parent.name == "pose":
            candidate = parent.parent / "baseline"
            try:
                return resolve_checkpoint_path(candidate) if candidate.is_dir() else None
            except CheckpointError:
                return None
    return None


def _pose_label(predictor) -> str:
    pose = {"3d": "3D Pose", "2d": "2D Pose"}.get(predictor.pose)
    return f"w/ {predictor.config.backbone}" + (f" + {pose}" if pose else "")


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower()


def _pick_gifs(runs: dict, count: int, focus: Optional[str] = None) -> list[int]:
    """Episodes worth animating: where the navigator without prediction collides and the
    ``focus`` row (the pose predictor; default the last row) does not, then any where the rows'
    outcomes differ, then the first ones."""
    labels = list(runs)
    first, last = runs[labels[0]], runs[focus if focus in runs else labels[-1]]
    n = len(first)
    best = [i for i in range(n) if first[i].result == "collision" and last[i].result == "success"]
    differ = [i for i in range(n) if len({runs[l][i].result for l in labels}) > 1 and i not in best]
    rest = [i for i in range(n) if i not in best and i not in differ]
    return (best + differ + rest)[:count]


def run_navigation(checkpoint=None, baseline_checkpoint=None, episodes: int = 300, source: str = "synthetic",
                   gif: int = 2, gif_episodes: Optional[Sequence[int]] = None, out="navigation", seed: int = 0,
                   extra: Sequence[str] = (), nav=None, forces=None, predictors: Optional[dict] = None,
                   say: Callable[[str], None] = print) -> dict:
    """Run every method on the same ``episodes`` trials of ``source``; write table.md,
    results.json and GIFs to ``out``; return {"summaries", "table", "outcomes", "gifs", ...}.

    ``predictors`` (label -> Predictor) replaces the checkpoints when given (tests, benchmarks).
    """
    from socialpose_core.engine.config import ConfigError
    from socialpose_navigation.forces import SocialForceConfig
    from socialpose_navigation.metrics import common_time, summarise, table
    from socialpose_navigation.simulation import NavConfig, make_trials, simulate
    from socialpose_core.predictor import Predictor

    nav = nav or NavConfig()
    forces = forces or SocialForceConfig()
    if episodes < 1:
        raise ConfigError(f"--episodes {episodes}: expected at least 1")
    unknown = sorted(set(extra) - set(EXTRA_ROWS))
    if unknown:
        raise ConfigError(f"--extra {unknown[0]!r}: expected {' or '.join(EXTRA_ROWS)}")
    methods: dict = {"w/o trajectory prediction": None}
    if predictors is None:
        if checkpoint is None:
            raise ConfigError("--checkpoint: a pose predictor's checkpoint is needed")
        pose = Predictor.from_checkpoint(checkpoint)
        if baseline_checkpoint is None:
            baseline_checkpoint = _find_baseline(checkpoint)
            if baseline_checkpoint is not None:
                say(f"trajectory-only predictor: {baseline_checkpoint} (the run's baseline)")
        if baseline_checkpoint is not None:
            base = Predictor.from_checkpoint(baseline_checkpoint)
            methods[_pose_label(base)] = base
        else:
            say("no --baseline-checkpoint and no run/baseline next to the checkpoint: "
                "comparing without prediction and with the pose predictor only")
        methods[_pose_label(pose) if _pose_label(pose) not in methods else _pose_label(pose) + " (pose)"] = pose
        reference = pose
        focus = list(methods)[-1]
    else:
        methods.update(predictors)
        reference = next(iter(predictors.values()), None)
        focus = list(methods)[-1]
    if "cv" in extra:
        methods["w/ constant velocity"] = _constant_velocity(reference)
    if "oracle" in extra:
        methods["w/ true future (oracle)"] = "oracle"

    crowds = load_source(source, max(1, math.ceil(episodes / EPISODES_PER_CROWD)))
    trials = make_trials(crowds, episodes, nav, seed=seed)
    say(f"{episodes} episodes on {len(crowds)} {source.partition(':')[0]} crowds; "
        f"{', '.join(methods)}")
    runs = {}
    out = Path(out)
    for label, method in methods.items():
        key = _run_key(source, episodes, seed, nav, forces, label, method)
        runs[label] = _stored_outcomes(out, label, key, trials)
        if runs[label]:
            say(f"{label}: the outcomes of {len(runs[label])} episodes from an earlier run of these episodes "
                f"({out / OUTCOMES})")
        while len(runs[label]) < len(trials):
            chunk = trials[len(runs[label]):len(runs[label]) + CHUNK_EPISODES]
            runs[label] += simulate(crowds, chunk, nav, forces, predictor=None if method in (None, "oracle") else method,
                                    oracle=method == "oracle")
            _store_outcomes(out, label, key, runs[label])
        s = summarise(runs[label])
        say(f"{label}: success {s['success_rate'] * 100:.1f} %, collisions {s['collision_rate'] * 100:.1f} %, "
            f"timeouts {s['timeout_rate'] * 100:.1f} %")
    summaries = {label: summarise(o) for label, o in runs.items()}
    common, n_common = common_time(runs)
    text = table(summaries, common)
    gifs = []
    chosen = list(gif_episodes) if gif_episodes else _pick_gifs(runs, gif, focus)
    for i in chosen:
        if not 0 <= i < len(trials):
            raise ConfigError(f"--gif-episodes {i}: expected an episode index below {len(trials)}")
    if chosen:
        from socialpose_navigation.animation import write_gif

        subset = [trials[i] for i in chosen]
        for label, method in methods.items():
            recs = simulate(crowds, subset, nav, forces, predictor=None if method in (None, "oracle") else method,
                            oracle=method == "oracle", record=range(len(subset)))
            for i, o in zip(chosen, recs):
                path = out / f"episode{i:03d}-{_slug(label)}.gif"
                write_gif(o.record, path, title=f"{label}, episode {i}")
                gifs.append(str(path))
    results = {
        "source": source, "episodes": episodes, "seed": seed, "summaries": summaries,
        "common_time": common, "common_episodes": n_common, "gifs": gifs,
        "outcomes": {label: [{"trial": o.trial.trial_id, "result": o.result, "time_s": o.time_s,
                              "min_distance_m": o.min_distance_m} for o in outs] for label, outs in runs.items()},
    }
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "table.md").write_text(f"Robot navigation, {episodes} episodes of {source.partition(':')[0]} crowds "
                                  f"(seed {seed}); common episodes: {n_common}.\n\n{text}\n")
    return {**results, "table": text, "runs": runs, "trials": trials}


def _run_key(source, episodes, seed, nav, forces, label, method) -> str:
    """A digest of what one method's outcomes depend on: the episodes, the navigator and its code,
    the method (a predictor by the code of its backbone, its config and its weights)."""
    import hashlib

    import attrs

    from socialpose_core.engine.code_digest import source_digest, training_code_digest

    h = hashlib.sha256(json.dumps([source, episodes, seed, attrs.asdict(nav), attrs.asdict(forces), label,
                                   CHUNK_EPISODES, source_digest([__package__])], sort_keys=True, default=str).encode())
    if method not in (None, "oracle"):
        h.update(json.dumps([training_code_digest(method.config.backbone), method.config.to_dict()],
                            sort_keys=True, default=str).encode())
        for name, tensor in sorted(method.model.state_dict().items()):
            h.update(name.encode() + tensor.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def _outcomes_path(out: Path, label: str) -> Path:
    return out / OUTCOMES / f"{_slug(label)}.json"


def _store_outcomes(out: Path, label: str, key: str, outcomes) -> None:
    """One method's outcomes so far, written atomically after each chunk: a killed run keeps them."""
    import os

    path = _outcomes_path(out, label)
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = [{"trial": o.trial.trial_id, "result": o.result, "time_s": o.time_s, "min_distance_m": o.min_distance_m,
             "path": o.path.tolist()} for o in outcomes]
    tmp = path.with_name(f".tmp-{path.name}")
    tmp.write_text(json.dumps({"key": key, "outcomes": rows}))
    os.replace(tmp, path)


def _stored_outcomes(out: Path, label: str, key: str, trials) -> list:
    """The stored outcomes of ``label``'s first trials when they were simulated for the same ``key``
    and trials, else []."""
    import numpy as np

    from socialpose_navigation.simulation import Outcome

    path = _outcomes_path(out, label)
    try:
        stored = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    rows = stored.get("outcomes") if isinstance(stored, dict) and stored.get("key") == key else None
    if not isinstance(rows, list) or [r.get("trial") for r in rows] != [t.trial_id for t in trials[:len(rows)]]:
        return []
    return [Outcome(trial, r["result"], r["time_s"], r["min_distance_m"], np.asarray(r["path"], float))
            for trial, r in zip(trials, rows)]


def _constant_velocity(reference):
    """A constant-velocity Predictor at the reference predictor's protocol (an extra row)."""
    from socialpose_core.engine.config import TrainConfig
    from socialpose_core.engine.trainer import make_model
    from socialpose_core.predictor import Predictor
    from socialpose_core.scene import Protocol

    protocol = reference.protocol if reference is not None else Protocol(9, 12, 2.5)
    config = TrainConfig(backbone="constant_velocity", obs_len=protocol.obs_len, pred_len=protocol.pred_len,
                         normalise_heading=False)
    return Predictor(make_model(config), config, protocol, name="constant velocity")


def navigate(
    checkpoint: Path = typer.Option(..., help="the pose predictor: a checkpoint file or a model folder"),
    baseline_checkpoint: Optional[Path] = typer.Option(
        None, help="the trajectory-only predictor (default: run/baseline next to a run's pose model)"),
    episodes: int = typer.Option(300, help="navigation episodes (the same ones for every method)"),
    source: str = typer.Option("synthetic", help="synthetic, or bvh:PATH (BVH walkers composed into crowds)"),
    gif: int = typer.Option(2, help="episodes to animate (GIF per method); 0 for none"),
    gif_episodes: Optional[str] = typer.Option(None, help="animate these episode indices instead, comma-separated"),
    out: Path = typer.Option(Path("navigation"), help="folder for table.md, results.json and the GIFs"),
    seed: int = typer.Option(0, help="seed of the episodes (crowd, ego and start time of each)"),
    extra: Optional[str] = typer.Option(None, help="extra rows, comma-separated: cv (constant velocity), "
                                                   "oracle (the true futures)"),
    replan_every: int = typer.Option(1, help="simulation steps (0.25 s) between predictor calls"),
    pred_gain: float = typer.Option(1.0, help="weight of the repulsion from predicted positions"),
    device: str = typer.Option("auto", "--device", help="where the predictors run: auto, cpu, cuda or cuda:N"),
    precision: str = typer.Option("32", "--precision", help="32, bf16 or fp16 (CUDA) autocast of the predictors"),
):
    """Robot crowd navigation (paper §IV-K): a social-force robot without prediction, with a
    trajectory-only predictor and with a pose predictor; prints the paper's table."""
    with user_errors(), runtime(device, precision):
        import attrs

        from socialpose_core.engine.config import ConfigError
        from socialpose_navigation.forces import SocialForceConfig
        from socialpose_navigation.simulation import NavConfig

        if replan_every < 1:
            raise ConfigError(f"--replan-every {replan_every}: expected at least 1")
        indices = None
        if gif_episodes:
            try:
                indices = [int(v) for v in gif_episodes.split(",") if v.strip()]
            except ValueError:
                raise ConfigError(f"--gif-episodes {gif_episodes!r}: expected comma-separated episode numbers") from None
        result = run_navigation(
            checkpoint=checkpoint, baseline_checkpoint=baseline_checkpoint, episodes=episodes, source=source,
            gif=gif, gif_episodes=indices, out=out, seed=seed,
            extra=[e.strip() for e in (extra or "").split(",") if e.strip()],
            nav=attrs.evolve(NavConfig(), replan_every=replan_every),
            forces=attrs.evolve(SocialForceConfig(), pred_gain=pred_gain), say=typer.echo)
        typer.echo("")
        typer.echo(result["table"])
        typer.echo(f"\ncompletion time: mean over each row's successful episodes; time, common episodes: over the "
                   f"{result['common_episodes']} episodes every row completes")
        for path in result["gifs"]:
            typer.echo(f"wrote {path}")
        typer.echo(f"wrote {Path(out) / 'table.md'} and {Path(out) / 'results.json'}")
