"""The recurrent core of the LSTM family and of the GAN generators: Trajnet++'s ``LSTM``.

Reference: vita-epfl/trajnetplusplusbaselines@99a6e9d, trajnetbaselines/lstm/lstm.py (``LSTM.step``
91-168, ``LSTM.forward`` 170-264) and lstm/modules.py. One step, for all agents of all scenes at once:

    x      = InputEmbedding(pos - prev)            [A, embedding]: ReLU(Linear(4·v)) ⊕ two zero tags
    pooled = pooling([h ⊕ p], pos, pos - prev, present)   [A, pooling_out]   (pooling backbones)
    h, c   = LSTMCell([x ⊕ pooled ⊕ extra], (h, c))        only where the agent is present

The LSTM reads the embedded displacement and the pooled vector side by side (lstm.py:84-85,
148-149: ``pool_to_input``), 64 + 256 wide (64 + 512 with pose). The pooled hidden states keep
their gradient (lstm.py:26 clones them); ``detach_pooled`` cuts it, as an option.

Encoder and decoder are two LSTM cells that share one input embedding (lstm.py:70, 84-85); the
head (``Hidden2Normal``, lstm.py:89) predicts every displacement from the hidden state. The first
future displacement comes from the encoder's last state (lstm.py:228-232); each decoder step then
reads the displacement between the two latest positions (lstm.py:240-255). At the first decoder
step the earlier of the two is, for the primary, the encoder's one-step prediction of the last
observed position, ``obs[T-2] + mu(h[T-2])`` (``positions[-2]``, lstm.py:242), and for the
neighbours their last observed position; we follow it (``encoder_prev``). The predicted positions that feed later steps are detached (lstm.py:242-250).

Teacher forcing (lstm.py:244-250, trainer.py:253-256): in training, the neighbours' true positions
feed the decoder steps (their pooling and their own steps) while the primary (agent 0) is
decoded from its own predictions; the loss then covers the primary alone. At prediction nobody is
teacher-forced (``LSTMPredictor``, lstm.py:303 passes ``n_predict``; the teacher-forced call is
commented out at 302): every agent is decoded from its own predictions.

The pooling module is the one the adapter built (``build_interaction_encoder``) and handed to
both; it is registered once, in the model's ``interaction``, and only referenced here (a module
registered twice would appear twice in the state dict, and safetensors refuses shared tensors).
The decoder references the encoder's input embedding the same way (``share_embedding``).
"""

from __future__ import annotations

import math
from typing import Optional

import attrs
import torch
from torch import nn

from socialpose_core.features import Features, Prediction

REFERENCE = "vita-epfl/trajnetplusplusbaselines@99a6e9d"
OBJECTIVES = ("primary", "all")
# Trajnet++'s L2Loss multiplies its mean by 100 (lstm/loss.py:103), and the LSTM trainer the
# result by its batch size, 8 scenes (lstm/trainer.py:263, 325); the SGAN trainer sums per-scene
# losses over its 8 scenes (sgan/trainer.py:392-399, 414). Ours: 100 × 8 × the mean over the
# counted agents, the same at that batch size, and a mean, so that it does not grow with the
# batch (the reference multiplies by the configured size even for a last, smaller batch).
LOSS_MULTIPLIER = 100.0
REFERENCE_BATCH = 8


@attrs.define(eq=False)
class RecurrentFeatures(Features):
    """Features of a recurrent encoder: per-step hidden states plus the final LSTM cell state.

    ``cat`` and ``map`` keep the cell state, so the staged vanilla decoder still starts from the
    encoder's (h, c) after the adapter's concatenation fusion.
    """

    cell: Optional[torch.Tensor] = None  # [A, hidden]

    def cat(self, other: Features) -> "RecurrentFeatures":
        fused = super().cat(other)
        return RecurrentFeatures(per_step=fused.per_step, mask=fused.mask, final=fused.final, cell=self.cell)

    def map(self, fn) -> "RecurrentFeatures":
        mapped = super().map(fn)
        return RecurrentFeatures(per_step=mapped.per_step, mask=mapped.mask, final=mapped.final, cell=self.cell)


