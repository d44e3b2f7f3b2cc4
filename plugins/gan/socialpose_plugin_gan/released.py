"""Gupta et al.'s released Social-GAN generator (``recipe="sgan_released"``), at the paper's widths.

agrimgupta92/sgan@691231e, sgan/models.py ``TrajectoryGenerator`` (354-546) as scripts/run_traj.sh
runs it (``--pool_every_timestep 0``): an encoder LSTM over the embedded observed displacements
(``Encoder``, 28-70: Linear embedding without activation, no input scale), the ``PoolHiddenNet``
pooling once, over the final hidden states at the last observed positions (510-515), an MLP from
``[h ⊕ pooled]`` to ``hidden − noise_dim`` (437-446), the noise (one vector a scene with
``noise_mix_type global``), a decoder whose cell state starts at zero (529-531) and reads the
embedded displacement it predicted last (starting from the last observed one, 134-161), no
pooling while decoding. Its cost is about an LSTM's: one pooling per prediction.

Pose on: the pooling reads ``[h ⊕ p]`` (p the last observed pose feature) once, 512 wide, and every
agent's max includes itself, so the agent's own pose reaches its prediction too.
"""

from __future__ import annotations

import torch
from torch import nn

from socialpose_core.features import Prediction
from socialpose_plugin_lstm.recurrent import RecurrentFeatures, shared


class ReleasedEncoder(nn.Module):
    """Observed displacements -> RecurrentFeatures (``Encoder``, models.py:28-70)."""

    def __init__(self, embedding: int, hidden: int):
        super().__init__()
        self.spatial_embedding = nn.Linear(2, embedding)
        self.encoder = nn.LSTM(embedding, hidden, batch_first=True)

    def forward(self, batch, pose):
        out, (h, c) = self.encoder(self.spatial_embedding(batch.flat(batch.obs_vel)))
        return RecurrentFeatures(per_step=out, mask=batch.flat(batch.obs_valid), final=h[-1], cell=c[-1])


class ReleasedDecoder(nn.Module):
    """RecurrentFeatures -> Prediction with k modes (``TrajectoryGenerator.forward`` and ``Decoder``)."""

    def __init__(self, pooling, c, pooled: int, noise):
        super().__init__()
        shared(self, "pooling", pooling)
        self.k, self.noise_dim, self.noise = c.k, c.noise_dim, noise
        self.mlp_decoder_context = nn.Sequential(
            nn.Linear(c.hidden + pooled, c.context_mlp), nn.ReLU(), nn.Linear(c.context_mlp, c.hidden - c.noise_dim), nn.ReLU())
        self.spatial_embedding = nn.Linear(2, c.embedding)
        self.decoder = nn.LSTMCell(c.embedding, c.hidden)
        self.hidden2pos = nn.Linear(c.hidden, 2)

    def forward(self, features, batch, pose, k=None, salt: int = 0) -> Prediction:
        k = k or self.k
        b, n = batch.B, batch.N
        valid = batch.agent_valid & batch.obs_valid[:, :, -1]
        states = features.final if pose is None else torch.cat([features.final, pose.final], dim=-1)
        pooled = self.pooling(batch.unflat(states), batch.last_obs, batch.obs_vel[:, :, -1], valid)
        context = self.mlp_decoder_context(torch.cat([features.final, batch.flat(pooled)], dim=-1))  # [A, hidden - noise]
        z = self.noise(batch, (k, self.noise_dim), salt).to(context.dtype)  # [A, k, noise]
        h = torch.cat([context[:, None].expand(-1, k, -1), z], dim=-1).reshape(-1, context.shape[1] + self.noise_dim)
        c = torch.zeros_like(h)
        rel = batch.flat(batch.obs_vel[:, :, -1])[:, None].expand(-1, k, -1).reshape(-1, 2)
        pos = batch.flat(batch.last_obs)[:, None].expand(-1, k, -1).reshape(-1, 2)
        steps = []
        for _ in range(batch.pred_len):
            h, c = self.decoder(self.spatial_embedding(rel), (h, c))
            rel = self.hidden2pos(h)
            pos = pos + rel
            steps.append(pos)
        traj = torch.stack(steps, dim=1).reshape(b, n, k, batch.pred_len, 2)
        return Prediction(traj=traj, mode_logits=traj.new_zeros(b, n, k), pred_valid=valid)
