"""Social-GAN and Directional-GAN (Gupta et al. 2018; Trajnet++), paper §IV-C/§IV-D.

Default recipe ``"trajnetpp"``: Trajnet++'s SGAN (vita-epfl/trajnetplusplusbaselines@99a6e9d,
trajnetbaselines/sgan/): the generator is the recurrent core of socialpose-plugin-lstm (pooling
at every step) whose decoder starts, after the encoder's first predicted displacement, from
``[ReLU(Linear(h)) ⊕ z]`` (``LSTMGenerator``, sgan.py:134-399); the discriminator is a pooled LSTM
scoring the primary (``LSTMDiscriminator``, sgan.py:401-576); the training alternates a generator
and a discriminator step (sgan/trainer.py:144-170). ``social_gan`` pools with Trajnet++'s
Social-GAN module (``hiddenstatemlp``), ``directional_gan`` with the directional grid (Trajnet++'s
README SGAN run, ``--type directional``).

``social_gan`` also offers Gupta et al.'s released configuration, ``recipe="sgan_released"``
(released.py): pooling once after encoding, a per-trajectory discriminator, the loss over every
agent, at the paper's widths.

The k samples are k copies of every scene, decoded at once; they become the K modes of the
Prediction with equal mode logits. Noise is drawn from the scene's seed (``scene_normal``): a
scene gets the same noise alone or in a batch; the salt is the training step while training
and fixed at evaluation. The discriminator is a submodule of the decoder, so it is saved with
the model; ``training_step`` runs the recipe's generator and discriminator steps with two
optimisers.
"""

from __future__ import annotations

from typing import ClassVar, Optional

import attrs
import torch
import torch.nn.functional as F
from attrs import validators
from torch import nn

from socialpose_core.backbone import Backbone, NeighbourRule, TrainDefaults
from socialpose_core.engine.optim import Adam
from socialpose_core.features import Prediction
from socialpose_core.modules import scene_normal
from socialpose_plugin_gan.discriminators import LocalDiscriminator, PooledDiscriminator
from socialpose_plugin_gan.pool_hidden import HiddenStateMLPPooling, PoolHiddenNet
from socialpose_plugin_gan.released import ReleasedDecoder, ReleasedEncoder
from socialpose_plugin_lstm.grid_pooling import EMBEDDING_ARCHS, OWN_POSE, GridPooling, own_pose_of
from socialpose_plugin_lstm.recurrent import (
    OBJECTIVES,
    DisplacementHead,
    PooledEncoder,
    Teacher,
    decode_steps,
    known_displacements,
    counted_agents,
    encoder_prev,
    lstm_step,
    share_embedding,
    shared,
    recurrent_loss_weight,
    variety_l2_loss,
)

RECIPES = ("trajnetpp", "sgan_released")
NOISE_MIX = ("scene", "agent")

# Gupta et al.'s released configuration (agrimgupta92/sgan@691231e, scripts/run_traj.sh; README.md:59:
# the released models are SGAN-20V-20) for what the paper's §IV-D leaves open.
SGAN_RELEASED = {
    "noise_dim": 8,  # run_traj.sh:13
    "noise_mix": "scene",  # run_traj.sh:15 --noise_mix_type global: one noise vector a sequence
    "k_train": 20,  # README.md:59 (20V: the variety loss over 20 samples; run_traj.sh:31 has 10)
    "g_steps": 1,  # run_traj.sh:22
    "d_steps": 2,  # run_traj.sh:24
    "d_hidden": 64,  # run_traj.sh:7 --encoder_h_dim_d 64
    "context_mlp": 64,  # run_traj.sh:11 --mlp_dim 64 (the decoder context and the classifier)
    "g_clip": 1.5,  # run_traj.sh:30 --clipping_threshold_g 1.5 (the discriminator: 0, :75 of train.py)
    "objective": "all",  # every pedestrian of the sequence, no teacher forcing (train.py:412-435)
    "neighbours_within_m": None,  # every pedestrian of the sequence
}


def _positive(instance, attribute, value):
    if value < 1:
        raise ValueError(f"{attribute.name} must be at least 1, got {value}")


