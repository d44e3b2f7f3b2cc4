"""Social-Transmotion (Saadatnejad et al., ICLR 2024): token-wise fusion of trajectory and pose.

The comparison baseline of the paper's fusion figure (a): instead of concatenating one pose
vector to the trajectory representation (embedding-wise, Social-Pose), every frame's position and
every joint of every observed frame is a token of its own.

    tokens      one trajectory token per frame (T_obs observed + T_pred future frames, the
                future ones holding the last observed position) = Linear(x, y) + a frame encoding
                on the even channels and an agent encoding on the odd ones; with pose one token
                per joint per observed frame = Linear(joint) + a learned encoding of its
                (frame, joint) index. A joint enters as its displacement from the same joint at
                its last observed frame, as the reference's data pipeline gives it
    CMT         cross-modality Transformer over each agent's tokens (+ residual)
    ST          social Transformer over the trajectory tokens of all the scene's agents (+ residual)
    output      Linear(d, 2) on the primary's future trajectory tokens

It builds its own fusion (``own_fusion``) and reads ``batch.obs_pose`` directly; the adapter's
pose encoder is not used and not kept. Missing joints, unobserved frames and padded agents are
left out of attention (key masks) instead of entering as zero tokens, so a model whose joints are
all missing predicts exactly what its trajectory-only twin with the same weights predicts. During
training, tokens are dropped at random as in the paper's masking strategy (trajectory frames,
joints, and a whole agent's pose modality). Loss: MSE of the primary's future.
"""

from __future__ import annotations

import attrs
import torch
import torch.nn.functional as F
from attrs import validators
from torch import nn

from socialpose_core.backbone import Backbone, TrainDefaults
from socialpose_core.features import Features, Prediction
from socialpose_core.neighbours import AgentRows


@attrs.frozen
class SocialTransmotionConfig:
    """Social-Transmotion's JTA recipe (docs/backbones_attention.md): vita-epfl/social-transmotion at
    e2c4a33c7803289d211e2d8c79898b12cf4d1e13, configs/jta_all_visual_cues.yaml (README.md:36
    trains JTA with it), model_jta.py, dataset_jta.py. The paper §IV-D states only the loss.

    hidden 128: yaml:24 (``dim_hidden``). heads 4: yaml:23. ff 1024: yaml:25.
    cmt_layers 6: yaml:21 (``num_layers_local``). st_layers 3: yaml:22 (``num_layers_global``).
    dropout 0.1: model_jta.py:139 (create_model, :304-314, passes none; every encoding drops too).
    output_scale 1: yaml:29 (out = former(x) * scale + x, model_jta.py:279, :285).
    max_agents 1000: model_jta.py:67 (the agent encoding's rows; later agents share the last).
    traj_mask_ratio 0.1, joint_mask_ratio 0.1, modality_mask_ratio 0.3: model_jta.py:203-205,
        the values its comments give "for training" (the released file holds 0.0, its test setting).
    pose_input last_frame: dataset_jta.py:33 (every visual cue minus the same cue at the last
        observed frame); "local" feeds the pelvis-relative pose as it is (Social-Pose's input).
    """

    hidden: int = 128
    heads: int = 4
    ff: int = 1024
    cmt_layers: int = 6
    st_layers: int = 3
    dropout: float = 0.1
    output_scale: float = 1.0
    max_agents: int = 1000
    traj_mask_ratio: float = 0.1
    joint_mask_ratio: float = 0.1
    modality_mask_ratio: float = 0.3
    pose_input: str = attrs.field(default="last_frame", validator=validators.in_(("last_frame", "local")))

    def __attrs_post_init__(self):
        if self.hidden % 2:
            raise ValueError(f"social_transmotion: hidden must be even (frame and agent halves), got {self.hidden}")


