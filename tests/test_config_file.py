"""--config FILE.toml and --print-config for run, train and experiment: flags override the file,
the printed TOML reads back to the same run, and a bad file is one line."""

from __future__ import annotations

import json

import pytest
import typer
from typer.testing import CliRunner

from installed_apps import tomllib
from socialpose_core.cli import app

SMOKE_DATA = ["--data-opt", "train=24", "--data-opt", "val=8", "--data-opt", "test=8"]


def invoke(*args, command_app=app):
    return CliRunner().invoke(command_app, [str(a) for a in args])


def printed(*args, command_app=app) -> dict:
    result = invoke(*args, "--print-config", command_app=command_app)
    assert result.exit_code == 0, result.output
    return tomllib.loads(result.output)


@pytest.fixture
def experiment_app():
    from socialpose_experiments import plugin

    experiment = typer.Typer()
    plugin.register_commands(app=experiment)
    experiment.command("other")(lambda: None)
    return experiment


def test_the_file_sets_options_and_flags_override_it(tmp_path):
    config = tmp_path / "c.toml"
    config.write_text('budget = "tiny"\nmax-steps = 3\nlr = 0.01\nresume = true\n[data_opt]\ntrain = 48\nval = 16\n')
    values = printed("train", "--config", config, "--budget", "smoke", "--data-opt", "train=40")
    assert values["budget"] == "smoke" and values["max_steps"] == 3 and values["lr"] == 0.01
    assert values["resume"] is True and values["pose"] == "none" and values["plugin"] == "vanilla_lstm"
    assert values["data_opt"] == {"train": "40", "val": "16"}  # per key: the flag's train, the file's val
    assert "config" not in values and "print_config" not in values and "epochs" not in values  # None: left out
    assert printed("run", "--config", config)["pose"] == "3d"  # the command's own default where the file is silent


def test_print_config_reads_back_to_the_same_options(tmp_path):
    first = invoke("run", "--budget", "smoke", "--seed", "3", "--joints", "arms_legs", "--out", tmp_path / "o",
                   "--name", 'a "quoted" name', *SMOKE_DATA, "--print-config")
    assert first.exit_code == 0, first.output
    config = tmp_path / "c.toml"
    config.write_text(first.output)
    again = invoke("run", "--config", config, "--print-config")
    assert again.exit_code == 0 and again.output == first.output
    assert tomllib.loads(first.output)["name"] == 'a "quoted" name'


def test_a_run_from_the_printed_config_equals_the_run_from_flags(tmp_path):
    args = ["--budget", "smoke", "--seed", "1", "--out", tmp_path, *SMOKE_DATA]
    config = tmp_path / "c.toml"
    config.write_text(invoke("train", *args, "--name", "from-file", "--print-config").output)
    assert invoke("train", *args, "--name", "from-flags").exit_code == 0
    result = invoke("train", "--config", config)
    assert result.exit_code == 0, result.output
    read = lambda name: json.loads((tmp_path / name / "config.json").read_text())  # noqa: E731
    assert read("from-file") == read("from-flags")
    metrics = [json.loads((tmp_path / n / "metrics.json").read_text()) for n in ("from-file", "from-flags")]
    assert metrics[0] == metrics[1]


def test_experiment_reads_its_options_and_arguments_from_the_file(tmp_path, experiment_app):
    config = tmp_path / "e.toml"
    config.write_text('name = "jrdb"\nbudget = "smoke"\nretrain = true\n[opt]\nmodes = 5\n[data_opt]\ntest = 8\n')
    values = printed("experiment", "--config", config, "--opt", "scenes=2", command_app=experiment_app)
    assert values["name"] == "jrdb" and values["budget"] == "smoke" and values["retrain"] is True
    assert values["opt"] == {"modes": "5", "scenes": "2"} and values["data_opt"] == {"test": "8"}
    assert printed("experiment", "cost", "--config", config, command_app=experiment_app)["name"] == "cost"


@pytest.mark.parametrize("text, message", [
    ('budget = "smoke"\nbugdet = "tiny"\n', "unknown key 'bugdet'; train accepts: batch_size, budget,"),
    ("[pose_encoder]\nkind = 'lstm'\n", "pose_encoder must be a single value, not a dict"),
    ("epochs = 'many'\n", "epochs = 'many': "),
    ("budget = \n", "not valid TOML: "),
    ("data_opt = 3\n", "data_opt must be a table of key = value"),
    ("data = [1, 2]\n", "data must be a string or a non-empty list of strings"),
])
def test_a_bad_file_is_one_line_naming_the_key(text, message, tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text(text)
    result = CliRunner().invoke(app, ["train", "--config", str(config)])
    lines = result.output.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1, result.output
    assert lines[0].startswith(f"error: --config {config}: ") and message in lines[0], lines[0]


def test_a_missing_file_is_one_line(tmp_path):
    result = invoke("train", "--config", tmp_path / "none.toml")
    assert result.exit_code == 2 and result.output.strip().splitlines() == [
        f"error: --config {tmp_path / 'none.toml'}: cannot read it (No such file or directory)"]


def test_nproc_ranks_get_the_file_and_the_flags_but_not_print_config(tmp_path, monkeypatch):
    from socialpose_core.engine import distributed

    launched = []
    monkeypatch.setattr(distributed, "launch", lambda argv, nproc: launched.append((argv, nproc)) or 0)
    config = tmp_path / "c.toml"
    config.write_text('budget = "smoke"\n[data_opt]\ntrain = 24\n')
    result = invoke("train", "--config", config, "--nproc", "2", "--data-opt", "val=8")
    assert result.exit_code == 0, result.output
    [(argv, nproc)] = launched
    assert nproc == 2 and argv[0] == "train" and argv[argv.index("--config") + 1] == str(config)
    assert argv[argv.index("--budget") + 1] == "smoke" and "--print-config" not in argv and "--nproc" not in argv
    assert [argv[i + 1] for i, a in enumerate(argv) if a == "--data-opt"] == ["val=8"]  # the file adds train=24
