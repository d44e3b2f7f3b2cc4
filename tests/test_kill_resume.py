"""Kill -9 in the middle of an epoch, then --resume: the same final weights and metrics as an uninterrupted run.

Deterministic mode here means what the engine always does on CPU: the seed fixes the scene
sample, the initialisation, each epoch's shuffle and each step's randomness, and both runs use
the same thread count (OMP_NUM_THREADS=1), so the comparison is exact.
"""

import json
import os
import signal
import subprocess
import sys
import time
import warnings

import pytest
import torch

from socialpose_core.engine.checkpoint import Checkpoint, latest_checkpoint, rolling_paths
from socialpose_core.engine.config import resolve_config
from socialpose_core.engine.logs import read_steps, read_validation
from socialpose_core.engine.optim import Adam
from socialpose_core.engine.trainer import train
from socialpose_core.plugins import get_manager
from socialpose_core.testing import random_scenes

OPTIONS = ["--budget", "smoke", "--max-steps", "14", "--checkpoint-every", "2",
           "--data-opt", "train=48", "--data-opt", "val=16", "--data-opt", "test=16"]


def _command(out, name, *extra):
    return [sys.executable, "-m", "socialpose_core.cli", "train", *OPTIONS, "--out", str(out), "--name", name, *extra]


def _env():
    return {**os.environ, "OMP_NUM_THREADS": "1"}


@pytest.mark.slow
def test_sigkill_mid_epoch_then_resume_equals_an_uninterrupted_run(tmp_path):
    full = subprocess.Popen(_command(tmp_path, "full"), env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ckdir = tmp_path / "cut" / "baseline" / "checkpoints"
    victim = subprocess.Popen(_command(tmp_path, "cut"), env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not rolling_paths(ckdir) and victim.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    victim.send_signal(signal.SIGKILL)
    assert victim.wait() == -signal.SIGKILL, "the run ended before its first rolling checkpoint was seen"
    assert not (tmp_path / "cut" / "metrics.json").exists()
    killed_at = Checkpoint(rolling_paths(ckdir)[0]).train_state
    assert 0 < killed_at["batch"] < 6  # in the middle of an epoch (48 scenes, batches of 8)

    resumed = subprocess.run(_command(tmp_path, "cut", "--resume"), env=_env(), capture_output=True, text=True, timeout=180)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert full.wait(timeout=180) == 0, full.stderr.read().decode()[-3000:]
    assert json.loads((tmp_path / "cut" / "metrics.json").read_text()) == json.loads((tmp_path / "full" / "metrics.json").read_text())
    a, b = (Checkpoint(rolling_paths(tmp_path / n / "baseline" / "checkpoints")[0]) for n in ("full", "cut"))
    wall = ("seconds",)  # the wall-clock time spent differs; every other part of the position is equal
    assert {k: v for k, v in a.train_state.items() if k not in wall} == {k: v for k, v in b.train_state.items() if k not in wall}
    for key, value in a.tensors.items():
        assert torch.equal(value, b.tensors[key]), key
    assert not list(ckdir.glob(".tmp-*"))
    logged = [[(r["step"], r["epoch"], r["loss"]) for r in read_steps(tmp_path / n / "baseline")] for n in ("full", "cut")]
    assert logged[0] == logged[1] and [r[0] for r in logged[0]] == list(range(1, 15))  # each step once, as uninterrupted
    validations = [[{k: v for k, v in line.items() if k not in wall} for line in read_validation(tmp_path / n / "baseline")]
                   for n in ("full", "cut")]
    assert validations[0] == validations[1] and validations[0]


@pytest.fixture(scope="module")
def scenes():
    data = random_scenes(40, seed=5)
    return {"train": data[:24], "val": data[24:32], "test": data[32:]}


def _config(**kw):
    values = dict(max_steps=9, checkpoint_every=2, batch_size=8, epochs=3, **kw)
    return resolve_config(get_manager().backbone("vanilla_lstm"), pose="3d", budget="smoke", data="contract", **values)


def test_a_truncated_newest_checkpoint_falls_back_to_the_previous_one(tmp_path, scenes):
    full = train(_config(), scenes, tmp_path / "full")

    def stop(step, total, logs):
        if step == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(_config(), scenes, tmp_path / "cut", progress=stop)
    ckdir = tmp_path / "cut" / "checkpoints"
    newest, older = rolling_paths(ckdir)
    newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])  # a torn write (e.g. a full disk)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert latest_checkpoint(ckdir).path == older
        resumed = train(_config(), scenes, tmp_path / "cut", resume=True)
    messages = [str(w.message) for w in caught]
    assert any(newest.name in m and "using the previous checkpoint" in m for m in messages), messages
    for (key, x), (_, y) in zip(full.model.state_dict().items(), resumed.model.state_dict().items()):
        assert torch.equal(x, y), key
    assert resumed.history == full.history


