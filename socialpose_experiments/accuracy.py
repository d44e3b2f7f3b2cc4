"""The accuracy tables: main, pose-2d-3d, joints, ablation, pixel-space, jrdb.

Every table compares models trained on the same scenes with the same budget and seed; a model
and its trajectory-only twin differ only in the pose (paper §IV-D). Values are ADE/FDE of the
primary agent's most likely mode (Trajnet++ convention) in the data's units; gains are relative
improvements over the trajectory-only model (positive = better), as the paper prints them.
"""

from __future__ import annotations

import attrs

from socialpose_core.engine.config import ConfigError
from socialpose_core.metrics import min_ade, min_fde, primary_ade, primary_fde
from socialpose_experiments.common import POSE_TEXT, display, gain, pair

# The paper's row order of Table "Quantitative results": extra trajectory-only baselines first,
# then each backbone with and without the pose encoder.
PAPER_ORDER = ("directional_gan", "trajectory_transformer", "directional_lstm", "dir_social_lstm", "social_transmotion",
               "vanilla_lstm", "social_gan", "social_lstm", "eqmotion", "autobots")
OWN_FUSION_ONLY_POSE = ("social_transmotion",)  # the paper reports it with pose only
SMOKE_MAIN = ("social_transmotion",)  # + the default backbone: the smoke budget's subset (seconds)

PAPER_MAIN = [
    ["Directional-GAN", "Traj", "1.83/4.33", "0.62/1.02", "0.60/1.09"],
    ["Trajectory Transformer", "Traj", "1.56/3.54", "0.85/1.36", "0.60/1.11"],
    ["Directional-LSTM", "Traj", "1.37/3.06", "0.60/0.99", "0.58/1.06"],
    ["Dir-social-LSTM", "Traj", "1.23/2.59", "0.58/0.95", "0.58/1.06"],
    ["Social-Transmotion", "Traj + 3D Pose", "0.94/1.94", "0.54/0.89", "0.57/1.04"],
    ["Vanilla-LSTM", "Traj", "1.44/3.25", "0.58/0.95", "0.58/1.06"],
    ["Vanilla-LSTM + Pose encoder (ours)", "Traj + 3D Pose", "1.31/3.00", "0.52/0.84", "0.57/1.04"],
    ["Social-GAN", "Traj", "1.66/3.76", "0.56/0.90", "0.60/1.08"],
    ["Social-GAN + Pose encoder (ours)", "Traj + 3D Pose", "1.49/3.37", "0.53/0.88", "0.59/1.08"],
    ["Social-LSTM", "Traj", "1.21/2.54", "0.60/0.93", "0.58/1.06"],
    ["Social-LSTM + Pose encoder (ours)", "Traj + 3D Pose", "1.11/2.34", "0.53/0.86", "0.57/1.04"],
    ["EqMotion", "Traj", "1.13/2.39", "0.51/0.81", "0.58/1.05"],
    ["EqMotion + Pose encoder (ours)", "Traj + 3D Pose", "1.07/2.28", "0.48/0.79", "0.57/1.05"],
    ["Autobots", "Traj", "1.20/2.70", "0.55/0.84", "0.58/1.04"],
    ["Autobots + Pose encoder (ours)", "Traj + 3D Pose", "0.90/1.91", "0.53/0.74", "0.57/1.03"],
]


def _summary(ctx, label, trained, **kw):
    metrics = ctx.evaluate(trained, **kw)
    ctx.results.setdefault("metrics", {})[label] = metrics
    return metrics


def main_backbones(ctx) -> list[str]:
    registered = set(ctx.manager.backbones)
    chosen = ctx.option("backbones", None)
    if chosen:
        names = [ctx.manager.backbone(b.strip()).name for b in chosen.split(",") if b.strip()]
        left = sorted(registered - set(names))
        if left:
            ctx.note(f"backbones chosen with `--opt backbones`; not run here: {', '.join(left)}.")
    elif ctx.budget == "smoke":
        names = [ctx.backbone] + [b for b in SMOKE_MAIN if b != ctx.backbone]
        ctx.note(f"budget smoke runs a subset of the backbones ({', '.join(n for n in names if n in registered)}); "
                 "any other budget runs every registered backbone (or `--opt backbones=a,b`).")
    else:
        names = [b for b in PAPER_ORDER] + sorted(registered - set(PAPER_ORDER))
    return [n for n in names if n in registered]


