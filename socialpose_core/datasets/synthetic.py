"""The built-in synthetic crowd: pedestrians and cyclists with bodies, the default dataset.

Agents walk (or ride) toward waypoint goals along routes with 90-degree corners, curves and slight
bends, pushed apart by Helbing & Molnár (1995) social forces. Each agent gets an Human3.6M-17
body: a gait cycle whose frequency grows with speed, arms swinging against the legs, a forward
lean on acceleration (backward on deceleration), a lean into turns, and head / trunk yaw that
lead upcoming turns the way people's do: on sharp corners the head turns toward the new
direction about 1 s ahead of the walking direction (Grasso et al. 1998), on curves it leads the
walking direction by about 200 ms (Grasso et al. 1996), and the trunk follows the head. That lead
is what makes pose informative about the future: a turn shows in the observed head and shoulders
before it shows in the observed path. A pinhole camera gives the 2D keypoints.

Everything is numpy, vectorised over agents (and over many independent little worlds at once);
the only Python loops run over time steps and route events. ``docs/synthetic.md`` explains each
parameter. Entry points: ``generate_dataset`` (scenes in a protocol), ``generate_episodes`` (long
episodes for the navigation simulation) with ``episode_window``, and ``SPEC``.
"""

from __future__ import annotations

import math
from typing import Optional

import attrs
import numpy as np

from socialpose_core.datasets import DatasetSpec, DataError, option_number
from socialpose_core.scene import CYCLIST, PEDESTRIAN, Dataset, Protocol, Scene, SceneMeta

SKELETON = "h36m_17"
DEFAULT_PROTOCOL = Protocol(obs_len=9, pred_len=12, fps=2.5, units="m")
_SPLITS = ("train", "val", "test")
# h36m_17 joint indices (Martinez order): "neck" is the Neck/Nose point, in front of the head.
(_PELVIS, _RHIP, _RKNEE, _RANKLE, _LHIP, _LKNEE, _LANKLE, _SPINE, _THORAX, _NOSE, _HEAD,
 _LSHOULDER, _LELBOW, _LWRIST, _RSHOULDER, _RELBOW, _RWRIST) = range(17)
_DEG = math.pi / 180.0
_G = 9.81


