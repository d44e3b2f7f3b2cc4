"""benchmarks/stats.py (the tables' seeds and bootstrap intervals) and the refusal to resume a run
trained by other code (benchmarks/rows.py)."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import rows  # noqa: E402
import stats  # noqa: E402


def sums(values, ids, dataset="bvh", block=None):
    return stats.group_sums(values, [stats.group_of(dataset, i, block) for i in ids])


def test_the_interval_of_a_mean_of_independent_coin_flips_is_the_binomial_one():
    values = np.array([0.0, 1.0] * 200)  # 400 independent scenes, mean 0.5, sd 0.5: 95 % half-width 0.049
    row = stats.bootstrap_mean([sums(values, [f"synthetic/test/seed0/{i}" for i in range(400)], "synthetic")])
    assert row["mean"] == 0.5 and row["groups"] == 400 and row["seeds"] == 1
    assert row["low"] == pytest.approx(0.451, abs=0.012) and row["high"] == pytest.approx(0.549, abs=0.012)


def test_grouping_by_clip_widens_the_interval_of_correlated_scenes():
    rng = np.random.default_rng(0)
    clips, per_clip = 12, 25
    offset = np.repeat(rng.normal(0, 1, clips), per_clip)  # the windows of one clip share its difficulty
    values = 2 + offset + rng.normal(0, 0.1, clips * per_clip)
    by_clip = [f"clip{c}/{t}/clip{c}" for c in range(clips) for t in range(per_clip)]
    grouped = stats.bootstrap_mean([sums(values, by_clip)])
    as_scenes = stats.bootstrap_mean([sums(values, [f"synthetic/test/seed0/{i}" for i in range(len(values))],
                                           "synthetic")])
    assert grouped["groups"] == clips and as_scenes["groups"] == clips * per_clip
    assert grouped["mean"] == pytest.approx(as_scenes["mean"])
    width = lambda r: r["high"] - r["low"]  # noqa: E731
    assert width(grouped) > 3 * width(as_scenes)  # about sqrt(per_clip) = 5 times, as theory says


def test_a_gain_is_claimed_only_where_its_interval_excludes_zero():
    rng = np.random.default_rng(1)
    ids = [f"clip{c}/{t}/clip{c}" for c in range(10) for t in range(5)]
    base = [sums(rng.uniform(0.5, 1.5, len(ids)), ids) for _ in range(3)]
    scaled = [{g: [s * 0.8, n] for g, (s, n) in seed.items()} for seed in base]
    gain = stats.bootstrap_gain(base, scaled)
    assert gain["gain"] == pytest.approx(-0.2) and gain["claimed"]
    assert gain["low"] == pytest.approx(-0.2) and gain["high"] == pytest.approx(-0.2)
    assert stats.gain_text(gain).endswith("yes")
    worse = stats.bootstrap_gain(base, [{g: [s * 1.2, n] for g, (s, n) in seed.items()} for seed in base])
    assert worse["gain"] == pytest.approx(0.2) and not worse["claimed"] and stats.gain_text(worse).endswith("worse")
    same = stats.bootstrap_gain(base, base)
    assert same["gain"] == 0 and not same["claimed"] and stats.gain_text(same).endswith("no")
    noisy = [{g: [s * rng.uniform(0.7, 1.3), n] for g, (s, n) in seed.items()} for seed in base]
    wide = stats.bootstrap_gain(base, noisy)
    assert wide["low"] < wide["gain"] < wide["high"] and wide["claimed"] == (wide["high"] < 0)


def test_the_bootstrap_is_deterministic_and_resamples_the_seeds():
    ids = [f"clip{c}/0/clip{c}" for c in range(8)]
    one = [sums(np.arange(8.0), ids)]
    two = one + [sums(np.arange(8.0) + 4, ids)]  # a second seed 4 m worse
    assert stats.bootstrap_mean(two) == stats.bootstrap_mean(two)
    assert stats.bootstrap_mean(two)["mean"] == pytest.approx(5.5)
    assert (stats.bootstrap_mean(two)["high"] - stats.bootstrap_mean(two)["low"]
            > stats.bootstrap_mean(one)["high"] - stats.bootstrap_mean(one)["low"])


def test_a_single_group_gives_a_mean_without_interval():
    row = stats.bootstrap_mean([sums([1.0, 2.0, np.nan], ["a/0/a", "a/1/a", "a/2/a"])])
    assert row["mean"] == 1.5 and row["low"] is None and stats.mean_text(row) == "1.50"


@pytest.mark.parametrize("dataset, scene_id, block, group", [
    ("synthetic", "synthetic/test/seed0/000012", None, "synthetic/test/seed0/000012"),
    ("bvh", "walk_turn_left_001/1.4/walk_turn_left_001", None, "walk_turn_left_001"),
    ("eth_ucy", "biwi_hotel/1630/12", 800, "biwi_hotel#2"),
    ("trajnetpp", "crowds_zara03/250", 100, "crowds_zara03#2"),
    ("trajnetpp", "crowds_zara03/250", None, "crowds_zara03"),
])
def test_the_group_of_a_scene_is_its_clip_recording_or_block(dataset, scene_id, block, group):
    assert stats.group_of(dataset, scene_id, block) == group


def test_the_average_of_disjoint_rows_has_an_interval_and_needs_every_row():
    ids = [f"r/{t}/a" for t in range(6)]
    a, b = [sums(np.arange(6.0), ids, block=1)], [sums(np.arange(6.0) + 2, ids, block=1)]  # one block a window
    avg = stats.bootstrap_average([a, b])
    assert avg["mean"] == pytest.approx(3.5) and avg["low"] < 3.5 < avg["high"]
    assert stats.bootstrap_average([a, []])["mean"] is None


# -- a run folder of other code is never resumed ----------------------------------------------------------


def test_a_run_folder_of_other_code_is_refused(tmp_path):
    folder = rows.claim_run(tmp_path / "vanilla_lstm-3d-seed0-aaa", "aaa")
    assert json.loads((folder / rows.RUN_MARK).read_text())["digest"] == "aaa"
    (folder / "pose").mkdir()
    assert rows.claim_run(folder, "aaa") == folder  # this code's run: resumed
    with pytest.raises(rows.StaleRun, match="not this code"):
        rows.claim_run(folder, "bbb")
    old = tmp_path / "old-layout"
    (old / "baseline").mkdir(parents=True)
    with pytest.raises(rows.StaleRun, match="unrecorded"):
        rows.claim_run(old, "aaa")


def test_the_run_digest_follows_the_code_that_reads_the_data(tmp_path, monkeypatch):
    package = tmp_path / "fake_reader"
    package.mkdir()
    (package / "__init__.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(rows, "READING_MODULES", ("fake_reader",))
    before = rows.run_digest("constant_velocity")
    assert rows.run_digest("constant_velocity") == before
    (package / "__init__.py").write_text("X = 2\n")
    assert rows.run_digest("constant_velocity") != before


def test_a_rows_wall_time_counts_across_resumes(tmp_path):
    (tmp_path / "wall_seconds.json").write_text(json.dumps({"seconds": 119.0}))
    clock = rows.WallClock(tmp_path)
    clock.progress("baseline")(1, 10, {})
    assert clock.seconds() >= 119.0
    clock.save()
    assert rows.WallClock(tmp_path).seconds() >= 119.0


def test_the_navigation_difference_is_paired_with_two_standard_errors():
    import navigation

    def outcomes(results, times):
        return [{"result": r, "time_s": t, "min_distance_m": 1.0} for r, t in zip(results, times)]

    base = outcomes(["collision", "success", "success", "collision"] * 50, [2.0, 10.0, 12.0, 3.0] * 50)
    pose = outcomes(["success", "success", "success", "collision"] * 50, [9.0, 9.0, 11.0, 3.0] * 50)
    d = navigation.paired_difference({"pose": pose, "traj": base}, "pose", "traj")
    assert d["episodes"] == 200 and d["collision"] == pytest.approx(-0.25) and d["base_collision_rate"] == 0.5
    # per episode -1 a quarter of the time, else 0: sd 0.4340, 2 SE = 2 * 0.4340 / sqrt(200)
    assert d["collision_2se"] == pytest.approx(2 * np.std([-1, 0, 0, 0] * 50, ddof=1) / np.sqrt(200))
    assert d["time_episodes"] == 100 and d["time_s"] == pytest.approx(-1.0) and d["time_2se"] == 0
    assert "outside two standard errors" in navigation.difference_text(d)


def test_navigation_takes_trained_predictors_only_of_its_source_and_in_order():
    import navigation

    pair = ["zoo:vanilla_lstm-none-bandai", "zoo:vanilla_lstm-3d-bandai"]
    paths, metrics, config = navigation.given_pair(pair, "bvh:/anywhere/bandai-motion-2-train")
    assert all(p.suffix == ".safetensors" for p in paths) and config.backbone == "vanilla_lstm"
    assert metrics["pose"]["stopped_by"] == "patience" and metrics["pose"]["ade"] < metrics["baseline"]["ade"]
    with pytest.raises(SystemExit, match="where the baseline \\(none\\) is expected"):
        navigation.given_pair(pair[::-1], "bvh:/anywhere")
    with pytest.raises(SystemExit, match="not on synthetic"):
        navigation.given_pair(pair, "synthetic")


BANDAI = Path(__file__).resolve().parents[2] / "shared" / "data" / "bandai-motion-2-train"


@pytest.mark.skipif(not BANDAI.is_dir(), reason=f"{BANDAI} is absent (the shared real data)")
def test_a_measured_row_keeps_each_clips_errors_for_the_bootstrap(tmp_path, monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "cache"))  # the second measure reads the clips from it
    options = {"limit": "12"}
    row = rows.measure_model("constant_velocity", "none", f"bvh:{BANDAI}", options, "smoke", 0, tmp_path, "cv")
    assert Path(row["run"]).name == f"cv-{row['digest']}" and row["digest"] == rows.run_digest("constant_velocity")
    clips = row["groups"]["ade"]
    assert 1 <= len(clips) <= 12 and all(not "/" in c for c in clips)  # one group per clip, never per window
    assert sum(n for _, n in clips.values()) == row["test_scenes"]
    assert row["ade"] == pytest.approx(sum(s for s, _ in clips.values()) / row["test_scenes"])
    assert row["stopped_by"] in ("patience", "steps", "time", "epochs")  # engine/stopping.STOPPED_BY
    assert row["capped"] == (row["stopped_by"] in rows.CAP_REASONS)
    assert rows.SHUFFLED not in row["groups"]  # no pose, no pose control
    again = rows.measure_model("constant_velocity", "none", f"bvh:{BANDAI}", options, "smoke", 0, tmp_path, "cv")
    assert again["ade"] == row["ade"]  # the same run folder, resumed


@pytest.mark.slow  # an AutoBots training (smoke): ~5 s
def test_a_configured_row_trains_its_backbone_with_its_settings_and_only_where_named(tmp_path):
    import pose_gain

    default = [key for key, _ in pose_gain.plan("converge", [0], None)]
    assert not any("autobots-prior-steps" in key for key in default)  # not in the full table's plan
    named = pose_gain.plan("converge", [0], {"autobots"}, ["autobots-prior-steps"], ["synthetic"], ["3d"])
    assert [key for key, _ in named] == ["synthetic/autobots-prior-steps/3d/seed0"]
    row = rows.measure_model("autobots", "3d", "synthetic", {}, "smoke", 0, tmp_path, "steps",
                             backbone_config={"prior": "steps"})
    config = json.loads((Path(row["run"]) / "config.json").read_text())
    assert config["pose"]["backbone_config"]["prior"] == "steps"
    assert row["digest"] == rows.run_digest("autobots")
    # a pose row holds its control, scored on the same scenes and groups
    assert set(row["groups"][rows.SHUFFLED]) == set(row["groups"]["ade"]) and row[rows.SHUFFLED] > 0


def test_how_a_row_stopped_is_read_from_the_run_and_named(tmp_path):
    (tmp_path / "training.json").write_text(json.dumps({"pose": {"steps": 40, "stopped_by": "patience"}}))
    assert rows.stopped_by({}, tmp_path, "pose") == "patience"
    assert rows.stopped_by({"stopped_by": "steps"}, tmp_path, "pose") == "steps"
    assert rows.stopped_by({}, tmp_path, "baseline") is None
    assert rows.stop_text({"stopped_by": "patience"}) == "converged (patience)"
    assert rows.stop_text({"stopped_by": "time"}) == "capped (time)"
    assert rows.stop_text({"stopped_by": "steps"}) == "capped (steps)"
    assert rows.stop_text({"stopped_by": "epochs"}) == "ran its schedule (epochs)"
    assert rows.stop_text({}) == "unrecorded"


def test_a_table_never_mixes_single_seed_rows_with_seeded_ones():
    import pose_gain

    legacy = {"none": {"ade": 1.0, "fde": 2.0}, "3d": {"ade": 0.5, "fde": 1.0}, "test_scenes": 10}
    seeded = {"groups": {"ade": {"c1": [3.0, 3]}, "fde": {"c1": [6.0, 3]}}, "test_scenes": 3}
    rows_ = {"bandai-2 (real)/vanilla_lstm": legacy, "synthetic/vanilla_lstm": legacy,
             "bandai-2 (real)/vanilla_lstm/none/seed0": seeded}
    found = pose_gain.collect(rows_)
    assert set(found[("bandai-2 (real)", "vanilla_lstm")]) == {"none"}  # the seeded rows alone
    assert set(found[("synthetic", "vanilla_lstm")]) == {"none", "3d"}  # the legacy row, read as seed 0
    assert found[("synthetic", "vanilla_lstm")]["3d"][0]["groups"]["ade"] == {"all": [5.0, 10]}


def test_bandai_by_motion_splits_the_clips_and_shows_the_best_of_k_where_recorded():
    import pose_gain

    def row(walk, turn, best=None):
        groups = {"ade": {"dataset-2_walk_a_001": [walk * 2, 2], "dataset-2_walk-turn-left_a_002": [turn * 4, 4]},
                  "fde": {"dataset-2_walk_a_001": [1.0, 2], "dataset-2_walk-turn-left_a_002": [1.0, 4]}}
        if best is not None:
            groups["min_ade"] = {"dataset-2_walk_a_001": [best * 2, 2], "dataset-2_walk-turn-left_a_002": [best * 4, 4]}
            groups["min_fde"] = {clip: [2 * total, n] for clip, (total, n) in groups["min_ade"].items()}
        return {"groups": groups, "modes": 6 if best is not None else 1, "test_scenes": 6}

    rows_ = {"bandai-2 (real)/autobots/3d/seed0": row(0.1, 0.3, best=0.05),
             "bandai-2 (real)/vanilla_lstm/3d/seed0": row(0.2, 0.25),
             "synthetic/vanilla_lstm/3d/seed0": row(9.0, 9.0)}
    lines = pose_gain.by_motion(rows_)
    autobots = next(line for line in lines if line.startswith("| autobots"))
    vanilla = next(line for line in lines if line.startswith("| vanilla_lstm"))
    best_of_k = "0.05 [0.05, 0.05] / 0.10 [0.10, 0.10] (1 seed, K 6) |"
    assert autobots.split(" | ")[3:7] == ["0.10", "0.30", "–", best_of_k]
    assert vanilla.split(" | ")[3:5] == ["0.20", "0.25"] and vanilla.endswith("| – |")
    assert not any("9.00" in line for line in lines)  # Bandai's clips only
