"""Every benchmarks/*.md a script writes from rows is exactly what that script writes from the
stored rows: no figure in them is hand-edited, and each shows its stale rows and provenance."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
REPORTS = {  # report: the command that rewrites it from benchmarks/results/
    "pose_gain.md": ["pose_gain.py", "--budget", "converge", "--report-only"],
    "pose_gain-tiny.md": ["pose_gain.py", "--budget", "tiny", "--report-only"],
    "eth_ucy.md": ["eth_ucy.py", "--budget", "converge", "--report-only"],
    "eth_ucy-small.md": ["eth_ucy.py", "--budget", "small", "--report-only"],
    "trajnetpp_real.md": ["trajnetpp_real.py", "--budget", "converge", "--report-only"],
    "paper_tables.md": ["paper_tables.py", "--report-only"],
    "speed.md": ["speed.py", "--report-only"],
    "scale.md": ["scale.py", "--report-only"],
    "navigation.md": ["navigation.py", "--report-only"],
    "warm_start.md": ["warm_start.py", "--report-only"],
    "parity.md": ["parity.py", "--report-only"],
    "denormals.md": ["denormals.py", "--report-only"],
    "mode_prior.md": ["mode_prior.py", "--report-only"],
}


@pytest.mark.parametrize("report", sorted(REPORTS))
def test_the_committed_report_is_what_its_script_writes_from_the_rows(report, tmp_path):
    copy = tmp_path / "benchmarks"
    shutil.copytree(BENCHMARKS, copy, ignore=shutil.ignore_patterns("__pycache__", "*.png"))
    (copy / report).unlink()
    script, *args = REPORTS[report]
    subprocess.run([sys.executable, str(copy / script), *args], check=True, capture_output=True, cwd=tmp_path)
    written = (copy / report).read_text()
    assert written == (BENCHMARKS / report).read_text(), f"benchmarks/{report} differs from its rows: rerun {script} {' '.join(args)}"
    assert "## Where the rows were measured" in written or "Measured on" in written


def test_a_report_written_without_report_gets_a_stale_banner_and_provenance_once(tmp_path, monkeypatch):
    sys.path.insert(0, str(BENCHMARKS))
    import rows

    monkeypatch.setattr(rows, "HERE", tmp_path)
    table = rows.Rows("t")
    table.add("a", {"ade": 1.0})
    table.add("b", {"ade": 2.0})
    table.mark_stale("recipes changed", match=["a"])
    md = tmp_path / "t.md"
    md.write_text("# Title\n\nBody with 1.00.\n")
    rows.note(table, md)
    once = md.read_text()
    rows.note(table, md)
    assert md.read_text() == once
    title, banner, rest = once.partition("**1 of the 2 rows of this report are stale**")
    assert title.startswith("# Title\n") and "- recipes changed; measured at" in rest.split("Body")[0]
    assert "Body with 1.00." in rest and rest.rstrip().endswith("<!-- rows.py note: end provenance -->")
    table.add("a", {"ade": 0.5})  # remeasured: current again, the banner goes
    rows.note(table, md)
    assert "stale" not in md.read_text() and md.read_text().startswith("# Title\n\nBody with 1.00.\n")


def test_speed_reports_other_work_only_from_load_above_the_rows_own_threads():
    sys.path.insert(0, str(BENCHMARKS))
    import speed

    alone = [{"threads": 1, "load": [1.02, 1.1]}, {"threads": 2, "load": [1.1, 2.05]}]
    assert "at most 0.10 above the row's own threads: the rows ran alone" in speed.load_text(alone)
    beside = alone + [{"threads": 1, "load": [1.9, 2.0]}]
    assert "other work shared the cores" in speed.load_text(beside)
    assert "threads unrecorded" in speed.load_text([{"load": [3.0]}])
    assert speed.load_text([{"threads": 1}]) == "- load average unrecorded"


def test_mode_prior_takes_zoo_names_and_trained_folders_and_says_how_to_measure_them_again(tmp_path, monkeypatch):
    sys.path.insert(0, str(BENCHMARKS))
    import mode_prior
    import rows

    assert mode_prior.model_source("autobots-3d-bandai") == ("autobots-3d-bandai", "zoo:autobots-3d-bandai")
    assert mode_prior.model_source("steps=runs/x/pose") == ("steps", "runs/x/pose")
    monkeypatch.setattr(rows, "HERE", tmp_path)
    table = rows.Rows("t")
    for name in mode_prior.MODELS:
        table.add(name, {"source": f"zoo:{name}"})
    assert mode_prior.models_option(table) == ""
    table.add("steps", {"source": "runs/x/pose"})
    assert mode_prior.models_option(table) == f" --models {','.join(sorted(mode_prior.MODELS))},steps=runs/x/pose"
