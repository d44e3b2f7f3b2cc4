"""AutoBot-Joint (Girgis et al., ICLR 2022), the variant run on Trajnet++: all agents, scene-level modes.

Interleaved: temporal attention (each agent over its observed steps) and social attention (the
agents of a scene at each step) alternate. The parts:

    sequence encoder      embed(x, y) -> temporal layers of the first block     [A, T_obs, d]
    ----- fusion point: before the first social layer (H_traj ⊕ H_pose, projected back to d) -----
    interaction encoder   social, then (temporal, social) x (layers - 1)          [A, T_obs, d]
    decoder               learned queries [T_pred, K] + agent-class embedding -> (temporal decoder
                          over the agent's encoded steps, social over the agents) x decoder_layers
                          -> Laplace/Gaussian per step; mode queries attend to the encoded steps,
                          summed over the scene's agents -> one softmax over K per scene

The loss is the joint loss of the reference code: NLL under the mode posterior, KL from the
posterior to the predicted mode prior, the entropy regulariser and the (100x) ADE/FDE term of the
best mode, its entropy and ADE/FDE averaged over the reference's 6 agent slots. Attention masks
exclude padded agents and unobserved steps exactly, so a scene gives the same prediction alone or
in any batch; on the CPU the parts run on the real agents only (``AgentRows``: the decoder on the
predicted ones), the attention across agents alone seeing the padded layout, so padding costs
next to nothing there.
"""

from __future__ import annotations

import math
from typing import Optional

import attrs
import torch
import torch.nn.functional as F
from attrs import validators
from torch import nn
from torch.utils.checkpoint import checkpoint

from socialpose_core.backbone import Backbone, NeighbourRule, TrainDefaults
from socialpose_core.engine.optim import Adam
from socialpose_core.features import Features, Prediction
from socialpose_core.neighbours import AgentRows
from socialpose_core.pose_encoder import sinusoidal_encoding
from socialpose_core.scene import AGENT_CLASSES


