"""`socialpose export` and `socialpose plot` as a user calls them (the export checks themselves:
test_export.py; the curves: test_engine_logs.py)."""

import pytest

from inprocess_cli import socialpose


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    trained = socialpose("train", "--budget", "smoke", "--out", str(root), "--name", "r", "--data-opt", "train=48",
                         "--data-opt", "val=16", "--data-opt", "test=16")
    assert trained.returncode == 0, trained.stderr
    return root / "r"


def test_export_writes_a_checked_torchscript_file(run, tmp_path):
    done = socialpose("export", "--checkpoint", str(run / "baseline"), "--out", str(tmp_path / "m.pt"))
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "m.pt").is_file() and "checked with torch.jit.load" in done.stdout
    bad = socialpose("export", "--checkpoint", str(run / "baseline"), "--format", "tflite", "--out", str(tmp_path / "m"))
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_plot_draws_the_curves_and_a_folder_without_logs_is_one_line(run, tmp_path):
    done = socialpose("plot", str(run), "--out", str(tmp_path / "c.png"))
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"
    empty = socialpose("plot", str(tmp_path))
    assert empty.returncode == 2 and "no training logs" in empty.stderr
    assert len(empty.stderr.strip().splitlines()) == 1