@pytest.fixture(scope="module")
def uninterrupted(scenes, tmp_path_factory):
    return train(_config(), scenes, tmp_path_factory.mktemp("uninterrupted"))


def _interrupted(scenes, folder, at=5):
    def stop(step, total, logs):
        if step == at:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(_config(), scenes, folder, progress=stop)
    return rolling_paths(folder / "checkpoints")


def _signed_edit(path, field, change):
    """Rewrite ``path`` with its JSON metadata ``field`` changed by ``change`` and the checksum recomputed."""
    from safetensors import safe_open
    from safetensors.torch import save_file

    from socialpose_core.engine.checkpoint import checksum

    with safe_open(str(path), framework="pt") as f:
        tensors, meta = {k: f.get_tensor(k) for k in f.keys()}, dict(f.metadata())
    value = json.loads(meta[field])
    change(value)
    meta[field] = json.dumps(value)
    meta["checksum"] = checksum(tensors, meta)
    save_file(tensors, str(path), metadata=meta)


def _edit_bytes(path, old: bytes, new: bytes):
    """An edit of the file's header (a metadata value), its checksum left as it was."""
    data = path.read_bytes()
    assert old in data
    path.write_bytes(data.replace(old, new, 1))


DAMAGE = {
    "edited, checksum not updated": (lambda p: _edit_bytes(p, b'\\"lr\\": 0.001', b'\\"lr\\": 0.002'), "checksum mismatch"),
    "config out of range": (lambda p: _signed_edit(p, "config", lambda c: c["backbone_config"].update(hidden=-1)),
                            "backbone_config.hidden"),
    "config not a config": (lambda p: _signed_edit(p, "config", lambda c: c.update(pose="4d")), "config field 'pose'"),
    "training position": (lambda p: _signed_edit(p, "train_state", lambda s: s.update(step=-1)), "train_state.step"),
    "optimiser state": (lambda p: _signed_edit(p, "optimizers", lambda o: o[0]["param_groups"][0].update(lr="x")),
                        "optimizers[0]"),
}


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_a_newest_checkpoint_with_bad_metadata_falls_back_to_the_previous_one(tmp_path, scenes, uninterrupted, damage):
    spoil, words = DAMAGE[damage]
    newest, older = _interrupted(scenes, tmp_path / "cut")
    spoil(newest)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        resumed = train(_config(), scenes, tmp_path / "cut", resume=True)
    messages = [str(w.message) for w in caught if newest.name in str(w.message)]
    assert len(messages) == 1 and words in messages[0] and messages[0].endswith("using the previous checkpoint"), messages
    assert "\n" not in messages[0]
    for (key, x), (_, y) in zip(uninterrupted.model.state_dict().items(), resumed.model.state_dict().items()):
        assert torch.equal(x, y), key
    assert resumed.history == uninterrupted.history


