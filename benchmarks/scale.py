"""Data-parallel throughput: 1 process against 2 processes (torch.distributed, gloo) → benchmarks/scale.md.

    python benchmarks/scale.py [--backbones vanilla_lstm,social_lstm] [--steps 40] [--batch 64] [--out PATH] [--report-only]

Each configuration trains the full-size model (budget ``tiny`` widths) on the synthetic crowd with
the same global batch and seed; rank 0 times every optimiser step and the table reports the
median step as scenes per second (global batch / step time), so validation pauses and start-up
do not count. Each configuration is a row of benchmarks/results/scale.json (``--report-only``
rewrites the Markdown from them; `--out PATH` writes the report there and its rows beside it). Ranks
are started the way ``socialpose train --nproc N`` starts them (torchrun's
environment variables); on a cluster the same training runs under torchrun across nodes:

    torchrun --nnodes 2 --nproc-per-node 8 --rdzv-backend c10d --rdzv-endpoint HOST:29500 \\
        -m socialpose_core.cli train --plugin vanilla_lstm --budget small
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from rows import Rows, report  # noqa: E402

CONFIGS = [(1, 1), (1, 2), (2, 1)]  # (processes, threads each)


def worker(backbone: str, steps: int, batch: int, out: str):
    """One rank: train ``steps`` steps and (rank 0) write the step times to ``out``."""
    import torch

    from socialpose_core.datasets import load_dataset
    from socialpose_core.engine import distributed
    from socialpose_core.engine.config import resolve_config
    from socialpose_core.engine.trainer import split_scenes, train
    from socialpose_core.plugins import get_manager

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    ctx = distributed.init_from_env()
    try:
        data = load_dataset("synthetic", {"train": str(batch * 8), "val": "16", "test": "16"})
        config = resolve_config(get_manager().backbone(backbone), pose="none", budget="tiny", data="synthetic",
                                max_steps=steps, batch_size=batch, epochs=1000, checkpoint_every=10 ** 6)
        stamps = []
        with tempfile.TemporaryDirectory() as folder:
            train(config, split_scenes(config, data), folder, progress=lambda step, total, logs: stamps.append(time.perf_counter()))
        if distributed.is_main():
            Path(out).write_text(json.dumps({"stamps": stamps, "world": ctx.world_size if ctx else 1}))
    finally:
        distributed.shutdown()


def measure(backbone: str, nproc: int, threads: int, steps: int, batch: int) -> float:
    """Median-step throughput in scenes/s of ``nproc`` ranks with ``threads`` threads each."""
    import socket

    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "times.json"
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        base = {**os.environ, "OMP_NUM_THREADS": str(threads), "WORLD_SIZE": str(nproc), "MASTER_ADDR": "127.0.0.1",
                "MASTER_PORT": str(port)}
        procs = [subprocess.Popen([sys.executable, __file__, "--worker", backbone, str(steps), str(batch), str(out)],
                                  env={**base, "RANK": str(r), "LOCAL_RANK": str(r)}) for r in range(nproc)]
        if any(p.wait() for p in procs):
            raise SystemExit(f"{backbone} with {nproc} processes failed")
        stamps = json.loads(out.read_text())["stamps"]
    deltas = sorted(b - a for a, b in zip(stamps[1:], stamps[2:]))  # the first steps warm up
    return batch / deltas[len(deltas) // 2]


def write(rows: Rows, out: Path):
    loads = [x for r in rows.rows.values() for x in r.get("load", [])]
    runs = sorted({(r["command"], r["steps"], r["batch"]) for r in rows.rows.values()})
    lines = [
        "# Data-parallel scaling", "",
        "Regenerate: `python benchmarks/scale.py` (`--report-only` rewrites this file from "
        "benchmarks/results/scale.json). Commands: " + ", ".join(f"`{c}`" for c, _, _ in runs) + ". "
        "Full-size models (budget `tiny` widths), trajectory only, synthetic crowd, global batch "
        + " or ".join(sorted({str(b) for _, _, b in runs})) + ", same seed for every row; throughput is the global "
        "batch over the median optimiser step on rank 0 (start-up, data generation and validation excluded). "
        "Threads: `OMP_NUM_THREADS` per process; gloo backend (CPU).", "",
        (f"Load average (1 min) before and after each row: {min(loads):.1f}–{max(loads):.1f}, on "
         f"{rows.rows[next(iter(rows.rows))].get('machine', {}).get('cores', '?')} cores: where it exceeds the core "
         "count, the ranks and threads time-share cores with other jobs and the ratios carry that noise."
         if loads else "Load average unrecorded."), "",
        "Two processes with one thread each against one process with two threads is the fair comparison "
        "on the same cores: data parallelism splits the batch, threads split each operator. Per step the ranks "
        "all-reduce the gradients once (one flat float64 buffer) plus a few scalars (loss, weights).", "",
        "On a real cluster the same command runs under torchrun across nodes, unchanged: every rank reads "
        "`RANK`, `WORLD_SIZE`, `LOCAL_RANK`, `MASTER_ADDR` and `MASTER_PORT`, takes its slice of every global "
        "batch and the result does not depend on the number of processes (tests/test_distributed.py):", "",
        "    torchrun --nnodes 2 --nproc-per-node 8 --rdzv-backend c10d --rdzv-endpoint HOST:29500 \\",
        "        -m socialpose_core.cli train --plugin vanilla_lstm --budget small", "",
        "`socialpose train --nproc N` is the single-machine shorthand (`torchrun --standalone --nproc-per-node N`).", "",
        *report(rows, table), "",
    ]
    out.write_text("\n".join(lines))


def table(rows: dict) -> list[str]:
    lines = ["| backbone | processes | threads each | scenes/s | vs 1×1 of its run |", "|---|---|---|---|---|"]
    for key, r in sorted(rows.items(), key=lambda kv: (kv[1]["backbone"], kv[1]["processes"], kv[1]["threads"])):
        base = rows.get(f"{r['backbone']} | 1x1")
        ratio = f"{r['scenes_s'] / base['scenes_s']:.2f}×" if base and base.get("run") == r.get("run") else "–"
        lines.append(f"| {r['backbone']} | {r['processes']} | {r['threads']} | {r['scenes_s']:.0f} | {ratio} |")
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backbones", default="vanilla_lstm,social_lstm")
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--out", default=str(HERE / "scale.md"))
    parser.add_argument("--report-only", action="store_true", help="rewrite the Markdown from the stored rows")
    args = parser.parse_args()
    rows = Rows.behind("scale", Path(args.out))  # --out elsewhere: its rows beside it
    command = "python benchmarks/scale.py" + "".join(f" {a}" for a in sys.argv[1:] if a != "--report-only")
    run = time.strftime("%Y-%m-%d %H:%M:%S")  # the ratios compare rows of one run only
    for backbone in [] if args.report_only else args.backbones.split(","):
        for nproc, threads in CONFIGS:
            load = os.getloadavg()[0]
            speed = measure(backbone, nproc, threads, args.steps, args.batch)
            rows.add(f"{backbone} | {nproc}x{threads}", {
                "backbone": backbone, "processes": nproc, "threads": threads, "scenes_s": speed, "steps": args.steps,
                "batch": args.batch, "command": command, "run": run, "load": [load, os.getloadavg()[0]]})
            print(f"{backbone} {nproc}x{threads}: {speed:.0f} scenes/s", flush=True)
    write(rows, Path(args.out))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        worker(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5])
    else:
        main()
