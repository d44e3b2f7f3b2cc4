"""Our Trajnet++ prediction files and metrics against Trajnet++'s own tools (trajnetplusplustools).

The official evaluator (trajnetplusplusbaselines evaluator/trajnet_evaluator.py) is not on the
package index; benchmarks/trajnetpp_official.py scores a file pair as it does, with
trajnetplusplustools' Reader, average_l2, final_l2, collision and topk.
"""

import importlib.util
import json
import math
import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from socialpose_core import metrics
from socialpose_core.batch import collate
from socialpose_core.datasets import DataError, trajnetpp, trajnetpp_writer
from socialpose_core.features import Prediction

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import trajnetpp_official  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
OBS, PRED = 9, 12


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "cache"))


def _tools():
    return pytest.importorskip("trajnetplusplustools", reason="trajnetplusplustools is not installed "
                               "(pip install -r requirements-dev.txt)")


def _official(gt_path, pred_path, obs=OBS, pred=PRED) -> dict:
    """Sums over the scenes of one file as trajnet_evaluator.py's ``aggregate`` makes them."""
    _tools()
    return trajnetpp_official.score_file(gt_path, pred_path, obs, pred)


def _gt_rows(scene_ids, rng, start=0):
    """Scenes at step 10: primary 1 walking, 2 beside it all along, 3 appearing after the
    observation (the evaluator drops it), 4 seen only early in the observation."""
    rows, tracks = [], {}
    for sid in scene_ids:
        s = start + sid * 300
        rows.append({"scene": {"id": sid, "p": 1, "s": s, "e": s + 200, "fps": 2.5, "tag": [3, [2]]}})
        base = rng.uniform(-2, 2, 2)
        for k in range(21):
            f = s + 10 * k
            tracks.setdefault(f, []).append((1, base + [0.3 * k, 0.05 * k]))
            tracks[f].append((2, base + [0.3 * k + rng.uniform(-0.3, 0.3), 0.25 + rng.uniform(-0.1, 0.1)]))
            if k >= 12:
                tracks[f].append((3, base + [0.3 * k + 0.05, 0.0]))
            if k < 5:
                tracks[f].append((4, base + [0.2 * k, -1.0]))
    for f in sorted(tracks):
        for p, xy in tracks[f]:
            rows.append({"track": {"f": f, "p": p, "x": round(float(xy[0]), 2), "y": round(float(xy[1]), 2)}})
    return rows


def _write(path, rows):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    return path


def _predict(scenes, rng, modes=3, predict_all=True):
    """A prediction in the original frame near the truth, modes in a random order of probability."""
    batch = collate(scenes)
    truth = batch.fut_traj_original()
    b, n = truth.shape[:2]
    noise = torch.as_tensor(rng.normal(0, 0.25, (b, n, modes, PRED, 2)), dtype=torch.float32)
    traj = truth[:, :, None] + noise.cumsum(3) * 0.3
    logits = torch.as_tensor(rng.normal(size=(b, n, modes)), dtype=torch.float32)
    valid = batch.agent_valid & batch.obs_valid[:, :, -1] if not predict_all else batch.agent_valid.clone()
    pred = Prediction(traj=traj, mode_logits=logits, pred_valid=valid, frame="original")
    return batch, pred


def _ours(batch, pred) -> dict:
    out = {}
    for name in ("ade", "fde", "col_i", "col_ii", "topk_ade", "topk_fde"):
        v = metrics.BUILTIN_METRICS[name](pred, batch).double()
        out[name] = float(v[~v.isnan()].sum())
    out["n"] = batch.B
    return out


def _folder(tmp_path, rng):
    _write(tmp_path / "gt" / "a.ndjson", _gt_rows(range(6), rng))
    _write(tmp_path / "gt" / "b.ndjson", _gt_rows(range(4), rng, start=50))
    return tmp_path / "gt"


