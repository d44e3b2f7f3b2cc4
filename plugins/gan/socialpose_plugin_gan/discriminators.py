"""The GANs' discriminators: Trajnet++'s (pooled, scores the primary) and Gupta et al.'s (local).

Both read the observed trajectory followed by a future (the true one or a generated sample) and
give one logit per scored trajectory. ``futures`` is [B, S, N, T_pred, 2]: S futures per scene
(the truth and the samples scored together), in the batch's normalised frame.

Deliberate difference: both references build the classifier with a ``make_mlp`` that puts the
activation after every layer, the last one included (trajnetbaselines/sgan/sgan.py:34-44, 443-446;
agrimgupta92/sgan sgan/models.py:5-17, 572-577), so their logit is ReLU'd: never below 0 (the
discriminator can never call a trajectory fake with probability above 1/2), and once the last
pre-activation is negative for every input no gradient reaches the discriminator again. Ours
ends in the plain Linear: the logit the BCE loss is meant to read.
"""

from __future__ import annotations

import torch
from torch import nn

from socialpose_plugin_lstm.recurrent import InputEmbedding, lstm_step


def _sequences(batch, futures):
    """Observed ⊕ future positions [B·S, N, T, 2] and where they are known [B·S, N, T]."""
    b, s = futures.shape[:2]
    obs = batch.obs_traj[:, None].expand(-1, s, -1, -1, -1)
    pos = torch.cat([obs, futures], dim=3).reshape(b * s, *futures.shape[2:3], -1, 2)
    valid = torch.cat([batch.obs_valid, batch.fut_valid], dim=2) & batch.agent_valid[..., None]
    return pos, valid[:, None].expand(-1, s, -1, -1).reshape(b * s, *valid.shape[1:])


class PooledDiscriminator(nn.Module):
    """Trajnet++'s ``LSTMDiscriminator`` (sgan/sgan.py:401-576): a pooled LSTM over every agent of
    the scene, observed then future, with its own copy of the generator's pooling (sgan/trainer.py:590-592:
    ``copy.deepcopy(pool)``, here built fresh without pose), scoring the primary's final hidden
    state through 128 → 64 → 32 → 1 (sgan.py:443; ReLU between the layers). -> logits [B, S]."""

    def __init__(self, pooling: nn.Module, embedding: int, hidden: int, pooled: int):
        super().__init__()
        self.hidden = hidden
        self.pool = pooling
        self.input_embedding = InputEmbedding(embedding)
        self.encoder = nn.LSTMCell(embedding + pooled, hidden)
        self.real_classifier = nn.Sequential(
            nn.Linear(hidden, hidden // 2), nn.ReLU(), nn.Linear(hidden // 2, hidden // 4), nn.ReLU(),
            nn.Linear(hidden // 4, 1))

    def forward(self, batch, futures):
        b, s, n = futures.shape[:3]
        pos, valid = _sequences(batch, futures)  # [B·S, N, T, 2]
        h = pos.new_zeros(b * s * n, self.hidden)
        c = torch.zeros_like(h)
        flat = lambda x: x.reshape(b * s * n, 2)  # noqa: E731
        for t in range(1, pos.shape[2]):
            present = valid[:, :, t] & valid[:, :, t - 1]
            h, c = lstm_step(self.encoder, self.input_embedding, self.pool, h, c, flat(pos[:, :, t]),
                             flat(pos[:, :, t - 1]), present)
        primary = h.reshape(b, s, n, -1)[:, :, 0]
        return self.real_classifier(primary).squeeze(-1)


class LocalDiscriminator(nn.Module):
    """Gupta et al.'s ``TrajectoryDiscriminator`` with ``d_type='local'`` (sgan/models.py:549-610):
    each trajectory on its own, an LSTM over the embedded displacements (Linear, no activation,
    models.py:46) of the observed and future steps, its final state through
    Linear(hidden → mlp), ReLU, Linear(mlp → 1). -> logits [B, S, N]."""

    def __init__(self, embedding: int, hidden: int, mlp: int):
        super().__init__()
        self.spatial_embedding = nn.Linear(2, embedding)
        self.encoder = nn.LSTM(embedding, hidden, batch_first=True)
        self.real_classifier = nn.Sequential(nn.Linear(hidden, mlp), nn.ReLU(), nn.Linear(mlp, 1))

    def forward(self, batch, futures):
        b, s, n = futures.shape[:3]
        pos, valid = _sequences(batch, futures)
        rel = pos[:, :, 1:] - pos[:, :, :-1]
        known = (valid[:, :, 1:] & valid[:, :, :-1])[..., None]
        rel = torch.cat([torch.zeros_like(rel[:, :, :1]), torch.where(known, rel, torch.zeros_like(rel))], dim=2)
        _, (h, _) = self.encoder(self.spatial_embedding(rel.reshape(b * s * n, -1, 2)))
        return self.real_classifier(h[-1]).reshape(b, s, n)
