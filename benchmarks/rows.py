"""Resumable benchmark tables: each row's result is kept in a JSON file next to the Markdown it
regenerates, so a long table fills across sessions and a killed script loses at most one row.

Every row records where it was measured (``Rows.add``, the one place): the HEAD commit, the code
files that differed from it (``dirty``), the machine and the torch thread count. Reports say which
commit(s) and machine(s) their rows come from (``provenance``) and show stale rows apart from the
current ones (``report``). From the command line:

    python benchmarks/rows.py stale TABLE [--match GLOB ...] [--exclude GLOB ...] --reason TEXT
    python benchmarks/rows.py backfill TABLE   # rows without a commit: the commit that stored them
    python benchmarks/rows.py note TABLE REPORT.md   # for a script that does not call report() yet

TABLE is a file name in benchmarks/results/ without ``.json``; GLOB matches row keys (fnmatch).
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Optional

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
SHARED_DATA = HERE.parents[1] / "shared" / "data"
# the files a measurement depends on: a change there since HEAD makes a row's commit inexact
CODE = (":(top)socialpose_core", ":(top)plugins", ":(top)adapters", ":(top,glob)benchmarks/*.py")
# a row's fields that say where and when it was measured, not what (ignored when its history is compared)
PROVENANCE = ("commit", "dirty", "machine", "threads", "stale", "commit_from", "recovered_from", "machine_from",
              "threads_from", "denormals_flushed", "extended")


class Rows:
    def __init__(self, name: str, path: Optional[Path] = None):
        self.path = path or HERE / "results" / f"{name}.json"
        self.rows: dict[str, dict] = json.loads(self.path.read_text()) if self.path.is_file() else {}
        self._added: set[str] = set()

    @classmethod
    def behind(cls, name: str, report: Path) -> "Rows":
        """The rows behind the report ``report``: benchmarks/results/NAME.json for the committed
        benchmarks/NAME.md, else ``report`` with the suffix .json (so ``--out`` elsewhere never
        touches the committed rows)."""
        committed = (HERE / f"{name}.md").resolve()
        return cls(name, None if Path(report).resolve() == committed else Path(report).with_suffix(".json"))

    def done(self, key: str) -> bool:
        """Measured, not stale and not failed (a stale or failed row is measured again)."""
        return key in self.rows and "stale" not in self.rows[key] and "error" not in self.rows[key]

    def add(self, key: str, values: dict):
        self.rows[key] = {**measured_on(), **values}
        self._save(key)

    def extend(self, key: str, values: dict):
        """Add values measured later (a control on the row's trained model) to a stored row, which
        keeps its provenance; where the new ones were measured goes under ``extended``."""
        self._merge()
        row, values = self.rows[key], dict(values)
        groups = {**row.get("groups", {}), **values.pop("groups", {})}
        where = measured_on()
        self.rows[key] = {**row, **values, "groups": groups,
                          "extended": {**row.get("extended", {}), **{k: where for k in values}}}
        self._save(key)

    def _merge(self):
        # the file wins for every row but those this process added: rows another process added or
        # remeasured since this one read the file (two scripts filling one table) are kept
        if self.path.is_file():
            self.rows = {**json.loads(self.path.read_text()), **{k: self.rows[k] for k in self._added}}

    def _save(self, *keys: str):
        self._added.update(keys)
        self._merge()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, suffix=".json")
        with os.fdopen(fd, "w") as f:
            json.dump(self.rows, f, indent=1, sort_keys=True)
        os.replace(tmp, self.path)

    def current(self) -> dict[str, dict]:
        return {k: r for k, r in self.rows.items() if "stale" not in r}

    def stale(self) -> dict[str, dict]:
        return {k: r for k, r in self.rows.items() if "stale" in r}

    def mark_stale(self, reason: str, match=("*",), exclude=()) -> list[str]:
        """Mark the rows whose key matches a ``match`` glob and no ``exclude`` glob stale (a row marked
        already keeps its earlier reasons); returns the keys marked."""
        self._merge()  # mark the rows as the file holds them now
        keys = [k for k in self.rows if any(fnmatch.fnmatchcase(k, m) for m in match)
                and not any(fnmatch.fnmatchcase(k, e) for e in exclude)]
        marked = []
        for key in keys:
            row = self.rows[key]
            old = row.get("stale", {}).get("reason", "")
            if reason in old.split("; "):
                continue
            row["stale"] = {"reason": f"{old}; {reason}" if old else reason,
                            "measured_at": row.get("commit", "unrecorded"), "marked_at": head()}
            marked.append(key)
        if marked:
            self._save(*marked)
        return marked

    def backfill(self) -> list[str]:
        """Give each row without a commit the first commit whose version of this file holds the row
        with its present values (threads and provenance aside), else "unrecorded"."""
        self._merge()
        missing = [k for k, r in self.rows.items() if "commit" not in r]
        history = git("log", "--reverse", "--follow", "--name-only", "--format=%H", "--",
                      str(self.path.relative_to(REPO))) or ""
        versions = []  # (commit, that commit's rows)
        lines = [line for line in history.splitlines() if line.strip()]
        for sha, path in zip(lines[::2], lines[1::2]):
            text = git("show", f"{sha}:{path}")
            versions.append((sha, _rows_of(text)))
        for key in missing:
            now = _measured(self.rows[key])
            sha = next((c for c, old in versions if key in old and _measured(old[key]) == now), "unrecorded")
            self.rows[key].update(commit=sha, dirty=None, commit_from="the commit that stored the row")
        if missing:
            self._save(*missing)
        return missing

    def fill(self, todo, measure, write, minutes: float, errors=None):
        """Measure every ``(key, args)`` of ``todo`` not done yet as ``measure(*args)``, saving the row
        and rewriting the table (``write(self)``) after each; no new row starts after ``minutes``.
        ``errors()``: the exception types that fail one row (kept as ``{"error": message}``, measured
        again by the next run) rather than the whole run."""
        deadline = Deadline(minutes)
        failing = errors() if errors else ()
        for key, args in todo:
            if self.done(key):
                continue
            if deadline.passed():
                print("time box reached; rerun to continue")
                break
            print(f"{key} …", flush=True)
            try:
                values = measure(*args)
            except failing as exc:
                print(f"{key}: {type(exc).__name__}: {exc}", flush=True)
                values = {"error": f"{type(exc).__name__}: {exc}"}
            self.add(key, values)
            write(self)
        write(self)


def _rows_of(text: str | None) -> dict:
    try:
        rows = json.loads(text) if text else {}
    except ValueError:
        return {}
    return rows if isinstance(rows, dict) else {}


def _measured(row) -> dict:
    return {k: v for k, v in row.items() if k not in PROVENANCE} if isinstance(row, dict) else row


# -- where a row is measured ------------------------------------------------------------------


def git(*args: str) -> str | None:
    try:
        return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None


def head() -> str:
    return (git("rev-parse", "HEAD") or "").strip() or "unrecorded"


def measured_on() -> dict:
    """The commit, the code files that differ from it (None: unknown), the machine and the threads."""
    import torch

    status = git("status", "--porcelain", "--", *CODE)
    return {"commit": head(), "dirty": None if status is None else sorted(line[3:] for line in status.splitlines()),
            "threads": torch.get_num_threads(), "denormals_flushed": True,
            "machine": {"cpu": cpu_name(), "cores": os.cpu_count(), "torch": torch.__version__,
                        "python": platform.python_version(),
                        "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}}


def cpu_name() -> str:
    """The CPU's model name (from /proc/cpuinfo where there is one)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


# -- what a report says about its rows --------------------------------------------------------


def commit_text(row: dict) -> str:
    sha = row.get("commit", "unrecorded")
    if sha == "unrecorded":
        return "commit unrecorded"
    dirty = row.get("dirty")
    if row.get("recovered_from"):
        state = f"recovered from {row['recovered_from']}"
    elif dirty is None:
        state = "stored at this commit; its code state then unrecorded" if row.get("commit_from") else "code state unrecorded"
    elif not dirty:
        state = "code as committed"
    else:
        state = f"code changed in {len(dirty)} file(s): " + ", ".join(dirty[:3]) + (" …" if len(dirty) > 3 else "")
    return f"commit `{sha[:10]}` ({state})"


def machine_text(row: dict) -> str:
    m, threads = row.get("machine"), row.get("threads")
    parts = [] if not m else [m.get("cpu"), m.get("cores") and f"{m['cores']} cores", m.get("torch") and f"torch {m['torch']}",
                              m.get("python") and f"Python {m['python']}", m.get("gpu") and f"GPU {m['gpu']}"]
    where = ", ".join(p for p in parts if p) or "machine unrecorded"
    return f"{where}, torch threads {'unrecorded' if threads is None else threads}"


# Training flushes float denormals from this commit on (docs/training.md, "Denormals"); rows record
# it (``measured_on``), and the rows of before are those without the mark.
DENORMALS_FLUSHED_SINCE = "fdf788f90f4ca9cbe409ece700b69e9b7205ac32"


def flushed_denormals(row: dict) -> bool | None:
    """Whether ``row``'s training ran with denormals flushed (None: a row that trained nothing)."""
    return bool(row.get("denormals_flushed")) if row.get("steps") else None


def denormals_text(rows: dict[str, dict]) -> list[str]:
    """A line where some rows trained before the denormal flush and some after."""
    flushed = {key: flushed_denormals(row) for key, row in rows.items()}
    before = sorted(k for k, f in flushed.items() if f is False)
    if not before or True not in flushed.values():
        return []
    return [f"Trained before training flushed float denormals (`{DENORMALS_FLUSHED_SINCE[:10]}`, docs/training.md, "
            f"\"Denormals\"): {', '.join(before)}; the other trained rows after. The flush changes values below "
            "1.2e-38 only, as another CPU's rounding does, so the rows are compared as rows of two machines are.", ""]


def provenance(rows: dict[str, dict]) -> list[str]:
    """Which commit(s) and machine(s) ``rows`` were measured on, saying so when there are several."""
    lines = []
    for label, text in (("commit", commit_text), ("machine", machine_text)):
        groups: dict[str, list[str]] = {}
        for key in sorted(rows):
            groups.setdefault(text(rows[key]), []).append(key)
        if len(groups) == 1:
            lines.append(f"Measured on: {next(iter(groups))} (every row).")
        elif groups:
            lines.append(f"Measured on **{len(groups)} different {label}s**"
                         + (" (or code states)" if label == "commit" else " (or thread counts)") + ":")
            lines += [f"- {t}: {', '.join(keys)}" for t, keys in groups.items()]
        lines.append("")
    if any("machine_from" in r for r in rows.values()):
        lines += ["The machine (and, where a row lacks it, the thread count) of a row stored before rows recorded "
                  "them is the one its report named at the commit that stored it.", ""]
    lines += denormals_text(rows)
    return lines[:-1]


def stale_banner(row: dict) -> str | None:
    s = row.get("stale")
    return None if s is None else (f"**Stale** ({s['reason']}; measured at `{s['measured_at'][:10]}`, marked at "
                                   f"`{s['marked_at'][:10]}`): rerun to replace.")


def stale_reasons(stale: dict[str, dict]) -> list[str]:
    """One line per reason and measuring commit, naming its rows."""
    reasons: dict[str, list[str]] = {}
    for key, r in sorted(stale.items()):
        reasons.setdefault(f"{r['stale']['reason']}; measured at `{r['stale']['measured_at'][:10]}`", []).append(key)
    return [f"- {reason}: {', '.join(keys)}" for reason, keys in reasons.items()]


def report(rows: Rows, table, notes=()) -> list[str]:
    """``table(rows)`` of the current rows and the ``notes`` lines, then, apart under their own
    heading, the table of the stale rows with each reason and the commit they were measured at; then
    where the rows come from."""
    current, stale = rows.current(), rows.stale()
    lines = table(current) if current else ["No current rows: every measured row is stale (below)." if stale
                                            else "No rows measured yet."]
    lines += list(notes)
    if stale:
        lines += ["", f"## Stale rows ({len(stale)} of {len(rows.rows)}): not current, rerun to replace", "",
                  *stale_reasons(stale), "", *table(stale)]
    return lines + ["", "## Where the rows were measured", "", *provenance(rows.rows)]


NOTE = "<!-- rows.py note: {} -->"


def note(rows: Rows, markdown: Path):
    """Put the stale rows and where the rows come from into a report its script wrote without
    ``report``: a banner under its title and a section at its end (both replaced on each call)."""
    text = markdown.read_text()
    for part in ("banner", "provenance"):
        start, end = NOTE.format(part), NOTE.format("end " + part)
        while start in text:
            text = text[:text.index(start)] + text[text.index(end) + len(end):].lstrip("\n")
    title, _, rest = text.partition("\n")
    stale = rows.stale()
    banner = "\n".join([f"**{len(stale)} of the {len(rows.rows)} rows of this report are stale** (its figures "
                         "included; rerun to replace them):", "", *stale_reasons(stale)])
    head = f"{title}\n\n{NOTE.format('banner')}\n{banner}\n{NOTE.format('end banner')}\n" if stale else title + "\n"
    tail = "\n".join(["", NOTE.format("provenance"), "## Where the rows were measured", "", *provenance(rows.rows),
                      NOTE.format("end provenance"), ""])
    markdown.write_text(head + rest.rstrip("\n") + "\n" + tail)


class Deadline:
    """Stop starting new rows after ``minutes`` so one invocation stays within its time box."""

    def __init__(self, minutes: float):
        self.end = time.monotonic() + 60 * minutes

    def passed(self) -> bool:
        return time.monotonic() > self.end


# -- measuring one model of a row on the current code ----------------------------------------------

# the code a run's result depends on besides the training code (code_digest.training_modules): the readers
READING_MODULES = ("socialpose_core.datasets", "socialpose_core.scene")
RUN_MARK = "measured_with.json"
ALL_SCENES = 10**9  # a table scores every test scene, beyond any budget's cap
# stopped_by values (engine/stopping.STOPPED_BY) that mean a cap ended the training, not convergence;
# row_cap: a row capped by this file's earlier own --row-minutes (before the trainer's max_seconds)
CAP_REASONS = ("steps", "time", "row_cap")


class StaleRun(RuntimeError):
    """A run folder trained by other code than this: resuming it would report that code's model."""


def run_digest(backbone: str) -> str:
    """12 hex digits over the code that trains ``backbone`` and reads its data."""
    from socialpose_core.engine.code_digest import source_digest, training_modules

    return source_digest(sorted(set(training_modules(backbone)) | set(READING_MODULES)))


def claim_run(folder: Path, digest: str) -> Path:
    """``folder`` for a run of the code ``digest``: refused (StaleRun) when it holds a run of other code
    or one whose code is unrecorded, so ``resume`` only ever continues this code's run."""
    folder = Path(folder)
    mark = folder / RUN_MARK
    if mark.is_file():
        recorded = json.loads(mark.read_text())
        if recorded.get("digest") != digest:
            raise StaleRun(f"{folder}: trained by code {recorded.get('digest')} (commit "
                           f"{str(recorded.get('commit'))[:10]}), not this code ({digest}); delete it to remeasure")
        return folder
    if folder.is_dir() and any(folder.iterdir()):
        raise StaleRun(f"{folder}: holds a run whose code is unrecorded (no {RUN_MARK}); delete it to remeasure")
    folder.mkdir(parents=True, exist_ok=True)
    mark.write_text(json.dumps({"digest": digest, "commit": head()}, indent=1))
    return folder


class WallClock:
    """A row's wall time (training, testing, reading the data), kept in its run folder so that a killed
    row resumed later goes on counting."""

    def __init__(self, folder: Path):
        self.path = Path(folder) / "wall_seconds.json"
        self.before = json.loads(self.path.read_text())["seconds"] if self.path.is_file() else 0.0
        self.start = time.perf_counter()

    def seconds(self) -> float:
        return self.before + time.perf_counter() - self.start

    def save(self):
        self.path.write_text(json.dumps({"seconds": self.seconds()}))

    def progress(self, _label):
        last = [time.perf_counter()]

        def tick(step, total, logs):
            if time.perf_counter() - last[0] > 30:
                self.save()
                last[0] = time.perf_counter()
        return tick


def measure_model(backbone: str, pose: str, data: str, options: dict, budget: str, seed: int, root: Path, name: str,
                  metrics=("ade", "fde"), block=None, row_minutes: float | None = None,
                  backbone_config: dict | None = None) -> dict:
    """Train (or resume) one model on the current code and score every test scene: the overall means,
    each metric's per-group sums for the bootstrap (``stats.group_sums``), steps, wall time and what
    stopped the training (``stopped_by``; ``capped`` when a cap ended it). ``row_minutes`` replaces the
    budget's wall-clock cap on training (TrainConfig.max_seconds, counted across resumes: keep it the
    same when a row is resumed, or the run starts again). ``backbone_config``: settings other than the
    backbone's recipe (none: the recipe's). A pose model's row also holds ``SHUFFLED``, its ADE with
    every test scene's pose taken from another scene (``pose_control``)."""
    from socialpose_core.engine.run import compare

    digest = run_digest(backbone)
    folder = claim_run(Path(root) / f"{name}-{digest}", digest)
    clock = WallClock(folder)
    label = "baseline" if pose == "none" else "pose"
    overrides = {} if row_minutes is None else {"max_seconds": 60 * row_minutes}
    if backbone_config:
        overrides["backbone_config"] = dict(backbone_config)
    result = compare(backbone, pose=pose, data=data, data_options=dict(options), budget=budget, seed=seed,
                     max_test=ALL_SCENES, name=folder.name, root=folder.parent, resume=True,
                     baseline=pose == "none", say=lambda *_: None, progress=clock.progress, **overrides)
    label = label if label in result.models else next(iter(result.models))  # data without this pose: the note says so
    trained = result.models[label]
    stopped = getattr(trained, "stopped_by", None) or stopped_by(trained.metrics, folder, label)
    values, modes, scenes = scene_values(trained.model, trained.config, data, options, metrics)
    clock.save()
    out = {"backbone": backbone, "pose": pose, "seed": seed, "budget": budget, "digest": digest, "run": str(folder),
           "steps": trained.steps, "best_step": getattr(trained, "best_step", None), "stopped_by": stopped,
           "capped": stopped in CAP_REASONS, "row_minutes": row_minutes, "seconds": clock.seconds(),
           "modes": modes, "test_scenes": len(scenes)}
    if label == "pose":
        values[SHUFFLED] = pose_control(trained.model, trained.config, scenes)
    out.update(summed(values, scenes, block))
    return out


# the ADE of a pose model given each test scene's pose from another scene: the control of whether it reads pose
SHUFFLED = "ade_pose_shuffled"
POSE_FIELDS = ("pose3d", "joint_valid3d", "pose2d", "joint_valid2d")


def summed(values: dict, scenes, block=None) -> dict:
    """Each metric's mean over the scenes where it applies and its per-group sums for the bootstrap."""
    import stats

    groups = [stats.group_of(s.meta.dataset, s.meta.scene_id, block) for s in scenes]
    out = {"groups": {}}
    for metric, v in values.items():
        finite = v[np.isfinite(v)]
        out[metric] = float(finite.mean()) if len(finite) else None
        out["groups"][metric] = stats.group_sums(v, groups)
    return out


def shuffled_pose(scenes, seed: int = 0) -> list:
    """The scenes, each with the pose (both kinds, with their joint masks) of another scene of the
    same shape: a seeded permutation within each group of scenes whose pose arrays are alike."""
    import attrs

    rng = np.random.default_rng(seed)
    alike: dict = {}
    for i, scene in enumerate(scenes):
        shape = tuple(None if getattr(scene, f) is None else getattr(scene, f).shape for f in POSE_FIELDS)
        alike.setdefault(shape, []).append(i)
    out = list(scenes)
    for members in alike.values():
        for i, j in zip(members, rng.permutation(members)):
            out[i] = attrs.evolve(scenes[i], **{f: getattr(scenes[j], f) for f in POSE_FIELDS})
    return out


def pose_control(model, config, scenes) -> np.ndarray:
    """The ADE per scene (numpy) of ``model`` when every scene carries another scene's pose (``shuffled_pose``)."""
    from socialpose_core.engine.evaluate import per_scene_metrics
    from socialpose_core.plugins import get_manager

    values, _ = per_scene_metrics(model, config, shuffled_pose(scenes), {"ade": get_manager().metrics["ade"]})
    return values["ade"].numpy()


def stopped_by(metrics: dict, folder: Path, label: str):
    """What ended the training, as the trainer recorded it (None where it records nothing)."""
    for source in (metrics, *(_json(folder / name).get(label, {}) for name in ("training.json", "metrics.json"))):
        for key in ("stopped_by", "training"):
            value = source.get(key)
            if isinstance(value, dict):
                value = value.get("stopped_by")
            if value:
                return value
    return None


def _json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def test_scenes(config, data: str, options: dict) -> list:
    """The test split of ``data`` (read with ``options``) as ``config`` splits it."""
    from socialpose_core.engine.run import load_data
    from socialpose_core.engine.trainer import split_scenes

    return split_scenes(config, load_data(data, options))["test"]


def scene_values(model, config, data: str, options: dict, metrics):
    """Each metric per test scene (numpy, NaN where it does not apply), the model's modes, the scenes."""
    from socialpose_core.engine.evaluate import per_scene_metrics
    from socialpose_core.plugins import get_manager

    scenes = test_scenes(config, data, options)
    registry = get_manager().metrics
    values, modes = per_scene_metrics(model, config, scenes, {m: registry[m] for m in metrics})
    return {m: v.numpy() for m, v in values.items()}, modes, scenes


def table_errors(rows: Rows) -> list[str]:
    """The rows whose last measurement failed, with the error (each is measured again by the next run)."""
    failed = {k: r["error"] for k, r in sorted(rows.rows.items()) if "error" in r}
    return ["", f"## Rows that failed ({len(failed)}; measured again by the next run)", "",
            *[f"- {k}: {e}" for k, e in failed.items()]] if failed else []


def stop_text(row: dict) -> str:
    """How a row's training ended: converged (patience), capped (steps or time), or ran its schedule (epochs)."""
    reason = row.get("stopped_by")
    if not reason:
        return "unrecorded"
    if reason in CAP_REASONS:
        return f"capped ({reason})"
    return "converged (patience)" if reason == "patience" else f"ran its schedule ({reason})"


def seeds_stop_text(seeds: dict) -> str:
    """How each seed's training ended, its optimiser steps and wall time: ``{seed: row}`` in one cell."""
    return "; ".join(f"seed {s}: {stop_text(r)}, {r.get('steps', '–')} steps, {(r.get('seconds') or 0) / 60:.0f} min"
                     for s, r in sorted(seeds.items()))


def fmt(value, digits: int = 2) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def gain(base, other) -> str:
    if base is None or other is None or base == 0:
        return "–"
    return f"{(other - base) / base * 100:+.1f} %"


def main(argv=None):
    parser = argparse.ArgumentParser(description="mark rows stale, or backfill their commits from git history")
    sub = parser.add_subparsers(dest="command", required=True)
    stale = sub.add_parser("stale", help="mark rows stale")
    stale.add_argument("table")
    stale.add_argument("--match", action="append", help="a glob on row keys; repeatable (default every row)")
    stale.add_argument("--exclude", action="append", default=[], help="a glob of rows to leave; repeatable")
    stale.add_argument("--reason", required=True)
    backfill = sub.add_parser("backfill", help="record the commit that stored each row without one")
    backfill.add_argument("table")
    annotate = sub.add_parser("note", help="add the stale rows and their provenance to a report written without report()")
    annotate.add_argument("table")
    annotate.add_argument("markdown", type=Path)
    args = parser.parse_args(argv)
    rows = Rows(args.table)
    if not rows.path.is_file():
        parser.error(f"no table {rows.path}")
    if args.command == "note":
        note(rows, args.markdown)
    elif args.command == "stale":
        keys = rows.mark_stale(args.reason, args.match or ["*"], args.exclude)
        print(f"{rows.path.name}: {len(keys)} row(s) marked stale" + "".join(f"\n  {k}" for k in keys))
    else:
        keys = rows.backfill()
        print(f"{rows.path.name}: {len(keys)} row(s) backfilled"
              + "".join(f"\n  {k}: {rows.rows[k]['commit'][:10]}" for k in keys))


if __name__ == "__main__":
    main()
