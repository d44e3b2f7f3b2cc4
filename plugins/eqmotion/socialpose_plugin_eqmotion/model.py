"""EqMotion (Xu et al., CVPR 2023): equivariant feature learning, interaction reasoning, K prediction heads.

Interleaved. Each agent carries invariant node features h (speeds and turning angles) and
equivariant coordinate features x, v [C, 2] (linear combinations over time of its centred DCT
coefficients). Every update keeps them so: x moves by sums of (x_i - x_j) weighted by invariant
factors, by linear maps over channels (never over the x/y axes), and by an equivariant
non-linearity; h changes only through distances and other invariants. Rotating and translating
the observed scene therefore rotates and translates every prediction (tested without pose).

    sequence encoder     invariant features: |v_t| and the turning angles -> h        [A, hidden]
    ------ fusion point: the invariant node features, h ⊕ H_pose.final projected back to hidden ------
    interaction encoder  equivariant features from the batch (scene-centred, DCT over time,
                         channel maps), interaction categories (reasoning), feature layers
    decoder              K heads (a feature layer + a channel map each) -> inverse DCT -> K futures;
                         a mode score per head from invariants (h_k and predicted distances)

Time axes: the layers over time are sized by the protocol the model is built for
(``widths.obs_len`` / ``widths.pred_len``); a batch of another window (the Predictor at another
step) is resampled linearly in time to them and back, which is linear over time and keeps the
equivariance. Loss: best-of-K (EqMotion's minimum over heads of the
average displacement, ``loss="mse"`` for its square) over every agent with a known future, plus a
cross-entropy that teaches the mode score which head was best.
"""

from __future__ import annotations

import math
from typing import Optional

import attrs
import torch
import torch.nn.functional as F
from attrs import validators
from torch import nn

from socialpose_core.backbone import Backbone, TrainDefaults
from socialpose_core.features import Features, Prediction


@attrs.frozen
class EqMotionConfig:
    """EqMotion's pedestrian recipe (docs/backbones_attention.md): MediaBrain-SJTU/EqMotion at
    5aec2e0b61c511fa93a24138dd90da59a089084b, its ETH/UCY code (README.md:105 the command,
    ``python main_eth_diverse.py --subset NAME``). The paper §IV-D states none of these values.

    hidden 64: main_eth_diverse.py:41 (``--nf``), half speed and half turning-angle embeddings
        (eth_ucy/model_t.py:15-16, :146-148).
    channels 64: main_eth_diverse.py:106-109 (128 on zara1 only).
    feature_layers 3: main_eth_diverse.py:47 (``--n_layers 4``) -> n_layers - 1 layers (model_t.py:56).
    modes 20: model_t.py:59-62 (20 heads).
    categories 4, tau 1: model_t.py:26-28.
    loss ade: main_eth_diverse.py:254-256 (the minimum over heads of the mean L2 distance);
        "mse" squares it. The paper's "original loss implementations" (§IV-D).
    supervise_all False: main_eth_diverse.py:77, :250-256 (without ``--supervise_all``, which the
        command leaves out, only the ego agent is supervised).
    score_weight 1: ours (the reference has no mode scores; see the docs).
    """

    hidden: int = 64
    channels: int = 64
    feature_layers: int = 3
    modes: int = 20
    categories: int = 4
    tau: float = 1.0
    loss: str = attrs.field(default="ade", validator=validators.in_(("ade", "mse")))
    supervise_all: bool = False
    score_weight: float = 1.0  # weight of the mode-score cross-entropy

    def __attrs_post_init__(self):
        if self.hidden % 2:
            raise ValueError(f"eqmotion: hidden must be even (speed and angle halves), got {self.hidden}")


@attrs.define(eq=False)
class EqFeatures(Features):
    """The interaction encoder's output: invariant h (``final``) plus the equivariant state the heads read."""

    coords: Optional[torch.Tensor] = None  # [B, N, C, 2]
    vel: Optional[torch.Tensor] = None  # [B, N, C, 2]
    category: Optional[torch.Tensor] = None  # [B, N, N, categories]
    center: Optional[torch.Tensor] = None  # [B, 1, 1, 2] the scene centroid
    agents: Optional[torch.Tensor] = None  # [B, N] agents with an observed position


