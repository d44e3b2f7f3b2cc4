"""The backbone contract: what a trajectory backbone plugin declares and builds.

A backbone is three parts that exchange ``Features`` (ARCHITECTURE §5), plus its loss:

- ``build_sequence_encoder(widths, interaction)`` -> module with ``forward(batch, pose)``: the
  observed trajectory -> Features of width ``widths.traj``;
- ``build_interaction_encoder(widths)`` -> module with ``forward(features, batch)``: mixes the
  agents of each scene; reads ``widths.fused`` (``traj + pose`` or, for a fixed-width backbone,
  the adapter's projection back to ``model_width``) and gives ``widths.interaction``;
- ``build_decoder(widths, interaction)`` -> module with ``forward(features, batch, pose)``:
  -> ``Prediction`` in the batch's normalised frame.

``pose`` is the pose encoder's Features (``widths.pose`` wide) or None without pose. The adapter
(``socialpose_adapters``) owns the widening; a backbone only declares its widths. Kinds:

- ``staged``: sequence encoder, then the fusion ``H_traj ⊕ H_pose``, then interaction encoder
  (identity for interaction-free models), then decoder;
- ``interleaved``: the same call order, with the sequence encoder ending at the backbone's
  declared fusion point (e.g. AutoBots' temporal layers before the first social layer);
- ``recurrent``: pooling runs at every step inside the recurrence. The adapter builds the
  interaction encoder (the pooling, reading ``widths.pooling_in = hidden + pose`` and giving
  ``widths.pooling_out``) and hands the same module to the sequence encoder and the decoder,
  which concatenate the step's pose feature to their hidden states where the pooling reads them
  (the decoder uses ``pose.final``, the last observed pose feature). Keep the shared module
  registered once: the adapter registers it as ``model.interaction``; hold plain (non-Module)
  references to it in the encoder and decoder, or its tensors appear under several names and the
  safetensors checkpoint refuses them;
- ``own_fusion``: the backbone fuses pose itself; ``build_model(widths, pose_encoder)`` returns
  the whole model.
"""

from __future__ import annotations

from typing import ClassVar, Optional

import attrs

BACKBONE_KINDS = ("staged", "interleaved", "recurrent", "own_fusion")

# Capabilities a backbone may declare; the contract suite skips what does not apply, with the reason.
CAPABILITIES = {
    "stochastic": "draws noise per scene from a seeded generator",
    "primary_only": "predicts only the primary agent; the others are marked invalid",
    "own_fusion": "fuses pose itself instead of through the adapter",
    "no_parameters": "has nothing to train",
    "ignores_pose": "does not read pose even when it is given",
}


@attrs.frozen
class TrainDefaults:
    """A backbone's training schedule (paper §IV-D); budgets cap its epochs and steps."""

    lr: float = 1e-3
    lr_step: int = 10  # epochs between learning-rate decays
    lr_gamma: float = 0.5
    lr_decays: Optional[int] = None  # decays after which the rate stays (a MultiStepLR's milestones); None: no end
    batch_size: int = 32
    epochs: int = 50
    weight_decay: float = 0.0
    grad_clip: Optional[float] = 1.0
    # optimiser steps over which the learning rate rises linearly to ``lr`` (0: none); the epoch
    # decay applies on top of it
    warmup_steps: int = 0
    # the batch on a CUDA device (``--device cuda``) where it differs from ``batch_size``; None: the
    # recipe's batch_size there too. ``--batch-size`` overrides both; budgets count optimiser steps.
    gpu_batch_size: Optional[int] = None


@attrs.frozen
class Widths:
    """The feature widths the adapter computed for one model.

    traj: the sequence encoder's output; pose: the pose encoder's (0 without pose); fused: what the
    interaction encoder reads; interaction: what the decoder reads; pooling_in / pooling_out: the
    per-step pooling of recurrent backbones (hidden + pose, and the pooled width); obs_len /
    pred_len: the observed and predicted steps of the data's protocol.
    """

    traj: int
    pose: int = 0
    fused: int = 0
    interaction: int = 0
    pooling_in: int = 0
    pooling_out: int = 0
    # the window the model is built for (decoders that emit every step at once need pred_len)
    obs_len: int = 9
    pred_len: int = 12

    @property
    def with_pose(self) -> bool:
        return self.pose > 0


