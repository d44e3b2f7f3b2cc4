"""Figures (PNG, matplotlib Agg): qualitative test scenes with observed path, truth and predictions;
a run's learning curves from its logs (engine/logs.py)."""

from __future__ import annotations

import numpy as np

COLOURS = {"baseline": "tab:blue", "pose": "tab:red"}


def _predict(model, config, scenes):
    import torch

    from socialpose_core.engine.trainer import make_batch

    batch = make_batch(config, scenes)
    with torch.no_grad():
        model.eval()
        return model.predict(batch).most_likely().numpy()  # [S, N, T, 2]


def _draw_pose(ax, scene, skeleton_name, kind):
    from socialpose_core.skeletons import get_skeleton

    obs = scene.meta.protocol.obs_len
    pose = getattr(scene, f"pose{kind}")[0, obs - 1]
    ok = getattr(scene, f"joint_valid{kind}")[0, obs - 1]
    centre = scene.traj[0, obs - 1]
    if kind == "3d":  # top-down view of the body, magnified so it reads at scene scale
        xy = centre + 3.0 * pose[:, :2]
    else:  # the image-plane body, one person height drawn as about 1.5 m, upright
        xy = centre + np.stack([pose[:, 0], -pose[:, 1]], -1) / scene.meta.pose2d_scale * 1.5
    for a, b in get_skeleton(skeleton_name).edge_indices:
        if ok[a] and ok[b]:
            ax.plot(xy[[a, b], 0], xy[[a, b], 1], color="0.35", lw=1)


def draw_run_scenes(result, scenes, path):
    """Each scene: observed paths, the primary's truth, each model's most likely prediction, last pose."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not scenes:
        return
    preds = {label: _predict(m.model, m.config, scenes) for label, m in result.models.items() if m.model is not None}
    fig, axes = plt.subplots(1, len(scenes), figsize=(4 * len(scenes), 4), squeeze=False)
    for i, (ax, scene) in enumerate(zip(axes[0], scenes)):
        obs = scene.meta.protocol.obs_len
        for n in range(scene.num_agents):
            v = scene.valid[n, :obs]
            ax.plot(scene.traj[n, :obs][v, 0], scene.traj[n, :obs][v, 1], color="0.6" if n else "k", lw=1 if n else 2)
        fut = scene.valid[0, obs:]
        ax.plot(scene.traj[0, obs:][fut, 0], scene.traj[0, obs:][fut, 1], "g--", lw=2, label="truth")
        for label, p in preds.items():
            if p is not None:
                pose = result.models[label].config.pose
                ax.plot(p[i, 0, :, 0], p[i, 0, :, 1], color=COLOURS.get(label, "tab:purple"), lw=2,
                        label="trajectory only" if pose == "none" else f"+ {pose.upper()} pose")
        pose_model = result.models.get("pose")
        if pose_model is not None and pose_model.config.skeleton:
            _draw_pose(ax, scene, pose_model.config.skeleton, pose_model.config.pose)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(scene.meta.scene_id, fontsize=8)
        if i == 0:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _model_folders(run) -> dict:
    """label -> folder holding steps.csv: a run's model folders (baseline, pose), or the folder itself."""
    from pathlib import Path

    from socialpose_core.engine.logs import STEPS, VALIDATION

    run = Path(run)
    if (run / STEPS).is_file() or (run / VALIDATION).is_file():
        return {run.name: run}
    return {p.name: p for p in sorted(run.iterdir()) if p.is_dir() and ((p / STEPS).is_file() or (p / VALIDATION).is_file())} \
        if run.is_dir() else {}


def draw_learning_curves(run, path=None):
    """A run's learning curves to PNG: each training loss per step, val ADE per validation (the best
    marked), one line per model. ``run``: a run folder or one model's folder; ``path`` defaults to
    ``<run>/curves.png``. Returns the path written; a ValueError when the folder has no logs."""
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from socialpose_core.engine.logs import FIXED, RATES, read_steps, read_validation

    folders = _model_folders(run)
    if not folders:
        raise ValueError(f"{run}: no training logs (steps.csv or validation.jsonl) in it or its model folders")
    path = Path(path) if path is not None else Path(run) / "curves.png"
    fig, (loss_ax, val_ax) = plt.subplots(1, 2, figsize=(10, 4))
    for label, folder in folders.items():
        colour = COLOURS.get(label)
        rows = read_steps(folder)
        losses = [k for k in (rows[0] if rows else {}) if k not in FIXED + RATES]
        for i, key in enumerate(losses):
            points = [(r["step"], r[key]) for r in rows if r[key] is not None]
            if points:
                loss_ax.plot(*zip(*points), color=colour, lw=1, alpha=1.0 if i == 0 else 0.6,
                             ls="-" if i == 0 else "--", label=f"{label} {key}")
        val = [v for v in read_validation(folder) if v.get("val_ade") is not None and np.isfinite(v["val_ade"])]
        if val:
            line, = val_ax.plot([v["step"] for v in val], [v["val_ade"] for v in val], marker=".", color=colour, label=label)
            best = min(val, key=lambda v: v["val_ade"])
            val_ax.plot([best["step"]], [best["val_ade"]], marker="*", ms=12, color=line.get_color())
    loss_ax.set(xlabel="optimiser step", ylabel="training loss", title="training loss")
    val_ax.set(xlabel="optimiser step", ylabel="val ADE", title="validation ADE (best: star)")
    for ax in (loss_ax, val_ax):
        if ax.lines:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
