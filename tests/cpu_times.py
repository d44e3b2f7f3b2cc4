"""Where the suite's time goes, in CPU seconds (robust on a shared machine, unlike wall time).

    PYTHONPATH=tests:$PYTHONPATH SOCIALPOSE_TEST_TIMES=DIR python -m pytest -p cpu_times ...
    python tests/cpu_times.py DIR [N]     # the N (20) costliest files, then the N costliest tests

Each pytest process (each xdist worker) appends one JSON line per test to DIR/<worker>.jsonl:
its node id, wall seconds and CPU seconds (the process's own, every thread, plus the subprocesses
it waited for) from setup to teardown, so a module fixture counts on the test that first needs it.
Not a test module (no ``test_`` prefix).
"""

from __future__ import annotations

import collections
import json
import os
import resource
import sys
import time
from pathlib import Path


def _cpu() -> float:
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def pytest_runtest_protocol(item, nextitem):
    item._cpu_times_start = (time.perf_counter(), _cpu())


def pytest_runtest_makereport(item, call):
    if call.when != "teardown" or not os.environ.get("SOCIALPOSE_TEST_TIMES"):
        return
    wall0, cpu0 = item._cpu_times_start
    folder = Path(os.environ["SOCIALPOSE_TEST_TIMES"])
    folder.mkdir(parents=True, exist_ok=True)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    row = {"test": item.nodeid, "wall": time.perf_counter() - wall0, "cpu": _cpu() - cpu0, "worker": worker}
    with open(folder / f"{worker}.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")


def summary(folder: Path, top: int = 20) -> str:
    rows = [json.loads(line) for path in sorted(folder.glob("*.jsonl")) for line in path.read_text().splitlines()]
    by_file: dict = collections.defaultdict(lambda: [0.0, 0.0, 0])
    by_worker: dict = collections.defaultdict(lambda: [0.0, 0.0])
    for r in rows:
        entry = by_file[r["test"].split("::")[0]]
        entry[0] += r["cpu"]
        entry[1] += r["wall"]
        entry[2] += 1
        by_worker[r["worker"]][0] += r["cpu"]
        by_worker[r["worker"]][1] += r["wall"]
    cpu, wall = sum(r["cpu"] for r in rows), sum(r["wall"] for r in rows)
    lines = [f"{len(rows)} tests: {cpu:.1f} CPU s, {wall:.1f} wall s (summed over tests)"]
    lines += [f"  worker {w}: {c:.1f} CPU s, {t:.1f} wall s" for w, (c, t) in sorted(by_worker.items())]
    lines += ["", "| file | tests | CPU s | wall s |", "|---|---|---|---|"]
    for name, (c, t, n) in sorted(by_file.items(), key=lambda kv: -kv[1][0])[:top]:
        lines.append(f"| {name} | {n} | {c:.1f} | {t:.1f} |")
    lines += ["", "| test | CPU s | wall s |", "|---|---|---|"]
    for r in sorted(rows, key=lambda r: -r["cpu"])[:top]:
        lines.append(f"| {r['test']} | {r['cpu']:.1f} | {r['wall']:.1f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(summary(Path(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else 20))
