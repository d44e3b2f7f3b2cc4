"""Several --data in one run: training on the union, each test split scored alone, protocol and
skeleton mismatches refused in one line, and the config / evaluate / resume round trips."""

from __future__ import annotations

import json

import attrs
import pytest
from typer.testing import CliRunner

from installed_apps import tomllib
from socialpose_core.cli import app
from socialpose_core.datasets import DataError, DatasetSpec, load_dataset, options_per_dataset
from socialpose_core.hookspecs import hookimpl
from socialpose_core.testing import assert_close_metrics

SIZES = ["--data-opt", "train=24", "--data-opt", "val=8", "--data-opt", "test=8"]
TWO = ["--data", "synthetic", "--data", "synthetic", *SIZES, "--data-opt", "2.seed=5", "--data-opt", "2.test=6"]


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def one_error_line(result) -> str:
    lines = result.output.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1 and "Traceback" not in result.output, result.output
    return lines[0]


@pytest.fixture(scope="module")
def union_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("multi")
    result = invoke("run", "--budget", "smoke", "--pose", "3d", *TWO, "--out", root, "--name", "u")
    assert result.exit_code == 0, result.output
    assert "each test split alone" in result.output and "union" in result.output, result.output
    return root / "u"


@pytest.mark.parametrize("model", ["baseline", "pose"])
def test_each_test_split_scores_as_it_would_alone(union_run, tmp_path, model):
    metrics = json.loads((union_run / "metrics.json").read_text())[model]
    parts = metrics["datasets"]
    assert list(parts) == ["synthetic #1", "synthetic #2"]
    assert [parts[p]["count"] for p in parts] == [8, 6] and metrics["count"] == 14  # the union: both test splits
    alone = {"synthetic #1": SIZES, "synthetic #2": [*SIZES, "--data-opt", "seed=5", "--data-opt", "test=6"]}
    for label, options in alone.items():
        out = tmp_path / "alone.json"
        result = invoke("evaluate", "--checkpoint", union_run / model, "--data", "synthetic", *options, "--out", out)
        assert result.exit_code == 0, result.output
        assert_close_metrics(json.loads(out.read_text()), parts[label])
    assert parts["synthetic #1"]["overall"]["ade"] != parts["synthetic #2"]["overall"]["ade"]  # two data sets
    report = (union_run / "report.md").read_text()
    assert "## Per dataset" in report and "| synthetic #2 | 6 |" in report and "| union | 14 |" in report
    assert "| dataset | scenes | ADE (trajectory only) | ADE (+ 3D pose) | FDE (trajectory only) |" in report


@pytest.mark.parametrize("model", ["baseline", "pose"])
def test_config_records_every_dataset_and_evaluate_reproduces_metrics(union_run, tmp_path, model):
    config = json.loads((union_run / "config.json").read_text())[model]
    assert config["data"] == "synthetic + synthetic"
    assert config["data_options"] == {"train": "24", "val": "8", "test": "8", "2.seed": "5", "2.test": "6"}
    out = tmp_path / "again.json"
    result = invoke("evaluate", "--checkpoint", union_run / model, "--out", out)
    assert result.exit_code == 0, result.output
    assert_close_metrics(json.loads(out.read_text()), json.loads((union_run / "metrics.json").read_text())[model])


def test_resume_continues_the_union_run(union_run):
    before = json.loads((union_run / "metrics.json").read_text())
    result = invoke("run", "--budget", "smoke", "--pose", "3d", *TWO, "--out", union_run.parent, "--name", "u",
                    "--resume")
    assert result.exit_code == 0, result.output
    assert_close_metrics(json.loads((union_run / "metrics.json").read_text()), before)
    other = invoke("run", "--budget", "smoke", "--pose", "3d", *TWO, "--data-opt", "2.seed=6",
                   "--out", union_run.parent, "--name", "u", "--resume")
    assert "a different configuration" in one_error_line(other) and "2.seed" in other.output


def test_different_protocols_are_refused_in_one_line():
    line = one_error_line(invoke("train", "--budget", "smoke", "--data", "synthetic", "--data", "synthetic",
                                 *SIZES, "--data-opt", "2.units=px"))
    assert "--data synthetic #1 (9 + 12 steps at 2.5 fps, m) and --data synthetic #2 (9 + 12 steps at 2.5 fps, px)" \
        in line and "different protocols" in line and "obs, pred and fps" in line


class _OtherSkeleton:
    """A dataset of the synthetic scenes whose 3D pose claims another skeleton."""

    @hookimpl
    def register_datasets(self, register):
        def load(path, options):
            data = load_dataset("synthetic", options)
            for split in (data.train, data.val, data.test):
                for scene in split:
                    scene.meta = attrs.evolve(scene.meta, skeleton3d="other_skeleton")
            return data

        from socialpose_core.plugins import get_manager

        spec = get_manager().datasets["synthetic"]
        register(DatasetSpec(name="other_skeleton", load=load, protocol=spec.protocol, needs_path=False,
                             options=spec.options, pose=spec.pose))


