"""Hostile checkpoints: every metadata field missing, ill-typed or out of range.

Each case ends in a loaded model or in one CheckpointError line naming the file; never another
exception. The metadata is covered by the checksum, so these files are doctored and signed again
(``checksum``) to reach the checks behind it.
"""

import json
import math
import os

import attrs
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from safetensors import safe_open
from safetensors.torch import save_file

from socialpose_core.engine.checkpoint import LEGACY_FORMAT, Checkpoint, CheckpointError, checksum
from socialpose_core.engine.config import TrainConfig
from socialpose_core.engine.trainer import make_model, make_optimizers, train
from socialpose_core.pose_encoder import PoseEncoderConfig
from socialpose_core.testing import random_scenes, smoke_config

MISSING = object()
VALUES = [MISSING, None, True, -1, 0, 10**400, 1e308, math.nan, math.inf, -0.5, "x", [], {"a": 1}]


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """(tensors, metadata) of a trained checkpoint (with optimiser and scheduler state)."""
    folder = tmp_path_factory.mktemp("hostile")
    data = random_scenes(12, seed=3)
    result = train(smoke_config("vanilla_lstm", "3d", max_steps=2), {"train": data[:8], "val": data[8:], "test": data[8:]},
                   folder)
    return _read(result.best_path)


@pytest.fixture(scope="module")
def weights_only(pristine, tmp_path_factory):
    """The pristine checkpoint without optimiser state (what evaluate reads; quicker to rewrite)."""
    tensors, meta = pristine
    tensors = {k: v for k, v in tensors.items() if k.startswith("model/")}
    return tensors, {**meta, "optimizers": "[]", "schedulers": "[]"}


def _read(path):
    with safe_open(str(path), framework="pt") as f:
        return {k: f.get_tensor(k) for k in f.keys()}, dict(f.metadata())


def _write(path, tensors, meta, sign=True):
    meta = dict(meta)
    if sign:
        meta["checksum"] = checksum(tensors, meta)
    save_file(tensors, str(path), metadata=meta)
    return path


def _set(tree: dict, dotted: str, value):
    """A copy of ``tree`` with ``a.b`` set to ``value`` (MISSING: removed)."""
    tree = json.loads(json.dumps(tree))
    *parents, last = dotted.split(".")
    node = tree
    for key in parents:
        node = node[key] if isinstance(node.get(key), dict) else node.setdefault(key, {})
        if not isinstance(node, dict):
            return tree
    if value is MISSING:
        node.pop(last, None)
    else:
        node[last] = value
    return tree


def _doctor(tmp_path, pristine, field: str, value, name="doctored.safetensors"):
    """The pristine checkpoint with metadata ``field`` (``config.x.y``: inside a JSON field) set, signed again."""
    tensors, meta = pristine
    meta = dict(meta)
    head, _, rest = field.partition(".")
    if not rest:
        if value is MISSING:
            meta.pop(head)
        else:
            meta[head] = value if isinstance(value, str) else json.dumps(value)
    else:
        meta[head] = json.dumps(_set(json.loads(meta[head]), rest, value))
    return _write(tmp_path / name, tensors, meta, sign=field != "checksum")


def _outcome(path, resume: bool = False) -> str:
    """"loaded" or "refused" (one CheckpointError line naming the file); anything else fails the test."""
    try:
        ck = Checkpoint(path)
        config, model = ck.build_model()
        if resume:
            ck.resume_state()
            optimizers, schedulers = make_optimizers(model, config)
            ck.restore(model, optimizers, schedulers, config=config.to_dict())
    except CheckpointError as exc:
        message = str(exc)
        assert "\n" not in message and path.name in message, message
        return "refused"
    return "loaded"


def _config_fields():
    from socialpose_core.plugins import get_manager

    fields = [f.name for f in attrs.fields(TrainConfig)]
    fields += [f"backbone_config.{f.name}" for f in attrs.fields(get_manager().backbone("vanilla_lstm").Config)]
    fields += [f"pose_encoder.{f.name}" for f in attrs.fields(PoseEncoderConfig)]
    return fields


def test_every_config_field_missing_ill_typed_or_out_of_range(tmp_path, weights_only):
    seen = {"loaded": 0, "refused": 0}
    for field in _config_fields():
        for value in VALUES:
            seen[_outcome(_doctor(tmp_path, weights_only, f"config.{field}", value))] += 1
    assert seen["refused"] > seen["loaded"] > 0, seen


