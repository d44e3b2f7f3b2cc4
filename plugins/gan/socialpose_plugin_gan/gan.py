"""Social-GAN and Directional-GAN (Gupta et al. 2018; Trajnet++), paper §IV-C/§IV-D.

Generator: the pooled LSTM encoder of socialpose-plugin-lstm; between encoder and decoder the
hidden state becomes [ReLU(Linear(h)) ⊕ z] with z noise of ``noise_dim`` per agent and sample,
drawn from the scene's seed (``scene_normal``: a scene gets the same noise alone or in a batch;
the salt is the training step while training and fixed at evaluation); the pooled LSTM decoder then
rolls each of the k samples out (the k samples are k copies of every scene, decoded at once), and
they become the K modes of the Prediction with equal mode logits. Pooling: Social-GAN's max-pooling
module over relative positions and states (``social_gan``), or Trajnet++'s directional grid
(``directional_gan``); either reads ``[h ⊕ p]`` at every step.

Discriminator: an LSTM over the observed and the (real or predicted) future displacements of
every agent, then an MLP to one logit. It is a submodule of the decoder, so it is saved with the
model; ``training_step`` takes the discriminator step and the generator step (adversarial loss
plus the variety loss, the best of ``k_train`` samples' L2) with two optimisers.
"""

from __future__ import annotations

from typing import ClassVar, Optional

import attrs
import torch
import torch.nn.functional as F
from attrs import validators
from torch import nn

from socialpose_core.backbone import Backbone, TrainDefaults
from socialpose_core.features import Prediction
from socialpose_core.losses import best_of_k_loss
from socialpose_core.modules import scene_normal
from socialpose_plugin_gan.pool_hidden import PoolHiddenNet
from socialpose_plugin_lstm.grid_pooling import EMBEDDING_ARCHS, GridPooling
from socialpose_plugin_lstm.recurrent import (
    OBJECTIVES,
    DisplacementHead,
    PooledEncoder,
    Teacher,
    decode_steps,
    encoder_prev,
    lstm_step,
    share_embedding,
    shared,
)


def _positive(instance, attribute, value):
    if value < 1:
        raise ValueError(f"{attribute.name} must be at least 1, got {value}")


@attrs.frozen
class GANConfig:
    embedding: int = 64  # paper §IV-D
    hidden: int = 128  # paper §IV-D
    pool_dim: int = 256  # paper §IV-D; doubled with pose
    noise_dim: int = 8  # Gupta et al. / Trajnet++
    k: int = attrs.field(default=20, validator=_positive)  # samples at inference (best-of-20)
    k_train: int = attrs.field(default=3, validator=_positive)  # samples of the variety loss (Trajnet++ reference)
    adversarial_weight: float = 1.0
    d_hidden: int = 128  # the discriminator's LSTM
    detach_pooled: bool = False  # Trajnet++'s generator pools the hidden states with their gradient
    objective: str = attrs.field(default="primary", validator=validators.in_(OBJECTIVES))

    def __attrs_post_init__(self):
        if not 0 < self.noise_dim < self.hidden:
            raise ValueError(f"noise_dim must lie between 0 and hidden ({self.hidden}), got {self.noise_dim}")


@attrs.frozen
class SocialGANConfig(GANConfig):
    pool_embedding: int = 64  # Gupta: the relative position's embedding
    pool_mlp: int = 512  # Gupta: the pooling MLP's hidden layer


@attrs.frozen
class DirectionalGANConfig(GANConfig):
    n: int = 12  # Trajnet++ trainer default
    cell_side: float = 0.6  # metres
    latent: int = 16  # pose channels of the directional grid with pose
    embedding_arch: str = attrs.field(default="one_layer", validator=validators.in_(EMBEDDING_ARCHS))
    layer_dim: int = 1024
    own_pose: bool = True


def agent_noise(batch, shape: tuple, salt: int) -> torch.Tensor:
    """[A, *shape] standard normal noise, per agent from its scene's seed and its index in the scene."""
    seeds = batch.scene_seed if batch.scene_seed is not None else torch.zeros(batch.B, dtype=torch.int64)
    index = torch.arange(batch.N, dtype=torch.int64, device=batch.device)
    agents = seeds.to(batch.device)[:, None] * 1_000_003 + index[None]  # [B, N]
    return scene_normal(agents.reshape(-1), shape, salt)


