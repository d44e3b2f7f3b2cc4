"""benchmarks/device_check.sh: its syntax, and its CPU dry run (the same stages at smoke sizes)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "device_check.sh"


def test_the_script_parses():
    assert subprocess.run(["bash", "-n", str(SCRIPT)], capture_output=True).returncode == 0


def test_unknown_argument_is_exit_2():
    out = subprocess.run(["bash", str(SCRIPT), "--bogus"], capture_output=True, text=True)
    assert out.returncode == 2 and "unknown argument --bogus" in out.stderr


@pytest.mark.slow  # every stage of the script, each in processes of its own: ~25 CPU s
@pytest.mark.skipif(os.environ.get("SOCIALPOSE_SKIP_DRY_RUN") == "1", reason="SOCIALPOSE_SKIP_DRY_RUN=1")
def test_cpu_dry_run_writes_every_section(tmp_path):
    report = tmp_path / "device.md"
    env = {**os.environ, "PYTHON": sys.executable, "PYTHONPATH": os.pathsep.join(sys.path), "OMP_NUM_THREADS": "1"}
    out = subprocess.run(["bash", str(SCRIPT), "--cpu-dry-run", "--out", str(report), "--seconds", "240"],
                         capture_output=True, text=True, env=env, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    text = report.read_text()
    for heading in ("# Device check", "## Contract suite on cpu", "## Train scenes/s and batch-1 latency",
                    "## AutoBots without and with 3D pose"):
        assert heading in text, heading
    assert "| constant_velocity | 4 | 0 | 0 |" in text  # the contract tests it selects passed on the device
    assert "| autobots | 3d |" in text and "failed:" not in text
    assert "| backbone | scenes/s at batch (pose none) | suggested gpu_batch_size |" in text
    assert re.search(r"\| autobots \| \d+ at \d+(, \d+ at \d+)* \| \d+ \|", text)  # the GPU batch sweep
    assert "| baseline |" in text and "| pose |" in text
    assert "evaluated again with `--device cpu`" in text and "(within 1e-4)" in text
