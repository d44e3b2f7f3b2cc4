import numpy as np
import pytest

from socialpose_core.datasets.tracks import Tracks, balance, categorise_trajectory, local_pose, resample, tracks_to_scenes
from socialpose_core.scene import Protocol, SceneError


def _line_tracks(n=3, t=60, fps=10.0):
    time = np.arange(t) / fps
    pos = np.stack([np.stack([time * 1.0 + i * 0.0, np.full(t, i * 3.0)], -1) for i in range(n)]).astype(np.float32)
    return Tracks(frames=np.arange(t) * 4, positions=pos, valid=np.ones((n, t), bool), agent_ids=[f"a{i}" for i in range(n)],
                  fps=fps, name="rec")


def test_resample_exact_when_fps_divides_and_interpolates_otherwise():
    tr = _line_tracks()
    r = resample(tr, 2.5)
    assert r.positions.shape == (3, 15, 2)
    np.testing.assert_array_equal(r.positions, tr.positions[:, ::4])
    np.testing.assert_array_equal(r.frames, tr.frames[::4])
    r4 = resample(tr, 4.0)  # 2.5 source steps per new step: interpolated
    np.testing.assert_allclose(r4.positions[0, 1, 0], 0.25, atol=1e-6)


def test_resample_validity_needs_both_neighbours():
    tr = _line_tracks(n=1, t=10, fps=2.0)
    tr.valid[0, 3] = False
    r = resample(tr, 4.0)  # new step k falls at source k / 2
    assert not r.valid[0, 5] and not r.valid[0, 7] and not r.valid[0, 6]
    assert r.valid[0, 4] and r.valid[0, 8] and r.valid[0, 9]


def test_local_pose_is_pelvis_relative_and_marks_missing_pelvis():
    pose = np.random.default_rng(0).normal(size=(2, 17, 3)).astype(np.float32)
    jv = np.ones((2, 17), bool)
    jv[1, 0] = False  # h36m pelvis joint missing in frame 1
    out = local_pose(pose, jv, "h36m_17")
    np.testing.assert_allclose(out[0], pose[0] - pose[0, 0], atol=1e-6)
    assert np.isnan(out[1]).all()
    jta = np.random.default_rng(1).normal(size=(22, 3)).astype(np.float32)
    o = local_pose(jta, None, "jta_22")
    np.testing.assert_allclose(o[[16, 19]].mean(0), 0, atol=1e-6)
    with pytest.raises(SceneError):
        local_pose(jta, None, "h36m_17")


def test_windows_primaries_neighbours_radius_and_ids():
    tr = _line_tracks(n=3, t=84, fps=10.0)  # 21 steps at 2.5 fps
    tr.valid[2, :30] = False  # agent 2 appears later (source step 30 < 32, the last observed): not a primary of the first window
    proto = Protocol(9, 12, 2.5)
    scenes = tracks_to_scenes(tr, proto, "toy")
    assert len(scenes) == 2
    assert [s.meta.scene_id for s in scenes] == ["rec/0/a0", "rec/0/a1"]
    assert scenes[0].num_agents == 3  # agent 2 is seen at the last observed step (source step 32)
    near = tracks_to_scenes(tr, proto, "toy", neighbour_radius=4.0)
    assert near[0].num_agents == 2
    assert tracks_to_scenes(tr, proto, "toy", min_neighbours=3) == []
    assert len(tracks_to_scenes(tr, proto, "toy", primary_every=False)) == 1
    assert scenes[0].meta.traj_type == 2  # 1 m/s straight walk: linear


def _scene(primary, others=()):
    traj = np.stack([primary] + list(others)).astype(np.float64)
    return traj, np.ones(traj.shape[:2], bool)


def test_categorise_static_linear_interacting_other():
    t = np.arange(21)[:, None]
    static = np.hstack([t * 0.01, t * 0])
    assert categorise_trajectory(*_scene(static), 9)[0] == 1
    line = np.hstack([t * 0.4, t * 0])
    assert categorise_trajectory(*_scene(line), 9)[0] == 2
    turn = np.hstack([np.minimum(t, 9) * 0.4, np.maximum(t - 9, 0) * 0.4])
    assert categorise_trajectory(*_scene(turn), 9) == (4, ())
    # a neighbour walking towards the primary, in front of it: collision avoidance
    oncoming = np.hstack([6.0 + 3.6 - np.maximum(t - 9, 0) * 0.4, 3.6 + np.zeros_like(t) + 0.0])
    typ, sub = categorise_trajectory(*_scene(turn, [np.hstack([3.6 + 0 * t, 3.6 + 4.0 - np.maximum(t - 9, 0) * 0.4])]), 9)
    assert typ == 3 and 2 in sub
    # a neighbour ahead walking the same way: leader-follower
    lead = np.hstack([3.6 + 0 * t, 4.4 + np.maximum(t - 9, 0) * 0.4])
    typ, sub = categorise_trajectory(*_scene(turn, [lead]), 9)
    assert typ == 3 and 1 in sub


def test_the_kalman_prediction_as_one_matrix_equals_the_filter():
    from socialpose_core.datasets.tracks import _kalman_filter_final, _kalman_final

    rng = np.random.default_rng(0)
    for obs_len in (2, 5, 9):
        for pred_len in (1, 12):
            for _ in range(20):
                obs = rng.normal(size=(obs_len, 2)) * rng.uniform(0.1, 20) + rng.uniform(-300, 300, 2)
                np.testing.assert_allclose(_kalman_final(obs, pred_len), _kalman_filter_final(obs, pred_len),
                                           rtol=0, atol=1e-9)


def test_balance_keeps_a_tenth_of_static_and_caps_shares():
    from socialpose_core.scene import Scene, SceneMeta

    proto = Protocol(2, 1, 1.0)

    def sc(k, i):
        return Scene(traj=np.zeros((1, 3, 2)), valid=np.ones((1, 3), bool),
                     meta=SceneMeta("x", f"{k}/{i}", proto, traj_type=k))
    scenes = [sc(1, i) for i in range(1000)] + [sc(2, i) for i in range(300)] + [sc(3, i) for i in range(100)]
    out = balance(scenes, seed=0)
    n1 = sum(s.meta.traj_type == 1 for s in out)
    assert 60 < n1 < 140 and sum(s.meta.traj_type == 2 for s in out) == 300
    assert [s.meta.scene_id for s in balance(scenes, seed=0)] == [s.meta.scene_id for s in out]
    capped = balance(scenes, seed=0, max_share=0.5)
    assert sum(s.meta.traj_type == 2 for s in capped) <= 0.5 * len(capped) + 1