class TrajectoryDiscriminator(nn.Module):
    """Observed + future displacements of each agent -> one logit per agent and sample [B, N, K].

    The LSTM reads the observed displacements once per agent and continues from that state over
    each sample's future, so scoring K samples (or the truth and the samples at once) costs one
    observed prefix, not K."""

    def __init__(self, embedding: int, hidden: int, scale: float = 4.0):
        super().__init__()
        self.scale = scale
        self.embed = nn.Sequential(nn.Linear(2, embedding), nn.ReLU())
        self.lstm = nn.LSTM(embedding, hidden, batch_first=True)
        self.classifier = nn.Sequential(nn.Linear(hidden, hidden // 2), nn.ReLU(), nn.Linear(hidden // 2, 1))

    def _embed(self, seq, mask):
        return self.embed(seq * self.scale) * mask[..., None]

    def forward(self, batch, future: torch.Tensor, agents: Optional[torch.Tensor] = None) -> torch.Tensor:
        """``agents`` [B, N] bool: score only these (the rest get logit 0); None: every agent."""
        b, n, k = future.shape[:3]
        last = batch.last_obs[:, :, None, None].expand(-1, -1, k, -1, -1)
        disp = future - torch.cat([last, future[:, :, :, :-1]], dim=3)  # [B, N, K, T_pred, 2]
        prev_ok = torch.cat([batch.obs_valid[:, :, -1:], batch.fut_valid[:, :, :-1]], dim=2)
        fut_mask = (batch.fut_valid & prev_ok)[:, :, None].expand(-1, -1, k, -1)
        obs, obs_mask = batch.obs_vel.reshape(b * n, -1, 2), batch.obs_valid.reshape(b * n, -1)
        disp, fut_mask = disp.reshape(b * n, k, -1, 2), fut_mask.reshape(b * n, k, -1)
        rows = None if agents is None else agents.reshape(-1).nonzero().squeeze(1)  # padding costs nothing
        if rows is not None:
            obs, obs_mask, disp, fut_mask = obs[rows], obs_mask[rows], disp[rows], fut_mask[rows]
        _, (h, c) = self.lstm(self._embed(obs, obs_mask))  # [1, R, H] each
        h, c = (s[:, :, None].expand(-1, -1, k, -1).reshape(1, -1, s.shape[-1]).contiguous() for s in (h, c))
        x = self._embed(disp, fut_mask)
        out, _ = self.lstm(x.reshape(-1, x.shape[2], x.shape[3]), (h, c))
        logits = self.classifier(out[:, -1]).reshape(-1, k)
        if rows is None:
            return logits.reshape(b, n, k)
        return logits.new_zeros(b * n, k).index_copy(0, rows, logits).reshape(b, n, k)


class GANDecoder(nn.Module):
    """RecurrentFeatures -> Prediction with k modes (Trajnet++'s ``LSTMGenerator`` decoder); holds the discriminator.

    The first displacement comes from the encoder's last state before any noise (sgan.py:358-372:
    ``positions`` of the encoder loop, then ``adding_noise``), so it is the same for every sample;
    then h becomes ``[ReLU(Linear(h)) ⊕ z]`` (sgan.py:191-216), c stays, and the decoder cell runs.
    """

    def __init__(self, pooling, c: GANConfig, pooled: int, encoder=None):
        super().__init__()
        shared(self, "pooling", pooling)
        share_embedding(self, encoder, c.embedding)
        self.k, self.noise_dim, self.detach_pooled = c.k, c.noise_dim, c.detach_pooled
        self.teacher_forcing = c.objective == "primary"
        self.mlp_decoder_context = nn.Sequential(nn.Linear(c.hidden, c.hidden - c.noise_dim), nn.ReLU())
        self.lstm = nn.LSTMCell(c.embedding + pooled, c.hidden)
        self.hidden2normal = DisplacementHead(c.hidden, gaussian=False)
        self.discriminator = TrajectoryDiscriminator(c.embedding, c.d_hidden)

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
        z = agent_noise(batch, (k, self.noise_dim), salt).to(features.final.dtype)
        state = {"h": samples(torch.cat([self.mlp_decoder_context(features.final)[:, None].expand(-1, k, -1), z], dim=-1))}
        cell = getattr(features, "cell", None)
        state["c"] = copies(torch.zeros_like(features.final) if cell is None else cell)
        valid = batch.agent_valid & batch.obs_valid[:, :, -1]
        present = valid[:, None].expand(-1, k, -1).reshape(b * k, n)
        p = None if pose is None else copies(pose.final)

        def step(pos, prev, now_present):
            state["h"], state["c"] = lstm_step(self.lstm, self.input_embedding, self.pooling, state["h"], state["c"],
                                               pos, prev, now_present, p, detach_pooled=self.detach_pooled)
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


def _bce(logits, target: float, weight):
    loss = F.binary_cross_entropy_with_logits(logits, torch.full_like(logits, target), reduction="none")
    return (loss * weight).sum() / weight.sum().clamp_min(1.0)


class GAN(Backbone):
    """The two GANs; subclasses build their pooling."""

    kind = "recurrent"
    capabilities = frozenset({"stochastic"})
    Config: ClassVar[type] = GANConfig
    smoke_config = {"embedding": 16, "hidden": 32, "pool_dim": 32, "noise_dim": 4, "k": 4, "k_train": 2, "d_hidden": 16}
    train_defaults = TrainDefaults(lr=1e-3, lr_step=10, lr_gamma=0.5, batch_size=32, epochs=25)

    def traj_width(self) -> int:
        return self.config.hidden

    def pooling_width(self, with_pose: bool) -> int:
        return self.config.pool_dim * (2 if with_pose else 1)

    def build_sequence_encoder(self, widths, interaction=None):
        c = self.config
        self._encoder = PooledEncoder(interaction, c.embedding, c.hidden, widths.pooling_out, detach_pooled=c.detach_pooled)
        return self._encoder

    def build_decoder(self, widths, interaction=None):
        return GANDecoder(interaction, self.config, widths.pooling_out, self.__dict__.pop("_encoder", None))

    def loss(self, prediction, batch):
        """The variety loss (what the generator minimises besides the adversarial term)."""
        return best_of_k_loss(prediction, batch)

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
        return [torch.optim.Adam(g_params, lr=lr, weight_decay=weight_decay),
                torch.optim.Adam(d_params, lr=lr, weight_decay=weight_decay)]

    def training_step(self, model, batch, optimizers, step: int):
        g_opt, d_opt = optimizers
        disc = self._discriminator(model)
        clip = self.train_defaults.grad_clip
        model.train()
        pose = model.encode_pose(batch)
        pred = model.decoder(model.sequence_encoder(batch, pose), batch, pose, k=self.config.k_train, salt=step + 1)
        scored = pred.pred_valid & batch.agent_valid & batch.fut_valid.any(-1)  # [B, N]
        weight = scored.float()[..., None]

        # discriminator: real futures -> 1, generated ones -> 0 (scored in one call: one observed prefix)
        logits = disc(batch, torch.cat([batch.fut_traj[:, :, None], pred.traj.detach()], dim=2), scored)
        d_loss = _bce(logits[..., :1], 1.0, weight) + _bce(logits[..., 1:], 0.0, weight)
        _check_finite(d_loss, "discriminator", self.name, step)
        d_opt.zero_grad(set_to_none=True)
        d_loss.backward()
        if clip:
            nn.utils.clip_grad_norm_([p for g in d_opt.param_groups for p in g["params"]], clip)
        d_opt.step()

        # generator: fool the (updated) discriminator, and the best of k_train samples near the truth
        variety = best_of_k_loss(pred, batch)
        adversarial = _bce(disc(batch, pred.traj, scored), 1.0, weight)
        g_loss = variety + self.config.adversarial_weight * adversarial
        _check_finite(g_loss, "generator", self.name, step)
        g_opt.zero_grad(set_to_none=True)
        g_loss.backward()
        if clip:
            nn.utils.clip_grad_norm_([p for g in g_opt.param_groups for p in g["params"]], clip)
        g_opt.step()
        return {"loss": g_loss.item(), "variety": variety.item(), "adversarial": adversarial.item(),
                "discriminator": d_loss.item()}


class SocialGAN(GAN):
    name = "social_gan"
    Config = SocialGANConfig
    smoke_config = {**GAN.smoke_config, "pool_embedding": 8, "pool_mlp": 32}
    description = "GAN: LSTM generator with Social-GAN max-pooling every step, noise, LSTM discriminator (Gupta et al.)"

    def build_interaction_encoder(self, widths):
        c = self.config
        return PoolHiddenNet(widths.pooling_in, widths.pooling_out, embedding=c.pool_embedding, mlp=c.pool_mlp)


class DirectionalGAN(GAN):
    name = "directional_gan"
    Config = DirectionalGANConfig
    smoke_config = {**GAN.smoke_config, "latent": 8, "layer_dim": 64}
    description = "GAN: LSTM generator with directional grid pooling every step, noise, LSTM discriminator (Trajnet++)"

    def build_interaction_encoder(self, widths):
        c = self.config
        return GridPooling("directional", widths.traj, widths.pose, widths.pooling_out, n=c.n, cell_side=c.cell_side,
                           latent=c.latent, embedding_arch=c.embedding_arch, layer_dim=c.layer_dim, own_pose=c.own_pose)