@attrs.frozen
class CrowdConfig:
    """Every knob of the synthetic crowd, with the reason for its default.

    Lengths in metres, times in seconds, speeds in m/s, angles in degrees.
    """

    # --- simulation -------------------------------------------------------------------------
    # 10 Hz: fine enough for stable explicit integration of forces with a 0.5 s relaxation time,
    # and an integer multiple of the 2.5 fps and 5 fps protocols (4 and 2 sub-steps per frame).
    sim_fps: float = 10.0
    # Time simulated before a scene's first frame so the crowd has left its start grid and the
    # social forces have shaped the paths.
    warmup_s: float = 2.0
    # Time simulated after a scene's last frame: the head and trunk lead the path by up to 1 s,
    # so the body at the last frame needs the route and the path a little beyond it.
    tail_s: float = 1.5
    # Agents per little world that one scene is cut from, in a square of this side: 10 in 14 m
    # x 14 m (0.05 per m^2) is a sidewalk / plaza density where agents meet and avoid each other
    # a few times per scene without queueing.
    agents: int = 10
    arena_m: float = 14.0
    # Neighbours kept in a scene: agents that come within this distance of the primary during the
    # observed steps (about the range at which people adjust to each other, and Trajnet++-like).
    neighbour_radius_m: float = 8.0
    # Fraction of agents that are cyclists (about 10% of road users in the paper's Urban data).
    cyclists: float = 0.1

    # --- walking and riding speeds ----------------------------------------------------------
    # Preferred walking speed ~ N(1.34, 0.26) m/s: Helbing & Molnár (1995) after Henderson.
    walk_speed_mean: float = 1.34
    walk_speed_std: float = 0.26
    walk_speed_min: float = 0.6
    walk_speed_max: float = 2.0
    # Urban cycling speed 4-5 m/s (14-18 km/h).
    cycle_speed_min: float = 4.0
    cycle_speed_max: float = 5.0
    # Maximal speed as a multiple of the preferred one (Helbing & Molnár's 1.3).
    max_speed_factor: float = 1.3
    # Relaxation time of goal attraction: 0.5 s for pedestrians (Helbing & Molnár 1995); a bicycle
    # turns and brakes slower, 1.0 s gives it a turn radius of about v * tau = 4-5 m.
    tau_walk_s: float = 0.5
    tau_cycle_s: float = 1.0

    # --- social force (Helbing & Molnár 1995, elliptical potential) ---------------------------
    # V(b) = V0 exp(-b / sigma) with V0 = 2.1 m^2/s^2, sigma = 0.3 m, the ellipse spanned by the
    # other's step over 2 s; influence from behind weighted 0.5 outside a 200-degree field of view.
    sf_v0: float = 2.1
    sf_sigma_m: float = 0.3
    sf_step_s: float = 2.0
    sf_fov_deg: float = 200.0
    sf_behind_weight: float = 0.5
    # Body contact: a stiff push when two bodies overlap (radius 0.3 m, the upper end of Helbing et
    # al. 2000's 0.25-0.35 m, i.e. shoulders plus a small margin; 0.5 m for a bicycle), so a
    # head-on squeeze never walks one agent through another: with the elliptical potential alone
    # about 6% of passing pairs came closer than 0.5 m, with it under 1%.
    body_radius_m: float = 0.3
    bike_radius_m: float = 0.5
    contact_stiffness: float = 50.0

    # --- routes -----------------------------------------------------------------------------
    # A route is a chain of events; each is a straight leg then a turn. Sharp ~90-degree corners
    # (street corners, Grasso et al. 1998's task), curves (Grasso et al. 1996's task) and slight
    # bends, in proportions that give about one clear turn per 8-second scene.
    p_corner: float = 0.35
    p_curve: float = 0.3
    corner_deg_min: float = 70.0
    corner_deg_max: float = 110.0
    curve_deg_min: float = 45.0
    curve_deg_max: float = 135.0
    curve_radius_min_m: float = 2.5
    curve_radius_max_m: float = 6.0
    bend_deg_max: float = 20.0
    leg_min_m: float = 3.0
    leg_max_m: float = 9.0
    # Cyclists' legs and curves are this much longer: a bicycle needs room to turn.
    cycle_route_scale: float = 3.0
    # Once an agent is outside half the arena, a turn goes to the centre's side with this
    # probability, and walking away from the centre it turns back (a corner) with it too, so long
    # episodes keep a crowd around the robot.
    p_turn_inward: float = 0.8
    # Waypoint reached within this distance (or when its gate line is crossed).
    switch_radius_m: float = 0.5
    # People slow down in sharp turns (Orendurff et al. 2006): up to 25% slower for a 90-degree
    # corner, starting 2 m before it; the deceleration and re-acceleration show as lean.
    corner_slowdown: float = 0.25
    corner_slowdown_m: float = 2.0
    # Pedestrians sometimes stop at a waypoint (waiting, looking at a shop) for 1-3 s, which gives
    # static stretches and clear deceleration / acceleration.
    p_pause: float = 0.08
    pause_min_s: float = 1.0
    pause_max_s: float = 3.0
    arrive_m: float = 1.5

    # --- body -------------------------------------------------------------------------------
    # Body scale ~ N(1, 0.05): adult stature 1.65-1.85 m around a 1.75 m reference body.
    body_scale_std: float = 0.05
    # Stride frequency f = f0 * sqrt(v / v_ref), f0 = 0.95 Hz at 1.3 m/s: step frequency rises
    # with speed, roughly with its square root (Grieve & Gear 1966; Dean 1965).
    stride_hz: float = 0.95
    stride_ref_speed: float = 1.3
    # Pedalling cadence ~80 rpm at 4.5 m/s, scaled with speed (a fixed gear).
    cadence_hz: float = 1.33
    cadence_ref_speed: float = 4.5
    # Head yaw leads the walking direction by 200 ms on curves (Grasso et al. 1996).
    head_lead_s: float = 0.2
    # On a sharp corner (a turn of at least corner_min_deg) the head starts toward the new
    # direction 1 s ahead of the path's turn (Grasso et al. 1998) and reaches head_corner_gain of
    # the turn angle (about 40 degrees of 90) as the path starts turning.
    corner_min_deg: float = 45.0
    head_corner_lead_s: float = 1.0
    head_corner_gain: float = 0.45
    # The trunk (shoulders) follows the head: a 100 ms lead on curves, and on corners it starts
    # 0.5 s ahead and reaches 20% of the turn (Imai et al. 2001: head, then trunk, then path).
    trunk_lead_s: float = 0.1
    trunk_corner_lead_s: float = 0.5
    trunk_corner_gain: float = 0.2
    # After the corner the anticipation fades over this time, as the path catches up.
    corner_hold_s: float = 1.2
    # People also glance around: a slow random head yaw (Ornstein-Uhlenbeck, 8 degrees std, 1.5 s
    # correlation time). It keeps the head an honest, noisy cue, not a copy of the future.
    head_wander_deg: float = 8.0
    head_wander_s: float = 1.5
    # Lean: forward pitch of the trunk = base + gain * forward acceleration, clipped; pedestrians
    # walk nearly upright (3 degrees), cyclists lean over the handlebar (25 degrees). 5 degrees per
    # m/s^2 makes a 1 m/s^2 start or stop plainly visible.
    lean_base_walk_deg: float = 3.0
    lean_base_cycle_deg: float = 25.0
    lean_gain_deg: float = 5.0
    lean_max_deg: float = 15.0
    # Roll into turns: atan(v * omega / g) for a bicycle (the physics of balance), a quarter of it
    # for pedestrians (who lean far less), clipped.
    roll_walk_factor: float = 0.25
    roll_max_deg: float = 30.0

    # --- camera (pinhole, 2D keypoints) -------------------------------------------------------
    # A static surveillance camera 6 m up, 8-16 m (ground distance) from the primary's last
    # observed position, from a random azimuth, pitched down to look at it; JTA's intrinsics
    # (1920 x 1080, focal 1158 px, principal point at the image centre).
    camera_height_m: float = 6.0
    camera_distance_min_m: float = 8.0
    camera_distance_max_m: float = 16.0
    # ...pulled back where needed so that no agent of the scene comes nearer than 5 m along the
    # camera's ground direction: every body stays well inside the image (at 5 m a 1.75 m person is
    # about 400 of the 1080 rows), as in a real surveillance view.
    camera_min_depth_m: float = 5.0
    focal_px: float = 1158.0
    image_width: int = 1920
    image_height: int = 1080
    # Height of the reference body used for pose2d_scale (see ``pose2d_scale``).
    person_height_m: float = 1.75

    # --- masks ------------------------------------------------------------------------------
    # Probability that a keypoint of a frame is hidden (both 3D and 2D), off by default: the
    # crowd's bodies are ground truth, like JTA's.
    occlusion: float = 0.0
    # Trajectories as the camera sees them: the ground point under each agent projected into the
    # image, in pixels (protocol units "px"), like ACTEV's pixel tracks; the bodies are the same.
    # A position behind the camera (depth under 1 m) is missing. Off: metres on the ground plane.
    pixel_tracks: bool = False

    def __attrs_post_init__(self):
        checks = [
            (self.sim_fps > 0, "sim_fps must be > 0"),
            (self.agents >= 1, "agents must be >= 1"),
            (0.0 <= self.cyclists <= 1.0, "cyclists must be a fraction in [0, 1]"),
            (0.0 <= self.occlusion < 1.0, "occlusion must be in [0, 1)"),
            (self.p_corner + self.p_curve <= 1.0, "p_corner + p_curve must be <= 1"),
            (self.leg_min_m > 0 and self.leg_max_m >= self.leg_min_m, "need 0 < leg_min_m <= leg_max_m"),
            (self.camera_distance_min_m > 0, "camera_distance_min_m must be > 0"),
        ]
        for ok, message in checks:
            if not ok:
                raise DataError(f"CrowdConfig: {message}")

    @property
    def pose2d_scale(self) -> float:
        """Pixel height of the reference body at the middle camera distance (about 150 px)."""
        d = 0.5 * (self.camera_distance_min_m + self.camera_distance_max_m)
        return float(self.focal_px * self.person_height_m / math.hypot(d, self.camera_height_m))


# ----------------------------------------------------------------------------------------------
# routes
# ----------------------------------------------------------------------------------------------

_SUB = 6  # waypoints per route event: a straight leg (in pieces) or a leg plus a curve's arc


