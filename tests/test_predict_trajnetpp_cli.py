"""`socialpose predict --format trajnetpp`: the CLI writes the evaluator's files (the writer's own
checks against trajnetplusplustools are in test_trajnetpp_evaluator.py)."""

import json

import numpy as np
import pytest

from inprocess_cli import socialpose
from test_trajnetpp_evaluator import _gt_rows, _write


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "cache"))


def test_predict_writes_one_evaluator_file_per_ground_truth_file(tmp_path):
    rng = np.random.default_rng(0)
    data = tmp_path / "gt"
    _write(data / "a.ndjson", _gt_rows(range(12), rng))
    _write(data / "b.ndjson", _gt_rows(range(8), rng, start=50))
    spec = f"trajnetpp:{data}"
    trained = socialpose("train", "--data", spec, "--data-opt", "val_fraction=0.2", "--data-opt", "test_fraction=0.3",
                         "--budget", "smoke", "--out", str(tmp_path / "runs"), "--name", "t")
    assert trained.returncode == 0, trained.stderr
    out, truth = tmp_path / "pred", tmp_path / "truth"
    done = socialpose("predict", "--checkpoint", str(tmp_path / "runs" / "t" / "baseline"), "--format", "trajnetpp",
                      "--out", str(out), "--truth-out", str(truth))
    assert done.returncode == 0, done.stderr
    assert "scenes in" in done.stdout
    written = sorted(p.name for p in out.glob("*.ndjson"))
    assert written and set(written) <= {"a.ndjson", "b.ndjson"}
    rows = [json.loads(line) for line in (out / written[0]).read_text().splitlines()]
    tracks = [r["track"] for r in rows if "track" in r]
    assert tracks and all("prediction_number" in t and "scene_id" in t for t in tracks)
    assert {r["scene"]["id"] for r in rows if "scene" in r} >= {t["scene_id"] for t in tracks}
    assert sorted(p.name for p in truth.glob("*.ndjson")) == written  # the test split holds part of each file


def test_predict_trajnetpp_on_other_data_is_one_line(tmp_path):
    trained = socialpose("train", "--budget", "smoke", "--out", str(tmp_path / "runs"), "--name", "s",
                         "--data-opt", "train=16", "--data-opt", "val=8", "--data-opt", "test=8")
    assert trained.returncode == 0, trained.stderr
    done = socialpose("predict", "--checkpoint", str(tmp_path / "runs" / "s" / "baseline"), "--format", "trajnetpp",
                      "--out", str(tmp_path / "p"))
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == ["error: --format trajnetpp: the data is synthetic; expected trajnetpp:PATH"]
    bad = socialpose("predict", "--checkpoint", str(tmp_path / "runs" / "s" / "baseline"), "--format", "csv")
    assert bad.returncode == 2 and "--format 'csv': expected socialpose or trajnetpp" in bad.stderr
