"""benchmarks/rows.py: the resumable result rows every benchmark table is written from, and where
each row was measured."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import rows  # noqa: E402


@pytest.fixture
def results_here(tmp_path, monkeypatch):
    """A scratch git repository holding one code file, with benchmarks/ in it."""
    for name, value in (("NAME", "t"), ("EMAIL", "t@example.org")):
        monkeypatch.setenv(f"GIT_AUTHOR_{name}", value)
        monkeypatch.setenv(f"GIT_COMMITTER_{name}", value)
    monkeypatch.setattr(rows, "REPO", tmp_path)
    monkeypatch.setattr(rows, "HERE", tmp_path / "benchmarks")
    (tmp_path / "socialpose_core").mkdir()
    (tmp_path / "socialpose_core" / "model.py").write_text("x = 1\n")
    git(tmp_path, "init", "-q")
    commit(tmp_path, "first")
    return tmp_path


def git(repo, *args) -> str:
    return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True).stdout.strip()


def commit(repo, message) -> str:
    git(repo, "add", "-A")
    git(repo, "commit", "-q", "-m", message)
    return git(repo, "rev-parse", "HEAD")


def test_add_records_the_commit_the_dirty_code_files_and_the_machine(results_here):
    table = rows.Rows("t")
    table.add("clean", {"ade": 1.0})
    (results_here / "socialpose_core" / "model.py").write_text("x = 2\n")
    (results_here / "notes.txt").write_text("not code\n")
    table.add("dirty", {"ade": 2.0})
    stored = json.loads(table.path.read_text())
    assert stored["clean"]["commit"] == git(results_here, "rev-parse", "HEAD") == stored["dirty"]["commit"]
    assert stored["clean"]["dirty"] == [] and stored["dirty"]["dirty"] == ["socialpose_core/model.py"]
    assert stored["clean"]["threads"] == torch.get_num_threads()
    assert stored["clean"]["machine"] == {"cpu": rows.cpu_name(), "cores": rows.os.cpu_count(),
                                          "torch": torch.__version__, "python": rows.platform.python_version(),
                                          "gpu": stored["clean"]["machine"]["gpu"]}
    assert "code changed in 1 file(s): socialpose_core/model.py" in "\n".join(rows.provenance(stored))


def test_a_report_from_rows_of_two_commits_says_so_and_names_their_rows(results_here):
    first = git(results_here, "rev-parse", "HEAD")
    rows.Rows("t").add("a", {"ade": 1.0})
    (results_here / "socialpose_core" / "model.py").write_text("x = 2\n")
    second = commit(results_here, "second")
    table = rows.Rows("t")
    table.add("b", {"ade": 2.0})
    text = "\n".join(rows.report(table, lambda r: [f"| {k} |" for k in r]))
    assert "**2 different commits** (or code states)" in text
    assert f"- commit `{first[:10]}` (code as committed): a" in text
    assert f"- commit `{second[:10]}` (code as committed): b" in text
    one = "\n".join(rows.provenance({"b": table.rows["b"]}))
    assert one.startswith(f"Measured on: commit `{second[:10]}` (code as committed) (every row).")


def test_a_report_names_the_trained_rows_of_before_the_denormal_flush(results_here):
    table = rows.Rows("t")
    table.add("new", {"ade": 2.0, "steps": 10})
    table.add("untrained", {"ade": 3.0, "steps": 0})
    assert table.rows["new"]["denormals_flushed"] is True  # rows record it from now on
    assert "denormals" not in "\n".join(rows.provenance(table.rows))
    old = {k: v for k, v in table.rows["new"].items() if k != "denormals_flushed"}  # a row of before
    text = "\n".join(rows.provenance({**table.rows, "old": old}))
    assert "Trained before training flushed float denormals" in text and "): old; the other" in text
    assert "untrained" not in text.split("Trained before")[1]


def test_stale_rows_are_reported_apart_with_reason_and_commit(results_here):
    table = rows.Rows("t")
    table.add("keep", {"ade": 1.0})
    table.add("old", {"ade": 2.0})
    assert table.mark_stale("recipes changed", match=["old"]) == ["old"]
    text = "\n".join(rows.report(table, lambda r: ["| key |", *(f"| {k} |" for k in r)]))
    current, _, stale = text.partition("## Stale rows (1 of 2)")
    assert "| keep |" in current and "| old |" not in current
    sha = git(results_here, "rev-parse", "HEAD")[:10]
    assert f"- recipes changed; measured at `{sha}`: old" in stale and "| old |" in stale and "| keep |" not in stale
    assert "Stale" in rows.stale_banner(table.rows["old"]) and rows.stale_banner(table.rows["keep"]) is None


def test_the_stale_command_marks_matching_rows_once_and_keeps_earlier_reasons(results_here, capsys):
    table = rows.Rows("t")
    for key in ("synthetic/constant_velocity", "synthetic/vanilla_lstm", "bandai/vanilla_lstm"):
        table.add(key, {"ade": 1.0})
    rows.main(["stale", "t", "--match", "synthetic/*", "--exclude", "*/constant_velocity", "--reason", "recipes"])
    assert "1 row(s) marked stale" in capsys.readouterr().out
    rows.main(["stale", "t", "--reason", "recipes"])  # every row; the one marked already is left
    rows.main(["stale", "t", "--match", "synthetic/vanilla_lstm", "--reason", "slow path"])
    stored = json.loads(table.path.read_text())
    assert stored["synthetic/vanilla_lstm"]["stale"]["reason"] == "recipes; slow path"
    assert stored["bandai/vanilla_lstm"]["stale"]["reason"] == "recipes"
    assert stored["synthetic/vanilla_lstm"]["stale"]["measured_at"] == stored["synthetic/vanilla_lstm"]["commit"]
    assert stored["synthetic/vanilla_lstm"]["ade"] == 1.0  # the values stay


def test_fill_measures_a_stale_row_again_and_it_is_current_again(results_here):
    table = rows.Rows("t")
    table.add("a", {"ade": 1.0})
    table.add("b", {"ade": 2.0})
    table.mark_stale("recipes", match=["a"])
    measured = []
    table.fill([("a", (0.5,)), ("b", (9.0,))], lambda v: measured.append(v) or {"ade": v}, lambda _: None, minutes=10)
    assert measured == [0.5] and rows.Rows("t").current().keys() == {"a", "b"} and rows.Rows("t").rows["a"]["ade"] == 0.5


def test_backfill_finds_the_commit_that_first_stored_each_row_unchanged(results_here):
    path = results_here / "benchmarks" / "results" / "t.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"a": {"ade": 1.0}}))
    first = commit(results_here, "a")
    path.write_text(json.dumps({"a": {"ade": 1.0, "threads": 1}, "b": {"ade": 2.0}}))  # a: only its threads added
    second = commit(results_here, "b")
    path.write_text(json.dumps({"a": {"ade": 1.0, "threads": 1}, "b": {"ade": 2.0}, "c": {"ade": 3.0}}))
    assert sorted(rows.Rows("t").backfill()) == ["a", "b", "c"]
    stored = rows.Rows("t").rows
    assert (stored["a"]["commit"], stored["b"]["commit"], stored["c"]["commit"]) == (first, second, "unrecorded")
    assert "stored at this commit" in rows.commit_text(stored["a"]) and rows.Rows("t").backfill() == []


def test_rows_from_two_writers_are_merged(results_here):
    first, second = rows.Rows("t"), rows.Rows("t")
    first.add("a", {"ade": 1.0})
    second.add("b", {"ade": 2.0})
    again = rows.Rows("t")
    assert again.rows["a"]["ade"] == 1.0 and again.rows["b"]["ade"] == 2.0


def test_a_stale_reader_does_not_overwrite_a_row_remeasured_since_it_read_the_file(results_here):
    rows.Rows("t").add("a", {"budget": "tiny"})
    stale = rows.Rows("t")  # reads a at tiny
    rows.Rows("t").add("a", {"budget": "small"})  # another process remeasures a
    stale.add("b", {"budget": "small"})
    assert rows.Rows("t").rows["a"]["budget"] == "small" and stale.rows["a"]["budget"] == "small"
    stale.mark_stale("x", match=["b"])  # marking writes through the same merge
    assert rows.Rows("t").rows["a"]["budget"] == "small" and "stale" in rows.Rows("t").rows["b"]


def test_machine_text_says_when_rows_were_measured_at_different_thread_counts(results_here):
    table = rows.Rows("t")
    table.add("a", {"threads": 2})
    table.add("b", {"threads": None})
    text = "\n".join(rows.provenance(table.rows))
    assert "**2 different machines**" in text and "torch threads 2: a" in text and "torch threads unrecorded: b" in text


def test_fill_measures_only_missing_rows_and_stops_at_the_time_box(results_here):
    table = rows.Rows("t")
    table.add("done", {"v": 0})
    measured, written = [], []
    table.fill([("done", (0,)), ("new", (1,))], lambda v: measured.append(v) or {"v": v}, written.append, minutes=10)
    assert measured == [1] and table.rows["new"]["v"] == 1 and written
    table.fill([("late", (2,))], lambda v: measured.append(v) or {"v": v}, written.append, minutes=-1)
    assert measured == [1] and "late" not in table.rows


def test_marking_stale_does_not_write_back_a_copy_older_than_the_file(results_here):
    rows.Rows("t").add("a", {"budget": "tiny"})
    reader = rows.Rows("t")
    rows.Rows("t").add("a", {"budget": "small"})  # remeasured after reader read the file
    reader.mark_stale("x")
    assert rows.Rows("t").rows["a"]["budget"] == "small" and "stale" in rows.Rows("t").rows["a"]


def test_the_rows_behind_a_report_elsewhere_lie_beside_it(tmp_path):
    committed = rows.Rows.behind("scale", rows.HERE / "scale.md")
    assert committed.path == rows.HERE / "results" / "scale.json"
    (tmp_path / "scale.json").write_text(json.dumps({"k": {"scenes_s": 1.0}}))
    elsewhere = rows.Rows.behind("scale", tmp_path / "scale.md")
    assert elsewhere.path == tmp_path / "scale.json" and elsewhere.rows == {"k": {"scenes_s": 1.0}}
    assert rows.Rows.behind("scale", tmp_path / "new.md").rows == {}


def test_extend_adds_later_values_and_keeps_where_the_row_was_measured(results_here):
    table = rows.Rows("t")
    table.add("a", {"ade": 1.0, "groups": {"ade": {"clip": [2.0, 2]}}})
    first = git(results_here, "rev-parse", "HEAD")
    (results_here / "socialpose_core" / "model.py").write_text("x = 3\n")
    later = commit(results_here, "later")
    table.extend("a", {"control": 0.5, "groups": {"control": {"clip": [1.0, 2]}}})
    row = json.loads(table.path.read_text())["a"]
    assert row["commit"] == first and row["ade"] == 1.0 and row["control"] == 0.5
    assert row["groups"] == {"ade": {"clip": [2.0, 2]}, "control": {"clip": [1.0, 2]}}
    assert row["extended"]["control"]["commit"] == later


def test_shuffled_pose_moves_each_scenes_pose_to_another_scene_of_its_shape():
    from socialpose_core.testing import random_scenes

    scenes = random_scenes(24, seed=2, max_agents=2)
    shuffled = rows.shuffled_pose(scenes, seed=0)
    assert [s.meta.scene_id for s in shuffled] == [s.meta.scene_id for s in scenes]
    moved = 0
    for before, after in zip(scenes, shuffled):
        assert after.traj is before.traj or (after.traj == before.traj).all()
        assert after.pose3d.shape == before.pose3d.shape and after.pose2d.shape == before.pose2d.shape
        # a pose lands masked by its new scene's presence
        same = lambda a, b, valid: (np.where(valid[..., None], a, 0) == b).all()  # noqa: E731
        source = [s for s in scenes if s.pose3d.shape == before.pose3d.shape and same(s.pose3d, after.pose3d, after.joint_valid3d)]
        assert source and same(source[0].pose2d, after.pose2d, after.joint_valid2d)
        moved += not (after.pose3d == before.pose3d).all()
    assert moved > len(scenes) // 2


@pytest.mark.parametrize("own_pose, reads", [("input", True), ("off", False)])
def test_the_pose_control_tells_a_model_that_reads_its_own_pose_from_one_that_cannot(own_pose, reads):
    import attrs

    from socialpose_core.engine.evaluate import per_scene_metrics
    from socialpose_core.engine.trainer import make_model
    from socialpose_core.plugins import get_manager
    from socialpose_core.testing import random_scenes, smoke_config

    config = smoke_config("social_lstm", "3d")
    config = attrs.evolve(config, backbone_config={**config.backbone_config, "own_pose": own_pose})
    model = make_model(config).eval()
    scenes = random_scenes(12, seed=4, max_agents=1)  # alone: its own pose is all the pose there is
    own, _ = per_scene_metrics(model, config, scenes, {"ade": get_manager().metrics["ade"]})
    shuffled = rows.pose_control(model, config, scenes)
    assert (abs(own["ade"].numpy() - shuffled).max() > 1e-6) == reads


def test_the_pose_gain_report_says_whether_each_pose_model_reads_the_pose():
    import pose_gain

    def row(ade, shuffled):
        groups = {"ade": {f"c{i}": [ade * 3, 3] for i in range(8)}}
        if shuffled is not None:
            groups[rows.SHUFFLED] = {f"c{i}": [shuffled * 3, 3] for i in range(8)}
        return {"groups": groups, "ade": ade}

    table = pose_gain.controls({"bandai-2 (real)/vanilla_lstm/3d/seed0": row(0.2, 0.3),
                                "bandai-2 (real)/social_lstm/3d/seed0": row(0.4, 0.4),
                                "bandai-2 (real)/social_lstm/none/seed0": row(0.4, None),
                                "bandai-2 (real)/eqmotion/3d/seed0": row(0.3, None)})
    assert len(table) == 4  # header, rule, the two rows with the control
    vanilla, social = (next(line for line in table if f"| {name} |" in line) for name in ("vanilla_lstm", "social_lstm"))
    assert "-33.3 %" in vanilla and vanilla.endswith("yes |")
    assert "+0.0 %" in social and not social.endswith("yes |")