def _plan_routes(rng, start, heading0, cyc, n_events, cfg: CrowdConfig, centre, half):
    """Waypoint chains for B agents. Returns waypoints [B, M, 2], the heading of the segment that
    ends at each waypoint [B, M], the turn taken at each waypoint [B, M] and pause lengths [B, M]."""
    b = start.shape[0]
    scale = np.where(cyc, cfg.cycle_route_scale, 1.0)
    pos = start.astype(np.float64).copy()
    head = heading0.astype(np.float64).copy()
    lengths, turns = [], []  # per sub-step: length, turn applied before it
    pauses = []
    for e in range(n_events):
        u = rng.random(b)
        to_c = centre - pos
        outside = np.hypot(to_c[:, 0], to_c[:, 1]) > 0.5 * half * scale  # cyclists roam wider
        away = np.cos(head) * to_c[:, 0] + np.sin(head) * to_c[:, 1] < 0
        # outside and walking away from the centre: turn back (a corner toward the centre side)
        back = outside & away & (rng.random(b) < cfg.p_turn_inward)
        corner = (u < cfg.p_corner) | back
        curve = (~corner) & (u < cfg.p_corner + cfg.p_curve)
        bend = ~(corner | curve)
        side = np.sign(np.cos(head) * to_c[:, 1] - np.sin(head) * to_c[:, 0])  # +1: centre on the left
        side = np.where(side == 0, 1.0, side)
        p_in = np.where(outside, cfg.p_turn_inward, 0.5)
        sign = np.where(back | (rng.random(b) < p_in), side, -side)
        corner_ang = rng.uniform(cfg.corner_deg_min, cfg.corner_deg_max, b) * _DEG
        curve_ang = rng.uniform(cfg.curve_deg_min, cfg.curve_deg_max, b) * _DEG
        bend_ang = rng.uniform(0.0, cfg.bend_deg_max, b) * _DEG
        radius = rng.uniform(cfg.curve_radius_min_m, cfg.curve_radius_max_m, b) * scale
        leg = rng.uniform(cfg.leg_min_m, cfg.leg_max_m, b) * scale
        first_turn = sign * np.where(corner, corner_ang, np.where(bend, bend_ang, 0.0))
        if e == 0:
            first_turn = np.zeros(b)  # a route starts in the agent's initial direction
        arc_turn = np.where(curve, sign * curve_ang / (_SUB - 1), 0.0)
        arc_len = radius * curve_ang / (_SUB - 1)
        # non-curve events: the leg is cut into _SUB pieces; curve events: leg, then the arc
        arc_pieces = np.concatenate([leg[:, None], np.repeat(arc_len[:, None], _SUB - 1, 1)], 1)
        piece_len = np.where(curve[:, None], arc_pieces, np.repeat((leg / _SUB)[:, None], _SUB, 1))
        piece_turn = np.concatenate([first_turn[:, None], np.repeat(arc_turn[:, None], _SUB - 1, 1)], 1)
        for k in range(_SUB):
            head = head + piece_turn[:, k]
            pos = pos + piece_len[:, k, None] * np.stack([np.cos(head), np.sin(head)], -1)
            lengths.append(piece_len[:, k])
            turns.append(piece_turn[:, k])
        pause = np.where((~cyc) & (rng.random(b) < cfg.p_pause),
                         rng.uniform(cfg.pause_min_s, cfg.pause_max_s, b), 0.0)
        pauses.append(np.zeros((b, _SUB - 1)))
        pauses.append(pause[:, None])
    lengths = np.stack(lengths, 1)
    turns = np.stack(turns, 1)
    seg_heading = heading0[:, None] + np.cumsum(turns, 1)
    steps = lengths[..., None] * np.stack([np.cos(seg_heading), np.sin(seg_heading)], -1)
    wps = start[:, None, :] + np.cumsum(steps, 1)
    # the turn taken at waypoint k is the turn before segment k + 1
    turn_at = np.concatenate([turns[:, 1:], np.zeros((b, 1))], 1)
    return wps, seg_heading, turn_at, np.concatenate(pauses, 1)