def run_main(ctx):
    ctx.title = 'Quantitative results (Table "Quantitative results")'
    pose = ctx.pose_kind("3d")
    ds = ctx.dataset()
    rows, results = [], {}
    for name in main_backbones(ctx):
        cls = ctx.manager.backbone(name)
        ignores = cls.has("ignores_pose")
        poses = [pose] if name in OWN_FUSION_ONLY_POSE else (["none"] if ignores else ["none", pose])
        base = None
        for p in poses:
            trained = ctx.train(ctx.config(p, backbone=name), f"{name}/{p}")
            metrics = _summary(ctx, f"{name}/{p}", trained)
            label = display(name) if p == "none" or name in OWN_FUSION_ONLY_POSE else f"{display(name)} + Pose encoder (ours)"
            row = [label, POSE_TEXT[p], pair(metrics), "–" if base is None else gain(base, metrics)]
            rows.append(row)
            results[f"{name}/{p}"] = metrics["overall"]
            if p == "none":
                base = metrics
    ctx.results["table"] = results
    ctx.table("Ours", ["Model", "Input Modality", f"{ds.name} ADE/FDE", "(gain)"], rows,
              f"ADE and FDE in {ds.protocol.units} on {ds.name}'s test split; gain: relative improvement over the "
              "same backbone without pose.")
    ctx.paper_table(["Model", "Input Modality", "JTA ADE/FDE", "Human3.6M ADE/FDE", "Urban ADE/FDE"], PAPER_MAIN,
                    "Table \"Quantitative results\" of the paper (ground-truth 3D pose, metres).")


def run_pose_2d_3d(ctx):
    ctx.title = 'Comparison of 2D pose and 3D pose (Table "2D pose instead of 3D pose")'
    kinds = ctx.dataset().pose_kinds()
    if not kinds:
        raise ConfigError(f"experiment pose-2d-3d: {ctx.dataset().name} has no pose")
    base = ctx.train(ctx.config("none"), "baseline")
    base_m = _summary(ctx, "baseline", base)
    rows = [[display(ctx.backbone), pair(base_m), "-"]]
    for kind in ("2d", "3d"):
        if kind not in kinds:
            ctx.note(f"{ctx.dataset().name} has no {kind.upper()} pose: its row is left out.")
            continue
        m = _summary(ctx, kind, ctx.train(ctx.config(kind), kind))
        rows.append([f"{display(ctx.backbone)} + {kind.upper()} Pose", pair(m), gain(base_m, m)])
    ctx.table("Ours", ["Models", "ADE/FDE", "(gain)"], rows)
    ctx.paper_table(["Models", "ADE/FDE", "(gain)"],
                    [["Autobots", "1.20/2.70", "-"], ["Autobots + 2D Pose", "1.02/2.17", "(15.0%/19.6%)"],
                     ["Autobots + 3D Pose", "0.90/1.91", "(25.0%/29.3%)"]], "JTA.")


def run_joints(ctx):
    ctx.title = 'Full-body joints against selected joints (Table "selected joints")'
    pose = ctx.pose_kind("3d")
    subset = ctx.option("subset", "arms_legs")
    base_m = _summary(ctx, "baseline", ctx.train(ctx.config("none"), "baseline"))
    full = _summary(ctx, "full", ctx.train(ctx.config(pose), "full"))
    part = _summary(ctx, subset, ctx.train(ctx.config(pose, joints=[subset]), subset))
    what = "arms and legs" if subset == "arms_legs" else subset
    kp = pose.upper()
    ctx.table("Ours", ["Models", "ADE/FDE", "(gain)"], [
        [f"{display(ctx.backbone)} + {kp} Pose (full-body joints)", pair(full), gain(base_m, full)],
        [f"{display(ctx.backbone)} + {kp} Pose ({what})", pair(part), gain(base_m, part)],
    ], f"Gains over {display(ctx.backbone)} without pose ({pair(base_m)}). The subset `{subset}` holds the eight "
       "joints the paper's attention map ranks highest (elbows, wrists, knees, ankles); "
       "`socialpose experiment attention` computes our own ranking.")
    ctx.paper_table(["Models", "ADE/FDE", "(gain)"],
                    [["Autobots + 3D Pose (full-body joints)", "0.90/1.91", "(25.0%/29.3%)"],
                     ["Autobots + 3D Pose (arms and legs)", "0.92/1.94", "(23.3%/28.1%)"]], "JTA.")


def run_ablation(ctx):
    ctx.title = 'Pose encoders and fusion strategies (Table "pose encoders and fusion strategies")'
    pose = ctx.pose_kind("3d")
    variants = [("LSTM encoder + Concat.", {"pose_encoder": {"kind": "lstm"}, "fusion": "concat"}),
                ("Transformer encoder + Concat.", {"pose_encoder": {"kind": "transformer"}, "fusion": "concat"}),
                ("Transformer encoder + Cross-att.", {"pose_encoder": {"kind": "transformer"}, "fusion": "cross_attention"})]
    rows = []
    for label, overrides in variants:
        m = _summary(ctx, label, ctx.train(ctx.config(pose, **overrides), label))
        rows.append([label, pair(m)])
    ctx.table("Ours", ["Pose encoder + fuse strategy", "ADE/FDE"], rows,
              f"{display(ctx.backbone)} + {pose.upper()} pose. Cross-att.: each trajectory feature attends to the "
              "agent's per-step pose features (adapters/socialpose_adapters/fusion.py); its output keeps the "
              "trajectory width.")
    ctx.paper_table(["Pose encoder + fuse strategy", "ADE/FDE"],
                    [["LSTM encoder + Concat.", "0.92/1.95"], ["Transformer encoder + Concat.", "0.90/1.91"],
                     ["Transformer encoder + Cross-att.", "0.97/2.05"]], "JTA, Autobots + 3D pose.")