@pytest.mark.parametrize("field", ["format", "config", "train_state", "optimizers", "schedulers", "checksum"])
def test_every_metadata_field_missing_or_not_json(tmp_path, pristine, field):
    for value in [MISSING, "", "{", "[]", "{}", "1", "null", '"x"', "NaN", "[" * 5000, "1" * 5000, "0" * 64]:
        assert _outcome(_doctor(tmp_path, pristine, field, value), resume=True) == "refused", (field, value)


@pytest.mark.parametrize("field", ["epoch", "batch", "step", "best_val", "validated_at", "history"])
def test_every_training_position_field(tmp_path, pristine, field):
    outcomes = {repr(v): _outcome(_doctor(tmp_path, pristine, f"train_state.{field}", v), resume=True) for v in VALUES}
    assert outcomes[repr(MISSING)] == outcomes["'x'"] == outcomes["-1" if field not in ("validated_at", "best_val") else "[]"] == "refused"


def _optimizer(meta: dict, change) -> dict:
    plain = json.loads(meta["optimizers"])
    change(plain)
    return plain


OPTIMIZER_EDITS = {
    "no optimiser": lambda o: o.clear(),
    "not an object": lambda o: o.__setitem__(0, []),
    "no param_groups": lambda o: o[0].pop("param_groups"),
    "no groups": lambda o: o[0]["param_groups"].clear(),
    "lr a string": lambda o: o[0]["param_groups"][0].__setitem__("lr", "x"),
    "lr negative": lambda o: o[0]["param_groups"][0].__setitem__("lr", -1),
    "lr nan": lambda o: o[0]["param_groups"][0].__setitem__("lr", math.nan),
    "betas short": lambda o: o[0]["param_groups"][0].__setitem__("betas", [0.9]),
    "extra setting": lambda o: o[0]["param_groups"][0].__setitem__("zzz", 1),
    "other params": lambda o: o[0]["param_groups"][0].__setitem__("params", [99]),
    "state of unknown param": lambda o: o[0]["state"].__setitem__("99", {}),
    "state key not a number": lambda o: o[0]["state"].__setitem__("x", {}),
    "state not an object": lambda o: o[0]["state"].__setitem__("0", 3),
    "tensor missing": lambda o: o[0]["state"]["0"].__setitem__("exp_avg", {"tensor": "nowhere"}),
    "tensor of another shape": lambda o: o[0]["state"]["0"].__setitem__("exp_avg", {"tensor": o[0]["state"]["1"]["exp_avg"]["tensor"]}),
    "tensor name not a string": lambda o: o[0]["state"]["0"].__setitem__("exp_avg", {"tensor": 5}),
    "step a string": lambda o: o[0]["state"]["0"].__setitem__("step", "x"),
    "an entry removed": lambda o: o[0]["state"]["0"].pop("exp_avg"),
    "a unicode digit": lambda o: o[0]["state"].__setitem__("²", {}),
    "an integer tensor": lambda o: o[0]["state"]["0"].__setitem__("exp_avg", {"tensor": "ints"}),
}


@pytest.mark.parametrize("edit", sorted(OPTIMIZER_EDITS))
def test_optimizer_state_edits_are_refused(tmp_path, pristine, edit):
    tensors, meta = pristine
    first = json.loads(meta["optimizers"])[0]["state"]["0"]["exp_avg"]["tensor"]
    tensors = {**tensors, "ints": tensors[first].long()}
    meta = {**meta, "optimizers": json.dumps(_optimizer(meta, OPTIMIZER_EDITS[edit]))}
    assert _outcome(_write(tmp_path / "opt.safetensors", tensors, meta), resume=True) == "refused"


@pytest.mark.parametrize("key, value", [("step_size", 0), ("gamma", "x"), ("last_epoch", -5), ("last_epoch", 1.5),
                                        ("_last_lr", []), ("base_lrs", [5.0]), ("extra", 1), ("_step_count", MISSING)])
def test_scheduler_state_edits_are_refused(tmp_path, pristine, key, value):
    tensors, meta = pristine
    plain = json.loads(meta["schedulers"])
    if value is MISSING:
        plain[0].pop(key)
    else:
        plain[0][key] = value
    meta = {**meta, "schedulers": json.dumps(plain)}
    assert _outcome(_write(tmp_path / "sched.safetensors", tensors, meta), resume=True) == "refused"