# ----------------------------------------------------------------------------------------------
# simulation
# ----------------------------------------------------------------------------------------------


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _simulate(rng, worlds: int, cfg: CrowdConfig, n_steps: int, dt: float, arena: float):
    """Social-force crowds in ``worlds`` independent worlds of ``cfg.agents`` agents.

    Returns a dict of arrays over [W, A, S] (S = n_steps + 1 states): pos, vel, idx (target
    waypoint), plus per-agent cyc, scale, and the routes.
    """
    w, a = worlds, cfg.agents
    b = w * a
    half = 0.5 * arena
    cyc = rng.random((w, a)) < cfg.cyclists
    # start positions: distinct cells of a jittered grid, so no two agents start overlapping
    g = int(math.ceil(math.sqrt(a))) + 1
    cell = arena / g
    cells = np.argsort(rng.random((w, g * g)), 1)[:, :a]
    start = np.stack([(cells % g + rng.uniform(0.2, 0.8, (w, a))) * cell - half,
                      (cells // g + rng.uniform(0.2, 0.8, (w, a))) * cell - half], -1)
    heading0 = rng.uniform(-np.pi, np.pi, (w, a))
    v0 = np.where(cyc, rng.uniform(cfg.cycle_speed_min, cfg.cycle_speed_max, (w, a)),
                  np.clip(rng.normal(cfg.walk_speed_mean, cfg.walk_speed_std, (w, a)),
                          cfg.walk_speed_min, cfg.walk_speed_max))
    travel = float(cfg.cycle_speed_max if cfg.cyclists > 0 else cfg.walk_speed_max) * n_steps * dt
    shortest = cfg.leg_min_m * (cfg.cycle_route_scale if cfg.cyclists > 0 else 1.0)
    n_events = int(math.ceil(travel / shortest)) + 2
    wps, seg_heading, turn_at, pause_at = _plan_routes(
        rng, start.reshape(b, 2), heading0.reshape(b), cyc.reshape(b), n_events, cfg, np.zeros((b, 2)), half)
    m = wps.shape[1]
    wps = wps.reshape(w, a, m, 2)
    seg_dir = np.stack([np.cos(seg_heading), np.sin(seg_heading)], -1).reshape(w, a, m, 2)
    turn_at = turn_at.reshape(w, a, m)
    pause_at = pause_at.reshape(w, a, m)
    tau = np.where(cyc, cfg.tau_cycle_s, cfg.tau_walk_s)
    vmax = v0 * cfg.max_speed_factor
    radius = np.where(cyc, cfg.bike_radius_m, cfg.body_radius_m)
    rsum = (radius[:, :, None] + radius[:, None, :]).astype(np.float32)
    cos_fov = np.float32(math.cos(0.5 * cfg.sf_fov_deg * _DEG))
    offdiag = (1.0 - np.eye(a, dtype=np.float32))[None]
    sf_scale, inv_sigma = np.float32(cfg.sf_v0 / cfg.sf_sigma_m), np.float32(1.0 / cfg.sf_sigma_m)
    corner_turn = np.abs(turn_at) >= cfg.corner_min_deg * _DEG

    # one table of what the loop reads about each waypoint: position, incoming direction, corner
    # slowdown, pause length; gathered once per step
    slow = cfg.corner_slowdown * np.minimum(np.abs(turn_at) / (0.5 * np.pi), 1.0) * corner_turn
    table = np.concatenate([wps, seg_dir, slow[..., None], pause_at[..., None]], -1).astype(np.float32)
    table = table.reshape(w * a, m, 6)
    rows = np.arange(w * a)
    f32 = np.float32
    x = start.astype(f32)
    v = (v0[..., None] * seg_dir[:, :, 0]).astype(f32)
    v0, tau, vmax = v0.astype(f32), tau.astype(f32), vmax.astype(f32)
    idx = np.zeros((w, a), dtype=np.int64)
    pause_left = np.zeros((w, a), f32)
    pos = np.empty((w, a, n_steps + 1, 2), f32)
    vel = np.empty((w, a, n_steps + 1, 2), f32)
    idx_hist = np.empty((w, a, n_steps + 1), np.int32)
    for t in range(n_steps + 1):
        wp = table[rows, idx.reshape(-1)].reshape(w, a, 6)
        d = wp[..., :2] - x
        dist = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])
        passed = d[..., 0] * wp[..., 2] + d[..., 1] * wp[..., 3] < 0
        switch = ((dist < cfg.switch_radius_m) | passed) & (idx < m - 1)
        if switch.any():
            pause_left = np.where(switch, np.maximum(pause_left, wp[..., 5]), pause_left)
            idx = idx + switch
            wp = table[rows, idx.reshape(-1)].reshape(w, a, 6)
            d = wp[..., :2] - x
            dist = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])
        pos[:, :, t], vel[:, :, t], idx_hist[:, :, t] = x, v, idx
        if t == n_steps:
            break
        e_des = d / np.maximum(dist, 1e-6)[..., None]
        # desired speed: slower toward a sharp corner, arriving at a pause point, zero while paused
        factor = 1.0 - wp[..., 4] * np.clip(1.0 - dist / cfg.corner_slowdown_m, 0.0, 1.0)
        factor = factor * np.where(wp[..., 5] > 0, np.clip(dist / cfg.arrive_m, 0.15, 1.0), 1.0)
        factor = np.where(pause_left > 0, 0.0, factor).astype(f32)
        force = ((v0 * factor)[..., None] * e_des - v) / tau[..., None]
        # Helbing & Molnar repulsion on a from b, elliptical potential of b's step (float32, [W, A, A])
        rx = x[:, :, None, 0] - x[:, None, :, 0]  # a - b
        ry = x[:, :, None, 1] - x[:, None, :, 1]
        rn = np.sqrt(rx * rx + ry * ry)
        sx = v[:, None, :, 0] * f32(cfg.sf_step_s)  # b's step
        sy = v[:, None, :, 1] * f32(cfg.sf_step_s)
        r2x, r2y = rx - sx, ry - sy
        r2n = np.sqrt(r2x * r2x + r2y * r2y)
        both = rn + r2n
        bsemi = 0.5 * np.sqrt(np.maximum(both * both - (sx * sx + sy * sy), 1e-8))
        ex, ey = e_des[:, :, None, 0], e_des[:, :, None, 1]
        seen = -(rx * ex + ry * ey) >= rn * cos_fov
        mag = (sf_scale * np.exp(-bsemi * inv_sigma)) * both / (4.0 * bsemi)
        mag *= np.where(seen, offdiag, offdiag * cfg.sf_behind_weight)
        inv_rn = 1.0 / np.maximum(rn, 1e-6)
        inv_r2n = 1.0 / np.maximum(r2n, 1e-6)
        push = np.maximum(rsum - rn, 0.0) * (cfg.contact_stiffness * offdiag) * inv_rn
        fx = mag * (rx * inv_rn + r2x * inv_r2n) + push * rx
        fy = mag * (ry * inv_rn + r2y * inv_r2n) + push * ry
        force = force + np.stack([fx.sum(2), fy.sum(2)], -1)
        v = v + force * dt
        speed = np.hypot(v[..., 0], v[..., 1])
        v = v * np.minimum(1.0, vmax / np.maximum(speed, 1e-9))[..., None]
        x = x + v * dt
        pause_left = np.maximum(pause_left - dt, 0.0)
    return dict(pos=pos, vel=vel, idx=idx_hist, cyc=cyc, wps=wps, seg_heading=seg_heading.reshape(w, a, m),
                turn_at=turn_at, corner_turn=corner_turn)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _body_angles(rng, sim, cfg: CrowdConfig, dt: float, frames: np.ndarray):
    """At the simulation steps ``frames`` [F] (each with a step before and after it): walking
    heading, trunk and head yaw, gait phase, speed, forward acceleration and turn rate, [W, A, F]."""
    vel = sim["vel"].astype(np.float64)
    w, a, s, _ = vel.shape
    speed = np.hypot(vel[..., 0], vel[..., 1])
    raw = np.arctan2(vel[..., 1], vel[..., 0])
    # heading: follows the velocity direction, held while (nearly) standing still
    heading = np.empty((w, a, s))
    heading[..., 0] = raw[..., 0]
    gain = np.clip(speed / 0.3, 0.0, 1.0)
    for t in range(1, s):
        heading[..., t] = heading[..., t - 1] + gain[..., t] * _wrap(raw[..., t] - heading[..., t - 1])

    def ahead_of(x, lead_s):  # x at frames + lead (the simulation runs tail_s past the last frame)
        return x[..., np.minimum(frames + int(round(lead_s / dt)), s - 1)]

    # corner events: the step at which the target waypoint moves past a corner, the new direction
    idx = sim["idx"]
    wi, ai = np.arange(w)[:, None, None], np.arange(a)[None, :, None]
    prev = np.concatenate([idx[..., :1], idx[..., :-1]], -1)
    event = (idx != prev) & sim["corner_turn"][wi, ai, prev]
    new_dir = sim["seg_heading"][wi, ai, idx]
    big = 1e9
    f_of = {int(t): f for f, t in enumerate(frames)}
    nf = len(frames)
    next_t, next_dir = np.full((w, a, nf), big), np.zeros((w, a, nf))
    last_t, last_dir = np.full((w, a, nf), -big), np.zeros((w, a, nf))
    nt, nd = np.full((w, a), big), np.zeros((w, a))
    lt, ld = np.full((w, a), -big), np.zeros((w, a))
    for t in range(s - 1, -1, -1):
        if event[..., t].any():
            nt = np.where(event[..., t], t * dt, nt)
            nd = np.where(event[..., t], new_dir[..., t], nd)
        if t in f_of:
            next_t[..., f_of[t]], next_dir[..., f_of[t]] = nt, nd
    for t in range(s):
        if event[..., t].any():
            lt = np.where(event[..., t], t * dt, lt)
            ld = np.where(event[..., t], new_dir[..., t], ld)
        if t in f_of:
            last_t[..., f_of[t]], last_dir[..., f_of[t]] = lt, ld
    t_now = frames * dt
    until, since = next_t - t_now, t_now - last_t

    def anticipate(base, lead_s, gain_):
        ahead = until <= lead_s
        w_ahead = gain_ * _smoothstep(1.0 - until / lead_s)
        w_after = gain_ * (1.0 - _smoothstep(since / cfg.corner_hold_s))
        weight = np.where(ahead, w_ahead, np.where(since < cfg.corner_hold_s, w_after, 0.0))
        target = np.where(ahead, next_dir, last_dir)
        return base + weight * _wrap(target - base)

    head = anticipate(ahead_of(heading, cfg.head_lead_s), cfg.head_corner_lead_s, cfg.head_corner_gain)
    trunk = anticipate(ahead_of(heading, cfg.trunk_lead_s), cfg.trunk_corner_lead_s, cfg.trunk_corner_gain)
    # glances: Ornstein-Uhlenbeck head yaw offset, exact at the frame spacing
    if cfg.head_wander_deg > 0:
        sd = cfg.head_wander_deg * _DEG
        gaps = np.diff(frames) * dt
        noise = rng.normal(0.0, 1.0, (w, a, nf))
        wander = np.empty((w, a, nf))
        wander[..., 0] = sd * noise[..., 0]
        for f in range(1, nf):
            rho = math.exp(-gaps[f - 1] / cfg.head_wander_s)
            wander[..., f] = rho * wander[..., f - 1] + sd * math.sqrt(1 - rho * rho) * noise[..., f]
        head = head + wander
    cyc = sim["cyc"][..., None]
    freq = np.where(cyc, cfg.cadence_hz * speed / cfg.cadence_ref_speed,
                    cfg.stride_hz * np.sqrt(speed / cfg.stride_ref_speed))
    phase = rng.uniform(0, 2 * np.pi, (w, a, 1)) + 2 * np.pi * np.cumsum(freq * dt, -1)[..., frames]
    before, after = np.maximum(frames - 1, 0), np.minimum(frames + 1, s - 1)
    span = (after - before) * dt
    acc = (speed[..., after] - speed[..., before]) / span
    omega = (heading[..., after] - heading[..., before]) / span
    return dict(heading=heading[..., frames], head=head, trunk=trunk, phase=phase, speed=speed[..., frames],
                acc=acc, omega=omega)


