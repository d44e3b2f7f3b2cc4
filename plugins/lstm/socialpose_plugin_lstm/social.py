"""Social-LSTM, Directional-LSTM and Dir-Social-LSTM (Trajnet++ grid pooling, paper §IV-C/§IV-D).

Recurrent kind: Trajnet++'s ``LSTM`` with ``GridBasedPooling`` (recurrent.py): an encoder and a
decoder cell (embedding 64 of the displacements, hidden 128) that pool their neighbours on an n×n
grid (cell side 0.6 m) at every step, encoder and decoder steps alike, embedded to the pooling
width 256 and read beside the embedded displacement.

Pose on: the pooling reads ``[h ⊕ p]`` (the step's pose feature; the last observed one while
decoding) and gives 512: the social channels compress the neighbour's ``[h_j ⊕ p_j]``, the
directional grid gets ``latent`` channels compressing ``p_j``. The agent's own ``p_i`` (a grid
holds neighbours only) reaches it as ``own_pose`` says: by default the LSTM reads it beside the
embedded displacement and the pooled vector at every step (``[x ⊕ pooled ⊕ p_i]``, eq. 4's
``H_pose ⊕ H_traj`` at the step, as the Vanilla LSTM's decoder reads it); ``"grid"``, the path
before 2026-12-18, has the grid embedding read it beside the grid, where on one-walker data
Social-LSTM's two-layer embedding learned to ignore it (docs/backbones_lstm_gan.md).
"""

from __future__ import annotations

from typing import ClassVar

import attrs
from attrs import validators

from socialpose_core.backbone import Backbone, NeighbourRule
from socialpose_plugin_lstm.grid_pooling import EMBEDDING_ARCHS, OWN_POSE, GridPooling, own_pose_of
from socialpose_plugin_lstm.recurrent import (OBJECTIVES, PooledDecoder, PooledEncoder, gaussian_nll_loss, l2_loss,
                                             recurrent_loss_weight)
from socialpose_plugin_lstm.vanilla import TRAJNETPP_LSTM_SCHEDULE

LOSSES = ("mse", "nll")


@attrs.frozen
class GridLSTMConfig:
    """A grid-pooling LSTM's recipe (docs/backbones_lstm_gan.md). Sources: the paper's §IV-D, and
    vita-epfl/trajnetplusplusbaselines@99a6e9d (trajnetbaselines/lstm/...) for what it leaves open.

    embedding: 64, paper §IV-D (trainer.py:371; modules.py:16-22: 62 learned columns + 2 zero tags).
    hidden: 128, paper §IV-D (trainer.py:369).
    pool_dim: 256, paper §IV-D, doubled to 512 with pose (trainer.py:373).
    n: 12 cells a side, trainer.py:381 (Social-LSTM: 16, README.rst:40).
    cell_side: 0.6 m, trainer.py:379.
    latent: 16, trainer.py:393: the hidden state compressed per grid cell (gridbased_pooling.py:60-67).
    embedding_arch: "one_layer", trainer.py:385 (Social-LSTM: "two_layer", README.rst:40).
    layer_dim: the two-layer embedding's first layer, 1024 (README.rst:40 --layer_dims 1024; the
        trainer's default 512, trainer.py:383, is unused by a one-layer embedding).
    own_pose: ours (the pose-on path), where the agent's own pose feature enters: "input", the LSTM
        reads it beside the embedded displacement and the pooled vector (eq. 4's concatenation at
        every step); "grid", the grid embedding reads it beside the grid; "off", only the
        neighbours' pose, in their cells.
    detach_pooled: False, the pooled hidden states keep their gradient (lstm.py:26 clones them).
    loss: "mse", paper §IV-D (Trajnet++'s L2Loss, loss.py:93-135; its trainer defaults to the
        Gaussian "pred", trainer.py:338: our option "nll").
    objective: "primary", the loss on the primary alone with the neighbours teacher-forced while
        decoding (trainer.py:253-263, lstm.py:244-250); "all": every agent, nobody forced.
    neighbours_within_m: 6.0, drop_distant's r (lstm.py:16-22; trainer.py:109, 188).
    """

    embedding: int = 64
    hidden: int = 128
    pool_dim: int = 256
    n: int = 12
    cell_side: float = 0.6
    latent: int = 16
    embedding_arch: str = attrs.field(default="one_layer", validator=validators.in_(EMBEDDING_ARCHS))
    layer_dim: int = 1024
    own_pose: str = attrs.field(default="input", converter=own_pose_of, validator=validators.in_(OWN_POSE))
    detach_pooled: bool = False
    loss: str = attrs.field(default="mse", validator=validators.in_(LOSSES))
    objective: str = attrs.field(default="primary", validator=validators.in_(OBJECTIVES))
    neighbours_within_m: float | None = 6.0