def shared(module: nn.Module, name: str, other: Optional[nn.Module]) -> None:
    """Keep a plain reference to a module registered elsewhere in the model (not registered again)."""
    object.__setattr__(module, name, other)


class InputEmbedding(nn.Module):
    """Trajnet++'s ``InputEmbedding`` (lstm/modules.py:4-30, ``use_tags=True``): ``embedding`` wide.

    ``[ReLU(Linear(4·v)) ⊕ 0 ⊕ 0]``: the Linear gives ``embedding - 2`` columns and two zero
    columns follow (the start tags, never set at the steps the reference runs); ×4 scales the
    displacement (lstm.py:69).
    """

    TAGS = 2

    def __init__(self, embedding: int, scale: float = 4.0):
        super().__init__()
        if embedding <= self.TAGS:
            raise ValueError(f"embedding must be larger than {self.TAGS} (the tag columns), got {embedding}")
        self.scale, self.width = scale, embedding
        self.input_embeddings = nn.Sequential(nn.Linear(2, embedding - self.TAGS), nn.ReLU())

    def forward(self, vel: torch.Tensor) -> torch.Tensor:
        x = self.input_embeddings(vel * self.scale)
        return torch.cat([x, x.new_zeros(*x.shape[:-1], self.TAGS)], dim=-1)


def lstm_step(lstm, embedding, pooling, h, c, pos, prev, present, pose=None, extra=None, detach_pooled=False,
              primary_alone=False):
    """One masked step over [B, N] agents (A = B·N rows): pos, prev [A, 2]; present [B, N] bool.

    ``pose`` [A, d_pose] joins the states the pooling reads; ``extra`` [A, e] joins the LSTM's input.
    With ``primary_alone`` only each scene's primary (agent 0) steps, its pooling still over every
    agent; the others keep their state (see ``PooledEncoder``).
    """
    b, n = present.shape
    q = 1 if primary_alone else n  # the leading agents of each scene that step
    lead = (lambda x: x) if q == n else (lambda x: x.reshape(b, n, -1)[:, :q].reshape(b * q, -1))  # noqa: E731
    vel = pos - prev
    parts = [embedding(lead(vel))]
    if pooling is not None:
        hp = h.detach() if detach_pooled else h
        states = hp if pose is None else torch.cat([hp, pose], dim=-1)
        pooled = pooling(states.reshape(b, n, -1), pos.reshape(b, n, 2), vel.reshape(b, n, 2), present,
                         **({"queries": q} if primary_alone else {}))
        parts.append(pooled.reshape(b * q, -1))
    if extra is not None:
        parts.append(lead(extra))
    h_in, c_in = lead(h), lead(c)
    h2, c2 = lstm(torch.cat(parts, dim=-1), (h_in, c_in))
    m = present[:, :q].reshape(-1, 1)
    h2, c2 = torch.where(m, h2, h_in), torch.where(m, c2, c_in)
    if q == n:
        return h2, c2
    put = lambda new, old: torch.cat([new.reshape(b, q, -1), old.reshape(b, n, -1)[:, q:]], dim=1).reshape(b * n, -1)  # noqa: E731
    return put(h2, h), put(c2, c)


