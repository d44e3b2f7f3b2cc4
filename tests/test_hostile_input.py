"""Hostile input: every reader, Scene and collate either work or give a clear error, never a crash deep
in numpy or torch, and never a silent NaN in a metric (docs/robustness.md lists the repairs).

Readers are fuzzed by mutating small valid files (the ones their own tests write): numbers become
NaN, inf, huge, empty or words; lines are deleted, duplicated (duplicated frames), swapped
(non-monotone frames) or cut; the file is truncated. A load must give a Dataset of valid scenes or
raise DataError / SceneError (naming the file, line or field).
"""

from __future__ import annotations

import atexit
import contextlib
import math
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

import attrs
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from socialpose_core.batch import collate
from socialpose_core.datasets import DataError, load_dataset
from socialpose_core.scene import MAX_COORD, Protocol, Scene, SceneError, SceneMeta
from socialpose_core.testing import TEST_PROTOCOL, random_scenes

sys.path.insert(0, str(Path(__file__).parent))  # the readers' own tests write the valid files mutated here

EXAMPLES = int(os.environ.get("HOSTILE_EXAMPLES", "12"))  # more to hunt: HOSTILE_EXAMPLES=500 pytest …
FAST = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), derandomize=EXAMPLES <= 12,
                database=None)
BAD_NUMBERS = ["nan", "NaN", "inf", "-inf", "1e308", "-1e39", "1e7", "", "x", "0", "-0", "-1", "0.5", "1e-320", "null", "[]",
               "{}"]
NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
CLEAR = (DataError, SceneError)