@attrs.frozen
class GANConfig:
    """A GAN's recipe (docs/backbones_lstm_gan.md). Sources: the paper's §IV-D, and
    vita-epfl/trajnetplusplusbaselines@99a6e9d trajnetbaselines/sgan/ for what it leaves open.

    embedding: 64, paper §IV-D (sgan/trainer.py:452; lstm/modules.py:16-22: 62 learned + 2 zero tags).
    hidden: 128, paper §IV-D (sgan/trainer.py:450; the discriminator's too, sgan.py:402, sgan/trainer.py:590-592).
    pool_dim: 256, paper §IV-D, doubled with pose (sgan/trainer.py:454).
    noise_dim: 16, sgan/trainer.py:506.
    noise_mix: "scene", one noise vector for every agent of a scene (sgan.py:214-215 draws one for
        the whole batch; per scene here, so a scene's noise does not depend on its batch); "agent":
        one per agent (Gupta's "ped").
    k: 20 samples at inference (ours: best-of-20, the published protocol's).
    k_train: 1 sample in the generator step, sgan/trainer.py:511 (its variety loss over k).
    adversarial_weight: 1.0, sgan/trainer.py:366-367 adds the adversarial loss unweighted.
    g_steps / d_steps: 1 and 1, sgan/trainer.py:492-495 (generator first, sgan/trainer.py:147-157).
    d_hidden: 128, the discriminator's LSTM (sgan/trainer.py:590-592: --hidden-dim).
    context_mlp: the released recipe's decoder-context MLP width (unused by "trajnetpp").
    g_clip: None, no gradient clipping in sgan/trainer.py:284-294.
    detach_pooled: False, the pooled hidden states keep their gradient (lstm/lstm.py:26).
    objective: "primary", the loss on the primary with the neighbours teacher-forced
        (sgan.py:375-385; lstm/loss.py:93-135 on the primary); "all": every agent, nobody forced.
    neighbours_within_m: 6.0, drop_distant's r (sgan/sgan.py:19-25; sgan/trainer.py:118, 216).
    """

    embedding: int = 64
    hidden: int = 128
    pool_dim: int = 256
    noise_dim: int = 16
    noise_mix: str = attrs.field(default="scene", validator=validators.in_(NOISE_MIX))
    k: int = attrs.field(default=20, validator=_positive)
    k_train: int = attrs.field(default=1, validator=_positive)
    adversarial_weight: float = 1.0
    g_steps: int = attrs.field(default=1, validator=_positive)
    d_steps: int = attrs.field(default=1, validator=_positive)
    d_hidden: int = 128
    context_mlp: int = 64
    g_clip: Optional[float] = None
    detach_pooled: bool = False
    objective: str = attrs.field(default="primary", validator=validators.in_(OBJECTIVES))
    neighbours_within_m: Optional[float] = 6.0

    def __attrs_post_init__(self):
        if not 0 < self.noise_dim < self.hidden:
            raise ValueError(f"noise_dim must lie between 0 and hidden ({self.hidden}), got {self.noise_dim}")


@attrs.frozen
class SocialGANConfig(GANConfig):
    """``GANConfig`` plus the Social-GAN pooling and the recipe.

    recipe: "trajnetpp" (default) or "sgan_released" (Gupta's released configuration,
        ``SGAN_RELEASED``: its values become this config's defaults; explicit values win). The
        released recipe's variety loss always covers every agent and picks one sample a scene.
    spatial_dim / vel_dim / mlp_dim: 32, 32, 128, Trajnet++'s ``HiddenStateMLPPooling``
        (non_gridbased_pooling.py:165; sgan/trainer.py:482-485, 566-568).
    pool_embedding / pool_mlp: 64 and 512, Gupta's ``PoolHiddenNet`` (sgan/models.py:170-200: the
        position embedding is the coordinate embedding, the pre-pool MLP's hidden layer 512).
    """

    recipe: str = attrs.field(default="trajnetpp", validator=validators.in_(RECIPES))
    spatial_dim: int = 32
    vel_dim: int = 32
    mlp_dim: int = 128
    pool_embedding: int = 64
    pool_mlp: int = 512


@attrs.frozen
class DirectionalGANConfig(GANConfig):
    """``GANConfig`` plus the directional grid (sgan/trainer.py:460-476, as the LSTMs' trainer)."""

    n: int = 12  # sgan/trainer.py:462
    cell_side: float = 0.6  # metres, sgan/trainer.py:460
    latent: int = 16  # pose channels of the directional grid with pose (sgan/trainer.py:474)
    embedding_arch: str = attrs.field(default="one_layer", validator=validators.in_(EMBEDDING_ARCHS))  # :466
    layer_dim: int = 1024
    # ours: where the agent's own pose enters, as the grid LSTMs' (GridLSTMConfig): its LSTM cells
    # ("input"), the grid embedding ("grid") or nowhere ("off")
    own_pose: str = attrs.field(default="input", converter=own_pose_of, validator=validators.in_(OWN_POSE))


