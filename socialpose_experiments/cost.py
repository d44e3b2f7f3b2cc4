"""Computational cost of the pose encoder (paper §IV-G, Table "computational cost"): batch-1
inference time over the test set, mean ± std over 5 passes (socialpose_core/latency.py), with
and without pose, on the CPU and, where one is available, on the GPU."""

from __future__ import annotations

from socialpose_experiments.common import display, pair
from socialpose_core.latency import available_devices, batch1_latency


def run_cost(ctx):
    ctx.title = 'Computational cost (Table "computational cost")'
    pose = ctx.pose_kind("3d")
    passes = ctx.option("passes", 5, int, low=1)
    warmup = ctx.option("warmup", 10, int, low=0)
    limit = ctx.option("limit", 0, int, low=0) or None
    devices = [d.strip() for d in ctx.option("devices", ",".join(available_devices())).split(",") if d.strip()]
    models = [("baseline", ctx.train(ctx.config("none"), "baseline")), ("pose", ctx.train(ctx.config(pose), "pose"))]
    test = ctx.scenes(models[0][1].config)["test"]
    name = display(ctx.backbone)
    header = ["Models"] + [f"Inference time ({d.upper()})" for d in devices] + ["ADE/FDE"]
    rows, results = [], {}
    for label, trained in models:
        entry = {"metrics": ctx.evaluate(trained)["overall"], "latency": {}}
        for d in devices:
            entry["latency"][d] = batch1_latency(trained.model, trained.config, test, passes, warmup, d, limit).to_dict()
        results[label] = entry
        rows.append([name if label == "baseline" else f"{name} + {pose.upper()} Pose"]
                    + [f"{entry['latency'][d]['mean_ms']:.2f} ± {entry['latency'][d]['std_ms']:.2f} ms" for d in devices]
                    + [pair(entry["metrics"])])
    ctx.results["table"] = results
    n = results["baseline"]["latency"][devices[0]]["samples"]
    overhead = ", ".join(f"{d.upper()} {(results['pose']['latency'][d]['mean_ms'] / results['baseline']['latency'][d]['mean_ms'] - 1) * 100:+.1f}%"
                         for d in devices)
    where = "; ".join(f"{d.upper()}: {results['baseline']['latency'][d]['device']}" for d in devices)
    ctx.table("Ours", header, rows,
              f"Batch size 1, {n} test scenes per pass, mean ± std over {passes} passes after {warmup} warm-up "
              f"forwards, torch.inference_mode. Pose overhead: {overhead}. Devices — {where}."
              + ("" if "cuda" in devices else " No GPU on this machine: GPU column left out."))
    ctx.paper_table(["Models", "Inference time", "ADE/FDE"],
                    [["Autobots", "7.56 ± 0.05 milliseconds", "1.20/2.70"],
                     ["Autobots + 3D Pose", "7.70 ± 0.07 milliseconds", "0.90/1.91"]],
                    "JTA test set (over 5,000 scenes), one NVIDIA RTX 3090, batch size 1.")