@pytest.fixture
def other_skeleton():
    from socialpose_core.plugins import get_manager

    manager = get_manager()
    manager.register(_OtherSkeleton(), name="other-skeleton-test")
    yield
    manager.unregister("other-skeleton-test")


def test_different_skeletons_are_refused_under_pose_but_not_without(other_skeleton, tmp_path):
    two = ["--budget", "smoke", "--data", "synthetic", "--data", "other_skeleton", *SIZES, "--out", tmp_path]
    line = one_error_line(invoke("train", *two, "--pose", "3d"))
    assert "--pose 3d: --data synthetic has skeleton" in line and "--data other_skeleton has 'other_skeleton'" in line
    assert "--pose none" in line
    assert invoke("train", *two, "--pose", "none", "--max-steps", "1").exit_code == 0


def test_options_reach_their_dataset():
    specs = ["synthetic", "eth_ucy:/x", "synthetic"]
    got = options_per_dataset(specs, {"1.seed": "3", "synthetic.units": "px", "eth_ucy.obs": "9", "1.units": "m",
                                      "seed": "1", "mix": "balanced"})  # the most specific wins, in any order
    assert got == [{"seed": "3", "units": "m"}, {"seed": "1", "obs": "9"}, {"seed": "1", "units": "px"}]
    with pytest.raises(DataError, match="there are 3 --data"):
        options_per_dataset(specs, {"4.seed": "1"})
    with pytest.raises(DataError, match=r"--data-opt units=px: eth_ucy does not take this option; .* N.units=\.\.\."):
        options_per_dataset(specs, {"units": "px"}, {"synthetic": {"units"}, "eth_ucy": {"obs"}})


def test_the_balanced_rule_gives_every_dataset_as_many_training_scenes():
    from socialpose_core.engine.config import TrainConfig
    from socialpose_core.engine.trainer import split_scenes

    options = {"train": "12", "val": "4", "test": "4", "2.train": "5"}
    config = TrainConfig(backbone="vanilla_lstm")
    concat = split_scenes(config, load_dataset("synthetic + synthetic", options))
    balanced = split_scenes(config, load_dataset("synthetic + synthetic", {**options, "mix": "balanced"}))
    assert len(concat["train"]) == 17 and len(balanced["train"]) == 24
    second = balanced["by_dataset"]["synthetic #2"]["train"]
    assert balanced["train"][12:] == second + second + second[:2]
    ids = lambda scenes: [s.meta.scene_id for s in scenes]  # noqa: E731
    assert ids(balanced["val"]) == ids(concat["val"]) and ids(balanced["test"]) == ids(concat["test"])
    with pytest.raises(DataError, match="mix=mixed: expected concat or balanced"):
        load_dataset("synthetic + synthetic", {"mix": "mixed"})


def test_a_config_file_takes_the_list_and_flags_replace_it(tmp_path):
    config = tmp_path / "c.toml"
    config.write_text('data = ["synthetic", "synthetic"]\nbudget = "smoke"\n[data_opt]\ntest = 8\n2.seed = 5\n')
    values = tomllib.loads(invoke("train", "--config", config, "--print-config").output)
    assert values["data"] == ["synthetic", "synthetic"] and values["data_opt"] == {"test": "8", "2.seed": "5"}
    again = tmp_path / "again.toml"
    again.write_text(invoke("train", "--config", config, "--print-config").output)
    assert tomllib.loads(invoke("train", "--config", again, "--print-config").output) == values
    flags = tomllib.loads(invoke("train", "--config", config, "--data", "synthetic", "--print-config").output)
    assert flags["data"] == "synthetic"
    assert tomllib.loads(invoke("train", "--print-config").output)["data"] == "synthetic"  # one dataset: as before
    config.write_text("data = 3\n")
    assert "data must be a string or a non-empty list of strings" in one_error_line(invoke("train", "--config", config))


def test_a_reader_option_resamples_to_one_protocol_and_a_poseless_part_makes_the_run_trajectory_only(tmp_path):
    table = tmp_path / "table.csv"
    rows = ["frame,id,x,y"] + [f"{frame},{agent},{0.04 * frame + agent},{agent * 1.5 + 0.001 * frame}"
                               for agent in range(3) for frame in range(0, 2000, 10)]
    table.write_text("\n".join(rows) + "\n")
    two = ["run", "--budget", "smoke", "--data", "synthetic", "--data", f"csv:{table}", "--out", tmp_path / "runs",
           "--data-opt", "synthetic.train=24", "--data-opt", "synthetic.val=8", "--data-opt", "synthetic.test=8"]
    line = one_error_line(invoke(*two))
    assert "(9 + 12 steps at 2.5 fps, m) and --data csv:" in line and "(8 + 12 steps at 2.5 fps, m)" in line
    result = invoke(*two, "--data-opt", "2.obs=9", "--max-steps", "1")
    assert result.exit_code == 0, result.output
    said = "".join(result.output.split())  # rich wraps long lines, at a space or inside a long path
    assert "".join(f"csv:{table} has no 3d pose: training the trajectory-only model alone".split()) in said
