"""Attention maps of the pose encoder (paper §IV-G, Fig. "attention map").

Per-joint maps come from the joint-token encoder (one token per joint per frame, so attention
weights land on joints directly); per-frame maps come from it and from the paper's frame-token
Transformer encoder. The map is the attention each key token *receives*: for every agent with pose
in every test scene, the weights are averaged over heads, layers and the agent's valid query
tokens, giving a distribution over its (frame, joint) tokens that sums to 1; these are averaged
over all agents of the whole test set. A joint's score is its share summed over frames (and a
frame's over joints), so the scores of a map sum to 1 (uniform attention: 1/J per joint).
"""

from __future__ import annotations

import numpy as np
import torch

from socialpose_experiments.common import display, fmt, plt


def received_attention(model, config, scenes) -> dict:
    """{"tokens": [T, J] (joint_token) or [T] (transformer) mean received attention, "agents": n,
    "mean_pose": [J, C] mean normalised pose at the last observed frame}."""
    from socialpose_core.engine.trainer import iterate_batches

    kind = model.pose_encoder.config.kind
    total, count = None, 0
    pose_sum, pose_n = None, None
    model.eval()
    with torch.no_grad():
        for batch in iterate_batches(config, scenes):
            _, attention = model.encode_pose(batch, return_attention=True)
            if not attention:
                raise ValueError(f"the {kind} pose encoder has no attention")
            a, t, j = batch.A, batch.obs_len, batch.obs_pose.shape[3]
            mask = batch.flat(batch.pose_mask) & batch.flat(batch.obs_valid)[..., None]  # [A, T, J]
            tokens = mask.reshape(a, t * j) if kind == "joint_token" else mask.any(-1)  # [A, L]
            agent = tokens.any(-1) & batch.flat(batch.agent_valid)
            w = torch.stack(attention).mean(dim=(0, 2))  # layers and heads -> [A, Lq, Lk]
            q = tokens.float()
            per_agent = (w * q[..., None]).sum(1) / q.sum(1, keepdim=True).clamp_min(1)  # [A, Lk]
            per_agent = per_agent[agent].double()
            s = per_agent.sum(0)
            total = s if total is None else total + s
            count += int(agent.sum())
            last = batch.flat(batch.obs_pose)[:, -1]  # [A, J, C]
            ok = batch.flat(batch.pose_mask)[:, -1] & agent[:, None]
            ps = (last * ok[..., None]).sum(0).double()
            pose_sum = ps if pose_sum is None else pose_sum + ps
            pose_n = ok.sum(0) if pose_n is None else pose_n + ok.sum(0)
    tokens = (total / max(count, 1)).numpy()
    if kind == "joint_token":
        tokens = tokens.reshape(config.obs_len, -1)
    mean_pose = (pose_sum / pose_n.clamp_min(1)[:, None]).numpy()
    return {"tokens": tokens, "agents": count, "mean_pose": mean_pose}


def _joint_names(config) -> list[str]:
    from socialpose_core.engine.trainer import config_joint_names
    from socialpose_core.skeletons import get_skeleton

    return config_joint_names(config) or list(get_skeleton(config.skeleton).joints)