# ----------------------------------------------------------------------------------------------
# bodies
# ----------------------------------------------------------------------------------------------


def _rot(a, b, c, psi):
    """Local (forward, left, up) offsets turned by yaw psi into world (x, y, z)."""
    cp, sp = np.cos(psi), np.sin(psi)
    return np.stack([a * cp - b * sp, a * sp + b * cp, c + 0.0 * a], -1)


def _pitch_roll(a, b, c, pitch, roll):
    """Lean: pitch forward (about the left axis), then roll left (about the forward axis)."""
    a, c = a * np.cos(pitch) + c * np.sin(pitch), -a * np.sin(pitch) + c * np.cos(pitch)
    b, c = b * np.cos(roll) - c * np.sin(roll), b * np.sin(roll) + c * np.cos(roll)
    return a, b, c


def _ik_knee(hip_a, hip_c, foot_a, foot_c, thigh, shank):
    """Knee of a two-link leg in the sagittal plane, bent forward."""
    da, dc = foot_a - hip_a, foot_c - hip_c
    d = np.clip(np.hypot(da, dc), 0.2, (thigh + shank) * 0.999)
    cos_h = np.clip((thigh ** 2 + d ** 2 - shank ** 2) / (2 * thigh * d), -1.0, 1.0)
    ang = np.arctan2(dc, da) + np.arccos(cos_h)
    return hip_a + thigh * np.cos(ang), hip_c + thigh * np.sin(ang)


def _bodies(ang, cyc, scale, cfg: CrowdConfig):
    """h36m_17 poses [M, F, 17, 3], pelvis-relative, world axes, from body angles [M, F]."""
    s = scale[:, None]
    cy = cyc[:, None]
    speed, phase = ang["speed"], ang["phase"]
    psi_p = ang["heading"]
    psi_t, psi_h = ang["trunk"], ang["head"]
    thigh, shank, hip_w = 0.45 * s, 0.43 * s, 0.11 * s
    z = np.zeros_like(speed)
    # gait amplitudes from step length = v / (2 f)
    freq = cfg.stride_hz * np.sqrt(np.maximum(speed, 0.0) / cfg.stride_ref_speed)
    step_len = np.where(freq > 1e-3, speed / np.maximum(2 * freq, 1e-3), 0.0)
    a_hip = np.arcsin(np.clip(step_len / (2 * (thigh + shank)), 0.0, 0.55))
    amp = np.minimum(a_hip / 0.4, 1.0)  # 1 at a normal 1.3 m/s gait; knee flexion peaks near 60 degrees
    pelvis_rot = 0.08 * amp * np.sin(phase)
    psi_p = psi_p + np.where(cy, 0.0, pelvis_rot)
    psi_t = psi_t - np.where(cy, 0.0, 0.5 * pelvis_rot)

    pitch = np.where(cy, cfg.lean_base_cycle_deg, cfg.lean_base_walk_deg) * _DEG + np.clip(
        cfg.lean_gain_deg * ang["acc"], -cfg.lean_max_deg, cfg.lean_max_deg) * _DEG
    roll = np.clip(np.arctan(speed * ang["omega"] / _G) * np.where(cy, 1.0, cfg.roll_walk_factor),
                   -cfg.roll_max_deg * _DEG, cfg.roll_max_deg * _DEG)

    joints = [None] * 17
    joints[_PELVIS] = np.zeros(speed.shape + (3,))
    # legs, in the pelvis frame
    legs = ((-1.0, _RHIP, _RKNEE, _RANKLE, phase), (1.0, _LHIP, _LKNEE, _LANKLE, phase + np.pi))
    for side, hip_j, knee_j, ankle_j, ph in legs:
        alpha = a_hip * np.sin(ph)
        beta = 0.08 + 1.0 * amp * np.maximum(np.cos(ph), 0.0) ** 2
        ka, kc = thigh * np.sin(alpha), -thigh * np.cos(alpha)
        fa, fc = ka + shank * np.sin(alpha - beta), kc - shank * np.cos(alpha - beta)
        # cyclist: feet on the pedals around a crank centre below and ahead of the saddle
        pa = 0.22 * s + 0.17 * s * np.cos(ph)
        pc = -0.62 * s + 0.17 * s * np.sin(ph)
        cka, ckc = _ik_knee(0.0, 0.0, pa, pc, thigh, shank)
        ka, kc = np.where(cy, cka, ka), np.where(cy, ckc, kc)
        fa, fc = np.where(cy, pa, fa), np.where(cy, pc, fc)
        hb = side * hip_w
        for j, (ja, jb, jc) in ((hip_j, (z, hb + z, z)), (knee_j, (ka, hb + z, kc)), (ankle_j, (fa, hb + z, fc))):
            la, lb, lc = _pitch_roll(ja, jb, jc, 0.0, roll)
            joints[j] = _rot(la, lb, lc, psi_p)
    # trunk, in the trunk frame with lean
    for j, (ja, jb, jc) in ((_SPINE, (z, z, 0.23 * s + z)), (_THORAX, (z, z, 0.50 * s + z))):
        joints[j] = _rot(*_pitch_roll(ja, jb, jc, pitch, roll), psi_t)
    base = _rot(*_pitch_roll(z, z, 0.58 * s + z, pitch, roll), psi_t)
    joints[_NOSE] = base + _rot(0.10 * s + z, z, 0.07 * s + z, psi_h)
    joints[_HEAD] = base + _rot(-0.01 * s + z, z, 0.17 * s + z, psi_h)
    # arms: hang from the shoulders and swing against the legs; a cyclist's hands hold the bar
    a_arm = 0.8 * a_hip
    arms = ((1.0, _LSHOULDER, _LELBOW, _LWRIST, 1.0), (-1.0, _RSHOULDER, _RELBOW, _RWRIST, -1.0))
    for side, sh_j, el_j, wr_j, sign in arms:
        sh_local = _pitch_roll(z, side * 0.17 * s + z, 0.47 * s + z, pitch, roll)
        sh = _rot(*sh_local, psi_t)
        gamma = sign * a_arm * np.sin(phase)
        eps = 0.35 + 0.5 * np.maximum(gamma, 0.0)
        el = sh + _rot(0.28 * s * np.sin(gamma), z, -0.28 * s * np.cos(gamma), psi_t)
        wr = el + _rot(0.26 * s * np.sin(gamma + eps), z, -0.26 * s * np.cos(gamma + eps), psi_t)
        # cyclist: wrists at the handlebar (bike frame = walking heading), elbows bent out and down
        bar = _rot(*_pitch_roll(0.55 * s + z, side * 0.22 * s + z, 0.22 * s + z, 0.0, roll), ang["heading"])
        cel = 0.5 * (sh + bar) + _rot(-0.04 * s + z, side * 0.05 * s + z, -0.08 * s + z, psi_t)
        joints[sh_j] = sh
        joints[el_j] = np.where(cy[..., None], cel, el)
        joints[wr_j] = np.where(cy[..., None], bar, wr)
    return np.stack(joints, -2).astype(np.float32)


