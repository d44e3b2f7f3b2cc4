import math
import time

import numpy as np
import pytest

from socialpose_navigation.crowd import Crowd
from socialpose_navigation.forces import SocialForceConfig, goal_force, pedestrian_force, prediction_force
from socialpose_navigation.metrics import common_time, summarise, table
from socialpose_navigation.simulation import NavConfig, Outcome, Trial, _segment_min_distance, make_trials, simulate

FPS, T = 10.0, 401  # 40 s recordings
TIMES = np.arange(T) / FPS


def crowd(*tracks) -> Crowd:
    """A crowd from functions of time -> [T, 2] positions."""
    pos = np.stack([np.asarray(f(TIMES), np.float32) for f in tracks])
    return Crowd("hand-made", FPS, pos, np.ones(pos.shape[:2], bool))


def trial(start=(0.0, -5.0), goal=(0.0, 5.0), t0=4.0) -> Trial:
    return Trial(0, 0, t0, start, goal, "hand-made")


def walker(x0, y0, vx, vy, t0=4.0):
    return lambda t: np.stack([x0 + vx * (t - t0), y0 + vy * (t - t0)], -1)


def constant_velocity_predictor():
    from socialpose_core.engine.config import TrainConfig
    from socialpose_core.engine.trainer import make_model
    from socialpose_core.predictor import Predictor
    from socialpose_core.scene import Protocol

    config = TrainConfig(backbone="constant_velocity", obs_len=9, pred_len=12, normalise_heading=False)
    return Predictor(make_model(config), config, Protocol(9, 12, 2.5))


# --- the force model -------------------------------------------------------------------------


def test_goal_attraction_relaxes_toward_the_preferred_velocity():
    cfg = SocialForceConfig()
    pos, goal = np.zeros((1, 2)), np.array([[0.0, 10.0]])
    at_rest = goal_force(pos, np.zeros((1, 2)), goal, 1.0, cfg)
    np.testing.assert_allclose(at_rest, [[0.0, 1.0 / cfg.tau_s]], atol=1e-6)  # (v_pref e - 0) / tau = 2 m/s^2
    cruising = goal_force(pos, np.array([[0.0, 1.0]]), goal, 1.0, cfg)
    np.testing.assert_allclose(cruising, [[0.0, 0.0]], atol=1e-6)


def test_pedestrian_repulsion_points_away_and_decays_exponentially():
    cfg = SocialForceConfig(keep_right_deg=0.0)
    pos, vel, goal = np.zeros((1, 2)), np.array([[0.0, 1.0]]), np.array([[0.0, 10.0]])
    forces = []
    for d in (0.6, 0.9, 1.2):
        ped = np.array([[[0.0, d]]])  # a standing pedestrian ahead: circular potential
        f = pedestrian_force(pos, vel, goal, ped, np.zeros((1, 1, 2)), np.ones((1, 1), bool), cfg)
        assert f[0, 1] < 0 and abs(f[0, 0]) < 1e-9  # pushes straight back
        np.testing.assert_allclose(-f[0, 1], cfg.v0 / cfg.sigma_m * math.exp(-d / cfg.sigma_m), rtol=1e-5)
        forces.append(-f[0, 1])
    assert forces[0] / forces[1] == pytest.approx(math.exp(0.3 / cfg.sigma_m), rel=1e-4)
    # behind the robot (outside its 200-degree view): half as strong, pushing forward
    behind = pedestrian_force(pos, vel, goal, np.array([[[0.0, -0.9]]]), np.zeros((1, 1, 2)), np.ones((1, 1), bool), cfg)
    assert behind[0, 1] == pytest.approx(cfg.behind_weight * forces[1], rel=1e-5)
    # a pedestrian walking at the robot pushes harder than one standing at the same place (the ellipse)
    moving = pedestrian_force(pos, vel, goal, np.array([[[0.0, 0.9]]]), np.array([[[0.0, -1.3]]]),
                              np.ones((1, 1), bool), cfg)
    assert -moving[0, 1] > forces[1]
    # invalid pedestrians push nothing; keep-right turns a push from ahead to the robot's right (+x)
    none = pedestrian_force(pos, vel, goal, np.array([[[0.0, 0.9]]]), np.zeros((1, 1, 2)), np.zeros((1, 1), bool), cfg)
    assert not none.any()
    right = pedestrian_force(pos, vel, goal, np.array([[[0.0, 0.9]]]), np.zeros((1, 1, 2)), np.ones((1, 1), bool),
                             SocialForceConfig(keep_right_deg=5.0))
    assert right[0, 0] > 0 and np.linalg.norm(right) == pytest.approx(forces[1], rel=1e-5)