class PooledEncoder(nn.Module):
    """Observed trajectory -> RecurrentFeatures (Trajnet++'s encoder loop, lstm.py:225-232).

    ``pooling=None`` (``pooled=0``) is the vanilla LSTM's encoder: the same class without pooling
    (trainer.py:469-494 builds ``LSTM(pool=None)`` for ``--type vanilla``).

    ``primary_alone``: in training, only the primaries' rows step (the others keep zero states).
    Exact where nothing the primary's loss reads depends on a neighbour's state: the loss covers the
    primary alone, the decoder teacher-forces the neighbours with their true positions, and the
    pooling reads positions, velocities and pose, no hidden state (the directional grid). A crowd's
    step then costs one LSTM row a scene, not one an agent.

    ``pose_input``: the LSTM also reads the agent's own pose feature of the step (``pose_input``
    wide) beside the embedded displacement and the pooled vector; 0: the pose reaches it through
    the pooling alone.
    """

    def __init__(self, pooling, embedding: int, hidden: int, pooled: int, detach_pooled: bool = False,
                 primary_alone: bool = False, pose_input: int = 0):
        super().__init__()
        if (pooling is None) != (pooled == 0):
            raise ValueError(f"{type(self).__name__}: a pooling module needs its width and no pooling none (got {pooled})")
        check_primary_alone(pooling, primary_alone)
        shared(self, "pooling", pooling)
        self.hidden, self.detach_pooled, self.primary_alone = hidden, detach_pooled, primary_alone
        self.pose_input = pose_input
        self.input_embedding = InputEmbedding(embedding)
        self.lstm = nn.LSTMCell(embedding + pooled + pose_input, hidden)

    def forward(self, batch, pose):
        pos, valid = batch.obs_traj, batch.obs_valid & batch.agent_valid[..., None]
        if self.primary_alone and self.training:
            return self.primaries_alone(batch, pose, pos, valid)
        h = pos.new_zeros(batch.A, self.hidden)
        c = torch.zeros_like(h)
        steps = [h]
        for t in range(1, batch.obs_len):
            present = valid[:, :, t] & valid[:, :, t - 1]  # a displacement is known
            p = None if pose is None else pose.per_step[:, t]
            h, c = lstm_step(self.lstm, self.input_embedding, self.pooling, h, c, batch.flat(pos[:, :, t]),
                             batch.flat(pos[:, :, t - 1]), present, p if self.pooling is not None else None,
                             extra=p if self.pose_input else None, detach_pooled=self.detach_pooled)
            steps.append(h)
        return RecurrentFeatures(per_step=torch.stack(steps, dim=1), mask=batch.flat(batch.obs_valid), final=h, cell=c)

    def primaries_alone(self, batch, pose, pos, valid) -> RecurrentFeatures:
        """The loop above with only each scene's primary stepping (``lstm_step``'s
        ``primary_alone``). Its inputs read no hidden state, so the embedded displacements and the
        grids of every observed step are computed at once, the steps as extra scenes; only the
        LSTM cell runs step by step. The other agents keep their zero states."""
        b, n, t1 = batch.B, batch.N, batch.obs_len - 1
        present = (valid[:, :, 1:] & valid[:, :, :-1]).permute(2, 0, 1)  # [T-1, B, N]: a displacement is known
        now = pos[:, :, 1:].permute(2, 0, 1, 3)  # [T-1, B, N, 2]
        vel = now - pos[:, :, :-1].permute(2, 0, 1, 3)
        d_pose = 0 if pose is None else pose.per_step.shape[-1]
        states = now.new_zeros(t1, b, n, self.hidden + d_pose)  # the grid reads no hidden state: zeros stand in
        if pose is not None:
            states[..., self.hidden:] = pose.per_step[:, 1:batch.obs_len].reshape(b, n, t1, d_pose).permute(2, 0, 1, 3)
        pooled = self.pooling(states.flatten(0, 1), now.flatten(0, 1), vel.flatten(0, 1), present.flatten(0, 1),
                              queries=1).reshape(t1, b, -1)
        parts = [self.input_embedding(vel[:, :, 0]), pooled]
        if self.pose_input:
            parts.append(states[:, :, 0, self.hidden:])  # the primary's own pose feature
        inputs = torch.cat(parts, dim=-1)  # [T-1, B, in]
        hp = pos.new_zeros(b, self.hidden)
        cp = torch.zeros_like(hp)
        steps = [hp]
        for t in range(t1):
            h2, c2 = self.lstm(inputs[t], (hp, cp))
            m = present[t, :, :1]
            hp, cp = torch.where(m, h2, hp), torch.where(m, c2, cp)
            steps.append(hp)

        def every_agent(primary):  # [B, ...] -> [A, ...]: the primary's rows, zeros for the others
            return torch.cat([primary[:, None], primary.new_zeros(b, n - 1, *primary.shape[1:])], dim=1).flatten(0, 1)

        per_step = every_agent(torch.stack(steps, dim=1))
        return RecurrentFeatures(per_step=per_step, mask=batch.flat(batch.obs_valid), final=per_step[:, -1],
                                 cell=every_agent(cp))


