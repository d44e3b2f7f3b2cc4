"""Neighbour selection: the rules select what the references select, the compact path predicts what
the model predicts on a hand-compacted batch, and a rule that keeps everyone changes nothing."""

import math
import warnings

import numpy as np
import pytest
import torch

from socialpose_core.backbone import KEEP_ALL, Backbone, NeighbourRule
from socialpose_core.batch import collate
from socialpose_core.features import Prediction
from socialpose_core.neighbours import kept_agents, select
from socialpose_core.scene import Scene, SceneMeta
from socialpose_core.testing import TEST_PROTOCOL, build, random_scenes

OBS, PRED = TEST_PROTOCOL.obs_len, TEST_PROTOCOL.pred_len
T = OBS + PRED


def _scene(tracks, valid=None, scene_id="hand"):
    """A scene from [N, T, 2] tracks (NaN = unknown position)."""
    traj = np.asarray(tracks, np.float64)
    known = ~np.isnan(traj[..., 0]) if valid is None else valid
    return Scene(traj=np.nan_to_num(traj), valid=known,
                 meta=SceneMeta(dataset="hand", scene_id=scene_id, protocol=TEST_PROTOCOL))


def _walker(y, x0=0.0, speed=0.4):
    return np.stack([x0 + speed * np.arange(T), np.full(T, float(y))], -1)


