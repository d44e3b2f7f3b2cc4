"""The crowd-navigation simulation: a robot crosses a replayed crowd, CrowdNav's conventions.

A trial (``make_trials``) picks a crowd, an ego pedestrian and a start time t0 (the ego's last
observed frame). The robot starts at rest at ``(x, y - 5)`` and must reach ``(x, y + 5)``, where
``(x, y)`` is the ego's position at t0 (paper §IV-K), so its straight path runs through the ego
and the people around it. Pedestrians replay their recorded tracks and do not react to the robot.

Every ``dt`` (0.25 s) the navigator (``forces``) turns the pedestrians' current positions (and,
with a predictor, their predicted futures) into an acceleration; the robot's velocity is
``v <- clip(v + dt F, v_pref)`` and its position ``x <- x + dt v`` (semi-implicit Euler, as the
``socialforce`` package CrowdNav uses). With a predictor, every ``replan_every`` steps the
predictor is called again on the latest observed window of the pedestrians the robot senses
(within ``sense_radius_m``, the nearest one as the scene's primary): that window ends at the
current time and reaches back over the predictor's own observed steps at its own frame rate, so
episodes are longer than one scene's window and the predictor runs online. Between replanning
steps the last prediction is used, shifted by the time elapsed.

An episode ends as in CrowdNav (Chen et al. 2019, ``crowd_sim.py``): a **collision** when the
robot's and a pedestrian's centres come closer than the sum of their radii at any moment of a
step (both move linearly over the step; closest approach of the relative motion), checked first;
**success** when the robot's centre is within its radius of the goal; a **timeout** after 25 s.
The loop runs a fixed number of steps (``timeout_s / dt``), so a blocked corridor ends in a
timeout, never a hang. All trials run in lockstep, vectorised over trials and pedestrians, and
the predictor is called once per replanning step for all the trials still running.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import attrs
import numpy as np

from socialpose_navigation.crowd import Crowd
from socialpose_navigation.forces import SocialForceConfig, goal_force, pedestrian_force, prediction_force


@attrs.frozen
class NavConfig:
    """The simulation's conventions (CrowdNav's where it has one)."""

    dt_s: float = 0.25  # time step (CrowdNav)
    robot_radius_m: float = 0.3  # CrowdNav
    ped_radius_m: float = 0.3  # CrowdNav's human radius
    v_pref: float = 1.0  # preferred speed (CrowdNav), also the robot's top speed
    timeout_s: float = 25.0  # CrowdNav's time limit
    goal_offset_m: float = 5.0  # start (x, y - 5), goal (x, y + 5) around the ego (paper §IV-K)
    sense_radius_m: float = 8.0  # pedestrians the predictor is given (the synthetic scenes' neighbour radius)
    replan_every: int = 1  # steps between predictor calls (1: every 0.25 s)
    terminate_on_collision: bool = True  # CrowdNav ends an episode at its first collision
    start_clearance_m: float = 1.0  # a trial whose start has a pedestrian this close at t0 is redrawn
    history_s: float = 4.0  # earliest t0: every predictor's observed window lies inside the recording
    oracle_horizon_s: float = 4.8  # horizon of the "true future" predictor (the synthetic protocol's 12 x 0.4 s)

    @property
    def steps(self) -> int:
        return int(math.ceil(self.timeout_s / self.dt_s - 1e-9))


@attrs.frozen
class Trial:
    crowd: int
    ego: int
    t0: float
    start: tuple
    goal: tuple
    trial_id: str


@attrs.define(eq=False)
class Outcome:
    """One episode: ``result`` is "success", "collision" or "timeout"; ``time_s`` when it ended;
    ``min_distance_m`` the closest robot-pedestrian centre distance; ``path`` [S + 1, 2]."""

    trial: Trial
    result: str
    time_s: float
    min_distance_m: float
    path: np.ndarray
    record: Optional[dict] = None  # per-step crowd and predictions, for animations


def make_trials(crowds: Sequence[Crowd], count: int, cfg: NavConfig = NavConfig(), seed: int = 0) -> list[Trial]:
    """``count`` trials, spread round-robin over ``crowds``; deterministic for ``seed``.

    t0 is uniform in [history_s, duration - timeout - 2 dt] (so the episode, its history and the
    last collision check stay inside the recording); the ego uniform among the pedestrians
    present at t0; redrawn (up to 200 times) while a pedestrian is within start_clearance_m of
    the start at t0.
    """
    from socialpose_core.datasets import DataError

    rng = np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(31,)))
    trials = []
    for i in range(count):
        c = i % len(crowds)
        crowd = crowds[c]
        hi = crowd.duration_s - cfg.timeout_s - 2 * cfg.dt_s
        if hi <= cfg.history_s:
            raise DataError(f"crowd {crowd.name}: {crowd.duration_s:.1f} s is too short for a {cfg.timeout_s:g} s "
                            f"episode after {cfg.history_s:g} s of history")
        for _ in range(200):
            t0 = float(rng.uniform(cfg.history_s, hi))
            pos, ok = crowd.states(np.array([t0]))
            present = np.flatnonzero(ok[:, 0])
            if not len(present):
                continue
            ego = int(rng.choice(present))
            x, y = pos[ego, 0]
            start, goal = (float(x), float(y - cfg.goal_offset_m)), (float(x), float(y + cfg.goal_offset_m))
            gap = np.linalg.norm(pos[ok[:, 0], 0] - np.array(start), axis=-1)
            if gap.size == 0 or gap.min() >= cfg.start_clearance_m:
                trials.append(Trial(c, ego, t0, start, goal, f"{crowd.name}/ego{ego}/t{t0:.2f}"))
                break
        else:
            raise DataError(f"crowd {crowd.name}: no start clear of pedestrians in 200 draws")
    return trials


def _segment_min_distance(a0, a1, b0, b1):
    """Closest distance between points moving linearly a0 -> a1 and b0 -> b1 over one step."""
    d0 = a0 - b0
    dd = (a1 - b1) - d0
    denom = (dd * dd).sum(-1)
    s = np.clip(-(d0 * dd).sum(-1) / np.maximum(denom, 1e-12), 0.0, 1.0)
    closest = d0 + s[..., None] * dd
    return np.sqrt((closest * closest).sum(-1))


def simulate(crowds: Sequence[Crowd], trials: Sequence[Trial], cfg: NavConfig = NavConfig(),
             forces: SocialForceConfig = SocialForceConfig(), predictor=None, oracle: bool = False,
             record: Sequence[int] = ()) -> list[Outcome]:
    """Run every trial with the social-force navigator; with ``predictor`` (a ``Predictor``) or
    ``oracle`` (the pedestrians' true futures) the predicted positions repel the robot too.

    ``record``: trial indices whose per-step crowd and predictions are kept (for animations).
    """
    e_count, steps, dt = len(trials), cfg.steps, cfg.dt_s
    m = max(crowds[t.crowd].num_agents for t in trials)
    # pedestrian states at t0 + dt * (-1 … steps + 1): column k + 1 is step k
    # (and as far beyond as the true-future forecast reaches)
    ahead = int(math.ceil(cfg.oracle_horizon_s / dt)) if oracle else 0
    offsets = dt * np.arange(-1, steps + 2 + ahead)
    peds = np.zeros((e_count, m, len(offsets), 2), np.float32)
    ok = np.zeros((e_count, m, len(offsets)), bool)
    for e, t in enumerate(trials):
        p, v = crowds[t.crowd].states(t.t0 + offsets)
        peds[e, : len(p)], ok[e, : len(p)] = p, v
    pos = np.array([t.start for t in trials], np.float64)
    goal = np.array([t.goal for t in trials], np.float64)
    vel = np.zeros_like(pos)
    done = np.zeros(e_count, bool)
    hit_ever = np.zeros(e_count, bool)
    result = np.array(["timeout"] * e_count, dtype=object)
    end_time = np.full(e_count, cfg.timeout_s)
    min_dist = np.full(e_count, np.inf)
    paths = np.zeros((e_count, steps + 1, 2))
    paths[:, 0] = pos
    last_step = np.full(e_count, steps)
    contact = cfg.robot_radius_m + cfg.ped_radius_m
    records = {int(i): {"peds": [], "valid": [], "pred": [], "robot": []} for i in record}

    # the current forecast: pred [E, M, K, T, 2] at times (1..T) * dt after the step it was made
    pred = np.zeros((e_count, m, 1, 0, 2))
    probs = np.zeros((e_count, m, 1))
    pred_ok = np.zeros((e_count, m), bool)
    made_at = 0
    for k in range(steps):
        active = ~done
        if not active.any():
            last_step[:] = np.minimum(last_step, k)
            break
        now, ok_now = peds[:, :, k + 1], ok[:, :, k + 1]
        both = ok_now & ok[:, :, k]
        ped_vel = np.where(both[..., None], (peds[:, :, k + 1] - peds[:, :, k]) / dt, 0.0)
        if (predictor is not None or oracle) and k % max(1, cfg.replan_every) == 0:
            pred, probs, pred_ok = _forecast(crowds, trials, cfg, predictor, oracle, pos, now, ok_now, peds, ok, k,
                                             active, m)
            made_at = k
        shift = k - made_at
        cur = pred[:, :, :, shift:]
        times = dt * np.arange(1, cur.shape[3] + 1)
        force = goal_force(pos, vel, goal, cfg.v_pref, forces)
        force += pedestrian_force(pos, vel, goal, now, ped_vel, ok_now, forces)
        if cur.shape[3]:
            force += prediction_force(pos, vel, cur, probs, pred_ok & ok_now, times, forces)
        new_vel = vel + dt * force
        speed = np.linalg.norm(new_vel, axis=-1, keepdims=True)
        new_vel = np.where(speed > cfg.v_pref, new_vel / np.maximum(speed, 1e-12) * cfg.v_pref, new_vel)
        new_pos = pos + dt * new_vel
        # collisions over the step: closest approach of the robot and each pedestrian moving linearly
        nxt, ok_next = peds[:, :, k + 2], ok[:, :, k + 2]
        seg = _segment_min_distance(pos[:, None], new_pos[:, None], now, np.where(ok_next[..., None], nxt, now))
        seg = np.where(ok_now, seg, np.inf).min(1)
        for i, rec in records.items():
            if active[i]:
                rec["robot"].append(pos[i].copy())
                rec["peds"].append(now[i].copy())
                rec["valid"].append(ok_now[i].copy())
                rec["pred"].append(np.where(pred_ok[i, :, None, None] & ok_now[i, :, None, None],
                                            _most_likely(cur[i], probs[i]), np.nan) if cur.shape[3] else None)
        min_dist = np.where(active, np.minimum(min_dist, seg), min_dist)
        collided = active & (seg < contact)
        reached = active & ~collided & (np.linalg.norm(new_pos - goal, axis=-1) < cfg.robot_radius_m)
        pos = np.where(active[:, None], new_pos, pos)
        vel = np.where(active[:, None], new_vel, vel)
        paths[:, k + 1] = pos
        t_now = (k + 1) * dt
        hit_ever |= collided
        finished = (collided | reached) if cfg.terminate_on_collision else reached
        result[finished & hit_ever] = "collision"
        result[finished & ~hit_ever] = "success"
        end_time = np.where(finished, t_now, end_time)
        last_step = np.where(finished, k + 1, last_step)
        done |= finished
    result[(result == "timeout") & hit_ever] = "collision"  # without termination: a collision, then no goal
    out = []
    for e, t in enumerate(trials):
        rec = records.get(e)
        if rec is not None:
            rec["robot"].append(pos[e].copy())
            rec.update(start=np.array(t.start), goal=np.array(t.goal), dt=dt, robot_radius=cfg.robot_radius_m,
                       ped_radius=cfg.ped_radius_m, result=str(result[e]))
        out.append(Outcome(trial=t, result=str(result[e]), time_s=float(end_time[e]), min_distance_m=float(min_dist[e]),
                           path=paths[e, : int(last_step[e]) + 1].copy(), record=rec))
    return out


def _most_likely(pred: np.ndarray, probs: np.ndarray) -> np.ndarray:
    """pred [M, K, T, 2], probs [M, K] -> [M, T, 2]."""
    best = np.nan_to_num(probs, nan=-1.0).argmax(-1)
    return pred[np.arange(pred.shape[0]), best]


def _forecast(crowds, trials, cfg: NavConfig, predictor, oracle: bool, pos, now, ok_now, peds, ok, k, active, m):
    """The forecast made at step k: pred [E, M, K, T, 2], probs [E, M, K], valid [E, M]."""
    e_count = len(trials)
    dist = np.linalg.norm(now - pos[:, None], axis=-1)
    sensed = ok_now & (dist <= cfg.sense_radius_m) & active[:, None]
    if oracle:
        t_len = int(math.floor(cfg.oracle_horizon_s / cfg.dt_s + 1e-6))
        cols = np.minimum(k + 2 + np.arange(t_len), peds.shape[2] - 1)
        fut = peds[:, :, cols]  # [E, M, T, 2]
        fut = np.where(ok[:, :, cols][..., None], fut, np.nan)
        return fut[:, :, None], np.ones((e_count, m, 1)), sensed
    scenes, where = [], []
    for e in np.flatnonzero(sensed.any(1)):
        agents = np.flatnonzero(sensed[e])
        agents = agents[np.argsort(dist[e, agents], kind="stable")]
        t = trials[e]
        scenes.append(crowds[t.crowd].window(t.t0 + k * cfg.dt_s, predictor.protocol, agents,
                                             scene_id=f"{t.trial_id}/k{k}"))
        where.append((e, agents))
    results = predictor.predict_many(scenes, dt=cfg.dt_s) if scenes else []
    modes = results[0].num_modes if results else 1
    t_len = results[0].num_steps if results else 0
    pred = np.full((e_count, m, modes, t_len, 2), np.nan)
    probs = np.zeros((e_count, m, modes))
    valid = np.zeros((e_count, m), bool)
    for (e, agents), r in zip(where, results):
        pred[e, agents] = r.traj
        probs[e, agents] = np.nan_to_num(r.probs)
        valid[e, agents] = r.valid
    return pred, probs, valid