def _camera(rng, target, cfg: CrowdConfig, seen=None, seen_mask=None):
    """Pinhole cameras looking at ``target`` [M, 2]: rotation [M, 3, 3] (rows: right, down,
    forward; world to camera) and centre [M, 3]. ``seen`` [M, K, 2] (with ``seen_mask`` [M, K]) are
    ground positions the camera must keep at least ``camera_min_depth_m`` in front of it."""
    m = target.shape[0]
    az = rng.uniform(-np.pi, np.pi, m)
    dist = rng.uniform(cfg.camera_distance_min_m, cfg.camera_distance_max_m, m)
    ca, sa = np.cos(az), np.sin(az)
    if seen is not None:
        dx, dy = seen[..., 0] - target[:, None, 0], seen[..., 1] - target[:, None, 1]
        along = dx * ca[:, None] + dy * sa[:, None]
        side = np.abs(dx * sa[:, None] - dy * ca[:, None])
        # in front by camera_min_depth_m, and inside the horizontal field of view (with a 10% margin)
        half_fov = 0.9 * 0.5 * cfg.image_width / cfg.focal_px
        need = np.maximum(cfg.camera_min_depth_m - along, side / half_fov - along)
        if seen_mask is not None:
            need = np.where(seen_mask, need, -np.inf)
        dist = np.maximum(dist, need.max(1))
    pitch = np.arctan2(cfg.camera_height_m, dist)
    cp, sp = np.cos(pitch), np.sin(pitch)
    fwd = np.stack([ca * cp, sa * cp, -sp], -1)
    right = np.stack([sa, -ca, np.zeros(m)], -1)
    down = np.stack([-sp * ca, -sp * sa, -cp], -1)
    centre = np.concatenate([target - dist[:, None] * np.stack([ca, sa], -1),
                             np.full((m, 1), cfg.camera_height_m)], -1)
    return np.stack([right, down, fwd], 1), centre


def _project(traj, pose3d, pelvis_h, rot, centre, cfg: CrowdConfig):
    """Pelvis-relative pixel keypoints [M, F, J, 2] (u right, v down) and a visibility mask
    [M, F, J], False where the body's pelvis is outside the image or a point is within 1 m of the
    camera plane or behind it."""
    rel = [traj[..., 0] - centre[:, None, 0], traj[..., 1] - centre[:, None, 1], pelvis_h[:, None] - centre[:, None, 2]]
    pts = [rel[k][:, :, None] + np.concatenate([np.zeros(traj.shape[:2] + (1,), np.float32), pose3d[..., k]], 2)
           for k in range(3)]  # pelvis first, [M, F, 1 + J]
    r = rot[:, None, None]
    cam = [pts[0] * r[..., i, 0] + pts[1] * r[..., i, 1] + pts[2] * r[..., i, 2] for i in range(3)]
    depth = cam[2]
    dz = cfg.focal_px / np.maximum(depth, 1.0)
    u, v = cam[0] * dz, cam[1] * dz
    out = np.stack([u[:, :, 1:] - u[:, :, :1], v[:, :, 1:] - v[:, :, :1]], -1)
    # absolute pixel position of the pelvis: a body whose pelvis leaves the image is not seen
    pu, pv = u[:, :, :1] + 0.5 * cfg.image_width, v[:, :, :1] + 0.5 * cfg.image_height
    inside = (pu >= 0) & (pu <= cfg.image_width) & (pv >= 0) & (pv <= cfg.image_height) & (depth[:, :, :1] > 1.0)
    visible = (depth[:, :, 1:] > 1.0) & inside
    return np.where(visible[..., None], out, 0.0).astype(np.float32), visible


def _ground_pixels(traj, rot, centre, cfg: CrowdConfig):
    """Absolute pixel positions [M, F, 2] (u right, v down, origin top-left) of the ground points
    ``traj`` [M, F, 2] and whether each is in front of the camera (depth over 1 m)."""
    rel = [traj[..., 0] - centre[:, None, 0], traj[..., 1] - centre[:, None, 1], -centre[:, None, 2] + 0 * traj[..., 0]]
    r = rot[:, None]
    cam = [rel[0] * r[..., i, 0] + rel[1] * r[..., i, 1] + rel[2] * r[..., i, 2] for i in range(3)]
    ok = cam[2] > 1.0
    dz = cfg.focal_px / np.maximum(cam[2], 1.0)
    px = np.stack([cam[0] * dz + 0.5 * cfg.image_width, cam[1] * dz + 0.5 * cfg.image_height], -1)
    return np.where(ok[..., None], px, 0.0).astype(np.float32), ok


# ----------------------------------------------------------------------------------------------
# scenes
# ----------------------------------------------------------------------------------------------


def _check_protocol(protocol: Protocol, cfg: CrowdConfig) -> int:
    if protocol.units != "m":
        raise DataError(f"synthetic: the crowd is simulated in metres; protocol units {protocol.units!r} not supported")
    sub = max(1, int(round(cfg.sim_fps / protocol.fps)))
    return sub