@pytest.fixture(autouse=True)
def _no_cache(monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", "off")


# -- mutations of a text file -------------------------------------------------------------------

mutation = st.one_of(
    st.tuples(st.just("number"), st.integers(0, 10 ** 6), st.sampled_from(BAD_NUMBERS)),
    st.tuples(st.just("delete"), st.integers(0, 10 ** 6), st.just("")),
    st.tuples(st.just("duplicate"), st.integers(0, 10 ** 6), st.just("")),
    st.tuples(st.just("swap"), st.integers(0, 10 ** 6), st.just("")),
    st.tuples(st.just("truncate"), st.integers(0, 10 ** 6), st.just("")),
    st.tuples(st.just("empty"), st.just(0), st.just("")),
)
mutations = st.lists(mutation, min_size=1, max_size=4)


def mutate(text: str, ops) -> str:
    for op, at, token in ops:
        lines = text.split("\n")
        if op == "number":
            hits = list(NUMBER.finditer(text))
            if hits:
                m = hits[at % len(hits)]
                text = text[:m.start()] + token + text[m.end():]
        elif op == "delete" and lines:
            del lines[at % len(lines)]
            text = "\n".join(lines)
        elif op == "duplicate" and lines:
            i = at % len(lines)
            lines.insert(i, lines[i])
            text = "\n".join(lines)
        elif op == "swap" and len(lines) > 1:
            i = at % (len(lines) - 1)
            lines[i], lines[i + 1] = lines[i + 1], lines[i]
            text = "\n".join(lines)
        elif op == "truncate":
            text = text[: at % (len(text) + 1)]
        elif op == "empty":
            text = ""
    return text


def check_dataset(dataset):
    for split in ("train", "val", "test"):
        for s in getattr(dataset, split):
            assert np.isfinite(s.traj).all() and (np.abs(s.traj) <= MAX_COORD).all()
            for kind in ("3d", "2d"):
                pose = getattr(s, f"pose{kind}")
                assert pose is None or np.isfinite(pose).all()


def load_or_clear_error(spec: str, options=None):
    try:
        dataset = load_dataset(spec, options or {})
    except CLEAR as exc:
        assert str(exc), "an error without a message"
        return None
    check_dataset(dataset)
    return dataset


def fuzz_file(root: Path, target: Path, ops, spec: str, options=None):
    target.write_text(mutate(target.read_text(), ops))
    load_or_clear_error(spec, options)


_TEMPLATES: dict = {}  # make -> (a folder of its valid files, the file to mutate relative to it)


@contextlib.contextmanager
def _fresh(make):
    """A temporary folder holding the valid files ``make(root)`` writes: (root, the file to mutate).
    ``make`` runs once per session; each example gets a copy (writing the files is slower than a load)."""
    if make not in _TEMPLATES:
        template = Path(tempfile.mkdtemp(prefix="hostile-template-"))
        atexit.register(shutil.rmtree, template, True)
        _TEMPLATES[make] = template, make(template).relative_to(template)
    template, target = _TEMPLATES[make]
    with tempfile.TemporaryDirectory(prefix="hostile-") as folder:
        root = Path(folder) / "data"
        shutil.copytree(template, root)
        yield root, root / target


# -- the readers --------------------------------------------------------------------------------


def _csv(root):
    from test_datasets_csv import _table

    return _table(root / "t.csv", frames=60, pose=True)


def _eth(root):
    from test_datasets_eth_ucy import _layout

    _layout(root)
    return root / "hotel" / "test" / "x_test.txt"


def _trajnet(root):
    from test_datasets_trajnetpp import _pose_rows, _write

    for split in ("train", "val", "test"):
        _write(root / split / "a.ndjson", _pose_rows())
    return root / "test" / "a.ndjson"


def _bvh(root):
    from test_datasets_bvh import write_bandai

    return write_bandai(root / "walk.bvh", frames=120)


def _jta(root):
    from test_datasets_jta import write_sequence

    write_sequence(root / "annotations" / "train" / "seq_0.json", num_frames=260)
    return root / "annotations" / "train" / "seq_0.json"


def _h36m(root):
    from test_datasets_h36m import walk, write_txt

    for subject in ("S1", "S5", "S9", "S11"):
        write_txt(root / subject / "walking_1.txt", walk(n=440))
    return root / "S9" / "walking_1.txt"


def _urban(root):
    from test_datasets_urban import track, write

    for i, split in enumerate(("train", "validation", "test")):
        write(root, f"ped_00{i}", track("ped", split, n=90))
    return root / "ped_002.json"


def _jrdb(root):
    from test_datasets_jrdb import SCENE, write_scene

    write_scene(root, n_frames=150)
    return root / "labels" / "labels_2d_pose_stitched_coco" / f"{SCENE}.json"


def _jrdb3d(root):
    from test_datasets_jrdb import SCENE

    _jrdb(root)
    return root / "labels" / "labels_3d" / f"{SCENE}.json"


def _actev(root):
    from test_datasets_actev import VIDEO, write_video

    for split, video in VIDEO.items():
        write_video(root, split, video, n_steps=22)
    return root / "virat_2.5fps_resized_allfeature" / "test" / f"{VIDEO['test']}.txt"


JRDB_SCENE = "bytes-cafe-2019-02-07_0"
# name -> (writer of valid files, --data spec, options, skip_bad too)
READERS = {
    "csv": (_csv, "csv:{root}/t.csv", {"columns": "frame,agent,px,py", "pose3d": "j{i}_{c}", "skeleton3d": "h36m_17",
                                        "obs": "4", "pred": "4"}),
    "eth_ucy": (_eth, "eth_ucy:{root}", {"test": "hotel"}),
    "trajnetpp": (_trajnet, "trajnetpp:{root}", {}),
    "bvh": (_bvh, "bvh:{root}/walk.bvh", {"split": "1,0,0"}),
    "jta": (_jta, "jta:{root}", {"balance": "false", "static": "all"}),
    "h36m": (_h36m, "h36m:{root}", {}),
    "urban": (_urban, "urban:{root}", {}),
    "jrdb": (_jrdb, "jrdb:{root}", {"scenes": JRDB_SCENE, "test_scenes": JRDB_SCENE}),
    "jrdb_3d": (_jrdb3d, "jrdb:{root}", {"scenes": JRDB_SCENE, "test_scenes": JRDB_SCENE}),
    "actev": (_actev, "actev:{root}", {}),
}


def test_the_valid_files_load():
    """The files mutated below are valid to begin with (else the fuzzing would only test refusals)."""
    for name, (make, spec, options) in READERS.items():
        if name == "jrdb_3d":
            continue
        with _fresh(make) as (root, _):
            try:
                dataset = load_dataset(spec.format(root=root), options)
            except CLEAR as exc:
                pytest.fail(f"{name}: {exc}")
        assert dataset.train or dataset.test, name


@pytest.mark.parametrize("name", sorted(READERS))
@FAST
@given(ops=mutations, skip_bad=st.booleans())
def test_reader_survives_mutated_files(name, ops, skip_bad):
    make, spec, options = READERS[name]
    with _fresh(make) as (root, target):
        fuzz_file(root, target, ops, spec.format(root=root), {**options, "skip_bad": str(skip_bad).lower()})


SYNTHETIC = {"train": "3", "val": "2", "test": "2", "seed": "1", "cyclists": "0.5", "occlusion": "0.2"}


@FAST
@given(key=st.sampled_from(sorted(SYNTHETIC)), value=st.sampled_from(BAD_NUMBERS + ["-1", "1", "2.5", "1.0"]))
def test_synthetic_options_are_checked(key, value):
    load_or_clear_error("synthetic", {**SYNTHETIC, key: value})


# -- Scene and collate ---------------------------------------------------------------------------

META = SceneMeta(dataset="hostile", scene_id="h0", protocol=TEST_PROTOCOL, skeleton3d="h36m_17")
T = TEST_PROTOCOL.seq_len
SPECIAL = st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -1e7, 0.0, 1e-30, 5.0])