def check_primary_alone(pooling, primary_alone: bool) -> None:
    """Stepping the primaries alone is exact only for a pooling that reads no hidden state."""
    if primary_alone and getattr(pooling, "reads_hidden", True):
        raise ValueError(f"primary_alone: the pooling {type(pooling).__name__} reads the neighbours' hidden states, "
                         "so they must step too")


def share_embedding(decoder: nn.Module, encoder: Optional[nn.Module], embedding: int) -> None:
    """The decoder reads displacements through the encoder's input embedding (lstm.py:70: one
    ``input_embedding`` for both cells). Without an encoder of ours (a plugin replaced it) the
    decoder owns one."""
    theirs = getattr(encoder, "input_embedding", None)
    if isinstance(theirs, InputEmbedding) and theirs.width == embedding:
        shared(decoder, "input_embedding", theirs)
    else:
        decoder.input_embedding = InputEmbedding(embedding)


class DisplacementHead(nn.Module):
    """Hidden state -> the next displacement's mean, or (Gaussian) mean, scales and correlation.

    Trajnet++'s ``Hidden2Normal`` (lstm/modules.py:51-64) has five outputs whatever the loss; with
    the MSE only its first two are read (loss.py:127), so ours has two (a reference checkpoint
    loads into it as its first two rows). Gaussian ranges as the reference: sigma =
    0.01 + 0.2·sigmoid; the correlation 0.7·tanh (the reference's 0.7·sigmoid allows only positive
    correlation).
    """

    def __init__(self, in_dim: int, gaussian: bool):
        super().__init__()
        self.gaussian = gaussian
        self.linear = nn.Linear(in_dim, 5 if gaussian else 2)

    def forward(self, h):
        out = self.linear(h)
        if not self.gaussian:
            return out, None, None
        return out[..., :2], 0.01 + 0.2 * torch.sigmoid(out[..., 2:4]), 0.7 * torch.tanh(out[..., 4])


def encoder_prev(head_in_prev: torch.Tensor, head: DisplacementHead, batch) -> torch.Tensor:
    """[A, 2]: where each agent's first decoder displacement starts.

    For the primary, Trajnet++'s ``positions[-2]``: ``obs[T-2] + mu(h[T-2])``, the encoder's
    one-step prediction of the last observed position (lstm.py:232, 242-245), where the encoder's
    step into T-2 ran; for the neighbours the last observed position (lstm.py:235-245: the first
    pair of ``prediction_truth`` starts at ``observed[-1]`` with only the primaries replaced, in
    training and at prediction alike; sgan.py:366-380 the same). With fewer than three observed
    steps, or a primary missing at T-3 or T-2 (the reference has NaN there), the last observed
    position too. ``head_in_prev`` [A, d]: what the head read at T-2.
    """
    last = batch.flat(batch.last_obs)
    if batch.obs_len < 3:
        return last
    mu = head(head_in_prev)[0]
    primary = torch.arange(batch.N, device=last.device) == 0
    ok = batch.flat(batch.obs_valid[:, :, -2] & batch.obs_valid[:, :, -3] & primary)[:, None]
    return torch.where(ok, batch.flat(batch.obs_traj[:, :, -2]) + mu, last).detach()


