"""What flushing float denormals saves: AutoBots training steps on Bandai, as is against flushed.

    OMP_NUM_THREADS=1 python benchmarks/denormals.py [--poses none,3d] [--rounds 3] [--steps 4] [--report-only]

Training flushes denormals (docs/training.md, "Denormals"). This measures why: from the zoo's
converged AutoBots weights (``zoo:autobots-POSE-bandai``, where the modes have separated and the
backward meets denormals), ``--rounds`` rounds of ``--steps`` training steps each way on the same
batches of the entry's own Bandai training split, interleaved in one process on one thread (the
mode of the one thread is switched with ``torch.set_flush_denormal``), each round from the same
weights and a fresh optimiser. Also the share of the modules' output gradients that are denormal in
one more backward as is. Each row is stored in benchmarks/results/denormals.json; benchmarks/denormals.md
is rewritten after each. Take it alone on the machine: it is a timing.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rows import Rows, report  # noqa: E402
from speed import train_step  # noqa: E402

HERE = Path(__file__).resolve().parent
TABLE = "denormals"


def measure(pose: str, rounds: int, steps: int) -> dict:
    import torch

    from socialpose_core.engine.checkpoint import Checkpoint, resolve_checkpoint_path
    from socialpose_core.engine.run import load_data
    from socialpose_core.engine.trainer import make_batch, make_model, make_optimizers, split_scenes

    torch.set_num_threads(1)
    spec = f"zoo:autobots-{pose}-bandai"
    checkpoint = Checkpoint(resolve_checkpoint_path(spec))
    config = checkpoint.train_config()
    scenes = split_scenes(config, load_data(config.data, config.data_options))["train"]
    model = make_model(config)
    checkpoint.restore(model)
    start = copy.deepcopy(model.state_dict())
    size = config.batch_size
    batches = [make_batch(config, scenes[i * size:(i + 1) * size]) for i in range(rounds * steps)]

    def one_round(flush: bool, chunk: list) -> float:
        torch.set_flush_denormal(flush)
        model.load_state_dict(start)
        optimizers, _ = make_optimizers(model, config)
        began = time.perf_counter()
        for step, batch in enumerate(chunk):
            train_step(model, optimizers, config, batch, step)
        return (time.perf_counter() - began) / len(chunk)

    times = {False: [], True: []}
    try:
        for r in range(rounds):
            chunk = batches[r * steps:(r + 1) * steps]
            for flush in (False, True):
                times[flush].append(one_round(flush, chunk))
        denormal = denormal_share(model, batches[-1], torch)
    finally:
        torch.set_flush_denormal(False)
    as_is, flushed = sum(times[False]) / rounds, sum(times[True]) / rounds
    return {"entry": spec, "batch": size, "rounds": rounds, "steps_per_round": steps, "as_is_s": as_is, "flushed_s": flushed,
            "ratio": as_is / flushed, "denormal_share": denormal,
            "per_round_s": {"as_is": times[False], "flushed": times[True]}}


def denormal_share(model, batch, torch) -> float:
    """The share of the values of the gradients flowing out of the model's modules in one backward
    as is (every module's ``grad_output``) that are nonzero and below float32's smallest normal."""
    tiny, counts = torch.finfo(torch.float32).tiny, [0, 0]

    def count(module, grad_input, grad_output):
        for g in grad_output:
            if g is not None and g.dtype == torch.float32:
                counts[0] += int(((g != 0) & (g.abs() < tiny)).sum())
                counts[1] += g.numel()

    torch.set_flush_denormal(False)
    hook = torch.nn.modules.module.register_module_full_backward_hook(count)
    try:
        with warnings.catch_warnings():  # modules returning Features or a Prediction are not counted
            warnings.simplefilter("ignore", UserWarning)
            model.zero_grad(set_to_none=True)
            model.backbone.loss(model(batch), batch).backward()
    finally:
        hook.remove()
    return counts[0] / max(counts[1], 1)


def table(rows: dict) -> list[str]:
    lines = ["| model | batch | rounds × steps | step, as is (s) | step, flushed (s) | ratio | denormal gradient values |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for key, r in sorted(rows.items()):
        lines.append(f"| {key} (`{r['entry']}`) | {r['batch']} | {r['rounds']} × {r['steps_per_round']} | {r['as_is_s']:.2f} | "
                     f"{r['flushed_s']:.2f} | {r['ratio']:.2f}× | {r['denormal_share'] * 100:.1f} % |")
    return lines


def write(rows: Rows):
    lines = ["# Denormals: AutoBots on Bandai, as is against flushed", "",
             "Regenerate (alone on the machine): `OMP_NUM_THREADS=1 python benchmarks/denormals.py` (`--report-only` "
             "rewrites this file from benchmarks/results/denormals.json).", "",
             "From the zoo's converged AutoBots weights, training steps on the entry's Bandai training split, as is and "
             "with float denormals flushed (`torch.set_flush_denormal`, what training does since `fdf788f`; "
             "docs/training.md, \"Denormals\"), interleaved in one process on one thread: each round runs the same "
             "batches both ways from the same weights and a fresh optimiser. Step: the mean over the rounds. Denormal "
             "gradient values: the share of all gradient values that are nonzero and below float32's smallest normal "
             "(1.2e-38) after the last round's steps as is.", ""]
    lines += report(rows, table, [])
    (HERE / f"{TABLE}.md").write_text("\n".join(lines) + "\n")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", default="none,3d", help="zoo entries autobots-POSE-bandai to measure")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=4, help="training steps per round and way")
    parser.add_argument("--report-only", action="store_true", help="rewrite denormals.md from the stored rows")
    args = parser.parse_args()
    rows = Rows(TABLE)
    if not args.report_only:
        for pose in [p.strip() for p in args.poses.split(",") if p.strip()]:
            key = f"autobots {pose}"
            print(f"{key} …", flush=True)
            rows.add(key, measure(pose, args.rounds, args.steps))
            write(rows)
    write(rows)


if __name__ == "__main__":
    main()