@FAST
@given(n=st.integers(0, 3), t=st.sampled_from([0, 1, T - 1, T, T + 1]), joints=st.sampled_from([17, 16, 0]),
       bad=st.lists(st.tuples(st.integers(0, 10 ** 6), SPECIAL), max_size=4),
       valid_bits=st.integers(0, 2 ** 40), seed=st.integers(0, 3))
def test_scene_constructor_gives_a_scene_or_a_scene_error(n, t, joints, bad, valid_bits, seed):
    rng = np.random.default_rng(seed)
    traj = rng.normal(0, 3, (n, t, 2))
    pose = rng.normal(0, 0.3, (n, t, joints, 3))
    valid = (np.array([(valid_bits >> i) & 1 for i in range(max(n * t, 1))], bool)[: n * t].reshape(n, t)) | (rng.random((n, t)) < 0.5)
    for at, value in bad:
        flat = traj.reshape(-1) if traj.size and at % 2 else pose.reshape(-1)
        if flat.size:
            flat[at % flat.size] = value
    try:
        scene = Scene(traj=traj, valid=valid, meta=META, pose3d=pose)
    except SceneError as exc:
        assert "scene h0" in str(exc)
        return
    assert np.isfinite(scene.traj).all() and np.isfinite(scene.pose3d).all()
    batch = collate([scene], pose="3d", rotate=True)
    for tensor in (batch.obs_traj, batch.fut_traj, batch.obs_pose, batch.origin, batch.rotation):
        assert bool(tensor.isfinite().all())


def test_collate_refuses_mixed_protocols_and_joint_counts():
    a = random_scenes(1, seed=1)[0]
    other = random_scenes(1, seed=2, protocol=Protocol(8, 12, 2.5))[0]
    with pytest.raises(SceneError, match="protocol"):
        collate([a, other])
    other_layout = random_scenes(1, seed=3, skeleton3d="jta_22")[0]
    with pytest.raises(SceneError, match="22 joints|17 joints"):
        collate([a, other_layout], pose="3d")
    with pytest.raises(SceneError, match="unknown skeleton 'nope'"):
        Scene(traj=a.traj, valid=a.valid, meta=attrs.evolve(a.meta, skeleton3d="nope"), pose3d=a.pose3d)
    with pytest.raises(SceneError, match="empty"):
        collate([])
    with pytest.raises(SceneError, match="has no 2d pose"):
        collate([attrs.evolve(a, pose2d=None, joint_valid2d=None)], pose="2d")