def agent_noise(batch, shape: tuple, salt: int, per_agent: bool = True) -> torch.Tensor:
    """[A, *shape] standard normal noise from the scene's seed; ``per_agent``: each agent its own
    (seeded by its index in the scene), else one draw a scene shared by its agents."""
    seeds = batch.scene_seed if batch.scene_seed is not None else torch.zeros(batch.B, dtype=torch.int64, device=batch.device)
    seeds = seeds.to(batch.device)
    if not per_agent:
        z = scene_normal(seeds, shape, salt)
        return z[:, None].expand(-1, batch.N, *shape).reshape(batch.A, *shape)
    index = torch.arange(batch.N, dtype=torch.int64, device=batch.device)
    agents = seeds[:, None] * 1_000_003 + index[None]  # [B, N]
    return scene_normal(agents.reshape(-1), shape, salt)


def _noise_for(c: GANConfig):
    per_agent = c.noise_mix == "agent"
    return lambda batch, shape, salt: agent_noise(batch, shape, salt, per_agent)


class GANDecoder(nn.Module):
    """RecurrentFeatures -> Prediction with k modes (Trajnet++'s ``LSTMGenerator`` decoder).

    The first displacement comes from the encoder's last state before any noise (sgan.py:358-372:
    ``positions`` of the encoder loop, then ``adding_noise``), so it is the same for every sample;
    then h becomes ``[ReLU(Linear(h)) ⊕ z]`` (sgan.py:191-216), c stays, and the decoder cell runs.
    """

    def __init__(self, pooling, c: GANConfig, pooled: int, encoder=None, pose_input: int = 0):
        super().__init__()
        shared(self, "pooling", pooling)
        share_embedding(self, encoder, c.embedding)
        self.k, self.noise_dim, self.detach_pooled = c.k, c.noise_dim, c.detach_pooled
        self.noise = _noise_for(c)
        self.teacher_forcing = c.objective == "primary"
        self.mlp_decoder_context = nn.Sequential(nn.Linear(c.hidden, c.hidden - c.noise_dim), nn.ReLU())
        self.pose_input = pose_input  # the width of the own pose feature its cell reads (PooledDecoder's)
        self.lstm = nn.LSTMCell(c.embedding + pooled + pose_input, c.hidden)
        self.hidden2normal = DisplacementHead(c.hidden, gaussian=False)

    def forward(self, features, batch, pose, k: Optional[int] = None, salt: int = 0) -> Prediction:
        k = k or self.k
        b, n = batch.B, batch.N

        def samples(x):  # [A, k, ...] -> [B·k·N, ...]: k copies of every scene, scene-major
            return batch.unflat(x).transpose(1, 2).reshape(b * k * n, *x.shape[2:])

        def copies(x):  # [A, ...] -> [B·k·N, ...]
            return samples(x[:, None].expand(-1, k, *x.shape[1:]))

        head = self.hidden2normal
        first = head(features.final)
        start_prev = encoder_prev(features.per_step[:, -2], head, batch)
        z = self.noise(batch, (k, self.noise_dim), salt).to(features.final.dtype)
        context = self.mlp_decoder_context(features.final)[:, None].expand(-1, k, -1)
        state = {"h": samples(torch.cat([context, z], dim=-1))}
        cell = getattr(features, "cell", None)
        state["c"] = copies(torch.zeros_like(features.final) if cell is None else cell)
        valid = batch.agent_valid & batch.obs_valid[:, :, -1]
        present = valid[:, None].expand(-1, k, -1).reshape(b * k, n)
        p = None if pose is None else copies(pose.final)

        def step(pos, prev, now_present):
            state["h"], state["c"] = lstm_step(self.lstm, self.input_embedding, self.pooling, state["h"], state["c"],
                                               pos, prev, now_present, p, extra=p if self.pose_input else None,
                                               detach_pooled=self.detach_pooled)
            return state["h"]

        teacher = Teacher.neighbours(batch).repeat(copies) if self.training and self.teacher_forcing else None
        traj, _, _ = decode_steps(step, head, (copies(first[0]), None, None), copies(start_prev),
                                  copies(batch.flat(batch.last_obs)), present, batch.pred_len, teacher)
        traj = traj.reshape(b, k, n, batch.pred_len, 2).transpose(1, 2)  # [B, N, k, T, 2]
        return Prediction(traj=traj, mode_logits=traj.new_zeros(b, n, k), pred_valid=valid)