@attrs.frozen
class AutoBotsConfig:
    """AutoBot-Joint as its authors train it on TrajNet++ (docs/backbones_attention.md, the recipe).

    Sources: the paper §IV-D where it states a value; otherwise roggirg/AutoBots at
    3a61ad9f80603f99ab1e9cc535acccf72c5d6bea, whose README.md:54 is the TrajNet++ command (K 6).

    hidden 128: paper §IV-D ("fixed at 128 throughout"); README.md:54 ``--hidden-size 128``.
    heads 16: paper §IV-D; process_args.py:34 (the command leaves the default).
    tx_hidden 384: README.md:54 ``--tx-hidden-size 384``.
    layers 2, decoder_layers 2: paper §IV-D; README.md:54 ``--num-encoder-layers 2 --num-decoder-layers 2``.
    temporal_depth 2: models/autobot_joint.py:108 and :138 (``num_layers=2``); each social block is
        one layer (:112, :141).
    modes 6: README.md:54 ``--num-modes 6`` (process_args.py:26 defaults to 5).
    dropout 0.1: README.md:54 ``--dropout 0.1``; attention_dropout None = the same p, as the
        reference's nn.Transformer layers and its mode attention (models/autobot_joint.py:159).
    likelihood laplace: utils/train_helpers.py:133 (the Gaussian line is commented out, :132).
    entropy_weight 40, kl_weight 20: README.md:54 ``--entropy-weight 40.0 --kl-weight 20.0``
        (process_args.py:38-39's 1 and 1 are only the argparse defaults).
    adefde_weight 100: utils/train_helpers.py:206 (``use_FDEADE_aux_loss`` True, README.md:54).
    min_scale 0.01: models/autobot_joint.py:57 (softplus + 0.01; correlation tanh x 0.9, :67).
    nearest 6: the agents a scene keeps, the primary included, nearest first —
        datasets/trajnetpp/create_data_npys.py:75 (``N = 6``), :87 and :14-20 (``drop_distant``:
        each agent's smallest distance to the primary over the scene's frames); dataset.py:9
        (``num_others = 5``). None keeps every agent.
    checkpoint_decoder False: ours (memory only; the same gradients).
    average_over "slots": the entropy and ADE/FDE terms are means over the scene's ``nearest`` agent
        slots, an empty slot counting 0, as the reference's (utils/train_helpers.py:177 ``.mean(2)``,
        :194-197 ``.mean(-1)`` over its 6 slots); the paper follows "the original loss
        implementations" (§IV-D). "agents": means over the agents there (and with ``nearest`` None).
    prior "reference": the mode prior is the K mode queries attending over the encoded observed steps
        (models/autobot_joint.py:159-160, :300-312). "steps" (ours, not the reference's): plus an MLP
        over each agent's encoded observed steps, concatenated, whose last layer starts at zero
        (so training starts from the reference's prior); the reference's prior has no per-mode
        constant and reads the context only through how differently its queries weight the steps
        (docs/backbones_attention.md, "The mode prior on Bandai, converged").
    """

    hidden: int = 128
    heads: int = 16
    tx_hidden: int = 384
    layers: int = 2
    decoder_layers: int = 2
    temporal_depth: int = 2
    modes: int = 6
    dropout: float = 0.1
    # dropout of the attention weights; None: ``dropout``, as the reference's nn.Transformer layers.
    # 0.0 lets every attention run PyTorch's fused (flash) kernel in training too (benchmarks/speed.md)
    attention_dropout: Optional[float] = None
    likelihood: str = attrs.field(default="laplace", validator=validators.in_(("laplace", "gaussian")))
    entropy_weight: float = 40.0
    kl_weight: float = 20.0
    adefde_weight: float = 100.0
    min_scale: float = 0.01
    nearest: Optional[int] = attrs.field(default=6, validator=validators.optional(validators.ge(1)))
    # recompute each decoder layer's activations in the backward pass instead of keeping them: the
    # decoder runs on B·K·N·T tokens and holds most of training's memory; about half the peak
    # memory for about 45 % more time per training step (docs/backbones_attention.md)
    checkpoint_decoder: bool = False
    average_over: str = attrs.field(default="slots", validator=validators.in_(("slots", "agents")))
    prior: str = attrs.field(default="reference", validator=validators.in_(("reference", "steps")))


# -- attention building blocks ------------------------------------------------------------------


def attention_p(dropout: float, attention_dropout: Optional[float]) -> float:
    """The attention weights' dropout: ``attention_dropout``, or ``dropout`` where it is None."""
    return dropout if attention_dropout is None else attention_dropout


def never_empty(allowed: torch.Tensor) -> torch.Tensor:
    """A query row with no key to read reads all of them (its output is never used), instead of NaN."""
    return allowed | ~allowed.any(dim=-1, keepdim=True)


def reference_init(linear: nn.Linear) -> nn.Linear:
    """The reference's ``init_`` (models/autobot_joint.py:11-14, :51, :83): xavier-normal weights
    with gain sqrt(2), zero bias; it covers the input, agent-type, query, output and mode-score maps."""
    nn.init.xavier_normal_(linear.weight, gain=math.sqrt(2))
    nn.init.zeros_(linear.bias)
    return linear


def copy_first(layers: nn.ModuleList) -> nn.ModuleList:
    """Every layer of a stack starts as a copy of the first, as nn.TransformerEncoder/Decoder clone
    the one layer they are given (models/autobot_joint.py:108, :138)."""
    for layer in layers[1:]:
        layer.load_state_dict(layers[0].state_dict())
    return layers


# The fast paths (is_causal, the decoder's per-class first layer at inference). False: the plain
# eager path with every mask materialised, which benchmarks/speed.py compares the fast one against
# (same predictions to 1e-5).
FAST = True