def _scene_chunk(rng, count, protocol: Protocol, cfg: CrowdConfig, split: str, seed: int, first: int):
    sub = _check_protocol(protocol, cfg)
    dt = 1.0 / (protocol.fps * sub)
    t_len = protocol.seq_len
    warm = int(math.ceil(cfg.warmup_s / dt))
    tail = int(math.ceil(cfg.tail_s / dt))
    n_steps = warm + (t_len - 1) * sub + tail
    sim = _simulate(rng, count, cfg, n_steps, dt, cfg.arena_m)
    frames = warm + sub * np.arange(t_len)
    ang = _body_angles(rng, sim, cfg, dt, frames)
    w, a = count, cfg.agents
    traj_all = sim["pos"][:, :, frames]  # [W, A, T, 2]
    obs = protocol.obs_len
    # neighbours: within the radius of the primary (agent 0 of its world) at some observed step
    d = np.linalg.norm(traj_all[:, :, :obs] - traj_all[:, :1, :obs], axis=-1).min(-1)  # [W, A]
    keep = d <= cfg.neighbour_radius_m
    keep[:, 0] = True
    order = np.argsort(np.where(keep, d, np.inf), 1, kind="stable")  # primary first (distance 0)
    n_keep = keep.sum(1)
    # bodies only for kept agents
    wk, ak = np.nonzero(keep)
    flat = {k: v[wk, ak] for k, v in ang.items()}
    cyc = sim["cyc"][wk, ak]
    scale = np.clip(rng.normal(1.0, cfg.body_scale_std, count * a), 0.85, 1.15).reshape(w, a)[wk, ak]
    pose3d = _bodies(flat, cyc, scale, cfg)
    traj = traj_all[wk, ak]
    # the camera keeps the primary and the pedestrians of the scene in its image; a cyclist that
    # rides out of the image has its 2D joints flagged missing at those frames
    seen = traj_all.reshape(w, a * t_len, 2)
    framed = keep & (~sim["cyc"])
    framed[:, 0] = True
    rot, centre = _camera(rng, traj_all[:, 0, obs - 1], cfg, seen, np.repeat(framed, t_len, 1))
    pelvis_h = np.where(cyc, 1.0, 0.95) * scale
    pose2d, vis2d = _project(traj, pose3d, pelvis_h, rot[wk], centre[wk], cfg)
    seen_px = np.ones(traj.shape[:2], dtype=bool)
    if cfg.pixel_tracks:  # the feet's image position replaces the ground position
        traj, seen_px = _ground_pixels(traj, rot[wk], centre[wk], cfg)
        protocol = attrs.evolve(protocol, units="px")
    jv = np.ones(pose3d.shape[:3], dtype=bool)
    if cfg.occlusion > 0:
        jv = rng.random(jv.shape) >= cfg.occlusion
    # assemble the scenes; rows of (wk, ak) are world-major, agent-minor
    row = np.full((w, a), -1)
    row[wk, ak] = np.arange(len(wk))
    meta_kw = dict(dataset="synthetic", protocol=protocol, skeleton3d=SKELETON, skeleton2d=SKELETON,
                   pose2d_scale=cfg.pose2d_scale)
    scenes = []
    valid_all = np.ones((a, t_len), dtype=bool)
    for i in range(w):
        rows = row[i, order[i, :n_keep[i]]]
        n = len(rows)
        scenes.append(Scene(
            traj=traj[rows], valid=valid_all[:n] & seen_px[rows],
            meta=SceneMeta(scene_id=f"synthetic/{split}/seed{seed}/{first + i:06d}", **meta_kw),
            agent_class=np.where(cyc[rows], CYCLIST, PEDESTRIAN),
            pose3d=pose3d[rows], joint_valid3d=jv[rows], pose2d=pose2d[rows], joint_valid2d=jv[rows] & vis2d[rows],
        ))
    return scenes


_CHUNK = 500  # worlds simulated at once: big enough to amortise numpy overhead, small in memory


def generate_scenes(count: int, seed: int = 0, split: str = "train", protocol: Optional[Protocol] = None,
                    config: Optional[CrowdConfig] = None) -> list[Scene]:
    """``count`` scenes of one split; deterministic for (seed, split), and a prefix of a longer run."""
    protocol = protocol or DEFAULT_PROTOCOL
    cfg = config or CrowdConfig()
    if count < 0:
        raise DataError(f"synthetic: a split needs a scene count >= 0, got {count}")
    split_key = _SPLITS.index(split) if split in _SPLITS else 3 + sum(map(ord, split))
    scenes: list[Scene] = []
    for c, first in enumerate(range(0, count, _CHUNK)):
        rng = np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(split_key, c)))
        scenes += _scene_chunk(rng, min(_CHUNK, count - first), protocol, cfg, split, seed, first)
    return scenes


def generate_dataset(train: int, val: int, test: int, seed: int = 0, protocol: Optional[Protocol] = None,
                     config: Optional[CrowdConfig] = None) -> Dataset:
    """The synthetic crowd's three splits, each simulated from its own seed stream (disjoint)."""
    protocol = protocol or DEFAULT_PROTOCOL
    cfg = config or CrowdConfig()
    splits = {name: _categorised(generate_scenes(n, seed, name, protocol, cfg)) for name, n in zip(_SPLITS, (train, val, test))}
    if cfg.pixel_tracks:
        protocol = attrs.evolve(protocol, units="px")
    return Dataset(name="synthetic", protocol=protocol, description=_DESCRIPTION, **splits)


def _categorised(scenes: list[Scene]) -> list[Scene]:
    """Tag each scene with its Trajnet++ trajectory type, so metrics are reported per type."""
    from socialpose_core.datasets.tracks import categorise_trajectory

    out = []
    for s in scenes:
        kind, subtypes = categorise_trajectory(s.traj, s.valid, s.meta.protocol.obs_len)
        s.meta = attrs.evolve(s.meta, traj_type=kind, traj_subtypes=tuple(subtypes))
        out.append(s)
    return out


# ----------------------------------------------------------------------------------------------
# episodes (navigation simulation)
# ----------------------------------------------------------------------------------------------


@attrs.define(eq=False)
class Episode:
    """A long crowd recording at the simulation rate: positions [N, T, 2], valid [N, T],
    velocities [N, T, 2], pose3d [N, T, 17, 3], pose2d [N, T, 17, 2] (pixels, pelvis-relative,
    one static camera), joint masks [N, T, 17], agent_class [N]."""

    episode_id: str
    fps: float
    positions: np.ndarray
    valid: np.ndarray
    velocities: np.ndarray
    pose3d: np.ndarray
    joint_valid3d: np.ndarray
    pose2d: np.ndarray
    joint_valid2d: np.ndarray
    agent_class: np.ndarray
    pose2d_scale: float
    camera_rotation: np.ndarray  # [3, 3] rows: right, down, forward (world -> camera)
    camera_centre: np.ndarray  # [3]

    @property
    def num_agents(self) -> int:
        return self.positions.shape[0]

    @property
    def num_steps(self) -> int:
        return self.positions.shape[1]


