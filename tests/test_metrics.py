import math

import torch

from socialpose_core.batch import collate
from socialpose_core.features import Prediction
from socialpose_core.metrics import ade_all, col_i, col_ii, min_ade, min_ade_all, min_fde, min_fde_all, primary_ade, primary_fde
from socialpose_core.modules import scene_normal
from socialpose_core.testing import random_scenes


def _batch_and_truth(n_scenes=3):
    scenes = random_scenes(n_scenes, seed=2, max_agents=3)
    batch = collate(scenes, rotate=True)
    return batch, batch.fut_traj_original()


def _prediction(traj, batch, logits=None):
    k = traj.shape[2]
    return Prediction(traj=traj, mode_logits=torch.zeros(batch.B, batch.N, k) if logits is None else logits,
                      pred_valid=batch.agent_valid.clone(), frame="original")


def test_ade_fde_of_a_known_offset():
    batch, truth = _batch_and_truth()
    pred = _prediction((truth + torch.tensor([0.3, 0.4]))[:, :, None], batch)
    torch.testing.assert_close(primary_ade(pred, batch), torch.full((batch.B,), 0.5))
    torch.testing.assert_close(primary_fde(pred, batch), torch.full((batch.B,), 0.5))


def test_most_likely_mode_and_best_of_k():
    batch, truth = _batch_and_truth()
    good, bad = truth[:, :, None], (truth + 2.0)[:, :, None]
    traj = torch.cat([bad, good], dim=2)
    logits = torch.tensor([5.0, 0.0]).expand(batch.B, batch.N, 2)  # the bad mode is the most likely
    pred = _prediction(traj, batch, logits)
    assert (primary_ade(pred, batch) > 2.0).all()
    torch.testing.assert_close(min_ade(pred, batch), torch.zeros(batch.B))
    torch.testing.assert_close(min_fde(pred, batch), torch.zeros(batch.B))
    torch.testing.assert_close(min_ade_all(pred, batch), torch.zeros(batch.B))
    torch.testing.assert_close(min_fde_all(pred, batch), torch.zeros(batch.B))
    assert (ade_all(pred, batch) > 2.0).all()


def test_fde_uses_the_last_known_future_step():
    batch, truth = _batch_and_truth()
    batch.fut_valid[:, 0, 8:] = False
    pred = truth.clone()
    pred[:, 0, 8:] += 10.0  # errors at unknown steps must not count
    out = _prediction(pred[:, :, None], batch)
    torch.testing.assert_close(primary_fde(out, batch), torch.zeros(batch.B))
    torch.testing.assert_close(primary_ade(out, batch), torch.zeros(batch.B))


def test_all_agent_ade_averages_over_agents_with_a_future():
    batch, truth = _batch_and_truth()
    pred = truth.clone()
    pred[:, 1:] += torch.tensor([0.0, 1.0])
    out = ade_all(_prediction(pred[:, :, None], batch), batch)
    has_future = (batch.fut_valid & batch.agent_valid[..., None])
    for b in range(batch.B):
        per_agent = has_future[b].any(-1)
        expected = (has_future[b].float().sum(-1)[1:] * 1.0).sum() / has_future[b].float().sum()
        assert math.isclose(float(out[b]), float(expected), rel_tol=1e-5), (b, per_agent)


def _two_agent_batch(future):
    import attrs

    scenes = [s for s in random_scenes(20, seed=4, max_agents=2) if s.num_agents == 2][:1]
    return attrs.evolve(collate(scenes), origin=torch.zeros(1, 2), rotation=torch.eye(2)[None],
                        fut_traj=future.clone(), fut_valid=torch.ones(1, 2, 12, dtype=torch.bool))


def test_collisions_with_predicted_and_true_neighbours():
    # the primary walks +x, a neighbour walks -x on the same line and meets it; another passes 3 m away
    t = torch.arange(1, 13, dtype=torch.float32) * 0.4
    primary = torch.stack([t, torch.zeros(12)], -1)
    head_on = torch.stack([4.9 - t, torch.zeros(12)], -1)
    for other, expected in ((head_on, 1.0), (head_on + torch.tensor([0.0, 3.0]), 0.0)):
        traj = torch.stack([primary, other])[None]  # [1, 2, 12, 2]
        batch = _two_agent_batch(traj)
        pred = _prediction(traj[:, :, None], batch)
        assert float(col_i(pred, batch)[0]) == expected
        assert float(col_ii(pred, batch)[0]) == expected


def test_scene_noise_is_the_same_alone_and_in_a_batch():
    seeds = torch.tensor([11, 42, 7], dtype=torch.int64)
    a = scene_normal(seeds, (5, 4), salt=3)
    b = scene_normal(seeds[1:2], (5, 4), salt=3)
    torch.testing.assert_close(a[1], b[0])
    assert not torch.equal(a[0], a[1]) and not torch.equal(a, scene_normal(seeds, (5, 4), salt=4))
    big = scene_normal(torch.arange(200, dtype=torch.int64), (50,))
    assert abs(float(big.mean())) < 0.05 and abs(float(big.std()) - 1) < 0.05


