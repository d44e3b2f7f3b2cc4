"""Training throughput, batch-1 latency, pose overhead, FLOPs and memory of every backbone → benchmarks/speed.md.

    python benchmarks/speed.py [--threads 2] [--steps 3] [--latency-scenes 20] [--backbones a,b] [--data synthetic]

One command regenerates the whole file; each measured variant is a row of benchmarks/results/speed.json
(``--report-only`` rewrites the Markdown from those rows).
What it measures, per registered backbone, in our configuration and — where the issue names one —
the reference implementation's configuration (social_lstm: n 16, two-layer grid embedding
1024 → 256; directional_gan: k 3; autobots: AutoBot-Joint K 6, hidden 128, tx 384, 16 heads,
batch 64, which is our default):

- train scenes/s: the median over ``--steps`` optimiser steps (after one untimed step) of the
  trainer's step (forward, loss, backward, clipping, Adam; the GANs' own ``training_step``) on
  prebuilt batches of the backbone's training batch size; the model without and with 3D pose
  step in turn (interleaved), so machine load hits both alike, and the pose overhead is the ratio
  of the two medians;
- batch-1 latency: ``socialpose_core.latency.measure_latency`` (the one latency measurement of the
  project: ``torch.inference_mode``, eval mode, one test scene per forward, warm-up untimed); the
  two models' passes alternate (one pass each, ``--passes`` times), the figure is the mean ± std of
  the passes;
- FLOPs per scene (``torch.utils.flop_counter``: matmuls, attention, convolutions, plus the sparse
  grid embedding's ``embedding_bag``) of a training step and of a batch-1 forward, and the
  fraction of this CPU's measured float32 matmul peak they run at;
- fast path == eager path: the predictions of the fast paths (AutoBots' mask-free / per-class
  decoder paths, the grid poolings' sparse embedding) against the plain eager path, to 1e-5;
- peak RSS of autobots + 3D pose training at batch 64 through ``engine.trainer.train``, a 1-epoch
  and a 3-epoch run, each in its own process.

Where a CUDA GPU is available the same models are timed there too and the table gains a GPU column.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from rows import Rows, report  # noqa: E402

# The reference implementations' figures (issue 9: 2 cores, torch 2.13 CPU, OMP_NUM_THREADS=2,
# real Trajnet++ scenes of ~10 agents; about ±50 % between runs): train scenes/s, batch-1 ms.
REFERENCES = {
    "vanilla_lstm": ("trajnetplusplusbaselines vanilla LSTM", (31, 50), "12"),
    "directional_lstm": ("trajnetplusplusbaselines directional LSTM", (15, 21), "24–32"),
    "social_lstm": ("trajnetplusplusbaselines social LSTM (n 16, two-layer 1024)", (1.6, 2.2), "68"),
    "directional_gan": ("trajnetplusplusbaselines Social-GAN (directional, k 3)", (1.6, 4.4), "115 (3 modes)"),
    "autobots": ("AutoBots reference (AutoBot-Joint, K 6, hidden 128, tx 384, 16 heads, batch 64)", (8, 8), "26 (6 modes)"),
}
TARGETS = {"vanilla_lstm": 20, "directional_lstm": 20, "social_lstm": 20, "directional_gan": 20, "autobots": 5}


def variants(name: str, backbone_cls) -> list[tuple[str, dict, int | None]]:
    """(label, backbone config, batch size or None for the backbone's default) to benchmark."""
    out = [("ours", {}, None)]
    if name == "social_lstm":
        out.append(("reference: n 16, two-layer 1024 → 256", dict(backbone_cls.trajnetpp_reference), None))
    elif name == "directional_gan":
        out.append(("reference: k 3", {"k": 3}, None))
    elif name == "autobots":
        out[0] = ("ours = reference: K 6, hidden 128, tx 384, 16 heads, batch 64", {}, 64)
    return out


# -- the pieces --------------------------------------------------------------------------------


def matmul_peak(threads: int) -> float:
    """This CPU's float32 matmul rate (GFLOP/s): the best of a few 1536³ matmuls."""
    import torch

    a, b = torch.randn(1536, 1536), torch.randn(1536, 1536)
    a @ b
    best = 0.0
    for _ in range(8):
        start = time.perf_counter()
        a @ b
        best = max(best, 2 * 1536 ** 3 / (time.perf_counter() - start) / 1e9)
    return best


def load_scenes(data: str, n_train: int, n_test: int):
    """Scenes of about 10 agents, 9 + 12 steps, with 3D pose (synthetic crowd, every agent of its world kept)."""
    if data == "synthetic":
        from socialpose_core.datasets.synthetic import CrowdConfig, generate_dataset

        d = generate_dataset(n_train, 4, n_test, seed=0, config=CrowdConfig(neighbour_radius_m=30.0))
        return d.train, d.test
    from socialpose_core.datasets import load_dataset

    d = load_dataset(data, {})
    return d.train[:n_train], (d.test or d.val or d.train)[:n_test]


def build(name: str, backbone_config: dict, pose: str, batch_size, scenes):
    import torch

    from socialpose_core.engine.config import resolve_config
    from socialpose_core.engine.trainer import make_model, resolve_layout
    from socialpose_core.plugins import get_manager

    cls = get_manager().backbone(name)
    config = resolve_config(cls, pose=pose, budget="paper", backbone_config=backbone_config or None,
                            batch_size=batch_size)
    config = resolve_layout(config, scenes)
    model = make_model(config)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizers = []
    if params:
        optimizers = (model.backbone.configure_optimizers(model, config.lr, config.weight_decay)
                      or [torch.optim.Adam(params, lr=config.lr, weight_decay=config.weight_decay)])
    return config, model, optimizers


def train_step(model, optimizers, config, batch, step: int):
    """The trainer's optimiser step (engine/trainer.py), without its bookkeeping."""
    import torch

    backbone = model.backbone
    model.train()
    torch.manual_seed(step)
    if backbone.training_step(model, batch, optimizers, step) is not None:
        return
    loss = backbone.loss(model(batch), batch)
    for o in optimizers:
        o.zero_grad(set_to_none=True)
    loss.backward()
    if config.grad_clip:
        torch.nn.utils.clip_grad_norm_([p for p in model.parameters() if p.requires_grad], config.grad_clip)
    for o in optimizers:
        o.step()


def _embedding_bag_flops():
    """FLOP formulas for the sparse grid embedding (flop_counter does not count embedding_bag)."""
    import torch

    def numel(shape):
        n = 1
        for s in shape:
            n *= s
        return n

    def forward(weight, indices, *args, out_shape=None, **kwargs):
        return 2 * numel(indices) * weight[1]

    def dense_backward(grad, indices, *args, out_shape=None, **kwargs):
        return 2 * numel(indices) * grad[-1]

    aten = torch.ops.aten
    return {aten._embedding_bag.default: forward, aten._embedding_bag_forward_only.default: forward,
            aten._embedding_bag_dense_backward.default: dense_backward,
            aten._embedding_bag_per_sample_weights_backward.default: dense_backward}


def count_flops(fn) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    try:
        counter = FlopCounterMode(display=False, custom_mapping=_embedding_bag_flops())
    except Exception:  # noqa: BLE001  an older flop_counter without these ops
        counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return float(counter.get_total_flops())


def set_eager(eager: bool):
    """Switch every fast path off (the plain eager path) or on."""
    try:
        import socialpose_plugin_autobots.autobot as autobot

        autobot.FAST = not eager
    except ImportError:
        pass
    try:
        from socialpose_plugin_lstm.grid_pooling import GridPooling

        GridPooling.sparse = not eager
    except ImportError:
        pass
    try:
        from socialpose_plugin_gan.pool_hidden import PoolHiddenNet

        PoolHiddenNet.sparse = not eager
    except ImportError:
        pass


def fast_equals_eager(model, batches) -> float:
    """Largest |fast − eager| over the predicted agents' trajectories (and scales) of ``batches``."""
    import torch

    model.eval()
    worst = 0.0
    with torch.inference_mode():
        for batch in batches:
            set_eager(False)
            fast = model(batch)
            set_eager(True)
            eager = model(batch)
            set_eager(False)
            ok = fast.pred_valid
            worst = max(worst, float((fast.traj - eager.traj)[ok].abs().max()) if ok.any() else 0.0)
            if fast.scale is not None:
                worst = max(worst, float((fast.scale - eager.scale)[ok].abs().max()) if ok.any() else 0.0)
            worst = max(worst, float((fast.mode_logits - eager.mode_logits).abs().max()))
    return worst


def interleaved_training(models: dict, batches: list, steps: int, device: str = "cpu", flops: dict = None,
                         max_seconds: float = 20.0, min_timed: int = 1) -> dict:
    """{key: median step seconds}: the models step in turn on the same batches; the first, untimed,
    step of each is counted by the FLOP counter into ``flops`` (FLOPs of the step) when given."""
    times = {k: [] for k in models}
    started = time.perf_counter()
    for i in range(steps + 1):
        if i > min_timed and time.perf_counter() - started > max_seconds:
            break  # heavy models: fewer timed steps, so the default run stays within 10 minutes
        for key, (config, model, optimizers) in models.items():
            batch = batches[key][i % len(batches[key])]
            if i == 0 and flops is not None:
                flops[key] = count_flops(lambda: train_step(model, optimizers, config, batch, i))
                continue
            start = time.perf_counter()
            train_step(model, optimizers, config, batch, i)
            if device != "cpu":
                import torch

                torch.cuda.synchronize()
            if i:
                times[key].append(time.perf_counter() - start)
    return {k: statistics.median(v) for k, v in times.items()}


def interleaved_latency(models: dict, batches: dict, passes: int, device: str = "cpu") -> dict:
    """{key: Latency}: one ``measure_latency`` pass of each model in turn, ``passes`` times, pooled."""
    from socialpose_core.latency import Latency, measure_latency

    runs = {k: [] for k in models}
    for i in range(passes):
        for key, (_, model, _) in models.items():
            runs[key].append(measure_latency(model, batches[key], passes=1, warmup=10 if i == 0 else 3, device=device))
    out = {}
    for key, values in runs.items():
        ms = [v.passes_ms[0] for v in values]
        out[key] = Latency(statistics.fmean(ms), statistics.stdev(ms) if len(ms) > 1 else 0.0, ms, values[0].samples,
                           values[0].device, values[0].threads)
    return out


def rss_worker(epochs: int, recompute: bool):
    """Train autobots + 3D pose at batch 64 for ``epochs`` epochs; print the peak RSS (MiB) as JSON."""
    import torch

    from socialpose_core.datasets.synthetic import CrowdConfig, generate_dataset
    from socialpose_core.engine.config import resolve_config
    from socialpose_core.engine.trainer import train
    from socialpose_core.plugins import get_manager

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    d = generate_dataset(64, 8, 8, seed=0, config=CrowdConfig(neighbour_radius_m=30.0))
    config = resolve_config(get_manager().backbone("autobots"), pose="3d", budget="paper", data="synthetic",
                            batch_size=64, epochs=epochs, eval_batch_size=64, checkpoint_every=10 ** 6,
                            backbone_config={"checkpoint_decoder": recompute})
    with tempfile.TemporaryDirectory() as folder:
        train(config, {"train": d.train, "val": d.val, "test": d.test}, folder)
    print(json.dumps({"epochs": epochs, "peak_rss_mib": peak_rss_mib()}))


def peak_rss_mib() -> float:
    """This process's peak resident memory. Not ``getrusage``'s ru_maxrss: Linux carries that across
    fork and exec, so a worker started from this (large) process reported the parent's size."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def peak_rss(epochs: int, threads: int, recompute: bool = False) -> float:
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    command = [sys.executable, __file__, "--rss-worker", str(epochs)] + (["--rss-recompute"] if recompute else [])
    out = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])["peak_rss_mib"]


# -- the run -----------------------------------------------------------------------------------


def bench_backbone(name, label, backbone_config, batch_size, train_scenes, test_scenes, args, peak, devices):
    import torch

    from socialpose_core.engine.trainer import make_batch

    rows = {}
    models, train_batches, test_batches = {}, {}, {}
    for pose in ("none", "3d"):
        config, model, optimizers = build(name, backbone_config, pose, batch_size, train_scenes)
        size = config.batch_size
        models[pose] = (config, model, optimizers)
        train_batches[pose] = [make_batch(config, train_scenes[i:i + size]) for i in range(0, 2 * size, size)]
        test_batches[pose] = [make_batch(config, [s]) for s in test_scenes[: args.latency_scenes]]
    trainable = all(o for _, _, o in models.values())
    step_flops = {}
    # autobots' pose overhead is a target: its medians need every step asked for, however slow
    min_timed = args.steps if name == "autobots" else 1
    step_s = interleaved_training(models, train_batches, args.steps, flops=step_flops, min_timed=min_timed) if trainable else {}
    latency = interleaved_latency(models, test_batches, args.passes)
    for pose, (config, model, optimizers) in models.items():
        size = config.batch_size
        train_flops = step_flops[pose] / size if trainable else 0.0
        model.eval()
        infer_flops = statistics.fmean(count_flops(lambda b=b: model(b)) for b in test_batches[pose][:5])
        scenes_s = size / step_s[pose] if trainable else None
        lat = latency[pose]
        rows[pose] = {
            "batch_size": size, "train_scenes_s": scenes_s, "step_s": step_s.get(pose),
            "latency_ms": lat.mean_ms, "latency_std_ms": lat.std_ms,
            "train_gflop_per_scene": train_flops / 1e9, "infer_gflop_per_scene": infer_flops / 1e9,
            "train_peak_fraction": (train_flops * scenes_s / 1e9 / peak) if trainable else None,
            "infer_peak_fraction": infer_flops / 1e9 / (lat.mean_ms / 1000) / peak,
            "fast_vs_eager": fast_equals_eager(model, test_batches[pose][:8] + train_batches[pose][:1]),
        }
        for device in devices[1:]:
            from socialpose_core.latency import measure_latency

            gpu = measure_latency(model, test_batches[pose], passes=3, device=device)
            rows[pose][f"{device}_latency_ms"] = gpu.mean_ms
            rows[pose][f"{device}_latency_std_ms"] = gpu.std_ms
            if trainable:
                import copy

                cfg = config
                net = copy.deepcopy(model).to(device)
                opts = (net.backbone.configure_optimizers(net, cfg.lr, cfg.weight_decay)
                        or [torch.optim.Adam([p for p in net.parameters() if p.requires_grad], lr=cfg.lr)])
                on_dev = [b.to(device) for b in train_batches[pose]]
                sec = interleaved_training({"x": (cfg, net, opts)}, {"x": on_dev}, args.steps, device)["x"]
                rows[pose][f"{device}_train_scenes_s"] = size / sec
    if trainable:
        rows["train_overhead"] = step_s["3d"] / step_s["none"] - 1
    rows["latency_overhead"] = latency["3d"].mean_ms / latency["none"].mean_ms - 1
    return rows


def fmt(x, digits=1):
    return "—" if x is None else f"{x:.{digits}f}"


def write_markdown(path: Path, rows: Rows):
    runs = [r for r in rows.rows.values() if "settings" in r]
    loads = [x for r in runs for x in r.get("load", [])]
    settings = sorted({settings_text(r) for r in runs})
    seconds = [r["seconds"] for r in runs if "seconds" in r]
    lines = ["# Speed: training throughput, batch-1 latency, pose overhead, FLOPs, memory", "",
             "Regenerate: `python benchmarks/speed.py` (every row; 2 threads by default, as the references were "
             "measured; `--backbones a,b` remeasures some; `--report-only` rewrites this file from "
             "benchmarks/results/speed.json)." + (f" The rows' measuring took {sum(seconds) / 60:.1f} min." if seconds else ""), "",
             "- commands: " + ", ".join(f"`{c}`" for c in sorted({r.get("command", "unrecorded") for r in runs})),
             f"- load average (1 min) before and after each row: {min(loads):.2f}–{max(loads):.2f} — other work shared "
             "the cores, so absolute figures are pessimistic; compared variants ran interleaved in one process "
             "(medians), so the load cancels in the ratios" if loads else "- load average unrecorded",
             "- this CPU's measured float32 matmul peak at the rows' thread count: "
             + ", ".join(f"{x:.0f}" for x in sorted({r["peak_gflops"] for r in runs if "peak_gflops" in r})) + " GFLOP/s",
             *(f"- data and passes: {t}" for t in settings), ""]
    path.write_text("\n".join(lines + report(rows, tables)) + "\n")


def settings_text(r: dict) -> str:
    s = r["settings"]
    agents = f" of {r['agents']:.1f} agents on average" if "agents" in r else ""
    return (f"{s['data']} scenes{agents}, 9 + 12 steps, 3D pose; train batches of the backbone's batch size, "
            f"latency over {s['latency_scenes']} test scenes (batch 1, {s['passes']} passes, mean ± std), up to "
            f"{s['steps']} timed training steps (median; fewer once a model's steps pass 20 s)")


def tables(rows: dict) -> list[str]:
    """The sections of speed.md for ``rows`` (the backbones' and the memory rows)."""
    results = {k: r for k, r in rows.items() if "backbone" in r}
    memory = {r["epochs"] if not r.get("recompute") else "recompute": r["peak_rss_mib"]
              for r in rows.values() if "peak_rss_mib" in r}
    devices = sorted({k[: -len("_latency_ms")] for r in results.values() for p in ("none", "3d") for k in r[p]
                      if k.endswith("_latency_ms") and k != "latency_ms"})
    lines = ["### Every backbone", "",
             "| backbone | configuration | pose | batch | train scenes/s | batch-1 latency ms | train GFLOP/scene | "
             "train % of peak | inference GFLOP/scene | inference % of peak | fast − eager |"
             + ("".join(f" {d} latency ms | {d} train scenes/s |" for d in devices)),
             "|---|---|---|---|---|---|---|---|---|---|---|" + "---|---|" * len(devices)]
    for key, rs in sorted(results.items()):
        for pose in ("none", "3d"):
            r = rs[pose]
            peak_t = fmt(100 * r["train_peak_fraction"]) if r["train_peak_fraction"] is not None else "—"
            line = (f"| {rs['backbone']} | {rs['configuration']} | {pose} | {r['batch_size']} | {fmt(r['train_scenes_s'])} | "
                    f"{r['latency_ms']:.2f} ± {r['latency_std_ms']:.2f} | {r['train_gflop_per_scene']:.3f} | {peak_t} | "
                    f"{r['infer_gflop_per_scene']:.3f} | {fmt(100 * r['infer_peak_fraction'])} | {r['fast_vs_eager']:.1e} |")
            for d in devices:
                line += (f" {fmt(r.get(f'{d}_latency_ms'), 2)} ± {fmt(r.get(f'{d}_latency_std_ms'), 2)} | "
                         f"{fmt(r.get(f'{d}_train_scenes_s'))} |")
            lines.append(line)
    lines += ["", "### Pose overhead (3D pose, Social-Pose encoder, interleaved medians)", "",
              "| backbone | configuration | training time | batch-1 latency |", "|---|---|---|---|"]
    for key, rs in sorted(results.items()):
        t = rs.get("train_overhead")
        lines.append(f"| {rs['backbone']} | {rs['configuration']} | {'—' if t is None else f'{100 * t:+.1f} %'} | "
                     f"{100 * rs['latency_overhead']:+.1f} % |")
    against = []
    for name, (ref, (lo, hi), ref_ms) in REFERENCES.items():
        mine = sorted((r["configuration"], r) for r in results.values() if r["backbone"] == name)
        if not mine:
            continue
        label, rs = next((m for m in mine if m[0].startswith("reference")), mine[0])
        r = rs["none"]
        ratio = r["train_scenes_s"] / hi if r["train_scenes_s"] else None
        against.append(f"| {ref} | {lo}–{hi} | {fmt(r['train_scenes_s'])} ({label}) | "
                       f"{'—' if ratio is None else f'{ratio:.1f}×'} | ≥ {TARGETS[name]}× | {ref_ms} | "
                       f"{r['latency_ms']:.1f} |")
    if against:
        lines += ["", "### Against the reference implementations (issue 9's figures)", "",
                  "The references were measured with 2 threads on an idle machine of this kind; the ratio uses the "
                  "*best* reference figure (the top of its range) and our figure at the row's thread count.", "",
                  "| reference | reference train scenes/s | ours (same configuration) | ratio | target | "
                  "reference batch-1 ms | ours batch-1 ms |", "|---|---|---|---|---|---|---|", *against]
    if {1, 3, "recompute"} <= memory.keys():
        from socialpose_core.engine.trainer import MMAP_THRESHOLD

        lines += ["", "### Memory: autobots + 3D pose training at batch 64 (engine.trainer.train, own process)", "",
                  f"- peak RSS, 1 epoch: {memory[1]:.0f} MiB; 3 epochs: {memory[3]:.0f} MiB "
                  f"({100 * (memory[3] / memory[1] - 1):+.1f} %; the reference trains in 6.5 GB); the trainer fixes glibc's "
                  f"mmap threshold at {MMAP_THRESHOLD >> 20} MiB (`engine.trainer.release_freed_memory`)",
                  f"- the same 1-epoch run with `checkpoint_decoder` true (decoder layers recomputed in the backward "
                  f"pass; its time per step: docs/backbones_attention.md): {memory['recompute']:.0f} MiB"]
    lines += ["", "### Notes", "",
              "- *fast − eager*: the largest difference of the predictions (predicted agents' positions, "
              "scales, mode logits) between the fast paths and the plain eager path (`FAST = False` in "
              "AutoBots, `GridPooling.sparse = False`, `PoolHiddenNet.sparse = False`), over test scenes and one training batch.",
              "- FLOPs: `torch.utils.flop_counter` (matmuls, attention; the sparse grid embedding's "
              "`embedding_bag` counted as 2 × entries × width); a training step's FLOPs include the "
              "backward pass. % of peak = FLOPs per scene × scenes per second / the matmul peak."]
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    # the references were measured with OMP_NUM_THREADS=2 on 2 cores: the same by default
    parser.add_argument("--threads", type=int,
                        default=int(os.environ.get("OMP_NUM_THREADS", min(2, os.cpu_count() or 1))))
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--passes", type=int, default=5)
    parser.add_argument("--latency-scenes", type=int, default=12)
    parser.add_argument("--backbones", default="")
    parser.add_argument("--data", default="synthetic")
    parser.add_argument("--no-rss", action="store_true")
    parser.add_argument("--out", default=str(HERE / "speed.md"))
    parser.add_argument("--report-only", action="store_true", help="rewrite the Markdown from the stored rows")
    parser.add_argument("--rss-worker", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--rss-recompute", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.rss_worker:
        return rss_worker(args.rss_worker, args.rss_recompute)
    rows = Rows("speed")
    if args.report_only:
        return write_markdown(Path(args.out), rows)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    import torch

    from socialpose_core.latency import available_devices
    from socialpose_core.plugins import get_manager

    torch.set_num_threads(args.threads)
    started = time.perf_counter()
    command = "OMP_NUM_THREADS={} python benchmarks/speed.py{}".format(args.threads, "".join(f" {a}" for a in sys.argv[1:]))
    settings = {"data": args.data, "steps": args.steps, "passes": args.passes, "latency_scenes": args.latency_scenes}
    peak = matmul_peak(args.threads)
    train_scenes, test_scenes = load_scenes(args.data, 200, max(args.latency_scenes, 8))
    run = {"command": command, "settings": settings, "peak_gflops": peak,
           "agents": statistics.fmean(s.num_agents for s in test_scenes)}
    devices = available_devices()
    manager = get_manager()
    names = [n.strip() for n in args.backbones.split(",") if n.strip()] or sorted(manager.backbones)
    for name in names:
        cls = manager.backbone(name)
        for label, backbone_config, batch_size in variants(name, cls):
            t0, load = time.perf_counter(), os.getloadavg()[0]
            r = bench_backbone(name, label, backbone_config, batch_size, train_scenes, test_scenes, args, peak, devices)
            rows.add(f"{name} | {label}", {**run, **r, "backbone": name, "configuration": label,
                                           "seconds": time.perf_counter() - t0, "load": [load, os.getloadavg()[0]]})
            print(f"{name} [{label}]: {time.perf_counter() - t0:.0f} s",
                  {p: (r[p]["train_scenes_s"], r[p]["latency_ms"]) for p in ("none", "3d")}, flush=True)
    if not args.no_rss:
        for key, epochs, recompute in (("1 epoch", 1, False), ("3 epochs", 3, False), ("1 epoch, checkpoint_decoder", 1, True)):
            t0, load = time.perf_counter(), os.getloadavg()[0]
            rows.add(f"memory | {key}", {**run, "peak_rss_mib": peak_rss(epochs, args.threads, recompute), "epochs": epochs,
                                         "recompute": recompute, "seconds": time.perf_counter() - t0,
                                         "load": [load, os.getloadavg()[0]]})
    write_markdown(Path(args.out), rows)
    print(f"wrote {args.out} in {(time.perf_counter() - started) / 60:.1f} min")


if __name__ == "__main__":
    main()