def agent_keys(present: torch.Tensor) -> torch.Tensor:
    """present [B, N, L] -> [B*L, N, N]: at each token position an agent reads the agents present
    there and itself (so a query is never without a key)."""
    b, n, length = present.shape
    keys = present.transpose(1, 2).reshape(b * length, 1, n)
    return keys | torch.eye(n, dtype=torch.bool, device=present.device)


class _MaskedScale(torch.autograd.Function):
    """x * keep / (1 - p), saving only the boolean mask for the backward pass."""

    @staticmethod
    def forward(ctx, x, keep, scale):
        ctx.save_for_backward(keep)
        ctx.scale = scale
        return x * (keep.to(x.dtype) * scale)

    @staticmethod
    def backward(ctx, grad):
        (keep,) = ctx.saved_tensors
        return grad * (keep.to(grad.dtype) * ctx.scale), None, None


class Dropout(nn.Module):
    """``nn.Dropout`` with a cheaper mask: 15-bit uniform integers against a threshold (p within
    1.6e-5 of the asked rate) instead of ``bernoulli_``, about half the time on CPU. Same state
    (none), same role; drawn from torch's global generator, so seeded runs repeat."""

    def __init__(self, p: float):
        super().__init__()
        self.p = float(p)

    def forward(self, x):
        if not self.training or self.p <= 0.0:
            return x
        if self.p >= 1.0:
            return x * 0.0
        threshold = round(self.p * 32768)
        keep = torch.empty(x.shape, dtype=torch.int16, device=x.device).random_() >= threshold
        return _MaskedScale.apply(x, keep, 32768.0 / (32768 - threshold))

    def extra_repr(self) -> str:
        return f"p={self.p}"


