"""Social-GAN's pooling module (Gupta et al. 2018, ``PoolHiddenNet``), vectorised over a batch.

For agent i, every agent j of the same scene (i itself included, as in the original) gives
MLP([Linear(pos_j − pos_i) ⊕ s_j]) with s_j = [h_j ⊕ p_j]; the pooled vector is the element-wise
max over j. The first MLP layer acts on a concatenation, so it splits exactly into a part on the
relative-position embedding and a part on the states, computed once per agent and gathered: the
concatenation is never built. Absent agents (padding, not observed at the step) are left out of
the max; the MLP ends in a ReLU, so an agent with no pair pools to 0.

The MLP runs only on the pairs of agents present at the step (``sparse``), gathered by index and
max-reduced by scatter: padding makes a batch's dense [B, N, N] grid of pairs 2–3 times larger
than its real pairs. ``sparse = False`` is the plain dense reference the tests and
benchmarks/speed.py compare against.
"""

from __future__ import annotations

import torch
from torch import nn


class PoolHiddenNet(nn.Module):
    """``forward(states, pos, vel, present) -> [B, N, out_dim]`` (same step interface as GridPooling)."""

    sparse = True

    def __init__(self, state_dim: int, out_dim: int, embedding: int = 64, mlp: int = 512):
        super().__init__()
        self.out_dim = out_dim
        self.spatial = nn.Linear(2, embedding)  # the relative position's embedding (no activation, as Gupta)
        self.pre_rel = nn.Linear(embedding, mlp)  # first MLP layer, relative-position columns
        self.pre_state = nn.Linear(state_dim, mlp, bias=False)  # first MLP layer, state columns
        self.post = nn.Linear(mlp, out_dim)

    def pair_features(self, states, pos):
        """[B, N(i), N(j), out_dim] before the max, for every pair of the padded grid."""
        rel = pos[:, None, :, :] - pos[:, :, None, :]  # [B, i, j, 2]: j relative to i
        x = torch.relu(self.pre_rel(self.spatial(rel)) + self.pre_state(states)[:, None, :, :])
        return torch.relu(self.post(x))

    def forward(self, states, pos, vel, present):
        if not self.sparse:
            x = self.pair_features(states, pos)
            ok = present[:, :, None] & present[:, None, :]
            return x.masked_fill(~ok[..., None], 0.0).amax(dim=2)
        b, n = present.shape
        scene, i, j = (present[:, :, None] & present[:, None, :]).nonzero(as_tuple=True)  # the real pairs
        row_i, row_j = scene * n + i, scene * n + j
        flat_pos = pos.reshape(b * n, 2)
        rel = flat_pos[row_j] - flat_pos[row_i]
        x = torch.relu(self.pre_rel(self.spatial(rel)) + self.pre_state(states.reshape(b * n, -1))[row_j])
        y = torch.relu(self.post(x))  # [pairs, out_dim]
        out = y.new_zeros(b * n, self.out_dim)
        out = out.scatter_reduce(0, row_i[:, None].expand_as(y), y, reduce="amax", include_self=True)
        return out.view(b, n, self.out_dim)


class HiddenStateMLPPooling(nn.Module):
    """Trajnet++'s Social-GAN pooling (``HiddenStateMLPPooling``, trajnetbaselines/lstm/
    non_gridbased_pooling.py:150-230, vita-epfl/trajnetplusplusbaselines@99a6e9d), vectorised.

    For agent i and every agent j of its scene (i included, as the reference): ``[ReLU(Linear(pos_j
    − pos_i)) ⊕ ReLU(Linear(s_j)) ⊕ ReLU(Linear(4·(v_j − v_i)))]`` (32 + 64 + 32 = ``mlp_dim`` 128,
    s_j = [h_j ⊕ p_j]), max over j, then Linear(128 → ``out_dim``) with no activation.

    The max of a concatenation is the concatenation of the maxes, so the state part (which does
    not depend on i) is max-reduced once per scene and only the two pair parts are built per pair;
    absent agents are left out (every part ends in a ReLU, so a 0 in their place never wins the
    max, which is how the reference's -100 fill behaves). ``dense_forward`` builds the reference's
    [B, N, N, 128] tensor; tests/test_gan_recipes.py checks the two agree.
    """

    def __init__(self, state_dim: int, out_dim: int, mlp_dim: int = 128, spatial_dim: int = 32, vel_dim: int = 32):
        super().__init__()
        self.out_dim = out_dim
        self.spatial_embedding = nn.Sequential(nn.Linear(2, spatial_dim), nn.ReLU())
        self.hidden_embedding = nn.Sequential(nn.Linear(state_dim, mlp_dim - spatial_dim - vel_dim), nn.ReLU())
        self.vel_embedding = nn.Sequential(nn.Linear(2, vel_dim), nn.ReLU())
        self.out_projection = nn.Linear(mlp_dim, out_dim)

    def _pairs(self, pos, vel):
        rel = pos[:, None, :, :] - pos[:, :, None, :]  # [B, i, j, 2]: j relative to i
        rel_vel = vel[:, None, :, :] - vel[:, :, None, :]
        return self.spatial_embedding(rel), self.vel_embedding(rel_vel * 4)

    def forward(self, states, pos, vel, present):
        ok = (present[:, :, None] & present[:, None, :])[..., None]  # [B, i, j, 1]
        spatial, velocity = self._pairs(pos, vel)
        hidden = self.hidden_embedding(states) * present[..., None]  # [B, j, d]
        pooled = torch.cat([
            (spatial * ok).amax(dim=2),
            hidden.amax(dim=1, keepdim=True).expand(-1, pos.shape[1], -1) * present[..., None],
            (velocity * ok).amax(dim=2),
        ], dim=-1)
        return self.out_projection(pooled)

    def dense_forward(self, states, pos, vel, present):
        """The reference's layout: the [B, N, N, mlp_dim] pair tensor, then the max over j."""
        ok = (present[:, :, None] & present[:, None, :])[..., None]
        spatial, velocity = self._pairs(pos, vel)
        hidden = self.hidden_embedding(states)[:, None].expand(-1, pos.shape[1], -1, -1)
        pairs = torch.cat([spatial, hidden, velocity], dim=-1) * ok
        return self.out_projection(pairs.amax(dim=2))