@attrs.frozen
class SocialLSTMConfig(GridLSTMConfig):
    """Social-LSTM as Trajnet++ runs it (README.rst:40: ``--type social --n 16 --embedding_arch
    two_layer --layer_dims 1024``); every other value as ``GridLSTMConfig``."""

    n: int = 16
    embedding_arch: str = attrs.field(default="two_layer", validator=validators.in_(EMBEDDING_ARCHS))


class GridLSTM(Backbone):
    """The three grid-pooling LSTMs; subclasses set the pooling kind."""

    kind = "recurrent"
    pooling: ClassVar[str] = "social"
    Config = GridLSTMConfig
    smoke_config = {"embedding": 16, "hidden": 32, "pool_dim": 32, "latent": 8, "layer_dim": 64}
    # the backbone config of Trajnet++'s README run of this model (for like-for-like speed comparisons)
    trajnetpp_reference: ClassVar[dict] = {}
    train_defaults = TRAJNETPP_LSTM_SCHEDULE

    def traj_width(self) -> int:
        return self.config.hidden

    def pooling_width(self, with_pose: bool) -> int:
        return self.config.pool_dim * (2 if with_pose else 1)

    def build_interaction_encoder(self, widths):
        c = self.config
        return GridPooling(self.pooling, widths.traj, widths.pose, widths.pooling_out, n=c.n, cell_side=c.cell_side,
                           latent=c.latent, embedding_arch=c.embedding_arch, layer_dim=c.layer_dim,
                           own_pose=c.own_pose == "grid")

    def primary_alone(self, interaction) -> bool:
        """Train the primaries' rows alone (recurrent.py ``PooledEncoder``): exact for the primary's
        loss with teacher-forced neighbours and a grid of no hidden state (the directional one)."""
        return self.config.objective == "primary" and not getattr(interaction, "reads_hidden", True)

    def build_sequence_encoder(self, widths, interaction=None):
        c = self.config
        self._encoder = PooledEncoder(interaction, c.embedding, c.hidden, widths.pooling_out, detach_pooled=c.detach_pooled,
                                      primary_alone=self.primary_alone(interaction), pose_input=self.pose_input(widths))
        return self._encoder

    def pose_input(self, widths) -> int:
        """The width of the own pose feature the LSTM reads (``own_pose="input"``), else 0."""
        return widths.pose if self.config.own_pose == "input" else 0

    def build_decoder(self, widths, interaction=None):
        c = self.config
        return PooledDecoder(interaction, c.embedding, c.hidden, widths.pooling_out, gaussian=c.loss == "nll",
                             detach_pooled=c.detach_pooled, teacher_forcing=c.objective == "primary",
                             encoder=self.__dict__.pop("_encoder", None), primary_alone=self.primary_alone(interaction),
                             pose_input=self.pose_input(widths))

    def neighbour_rule(self) -> NeighbourRule:
        return NeighbourRule(within_m=self.config.neighbours_within_m)

    def loss_weight(self, prediction, batch):
        return recurrent_loss_weight(prediction, batch, self.config.objective == "primary", self.config.loss == "nll")

    def loss(self, prediction, batch):
        primary_only = self.config.objective == "primary"
        if self.config.loss == "nll":
            return gaussian_nll_loss(prediction, batch, primary_only)
        return l2_loss(prediction, batch, primary_only)


class SocialLSTM(GridLSTM):
    name = "social_lstm"
    pooling = "social"
    Config = SocialLSTMConfig
    trajnetpp_reference = {"n": 16, "embedding_arch": "two_layer", "layer_dim": 1024}  # README.rst:40
    description = "LSTM with grid pooling of neighbours' hidden states every step (Social-LSTM, Trajnet++)"


class DirectionalLSTM(GridLSTM):
    name = "directional_lstm"
    pooling = "directional"
    description = "LSTM with grid pooling of neighbours' relative velocities every step (D-LSTM, Trajnet++)"


class DirSocialLSTM(GridLSTM):
    name = "dir_social_lstm"
    pooling = "dir_social"
    description = "LSTM with grid pooling of neighbours' relative velocities and hidden states (Trajnet++)"