class Attention(nn.Module):
    """Multi-head attention; ``allowed`` [batch, Lq or 1, Lk] (bool) names the keys each query reads."""

    def __init__(self, dim: int, heads: int, dropout: float, bias: bool = True):
        super().__init__()
        if dim % heads:
            raise ValueError(f"autobots: width {dim} is not divisible by {heads} heads")
        self.heads, self.dropout = heads, dropout
        # nn.MultiheadAttention's in_proj split into q and (k, v); out is its out_proj
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim, bias=bias)
        self.out = nn.Linear(dim, dim, bias=bias)
        # started as nn.MultiheadAttention starts: one xavier-uniform [3d, d] table, zero biases
        bound = math.sqrt(6.0 / (dim + 3 * dim))
        for linear in (self.q, self.kv, self.out):
            if linear is not self.out:
                nn.init.uniform_(linear.weight, -bound, bound)
            if linear.bias is not None:
                nn.init.zeros_(linear.bias)

    def forward(self, x, context, allowed, causal: bool = False, q=None, rows: Optional[AgentRows] = None):
        """``allowed`` None: every key (``causal``: every earlier one); ``q`` the projected queries if known.

        ``rows``: self-attention across agents; x [P, L, d] holds each packed agent's L tokens and
        the attention runs in the groups ``rows.to_groups`` makes (``allowed`` [B*L, N, N]), the
        projections on the packed tokens only.
        """
        if rows is not None:
            d = x.shape[-1]
            qkv = rows.to_groups(torch.cat([self.q(x), self.kv(x)], dim=-1))  # [B*L, N, 3d]
            q, kv = qkv[..., :d], qkv[..., d:]
        else:
            q, kv = (self.q(x) if q is None else q), self.kv(context)
        b, lq, d = q.shape
        lk, h = kv.shape[1], self.heads
        q = q.reshape(b, lq, h, d // h).transpose(1, 2)
        k, v = kv.reshape(b, lk, 2, h, d // h).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(
            q, k, v, attn_mask=None if allowed is None else allowed[:, None],
            dropout_p=self.dropout if self.training else 0.0, is_causal=causal and allowed is None,
        )
        y = y.transpose(1, 2).reshape(b, lq, d)
        return self.out(y if rows is None else rows.from_groups(y))


class EncoderLayer(nn.Module):
    """Post-norm Transformer encoder layer with ReLU (as ``nn.TransformerEncoderLayer``)."""

    def __init__(self, dim: int, heads: int, ff: int, dropout: float, attention_dropout: Optional[float] = None):
        super().__init__()
        self.attn = Attention(dim, heads, attention_p(dropout, attention_dropout))
        self.ff = nn.Sequential(nn.Linear(dim, ff), nn.ReLU(), Dropout(dropout), nn.Linear(ff, dim))
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.drop = Dropout(dropout)

    def forward(self, x, allowed, rows: Optional[AgentRows] = None):
        x = self.norm1(x + self.drop(self.attn(x, x, allowed, rows=rows)))
        return self.norm2(x + self.drop(self.ff(x)))


class DecoderLayer(nn.Module):
    """Post-norm Transformer decoder layer: causal self-attention, cross-attention, feed-forward."""

    def __init__(self, dim: int, heads: int, ff: int, dropout: float, attention_dropout: Optional[float] = None):
        super().__init__()
        attn_p = attention_p(dropout, attention_dropout)
        self.self_attn = Attention(dim, heads, attn_p)
        self.cross_attn = Attention(dim, heads, attn_p)
        self.ff = nn.Sequential(nn.Linear(dim, ff), nn.ReLU(), Dropout(dropout), nn.Linear(ff, dim))
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.drop = Dropout(dropout)

    def self_block(self, y):
        """[L, T, d] -> [L, T, d]: the causal self-attention sub-layer (over each sequence's future steps)."""
        if FAST:
            return self.norm1(y + self.drop(self.self_attn(y, y, None, causal=True)))
        causal = torch.ones(y.shape[1], y.shape[1], dtype=torch.bool, device=y.device).tril()[None]
        return self.norm1(y + self.drop(self.self_attn(y, y, causal)))

    def forward(self, x, memory, memory_allowed, table=None):
        """x [P, K, T, d]: each (agent, mode) over its future steps; memory [P, T_obs, d] per agent.

        The cross-attention groups an agent's K x T queries, so its memory is projected once.
        ``table`` (inference, first layer): (per-class inputs [C, K, T, d], classes [P]) — the
        input then depends only on the agent's class and the mode, so the self-attention sub-layer
        and the cross-attention's query projection run once per class and are gathered (x unused).
        """
        if table is not None:
            rows, classes = table
            c, k, t, d = rows.shape
            y_rows = self.self_block(rows.reshape(c * k, t, d)).view(c, k * t, d)
            y, q = y_rows[classes], self.cross_attn.q(y_rows)[classes]
        else:
            p, k, t, d = x.shape
            y, q = self.self_block(x.reshape(p * k, t, d)).view(p, k * t, d), None
        y = self.norm2(y + self.drop(self.cross_attn(y, memory, memory_allowed, q=q)))
        y = self.norm3(y + self.drop(self.ff(y)))
        return y.view(-1, k, t, d)


def encoder_layer(c: AutoBotsConfig) -> EncoderLayer:
    return EncoderLayer(c.hidden, c.heads, c.tx_hidden, c.dropout, c.attention_dropout)


def step_keys(mask: torch.Tensor) -> torch.Tensor:
    """[P, T] observed steps -> [P, 1, T] the keys each step reads (every step where none is observed)."""
    return never_empty(mask)[:, None, :]


class TemporalBlock(nn.Module):
    """Each agent attends over its own observed steps (sinusoidal time encoding added first)."""

    def __init__(self, c: AutoBotsConfig, obs_len: int):
        super().__init__()
        self.layers = copy_first(nn.ModuleList(encoder_layer(c) for _ in range(c.temporal_depth)))
        self.register_buffer("time_encoding", sinusoidal_encoding(obs_len, c.hidden), persistent=False)

    def forward(self, x, mask):
        """x [P, T, d], mask [P, T] -> [P, T, d]."""
        x = x + self.time_encoding[: x.shape[1]]
        allowed = step_keys(mask)
        for layer in self.layers:
            x = layer(x, allowed)
        return x


class SocialLayer(nn.Module):
    """At each token position, each agent attends to the agents of its scene present there (and itself)."""

    def __init__(self, c: AutoBotsConfig):
        super().__init__()
        self.layer = encoder_layer(c)

    def forward(self, x, rows: AgentRows, allowed):
        """x [P, L, d] (each packed agent's L tokens), allowed [B*L, N, N] (``agent_keys``) -> [P, L, d]."""
        return self.layer(x, allowed, rows=rows)


# -- the three parts ----------------------------------------------------------------------------


class AutoBotSequenceEncoder(nn.Module):
    """Positions in the normalised frame -> input embedding -> the first temporal block."""

    def __init__(self, c: AutoBotsConfig, obs_len: int):
        super().__init__()
        self.embed = reference_init(nn.Linear(2, c.hidden))
        self.temporal = TemporalBlock(c, obs_len)

    def forward(self, batch, pose):
        rows = AgentRows(batch.agent_valid)
        mask = batch.flat(batch.obs_valid)  # [A, T]
        x = self.embed(rows.take(batch.flat(batch.obs_traj)))  # [P, T, d]
        return Features.from_steps(rows.put(self.temporal(x, rows.take(mask))), mask)


class AutoBotSocialEncoder(nn.Module):
    """The rest of the encoder from the fusion point: social, then (temporal, social) x (layers - 1)."""

    def __init__(self, c: AutoBotsConfig, in_dim: int, obs_len: int):
        super().__init__()
        if in_dim != c.hidden:
            raise ValueError(f"autobots: the interaction encoder reads width {c.hidden}, the adapter gives {in_dim}")
        self.social = nn.ModuleList(SocialLayer(c) for _ in range(c.layers))
        self.temporal = nn.ModuleList(TemporalBlock(c, obs_len) for _ in range(c.layers - 1))

    def forward(self, features, batch):
        rows = AgentRows(batch.agent_valid)
        allowed = agent_keys(batch.unflat(features.mask))  # [B*T, N, N]
        mask = rows.take(features.mask)  # [P, T]
        x = self.social[0](rows.take(features.per_step), rows, allowed)
        for temporal, social in zip(self.temporal, self.social[1:]):
            x = social(temporal(x, mask), rows, allowed)
        return Features.from_steps(rows.put(x), features.mask)


class AutoBotJointDecoder(nn.Module):
    """Learned queries per future step and mode, decoded for every agent; one mode prior per scene."""

    def __init__(self, c: AutoBotsConfig, in_dim: int, pred_len: int, obs_len: int):
        super().__init__()
        if in_dim != c.hidden:
            raise ValueError(f"autobots: the decoder reads width {c.hidden}, the adapter gives {in_dim}")
        d, k = c.hidden, c.modes
        self.config = c
        # Q and P (reference Appendix C.2) are drawn as the reference's [T, 1, c, 1, d] and
        # [c, 1, 1, d] tables (xavier bounds depend on the shape), stored without the unit axes
        self.queries = nn.Parameter(torch.empty(pred_len, k, d))
        nn.init.xavier_uniform_(self.queries.data.view(pred_len, 1, k, 1, d))
        self.agent_type = reference_init(nn.Linear(len(AGENT_CLASSES), d))
        self.query_mlp = nn.Sequential(reference_init(nn.Linear(2 * d, d)), nn.ReLU(), reference_init(nn.Linear(d, d)))
        self.temporal = nn.ModuleList(
            copy_first(nn.ModuleList(DecoderLayer(d, c.heads, c.tx_hidden, c.dropout, c.attention_dropout)
                                     for _ in range(c.temporal_depth)))
            for _ in range(c.decoder_layers)
        )
        self.social = nn.ModuleList(SocialLayer(c) for _ in range(c.decoder_layers))
        self.output = nn.Sequential(
            reference_init(nn.Linear(d, d)), nn.ReLU(), reference_init(nn.Linear(d, d)), nn.ReLU(),
            reference_init(nn.Linear(d, 5)),
        )
        self.mode_queries = nn.Parameter(torch.empty(k, d))
        nn.init.xavier_uniform_(self.mode_queries.data.view(k, 1, 1, d))
        # the reference's value, output and score biases here (models/autobot_joint.py:159-160) are
        # shared by every mode and cancel in the softmax over modes (no gradient reaches them):
        # left out; a reference checkpoint maps onto this by dropping them (tested)
        self.mode_attention = Attention(d, c.heads, attention_p(c.dropout, c.attention_dropout), bias=False)
        self.mode_score = nn.Linear(d, 1, bias=False)
        nn.init.xavier_normal_(self.mode_score.weight, gain=math.sqrt(2))
        self.mode_steps = None
        if c.prior == "steps":
            self.mode_steps = nn.Sequential(nn.Linear(obs_len * d, c.tx_hidden), nn.ReLU(), Dropout(c.dropout),
                                            nn.Linear(c.tx_hidden, k))
            nn.init.zeros_(self.mode_steps[-1].weight)
            nn.init.zeros_(self.mode_steps[-1].bias)

    def forward(self, features, batch, pose):
        c = self.config
        b, n, t, k, d = batch.B, batch.N, batch.pred_len, c.modes, c.hidden
        if t != self.queries.shape[0]:
            raise ValueError(f"autobots was built for {self.queries.shape[0]} predicted steps, the batch has {t}")
        predicted = batch.agent_valid & batch.obs_valid[:, :, -1]  # [B, N]
        rows = AgentRows(predicted)  # the decoder runs on the predicted agents
        memory, mem_mask = rows.take(features.per_step), rows.take(features.mask)  # [P, T_obs, d], [P, T_obs]

        # the decoder's input depends only on the agent's class, the mode and the step: the query
        # MLP runs once per class ([C, K, T, d]) and every agent gathers its class's rows
        n_classes = len(AGENT_CLASSES)
        classes = rows.take(batch.flat(batch.agent_class.clamp(0, n_classes - 1)))  # [P]
        kind = self.agent_type(torch.eye(n_classes, device=memory.device, dtype=memory.dtype))  # [C, d]
        q = self.queries.transpose(0, 1)[None].expand(n_classes, k, t, d)
        table = self.query_mlp(torch.cat([q, kind[:, None, None].expand(n_classes, k, t, d)], dim=-1))  # [C, K, T, d]
        # inference (or no dropout): the first layer's self-attention runs on the class rows too
        attn_p = attention_p(c.dropout, c.attention_dropout)
        hoist = FAST and (not self.training or (c.dropout == 0.0 and attn_p == 0.0))
        x = None if hoist else table[classes]  # [P, K, T, d]

        mem_allowed = step_keys(mem_mask)  # every mode of an agent reads its encoded steps
        allowed = agent_keys(predicted[:, :, None].expand(b, n, k * t))  # [B*K*T, N, N]

        def run(layer, *args):
            if c.checkpoint_decoder and self.training and torch.is_grad_enabled():
                return checkpoint(layer, *args, use_reentrant=False)  # the RNG is replayed: same dropout masks
            return layer(*args)

        for temporal, social in zip(self.temporal, self.social):
            for layer in temporal:
                if x is None:
                    x = layer(None, memory, mem_allowed, table=(table, classes))
                else:
                    x = run(layer, x, memory, mem_allowed)
            p = x.shape[0]
            x = run(social, x.reshape(p, k * t, d), rows, allowed).reshape(p, k, t, d)

        out = rows.put(self.output(x)).view(b, n, k, t, 5)  # [B, N, K, T, 5]; zeros where not predicted
        traj = out[..., :2]  # positions in the scene's frame, as the reference predicts them
        scale = F.softplus(out[..., 2:4]) + c.min_scale
        corr = torch.tanh(out[..., 4]) * 0.9  # reference: for stability

        # the mode prior reads every real agent of the scene
        agents = AgentRows(batch.agent_valid)
        memory, mem_mask = agents.take(features.per_step), agents.take(features.mask)
        modes = self.mode_attention(self.mode_queries[None].expand(memory.shape[0], k, d), memory, step_keys(mem_mask))
        logits = self.mode_score(modes).squeeze(-1)  # [P, K]
        if self.mode_steps is not None:
            logits = logits + self.mode_steps((memory * mem_mask[..., None]).flatten(1))
        logits = agents.put(logits).view(b, n, k)
        scene = (logits * batch.agent_valid[..., None]).sum(dim=1)  # [B, K]: summed over the scene's agents
        log_prior = F.log_softmax(scene, dim=-1)
        return Prediction(
            traj=traj, mode_logits=log_prior[:, None].expand(b, n, k), pred_valid=predicted,
            joint_modes=True, scale=scale, corr=corr,
        )


# -- the joint loss -----------------------------------------------------------------------------


def _nll(pred: Prediction, target: torch.Tensor, likelihood: str) -> torch.Tensor:
    """[B, N, K, T] negative log-likelihood of ``target`` [B, N, T, 2] under each mode's step distribution."""
    diff = target[:, :, None] - pred.traj
    sx, sy = pred.scale[..., 0], pred.scale[..., 1]
    if likelihood == "laplace":  # independent Laplace per axis, as the reference code trains
        return (torch.log(2 * pred.scale) + diff.abs() / pred.scale).sum(-1)
    rho = pred.corr
    zx, zy = diff[..., 0] / sx, diff[..., 1] / sy
    one = 1 - rho**2
    return (math.log(2 * math.pi) + torch.log(sx) + torch.log(sy) + 0.5 * torch.log(one)
            + (zx**2 + zy**2 - 2 * rho * zx * zy) / (2 * one))


def _gaussian_entropy(pred: Prediction) -> torch.Tensor:
    """[B, N, K, T] entropy of each step's bivariate Gaussian (the reference's entropy term)."""
    log_det = 2 * torch.log(pred.scale).sum(-1) + torch.log(1 - pred.corr**2)
    return 1 + math.log(2 * math.pi) + 0.5 * log_det


def joint_loss(pred: Prediction, batch, config: AutoBotsConfig) -> dict[str, torch.Tensor]:
    """The AutoBot-Joint loss terms (reference ``nll_loss_multimodes_joint``), masked and vectorised.

    nll: sum over steps of the mean over the scene's agents with a known future, weighted by the
    mode posterior (no gradient through it); entropy: the largest mode's summed step entropy;
    kl: KL(posterior || prior); adefde: the best mode's ADE + FDE. Entropy and ADE/FDE average
    over the scene's agent slots or its agents (``config.average_over``).
    """
    agents = pred.pred_valid & batch.agent_valid  # [B, N]
    mask = (batch.fut_valid & agents[..., None]).float()  # [B, N, T]
    per_step = mask.sum(1).clamp_min(1.0)  # [B, T] agents with a known future at each step
    nll = ((_nll(pred, batch.fut_traj, config.likelihood) * mask[:, :, None]).sum(1) / per_step[:, None]).sum(-1)  # [B, K]
    log_prior = F.log_softmax(pred.mode_logits[:, 0], dim=-1)  # [B, K]: scene-level modes
    with torch.no_grad():
        log_post = F.log_softmax(log_prior - nll, dim=-1)
        post = log_post.exp()
    nll_term = (nll * post).sum(-1).mean()

    slots = config.nearest if config.average_over == "slots" and config.nearest is not None else None
    a = agents.float()[:, :, None, None]
    entropy = (_gaussian_entropy(pred) * a).sum(1).sum(-1)  # [B, K]
    entropy = entropy / (slots or a.sum(1).clamp_min(1.0)[..., 0])
    entropy_term = entropy.max(dim=-1).values.mean()
    kl_term = (post * (log_post - log_prior)).sum(-1).mean()

    dist = (pred.traj - batch.fut_traj[:, :, None]).norm(dim=-1)  # [B, N, K, T]
    m = mask[:, :, None]
    last = m[..., -1]
    if slots:  # every slot and step counts, the unknown ones as 0
        ade = (dist * m).sum((1, 3)) / (slots * dist.shape[-1])  # [B, K]
        fde = (dist[..., -1] * last).sum(1) / slots
    else:
        ade = (dist * m).sum((1, 3)) / m.sum((1, 3)).clamp_min(1.0)
        fde = (dist[..., -1] * last).sum(1) / last.sum(1).clamp_min(1.0)
    adefde_term = (ade + fde).min(dim=-1).values.mean()
    return {
        "nll": nll_term,
        "entropy": config.entropy_weight * entropy_term,
        "kl": config.kl_weight * kl_term,
        "adefde": config.adefde_weight * adefde_term,
    }


# -- the backbone -------------------------------------------------------------------------------


class AutoBots(Backbone):
    name = "autobots"
    kind = "interleaved"
    Config = AutoBotsConfig
    model_width = 128  # the default; an instance takes its config's (width_field)
    width_field = "hidden"
    # the smoke model keeps the 128 width (the contract checks model_width) and shrinks the rest
    smoke_config = {"heads": 4, "tx_hidden": 64, "temporal_depth": 1, "decoder_layers": 1, "modes": 3, "dropout": 0.0}
    # lr 7.5e-4, x0.5 every 10 epochs up to epoch 50, batch 64: paper §IV-D, README.md:54
    # ``--learning-rate 0.00075 --learning-rate-sched 10 20 30 40 50 --batch-size 64``, train.py:41
    # (MultiStepLR, gamma 0.5: five decays, then 2.3e-5 to the end); epochs 150: process_args.py:50 (the
    # command leaves it); clip 5: process_args.py:49, train.py:313; no weight decay: train.py:39-40.
    # warm-up 500 steps: ours (the reference has none): at 7.5e-4 from the first step the post-norm
    # encoder's output collapsed to one vector for every scene within 50 steps on Bandai (4 observed
    # steps, one walker: the positions differ by 5 cm across scenes), a blind model worse than
    # constant velocity (docs/backbones_attention.md)
    train_defaults = TrainDefaults(lr=7.5e-4, lr_step=10, lr_gamma=0.5, lr_decays=5, batch_size=64, epochs=150,
                                   weight_decay=0.0, grad_clip=5.0, warmup_steps=500)
    description = "AutoBot-Joint: temporal + social attention, learned-query decoder, K scene-level modes"

    def neighbour_rule(self) -> NeighbourRule:
        """The reference's TrajNet++ scenes: the ``nearest`` agents by closest approach (primary included)."""
        return NeighbourRule(nearest=self.config.nearest)

    def build_sequence_encoder(self, widths, interaction=None):
        return AutoBotSequenceEncoder(self.config, widths.obs_len)

    def build_interaction_encoder(self, widths):
        return AutoBotSocialEncoder(self.config, widths.fused, widths.obs_len)

    def build_decoder(self, widths, interaction=None):
        return AutoBotJointDecoder(self.config, widths.interaction, widths.pred_len, widths.obs_len)

    def loss(self, prediction, batch):
        return sum(joint_loss(prediction, batch, self.config).values())

    def loss_weight(self, prediction, batch):
        """The joint loss is a mean over scenes: a data-parallel rank's share is its scene count."""
        return torch.tensor(float(batch.B))

    def configure_optimizers(self, model, lr: float, weight_decay: float):
        params = [p for p in model.parameters() if p.requires_grad]
        # eps 1e-4: process_args.py:46, train.py:39-40
        return [Adam(params, lr=lr, eps=1e-4, weight_decay=weight_decay)]