def test_with_every_checkpoint_damaged_the_run_starts_afresh(tmp_path, scenes, uninterrupted):
    paths = _interrupted(scenes, tmp_path / "cut")
    for path in paths:
        _signed_edit(path, "train_state", lambda s: s.update(epoch="first"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        resumed = train(_config(), scenes, tmp_path / "cut", resume=True)
    assert str(caught[-1].message).endswith("no earlier checkpoint: starting afresh")
    assert resumed.history == uninterrupted.history


def test_a_refusal_after_the_weights_were_loaded_leaves_no_trace(tmp_path, scenes, uninterrupted, monkeypatch):
    _interrupted(scenes, tmp_path / "cut")

    calls, load = [], Adam.load_state_dict

    def refuse(self, state):  # the two checkpoints' states (after their weights were loaded); not the fresh one
        calls.append(1)
        if len(calls) <= 2:
            raise ValueError("loaded group has a different size")
        load(self, state)

    monkeypatch.setattr(Adam, "load_state_dict", refuse)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        resumed = train(_config(), scenes, tmp_path / "cut", resume=True)
    assert "optimiser state does not fit" in str(caught[0].message)
    assert str(caught[-1].message).endswith("starting afresh")
    for (key, x), (_, y) in zip(uninterrupted.model.state_dict().items(), resumed.model.state_dict().items()):
        assert torch.equal(x, y), key


def test_a_valid_but_different_config_is_still_refused_not_skipped(tmp_path, scenes):
    from socialpose_core.engine.trainer import TrainingError

    newest, _ = _interrupted(scenes, tmp_path / "cut")
    _signed_edit(newest, "config", lambda c: c.update(lr=0.5))
    with pytest.raises(TrainingError, match="different configuration.*lr 0.5 vs 0.001"):
        train(_config(), scenes, tmp_path / "cut", resume=True)


def test_the_cli_says_it_in_one_line(tmp_path):
    from typer.testing import CliRunner

    from socialpose_core.cli import app

    args = ["train", "--budget", "smoke", "--max-steps", "4", "--checkpoint-every", "1", "--pose", "none",
            "--data-opt", "train=16", "--data-opt", "val=8", "--data-opt", "test=8", "--out", str(tmp_path), "--name", "r"]
    assert CliRunner().invoke(app, args).exit_code == 0
    newest = rolling_paths(tmp_path / "r" / "baseline" / "checkpoints")[0]
    _signed_edit(newest, "config", lambda c: c.update(batch_size=0))
    result = CliRunner().invoke(app, args + ["--resume"])
    assert result.exit_code == 0, result.output
    lines = [line for line in result.output.splitlines() if newest.name in line]
    assert len(lines) == 1 and lines[0].startswith("warning: ") and "config field 'batch_size'" in lines[0], result.output
    assert "Warning" not in result.output and "warnings.warn" not in result.output


# -- which folder --resume continues --------------------------------------------------------

def _run(folder, age):
    (folder / "baseline" / "checkpoints").mkdir(parents=True)
    file = folder / "baseline" / "checkpoints" / "last-00000002.safetensors"
    file.write_bytes(b"x")
    for path in (file, file.parent, file.parent.parent, folder):
        os.utime(path, (time.time() - age, time.time() - age))
    return folder


def test_resume_without_a_name_picks_the_run_that_wrote_last(tmp_path):
    from socialpose_core.engine.run import run_folder

    slug = "vanilla_lstm-3d-synthetic-small"
    assert run_folder(tmp_path, None, slug, resume=True) == tmp_path / slug  # nothing yet: a new run
    _run(tmp_path / slug, age=300)  # finished long ago
    killed = _run(tmp_path / f"{slug}-2", age=10)  # killed a moment ago
    _run(tmp_path / f"{slug}-x", age=0)  # another name
    _run(tmp_path / f"{slug}-2-3", age=0)
    assert run_folder(tmp_path, None, slug, resume=True) == killed
    assert run_folder(tmp_path, None, slug, resume=False) == tmp_path / f"{slug}-3"
    os.utime(tmp_path / slug / "baseline" / "checkpoints" / "last-00000002.safetensors")  # the base run wrote since
    assert run_folder(tmp_path, None, slug, resume=True) == tmp_path / slug
    assert run_folder(tmp_path, "mine", slug, resume=True) == tmp_path / "mine"


def test_resume_without_a_name_continues_the_killed_second_run(tmp_path):
    from socialpose_core.engine.run import compare

    options = dict(pose="none", budget="smoke", data_options={"train": "24", "val": "8", "test": "8"}, root=tmp_path,
                   checkpoint_every=2)
    first = compare("vanilla_lstm", say=lambda _: None, **options)
    finished = (first.folder / "metrics.json").stat().st_mtime_ns

    def stopper(label):
        def stop(step, total, logs):
            if step == 3:
                raise KeyboardInterrupt
        return stop

    with pytest.raises(KeyboardInterrupt):
        compare("vanilla_lstm", say=lambda _: None, progress=stopper, **options)
    killed = first.folder.with_name(first.folder.name + "-2")
    assert rolling_paths(killed / "baseline" / "checkpoints") and not (killed / "metrics.json").exists()
    said = []
    resumed = compare("vanilla_lstm", resume=True, say=said.append, **options)
    assert resumed.folder == killed and (killed / "metrics.json").is_file()
    assert (first.folder / "metrics.json").stat().st_mtime_ns == finished
    assert said[0] == f"--resume: continuing {killed}, the most recent run of {first.folder.name}"
