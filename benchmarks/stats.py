"""Seeds and uncertainty for the benchmark tables: a row is the mean over seeds, with a 95 % bootstrap
interval resampled by clip or recording, never by scene (the windows of one clip overlap, so its
scenes are not independent draws).

A row stores, per seed, each group's error sum and scene count (``group_sums``): that is all the
bootstrap needs, and it stays small (a few dozen clips, not thousands of scenes). Each resample
draws the groups with replacement and, independently, the seeds with replacement; its statistic is
the mean over the drawn seeds of the scene-weighted mean over the drawn groups. A gain (pose
against trajectory only) is paired: one resample draws the same groups and seeds for both models,
and the gain is the ratio of their means minus one. Percentile intervals; numpy only; seeded, so a
report rewritten from its rows repeats its intervals to the digit.

Groups (``group_of``), from the scene ids the readers write:

- ``synthetic/<split>/seed<s>/<index>`` (the synthetic crowd): every scene is its own world, drawn
  independently, so every scene is its own group;
- ``<recording>/<time>/<agent>`` (the readers built on ``tracks_to_scenes``: bvh, ETH/UCY, …): the
  recording (a Bandai clip, an ETH/UCY file); with ``block`` the recording's windows are cut into
  consecutive blocks of ``block`` time units (a moving-block bootstrap for a few long recordings);
- ``<recording>/<scene number>`` (Trajnet++): the recording; with ``block`` blocks of ``block``
  consecutive scene numbers (Trajnet++ numbers its scenes in nearly the order of their start frame).
"""

from __future__ import annotations

import math

import numpy as np

RESAMPLES = 1000
LEVEL = 0.95
BOOTSTRAP_SEED = 0
MIN_GROUPS = 2  # fewer groups than this: no interval


def group_of(dataset: str, scene_id: str, block: float | None = None) -> str:
    """The clip or recording (or block of one) whose scenes are resampled together."""
    if dataset == "synthetic":
        return scene_id
    parts = scene_id.split("/")
    if len(parts) < 2 or block is None:
        return parts[0]
    position = parts[1] if len(parts) >= 3 else parts[-1]  # <rec>/<time>/<agent> or <rec>/<number>
    try:
        return f"{parts[0]}#{math.floor(float(position) / block)}"
    except ValueError:
        return parts[0]


def group_sums(values, groups) -> dict[str, list]:
    """{group: [sum, count]} of the finite per-scene ``values`` (NaN: the metric does not apply)."""
    out: dict[str, list] = {}
    for value, group in zip(np.asarray(values, dtype=np.float64), groups):
        if np.isfinite(value):
            entry = out.setdefault(group, [0.0, 0])
            entry[0] += float(value)
            entry[1] += 1
    return out


