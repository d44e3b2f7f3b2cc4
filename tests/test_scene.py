import numpy as np
import pytest

from socialpose_core.scene import Protocol, Scene, SceneError, SceneMeta
from socialpose_core.skeletons import get_skeleton, skeleton_names

P = Protocol(9, 12, 2.5)


def meta(**kw):
    return SceneMeta(dataset="t", scene_id="x", protocol=P, **kw)


def test_scene_zero_fills_unknown_values():
    traj = np.ones((2, 21, 2))
    valid = np.ones((2, 21), bool)
    valid[1, :3] = False
    traj[1, :3] = np.nan
    s = Scene(traj=traj, valid=valid, meta=meta())
    assert (s.traj[1, :3] == 0).all() and np.isfinite(s.traj).all()


def _one_bad(shape, value, at=(1, 4)):
    a = np.ones(shape)
    a[at] = value
    return a


def test_scene_zero_fills_an_unknown_pose_joint_even_if_not_finite():
    pose = _one_bad((2, 21, 17, 3), np.inf, at=(1, 4, 2))
    joint_valid = np.ones((2, 21, 17), bool)
    joint_valid[1, 4, 2] = False
    s = Scene(traj=np.ones((2, 21, 2)), valid=np.ones((2, 21), bool), meta=meta(skeleton3d="h36m_17"), pose3d=pose,
              joint_valid3d=joint_valid)
    assert s.pose3d.dtype == np.float32 and (s.pose3d[1, 4, 2] == 0).all() and np.isfinite(s.pose3d).all()
    assert s.pose3d.sum() == 2 * 21 * 17 * 3 - 3 and not s.joint_valid3d[1, 4, 2]


@pytest.mark.parametrize("change, message", [
    (dict(traj=np.ones((2, 20, 2))), "protocol expects 21"),
    (dict(traj=np.full((2, 21, 2), np.nan)), "NaN"),
    (dict(traj=_one_bad((2, 21, 2), -np.inf)), "traj has NaN or inf at a valid step"),
    (dict(traj=_one_bad((2, 21, 2), 1e9)), "traj has a coordinate beyond"),
    (dict(pose3d=_one_bad((2, 21, 17, 3), np.nan, at=(0, 3, 5, 1)), joint_valid3d=np.ones((2, 21, 17), bool)),
     "pose3d has NaN or inf at a valid joint"),
    (dict(pose3d=_one_bad((2, 21, 17, 3), -1e9, at=(0, 3, 5, 1))), "pose3d has a coordinate beyond"),
    (dict(pose3d=np.zeros((2, 21, 5, 3))), "joints"),
    (dict(agent_class=np.zeros(3)), "agent_class"),
])
def test_scene_errors_name_the_field(change, message):
    kw = dict(traj=np.ones((2, 21, 2)), valid=np.ones((2, 21), bool), meta=meta(skeleton3d="h36m_17"))
    kw.update(change)
    if "traj" in change and change["traj"].shape[1] != 21:
        kw["valid"] = np.ones(change["traj"].shape[:2], bool)
    with pytest.raises(SceneError, match=message):
        Scene(**kw)


def test_primary_must_be_observed_at_last_observed_step():
    valid = np.ones((1, 21), bool)
    valid[0, 8] = False
    with pytest.raises(SceneError, match="primary"):
        Scene(traj=np.ones((1, 21, 2)), valid=valid, meta=meta())


def test_skeleton_registry_names_joints_and_subsets():
    assert {"h36m_17", "jta_22", "coco_17"} <= set(skeleton_names())
    h36m = get_skeleton("h36m_17")
    assert h36m.num_joints == 17
    arms_legs = h36m.indices("arms_legs")
    assert len(arms_legs) > 0 and all(0 <= i < 17 for i in arms_legs)
    assert get_skeleton("jta_22").pelvis_indices and get_skeleton("coco_17").pelvis_indices
    with pytest.raises(KeyError):
        h36m.index("tail")


@pytest.mark.parametrize("fps", [float("inf"), float("nan"), 1e308, 0.0, -2.5])
def test_protocol_refuses_a_frame_rate_that_is_no_rate(fps):
    with pytest.raises(SceneError, match="fps must be > 0 and <= 10000"):
        Protocol(8, 12, fps)


@pytest.mark.parametrize("obs, pred", [(0, 12), (8, 0), (8, 10 ** 50)])
def test_protocol_refuses_a_step_count_out_of_range(obs, pred):
    with pytest.raises(SceneError, match="must be in 1..10000"):
        Protocol(obs, pred, 2.5)