@attrs.frozen
class NeighbourRule:
    """Which agents of a scene the model sees: the primary (agent 0) always, neighbours by rule.

    The adapter's model applies it once, before the backbone's parts run (``socialpose_core.
    neighbours``): the kept agents are gathered into a compact batch and the prediction is
    scattered back, dropped agents marked ``pred_valid = False``. Both rules measure an agent by
    its closest approach to the primary: the smallest distance over the frames where both
    positions are known (an agent never seen with the primary is infinitely far). In training
    the frames are the whole window, observed and future, as both references measure it; at
    prediction only the observed frames (the future is unknown to a predictor; see
    ``within_m_at_prediction``).

    within_m: drop every neighbour whose closest approach is not below this many metres.
        Trajnet++'s ``drop_distant`` (r = 6 m; trajnetbaselines/lstm/lstm.py:16-23, the same in
        sgan/sgan.py:19 and vae/vae.py:18; vita-epfl/trajnetplusplusbaselines@99a6e9d): squared
        distance over every frame of the scene, ``np.nanmin`` over frames (missing positions
        ignored), kept when strictly below r**2; applied to training and validation scenes
        (lstm/trainer.py:109, 188; sgan/trainer.py:118, 216), never to test scenes
        (``LSTMPredictor.__call__``, lstm/lstm.py:285-313 keeps every agent).
    within_m_at_prediction: also apply ``within_m`` outside training, over the observed frames
        (off: the reference predicts with every agent).
    nearest: keep at most this many agents, the primary included, by closest approach (ties by
        agent order; never-seen-with-the-primary agents last). AutoBots on TrajNet++ keeps 6:
        ``drop_distant(xy, max_num_peds=N)`` with N = 6 (roggirg/AutoBots@591ab93,
        datasets/trajnetpp/create_data_npys.py:14-20, 75, 87;
        dataset.py:9 reads 1 + 5 agents): squared distance over all 21
        frames, ``np.nanmin``, ``argsort``, the first N (the primary, at distance 0, is first;
        NaN sorts last), for training and validation scenes alike (its evaluation reads the same
        preprocessed files). It applies at prediction too, over the observed frames.
    """

    within_m: Optional[float] = None
    nearest: Optional[int] = None
    within_m_at_prediction: bool = False

    def __attrs_post_init__(self):
        if self.within_m is not None and not self.within_m > 0:
            raise ValueError(f"neighbour rule: within_m must be positive, got {self.within_m}")
        if self.nearest is not None and self.nearest < 1:
            raise ValueError(f"neighbour rule: nearest must be at least 1 (the primary), got {self.nearest}")

    def keeps_all(self, training: bool) -> bool:
        """True where the rule drops nobody in this mode (the model then skips selection)."""
        within = self.within_m is not None and (training or self.within_m_at_prediction)
        return not within and self.nearest is None


KEEP_ALL = NeighbourRule()


@attrs.frozen
class NoConfig:
    """For backbones without settings."""