@pytest.mark.parametrize("predict_all", [True, False])
def test_written_files_score_as_ours_with_trajnetplusplustools(tmp_path, predict_all):
    _tools()
    rng = np.random.default_rng(3)
    gt = _folder(tmp_path, rng)
    data = trajnetpp.load(str(gt), {"val_fraction": "0", "test_fraction": "0"})
    scenes = data.train[::-1]  # any order in, the file's order out
    batch, pred = _predict(scenes, rng, predict_all=predict_all)
    summary = trajnetpp_writer.write_evaluator_files([(batch, pred)], tmp_path / "pred", gt, split="train")
    assert [p.name for p in summary["files"]] == ["a.ndjson", "b.ndjson"] and summary["partial"] == {}
    official = {}
    for name in ("a.ndjson", "b.ndjson"):
        one = _official(gt / name, tmp_path / "pred" / name)
        assert one["col_i_ok"], "the evaluator would report Col-I as -1"
        for k, v in one.items():
            official[k] = official.get(k, 0) + v if k != "col_i_ok" else True
    ours = _ours(batch, pred)
    assert official["n"] == ours["n"] == 10
    for k in ("ade", "fde", "col_i", "col_ii", "topk_ade", "topk_fde"):
        assert official[k] / 10 == pytest.approx(ours[k] / 10, abs=1e-6), k
    assert 0 < official["col_ii"] < 10  # the check sees both outcomes
    if predict_all:
        assert 0 < official["col_i"] < 10


def test_file_layout(tmp_path):
    rng = np.random.default_rng(0)
    gt = _folder(tmp_path, rng)
    data = trajnetpp.load(str(gt), {"val_fraction": "0", "test_fraction": "0"})
    batch, pred = _predict(data.train, rng, modes=4)
    trajnetpp_writer.write_evaluator_files([(batch, pred)], tmp_path / "pred", gt)
    rows = [json.loads(x) for x in (tmp_path / "pred" / "a.ndjson").read_text().splitlines()]
    scene_rows = [r["scene"] for r in rows if "scene" in r]
    assert [r["id"] for r in scene_rows] == list(range(6))
    assert scene_rows[0] == {"id": 0, "p": 1, "s": 0, "e": 200, "fps": 2.5, "tag": [3, [2]]}
    first = rows[1:1 + 4 * 12 * 3]  # scene 0: 4 modes x (primary, 2, 4) x 12 steps
    assert {t["track"]["p"] for t in first} == {1, 2, 4}  # 3 appears after the observation: not written
    assert [t["track"]["f"] for t in first[:12]] == list(range(90, 210, 10))
    assert all(t["track"]["scene_id"] == 0 for t in first)
    # mode 0 is the most likely, then by decreasing probability; full precision
    b = 0
    order = pred.mode_logits[b, 0].argsort(descending=True)
    for rank in range(4):
        xs = [t["track"]["x"] for t in first if t["track"]["p"] == 1 and t["track"]["prediction_number"] == rank]
        assert xs == [float(v) for v in pred.traj[b, 0, order[rank], :, 0].double()]


def test_neighbour_not_predicted_is_nan(tmp_path):
    rng = np.random.default_rng(1)
    gt = _folder(tmp_path, rng)
    data = trajnetpp.load(str(gt), {"val_fraction": "0", "test_fraction": "0"})
    batch, pred = _predict(data.train, rng, predict_all=False)  # 4 is not seen at the last observed step
    trajnetpp_writer.write_evaluator_files([(batch, pred)], tmp_path / "pred", gt)
    tracks = [json.loads(x)["track"] for x in (tmp_path / "pred" / "a.ndjson").read_text().splitlines() if "track" in x]
    four = [t for t in tracks if t["p"] == 4]
    assert four and all(math.isnan(t["x"]) and math.isnan(t["y"]) for t in four)
    assert all(math.isfinite(t["x"]) for t in tracks if t["p"] in (1, 2))


def test_partial_split_writes_its_ground_truth(tmp_path):
    rng = np.random.default_rng(2)
    gt = _folder(tmp_path, rng)
    data = trajnetpp.load(str(gt), {"val_fraction": "0", "test_fraction": "0"})
    chosen = [s for s in data.train if s.meta.scene_id in ("a/4", "a/1")]
    batch, pred = _predict(chosen, rng)
    summary = trajnetpp_writer.write_evaluator_files([(batch, pred)], tmp_path / "pred", gt, truth_dir=tmp_path / "truth")
    assert summary["partial"] == {"a.ndjson": [2, 6]} and summary["scenes"] == 2
    truth = [json.loads(x) for x in (tmp_path / "truth" / "a.ndjson").read_text().splitlines()]
    assert [r["scene"]["id"] for r in truth if "scene" in r] == [1, 4]
    if importlib.util.find_spec("trajnetplusplustools"):
        official = _official(tmp_path / "truth" / "a.ndjson", tmp_path / "pred" / "a.ndjson")
        ours = _ours(batch, pred)
        assert official["n"] == 2 and official["ade"] == pytest.approx(ours["ade"], abs=1e-6)


def _wild(folder):
    rows = [{"scene": {"id": 0, "p": 5, "s": 0, "e": 100, "fps": 2, "tag": [2, []]}}]
    rows += [{"track": {"f": 5 * k, "p": 5, "x": 0.5 * k, "y": 0.0}} for k in range(21)]
    return _write(folder / "w.ndjson", rows)


