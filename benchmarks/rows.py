"""Resumable benchmark tables: each row's result is kept in a JSON file next to the Markdown it
regenerates, so a long table fills across sessions and a killed script loses at most one row."""

from __future__ import annotations

import json
import os
import platform
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SHARED_DATA = HERE.parents[1] / "shared" / "data"


class Rows:
    def __init__(self, name: str):
        self.path = HERE / "results" / f"{name}.json"
        self.rows: dict[str, dict] = json.loads(self.path.read_text()) if self.path.is_file() else {}
        self._added: set[str] = set()

    def done(self, key: str) -> bool:
        return key in self.rows

    def add(self, key: str, values: dict):
        # the file wins for every row but those this process added: rows another process added or
        # remeasured since this one read the file (two scripts filling one table) are kept
        self.rows[key] = {"threads": _torch_threads(), **values}
        self._added.add(key)
        if self.path.is_file():
            self.rows = {**json.loads(self.path.read_text()), **{k: self.rows[k] for k in self._added}}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, suffix=".json")
        with os.fdopen(fd, "w") as f:
            json.dump(self.rows, f, indent=1, sort_keys=True)
        os.replace(tmp, self.path)

    def fill(self, todo, measure, write, minutes: float):
        """Measure every ``(key, args)`` of ``todo`` not done yet as ``measure(*args)``, saving the row
        and rewriting the table (``write(self)``) after each; no new row starts after ``minutes``."""
        deadline = Deadline(minutes)
        for key, args in todo:
            if self.done(key):
                continue
            if deadline.passed():
                print("time box reached; rerun to continue")
                break
            print(f"{key} …", flush=True)
            self.add(key, measure(*args))
            write(self)
        write(self)


def cpu_name() -> str:
    """The CPU's model name (from /proc/cpuinfo where there is one)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _torch_threads() -> int:
    import torch

    return torch.get_num_threads()


def machine(rows: "Rows | None" = None) -> str:
    """The machine, with the torch thread count the rows were measured at (each row records its own;
    without rows, this process's)."""
    import torch

    if rows is None:
        threads = str(_torch_threads())
    else:
        counts = sorted({r.get("threads") for r in rows.rows.values()}, key=str)
        threads = " or ".join("unrecorded" if c is None else str(c) for c in counts) + " (per row)" * (len(counts) > 1)
    return (f"{cpu_name()}, {os.cpu_count()} cores, torch {torch.__version__}, torch threads {threads}, "
            f"Python {platform.python_version()}")


class Deadline:
    """Stop starting new rows after ``minutes`` so one invocation stays within its time box."""

    def __init__(self, minutes: float):
        self.end = time.monotonic() + 60 * minutes

    def passed(self) -> bool:
        return time.monotonic() > self.end


def fmt(value, digits: int = 2) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def gain(base, other) -> str:
    if base is None or other is None or base == 0:
        return "–"
    return f"{(other - base) / base * 100:+.1f} %"
