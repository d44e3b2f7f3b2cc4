"""benchmarks/rows.py: the resumable result rows every benchmark table is written from."""

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import rows  # noqa: E402


@pytest.fixture
def results_here(tmp_path, monkeypatch):
    monkeypatch.setattr(rows, "HERE", tmp_path)
    return tmp_path


def test_rows_from_two_writers_are_merged_and_record_their_threads(results_here):
    first, second = rows.Rows("t"), rows.Rows("t")
    first.add("a", {"ade": 1.0})
    second.add("b", {"ade": 2.0})
    again = rows.Rows("t")
    assert again.rows["a"]["ade"] == 1.0 and again.rows["b"]["ade"] == 2.0
    assert again.rows["a"]["threads"] == torch.get_num_threads()
    assert f"torch threads {torch.get_num_threads()}," in rows.machine(again)


def test_a_stale_reader_does_not_overwrite_a_row_remeasured_since_it_read_the_file(results_here):
    rows.Rows("t").add("a", {"budget": "tiny"})
    stale = rows.Rows("t")  # reads a at tiny
    rows.Rows("t").add("a", {"budget": "small"})  # another process remeasures a
    stale.add("b", {"budget": "small"})
    assert rows.Rows("t").rows["a"]["budget"] == "small" and stale.rows["a"]["budget"] == "small"


def test_machine_says_when_rows_were_measured_at_different_thread_counts(results_here):
    table = rows.Rows("t")
    table.add("a", {"threads": 2})
    table.add("b", {"threads": None})
    assert "torch threads 2 or unrecorded (per row)" in rows.machine(table)


def test_fill_measures_only_missing_rows_and_stops_at_the_time_box(results_here):
    table = rows.Rows("t")
    table.add("done", {"v": 0})
    measured, written = [], []
    table.fill([("done", (0,)), ("new", (1,))], lambda v: measured.append(v) or {"v": v}, written.append, minutes=10)
    assert measured == [1] and table.rows["new"]["v"] == 1 and written
    table.fill([("late", (2,))], lambda v: measured.append(v) or {"v": v}, written.append, minutes=-1)
    assert measured == [1] and "late" not in table.rows