def _matrix(per_seed: list[dict], names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    sums = np.array([[s.get(g, (0.0, 0))[0] for g in names] for s in per_seed], dtype=np.float64)
    counts = np.array([[s.get(g, (0.0, 0))[1] for g in names] for s in per_seed], dtype=np.float64)
    return sums, counts


def _draws(n_groups: int, n_seeds: int, resamples: int, seed: int):
    rng = np.random.default_rng(seed)
    return rng.integers(0, n_groups, (resamples, n_groups)), rng.integers(0, n_seeds, (resamples, n_seeds))


def _resampled_means(sums, counts, groups, seeds) -> np.ndarray:
    """[resamples] mean over the drawn seeds of each drawn seed's mean over the drawn groups."""
    s = sums[:, groups].sum(-1)  # [seeds, resamples]
    c = counts[:, groups].sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_seed = s / c
    picked = np.take_along_axis(per_seed.T, seeds, axis=1)  # [resamples, drawn seeds]
    return picked.mean(1)


def _point(sums, counts) -> float:
    return float(np.mean(sums.sum(1) / counts.sum(1)))


def _interval(samples: np.ndarray, level: float) -> tuple[float, float]:
    samples = samples[np.isfinite(samples)]
    tail = (1 - level) / 2 * 100
    return float(np.percentile(samples, tail)), float(np.percentile(samples, 100 - tail))


def bootstrap_samples(per_seed: list[dict], resamples: int = RESAMPLES, seed: int = BOOTSTRAP_SEED):
    """(point estimate, [resamples] bootstrap means, groups) of a row from its seeds' ``group_sums``;
    samples None with fewer than MIN_GROUPS groups, point None without any."""
    names = sorted({g for s in per_seed for g in s})
    if not per_seed or not names:
        return None, None, len(names)
    sums, counts = _matrix(per_seed, names)
    if len(names) < MIN_GROUPS:
        return _point(sums, counts), None, len(names)
    groups, seeds = _draws(len(names), len(per_seed), resamples, seed)
    return _point(sums, counts), _resampled_means(sums, counts, groups, seeds), len(names)


def bootstrap_mean(per_seed: list[dict], resamples: int = RESAMPLES, level: float = LEVEL,
                   seed: int = BOOTSTRAP_SEED) -> dict:
    """{mean, low, high, seeds, groups} of a row from its seeds' ``group_sums``; low/high None with
    fewer than MIN_GROUPS groups."""
    point, samples, groups = bootstrap_samples(per_seed, resamples, seed)
    low, high = (None, None) if samples is None else _interval(samples, level)
    return {"mean": point, "low": low, "high": high, "seeds": len(per_seed), "groups": groups}


def bootstrap_average(rows: list[list[dict]], resamples: int = RESAMPLES, level: float = LEVEL,
                      seed: int = BOOTSTRAP_SEED) -> dict:
    """{mean, low, high}: the unweighted average of several rows' means (ETH/UCY's five test scenes,
    each resampled on its own, as their recordings are disjoint); None where a row has no value."""
    drawn = [bootstrap_samples(r, resamples, seed + i) for i, r in enumerate(rows)]
    if not drawn or any(point is None for point, _, _ in drawn):
        return {"mean": None, "low": None, "high": None}
    mean = float(np.mean([point for point, _, _ in drawn]))
    if any(samples is None for _, samples, _ in drawn):
        return {"mean": mean, "low": None, "high": None}
    low, high = _interval(np.mean([samples for _, samples, _ in drawn], axis=0), level)
    return {"mean": mean, "low": low, "high": high}


def bootstrap_gain(base: list[dict], other: list[dict], resamples: int = RESAMPLES, level: float = LEVEL,
                   seed: int = BOOTSTRAP_SEED) -> dict:
    """{gain, low, high, seeds, groups, claimed}: relative change of ``other`` against ``base`` (negative
    is better), paired by seed (``base[i]`` and ``other[i]`` are one seed's) and by group; ``claimed``
    only where the interval excludes 0."""
    assert len(base) == len(other), "a paired gain needs both models' rows of the same seeds"
    names = sorted({g for s in base for g in s} & {g for s in other for g in s})
    empty = {"gain": None, "low": None, "high": None, "seeds": len(base), "groups": len(names), "claimed": False}
    if not base or not names:
        return empty
    bs, bc = _matrix(base, names)
    os_, oc = _matrix(other, names)
    out = {**empty, "gain": _point(os_, oc) / _point(bs, bc) - 1}
    if len(names) >= MIN_GROUPS:
        groups, seeds = _draws(len(names), len(base), resamples, seed)
        ratio = _resampled_means(os_, oc, groups, seeds) / _resampled_means(bs, bc, groups, seeds) - 1
        out["low"], out["high"] = _interval(ratio, level)
        out["claimed"] = bool(out["low"] > 0 or out["high"] < 0)
    return out


def mean_text(summary: dict, digits: int = 2) -> str:
    """``0.52 [0.48, 0.57]``; the mean alone where there is no interval."""
    if summary.get("mean") is None:
        return "–"
    text = f"{summary['mean']:.{digits}f}"
    return text if summary.get("low") is None else f"{text} [{summary['low']:.{digits}f}, {summary['high']:.{digits}f}]"


def gain_text(summary: dict) -> str:
    """``-12.3 % [-15.0, -9.1] yes``: yes only where the interval excludes 0."""
    if summary.get("gain") is None:
        return "–"
    text = f"{summary['gain'] * 100:+.1f} %"
    if summary.get("low") is None:
        return text + " (no interval)"
    return f"{text} [{summary['low'] * 100:+.1f}, {summary['high'] * 100:+.1f}] {'yes' if summary['claimed'] else 'no'}"