def test_resampled_file_is_left_out_for_the_evaluator_and_labelled_at_its_steps(tmp_path):
    rng = np.random.default_rng(4)
    gt = _folder(tmp_path, rng)
    w = _wild(gt)
    data = trajnetpp.load(str(gt), {"val_fraction": "0", "test_fraction": "0"})  # 2.5 fps: w is resampled
    assert data.protocol.fps == 2.5 and len(data.train) == 11
    summary = trajnetpp_writer.write_evaluator_files([_predict(data.train, rng)], tmp_path / "pred", gt)
    assert [p.name for p in summary["files"]] == ["a.ndjson", "b.ndjson"] and summary["scenes"] == 10
    assert re.fullmatch(r"w.ndjson: left out: its scenes are at 2 fps and were resampled to 2.5 fps; .* "
                        r"--data trajnetpp:\S+w.ndjson --data-opt fps=2", summary["skipped"]["w.ndjson"])
    wild = [s for s in data.train if s.meta.scene_id == "w/0"]
    out = trajnetpp.write_predictions(wild, [np.zeros((1, PRED, 2))], tmp_path / "p.ndjson", reference=gt)
    frames = [json.loads(x)["track"]["f"] for x in out.read_text().splitlines() if "track" in x]
    assert frames == [40 + 4 * (k + 1) for k in range(PRED)]  # 2.5 fps on a 2 fps file of step 5: step 4
    native = trajnetpp.load(str(w), {"fps": "2", "val_fraction": "0", "test_fraction": "0"})
    summary = trajnetpp_writer.write_evaluator_files([_predict(native.train, rng)], tmp_path / "pred", w)
    assert summary["skipped"] == {} and summary["scenes"] == 1
    frames = [json.loads(x)["track"]["f"] for x in (tmp_path / "pred" / "w.ndjson").read_text().splitlines()
              if "track" in x]
    assert frames[:PRED] == [45 + 5 * k for k in range(PRED)]