def test_prediction_repulsion_is_time_consistent_and_weighted_over_the_horizon():
    cfg = SocialForceConfig(keep_right_deg=0.0)
    times = 0.25 * np.arange(1, 11)
    w = cfg.horizon_weights(times)
    assert w.sum() == pytest.approx(1.0) and (np.diff(w) < 0).all()
    assert cfg.horizon_weights(times)[times > 1.0].sum() > 0
    capped = SocialForceConfig(pred_horizon_s=1.0).horizon_weights(times)
    assert capped[times > 1.0].sum() == 0 and capped.sum() == pytest.approx(1.0)
    pos, vel = np.zeros((1, 2)), np.array([[0.0, 1.0]])
    # a pedestrian predicted where the robot will be at 1.5 s: pushes back (it will be in the way)
    meet = np.full((1, 1, 1, len(times), 2), 50.0)
    meet[0, 0, 0, 5] = [0.05, 1.5 + 0.3]
    f = prediction_force(pos, vel, meet, np.ones((1, 1, 1)), np.ones((1, 1), bool), times, cfg)
    assert f[0, 1] < 0 and f[0, 0] < 0
    # the same place predicted at 0.25 s (long before the robot gets there) pushes far less
    early = np.full_like(meet, 50.0)
    early[0, 0, 0, 0] = [0.05, 1.8]
    g = prediction_force(pos, vel, early, np.ones((1, 1, 1)), np.ones((1, 1), bool), times, cfg)
    assert np.linalg.norm(g) < 0.1 * np.linalg.norm(f)
    # modes count by their probabilities; an unpredicted pedestrian pushes nothing
    half = prediction_force(pos, vel, meet, np.full((1, 1, 1), 0.5), np.ones((1, 1), bool), times, cfg)
    np.testing.assert_allclose(half, 0.5 * f, rtol=1e-6)
    assert not prediction_force(pos, vel, meet, np.ones((1, 1, 1)), np.zeros((1, 1), bool), times, cfg).any()


def test_closest_approach_within_a_step():
    # the robot passes straight through a standing pedestrian's place during the step
    d = _segment_min_distance(np.array([[0.0, -1.0]]), np.array([[0.0, 1.0]]), np.array([[0.2, 0.0]]),
                              np.array([[0.2, 0.0]]))
    assert d[0] == pytest.approx(0.2)


# --- hand-made episodes ----------------------------------------------------------------------


def test_an_empty_space_is_crossed_in_about_ten_seconds():
    far = crowd(walker(30.0, 30.0, 0.0, 0.0))
    o = simulate([far], [trial()])[0]
    assert o.result == "success" and 9.5 <= o.time_s < 11.5
    assert np.linalg.norm(o.path[-1] - np.array([0.0, 5.0])) < 0.3
    assert np.abs(o.path[:, 0]).max() < 1e-6  # straight


def test_a_standing_pedestrian_on_the_path_is_avoided():
    o = simulate([crowd(walker(0.0, 0.0, 0.0, 0.0))], [trial()])[0]
    assert o.result == "success" and o.min_distance_m > 0.6


def test_a_head_on_pedestrian_is_avoided_with_a_forecast():
    # walks straight down the robot's line at 1.3 m/s, 8 m ahead at t0
    c = crowd(walker(0.0, 3.0, 0.0, -1.3))
    t = trial()
    oracle = simulate([c], [t], oracle=True)[0]
    assert oracle.result == "success" and oracle.min_distance_m > 0.6
    online = simulate([c], [t], predictor=constant_velocity_predictor())[0]
    assert online.result == "success" and online.min_distance_m > 0.6
    # and the path bends aside (to the right) and comes back to the goal
    assert online.path[:, 0].max() > 0.3


