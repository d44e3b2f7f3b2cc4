"""The model zoo (plugins/zoo, docs/zoo.md): an entry built from a smoke-trained run into a tmp
folder, found through SOCIALPOSE_ZOO_PATH, used as zoo:NAME by predict, evaluate, the Predictor and
`socialpose zoo`. The zoo distribution must be installed (requirements-dev.txt: -e plugins/zoo)."""

import json
from importlib import metadata

import inprocess_cli as inprocess
import numpy as np
import pytest
import typer
from safetensors import safe_open
from typer.testing import CliRunner

from socialpose_core.cli import app
from socialpose_core.engine.checkpoint import CheckpointError, resolve_checkpoint_path
from socialpose_core.predictor import Predictor

try:
    metadata.distribution("socialpose-zoo")
except metadata.PackageNotFoundError:
    pytest.fail("the socialpose-zoo distribution is not installed: pip install -e plugins/zoo", pytrace=False)

from socialpose_zoo import build as zoo_build  # noqa: E402
from socialpose_zoo.entries import SHIPPED, ZOO_PATH_ENV, ZooError, entries  # noqa: E402

NAME = "vanilla_lstm-3d-synthetic"
DATA_OPT = {"train": "40", "val": "16", "test": "16"}
COMMAND = "socialpose train --plugin vanilla_lstm --pose 3d --budget smoke"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A smoke-trained 3D-pose vanilla LSTM run folder (budget smoke: not converged)."""
    from socialpose_core.engine.run import compare

    root = tmp_path_factory.mktemp("zoo-run")
    return compare("vanilla_lstm", pose="3d", data="synthetic", data_options=DATA_OPT, budget="smoke", root=root,
                   name="r", baseline=False, say=lambda _: None).folder


@pytest.fixture(scope="module")
def zoo(run, tmp_path_factory):
    folder = tmp_path_factory.mktemp("zoo")
    zoo_build.build_entry(run / "pose", NAME, zoo_dir=folder, command=COMMAND, allow_unconverged=True)
    return folder


@pytest.fixture
def on_path(zoo, monkeypatch):
    monkeypatch.setenv(ZOO_PATH_ENV, str(zoo))
    return zoo


def test_an_unconverged_model_is_refused_without_the_flag(run, tmp_path):
    with pytest.raises(ZooError, match="budget 'smoke', not 'converge'.*--allow-unconverged"):
        zoo_build.build_entry(run / "pose", NAME, zoo_dir=tmp_path, command=COMMAND)
    from socialpose_zoo.command import build

    script = typer.Typer(add_completion=False)  # what `python -m socialpose_zoo.build` runs (typer.run), here
    script.command()(build)
    args = [str(run / "pose"), "--name", NAME, "--command", COMMAND, "--zoo-dir", str(tmp_path)]
    done = CliRunner().invoke(script, args)
    assert done.exit_code == 2 and done.stderr.startswith("error: ") and "--allow-unconverged" in done.stderr
    assert not list(tmp_path.iterdir())


def test_the_entry_keeps_the_weights_and_the_record_of_the_run(run, zoo):
    from socialpose_core.engine.code_digest import training_code_digest

    meta = json.loads((zoo / f"{NAME}.json").read_text())
    assert (meta["backbone"], meta["pose"], meta["data"]["name"]) == ("vanilla_lstm", "3d", "synthetic")
    assert meta["training"]["command"] == COMMAND and meta["training"]["converged"] is False
    assert meta["training"]["budget"] == "smoke" and meta["training"]["steps"] > 0
    assert meta["code_digest"] == training_code_digest("vanilla_lstm") and meta["commit"]
    trained_by = json.loads((run / "training.json").read_text())["pose"]
    assert (meta["commit"], meta["code_digest"]) == (trained_by["commit"], trained_by["code_digest"])
    assert meta["licence"] == "MIT"
    run_metrics = json.loads((run / "metrics.json").read_text())["pose"]
    assert meta["test_metrics"]["ade"] == run_metrics["overall"]["ade"]
    assert meta["test_metrics"]["scenes"] == run_metrics["count"]
    assert json.loads((zoo / "manifest.json").read_text())["entries"] == {
        NAME: {"metadata": f"{NAME}.json", "weights": f"{NAME}.safetensors"}}
    weights = zoo / f"{NAME}.safetensors"
    with safe_open(str(weights), framework="pt") as f:
        assert all(k.startswith("model/") for k in f.keys())  # no optimiser state
        assert json.loads(f.metadata()["train_state"]) == {}
    best = run / "pose" / "checkpoints" / "best.safetensors"
    assert weights.stat().st_size < best.stat().st_size and weights.stat().st_size < zoo_build.MAX_ENTRY_BYTES
    assert not [p for p in zoo.iterdir() if p.name.startswith(".")]  # no staging or temporary file left


def test_a_bandai_model_carries_its_licence_and_attribution():
    licence, attribution = zoo_build.data_licence("bvh:/data/bandai-motion-2-train/", None, None)
    assert licence == "CC-BY-NC-4.0" and "Bandai Namco Research Inc." in attribution
    with pytest.raises(ZooError, match="--licence"):
        zoo_build.data_licence("eth_ucy:/data/eth-ucy", None, None)


def test_zoo_name_resolves_to_the_verified_weights(on_path):
    assert resolve_checkpoint_path(f"zoo:{NAME}") == on_path / f"{NAME}.safetensors"
    with pytest.raises(CheckpointError, match=f"zoo:nope: no such model in the zoo \\(it holds [^)]*{NAME}"):
        resolve_checkpoint_path("zoo:nope")
    with pytest.raises(CheckpointError, match="entry name"):
        resolve_checkpoint_path("zoo:../etc")


def test_from_pretrained_predicts_as_the_trained_run(run, on_path):
    from socialpose_core.datasets import load_dataset
    from socialpose_core.engine.trainer import split_scenes

    pretrained = Predictor.from_pretrained(NAME)
    trained = Predictor.from_checkpoint(run / "pose")
    assert pretrained.name == NAME and pretrained.protocol == trained.protocol
    scenes = split_scenes(pretrained.config, load_dataset("synthetic", DATA_OPT))["test"][:3]
    for a, b in zip(pretrained.predict_many(scenes), trained.predict_many(scenes)):
        assert a.valid.any()
        np.testing.assert_array_equal(a.traj, b.traj)


def test_evaluate_and_predict_take_a_zoo_checkpoint(run, on_path, tmp_path):
    runner = CliRunner()
    result = runner.invoke(app, ["evaluate", "--checkpoint", f"zoo:{NAME}", "--device", "cpu"])
    assert result.exit_code == 0, result.output
    metrics = json.loads(result.output[result.output.index("{"):])
    expected = json.loads((run / "metrics.json").read_text())["pose"]
    assert metrics["overall"]["ade"] == pytest.approx(expected["overall"]["ade"], rel=1e-6)
    out = tmp_path / "p.ndjson"
    result = runner.invoke(app, ["predict", "--checkpoint", f"zoo:{NAME}", "--out", str(out), "--device", "cpu"])
    assert result.exit_code == 0, result.output
    assert len(out.read_text().splitlines()) == expected["count"]


def test_altered_weights_are_refused(zoo, tmp_path, monkeypatch):
    copy = tmp_path / "zoo"
    copy.mkdir()
    for p in zoo.iterdir():
        (copy / p.name).write_bytes(p.read_bytes())
    weights = copy / f"{NAME}.safetensors"
    data = bytearray(weights.read_bytes())
    data[-1] ^= 1
    weights.write_bytes(bytes(data))
    monkeypatch.setenv(ZOO_PATH_ENV, str(copy))
    with pytest.raises(ZooError, match="not the file its metadata describes"):
        Predictor.from_pretrained(NAME)


def test_the_list_marks_stale_and_unconverged_entries(zoo, tmp_path, monkeypatch):
    from socialpose_zoo.command import list_rows

    monkeypatch.setenv(ZOO_PATH_ENV, str(zoo))
    header, *rows = list_rows()
    (row,) = [r for r in rows if r[0] == NAME]  # beside the shipped entries
    assert header[:4] == ["name", "backbone", "pose", "data"]
    assert row[:4] == [NAME, "vanilla_lstm", "3d", "synthetic"] and row[-1] == "current, unconverged"
    copy = tmp_path / "zoo"
    copy.mkdir()
    for p in zoo.iterdir():
        (copy / p.name).write_bytes(p.read_bytes())
    meta = json.loads((copy / f"{NAME}.json").read_text())
    meta["code_digest"] = "000000000000"
    (copy / f"{NAME}.json").write_text(json.dumps(meta))
    monkeypatch.setenv(ZOO_PATH_ENV, str(copy))
    assert [r for r in list_rows()[1:] if r[0] == NAME][0][-1] == "stale, unconverged"


def test_the_zoo_command_comes_from_the_plugin(on_path):
    # registered through register_commands, as any plugin's commands are (inprocess_cli: as main() does)
    listed = inprocess.socialpose("zoo", env={ZOO_PATH_ENV: str(on_path)})
    assert listed.returncode == 0, listed.stderr
    assert NAME in listed.stdout and "unconverged" in listed.stdout


def zoo_cli(*args):
    from socialpose_zoo.command import zoo_app

    root = typer.Typer()
    root.add_typer(zoo_app, name="zoo")
    result = CliRunner().invoke(root, ["zoo", *args])
    return result.exit_code, result.output


def test_show_prints_the_metadata_and_names_a_missing_entry(on_path):
    code, out = zoo_cli("show", NAME)
    assert code == 0 and json.loads(out)["training"]["command"] == COMMAND
    code, out = zoo_cli("show", "nope")
    assert code == 2 and "error: zoo:nope: no such model" in out


def test_the_builder_command_and_its_size_cap(run, tmp_path):
    args = ["build", str(run / "pose"), "--name", "a", "--command", COMMAND, "--zoo-dir", str(tmp_path),
            "--allow-unconverged"]
    code, out = zoo_cli(*args)
    assert code == 0, out
    assert list(entries([tmp_path])) == ["a"]
    code, out = zoo_cli(*args)
    assert code == 2 and "--replace" in out
    size = (tmp_path / "a.safetensors").stat().st_size
    with pytest.raises(ZooError, match="a zoo wheel may carry"):
        zoo_build.build_entry(run / "pose", "b", zoo_dir=tmp_path, command=COMMAND, allow_unconverged=True,
                              max_zoo_bytes=size + size // 2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "a.safetensors", "manifest.json"]


def test_shipped_entries_are_converged_verified_and_fit_a_wheel():
    shipped = entries([SHIPPED])
    for entry in shipped.values():
        assert entry.converged and entry.get("licence") and entry.get("attribution")
        entry.verified_weights()
    assert sum(e["weights"]["bytes"] for e in shipped.values()) <= zoo_build.MAX_ZOO_BYTES
    assert {p.stem for p in SHIPPED.glob("*.safetensors")} == set(shipped)  # no file the manifest does not list