def test_reference_is_parsed_once_per_file_version(tmp_path, monkeypatch):
    rng = np.random.default_rng(5)
    gt = _folder(tmp_path, rng)
    data = trajnetpp.load(str(gt), {"val_fraction": "0", "test_fraction": "0"})
    parsed = []
    real = trajnetpp_writer.ReferenceFile.__init__

    def counting(self, path):
        parsed.append(path.name)
        real(self, path)

    monkeypatch.setattr(trajnetpp_writer.ReferenceFile, "__init__", counting)
    for k in range(3):
        trajnetpp.write_predictions(data.train[:1], [np.zeros((1, PRED, 2))], tmp_path / f"p{k}.ndjson", reference=gt)
    assert sorted(parsed) == ["a.ndjson", "b.ndjson"]
    st = os.stat(gt / "a.ndjson")
    os.utime(gt / "a.ndjson", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    trajnetpp.write_predictions(data.train[:1], [np.zeros((1, PRED, 2))], tmp_path / "p.ndjson", reference=gt)
    assert sorted(parsed) == ["a.ndjson", "a.ndjson", "b.ndjson"]


def test_reference_of_other_scenes_is_refused(tmp_path):
    rng = np.random.default_rng(6)
    gt = _folder(tmp_path, rng)
    data = trajnetpp.load(str(gt), {"val_fraction": "0", "test_fraction": "0"})
    batch, pred = _predict(data.train, rng)
    other = _write(tmp_path / "other" / "c.ndjson", _gt_rows(range(2), rng))
    with pytest.raises(DataError, match="scene a/0: not in"):
        trajnetpp_writer.write_evaluator_files([(batch, pred)], tmp_path / "pred", other)


def test_topk_needs_three_modes():
    rng = np.random.default_rng(7)
    from socialpose_core.scene import Protocol, Scene, SceneMeta

    scene = Scene(traj=rng.normal(size=(1, 21, 2)), valid=np.ones((1, 21), bool),
                  meta=SceneMeta(dataset="t", scene_id="t/0", protocol=Protocol(OBS, PRED, 2.5)))
    batch, pred = _predict([scene], rng, modes=2)
    assert metrics.topk_ade(pred, batch).isnan().all()
    batch, pred = _predict([scene], rng, modes=5)
    err = (pred.traj[0, 0] - batch.fut_traj_original()[0, 0]).norm(dim=-1)  # [K, T]
    top = pred.mode_logits[0, 0].argsort(descending=True)[:3]
    best = top[err[top].mean(-1).argmin()]
    assert float(metrics.topk_ade(pred, batch)[0]) == pytest.approx(float(err[best].mean()), abs=1e-6)
    assert float(metrics.topk_fde(pred, batch)[0]) == pytest.approx(float(err[best, -1]), abs=1e-6)


def test_malformed_reference_is_one_error_line(tmp_path):
    rng = np.random.default_rng(8)
    gt = _folder(tmp_path, rng)
    data = trajnetpp.load(str(gt), {"val_fraction": "0", "test_fraction": "0"})
    bad = _write(tmp_path / "bad" / "a.ndjson", [{"scene": {"id": 0, "p": 1, "s": 0, "e": 200}}, {"track": {"p": 1}}])
    with pytest.raises(DataError, match=r"bad/a.ndjson:2: expected a Trajnet\+\+ scene row"):
        trajnetpp.write_predictions(data.train[:1], [np.zeros((1, PRED, 2))], tmp_path / "p.ndjson", reference=bad)


@pytest.mark.skipif(not (DATA / "trajnetpp-real").is_dir(), reason="../shared/data/trajnetpp-real is absent")
@pytest.mark.parametrize("shift", [0.0, 3.0])
def test_real_collision_test_file_gives_our_col_i(tmp_path, shift):
    """collision_test.ndjson (observed steps only, in test_private too) is the evaluator's
    collision test: its ``collision_test`` fails a model whose primary's prediction meets the first
    neighbour's."""
    tools = _tools()
    root = DATA / "trajnetpp-real" / "collision_test"
    data = trajnetpp.load(str(root), {})
    batch = collate(data.test)
    last = batch.obs_traj_original()[:, :, -1:]  # both walk on as they came, one shifted aside
    step = last - batch.obs_traj_original()[:, :, -2:-1]
    traj = last + step * torch.arange(1, PRED + 1, dtype=torch.float32)[None, None, :, None]
    traj[:, 1:, :, 0] += shift
    pred = Prediction(traj=traj[:, :, None], mode_logits=torch.zeros(1, batch.N, 1), pred_valid=batch.agent_valid,
                      frame="original")
    summary = trajnetpp_writer.write_evaluator_files([(batch, pred)], tmp_path / "pred", root, split="test")
    assert [p.name for p in summary["files"]] == ["collision_test.ndjson"]
    (paths,) = [s for _, s in tools.Reader(str(summary["files"][0]), scene_type="paths").scenes()]
    assert [r.frame for r in paths[0]] == list(range(10, 22)) and len(paths) == 2
    failed = tools.metrics.collision(paths[0], paths[1], n_predictions=PRED)
    assert failed == bool(metrics.col_i(pred, batch)[0]) == (shift == 0.0)


def _oracle_type(tools, paths):
    """trajnetplusplusdataset's get_type (default thresholds) from trajnetplusplustools' pieces."""
    from trajnetplusplustools.interactions import check_interaction, get_interaction_type, group
    from trajnetplusplustools.kalman import predict as kalman_predict

    xy = tools.Reader.paths_to_xy(paths)
    p = paths[0]
    if math.hypot(p[0].x - p[-1].x, p[0].y - p[-1].y) < 1.0:
        return 1, []
    kalman, _ = kalman_predict(paths, OBS, PRED)[0]
    if tools.metrics.final_l2(p, kalman) < 0.5:
        return 2, []
    if np.any(check_interaction(xy, pos_range=15, dist_thresh=5, obs_len=OBS)) or np.any(group(xy, 0.8, 0.2, OBS)):
        return 3, sorted(get_interaction_type(xy, 15, 5, OBS))
    return 4, []


CATEGORISED = DATA / "trajnetpp-real" / "trajdata" / "train" / "biwi_hotel.ndjson"
# the official types of every third scene of CATEGORISED (`_official_types`), stored: its Kalman
# filter's EM takes 0.3 s a scene, so the suite reads them and the slow test recomputes them
OFFICIAL_TYPES = Path(__file__).resolve().parent / "fixtures" / "trajnetpp_official_types.json"


def _official_types() -> dict:
    """{scene id: [type, sorted interaction subtypes]} of every third scene of CATEGORISED, as
    trajnetplusplustools categorises them."""
    import warnings

    tools = _tools()
    pytest.importorskip("pykalman", reason="pykalman (trajnetplusplustools' Kalman) is not installed")
    np.random.seed(0)  # the oracle's Kalman averages random samples
    types = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for k, (sid, paths) in enumerate(tools.Reader(str(CATEGORISED), scene_type="paths").scenes()):
            if k % 3 == 0:
                kind, subtypes = _oracle_type(tools, paths)
                types[f"biwi_hotel/{sid}"] = [int(kind), [int(t) for t in subtypes]]
    return types


def _agreement(ours: dict, official: dict) -> tuple[float, float]:
    """The share of scenes of the same type, and of interacting scenes of the same subtypes."""
    same = [ours[sid][0] == t for sid, (t, _) in official.items()]
    interacting = [sorted(ours[sid][1]) == sorted(sub) for sid, (t, sub) in official.items()
                   if ours[sid][0] == t == 3]
    return sum(same) / len(same), sum(interacting) / len(interacting)


def _our_types(ids) -> dict:
    from socialpose_core.datasets.tracks import categorise_trajectory

    loaded = trajnetpp.load(str(CATEGORISED), {"val_fraction": "0", "test_fraction": "0"})
    scenes = {s.meta.scene_id: s for s in loaded.train}
    types = {}
    for sid in ids:
        kind, subtypes = categorise_trajectory(scenes[sid].traj, scenes[sid].valid, OBS)
        types[sid] = [int(kind), sorted(int(t) for t in subtypes)]
    return types


@pytest.mark.skipif(not CATEGORISED.is_file(), reason="../shared/data/trajnetpp-real is absent")
def test_categorisation_agrees_with_trajnetplusplustools():
    official = json.loads(OFFICIAL_TYPES.read_text())["types"]
    assert len(official) == 77
    same, same_subtypes = _agreement(_our_types(official), official)
    assert same >= 0.95 and same_subtypes >= 0.95


@pytest.mark.slow
@pytest.mark.skipif(not CATEGORISED.is_file(), reason="../shared/data/trajnetpp-real is absent")
def test_the_stored_official_types_are_what_trajnetplusplustools_gives():
    official = _official_types()
    stored = json.loads(OFFICIAL_TYPES.read_text())["types"]
    assert sorted(official) == sorted(stored)
    same, same_subtypes = _agreement(stored, official)  # its random samples may move a borderline scene
    assert same >= 0.97 and same_subtypes >= 0.97, f"{OFFICIAL_TYPES}: differs from the official tools'"
    same, same_subtypes = _agreement(_our_types(official), official)
    assert same >= 0.95 and same_subtypes >= 0.95


def test_the_trajnetpp_table_scores_a_row_with_the_official_tools_as_ours(tmp_path, monkeypatch):
    """benchmarks/trajnetpp_real.py's official column: the row's model predicts the test recordings
    into evaluator files, scored as the evaluator scores them, equal to our metrics; a recording
    over OFFICIAL_SCENES is scored on a seeded subset against its ground truth alone."""
    _tools()
    import trajnetpp_real
    from rows import measure_model

    rng = np.random.default_rng(4)
    _write(tmp_path / "split" / "train" / "a.ndjson", _gt_rows(range(40), rng))
    _write(tmp_path / "split" / "test" / "b.ndjson", _gt_rows(range(9), rng, start=50))
    _write(tmp_path / "split" / "test" / "c.ndjson", _gt_rows(range(4), rng, start=80))
    row = measure_model("vanilla_lstm", "none", f"trajnetpp:{tmp_path / 'split'}", {"val_fraction": "0.2"}, "smoke",
                        0, tmp_path / "runs", name="lstm", metrics=("ade", "fde", "col_ii"))
    official = trajnetpp_real.official(row)
    assert official["scenes"] == row["test_scenes"] == 13
    assert official["ade"] == pytest.approx(row["ade"], abs=1e-5) and official["ade"] > 0.01
    assert official["fde"] == pytest.approx(row["fde"], abs=1e-5)
    assert official["col_ii"] == pytest.approx(row["col_ii"], abs=1e-9)
    assert official["ours"]["ade"] == pytest.approx(row["ade"], abs=1e-9)
    assert trajnetpp_real.official_text([official]).startswith(f"{official['ade']:.2f} / {official['fde']:.2f} (ours")

    monkeypatch.setattr(trajnetpp_real, "OFFICIAL_SCENES", 5)
    subset = trajnetpp_real.official(row)
    assert subset["scenes"] == 5 + 4
    assert (Path(row["run"]) / "official" / "truth" / "c.ndjson").is_symlink()
    assert subset["ade"] == pytest.approx(subset["ours"]["ade"], abs=1e-5) != pytest.approx(official["ade"], abs=1e-9)
    assert subset["fde"] == pytest.approx(subset["ours"]["fde"], abs=1e-5)