def never_empty(allowed: torch.Tensor) -> torch.Tensor:
    """A query row with no key to read reads all of them (its output is never used), instead of NaN."""
    return allowed | ~allowed.any(dim=-1, keepdim=True)


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int, dropout: float):
        super().__init__()
        if dim % heads:
            raise ValueError(f"social_transmotion: width {dim} is not divisible by {heads} heads")
        self.heads, self.dropout = heads, dropout
        self.qkv = nn.Linear(dim, 3 * dim)  # nn.MultiheadAttention's in_proj; out its out_proj
        self.out = nn.Linear(dim, dim)
        nn.init.xavier_uniform_(self.qkv.weight)  # as nn.MultiheadAttention starts
        nn.init.zeros_(self.qkv.bias)
        nn.init.zeros_(self.out.bias)

    def forward(self, x, allowed):
        b, length, d = x.shape
        q, k, v = self.qkv(x).view(b, length, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(
            q, k, v, attn_mask=allowed[:, None], dropout_p=self.dropout if self.training else 0.0
        )
        return self.out(y.transpose(1, 2).reshape(b, length, d))


class EncoderLayer(nn.Module):
    """Post-norm Transformer encoder layer with ReLU (the reference's ``nn.TransformerEncoderLayer``)."""

    def __init__(self, c: SocialTransmotionConfig):
        super().__init__()
        self.attn = Attention(c.hidden, c.heads, c.dropout)
        self.ff = nn.Sequential(nn.Linear(c.hidden, c.ff), nn.ReLU(), nn.Dropout(c.dropout), nn.Linear(c.ff, c.hidden))
        self.norm1, self.norm2 = nn.LayerNorm(c.hidden), nn.LayerNorm(c.hidden)
        self.drop = nn.Dropout(c.dropout)

    def forward(self, x, allowed):
        x = self.norm1(x + self.drop(self.attn(x, allowed)))
        return self.norm2(x + self.drop(self.ff(x)))


class Former(nn.Module):
    """A stack of encoder layers with the reference's outer residual: former(x) * scale + x."""

    def __init__(self, c: SocialTransmotionConfig, layers: int):
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayer(c) for _ in range(layers))
        for layer in self.layers[1:]:  # nn.TransformerEncoder clones the one layer it is given
            layer.load_state_dict(self.layers[0].state_dict())
        self.scale = c.output_scale

    def forward(self, x, mask):
        allowed = never_empty(mask)[:, None, :]
        y = x
        for layer in self.layers:
            y = layer(y, allowed)
        return y * self.scale + x


def relative_to_last_frame(pose: torch.Tensor, valid: torch.Tensor, traj: torch.Tensor) -> torch.Tensor:
    """[B, N, T, J, C]: each joint minus the same joint at its last observed frame (the reference's
    input, dataset_jta.py:33), in the scene's frame: for 3D pose (horizontal axes in the scene's
    axes) the body's displacement is added, so it is the joint's own motion, as the reference's
    absolute joints give it; 2D pixel pose has no ground-plane position to add (its offsets
    within the image only). ``valid`` [B, N, T, J] the known joints; others are left to the masks."""
    t = pose.shape[2]
    steps = torch.arange(t, device=pose.device)[:, None]  # [T, 1]
    last = torch.where(valid, steps, torch.full_like(steps, -1)).amax(dim=2).clamp_min(0)  # [B, N, J]
    ref = pose.gather(2, last[:, :, None, :, None].expand(-1, -1, 1, -1, pose.shape[-1]))  # [B, N, 1, J, C]
    rel = pose - ref
    if pose.shape[-1] == 3:
        body = traj.gather(2, last[..., None].expand(-1, -1, -1, 2))  # [B, N, J, 2] the pelvis there
        move = traj[:, :, :, None, :] - body[:, :, None]  # [B, N, T, J, 2]
        rel = torch.cat([rel[..., :2] + move, rel[..., 2:]], dim=-1)
    return torch.where(valid[..., None], rel, torch.zeros_like(rel))