@attrs.frozen
class Teacher:
    """Teacher forcing of the decoder: the ``forced`` rows [A] read their true positions.

    truth [A, T_pred, 2] and known [A, T_pred]; ``last`` [A, 2] and ``last_known`` [A]: the last
    observed position, where the true positions start (lstm.py:235-237).
    """

    truth: torch.Tensor
    known: torch.Tensor
    last: torch.Tensor
    last_known: torch.Tensor
    forced: torch.Tensor

    @staticmethod
    def neighbours(batch) -> "Teacher":
        """Every agent but the primary of its scene is forced (lstm.py:244-250)."""
        forced = (torch.arange(batch.N, device=batch.device) > 0).expand(batch.B, -1) & batch.agent_valid
        return Teacher(truth=batch.flat(batch.fut_traj), known=batch.flat(batch.fut_valid),
                       last=batch.flat(batch.last_obs), last_known=batch.flat(batch.obs_valid[:, :, -1]),
                       forced=batch.flat(forced))

    def repeat(self, copies) -> "Teacher":
        """The same teacher for rows rearranged by ``copies`` ([A, ...] -> [A', ...])."""
        return Teacher(*(copies(x) for x in (self.truth, self.known, self.last, self.last_known, self.forced)))


def decode_steps(step, head, first, start_prev, last_pos, present, pred_len: int, teacher: Optional[Teacher] = None):
    """Roll a decoder out over [B, N] agents (A rows). Returns positions [A, T, 2], scales, corrs.

    ``first``: (mu, sigma, rho) of the first displacement, from the encoder's last state;
    ``start_prev`` [A, 2]: the first decoder step's earlier position (``encoder_prev``);
    ``step(pos, prev, present) -> head input`` runs one LSTM step and returns what the head reads.
    Each further step reads the two latest positions: the agent's own predictions (detached), or
    for the teacher's forced rows their true ones (present where both are known).
    """
    mu, sigma, rho = first
    pos = last_pos + mu
    prev = start_prev
    positions, sigmas, rhos = [pos], [sigma], [rho]
    for t in range(1, pred_len):
        cur, before, now_present = pos.detach(), prev, present
        if teacher is not None:
            f = teacher.forced[:, None]
            true_before = teacher.last if t == 1 else teacher.truth[:, t - 2]
            known_before = teacher.last_known if t == 1 else teacher.known[:, t - 2]
            cur = torch.where(f, teacher.truth[:, t - 1], cur)
            before = torch.where(f, true_before, before)
            forced_present = (teacher.known[:, t - 1] & known_before).reshape(present.shape)
            now_present = torch.where(teacher.forced.reshape(present.shape), forced_present, present)
        mu, sigma, rho = head(step(cur, before, now_present))
        prev, pos = cur, cur + mu
        positions.append(pos)
        sigmas.append(sigma)
        rhos.append(rho)
    scale = torch.stack(sigmas, dim=1) if head.gaussian else None
    corr = torch.stack(rhos, dim=1) if head.gaussian else None
    return torch.stack(positions, dim=1), scale, corr