def run_attention(ctx):
    ctx.title = 'Attention maps of the pose encoder (Fig. "attention map")'
    pose = ctx.pose_kind("3d")
    joint_model = ctx.train(ctx.config(pose, pose_encoder={"kind": "joint_token"}), "joint_token")
    frame_model = ctx.train(ctx.config(pose), "transformer")
    test = ctx.scenes(joint_model.config)["test"]
    joint_map = received_attention(joint_model.model, joint_model.config, test)
    frame_map = received_attention(frame_model.model, frame_model.config, test)
    names = _joint_names(joint_model.config)
    tokens = joint_map["tokens"]  # [T, J]
    per_joint, per_frame = tokens.sum(0), tokens.sum(1)
    frames_tf = frame_map["tokens"]
    order = np.argsort(-per_joint)
    from socialpose_core.skeletons import get_skeleton

    skeleton = get_skeleton(joint_model.config.skeleton)
    limbs = set(skeleton.subsets.get("arms_legs", ()))
    top = [names[i] for i in order[:len(limbs) or 8]]
    ctx.results.update(per_joint=dict(zip(names, per_joint.tolist())), per_frame_joint_token=per_frame.tolist(),
                       per_frame_transformer=frames_tf.tolist(), tokens=tokens.tolist(), agents=joint_map["agents"],
                       top_joints=top, arms_legs=sorted(limbs))
    t = len(per_frame)
    rows = [[r + 1, names[i], fmt(per_joint[i]), "yes" if names[i] in limbs else ""] for r, i in enumerate(order)]
    ctx.table("Per joint (joint-token encoder)", ["rank", "joint", "attention share", "in arms_legs"], rows,
              f"Mean over {joint_map['agents']} agents with pose in {len(test)} test scenes; uniform = "
              f"{1 / len(names):.3f}. Top {len(top)}: {', '.join(top)}; {len(set(top) & limbs)} of them are among "
              "the paper's arms-and-legs joints.")
    frame_rows = [[f"t{k - t + 1}" if k < t - 1 else "t0 (last)", fmt(per_frame[k]), fmt(frames_tf[k])] for k in range(t)]
    ctx.table("Per observed frame", ["frame", "joint-token encoder", "transformer encoder (frame tokens)"], frame_rows,
              "Attention share received by each observed frame (t0 = last observed).")
    pyplot = plt()
    if pyplot is not None:
        _draw_skeleton(pyplot, skeleton, names, joint_map["mean_pose"], per_joint, ctx.folder / "attention_skeleton.png",
                       f"{display(ctx.backbone)} + {pose.upper()} pose, joint-token encoder")
        _draw_heatmap(pyplot, names, tokens, frames_tf, ctx.folder / "attention_heatmap.png")
        ctx.figure("attention_skeleton.png", "Attention per joint, drawn on the mean last observed pose (front view)")
        ctx.figure("attention_heatmap.png", "Attention per joint and frame (joint-token encoder) and per frame "
                   "(frame-token Transformer encoder)")
    ctx.section("The paper's figure", "Fig. \"attention map\" (JTA): spatially, the ankles, knees, wrists and elbows "
                "score highest; the eight highest-scoring joints give Table \"selected joints\" (`joints`).")


def _draw_skeleton(pyplot, skeleton, names, mean_pose, score, path, title):
    idx = {n: i for i, n in enumerate(names)}
    if mean_pose.shape[1] == 3:  # normalised frame: x forward, y left, z up -> front view (-y right, z up)
        xy = np.stack([-mean_pose[:, 1], mean_pose[:, 2]], -1)
    else:  # image plane: u right, v down
        xy = np.stack([mean_pose[:, 0], -mean_pose[:, 1]], -1)
    fig, ax = pyplot.subplots(figsize=(4, 5))
    for a, b in skeleton.edges:
        if a in idx and b in idx:
            ax.plot(xy[[idx[a], idx[b]], 0], xy[[idx[a], idx[b]], 1], color="0.6", lw=2, zorder=1)
    sc = ax.scatter(xy[:, 0], xy[:, 1], c=score, s=60 + 2400 * score, cmap="inferno_r", edgecolors="k", zorder=2)
    fig.colorbar(sc, ax=ax, label="attention share")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xticks([]), ax.set_yticks([])
    ax.set_title(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    pyplot.close(fig)


def _draw_heatmap(pyplot, names, tokens, frames_tf, path):
    t = tokens.shape[0]
    fig, axes = pyplot.subplots(1, 2, figsize=(10, 5), gridspec_kw={"width_ratios": [3, 1]})
    im = axes[0].imshow(tokens.T, aspect="auto", cmap="viridis")
    axes[0].set_yticks(range(len(names)), names, fontsize=7)
    axes[0].set_xticks(range(t), [str(k - t + 1) for k in range(t)])
    axes[0].set_xlabel("observed frame (0 = last)")
    axes[0].set_title("joint-token encoder: attention per joint and frame", fontsize=9)
    fig.colorbar(im, ax=axes[0])
    axes[1].bar(range(t), frames_tf, color="tab:blue")
    axes[1].set_xticks(range(t), [str(k - t + 1) for k in range(t)], fontsize=7)
    axes[1].set_title("transformer encoder: per frame", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    pyplot.close(fig)