class SocialTransmotionModel(nn.Module):
    """forward(batch) -> Prediction of the primary agent (normalised frame)."""

    def __init__(self, c: SocialTransmotionConfig, obs_len: int, pred_len: int, num_joints: int = 0, coord_dim: int = 0):
        super().__init__()
        self.config = c
        self.obs_len, self.pred_len = obs_len, pred_len
        self.num_joints, self.coord_dim = num_joints, coord_dim
        d = c.hidden
        self.traj_embed = nn.Linear(2, d)
        # learned encodings as the reference's nn.Embedding(max_norm=True): each row read is
        # renormalised to norm <= 1 (model_jta.py:61-79 frame and agent halves, :109-122 pose)
        self.frame_encoding = nn.Embedding(obs_len + pred_len, d // 2, max_norm=1.0)
        self.agent_encoding = nn.Embedding(c.max_agents, d // 2, max_norm=1.0)
        if num_joints:
            self.pose_embed = nn.Linear(coord_dim, d)
            self.pose_encoding = nn.Embedding(obs_len * num_joints, d, max_norm=1.0)  # per (frame, joint)
        self.drop = nn.Dropout(c.dropout)
        self.cmt = Former(c, c.cmt_layers)
        self.st = Former(c, c.st_layers)
        self.out = nn.Linear(d, 2)

    @property
    def reads_pose(self) -> bool:
        return self.num_joints > 0

    def _drop(self, mask: torch.Tensor, ratio: float, shape=None) -> torch.Tensor:
        """Training only: drop tokens at random (the paper's masking strategy)."""
        if not self.training or ratio <= 0:
            return mask
        keep = torch.rand(shape or mask.shape, device=mask.device, dtype=torch.float32) >= ratio
        return mask & keep

    def forward(self, batch) -> Prediction:
        c = self.config
        b, n, t_obs, t_pred = batch.B, batch.N, batch.obs_len, batch.pred_len
        frames = t_obs + t_pred
        if (t_obs, t_pred) != (self.obs_len, self.pred_len):
            raise ValueError(f"social_transmotion was built for {self.obs_len} + {self.pred_len} steps, "
                             f"the batch has {t_obs} + {t_pred}")
        d = c.hidden
        observed = batch.obs_valid & batch.agent_valid[..., None]  # [B, N, T_obs]
        last = batch.unflat(Features.from_steps(batch.flat(batch.obs_traj), batch.flat(observed)).final)  # [B, N, 2]
        positions = torch.cat([batch.obs_traj, last[:, :, None].expand(b, n, t_pred, 2)], dim=2)  # [B, N, F, 2]
        future = batch.agent_valid[..., None].expand(b, n, t_pred)
        traj_ok = torch.cat([self._drop(observed, c.traj_mask_ratio), future], dim=2)  # [B, N, F]
        agent_ids = torch.arange(n, device=positions.device).clamp(max=c.max_agents - 1)
        frame = self.frame_encoding(torch.arange(frames, device=positions.device))  # [F, d/2]
        agent = self.agent_encoding(agent_ids)  # [N, d/2]
        encoding = torch.stack([frame[None].expand(n, frames, d // 2),
                                agent[:, None].expand(n, frames, d // 2)], dim=-1).reshape(n, frames, d)
        tokens = self.drop(self.traj_embed(positions) + encoding)  # even channels frame, odd agent
        ok = traj_ok
        if self.reads_pose:
            if batch.obs_pose is None:
                raise ValueError("social_transmotion was built with pose; the batch carries none (--pose none?)")
            j = batch.obs_pose.shape[3]
            if j != self.num_joints or batch.obs_pose.shape[4] != self.coord_dim:
                raise ValueError(f"social_transmotion was built for {self.num_joints} joints of {self.coord_dim}D pose, "
                                 f"the batch has {j} of {batch.obs_pose.shape[4]}D")
            joint_ok = batch.pose_mask & observed[..., None]  # [B, N, T_obs, J]
            pose = batch.obs_pose
            if c.pose_input == "last_frame":
                pose = relative_to_last_frame(pose, joint_ok, batch.obs_traj)
            joint_ok = self._drop(joint_ok, c.joint_mask_ratio)
            joint_ok = self._drop(joint_ok, c.modality_mask_ratio, shape=(b, n, 1, 1))
            index = torch.arange(t_obs * j, device=pose.device)  # frame * J + joint
            pose = self.drop(self.pose_embed(pose).reshape(b, n, t_obs * j, d) + self.pose_encoding(index))
            tokens = torch.cat([tokens, pose], dim=2)
            ok = torch.cat([traj_ok, joint_ok.reshape(b, n, t_obs * j)], dim=2)

        # cross-modality Transformer: each real agent's own tokens (padded slots are never computed)
        rows = AgentRows(batch.agent_valid)
        local = rows.put(self.cmt(rows.take(tokens.reshape(b * n, -1, d)), rows.take(ok.reshape(b * n, -1))))
        traj_tokens = local[:, :frames].reshape(b, n * frames, d)
        # social Transformer: the trajectory tokens of all the scene's agents
        social = self.st(traj_tokens, traj_ok.reshape(b, n * frames))
        primary = self.out(social.view(b, n, frames, d)[:, 0, t_obs:])  # [B, T_pred, 2]

        traj = torch.cat([primary[:, None], primary.new_zeros(b, n - 1, t_pred, 2)], dim=1)[:, :, None]
        valid = torch.zeros_like(batch.agent_valid)
        valid[:, 0] = batch.agent_valid[:, 0]
        return Prediction(traj=traj, mode_logits=traj.new_zeros(b, n, 1), pred_valid=valid)


class SocialTransmotion(Backbone):
    name = "social_transmotion"
    kind = "own_fusion"
    capabilities = frozenset({"own_fusion", "primary_only"})
    Config = SocialTransmotionConfig
    smoke_config = {"hidden": 32, "heads": 2, "ff": 64, "cmt_layers": 1, "st_layers": 1, "dropout": 0.0}
    # batch 4: yaml:3; 50 epochs: yaml:4; Adam (default betas) lr 1e-4: yaml:8, train_jta.py:132;
    # x0.1 from epoch 40 (= 4/5 of 50): yaml:9-10, train_jta.py:70-72; clip 1.0: yaml:14,
    # train_jta.py:194; no weight decay: train_jta.py:132
    train_defaults = TrainDefaults(lr=1e-4, lr_step=40, lr_gamma=0.1, batch_size=4, epochs=50,
                                   weight_decay=0.0, grad_clip=1.0)
    description = "Social-Transmotion: trajectory and per-joint pose tokens, cross-modality + social Transformers"

    def traj_width(self) -> int:
        return self.config.hidden

    def build_model(self, widths, pose_encoder):
        # the adapter's pose encoder only tells the layout; it is not part of this model
        if pose_encoder is None:
            return SocialTransmotionModel(self.config, widths.obs_len, widths.pred_len)
        return SocialTransmotionModel(self.config, widths.obs_len, widths.pred_len,
                                      pose_encoder.num_joints, pose_encoder.coord_dim)