class PooledDecoder(nn.Module):
    """RecurrentFeatures -> Prediction (one mode): Trajnet++'s decoder loop with the shared pooling.

    ``pose_input``: as ``PooledEncoder``'s, with the last observed pose feature at every step."""

    def __init__(self, pooling, embedding: int, hidden: int, pooled: int, gaussian: bool = False,
                 detach_pooled: bool = False, teacher_forcing: bool = True, encoder: Optional[nn.Module] = None,
                 primary_alone: bool = False, pose_input: int = 0):
        super().__init__()
        if primary_alone and not teacher_forcing:
            raise ValueError("primary_alone: the neighbours must be teacher-forced (their own steps are skipped)")
        check_primary_alone(pooling, primary_alone)
        shared(self, "pooling", pooling)
        share_embedding(self, encoder, embedding)
        self.detach_pooled, self.teacher_forcing, self.primary_alone = detach_pooled, teacher_forcing, primary_alone
        self.pose_input = pose_input
        self.lstm = nn.LSTMCell(embedding + pooled + pose_input, hidden)
        self.hidden2normal = DisplacementHead(hidden, gaussian)

    def forward(self, features, batch, pose):
        h = features.final
        c = getattr(features, "cell", None)
        c = torch.zeros_like(h) if c is None else c
        valid = batch.agent_valid & batch.obs_valid[:, :, -1]
        p = None if pose is None else pose.final
        state = {"h": h, "c": c}

        teacher = Teacher.neighbours(batch) if self.training and self.teacher_forcing else None
        alone = self.primary_alone and teacher is not None  # the neighbours' rows keep the encoder's state

        def step(pos, prev, present):
            state["h"], state["c"] = lstm_step(self.lstm, self.input_embedding, self.pooling, state["h"], state["c"],
                                               pos, prev, present, p, extra=p if self.pose_input else None,
                                               detach_pooled=self.detach_pooled, primary_alone=alone)
            return state["h"]

        head = self.hidden2normal
        traj, scale, corr = decode_steps(step, head, head(h), encoder_prev(features.per_step[:, -2], head, batch),
                                         batch.flat(batch.last_obs), valid, batch.pred_len, teacher)
        one = lambda x: None if x is None else batch.unflat(x)[:, :, None]  # noqa: E731  [B, N, 1, ...]
        return Prediction(traj=one(traj), mode_logits=traj.new_zeros(batch.B, batch.N, 1), pred_valid=valid,
                          scale=one(scale), corr=one(corr))


def counted_agents(prediction, batch, primary_only: bool) -> torch.Tensor:
    """[B, N] bool: the agents a loss covers (agent 0 alone with ``primary_only``)."""
    agents = prediction.pred_valid & batch.agent_valid
    if primary_only:
        agents = agents & (torch.arange(batch.N, device=agents.device) == 0)
    return agents


def displacement_l2(traj: torch.Tensor, batch) -> tuple[torch.Tensor, torch.Tensor]:
    """Trajnet++'s L2 loss per agent and mode (lstm/loss.py:93-135): [B, N, K] and its mask [B, N].

    The mean over the known future steps and both coordinates of the squared error of each
    predicted displacement against the true one (``rel_outputs`` against ``targets``,
    trainer.py:254), times 100. traj [B, N, K, T, 2].
    """
    last = batch.last_obs[:, :, None, None]
    pred_disp = traj - torch.cat([last.expand(-1, -1, traj.shape[2], -1, -1), traj[:, :, :, :-1]], dim=3)
    true_disp = batch.fut_traj - torch.cat([batch.last_obs[:, :, None], batch.fut_traj[:, :, :-1]], dim=2)
    known = known_displacements(batch).float()  # [B, N, T]
    err = ((pred_disp - true_disp[:, :, None]) ** 2).mean(-1)  # [B, N, K, T]
    steps = known.sum(-1)  # [B, N]
    per_agent = (err * known[:, :, None]).sum(-1) / steps.clamp_min(1.0)[..., None]
    return LOSS_MULTIPLIER * per_agent, steps > 0


def known_displacements(batch) -> torch.Tensor:
    """[B, N, T_pred] bool: future steps whose displacement is known (both ends observed)."""
    prev_ok = torch.cat([batch.obs_valid[:, :, -1:], batch.fut_valid[:, :, :-1]], dim=2)
    return batch.fut_valid & prev_ok


def recurrent_loss_weight(prediction, batch, primary_only: bool, nll: bool = False) -> torch.Tensor:
    """The normaliser of ``l2_loss`` / ``variety_l2_loss`` (counted agents with a known
    displacement) or, with ``nll``, of ``gaussian_nll_loss`` (their known steps): a
    data-parallel rank's share (``Backbone.loss_weight``)."""
    known = known_displacements(batch) & counted_agents(prediction, batch, primary_only)[..., None]
    return known.sum() if nll else known.any(-1).sum()