def _check_finite(loss, which: str, name: str, step: int):
    if not torch.isfinite(loss):
        from socialpose_core.engine.trainer import TrainingError

        raise TrainingError(f"the {which} loss of {name} became {loss.item()} at step {step}; "
                            "lower the learning rate or check the data")


@attrs.frozen
class _Valid:
    """What ``recurrent_loss_weight`` reads of a prediction: the agents it predicts."""

    pred_valid: torch.Tensor


def _bce(logits, target, weight):
    loss = F.binary_cross_entropy_with_logits(logits, torch.full_like(logits, float(target)), reduction="none")
    return (loss * weight).sum() / weight.sum().clamp_min(1.0)


def _label(step: int, phase: int) -> float:
    """The references' noisy "real" label, uniform in [0.7, 1.2) (Trajnet++ lstm/loss.py:191, 206;
    Gupta sgan/losses.py:32, 45), seeded by the step; the "fake" label is 0 (both multiply zeros by
    their uniform(0, 0.3))."""
    g = torch.Generator().manual_seed(step * 16 + phase)
    return 0.7 + 0.5 * torch.rand((), generator=g).item()


SGAN_BATCH = 32  # scripts/run_traj.sh:20


def scene_variety_loss(prediction, batch) -> torch.Tensor:
    """Gupta's variety loss (scripts/train.py:412-435): per scene, the sample whose summed squared
    displacement error over the scene's agents and steps is smallest, divided by the scene's
    (agent, step) count; summed over its 32 scenes (ours: 32 × the mean over scenes, the same at
    that batch size)."""
    last = batch.last_obs[:, :, None, None]
    traj = prediction.traj
    pred_disp = traj - torch.cat([last.expand(-1, -1, traj.shape[2], -1, -1), traj[:, :, :, :-1]], dim=3)
    true_disp = batch.fut_traj - torch.cat([batch.last_obs[:, :, None], batch.fut_traj[:, :, :-1]], dim=2)
    known = (known_displacements(batch) & counted_agents(prediction, batch, primary_only=False)[..., None]).float()
    err = ((pred_disp - true_disp[:, :, None]) ** 2).sum(-1)  # [B, N, K, T]
    per_scene = (err * known[:, :, None]).sum(dim=(1, 3))  # [B, K]
    counted = known.sum(dim=(1, 2))
    per_scene = per_scene.min(dim=-1).values / counted.clamp_min(1.0)
    return SGAN_BATCH * per_scene.sum() / (counted > 0).sum().clamp_min(1)


# Trajnet++'s SGAN trainer (sgan/trainer.py): Adam lr 1e-3 for both (:496-499) with weight decay
# 1e-4 (:600-601), StepLR every 10 epochs (:500-503, 602-603) by torch's default 0.1, 25 epochs
# (:402), batch 8 (:414), no clipping.
TRAJNETPP_GAN_SCHEDULE = TrainDefaults(lr=1e-3, lr_step=10, lr_gamma=0.1, batch_size=8, epochs=25,
                                       weight_decay=1e-4, grad_clip=None)


