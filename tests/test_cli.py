import json
import os
import subprocess
import sys
import time

import inprocess_cli as inprocess
import pytest

from installed_apps import dist_info_folder, env_with
from socialpose_core.testing import assert_close_metrics

SMOKE_DATA = ["--data-opt", "train=48", "--data-opt", "val=16", "--data-opt", "test=16"]


def socialpose(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "socialpose_core.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


def test_help_is_fast_and_imports_no_torch(tmp_path):
    # with every entry point pyproject.toml declares, the applications' commands included
    env = env_with(dist_info_folder(tmp_path))
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "socialpose_core.cli", "--help"],
                         capture_output=True, text=True, env=env)
    elapsed = time.perf_counter() - start
    assert out.returncode == 0 and "run" in out.stdout and "plugins" in out.stdout
    assert "experiment" in out.stdout and "navigate" in out.stdout
    imported = {line.split("|")[-1].strip() for line in out.stderr.splitlines() if "|" in line}
    assert "torch" not in imported and "numpy" not in imported
    assert elapsed < 3.0  # generous for a loaded CI machine; the import list above is the real check


@pytest.mark.parametrize("args, message", [
    (["run", "--plugin", "no_such_backbone", "--budget", "smoke"], "unknown backbone 'no_such_backbone'"),
    (["run", "--pose", "4d"], "--pose '4d': expected one of none, 2d, 3d"),
    (["run", "--data", "no_such_data", "--budget", "smoke"], "unknown dataset 'no_such_data'"),
    (["run", "--data", "trajnetpp:/no/such/path", "--budget", "smoke"], "no such file or folder"),
    (["run", "--budget", "huge"], "--budget 'huge'"),
    (["run", "--data-opt", "nonsense=1", "--budget", "smoke"], "--data-opt nonsense"),
    (["run", "--data", "synthetic", "--data", "synthetic", "--data-opt", "2.units=px", "--budget", "smoke",
      *SMOKE_DATA], "have different protocols"),
    (["run", "--data", "synthetic", "--data", "synthetic", "--data-opt", "3.seed=1", "--budget", "smoke"],
     "there are 2 --data"),
    (["evaluate", "--checkpoint", "/no/such.safetensors"], "no such checkpoint"),
])
def test_user_mistakes_give_one_line_and_a_nonzero_exit(args, message, tmp_path):
    out = inprocess.socialpose(*args, cwd=tmp_path)  # the commands' code, without a torch import per case
    _one_error_line(out, message)


def test_a_mistake_through_the_real_entry_point_is_one_line(tmp_path):
    _one_error_line(socialpose("run", "--plugin", "no_such_backbone", "--budget", "smoke", cwd=tmp_path),
                    "unknown backbone 'no_such_backbone'")


def _one_error_line(out, message):
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in out.stderr, out.stderr


def test_run_then_evaluate_reproduces_metrics_exactly(tmp_path, monkeypatch):
    # the run through the real entry point (as a user types it; at smoke both models train in its
    # one process, side_training.MIN_STEPS), drawing its figures as a user's run does (the suite
    # skips them elsewhere: conftest.py); the commands that read it back in this process
    monkeypatch.setenv("SOCIALPOSE_FIGURES", "on")
    out = socialpose("run", "--budget", "smoke", "--pose", "3d", "--out", str(tmp_path), "--name", "r", *SMOKE_DATA)
    assert out.returncode == 0, out.stderr
    assert "trajectory only" in out.stdout and "+ 3D pose" in out.stdout and "gain" in out.stdout
    folder = tmp_path / "r"
    for name in ("config.json", "metrics.json", "report.md", "scenes.png", "curves.png"):
        assert (folder / name).is_file(), name
    assert "![test scenes](scenes.png)" in (folder / "report.md").read_text()
    assert (folder / "pose" / "checkpoints" / "best.safetensors").is_file()
    metrics = json.loads((folder / "metrics.json").read_text())
    assert set(metrics) == {"baseline", "pose", "gain"}
    again = inprocess.socialpose("evaluate", "--checkpoint", str(folder / "pose"), "--out", str(tmp_path / "ev.json"))
    assert again.returncode == 0, again.stderr
    assert_close_metrics(json.loads((tmp_path / "ev.json").read_text()), metrics["pose"])
    pred = inprocess.socialpose("predict", "--checkpoint", str(folder / "pose"), "--out", str(tmp_path / "p.ndjson"))
    assert pred.returncode == 0, pred.stderr
    rows = [json.loads(line) for line in (tmp_path / "p.ndjson").read_text().splitlines()]
    assert len(rows) == 16 and len(rows[0]["agents"][0]["modes"][0]) == 12
    # the same name again is refused instead of overwriting the run
    clash = inprocess.socialpose("run", "--budget", "smoke", "--out", str(tmp_path), "--name", "r", *SMOKE_DATA)
    assert clash.returncode == 2 and "already holds a run" in clash.stderr


def test_run_on_data_without_pose_trains_the_trajectory_model_alone(tmp_path):
    data = tmp_path / "table.csv"
    rows = ["frame,id,x,y"]
    for agent in range(3):
        for frame in range(0, 2000, 10):
            rows.append(f"{frame},{agent},{0.04 * frame + agent},{agent * 1.5 + 0.001 * frame}")
    data.write_text("\n".join(rows) + "\n")
    out = inprocess.socialpose("run", "--data", f"csv:{data}", "--budget", "smoke", "--out", str(tmp_path / "runs"))
    assert out.returncode == 0, out.stderr
    assert "has no pose: training the trajectory-only model alone" in out.stdout
    assert "+ 3D pose" not in out.stdout
    # SOCIALPOSE_FIGURES=off (conftest.py): no PNG drawn, and the report links none
    (folder,) = (tmp_path / "runs").iterdir()
    assert not list(folder.glob("*.png")) and ".png" not in (folder / "report.md").read_text()


def test_plugins_and_datasets_listings():
    plugins = inprocess.socialpose("plugins").stdout
    for name in ("core  (socialpose", "adapters  (socialpose", "lstm  (socialpose-plugin-lstm"):
        assert name in plugins
    datasets = inprocess.socialpose("datasets").stdout
    assert "synthetic  9 + 12 steps at 2.5 fps" in datasets


def test_a_checkpoint_whose_data_moved_says_to_pass_data(tmp_path):
    data = tmp_path / "table.csv"
    rows = ["frame,id,x,y"] + [f"{frame},{agent},{0.04 * frame + agent},{agent * 1.5}"
                               for agent in range(3) for frame in range(0, 2000, 10)]
    data.write_text("\n".join(rows) + "\n")
    trained = inprocess.socialpose("train", "--data", f"csv:{data}", "--budget", "smoke", "--out", tmp_path / "runs",
                                   "--name", "t")
    assert trained.returncode == 0, trained.stderr
    data.rename(tmp_path / "moved.csv")
    out = inprocess.socialpose("evaluate", "--checkpoint", tmp_path / "runs" / "t" / "baseline")
    _one_error_line(out, "pass --data NAME:PATH where that data lies on this machine")
    assert str(data) in out.stderr
    moved = inprocess.socialpose("evaluate", "--checkpoint", tmp_path / "runs" / "t" / "baseline",
                                 "--data", f"csv:{tmp_path / 'moved.csv'}", "--out", tmp_path / "m.json")
    assert moved.returncode == 0, moved.stderr