def _over_agents(per_agent, counted) -> torch.Tensor:
    """``REFERENCE_BATCH`` × the mean of [B, N] per-agent losses over the counted agents."""
    counted = counted.float()
    return REFERENCE_BATCH * (per_agent * counted).sum() / counted.sum().clamp_min(1.0)


def l2_loss(prediction, batch, primary_only: bool = True) -> torch.Tensor:
    """The LSTMs' MSE (paper §IV-D) as Trajnet++ computes it: the displacement L2
    (``displacement_l2``, most likely mode) of the counted agents; with the primary alone, full
    futures and 8 scenes, the reference's ``L2Loss(...) * batch_size`` (trainer.py:263)."""
    best = prediction.best_mode()[..., None]  # [B, N, 1]
    per_agent, has_future = displacement_l2(prediction.traj, batch)
    return _over_agents(per_agent.gather(2, best).squeeze(2), counted_agents(prediction, batch, primary_only) & has_future)


def variety_l2_loss(prediction, batch, primary_only: bool = True) -> torch.Tensor:
    """The GANs' variety loss as Trajnet++ computes it (sgan/trainer.py:371-400): per agent the
    smallest displacement L2 over the K samples, over the counted agents (8 × their mean: the
    reference's sum over its 8 scenes)."""
    per_agent, has_future = displacement_l2(prediction.traj, batch)
    return _over_agents(per_agent.min(dim=-1).values, counted_agents(prediction, batch, primary_only) & has_future)


def gaussian_nll_loss(prediction, batch, primary_only: bool = True) -> torch.Tensor:
    """Bivariate normal NLL of each step's displacement (most likely mode), mean over counted steps.

    The option ``loss="nll"``; Trajnet++'s ``PredictionLoss`` (lstm/loss.py:6-91) is this NLL's
    likelihood mixed with a wide background (0.2 · N(mu, 3)) plus 0.01 inside the log; ours is the
    plain NLL. ``prediction.scale`` / ``corr`` describe each predicted step's displacement from the
    previous one; the targets are the true displacements, over steps whose both ends are known.
    """
    if prediction.scale is None:
        raise ValueError("the Gaussian NLL loss needs a prediction with scale and corr (set loss='nll')")
    best = prediction.best_mode()[..., None, None, None]
    pick = lambda x: x.gather(2, best.expand(-1, -1, 1, *x.shape[3:])).squeeze(2)  # noqa: E731
    traj, scale = pick(prediction.traj), pick(prediction.scale)
    corr = prediction.corr.gather(2, prediction.best_mode()[..., None, None].expand(-1, -1, 1, batch.pred_len)).squeeze(2)
    last = batch.last_obs[:, :, None]
    pred_disp = traj - torch.cat([last, traj[:, :, :-1]], dim=2)
    true_disp = batch.fut_traj - torch.cat([last, batch.fut_traj[:, :, :-1]], dim=2)
    prev_ok = torch.cat([batch.obs_valid[:, :, -1:], batch.fut_valid[:, :, :-1]], dim=2)
    agents = counted_agents(prediction, batch, primary_only)
    mask = batch.fut_valid & prev_ok & agents[..., None]
    scale = torch.where(mask[..., None], scale, torch.ones_like(scale))  # agents the model dropped carry 0
    z = (true_disp - pred_disp) / scale
    one_minus = (1 - corr ** 2).clamp_min(1e-6)
    nll = (torch.log(2 * math.pi * scale[..., 0] * scale[..., 1] * one_minus.sqrt())
           + (z[..., 0] ** 2 + z[..., 1] ** 2 - 2 * corr * z[..., 0] * z[..., 1]) / (2 * one_minus))
    return torch.where(mask, nll, torch.zeros_like(nll)).sum() / mask.sum().clamp_min(1)
