"""The rule-based social-force navigator (Helbing & Molnár 1995), optionally prediction-aware.

The robot is a holonomic point of radius 0.3 m. Its acceleration is

    F = (v_pref e_goal - v) / tau                                  goal attraction
      + sum_j w(e, d_j) grad_b V(b_j),    V(b) = V0 exp(-b / sigma)  repulsion from pedestrians
      + gain * sum_j sum_k p_m w_k grad U_k(|r + tau_k v - x_jmk|)   repulsion from predictions

**Goal attraction** relaxes the velocity toward the preferred speed ``v_pref`` along the
direction to the goal within the relaxation time ``tau`` (0.5 s, Helbing & Molnár).

**Pedestrian repulsion** is Helbing & Molnár's elliptical potential: with ``r = x_robot - x_j``
and the pedestrian's step ``s = v_j dt_ellipse`` (its velocity estimated from its last two
observed positions), ``b = 0.5 sqrt((|r| + |r - s|)^2 - |s|^2)`` is the semi-minor axis of the
ellipse through the robot with foci at the pedestrian and at its next step; the force is
``-grad V = (V0 / sigma) exp(-b / sigma) grad_r b`` (away from the pedestrian, stronger in front
of a moving one). A pedestrian outside the robot's 200-degree field of view (measured from its
direction of motion, or the goal direction at rest) counts half. The constants are those of
CrowdNav's social-force policy (``V0 = 10 m^2/s^2``, ``sigma = 0.3 m``, the ellipse over one
0.25 s step, Chen et al. 2019's ``crowd_sim/envs/policy/socialforce.py`` through the
``socialforce`` package); Helbing & Molnár's pedestrian value ``V0 = 2.1`` is too weak for a
robot to keep clear of people walking at it at 1.3 m/s.

**Prediction repulsion** (with a predictor): every predicted position ``x_jmk`` of pedestrian j,
mode m (probability ``p_m``), ``tau_k = k dt`` seconds ahead (``k = 1 … K`` over the prediction's
horizon, capped at ``horizon_s``), repels the place the robot will be at that time if it keeps
its velocity, ``r + tau_k v`` (time-consistent: a predicted position the robot will have passed,
or not reached, by then pushes little). The potential is circular, ``U_k(d) = V0 exp(-d /
sigma_k)`` with ``sigma_k = sigma + sigma_growth tau_k`` (predictions are less certain further
ahead, so their repulsion is broader), and the weights over the horizon are

    w_k = exp(-tau_k / decay_s) / sum_k' exp(-tau_k' / decay_s)   (sum_k w_k = 1)

so a pedestrian's whole predicted future pushes at most as hard as one pedestrian at the closest
predicted distance, times ``gain``, and nearer predictions (more certain, more urgent) count more.
At the robot's rest (``v = 0``) the predicted positions act as virtual pedestrians at the robot's
current place. Both repulsions are turned ``keep_right_deg`` (5 degrees) counter-clockwise, so a
push from straight ahead also moves the robot to its right: without it an exactly head-on
pedestrian only brakes the robot (the symmetric social-force deadlock) until they collide.
Everything is vectorised over episodes and pedestrians.
"""

from __future__ import annotations

import math
from typing import Optional

import attrs
import numpy as np


@attrs.frozen
class SocialForceConfig:
    """Every constant of the navigator (metres, seconds)."""

    tau_s: float = 0.5  # relaxation time of the goal attraction (Helbing & Molnár 1995)
    v0: float = 10.0  # repulsive potential strength, m^2/s^2 (CrowdNav's social-force policy)
    sigma_m: float = 0.3  # repulsive potential range (Helbing & Molnár 1995; CrowdNav)
    ellipse_step_s: float = 0.25  # the pedestrian's step spanning the ellipse (one time step, as CrowdNav)
    fov_deg: float = 200.0  # field of view; pedestrians outside it are weighted behind_weight
    behind_weight: float = 0.5
    # Repulsions are turned this much counter-clockwise: a push from straight ahead then has a
    # component to the robot's right. It breaks the symmetry of an exactly head-on encounter (the
    # classic social-force deadlock, where repulsion only brakes) the way people keep to one side.
    keep_right_deg: float = 5.0
    # prediction repulsion (see the module docstring)
    pred_gain: float = 1.0
    pred_decay_s: float = 2.0
    pred_sigma_growth: float = 0.1  # metres per second of prediction horizon
    pred_horizon_s: Optional[float] = None  # None: the predictor's whole horizon

    def horizon_weights(self, times: np.ndarray) -> np.ndarray:
        """w_k over the prediction times tau_k (seconds ahead), summing to one."""
        times = np.asarray(times, np.float64)
        keep = times <= (self.pred_horizon_s if self.pred_horizon_s is not None else np.inf) + 1e-9
        w = np.where(keep, np.exp(-times / self.pred_decay_s), 0.0)
        total = w.sum()
        return w / total if total > 0 else w


