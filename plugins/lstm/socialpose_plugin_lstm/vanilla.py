"""Vanilla LSTM (Trajnet++ baseline, paper §IV-D): Trajnet++'s ``LSTM`` without pooling.

Staged. The encoder is the recurrent core's encoder without pooling (``PooledEncoder(None, ...)``),
the decoder keeps the encoder's (h, c) (lstm.py:207-255: one state runs through both cells) and
reads displacements through the encoder's input embedding (×4 scale, two zero tag columns).

Pose on (the paper's fusion, eq. 4): the adapter concatenates ``H_traj ⊕ H_pose`` (the final
hidden state and the last observed pose feature); the decoder starts from the encoder's (h, c),
and the pose feature p joins what it reads at every step: the head reads ``[h ⊕ p]`` (so p reaches
the first displacement too) and the LSTM cell reads ``[embedded displacement ⊕ p]``. Pose off it
is the reference exactly.
"""

from __future__ import annotations

import attrs
import torch
from attrs import validators
from torch import nn

from socialpose_core.backbone import Backbone, NeighbourRule, TrainDefaults
from socialpose_core.features import Prediction
from socialpose_plugin_lstm.recurrent import (
    OBJECTIVES,
    recurrent_loss_weight,
    DisplacementHead,
    PooledEncoder,
    decode_steps,
    encoder_prev,
    l2_loss,
    lstm_step,
    share_embedding,
)


@attrs.frozen
class VanillaConfig:
    """The Vanilla LSTM's recipe (docs/backbones_lstm_gan.md). Sources: the paper's §IV-D, and
    vita-epfl/trajnetplusplusbaselines@99a6e9d (trajnetbaselines/...) for what it leaves open.

    embedding: 64, paper §IV-D (lstm/trainer.py:371 --coordinate-embedding-dim 64; modules.py:16-22:
        62 learned columns and 2 zero tags).
    hidden: 128, paper §IV-D (lstm/trainer.py:369 --hidden-dim 128).
    objective: "primary", the loss on the primary's future alone (lstm/trainer.py:262-263); "all":
        every predicted agent.
    neighbours_within_m: 6.0, Trajnet++'s drop_distant r (lstm/lstm.py:16-22, applied by
        lstm/trainer.py:109 to training scenes); None keeps every agent. It applies with the
        objective "all". With "primary" training sees the primary alone: without interaction a
        neighbour changes neither the primary's prediction nor that loss, so the model is the
        same and only the cost changes (prediction keeps every agent, as the reference does).
    """

    embedding: int = 64
    hidden: int = 128
    objective: str = attrs.field(default="primary", validator=validators.in_(OBJECTIVES))
    neighbours_within_m: float | None = 6.0


class DisplacementEncoder(PooledEncoder):
    """Observed displacements -> RecurrentFeatures (h at every observed step, final h and c)."""

    def __init__(self, embedding: int, hidden: int):
        super().__init__(None, embedding, hidden, 0)


class DisplacementDecoder(nn.Module):
    """Trajnet++'s decoder without pooling, from the encoder's (h, c); ``in_dim - hidden`` pose columns."""

    def __init__(self, in_dim: int, embedding: int, hidden: int, encoder=None):
        super().__init__()
        self.hidden = hidden
        share_embedding(self, encoder, embedding)
        self.lstm = nn.LSTMCell(embedding + in_dim - hidden, hidden)
        self.hidden2normal = DisplacementHead(in_dim, gaussian=False)

    def forward(self, features, batch, pose):
        fused = features.final
        h, p = fused[:, :self.hidden], fused[:, self.hidden:]
        p = p if p.shape[1] else None
        c = getattr(features, "cell", None)
        c = torch.zeros_like(h) if c is None else c  # a fusion that dropped the cell (cross-attention)
        state = {"h": h, "c": c}
        with_pose = (lambda x: x) if p is None else (lambda x: torch.cat([x, p], dim=-1))  # noqa: E731

        def step(pos, prev, present):
            state["h"], state["c"] = lstm_step(self.lstm, self.input_embedding, None, state["h"], state["c"],
                                               pos, prev, present, extra=p)
            return with_pose(state["h"])

        head = self.hidden2normal
        valid = batch.agent_valid & batch.obs_valid[:, :, -1]
        # no teacher forcing: without pooling it would change only the neighbours' own rows
        traj, _, _ = decode_steps(step, head, head(fused), encoder_prev(features.per_step[:, -2], head, batch),
                                  batch.flat(batch.last_obs), valid, batch.pred_len)
        traj = batch.unflat(traj)[:, :, None]  # [B, N, 1, T, 2]
        return Prediction(traj=traj, mode_logits=traj.new_zeros(batch.B, batch.N, 1), pred_valid=valid)


# Trajnet++'s LSTM trainer (lstm/trainer.py): Adam lr 1e-3 (:326, :497) with weight decay 1e-4
# (:497), StepLR every 10 epochs (:328, :500) by torch's default gamma 0.1, 25 epochs (:313),
# batch 8 scenes (:325), no gradient clipping.
TRAJNETPP_LSTM_SCHEDULE = TrainDefaults(lr=1e-3, lr_step=10, lr_gamma=0.1, batch_size=8, epochs=25,
                                        weight_decay=1e-4, grad_clip=None)


# Training on the primary alone: a neighbour closer than a micrometre (a duplicated track) is kept,
# which costs a little and changes nothing, there being no interaction.
PRIMARY_ALONE_IN_TRAINING = NeighbourRule(within_m=1e-6)


class VanillaLSTM(Backbone):
    name = "vanilla_lstm"
    kind = "staged"
    Config = VanillaConfig
    smoke_config = {"embedding": 16, "hidden": 32}
    train_defaults = TRAJNETPP_LSTM_SCHEDULE
    description = "LSTM encoder-decoder over displacements (Trajnet++ vanilla), no interaction"

    def traj_width(self) -> int:
        return self.config.hidden

    def build_sequence_encoder(self, widths, interaction=None):
        self._encoder = DisplacementEncoder(self.config.embedding, self.config.hidden)
        return self._encoder

    def build_decoder(self, widths, interaction=None):
        encoder = self.__dict__.pop("_encoder", None)
        return DisplacementDecoder(widths.interaction, self.config.embedding, self.config.hidden, encoder)

    def neighbour_rule(self) -> NeighbourRule:
        if self.config.objective == "primary":
            return PRIMARY_ALONE_IN_TRAINING
        return NeighbourRule(within_m=self.config.neighbours_within_m)

    def loss_weight(self, prediction, batch):
        return recurrent_loss_weight(prediction, batch, self.config.objective == "primary")

    def loss(self, prediction, batch):
        return l2_loss(prediction, batch, primary_only=self.config.objective == "primary")