def run_pixel_space(ctx):
    ctx.title = 'Trajectory prediction in 2D pixel space (Table "ACTEV")'
    data, options = ctx.data, dict(ctx.data_options)
    ds = ctx.dataset()
    if ds.protocol.units != "px":
        if ctx.data_name != "synthetic":
            raise ConfigError(f"experiment pixel-space: {ds.name} is in {ds.protocol.units}; it needs pixel-space "
                              "data (--data actev:FOLDER) or the synthetic crowd (its camera's pixel tracks)")
        options["units"] = "px"
        ctx.mark_stand_in("ACTEV is not available here: the table runs on the synthetic crowd's pixel tracks (the "
                          "feet projected by each scene's camera, `--data-opt units=px`) with its 2D pose, at its "
                          "9 + 12 protocol (ACTEV: 8 + 12). The published rows (Next) are on ACTEV.")
        ds = ctx.dataset(data, options)
    pose = ctx.pose_kind("2d", data, options)
    k = ctx.option("modes", 20, int, low=1)
    cls = ctx.manager.backbone(ctx.backbone)
    extra = {}
    if "modes" in {f.name for f in attrs.fields(cls.Config)} and ctx.budget != "smoke":
        extra["backbone_config"] = {"modes": k}
    base = ctx.train(ctx.config("none", data=data, data_options=options, **extra), "trajectory only")
    model = ctx.train(ctx.config(pose, data=data, data_options=options, **extra), "2d pose")
    metrics = {"ade": primary_ade, "fde": primary_fde, "min_ade": min_ade, "min_fde": min_fde}
    b = _summary(ctx, "trajectory only", base, metrics=metrics)
    m = _summary(ctx, "2d pose", model, metrics=metrics)
    modes = b.get("modes", 1)
    name = display(ctx.backbone)
    rows = [["", f"Single prediction (k=1)", ""],
            [name, "Traj.", pair(b, digits=2)],
            [f"{name} + 2D Pose", "Traj.+2d P", pair(m, digits=2)],
            ["", f"Best of {modes} predictions (k={modes})", ""],
            [name, "Traj.", pair(b, "min_ade", "min_fde", 2)],
            [f"{name} + 2D Pose", "Traj.+2d P", pair(m, "min_ade", "min_fde", 2)]]
    ctx.table("Ours", ["Model", "Input modalities", f"MinADE_k/FDE_k ({ds.protocol.units})"], rows,
              "k=1: the most likely mode; k=K: the best of the model's K modes (AutoBots predicts K scene-level "
              f"modes; K={modes} here{' — the smoke model keeps its 3' if ctx.budget == 'smoke' else ''}).")
    ctx.paper_table(["Model", "Input modalities", "MinADE_k/FDE_k"],
                    [["", "Single prediction (k=1)", ""], ["Next", "Traj.+2d P", "19.78/42.43"],
                     ["Autobots + 2D Pose", "Traj.+2d P", "18.37/37.07"], ["", "Best of 20 predictions (k=20)", ""],
                     ["Next*", "Traj.+2d P+Activity", "16.00/32.99"], ["Autobots + 2D Pose", "Traj.+2d P", "12.43/22.60"]],
                    "ACTEV, pixels. *Next's published result.")


def run_jrdb(ctx):
    ctx.title = 'Leveraging 2D pose on JRDB (Table "JRDB")'
    data, options = ctx.data, dict(ctx.data_options)
    if ctx.data_name != "jrdb":
        ctx.mark_stand_in(f"JRDB is not available here: the table runs on {ctx.dataset().name} with its 2D pose "
                          "(for the synthetic crowd: its pinhole camera's keypoints); JRDB itself: "
                          "`--data jrdb:FOLDER`.")
    pose = ctx.pose_kind("2d")
    b = _summary(ctx, "baseline", ctx.train(ctx.config("none"), "baseline"))
    m = _summary(ctx, "2d pose", ctx.train(ctx.config(pose), "2d pose"))
    name = display(ctx.backbone)
    ctx.table("Ours", ["Models", "ADE/FDE", "(gain)"],
              [[name, pair(b), "-"], [f"{name} + {pose.upper()} Pose", pair(m), gain(b, m).strip("()")]])
    ctx.paper_table(["Models", "ADE/FDE", "(gain)"],
                    [["Autobots", "0.307/0.555", "-"], ["Autobots + 2D Pose", "0.230/0.405", "25.1%/27.0%"]],
                    "JRDB fixed-camera scenes, metres.")
