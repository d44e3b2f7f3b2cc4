"""Navigation metrics as in CrowdNav (Chen et al. 2019), and the paper's table.

Per method over its episodes: **completion time** (CrowdNav's navigation time: the mean time to
reach the goal over the successful episodes, seconds), **collision rate** (share of episodes
that end in a collision), **timeout rate** (share that reach neither the goal nor a pedestrian
in 25 s), **success rate**, and **min distance** (the mean over episodes of the closest
robot-pedestrian centre distance, metres; below 0.6 m is a collision). Because completion time
averages over each method's own successes, ``common_time`` also gives the mean over the
episodes that every compared method completes (the same episodes for every row).
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np


def summarise(outcomes: Sequence) -> dict:
    n = len(outcomes)
    results = np.array([o.result for o in outcomes])
    times = np.array([o.time_s for o in outcomes])
    success = results == "success"
    dists = np.array([o.min_distance_m for o in outcomes])
    finite = np.isfinite(dists)
    return {
        "episodes": n,
        "completion_time": float(times[success].mean()) if success.any() else None,
        "success_rate": float(success.mean()) if n else None,
        "collision_rate": float((results == "collision").mean()) if n else None,
        "timeout_rate": float((results == "timeout").mean()) if n else None,
        "min_distance": float(dists[finite].mean()) if finite.any() else None,
    }


def common_time(runs: dict) -> tuple[dict, int]:
    """Mean completion time per method over the episodes every method completes, and their count."""
    runs = {k: v for k, v in runs.items() if v}
    if not runs:
        return {}, 0
    ok = np.all([[o.result == "success" for o in outs] for outs in runs.values()], axis=0)
    if not ok.any():
        return {k: None for k in runs}, 0
    return {k: float(np.array([o.time_s for o in outs])[ok].mean()) for k, outs in runs.items()}, int(ok.sum())


def _change(value, base) -> str:
    if value is None or base is None or base == 0:
        return ""
    return f" ({(value - base) / base * 100:+.1f} %)"


def table(summaries: dict, common: Optional[dict] = None, markdown: bool = True) -> str:
    """The paper's Table "robot navigation" (method | completion time | collision rate), plus
    timeouts and min distance; each value of a predictor row with its change against the first
    row (the navigator without prediction) in parentheses."""
    header = ["Navigation", "Completion time (s) ↓", "Collision rate ↓", "Timeouts ↓", "Min distance (m) ↑"]
    if common:
        header.insert(2, "Time, common episodes (s) ↓")
    rows = []
    base = next(iter(summaries.values()))
    for i, (label, s) in enumerate(summaries.items()):
        t = "–" if s["completion_time"] is None else f"{s['completion_time']:.2f}"
        c = "–" if s["collision_rate"] is None else f"{s['collision_rate'] * 100:.2f} %"
        row = [label,
               t + (_change(s["completion_time"], base["completion_time"]) if i else ""),
               c + (_change(s["collision_rate"], base["collision_rate"]) if i else ""),
               "–" if s["timeout_rate"] is None else f"{s['timeout_rate'] * 100:.2f} %",
               "–" if s["min_distance"] is None else f"{s['min_distance']:.2f}"]
        if common:
            v, b = common.get(label), common.get(next(iter(summaries)))
            row.insert(2, ("–" if v is None else f"{v:.2f}") + (_change(v, b) if i else ""))
        rows.append(row)
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(r[j]) for r in [header] + rows) for j in range(len(header))]
    fmt = lambda r: "  ".join(v.ljust(widths[j]) if j == 0 else v.rjust(widths[j]) for j, v in enumerate(r))  # noqa: E731
    return "\n".join([fmt(header), "  ".join("-" * w for w in widths)] + [fmt(r) for r in rows])