def test_the_pristine_checkpoint_resumes(tmp_path, pristine):
    assert _outcome(_write(tmp_path / "ok.safetensors", *pristine), resume=True) == "loaded"


def test_edited_metadata_fails_the_checksum(tmp_path, pristine):
    tensors, meta = pristine
    for key, value in [("config", meta["config"].replace('"lr": 0.001', '"lr": 0.002')), ("train_state", "{}"),
                       ("optimizers", "[]"), ("schedulers", "[]"), ("extra", "1")]:
        path = _write(tmp_path / "edited.safetensors", tensors, {**meta, key: value}, sign=False)
        assert meta.get(key) != value
        with pytest.raises(CheckpointError, match="checksum mismatch, its tensors or metadata were altered"):
            Checkpoint(path)


def test_legacy_checkpoints_with_a_tensor_only_checksum_still_load(tmp_path, pristine):
    tensors, meta = pristine
    legacy = {**meta, "format": LEGACY_FORMAT, "checksum": checksum(tensors)}
    path = _write(tmp_path / "legacy.safetensors", tensors, legacy, sign=False)
    assert _outcome(path, resume=True) == "loaded"
    bad = {**legacy, "config": json.dumps(_set(json.loads(meta["config"]), "backbone_config.hidden", -1))}
    with pytest.raises(CheckpointError, match="backbone_config.hidden.*integer >= 0.*got -1"):
        Checkpoint(_write(tmp_path / "legacy.safetensors", tensors, bad, sign=False)).build_model()
    tensors = {**tensors, next(iter(tensors)): next(iter(tensors.values())) + 1}
    with pytest.raises(CheckpointError, match="checksum mismatch, its tensors were"):
        Checkpoint(_write(tmp_path / "legacy.safetensors", tensors, legacy, sign=False))


NAMED = [  # (field, value, what the one line says)
    ("config", MISSING, "metadata field 'config' is missing"),
    ("config", "{not json", "metadata field 'config' is not JSON"),
    ("config", "[]", "metadata field 'config': expected a JSON object, got list"),
    ("config.backbone", MISSING, "config field 'backbone' is missing"),
    ("config.backbone", "nonexistent", "config field 'backbone': .*nonexistent"),
    ("config.backbone", 3, "config field 'backbone': expected a non-empty string, got 3"),
    ("config.pose_encoder.kind", "gru", "config field 'pose_encoder.kind': expected one of transformer"),
    ("config.pose_encoder.heads", 3, "pose_encoder.*not divisible"),
    ("config.skeleton", "nope", "config field 'skeleton': unknown skeleton 'nope'"),
    ("config.skeleton", None, "config field 'skeleton'"),
    ("config.pose", "4d", "config field 'pose': expected one of none, 2d, 3d"),
    ("config.backbone_config.hidden", -1, "config field 'backbone_config.hidden': expected an integer >= 0"),
    ("config.backbone_config.hidden", 10**6, "backbone_config.hidden.*<= 4096"),
    ("config.backbone_config.hidden", 4096, "larger than the weights it stores"),
    ("config.backbone_config.wide", 1, "vanilla_lstm has no setting 'wide'"),
    ("config.pose_encoder.layers", 3000, "larger than the weights it stores"),
    ("config.obs_len", 10**9, "config field 'obs_len': expected an integer >= 0 and <= 10000"),
    ("config.lr_step", 0, "config field 'lr_step'"),
    ("config.joints", ["no_such_joint"], "config field 'joints'"),
]


@pytest.mark.parametrize("field, value, words", NAMED, ids=[f"{f}={v if v is not MISSING else 'missing'}"[:40]
                                                             for f, v, _ in NAMED])
