"""Qualitative examples as in the paper's figures (Figs. "qualitative examples" on JTA and Human3.6M):
for the primary agent the ground truth in green, the trajectory-only model's prediction in red
and the pose model's in blue; every other agent in grey; the pose of the last observed frame drawn
for every agent (3D: a top-down view, magnified; 2D: the image-plane body, upright).

Two figures, so the selection is visible: the test scenes where the pose model gains most
(``qualitative_gain.png``, as a paper picks its examples) and a seeded random choice
(``qualitative_random.png``).
"""

from __future__ import annotations

import numpy as np
import torch

from socialpose_experiments.common import display, fmt, plt
from socialpose_core.metrics import primary_ade

TRUTH, BASELINE, POSE, OTHER = "tab:green", "tab:red", "tab:blue", "0.6"


def _predict(trained, scenes):
    from socialpose_core.engine.trainer import make_batch

    batch = make_batch(trained.config, scenes)
    with torch.no_grad():
        trained.model.eval()
        return trained.model.predict(batch).most_likely().numpy()  # [S, N, T, 2]


def _draw_pose(ax, scene, n, skeleton, kind, colour):
    obs = scene.meta.protocol.obs_len
    if not scene.valid[n, obs - 1]:
        return
    pose = getattr(scene, f"pose{kind}")[n, obs - 1]
    ok = getattr(scene, f"joint_valid{kind}")[n, obs - 1]
    centre = scene.traj[n, obs - 1]
    if kind == "3d":
        xy = centre + 3.0 * pose[:, :2]
    else:  # one person height drawn as about 1.5 units of the trajectory, upright
        xy = centre + np.stack([pose[:, 0], -pose[:, 1]], -1) / scene.meta.pose2d_scale * 1.5
    edges = np.array([(a, b) for a, b in skeleton.edge_indices if ok[a] and ok[b]], dtype=int).reshape(-1, 2)
    if len(edges):  # one line, its bones apart by NaN breaks: a Line2D per bone made drawing the slowest part
        bones = np.full((len(edges), 3, 2), np.nan)
        bones[:, 0], bones[:, 1] = xy[edges[:, 0]], xy[edges[:, 1]]
        ax.plot(bones[..., 0].ravel(), bones[..., 1].ravel(), color=colour, lw=0.8)


def draw_scenes(pyplot, scenes, baseline, pose_model, path, title):
    from socialpose_core.skeletons import get_skeleton

    base_p, pose_p = _predict(baseline, scenes), _predict(pose_model, scenes)
    kind = pose_model.config.pose
    skeleton = get_skeleton(pose_model.config.skeleton) if pose_model.config.skeleton else None
    cols = min(len(scenes), 4)
    rows = (len(scenes) + cols - 1) // cols
    fig, axes = pyplot.subplots(rows, cols, figsize=(4 * cols, 4 * rows), squeeze=False)
    for ax in axes.flat[len(scenes):]:
        ax.axis("off")
    for i, (ax, scene) in enumerate(zip(axes.flat, scenes)):
        obs = scene.meta.protocol.obs_len
        for n in range(scene.num_agents):
            v = scene.valid[n]
            colour = "k" if n == 0 else OTHER
            o = scene.traj[n, :obs][v[:obs]]
            ax.plot(o[:, 0], o[:, 1], color=colour, lw=1.5 if n == 0 else 1)
            if n:
                f = scene.traj[n, obs - 1:][v[obs - 1:]]
                ax.plot(f[:, 0], f[:, 1], color=OTHER, lw=1, ls=":")
            if skeleton is not None and kind != "none":
                _draw_pose(ax, scene, n, skeleton, kind, "k" if n == 0 else OTHER)
        start = scene.traj[0, obs - 1][None]
        fut = scene.valid[0, obs:]
        truth = np.concatenate([start, scene.traj[0, obs:][fut]])
        ax.plot(truth[:, 0], truth[:, 1], color=TRUTH, lw=2, label="ground truth")
        for p, colour, label in ((base_p, BASELINE, display(baseline.config.backbone)),
                                 (pose_p, POSE, f"{display(pose_model.config.backbone)} + {kind.upper()} pose")):
            line = np.concatenate([start, p[i, 0]])
            ax.plot(line[:, 0], line[:, 1], color=colour, lw=2, label=label)
        own = np.concatenate([scene.traj[0][scene.valid[0]], base_p[i, 0], pose_p[i, 0]])
        lo, hi = own.min(0), own.max(0)
        half = 0.5 * max(hi - lo) + 2.0  # the primary's paths and 2 units around them
        mid = 0.5 * (lo + hi)
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_aspect("equal")
        ax.set_title(scene.meta.scene_id, fontsize=7)
        if i == 0:
            ax.legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    pyplot.close(fig)


def run_qualitative(ctx):
    ctx.title = 'Qualitative results (Figs. "qualitative examples")'
    pose = ctx.pose_kind("3d")
    count = ctx.option("scenes", 4, int, low=1)
    baseline = ctx.train(ctx.config("none"), "baseline")
    model = ctx.train(ctx.config(pose), "pose")
    test = ctx.scenes(model.config)["test"]
    ade_b = ctx.per_scene(baseline, test, metrics={"ade": primary_ade})[0]["ade"].numpy()
    ade_p = ctx.per_scene(model, test, metrics={"ade": primary_ade})[0]["ade"].numpy()
    delta = np.nan_to_num(ade_b - ade_p, nan=-np.inf)
    best = list(np.argsort(-delta)[:count])
    rng = np.random.default_rng(ctx.seed)
    random = sorted(rng.choice(len(test), size=min(count, len(test)), replace=False).tolist())
    rows = [[test[i].meta.scene_id, "gain" if i in best else "random", fmt(ade_b[i]), fmt(ade_p[i])]
            for i in dict.fromkeys(best + random)]
    ctx.results.update(gain_scenes=[test[i].meta.scene_id for i in best],
                       random_scenes=[test[i].meta.scene_id for i in random],
                       ade={test[i].meta.scene_id: [float(ade_b[i]), float(ade_p[i])] for i in dict.fromkeys(best + random)},
                       wins=float(np.mean(ade_p < ade_b)))
    ctx.table("Scenes drawn", ["scene", "chosen as", "ADE baseline", "ADE pose"], rows,
              f"The pose model's ADE is lower on {np.mean(ade_p < ade_b):.0%} of the {len(test)} test scenes.")
    pyplot = plt()
    if pyplot is not None:
        draw_scenes(pyplot, [test[i] for i in best], baseline, model, ctx.folder / "qualitative_gain.png",
                    "test scenes where the pose model gains most")
        draw_scenes(pyplot, [test[i] for i in random], baseline, model, ctx.folder / "qualitative_random.png",
                    f"random test scenes (seed {ctx.seed})")
        ctx.figure("qualitative_gain.png", "Primary: truth green, trajectory-only red, pose model blue; other agents "
                   "grey (observed solid, future dotted); the last observed pose drawn. Largest gains.")
        ctx.figure("qualitative_random.png", "The same for a random choice of test scenes.")
    ctx.section("The paper's figures", "Figs. \"qualitative examples\" (JTA, Human3.6M): AutoBots against AutoBots + 3D "
                "pose on chosen test scenes, in the same colours; the pose model follows turns the trajectory-only "
                "model misses.")