def _hand_batch(tracks, valid, pred_valid=None):
    """A batch of one scene from [N, T, 2] tracks over the whole window (identity frame)."""
    from socialpose_core.scene import Scene, SceneMeta
    from socialpose_core.testing import TEST_PROTOCOL

    scene = Scene(traj=tracks, valid=valid, meta=SceneMeta(dataset="hand", scene_id="h", protocol=TEST_PROTOCOL))
    batch = collate([scene])
    future = torch.as_tensor(tracks[None, :, TEST_PROTOCOL.obs_len:], dtype=torch.float32)
    pred = _prediction(future[:, :, None], batch)
    if pred_valid is not None:
        pred.pred_valid = torch.as_tensor([pred_valid])
    return batch, pred


def _line(y0, vx, x0=0.0):
    import numpy as np

    t = np.arange(21, dtype=np.float64)
    return np.stack([x0 + vx * 0.4 * t, np.full(21, float(y0))], -1)


def test_a_scene_without_neighbours_counts_the_same_alone_and_in_a_mixed_batch():
    import numpy as np

    lonely = random_scenes(30, seed=4, max_agents=3)
    alone = [s for s in lonely if s.num_agents == 1][:1]
    crowd = [s for s in lonely if s.num_agents == 3][:2]
    assert alone and crowd
    for fn in (col_i, col_ii):
        single = collate(alone)
        mixed = collate(crowd + alone)
        v1 = fn(_prediction(single.fut_traj_original()[:, :, None], single), single)
        v2 = fn(_prediction(mixed.fut_traj_original()[:, :, None], mixed), mixed)
        assert float(v1[0]) == float(v2[-1]) == 0.0, fn.__name__  # Trajnet++: no neighbour, no collision, counted
    del np


def test_col_ii_drops_neighbours_first_seen_after_the_observation():
    import numpy as np

    primary, late = _line(0.0, 1.0), _line(0.0, -1.0, x0=8.0)  # meets the primary in the future
    valid = np.ones((2, 21), bool)
    valid[1, :9] = False  # first seen at the first predicted step
    batch, pred = _hand_batch(np.stack([primary, late]), valid)
    assert float(col_ii(pred, batch)[0]) == 0.0
    valid[1, 8] = True  # seen at the last observed step: counts
    batch, pred = _hand_batch(np.stack([primary, late]), valid)
    assert float(col_ii(pred, batch)[0]) == 1.0


def test_col_i_ignores_neighbours_the_model_did_not_predict():
    import numpy as np

    primary, head_on, far = _line(0.0, 1.0), _line(0.0, -1.0, x0=8.0), _line(5.0, 1.0)
    valid = np.ones((3, 21), bool)
    batch, pred = _hand_batch(np.stack([primary, head_on, far]), valid, pred_valid=[True, False, True])
    assert float(col_i(pred, batch)[0]) == 0.0  # the colliding neighbour was dropped, not predicted
    batch, pred = _hand_batch(np.stack([primary, head_on, far]), valid, pred_valid=[True, True, True])
    assert float(col_i(pred, batch)[0]) == 1.0
    batch, pred = _hand_batch(np.stack([primary, head_on, far]), valid, pred_valid=[True, False, False])
    assert math.isnan(float(col_i(pred, batch)[0]))  # neighbours, none predicted: Col-I does not apply


def test_col_i_uses_every_predicted_step_of_a_neighbour():
    import numpy as np

    primary, head_on = _line(0.0, 1.0), _line(0.0, -1.0, x0=9.6)  # meet at step 12
    valid = np.ones((2, 21), bool)
    valid[1, 11:] = False  # the neighbour's ground truth ends before they meet
    batch, pred = _hand_batch(np.stack([primary, head_on]), valid)
    # Trajnet++ compares the predicted tracks over every predicted frame (write_utils writes all 12)
    assert float(col_i(pred, batch)[0]) == 1.0
    assert float(col_ii(pred, batch)[0]) == 0.0  # the ground truth is not known where they meet


def test_a_single_common_frame_is_no_collision():
    import numpy as np

    primary, other = _line(0.0, 1.0), _line(0.0, 1.0)  # the same place at every step
    valid = np.ones((2, 21), bool)
    valid[1, 10:] = False  # ground truth known at one future step
    batch, pred = _hand_batch(np.stack([primary, other]), valid)
    assert float(col_ii(pred, batch)[0]) == 0.0  # trajnetplusplustools.metrics.collision: no step to test
    valid[1, 10] = True
    batch, pred = _hand_batch(np.stack([primary, other]), valid)
    assert float(col_ii(pred, batch)[0]) == 1.0


def test_col_ii_interpolates_across_a_gap_as_trajnetpp_does():
    import numpy as np

    primary = _line(0.0, 1.0)
    crossing = primary.copy()
    crossing[:, 1] = 3.0
    crossing[12], crossing[14] = [primary[12, 0], 2.0], [primary[14, 0], -2.0]  # 2 m off at both ends
    valid = np.ones((2, 21), bool)
    valid[1, 13] = False
    batch, pred = _hand_batch(np.stack([primary, crossing]), valid)
    # frames 12 and 14 are consecutive common frames; halfway, both are at the primary's step-13 place
    assert float(col_ii(pred, batch)[0]) == 1.0