def test_a_blocked_corridor_ends_in_a_timeout_not_a_hang():
    wall = [walker(x, 0.0, 0.0, 0.0) for x in np.arange(-20.0, 20.01, 0.5)]  # a row of people across the way
    c = crowd(*wall)
    cfg = NavConfig()
    start = time.perf_counter()
    outs = simulate([c, c], [trial(), trial(t0=6.0)], cfg, predictor=constant_velocity_predictor())
    assert time.perf_counter() - start < 20
    for o in outs:
        assert o.result == "timeout" and o.time_s == cfg.timeout_s
        assert len(o.path) == cfg.steps + 1 and o.path[:, 1].max() < 0  # never got through
    assert summarise(outs)["timeout_rate"] == 1.0 and summarise(outs)["completion_time"] is None


def test_a_pedestrian_rushing_in_from_the_side_is_a_collision_that_ends_the_episode():
    # crosses the robot's line at y = -3 at 4 m/s, reaching it about 2 s after t0
    c = crowd(walker(-8.0, -3.1, 4.0, 0.0))
    o = simulate([c], [trial()])[0]
    assert o.result == "collision" and o.min_distance_m < 0.6 and 1.0 < o.time_s < 3.0
    assert len(o.path) == round(o.time_s / 0.25) + 1
    kept = simulate([c], [trial()], NavConfig(terminate_on_collision=False))[0]
    assert kept.result == "collision" and kept.time_s > o.time_s  # drove on, reached the goal, still counted


def test_metrics_of_scripted_outcomes():
    t = trial()
    outs = [Outcome(t, "success", 10.0, 1.0, np.zeros((1, 2))), Outcome(t, "success", 12.0, 0.8, np.zeros((1, 2))),
            Outcome(t, "collision", 3.0, 0.4, np.zeros((1, 2))), Outcome(t, "timeout", 25.0, 0.9, np.zeros((1, 2)))]
    s = summarise(outs)
    assert s == {"episodes": 4, "completion_time": 11.0, "success_rate": 0.5, "collision_rate": 0.25,
                 "timeout_rate": 0.25, "min_distance": pytest.approx(0.775)}
    other = [Outcome(t, "success", 9.0, 1.0, np.zeros((1, 2))), Outcome(t, "collision", 2.0, 0.5, np.zeros((1, 2))),
             Outcome(t, "success", 11.0, 0.8, np.zeros((1, 2))), Outcome(t, "success", 20.0, 0.7, np.zeros((1, 2)))]
    common, n = common_time({"a": outs, "b": other})
    assert n == 1 and common == {"a": 10.0, "b": 9.0}  # only episode 0 is completed by both
    text = table({"a": s, "b": summarise(other)}, common)
    assert "| a | 11.00 |" in text and "25.00 %" in text and "(-50.0 %)" not in text.splitlines()[2]
    assert "13.33 (+21.2 %)" in text


def test_trials_are_deterministic_and_start_clear_of_pedestrians():
    c = crowd(*[walker(x, y, 0.3, -0.2) for x in (-3.0, 0.0, 3.0) for y in (-3.0, 0.0, 3.0)])
    a, b = make_trials([c], 6, seed=1), make_trials([c], 6, seed=1)
    assert a == b and make_trials([c], 6, seed=2) != a
    for t in a:
        pos, ok = c.states(np.array([t.t0]))
        assert np.linalg.norm(pos[:, 0] - np.array(t.start), axis=-1).min() >= 1.0
        ego = pos[t.ego, 0]
        assert t.start == pytest.approx((ego[0], ego[1] - 5)) and t.goal == pytest.approx((ego[0], ego[1] + 5))


def test_the_window_sees_only_the_past():
    from socialpose_core.scene import Protocol

    c = crowd(walker(0.0, 0.0, 1.0, 0.0), walker(5.0, 0.0, 0.0, 1.0))
    scene = c.window(4.1, Protocol(9, 12, 2.5), [1, 0])  # between the 10 fps frames: interpolated
    assert not scene.valid[:, 9:].any() and scene.valid[:, :9].all()
    np.testing.assert_allclose(scene.traj[1, 8], [0.1, 0.0], atol=1e-5)
    np.testing.assert_allclose(scene.traj[1, 0], [0.1 - 3.2, 0.0], atol=1e-5)