def _reference_keep(scene, rule, training):
    """Per scene in numpy, as the references state it: the smallest squared distance to the primary
    over the frames both are known (NaN where never), then r**2 strictly (Trajnet++) or the first
    ``nearest`` of an argsort (AutoBots), the primary always kept."""
    frames = T if training else OBS
    xy = np.where(scene.valid[:, :frames, None], scene.traj[:, :frames], np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # nanmin of a never-seen agent: NaN
        closest = np.nanmin(((xy - xy[0:1]) ** 2).sum(-1), axis=1)
    keep = np.ones(len(closest), bool)
    if rule.within_m is not None and (training or rule.within_m_at_prediction):
        with np.errstate(invalid="ignore"):
            keep &= closest < rule.within_m ** 2
    if rule.nearest is not None:
        key = np.where(keep, np.where(np.isnan(closest), np.inf, closest), np.nan)
        key[0] = -1
        order = np.argsort(key, kind="stable")  # NaN (dropped) after inf (never seen) after the rest
        keep[order[rule.nearest:]] = False
    keep[0] = True
    return keep


def _kept(scenes, rule, training):
    batch = collate(scenes)
    keep = kept_agents(batch, rule, training)
    keep = batch.agent_valid if keep is None else keep
    return [keep[i, : s.num_agents].numpy() for i, s in enumerate(scenes)]


def test_within_m_keeps_what_drop_distant_keeps():
    nan = np.full((T, 2), np.nan)
    primary = _walker(0.0)
    primary[2] = np.nan  # the primary unseen at frame 2
    near = _walker(5.0)  # always 5 m away: kept
    at_six = _walker(6.0)  # exactly 6 m: dropped (strictly below r)
    future_close = _walker(8.0)
    future_close[OBS + 3:] = _walker(3.0)[OBS + 3:]  # comes within 3 m after the observation
    only_when_primary_unseen = _walker(20.0)
    only_when_primary_unseen[2] = [0.8, 0.0]  # close only at the frame the primary is unknown
    never_together = nan.copy()
    never_together[2] = [0.5, 0.0]
    gappy = _walker(1.0)
    gappy[:5] = np.nan  # unknown at first, close later: kept
    scene = _scene([primary, near, at_six, future_close, only_when_primary_unseen, never_together, gappy])
    trajnetpp = NeighbourRule(within_m=6.0)
    train, = _kept([scene], trajnetpp, training=True)
    assert train.tolist() == [True, True, False, True, False, False, True]
    assert train.tolist() == _reference_keep(scene, trajnetpp, True).tolist()
    assert kept_agents(collate([scene]), trajnetpp, training=False) is None  # the reference predicts with all
    at_prediction = NeighbourRule(within_m=6.0, within_m_at_prediction=True)
    pred, = _kept([scene], at_prediction, training=False)
    assert pred.tolist() == [True, True, False, False, False, False, True]  # observed frames only
    assert pred.tolist() == _reference_keep(scene, at_prediction, False).tolist()


def test_nearest_keeps_the_primary_and_its_nearest():
    ys = [0.0, 4.0, 1.0, 9.0, 2.0, 2.0, 7.0, 3.0]  # agents 4 and 5 tie
    scene = _scene([_walker(y) for y in ys])
    autobots = NeighbourRule(nearest=6)
    keep, = _kept([scene], autobots, training=True)
    # the primary and 5 neighbours: 2 (1 m), 4 and 5 (2 m), 7 (3 m), 1 (4 m); 6 and 3 dropped
    assert keep.tolist() == [True, True, True, False, True, True, False, True]
    assert keep.tolist() == _reference_keep(scene, autobots, True).tolist()
    tie, = _kept([scene], NeighbourRule(nearest=3), training=True)
    assert tie.tolist() == [True, False, True, False, True, False, False, False]  # the tie goes to agent 4

    unseen = np.full((T, 2), np.nan)
    unseen[OBS:] = 0.3  # seen in the future only: never together with the primary at prediction
    few = _scene([_walker(0.0), _walker(30.0), unseen])
    keep, = _kept([few], NeighbourRule(nearest=6), training=False)
    assert keep.tolist() == [True, True, True]  # fewer than 6: the never-seen one fills a place
    keep, = _kept([few], NeighbourRule(nearest=2), training=False)
    assert keep.tolist() == [True, True, False]  # but comes after every seen agent
    keep, = _kept([few], NeighbourRule(nearest=2), training=True)
    assert keep.tolist() == [True, False, True]  # in training the future counts


@pytest.mark.parametrize("rule", [NeighbourRule(within_m=2.0), NeighbourRule(nearest=2),
                                  NeighbourRule(within_m=3.0, nearest=3, within_m_at_prediction=True)])
@pytest.mark.parametrize("training", [True, False])
def test_rules_agree_with_the_reference_on_random_scenes(rule, training):
    scenes = random_scenes(12, seed=5, max_agents=8)
    ours = _kept(scenes, rule, training)
    for scene, keep in zip(scenes, ours):
        assert keep.tolist() == _reference_keep(scene, rule, training).tolist(), scene.meta.scene_id
    padded = kept_agents(collate(scenes), rule, training)
    if padded is not None:
        assert not (padded & ~collate(scenes).agent_valid).any(), "padding is never kept"


def test_a_rule_that_keeps_everyone_is_a_no_op():
    batch = collate(random_scenes(4, seed=1, max_agents=3))
    pred = Prediction(traj=torch.zeros(batch.B, batch.N, 1, PRED, 2), mode_logits=torch.zeros(batch.B, batch.N, 1),
                      pred_valid=batch.agent_valid.clone())
    for rule, training in ((KEEP_ALL, True), (NeighbourRule(within_m=6.0), False), (NeighbourRule(nearest=50), True),
                           (NeighbourRule(within_m=1e4), True)):
        selection = select(batch, rule, training)
        assert selection.keeps_all and selection.batch is batch and selection.scatter(pred) is pred
    assert Backbone().neighbour_rule() == KEEP_ALL


def _with_rule(model, rule):
    model.backbone.neighbour_rule = lambda: rule
    return model


def _subset(scene, idx):
    s = scene
    return Scene(traj=s.traj[idx], valid=s.valid[idx], meta=s.meta, agent_class=s.agent_class[idx],
                 pose3d=s.pose3d[idx], joint_valid3d=s.joint_valid3d[idx],
                 pose2d=s.pose2d[idx], joint_valid2d=s.joint_valid2d[idx])


@pytest.mark.parametrize("backbone", ["social_lstm", "autobots", "eqmotion", "social_transmotion", "social_gan"])
def test_compact_path_predicts_what_a_hand_compacted_batch_gives(backbone):
    rule = NeighbourRule(nearest=3)
    model, config = build(backbone, "3d")
    _with_rule(model, rule).eval()
    scenes = random_scenes(6, seed=3, max_agents=6)
    from socialpose_core.engine.trainer import make_batch

    batch = make_batch(config, scenes)
    keep = [np.flatnonzero(_reference_keep(s, rule, False)) for s in scenes]
    assert any(len(k) < s.num_agents for k, s in zip(keep, scenes)), "the scenes must drop someone"
    with torch.no_grad():
        full = model(batch)
        compact = _with_rule(model, KEEP_ALL)(make_batch(config, [_subset(s, k) for s, k in zip(scenes, keep)]))
    for i, k in enumerate(keep):
        index = torch.as_tensor(k)
        ok = compact.pred_valid[i, : len(k)]
        assert torch.equal(full.pred_valid[i, index], ok)
        dropped = torch.ones(batch.N, dtype=torch.bool)
        dropped[index] = False
        assert not full.pred_valid[i, dropped].any(), "dropped agents are marked invalid"
        torch.testing.assert_close(full.traj[i, index][ok], compact.traj[i, : len(k)][ok], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(full.mode_logits[i, index][ok], compact.mode_logits[i, : len(k)][ok],
                                   atol=1e-5, rtol=1e-5)


def test_the_parts_see_only_the_kept_agents():
    model, config = build("social_lstm", "3d")
    _with_rule(model, NeighbourRule(nearest=2)).train()
    seen = []
    model.sequence_encoder.register_forward_pre_hook(lambda m, args: seen.append(args[0].N))
    from socialpose_core.engine.trainer import make_batch

    batch = make_batch(config, random_scenes(6, seed=3, max_agents=6))
    assert batch.N > 2
    prediction = model(batch)
    assert seen == [2] and prediction.traj.shape[1] == batch.N
    loss = model.backbone.loss(prediction, batch)
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def test_scatter_keeps_scene_level_logits_and_distribution_parameters():
    scenes = [_scene([_walker(y) for y in (0.0, 1.0, 9.0, 2.0)])]
    batch = collate(scenes)
    selection = select(batch, NeighbourRule(within_m=6.0), training=True)
    kept = selection.batch
    assert kept.N == 3 and selection.index.tolist() == [[0, 1, 3]]
    torch.testing.assert_close(kept.obs_traj, batch.obs_traj[:, [0, 1, 3]])
    logits = torch.tensor([[[1.0, 2.0]] * 3])
    pred = Prediction(traj=torch.randn(1, 3, 2, PRED, 2), mode_logits=logits, pred_valid=torch.ones(1, 3, dtype=torch.bool),
                      joint_modes=True, scale=torch.rand(1, 3, 2, PRED, 2) + 0.1, corr=torch.zeros(1, 3, 2, PRED))
    back = selection.scatter(pred)
    assert back.pred_valid.tolist() == [[True, True, False, True]]
    torch.testing.assert_close(back.traj[:, [0, 1, 3]], pred.traj)
    assert torch.equal(back.traj[:, 2], torch.zeros_like(back.traj[:, 2]))
    torch.testing.assert_close(back.mode_logits, torch.tensor([[[1.0, 2.0]] * 4]))  # the scene's logits everywhere
    torch.testing.assert_close(back.scale[:, [0, 1, 3]], pred.scale)
    assert back.corr.shape == (1, 4, 2, PRED) and not math.isnan(float(back.corr.sum()))