def test_one_observed_step_protocol_is_not_rotated_by_the_future():
    protocol = Protocol(1, 12, 2.5)
    traj = np.cumsum(np.ones((1, 13, 2)), axis=1)
    scene = Scene(traj=traj, valid=np.ones((1, 13), bool), meta=attrs.evolve(META, protocol=protocol, skeleton3d=None))
    batch = collate([scene], rotate=True)
    assert np.allclose(batch.rotation.numpy(), np.eye(2))


# -- adversarial but valid scenes: training and metrics stay finite ----------------------------


def adversarial_scenes() -> list[Scene]:
    """Single agents, neighbours with no observed step, a stationary primary, coincident agents,
    a primary without a known future, far-away coordinates and fully occluded poses."""
    scenes = []
    rng = np.random.default_rng(0)
    obs = TEST_PROTOCOL.obs_len

    def add(traj, valid, pose_valid=None, sid=None):
        n = traj.shape[0]
        pose = rng.normal(0, 0.3, (n, T, 17, 3))
        jv = np.ones((n, T, 17), bool) if pose_valid is None else pose_valid
        scenes.append(Scene(traj=traj, valid=valid, meta=attrs.evolve(META, scene_id=sid or f"adv{len(scenes)}"),
                            pose3d=pose, joint_valid3d=jv))

    line = np.stack([np.linspace(0, 8, T), np.zeros(T)], -1)
    add(line[None], np.ones((1, T), bool))  # a single agent
    still = np.zeros((2, T, 2))
    add(still, np.ones((2, T), bool))  # stationary and coincident agents
    late = np.stack([line, line + 1.0, line[::-1]])
    v = np.ones((3, T), bool)
    v[1, :obs] = False  # appears mid-window: no observed step
    v[2, : obs - 1] = False  # observed at one step only
    add(late, v)
    blind = np.ones((2, T), bool)
    blind[0, obs:] = False  # the primary's future is unknown
    add(np.stack([line, line + 2]), blind)
    add(np.stack([line, line + 0.5]) + 9e5, np.ones((2, T), bool))  # far from the origin (below MAX_COORD)
    occluded = np.zeros((2, T, 17), bool)  # no keypoint ever seen
    add(np.stack([line, line[::-1]]), np.ones((2, T), bool), occluded)
    only_last = np.zeros((1, T), bool)
    only_last[0, obs - 1] = True  # the primary is seen at its last observed step only
    add(line[None], only_last)
    return scenes


@pytest.mark.parametrize("backbone", ["vanilla_lstm", "social_lstm", "directional_lstm", "social_gan", "autobots",
                                      "eqmotion", "trajectory_transformer", "social_transmotion"])
def test_training_and_metrics_on_adversarial_scenes_stay_finite(tmp_path, backbone):
    from socialpose_core.engine.evaluate import evaluate
    from socialpose_core.engine.trainer import train
    from socialpose_core.testing import smoke_config

    adv = adversarial_scenes()
    config = smoke_config(backbone, "3d", max_steps=2, batch_size=4, checkpoint_every=100)
    result = train(config, {"train": adv, "val": adv, "test": adv}, tmp_path)
    metrics = evaluate(result.model, result.config, adv)

    def walk(value, where):
        if isinstance(value, dict):
            for k, v in value.items():
                walk(v, f"{where}.{k}")
        elif isinstance(value, float):
            assert math.isfinite(value), f"{backbone}: {where} = {value}"

    walk(metrics, "metrics")
    assert metrics["overall"]["ade"] is not None
    assert all(math.isfinite(h["val_ade"]) for h in result.history)