class GAN(Backbone):
    """The two GANs; subclasses build their pooling."""

    kind = "recurrent"
    capabilities = frozenset({"stochastic"})
    Config: ClassVar[type] = GANConfig
    smoke_config = {"embedding": 16, "hidden": 32, "pool_dim": 32, "noise_dim": 4, "k": 4, "k_train": 2, "d_hidden": 16}
    train_defaults = TRAJNETPP_GAN_SCHEDULE

    @property
    def released(self) -> bool:
        return getattr(self.config, "recipe", "trajnetpp") == "sgan_released"

    def traj_width(self) -> int:
        return self.config.hidden

    def pooling_width(self, with_pose: bool) -> int:
        return self.config.pool_dim * (2 if with_pose else 1)

    def build_pooling(self, widths):
        raise NotImplementedError

    def build_interaction_encoder(self, widths):
        return self.build_pooling(widths)

    def build_sequence_encoder(self, widths, interaction=None):
        c = self.config
        if self.released:
            return ReleasedEncoder(c.embedding, c.hidden)
        self._encoder = PooledEncoder(interaction, c.embedding, c.hidden, widths.pooling_out, detach_pooled=c.detach_pooled,
                                      pose_input=self.pose_input(widths))
        return self._encoder

    def pose_input(self, widths) -> int:
        """The width of the own pose feature the generator's LSTM cells read (``own_pose="input"``), else 0."""
        return widths.pose if getattr(self.config, "own_pose", None) == "input" else 0

    def build_discriminator(self, widths) -> nn.Module:
        c = self.config
        if self.released:
            return LocalDiscriminator(c.embedding, c.d_hidden, c.context_mlp)
        plain = attrs.evolve(widths, traj=c.d_hidden, pose=0, pooling_in=c.d_hidden, pooling_out=self.pooling_width(False))
        return PooledDiscriminator(self.build_pooling(plain), c.embedding, c.d_hidden, plain.pooling_out)

    def build_decoder(self, widths, interaction=None):
        c = self.config
        if self.released:
            decoder = ReleasedDecoder(interaction, c, widths.pooling_out, _noise_for(c))
        else:
            decoder = GANDecoder(interaction, c, widths.pooling_out, self.__dict__.pop("_encoder", None),
                                 pose_input=self.pose_input(widths))
        decoder.discriminator = self.build_discriminator(widths)
        return decoder

    def neighbour_rule(self) -> NeighbourRule:
        return NeighbourRule(within_m=self.config.neighbours_within_m)

    def loss_weight(self, prediction, batch):
        """The variety loss's normaliser (Trajnet++'s: counted agents with a known displacement; the
        discriminator's weight counts the same primaries); before ``training_step`` (prediction
        None) the agents the generator predicts, those seen at the last observed step."""
        if self.released:
            return super().loss_weight(prediction, batch)
        if prediction is None:
            prediction = _Valid(batch.agent_valid & batch.obs_valid[:, :, -1])
        return recurrent_loss_weight(prediction, batch, self.config.objective == "primary")

    def loss(self, prediction, batch):
        """The variety loss (what the generator minimises besides the adversarial term)."""
        if self.released:
            return scene_variety_loss(prediction, batch)
        return variety_l2_loss(prediction, batch, primary_only=self.config.objective == "primary")

    @staticmethod
    def _discriminator(model) -> nn.Module:
        disc = getattr(getattr(model, "decoder", None), "discriminator", None)
        if disc is None:
            raise TypeError(f"{model.backbone.name}: the model's decoder has no discriminator (was the decoder replaced by a plugin?)")
        return disc

    def configure_optimizers(self, model, lr: float, weight_decay: float):
        """[generator optimiser (everything but the discriminator), discriminator optimiser]."""
        d_params = [p for p in self._discriminator(model).parameters() if p.requires_grad]
        ids = {id(p) for p in d_params}
        g_params = [p for p in model.parameters() if p.requires_grad and id(p) not in ids]
        return [Adam(g_params, lr=lr, weight_decay=weight_decay),
                Adam(d_params, lr=lr, weight_decay=weight_decay)]

    def phases(self) -> list[str]:
        """The steps one ``training_step`` takes on its batch, in the recipe's order: Trajnet++
        steps the generator first (sgan/trainer.py:147-157), Gupta the discriminator (train.py:239-257)."""
        c = self.config
        g, d = ["g"] * c.g_steps, ["d"] * c.d_steps
        return d + g if self.released else g + d

    def _scored(self, pred, batch) -> torch.Tensor:
        """[B, N] float: the trajectories the discriminator's loss weighs (the primary alone for Trajnet++'s)."""
        scored = pred.pred_valid & batch.agent_valid & batch.fut_valid.any(-1)
        if not self.released:
            scored = scored & (torch.arange(batch.N, device=scored.device) == 0)
        return scored.float()

    def _scores(self, disc, batch, futures):
        """Logits [B, S, N] (Trajnet++'s: the primary's at index 0, zeros elsewhere)."""
        logits = disc(batch, futures)
        if logits.ndim == 2:  # primary only
            full = logits.new_zeros(*logits.shape, batch.N)
            full[..., 0] = logits
            return full
        return logits

    def training_step(self, model, batch, optimizers, step: int):
        g_opt, d_opt = optimizers
        disc = self._discriminator(model)
        c = self.config
        model.train()
        batch = model.select_neighbours(batch).batch  # the neighbour rule, as the model's forward applies it
        logs = {}
        for phase, kind in enumerate(self.phases()):
            salt = step * 16 + phase + 1
            pose = model.encode_pose(batch)
            if kind == "d":
                with torch.no_grad():
                    pred = model.decoder(model.sequence_encoder(batch, pose), batch, pose, k=1, salt=salt)
                weight = self._scored(pred, batch)[:, None]
                logits = self._scores(disc, batch, torch.stack([batch.fut_traj, pred.traj[:, :, 0]], dim=1))
                d_loss = _bce(logits[:, :1], _label(step, phase), weight) + _bce(logits[:, 1:], 0.0, weight)
                logs["discriminator"] = self._optimise(d_opt, d_loss, "discriminator", step)
                continue
            pred = model.decoder(model.sequence_encoder(batch, pose), batch, pose, k=c.k_train, salt=salt)
            variety = self.loss(pred, batch)
            weight = self._scored(pred, batch)[:, None]
            fake = pred.traj[:, :, -1][:, None]  # the last sample, as both references score
            adversarial = _bce(self._scores(disc, batch, fake), _label(step, phase), weight)
            g_loss = variety + c.adversarial_weight * adversarial
            logs["loss"] = self._optimise(g_opt, g_loss, "generator", step, clip=c.g_clip)
            logs.update(variety=variety.item(), adversarial=adversarial.item())
        return logs

    def _optimise(self, optimiser, loss, which: str, step: int, clip: Optional[float] = None) -> float:
        """One step of ``optimiser`` on ``loss`` (the discriminator's or the generator's), its
        gradient clipped to ``clip`` when given; a non-finite loss is a TrainingError."""
        _check_finite(loss, which, self.name, step)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        if clip:
            nn.utils.clip_grad_norm_([p for g in optimiser.param_groups for p in g["params"]], clip)
        optimiser.step()
        return loss.item()


