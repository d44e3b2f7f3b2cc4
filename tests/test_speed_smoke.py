"""benchmarks/speed.py runs end to end at its tiniest settings, writes where --out says (report and
rows), leaves the committed rows alone, and without --references says the reference columns were
not measured. It checks that the script runs, not how fast anything is."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SPEED = REPO / "benchmarks" / "speed.py"
HOTEL = REPO.parent / "shared" / "data" / "trajnetpp-real" / "trajdata" / "train" / "biwi_hotel.ndjson"
COMMITTED = REPO / "benchmarks" / "results" / "speed.json"
pytestmark = pytest.mark.slow  # each test runs the script, which trains in processes of its own


@pytest.mark.skipif(not HOTEL.is_file(), reason="../shared/data/trajnetpp-real is absent")
def test_speed_runs_tiny_into_out_without_references(tmp_path):
    before = COMMITTED.read_bytes() if COMMITTED.is_file() else None
    out = tmp_path / "speed.md"
    tiny = ["--models", "vanilla_lstm", "--side-threads", "1", "--trajnetpp", str(HOTEL), "--fraction", "0.1",
            "--steps", "1", "--latency-scenes", "1", "--no-table", "--no-rss", "--minutes", "2", "--out", str(out)]
    run = subprocess.run([sys.executable, str(SPEED), *tiny], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    rows = json.loads(out.with_suffix(".json").read_text())
    row = rows["side by side | vanilla_lstm | 1 thread"]
    assert "reference" not in row and row["like"]["latency_ms"] > 0
    assert row["like"]["train_scenes_s"] > 0 and row["as is"]["train_scenes_s"] > 0 and row["threads"] == 1
    assert row["timed_steps"] == 1
    assert rows["run | last"]["cut"] == []
    report = out.read_text()
    line = next(x for x in report.splitlines() if x.startswith("| vanilla LSTM | 1 | 8 |"))
    assert line.count("not measured") == 2  # reference scenes/s and reference batch-1 ms
    assert (COMMITTED.read_bytes() if COMMITTED.is_file() else None) == before
    # the report is what --report-only writes from those rows
    again = subprocess.run([sys.executable, str(SPEED), "--report-only", "--out", str(out)], capture_output=True,
                           text=True, cwd=tmp_path, timeout=120)
    assert again.returncode == 0, again.stderr[-2000:]
    assert out.read_text() == report


@pytest.mark.skipif(not HOTEL.is_file(), reason="../shared/data/trajnetpp-real is absent")
def test_a_spent_time_box_cuts_rows_and_the_report_names_them(tmp_path):
    out = tmp_path / "speed.md"
    args = ["--models", "vanilla_lstm", "--side-threads", "1", "--trajnetpp", str(HOTEL), "--fraction", "0.1",
            "--no-table", "--no-rss", "--minutes", "0", "--out", str(out)]
    run = subprocess.run([sys.executable, str(SPEED), *args], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    rows = json.loads(out.with_suffix(".json").read_text())
    assert rows["run | last"]["cut"] == ["side by side | vanilla_lstm | 1 thread"]
    assert "side by side | vanilla_lstm | 1 thread" not in rows
    assert "cut to stay within it" in out.read_text()


def test_a_row_that_took_longer_than_the_time_left_is_cut_before_it_starts(tmp_path):
    out = tmp_path / "speed.md"
    stale = {"reason": "test", "measured_at": "0" * 40}
    out.with_suffix(".json").write_text(json.dumps({"constant_velocity | ours": {"seconds": 1e6, "stale": stale}}))
    args = ["--models", "", "--backbones", "constant_velocity", "--no-rss", "--steps", "1", "--passes", "1",
            "--latency-scenes", "1", "--minutes", "2", "--out", str(out)]
    run = subprocess.run([sys.executable, str(SPEED), *args], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    rows = json.loads(out.with_suffix(".json").read_text())
    assert rows["run | last"]["cut"] == ["constant_velocity | ours"]
    assert "stale" in rows["constant_velocity | ours"]  # not measured
    # measured once it is expected to fit (here: never measured before, a minute)
    out.with_suffix(".json").unlink()
    run = subprocess.run([sys.executable, str(SPEED), *args], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    rows = json.loads(out.with_suffix(".json").read_text())
    assert rows["run | last"]["cut"] == [] and rows["constant_velocity | ours"]["seconds"] < 60