def test_the_issues_cases_are_one_line_naming_the_field(tmp_path, pristine, field, value, words):
    path = _doctor(tmp_path, pristine, field, value)
    with pytest.raises(CheckpointError, match=words) as err:
        Checkpoint(path).build_model()
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("command", ["evaluate", "predict"])
@pytest.mark.parametrize("field, value, words", NAMED[::3])
def test_evaluate_and_predict_exit_2_with_one_line(tmp_path, pristine, command, field, value, words):
    import re

    from typer.testing import CliRunner

    from socialpose_core.cli import app

    path = _doctor(tmp_path, pristine, field, value)
    result = CliRunner().invoke(app, [command, "--checkpoint", str(path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and re.search(words, lines[0]), result.output


def test_the_predictor_refuses_with_one_line(tmp_path, pristine):
    from socialpose_core.predictor import Predictor

    with pytest.raises(CheckpointError, match="backbone_config.hidden"):
        Predictor.from_checkpoint(_doctor(tmp_path, pristine, "config.backbone_config.hidden", -1))
    with pytest.raises(CheckpointError, match="frame rate"):
        Predictor.from_checkpoint(_doctor(tmp_path, pristine, "config.fps", 0), fps=math.inf)


JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
                    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
                    max_leaves=6)


def _group_settings(meta) -> list[str]:
    return [f"optimizers.{k}" for k in json.loads(meta["optimizers"])[0]["param_groups"][0]]


# SOCIALPOSE_HOSTILE_EXAMPLES=2000 for a longer run; the default keeps the suite fast
@settings(max_examples=int(os.environ.get("SOCIALPOSE_HOSTILE_EXAMPLES", 40)), derandomize=True, deadline=None,
          suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_random_values_in_random_fields(tmp_path_factory, pristine, data):
    tensors, meta = pristine
    fields = ([f"config.{f}" for f in _config_fields()] + _group_settings(meta) + ["optimizers", "schedulers", "train_state"]
              + [f"train_state.{k}" for k in ("epoch", "batch", "step", "best_val", "validated_at", "history")]
              + [f"schedulers.{k}" for k in json.loads(meta["schedulers"])[0]])
    edits = data.draw(st.lists(st.tuples(st.sampled_from(fields), JSON | st.just(MISSING)), min_size=1, max_size=3))
    meta = dict(meta)
    for field, value in edits:
        try:
            meta = _edited(meta, field, value)
        except (TypeError, KeyError, IndexError, AttributeError):  # an earlier edit replaced the structure
            continue
    _outcome(_write(tmp_path_factory.mktemp("random") / "random.safetensors", tensors, meta), resume=True)


def _edited(meta: dict, field: str, value) -> dict:
    meta = dict(meta)
    head, _, rest = field.partition(".")
    if not rest:
        meta[head] = json.dumps(None if value is MISSING else value)
    elif head in ("optimizers", "schedulers"):  # a setting of the first parameter group / scheduler
        plain = json.loads(meta[head])
        target = plain[0]["param_groups"][0] if head == "optimizers" else plain[0]
        target.pop(rest, None) if value is MISSING else target.__setitem__(rest, value)
        meta[head] = json.dumps(plain)
    else:
        meta[head] = json.dumps(_set(json.loads(meta[head]), rest, value))
    return meta


def _backbones():
    from socialpose_core.plugins import get_manager

    return sorted(get_manager().backbones)


@pytest.mark.parametrize("backbone", _backbones())
def test_every_backbones_own_checkpoints_pass_the_checks(tmp_path, backbone):
    """The bounds refuse no real model: each backbone's smoke checkpoint loads, and at its full size
    (built on the meta device, as the checkpoint's probe) every integer setting lies within the
    bound its weights give."""
    from socialpose_core.engine.checkpoint import save_checkpoint
    from socialpose_core.engine.checkpoint_checks import shapes_only
    from socialpose_core.engine.config import check_components, resolve_config
    from socialpose_core.plugins import get_manager

    for pose in ("none", "3d"):
        config = smoke_config(backbone, pose)
        path = tmp_path / f"{pose}.safetensors"
        save_checkpoint(path, make_model(config), config=config.to_dict(), train_state={})
        assert Checkpoint(path).build_model()[0] == config
        full = attrs.evolve(resolve_config(get_manager().backbone(backbone), pose=pose, budget="paper"),
                            obs_len=9, pred_len=12, skeleton=config.skeleton)
        with shapes_only():
            shapes = [t.shape for t in make_model(full).state_dict().values() if t.numel()]
        check_components(full, trained=True, max_width=max([max(s) for s in shapes] + [4096]))


def test_a_warm_start_from_a_crafted_checkpoint_is_refused(tmp_path, weights_only):
    source = _doctor(tmp_path, weights_only, "config.backbone_config.hidden", 4096)
    config = attrs.evolve(smoke_config("vanilla_lstm", "3d"), init_from=str(source))
    data = random_scenes(8, seed=1)
    with pytest.raises(CheckpointError, match="larger than the weights it stores"):
        train(config, {"train": data, "val": data, "test": data}, tmp_path / "warm")