class Backbone:
    """Base class of every backbone. Subclass it, set the class attributes, implement the builders.

    Class attributes:
        name: what users pass to ``--plugin``.
        kind: one of BACKBONE_KINDS.
        capabilities: a subset of CAPABILITIES' keys.
        Config: an attrs class of the backbone's settings (saved with every checkpoint).
        smoke_config: overrides that shrink the model for the ``smoke`` budget (tests).
        train_defaults: the schedule.
        description: one line for ``socialpose plugins``.
    """

    name: ClassVar[str] = ""
    kind: ClassVar[str] = "staged"
    capabilities: ClassVar[frozenset] = frozenset()
    Config: ClassVar[type] = NoConfig
    smoke_config: ClassVar[dict] = {}
    train_defaults: ClassVar[TrainDefaults] = TrainDefaults()
    description: ClassVar[str] = ""

    width_field: ClassVar[Optional[str]] = None
    """The config field that sets both ``traj_width`` and ``model_width`` of an instance (AutoBots
    and EqMotion keep their ``hidden`` width through the fusion)."""

    def __init__(self, config=None, **overrides):
        if config is None:
            config = self.Config(**overrides)
        elif overrides:
            config = attrs.evolve(config, **overrides)
        self.config = config
        if self.width_field:
            self.model_width = getattr(config, self.width_field)

    @classmethod
    def from_dict(cls, values: dict, smoke: bool = False) -> "Backbone":
        """Build from JSON values; ``smoke`` applies ``smoke_config`` first (explicit values win)."""
        merged = dict(cls.smoke_config) if smoke else {}
        merged.update(values or {})
        fields = {f.name for f in attrs.fields(cls.Config)}
        unknown = sorted(set(merged) - fields)
        if unknown:
            raise ValueError(f"backbone {cls.name}: unknown setting {unknown[0]!r}; it has {', '.join(sorted(fields)) or 'none'}")
        return cls(cls.Config(**merged))

    def config_dict(self) -> dict:
        return attrs.asdict(self.config)

    @classmethod
    def has(cls, capability: str) -> bool:
        return capability in cls.capabilities

    # -- widths the adapter reads ---------------------------------------------------------
    def traj_width(self) -> int:
        """Width of the sequence encoder's Features (H_traj)."""
        if self.width_field:
            return getattr(self.config, self.width_field)
        raise NotImplementedError

    model_width: ClassVar[Optional[int]] = None
    """Set (or override as a property) when the backbone keeps a fixed width after the fusion:
    the adapter then projects ``traj + pose`` back to it (AutoBots keeps 128)."""

    def interaction_width(self, fused: int, with_pose: bool) -> int:
        """Width the interaction encoder gives for input width ``fused``; identity by default."""
        return fused

    def pooling_width(self, with_pose: bool) -> int:
        """Recurrent backbones: the pooled width (the paper doubles 256 -> 512 with pose)."""
        return 0

    # -- the parts --------------------------------------------------------------------------
    def build_sequence_encoder(self, widths: Widths, interaction=None):
        raise NotImplementedError(f"backbone {self.name} does not build a sequence encoder")

    def build_interaction_encoder(self, widths: Widths):
        """Identity by default (interaction-free backbones)."""
        from socialpose_core.modules import IdentityInteraction

        return IdentityInteraction()

    def build_decoder(self, widths: Widths, interaction=None):
        raise NotImplementedError(f"backbone {self.name} does not build a decoder")

    def build_model(self, widths: Widths, pose_encoder):
        """``own_fusion`` backbones only: the whole model, with the pose encoder it was given."""
        raise NotImplementedError(f"backbone {self.name} is not an own-fusion backbone")

    def neighbour_rule(self) -> NeighbourRule:
        """Which neighbours the model sees (``NeighbourRule``); every agent by default."""
        return KEEP_ALL

    # -- training ---------------------------------------------------------------------------
    def loss(self, prediction, batch):
        """MSE of the most likely mode over agents with a known future (paper §IV-D)."""
        from socialpose_core.losses import mse_loss

        return mse_loss(prediction, batch)

    def loss_weight(self, prediction, batch):
        """The count ``loss`` divides its summed error by (a scalar tensor): a data-parallel rank's
        share of the global-batch mean. Default: the known future steps of predicted agents, the
        normaliser of ``mse_loss`` and ``best_of_k_loss``; override it with a loss normalised otherwise.
        ``prediction`` is None before a backbone's own ``training_step`` (the engine has none yet):
        the default then counts every real agent's known future steps."""
        from socialpose_core.losses import loss_mask

        if prediction is None:
            return (batch.fut_valid & batch.agent_valid[..., None]).sum()
        return loss_mask(batch, prediction).sum()

    def configure_optimizers(self, model, lr: float, weight_decay: float):
        """Return a list of torch optimizers, or None for one Adam over all parameters."""
        return None

    def training_step(self, model, batch, optimizers, step: int):
        """Return a dict of floats after doing the step yourself, or None for the engine's step."""
        return None