# -- time axis: filling, resampling, DCT --------------------------------------------------------


def fill_unobserved(pos: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """[..., T, 2]: unobserved steps take the nearest earlier observed position (the first one before it).

    Copies of observed positions, so the fill turns and moves with the scene.
    """
    t = valid.shape[-1]
    steps = torch.arange(t, device=pos.device).expand_as(valid)
    previous = torch.where(valid, steps, torch.full_like(steps, -1)).cummax(dim=-1).values
    first = torch.where(valid, steps, torch.full_like(steps, t - 1)).amin(dim=-1, keepdim=True)
    index = torch.where(previous < 0, first.expand_as(previous), previous)
    return pos.gather(-2, index[..., None].expand_as(pos))


def resample_matrix(src: int, dst: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """[dst, src] linear interpolation over time, first and last steps aligned (identity if equal)."""
    if src == dst:
        return torch.eye(src, device=device, dtype=dtype)
    if dst == 1:
        m = torch.zeros(1, src, device=device, dtype=dtype)
        m[0, -1] = 1.0
        return m
    at = torch.linspace(0, src - 1, dst, device=device, dtype=dtype)
    lo = at.floor().long().clamp(max=src - 1)
    hi = (lo + 1).clamp(max=src - 1)
    w = at - lo
    m = torch.zeros(dst, src, device=device, dtype=dtype)
    rows = torch.arange(dst, device=device)
    m[rows, lo] += 1 - w
    m[rows, hi] += w
    return m


def dct_matrix(n: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """[n, n] orthonormal DCT-II; its inverse is its transpose."""
    k = torch.arange(n, dtype=dtype, device=device)[:, None]
    i = torch.arange(n, dtype=dtype, device=device)[None]
    m = torch.cos(math.pi * (i + 0.5) * k / n) * math.sqrt(2.0 / n)
    m[0] = m[0] / math.sqrt(2.0)
    return m


def time_map(matrix: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Apply a [L_out, L_in] matrix along the time/channel axis of x [..., L_in, 2]."""
    return torch.einsum("ol,...ld->...od", matrix, x)


class ChannelLinear(nn.Module):
    """A linear map over the channel axis of [..., L_in, 2] (no bias: keeps the equivariance)."""

    def __init__(self, l_in: int, l_out: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(l_out, l_in))
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))

    def forward(self, x):
        return time_map(self.weight, x)


def centroid(x: torch.Tensor, agents: torch.Tensor) -> torch.Tensor:
    """[B, 1, 1, 2]: mean of x [B, N, C, 2] over the scene's real agents and all channels."""
    w = agents.to(x.dtype)[:, :, None, None]
    return (x * w).sum((1, 2), keepdim=True) / (w.sum(1, keepdim=True) * x.shape[2]).clamp_min(1.0)


def observed_positions(batch, length: int) -> torch.Tensor:
    """[B, N, length, 2]: observed positions, gaps filled, resampled to ``length`` steps."""
    pos = fill_unobserved(batch.obs_traj, batch.obs_valid)
    return time_map(resample_matrix(batch.obs_len, length, pos.device, pos.dtype), pos)


def velocities(pos: torch.Tensor) -> torch.Tensor:
    """[..., L, 2] displacements, the first step repeating the second (reference)."""
    v = pos[..., 1:, :] - pos[..., :-1, :]
    return torch.cat([v[..., :1, :], v], dim=-2)


# -- the layers ---------------------------------------------------------------------------------


def mlp(i: int, h: int, o: int, last_act: bool = True) -> nn.Sequential:
    layers = [nn.Linear(i, h), nn.SiLU(), nn.Linear(h, o)]
    return nn.Sequential(*layers, nn.SiLU()) if last_act else nn.Sequential(*layers)


def pairs(x: torch.Tensor):
    """x [B, N, ...] -> (x_i, x_j) broadcast to [B, N, N, ...]."""
    n = x.shape[1]
    xi = x[:, :, None].expand(-1, -1, n, *x.shape[2:])
    xj = x[:, None].expand(-1, n, -1, *x.shape[2:])
    return xi, xj


class InteractionReasoning(nn.Module):
    """Soft interaction categories per agent pair from invariant features (reference ``calc_category``)."""

    def __init__(self, nf: int, c: int, categories: int, tau: float):
        super().__init__()
        self.tau = tau
        self.coord_mlp = mlp(2 * c, nf, 2 * c)
        self.edge_mlp = mlp(2 * nf + 2 * c, nf, nf)
        self.node_mlp = mlp(2 * nf, nf, nf)
        self.category_mlp = mlp(2 * nf + 2 * c, nf, categories)

    def forward(self, h, x, agents):
        """h [B, N, nf], x [B, N, 2C, 2], agents [B, N] -> [B, N, N, categories]."""
        xi, xj = pairs(x)
        dist = self.coord_mlp((xi - xj).norm(dim=-1))  # [B, N, N, 2C]
        hi, hj = pairs(h)
        edge = self.edge_mlp(torch.cat([hi, hj, dist], dim=-1))
        others = _neighbour_mask(agents, include_self=False)[..., None]
        node = self.node_mlp(torch.cat([h, (edge * others).sum(2)], dim=-1))
        ni, nj = pairs(node)
        return F.softmax(self.category_mlp(torch.cat([ni, nj, dist], dim=-1)) / self.tau, dim=-1)


def _neighbour_mask(agents: torch.Tensor, include_self: bool) -> torch.Tensor:
    """[B, N, N] pairs of real agents (optionally without i == j)."""
    m = agents[:, :, None] & agents[:, None, :]
    if not include_self:
        m = m & ~torch.eye(agents.shape[1], dtype=torch.bool, device=agents.device)
    return m.to(torch.float32)


class FeatureLayer(nn.Module):
    """One equivariant feature-learning layer (reference ``Feature_learning_layer``, reasoning input).

    x <- x + a(h) * (x - centroid)                          inner-agent attention
    x <- x + sum_j f_ij * (x_i - x_j), f_ij = sum_c cat_ijc * mlp_c(h_i, h_j, |x_i - x_j|)
    x <- x + W_v v;  x <- equivariant non-linearity(x)
    h <- h + mlp(h, sum_{j != i} edge_ij)
    """

    def __init__(self, nf: int, c: int, categories: int):
        super().__init__()
        self.edge_mlp = mlp(2 * nf + c, nf, nf)
        self.category_mlps = nn.ModuleList(mlp(2 * nf + c, nf, c) for _ in range(categories))
        self.factor_mlp = mlp(c, c, c)
        self.node_mlp = mlp(2 * nf, nf, nf, last_act=False)
        self.coord_vel = ChannelLinear(c, c)
        self.layer_q = ChannelLinear(c, c)
        self.layer_k = ChannelLinear(c, c)
        self.mlp_q = nn.Sequential(nn.Linear(nf, c), nn.SiLU())

    def forward(self, h, x, vel, category, agents):
        xi, xj = pairs(x)
        diff = xi - xj  # [B, N, N, C, 2]
        hi, hj = pairs(h)
        edge_in = torch.cat([hi, hj, diff.norm(dim=-1)], dim=-1)
        edge = self.edge_mlp(edge_in)

        x = x + self.mlp_q(h)[..., None] * (x - centroid(x, agents))
        factors = sum(category[..., i:i + 1] * m(edge_in) for i, m in enumerate(self.category_mlps))
        factors = self.factor_mlp(factors) * _neighbour_mask(agents, include_self=True)[..., None]
        x = x + (factors[..., None] * diff).sum(2)
        x = x + self.coord_vel(vel)
        x = self.non_linear(x, agents)

        others = _neighbour_mask(agents, include_self=False)[..., None]
        h = h + self.node_mlp(torch.cat([h, (edge * others).sum(2)], dim=-1))
        return h, x

    def non_linear(self, x, agents, eps: float = 1e-4):
        """Keep q where q·k >= 0, else remove q's component along k (a vector-neuron ReLU)."""
        mean = centroid(x, agents)
        x = x - mean
        q, k = self.layer_q(x), self.layer_k(x)
        product = (q * k).sum(-1, keepdim=True)
        out = torch.where(product >= 0, q, q - product / ((k * k).sum(-1, keepdim=True) + eps) * k)
        return out + mean


# -- the three parts ----------------------------------------------------------------------------


class InvariantEncoder(nn.Module):
    """Speeds and turning angles over the observed steps -> invariant node features h."""

    def __init__(self, c: EqMotionConfig, obs_len: int):
        super().__init__()
        if obs_len < 2:
            raise ValueError(f"eqmotion needs at least 2 observed steps, the protocol has {obs_len}")
        self.obs_len = obs_len
        self.embed_speed = nn.Linear(obs_len, c.hidden // 2)
        self.embed_angle = nn.Linear(obs_len, c.hidden // 2)

    def forward(self, batch, pose, eps: float = 1e-6):
        vel = velocities(observed_positions(batch, self.obs_len))  # [B, N, L, 2]
        prev = torch.cat([vel[..., :1, :], vel[..., :-1, :]], dim=-2)
        cos = (prev * vel).sum(-1) / ((prev.norm(dim=-1) + eps) * (vel.norm(dim=-1) + eps))
        angle = torch.acos(cos.clamp(-1.0, 1.0))
        h = torch.cat([self.embed_speed(vel.norm(dim=-1)), self.embed_angle(angle)], dim=-1)  # [B, N, hidden]
        h = batch.flat(h)
        mask = batch.flat(batch.obs_valid)
        return Features(per_step=h[:, None].expand(-1, mask.shape[1], -1), mask=mask, final=h)


class EquivariantInteraction(nn.Module):
    """Equivariant features of every agent, interaction categories, then the feature layers."""

    def __init__(self, c: EqMotionConfig, nf: int, obs_len: int):
        super().__init__()
        self.obs_len = obs_len
        self.coord_trans = ChannelLinear(obs_len, c.channels)
        self.vel_trans = ChannelLinear(obs_len, c.channels)
        self.reasoning = InteractionReasoning(nf, c.channels, c.categories, c.tau)
        self.layers = nn.ModuleList(FeatureLayer(nf, c.channels, c.categories) for _ in range(c.feature_layers))

    def forward(self, features, batch):
        agents = batch.agent_valid & batch.obs_valid.any(-1)  # [B, N]
        pos = observed_positions(batch, self.obs_len)  # [B, N, L, 2]
        center = centroid(pos, agents)
        dct = dct_matrix(self.obs_len, pos.device, pos.dtype)
        x = time_map(dct, pos - center)
        vel = time_map(dct, velocities(pos))
        x_mean = centroid(x, agents)
        x = self.coord_trans(x - x_mean) + x_mean  # [B, N, C, 2]
        vel = self.vel_trans(vel)
        h = batch.unflat(features.final)  # [B, N, nf]
        category = self.reasoning(h, torch.cat([x, vel], dim=2), agents)
        for layer in self.layers:
            h, x = layer(h, x, vel, category, agents)
        h = batch.flat(h)
        return EqFeatures(
            per_step=h[:, None].expand(-1, features.mask.shape[1], -1), mask=features.mask, final=h,
            coords=x, vel=vel, category=category, center=center, agents=agents,
        )


class PredictionHeads(nn.Module):
    """K heads: a feature layer and a channel map to the future's DCT coefficients each; a mode score each."""

    def __init__(self, c: EqMotionConfig, nf: int, pred_len: int):
        super().__init__()
        self.pred_len = pred_len
        self.heads = nn.ModuleList(FeatureLayer(nf, c.channels, c.categories) for _ in range(c.modes))
        self.outputs = nn.ModuleList(ChannelLinear(c.channels, pred_len) for _ in range(c.modes))
        # the reference has no mode scores; one is needed for "the most likely mode" (see docs)
        self.score = None
        if c.modes > 1:  # shared by the heads; no output bias (it would cancel in the softmax over heads)
            self.score = nn.Sequential(nn.Linear(nf + pred_len, nf), nn.SiLU(), nn.Linear(nf, 1, bias=False))

    def forward(self, features, batch, pose):
        if not isinstance(features, EqFeatures):
            raise TypeError("eqmotion's heads read EqFeatures (the equivariant state of its interaction encoder)")
        h, x, vel, agents = batch.unflat(features.final), features.coords, features.vel, features.agents
        idct = dct_matrix(self.pred_len, x.device, x.dtype).T
        to_protocol = resample_matrix(self.pred_len, batch.pred_len, x.device, x.dtype) @ idct  # [T_pred, L_out]
        last = Features.from_steps(batch.flat(batch.obs_traj), batch.flat(batch.obs_valid)).final
        last = batch.unflat(last)  # [B, N, 2]
        futures, scores = [], []
        for head, output in zip(self.heads, self.outputs):
            hk, xk = head(h, x, vel, features.category, agents)
            mean = centroid(xk, agents)
            coeff = output(xk - mean) + mean  # [B, N, L_out, 2] DCT coefficients
            future = time_map(to_protocol, coeff) + features.center  # [B, N, T_pred, 2]
            futures.append(future)
            if self.score is not None:
                reach = (time_map(idct, coeff) + features.center - last[:, :, None]).norm(dim=-1)  # invariant
                scores.append(self.score(torch.cat([hk, reach], dim=-1)).squeeze(-1))
        traj = torch.stack(futures, dim=2)  # [B, N, K, T_pred, 2]
        logits = torch.stack(scores, dim=-1) if scores else traj.new_zeros(batch.B, batch.N, 1)
        valid = batch.agent_valid & batch.obs_valid[:, :, -1]
        return Prediction(traj=traj, mode_logits=logits, pred_valid=valid)


def best_of_k_loss(pred: Prediction, batch, config: EqMotionConfig) -> torch.Tensor:
    """EqMotion's minimum over heads of each agent's average error, plus the mode-score cross-entropy."""
    supervised = pred.pred_valid & batch.agent_valid  # [B, N]
    if not config.supervise_all:  # the reference's default: the ego (primary) agent only
        supervised = supervised & (torch.arange(batch.N, device=supervised.device) == 0)
    mask = (batch.fut_valid & supervised[..., None]).float()  # [B, N, T]
    diff = pred.traj - batch.fut_traj[:, :, None]
    err = diff.norm(dim=-1) if config.loss == "ade" else (diff**2).sum(-1)  # [B, N, K, T]
    steps = mask.sum(-1)  # [B, N]
    per_mode = (err * mask[:, :, None]).sum(-1) / steps.clamp_min(1.0)[..., None]  # [B, N, K]
    best = per_mode.min(dim=-1)
    agents = (steps > 0).float()
    count = agents.sum().clamp_min(1.0)
    loss = (best.values * agents).sum() / count
    if pred.num_modes > 1 and config.score_weight:
        ce = F.cross_entropy(pred.mode_logits.flatten(0, 1), best.indices.flatten(), reduction="none")
        loss = loss + config.score_weight * (ce * agents.flatten()).sum() / count
    return loss


class EqMotion(Backbone):
    name = "eqmotion"
    kind = "interleaved"
    Config = EqMotionConfig
    # with pose the adapter projects hidden + d_pose back to hidden: the graph layers and the K
    # heads keep their size (an instance follows its config's hidden width)
    model_width = 64  # the default; an instance takes its config's (width_field)
    width_field = "hidden"
    # the smoke model keeps the hidden width (the contract checks model_width) and shrinks the rest
    smoke_config = {"channels": 8, "feature_layers": 1, "modes": 3}
    # lr 1e-3: main_eth_diverse.py:111-114 (5e-4 on hotel only; the --lr default is overwritten);
    # batch 100: :17; 60 epochs: :19; a constant rate: the decay (x0.8 every 2 epochs, :37-39,
    # :182-184) runs only with --apply_decay, which README.md:105 leaves out; weight decay 1e-12:
    # :61, :158; no gradient clipping: :258-260
    train_defaults = TrainDefaults(lr=1e-3, lr_step=10, lr_gamma=1.0, batch_size=100, epochs=60,
                                   weight_decay=1e-12, grad_clip=None)
    description = "EqMotion: equivariant feature learning with interaction reasoning and K prediction heads"

    def build_sequence_encoder(self, widths, interaction=None):
        return InvariantEncoder(self.config, widths.obs_len)

    def build_interaction_encoder(self, widths):
        return EquivariantInteraction(self.config, widths.fused, widths.obs_len)

    def build_decoder(self, widths, interaction=None):
        return PredictionHeads(self.config, widths.interaction, widths.pred_len)

    def loss(self, prediction, batch):
        return best_of_k_loss(prediction, batch, self.config)