def _norm(v: np.ndarray, eps: float = 1e-9) -> np.ndarray:
    return np.sqrt((v * v).sum(-1) + eps)


def _turn(force: np.ndarray, degrees: float) -> np.ndarray:
    """Rotate [..., 2] vectors counter-clockwise by ``degrees``."""
    if not degrees:
        return force
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    return np.stack([c * force[..., 0] - s * force[..., 1], s * force[..., 0] + c * force[..., 1]], -1)


def goal_force(pos: np.ndarray, vel: np.ndarray, goal: np.ndarray, v_pref: float, cfg: SocialForceConfig) -> np.ndarray:
    """(v_pref e_goal - v) / tau; pos, vel, goal [E, 2] -> [E, 2]."""
    to_goal = goal - pos
    desired = to_goal / _norm(to_goal)[..., None] * v_pref
    return (desired - vel) / cfg.tau_s


def pedestrian_force(pos: np.ndarray, vel: np.ndarray, goal: np.ndarray, peds: np.ndarray, ped_vel: np.ndarray,
                     valid: np.ndarray, cfg: SocialForceConfig) -> np.ndarray:
    """Helbing & Molnár elliptical repulsion from every valid pedestrian; pos [E, 2], peds [E, M, 2] -> [E, 2]."""
    r = pos[:, None, :] - peds  # [E, M, 2] pedestrian -> robot
    s = ped_vel * cfg.ellipse_step_s
    r_s = r - s
    nr, nrs, ns = _norm(r), _norm(r_s), _norm(s)
    b = 0.5 * np.sqrt(np.maximum((nr + nrs) ** 2 - ns ** 2, 1e-12))
    grad_b = ((nr + nrs) / (4.0 * b))[..., None] * (r / nr[..., None] + r_s / nrs[..., None])
    magnitude = cfg.v0 / cfg.sigma_m * np.exp(-b / cfg.sigma_m)
    force = magnitude[..., None] * grad_b
    # field of view: the direction the robot looks (its motion, or the goal direction at rest)
    speed = _norm(vel)[:, None]
    look = np.where(speed > 1e-3, vel / speed, (goal - pos) / _norm(goal - pos)[:, None])
    towards = -r / nr[..., None]  # robot -> pedestrian
    in_view = (towards * look[:, None, :]).sum(-1) >= math.cos(math.radians(cfg.fov_deg / 2))
    weight = np.where(in_view, 1.0, cfg.behind_weight) * valid
    return _turn((weight[..., None] * force).sum(1), cfg.keep_right_deg)


def prediction_force(pos: np.ndarray, vel: np.ndarray, pred: np.ndarray, probs: np.ndarray, valid: np.ndarray,
                     times: np.ndarray, cfg: SocialForceConfig) -> np.ndarray:
    """Repulsion from predicted positions; pred [E, M, K, T, 2] at ``times`` [T] ahead, probs [E, M, K],
    valid [E, M] -> [E, 2] (see the module docstring)."""
    if pred.shape[3] == 0 or not valid.any():
        return np.zeros_like(pos)
    w = cfg.horizon_weights(times)  # [T]
    future_robot = pos[:, None, :] + times[:, None] * vel[:, None, :]  # [E, T, 2]
    d = future_robot[:, None, None] - pred  # [E, M, K, T, 2]
    nd = _norm(d)
    sigma = cfg.sigma_m + cfg.pred_sigma_growth * times  # [T]
    magnitude = cfg.v0 / sigma * np.exp(-nd / sigma)
    weight = w * np.nan_to_num(probs)[..., None] * valid[..., None, None]
    force = (weight * magnitude)[..., None] * d / nd[..., None]
    force = np.where(np.isfinite(force), force, 0.0)
    return _turn(cfg.pred_gain * force.sum((1, 2, 3)), cfg.keep_right_deg)