class SocialGAN(GAN):
    name = "social_gan"
    Config = SocialGANConfig
    smoke_config = {**GAN.smoke_config, "pool_embedding": 8, "pool_mlp": 32, "spatial_dim": 8, "vel_dim": 8,
                    "mlp_dim": 32, "context_mlp": 16}
    description = "GAN: LSTM generator with Social-GAN max-pooling every step, noise, pooled LSTM discriminator (Trajnet++)"
    recipes: ClassVar[dict] = {"trajnetpp": {}, "sgan_released": SGAN_RELEASED}

    def __init__(self, config=None, **overrides):
        if config is None:
            overrides = {**self.recipes[overrides.get("recipe", "trajnetpp")], **overrides}
        super().__init__(config, **overrides)

    @classmethod
    def from_dict(cls, values: dict, smoke: bool = False) -> "SocialGAN":
        values = dict(values or {})
        recipe = values.get("recipe", "trajnetpp")
        if recipe not in cls.recipes:
            raise ValueError(f"backbone {cls.name}: recipe must be one of {', '.join(cls.recipes)}, got {recipe!r}")
        return super().from_dict({**cls.recipes[recipe], **values}, smoke)

    def build_pooling(self, widths):
        c = self.config
        if self.released:
            return PoolHiddenNet(widths.pooling_in, widths.pooling_out, embedding=c.pool_embedding, mlp=c.pool_mlp)
        return HiddenStateMLPPooling(widths.pooling_in, widths.pooling_out, mlp_dim=c.mlp_dim,
                                     spatial_dim=c.spatial_dim, vel_dim=c.vel_dim)


class DirectionalGAN(GAN):
    name = "directional_gan"
    Config = DirectionalGANConfig
    smoke_config = {**GAN.smoke_config, "latent": 8, "layer_dim": 64}
    description = "GAN: LSTM generator with directional grid pooling every step, noise, pooled LSTM discriminator (Trajnet++)"

    def build_pooling(self, widths):
        c = self.config
        return GridPooling("directional", widths.traj, widths.pose, widths.pooling_out, n=c.n, cell_side=c.cell_side,
                           latent=c.latent, embedding_arch=c.embedding_arch, layer_dim=c.layer_dim,
                           own_pose=c.own_pose == "grid")
