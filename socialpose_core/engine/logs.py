"""Training logs in the run folder: ``steps.csv`` (one row per logged step), ``validation.jsonl``
(one line per validation) and, with ``log="tensorboard"``, TensorBoard event files.

Each row is flushed as it is written, so a killed run keeps every row up to its last step. A
resumed run first drops the rows past the checkpoint it starts from (the steps it takes again),
so the files hold each step once. On a GPU the losses reach the host every ``sync_every`` steps:
``steps.csv`` has a row at each of those steps.
"""

from __future__ import annotations

import csv
import io
import json
import os
import time
from pathlib import Path
from typing import Optional

from socialpose_core.engine.config import LOG_KINDS, ConfigError

STEPS = "steps.csv"
VALIDATION = "validation.jsonl"
TENSORBOARD = "tensorboard"
FIXED = ("step", "epoch")
RATES = ("lr", "scenes_per_s")


def _keep_lines(path: Path, keep) -> None:
    """Rewrite ``path`` atomically with the complete lines ``keep(line)`` accepts (a killed writer's
    unfinished last line is dropped)."""
    if not path.is_file():
        return
    text = path.read_text(encoding="utf-8")
    lines = text.split("\n")[:-1]  # the part after the last newline is unfinished
    kept = [line for i, line in enumerate(lines) if keep(i, line)]
    tmp = path.with_name(f".tmp-{path.name}")
    tmp.write_text("".join(line + "\n" for line in kept), encoding="utf-8")
    os.replace(tmp, path)


def _step_of_row(i: int, line: str) -> Optional[int]:
    try:
        return int(line.split(",", 1)[0])
    except ValueError:
        return None


def _step_of_json(line: str) -> Optional[int]:
    try:
        return int(json.loads(line)["step"])
    except (ValueError, KeyError, TypeError):
        return None


def tensorboard_writer(folder: Path, purge_step: Optional[int]):
    """A SummaryWriter in ``folder`` (tensorboard is an optional extra: one clear error without it)."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        raise ConfigError("--log tensorboard: the tensorboard package is not installed "
                          "(pip install tensorboard, or the socialpose[tensorboard] extra)") from None
    return SummaryWriter(log_dir=str(folder), purge_step=purge_step)


class TrainingLog:
    """The logs of one model's training in ``folder``, continued from ``resume_step`` (None: a new run).

    ``enabled`` False (ranks other than 0) makes every call a no-op."""

    def __init__(self, folder, resume_step: Optional[int] = None, log: Optional[str] = None,
                 enabled: bool = True, clock=time.monotonic):
        self.enabled = enabled
        self.clock = clock
        self.columns: Optional[list[str]] = None
        self.writer = None
        self._scenes = 0
        if not enabled:
            return
        if log is not None and log not in LOG_KINDS:
            raise ConfigError(f"--log {log!r}: expected one of {', '.join(LOG_KINDS)}")
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        last = -1 if resume_step is None else resume_step
        steps, validation = self.folder / STEPS, self.folder / VALIDATION
        if steps.is_file():
            header, complete, _ = steps.read_text(encoding="utf-8").partition("\n")
            self.columns = header.split(",") if complete and header.startswith("step,") else None
        _keep_lines(steps, lambda i, line: self.columns is not None and (
            i == 0 or (_step_of_row(i, line) is not None and _step_of_row(i, line) <= last)))
        _keep_lines(validation, lambda i, line: (_step_of_json(line) or 0) <= last and _step_of_json(line) is not None)
        if self.columns is None and steps.is_file():
            steps.unlink()
        if log == "tensorboard":
            self.writer = tensorboard_writer(self.folder / TENSORBOARD, None if resume_step is None else resume_step + 1)
        self._since = self.clock()

    def trained(self, scenes: int):
        """Count the scenes of one optimiser step (for scenes/s)."""
        self._scenes += scenes

    def step(self, step: int, epoch: int, losses: Optional[dict], lr: Optional[float]):
        """One row of steps.csv (the losses of the step just taken; scenes/s since the last row)."""
        if not self.enabled:
            return
        now = self.clock()
        rate = self._scenes / (now - self._since) if now > self._since else None
        self._since, self._scenes = now, 0
        values = {"step": step, "epoch": epoch, **{k: float(v) for k, v in (losses or {}).items()},
                  "lr": lr, "scenes_per_s": rate}
        if self.columns is None:
            self.columns = list(FIXED) + sorted(k for k in values if k not in FIXED + RATES) + list(RATES)
            self._append(STEPS, ",".join(self.columns) + "\n")
        row = io.StringIO()
        csv.writer(row, lineterminator="\n").writerow(["" if values.get(c) is None else values[c] for c in self.columns])
        self._append(STEPS, row.getvalue())
        if self.writer is not None:
            for key, value in values.items():
                if key not in FIXED and value is not None:
                    self.writer.add_scalar(f"train/{key}", value, step)

    def validation(self, entry: dict):
        """One line of validation.jsonl (step, epoch, val_ade, best so far, stale count)."""
        if not self.enabled:
            return
        self._append(VALIDATION, json.dumps(entry, sort_keys=True) + "\n")
        if self.writer is not None:
            self.writer.add_scalar("val/ade", entry["val_ade"], entry["step"])
            self.writer.flush()

    def _append(self, name: str, text: str):
        with open(self.folder / name, "a", encoding="utf-8") as f:
            f.write(text)
            f.flush()

    def close(self):
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def read_steps(folder) -> list[dict]:
    """The rows of a run's steps.csv (numbers as floats, empty cells as None)."""
    path = Path(folder) / STEPS
    if not path.is_file():
        return []
    with open(path, encoding="utf-8", newline="") as f:
        return [{k: (float(v) if v not in ("", None) else None) for k, v in row.items()}
                for row in csv.DictReader(f)]


def read_validation(folder) -> list[dict]:
    path = Path(folder) / VALIDATION
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