def test_navigate_command_writes_the_table(tmp_path):
    import typer
    from typer.testing import CliRunner

    from socialpose_navigation import plugin
    from socialpose_navigation.command import run_navigation

    app = typer.Typer()
    plugin.register_commands(app=app)  # what the CLI calls at start, through the entry point
    app.command("other")(lambda: None)
    result = CliRunner().invoke(app, ["navigate", "--checkpoint", str(tmp_path / "missing"), "--episodes", "2"])
    assert result.exit_code == 2 and "missing" in result.output
    res = run_navigation(episodes=4, gif=0, out=tmp_path, predictors={"w/ cv": constant_velocity_predictor()},
                         extra=("oracle",), say=lambda *_: None)
    assert list(res["summaries"]) == ["w/o trajectory prediction", "w/ cv", "w/ true future (oracle)"]
    assert (tmp_path / "table.md").read_text().count("\n| w/") == 3
    assert (tmp_path / "results.json").is_file() and res["summaries"]["w/ cv"]["episodes"] == 4


def test_a_rerun_takes_each_methods_stored_outcomes_and_only_for_the_same_episodes(tmp_path, monkeypatch):
    from socialpose_navigation import command

    said = []
    first = command.run_navigation(episodes=3, gif=0, out=tmp_path, predictors={"w/ cv": constant_velocity_predictor()},
                                   say=said.append)
    assert not any("earlier run" in line for line in said)

    def no_simulation(*args, **kwargs):
        raise AssertionError("simulated again")

    monkeypatch.setattr("socialpose_navigation.simulation.simulate", no_simulation)
    said.clear()
    again = command.run_navigation(episodes=3, gif=0, out=tmp_path, predictors={"w/ cv": constant_velocity_predictor()},
                                   say=said.append)
    assert sum("earlier run" in line for line in said) == 2
    assert again["outcomes"] == first["outcomes"] and again["table"] == first["table"]
    with pytest.raises(AssertionError, match="simulated again"):  # other episodes: simulated, not reused
        command.run_navigation(episodes=3, seed=1, gif=0, out=tmp_path,
                               predictors={"w/ cv": constant_velocity_predictor()}, say=said.append)


def test_an_episode_is_animated(tmp_path):
    from PIL import Image

    from socialpose_navigation.animation import write_gif

    c = crowd(walker(-8.0, -3.1, 4.0, 0.0), walker(2.0, 0.0, 0.0, 0.0))
    o = simulate([c], [trial()], predictor=constant_velocity_predictor(), record=[0])[0]
    assert len(o.record["peds"]) == len(o.path) - 1 and o.record["pred"][0] is not None
    short = {k: (v[:6] if isinstance(v, list) else v) for k, v in o.record.items()}  # 6 frames: fast
    path = write_gif(short, tmp_path / "episode.gif", title="hand-made")
    with Image.open(path) as im:
        assert im.n_frames == 6


def test_a_killed_run_resumes_at_its_last_stored_chunk(tmp_path, monkeypatch):
    from socialpose_navigation import command, simulation

    monkeypatch.setattr(command, "CHUNK_EPISODES", 2)
    calls, kill_at = [], [3]
    real = simulation.simulate

    class Killed(Exception):
        pass

    def killed_at_the_third_chunk(crowds, trials, *args, **kwargs):
        calls.append(len(trials))
        if len(calls) in kill_at:
            raise Killed
        return real(crowds, trials, *args, **kwargs)

    monkeypatch.setattr(simulation, "simulate", killed_at_the_third_chunk)
    cv = {"w/ cv": constant_velocity_predictor()}
    with pytest.raises(Killed):
        command.run_navigation(episodes=5, gif=0, out=tmp_path, predictors=cv, say=lambda *_: None)
    assert calls == [2, 2, 1]  # the first method's two chunks stored, its third interrupted
    calls.clear()
    kill_at.clear()
    said = []
    resumed = command.run_navigation(episodes=5, gif=0, out=tmp_path, predictors=cv, say=said.append)
    assert calls == [1, 2, 2, 1]  # the first method's last chunk again, then the second's three
    assert any("outcomes of 4 episodes from an earlier run" in line for line in said)
    monkeypatch.setattr(simulation, "simulate", real)
    whole = command.run_navigation(episodes=5, gif=0, out=tmp_path / "whole", predictors=cv, say=lambda *_: None)
    assert resumed["outcomes"] == whole["outcomes"]