def generate_episodes(count: int, duration_s: float = 60.0, seed: int = 0, config: Optional[CrowdConfig] = None,
                      agents: int = 20, arena_m: float = 20.0) -> list[Episode]:
    """``count`` crowd episodes of ``duration_s`` seconds at ``config.sim_fps``.

    ``agents`` in a square of ``arena_m`` (default 20 in 20 m x 20 m, the crowd density of the
    scenes); routes turn back toward the centre, so the crowd stays around for the whole episode.
    """
    cfg = attrs.evolve(config or CrowdConfig(), agents=agents)
    dt = 1.0 / cfg.sim_fps
    steps = int(round(duration_s * cfg.sim_fps))
    tail = int(math.ceil(cfg.tail_s / dt))
    warm = int(math.ceil(cfg.warmup_s / dt))
    frames = warm + np.arange(steps)
    n = cfg.agents
    episodes = []
    for e in range(count):  # each episode from its own seed stream: episode e is the same for any count
        rng = np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(99, e)))
        sim = _simulate(rng, 1, cfg, warm + steps + tail - 1, dt, arena_m)
        ang = _body_angles(rng, sim, cfg, dt, frames)
        scale = np.clip(rng.normal(1.0, cfg.body_scale_std, n), 0.85, 1.15)
        flat = {k: v[0] for k, v in ang.items()}
        cyc = sim["cyc"][0]
        pose3d = _bodies(flat, cyc, scale, cfg)
        pos = sim["pos"][0][:, frames]
        # the camera keeps the pedestrians in its image; a cyclist may ride out of it (its 2D joints
        # are then flagged missing)
        walkers = np.repeat(~cyc, steps)[None]
        rot, centre = _camera(rng, np.zeros((1, 2)), cfg, pos.reshape(1, n * steps, 2), walkers)
        pose2d, vis = _project(pos, pose3d, np.where(cyc, 1.0, 0.95) * scale,
                               np.repeat(rot, n, 0), np.repeat(centre, n, 0), cfg)
        jv = np.ones(pose3d.shape[:3], dtype=bool)
        if cfg.occlusion > 0:
            jv = rng.random(jv.shape) >= cfg.occlusion
        episodes.append(Episode(
            episode_id=f"synthetic/episode/seed{seed}/{e:04d}", fps=cfg.sim_fps, positions=pos,
            valid=np.ones((n, steps), dtype=bool), velocities=sim["vel"][0][:, frames], pose3d=pose3d,
            joint_valid3d=jv, pose2d=pose2d, joint_valid2d=jv & vis,
            agent_class=np.where(cyc, CYCLIST, PEDESTRIAN).astype(np.int64), pose2d_scale=cfg.pose2d_scale,
            camera_rotation=rot[0], camera_centre=centre[0]))
    return episodes


def episode_window(episode: Episode, start: int, protocol: Optional[Protocol] = None, primary: int = 0,
                   neighbour_radius_m: float = 8.0) -> Scene:
    """The scene of ``protocol`` beginning at episode step ``start``, with agent ``primary`` at
    index 0 and the agents within ``neighbour_radius_m`` of it at some observed step."""
    protocol = protocol or DEFAULT_PROTOCOL
    if protocol.units != "m":
        raise DataError(f"episode_window: episodes are in metres, protocol units {protocol.units!r}")
    ratio = episode.fps / protocol.fps
    stride = int(round(ratio))
    if stride < 1 or abs(ratio - stride) > 1e-6:
        raise DataError(f"episode_window: episode fps {episode.fps:g} is not a multiple of "
                        f"protocol fps {protocol.fps:g}")
    frames = start + stride * np.arange(protocol.seq_len)
    if start < 0 or frames[-1] >= episode.num_steps:
        raise DataError(f"episode_window: start {start} needs steps up to {frames[-1]}, "
                        f"the episode has {episode.num_steps}")
    if not 0 <= primary < episode.num_agents:
        raise DataError(f"episode_window: primary {primary} is not an agent (the episode has {episode.num_agents})")
    pos = episode.positions[:, frames]
    obs = protocol.obs_len
    valid = episode.valid[:, frames]
    gap = np.linalg.norm(pos[:, :obs] - pos[primary:primary + 1, :obs], axis=-1)
    d = np.where(valid[:, :obs] & valid[primary:primary + 1, :obs], gap, np.inf).min(1)
    d[primary] = -1.0
    order = np.argsort(d, kind="stable")
    order = order[d[order] <= neighbour_radius_m]
    sel = (order[:, None], frames[None, :])
    return Scene(
        traj=pos[order], valid=valid[order],
        meta=SceneMeta(dataset="synthetic", scene_id=f"{episode.episode_id}/a{primary}/t{start}", protocol=protocol,
                       skeleton3d=SKELETON, skeleton2d=SKELETON, pose2d_scale=episode.pose2d_scale),
        agent_class=episode.agent_class[order],
        pose3d=episode.pose3d[sel], joint_valid3d=episode.joint_valid3d[sel],
        pose2d=episode.pose2d[sel], joint_valid2d=episode.joint_valid2d[sel],
    )


# ----------------------------------------------------------------------------------------------
# the dataset plugin
# ----------------------------------------------------------------------------------------------

_DESCRIPTION = ("built-in synthetic crowd: pedestrians and ~10% cyclists with social forces, gait, lean and "
                "head/trunk yaw that lead turns; 3D (h36m_17) and 2D (pinhole camera) pose; no download")


def _load(path: Optional[str], options: dict[str, str]) -> Dataset:
    counts = {k: option_number(options, k, d) for k, d in (("train", 2000), ("val", 300), ("test", 300))}
    for key, value in counts.items():
        if value < 0:
            raise DataError(f"--data-opt {key}={value}: expected a scene count >= 0")
    seed = option_number(options, "seed", 0)
    if seed < 0:
        raise DataError(f"--data-opt seed={seed}: expected an integer >= 0")
    cyclists = option_number(options, "cyclists", 0.1, float)
    if not 0.0 <= cyclists <= 1.0:
        raise DataError(f"--data-opt cyclists={options['cyclists']}: expected a fraction between 0 and 1")
    occlusion = option_number(options, "occlusion", 0.0, float)
    if not 0.0 <= occlusion < 1.0:
        raise DataError(f"--data-opt occlusion={options['occlusion']}: expected a probability in [0, 1)")
    units = options.get("units", "m")
    if units not in ("m", "px"):
        raise DataError(f"--data-opt units={units}: expected m (ground plane) or px (the camera's pixel tracks)")
    config = CrowdConfig(cyclists=cyclists, occlusion=occlusion, pixel_tracks=units == "px")
    from socialpose_core.datasets.cache import cached_load

    # no input files: the key is this module's code and the options (the cache round trip is exact)
    return cached_load("synthetic", [], options,
                       lambda: generate_dataset(counts["train"], counts["val"], counts["test"], seed=seed, config=config))


SPEC = DatasetSpec(
    name="synthetic",
    load=_load,
    protocol=DEFAULT_PROTOCOL,
    description=_DESCRIPTION,
    needs_path=False,
    options={
        "train": "number of training scenes (default 2000)",
        "val": "number of validation scenes (default 300)",
        "test": "number of test scenes (default 300)",
        "seed": "random seed; each split draws from its own stream of it (default 0)",
        "cyclists": "fraction of agents that are cyclists (default 0.1)",
        "occlusion": "probability that a keypoint is hidden in a frame (default 0)",
        "units": "m (default): ground-plane metres; px: the camera's pixel tracks of the feet (ACTEV-like)",
    },
    pose=("3d", "2d"),
)
