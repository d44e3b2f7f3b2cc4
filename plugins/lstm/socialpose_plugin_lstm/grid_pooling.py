"""Grid-based pooling (Trajnet++): each agent's n×n grid of its neighbours, for a whole batch at once.

Trajnet++'s ``GridBasedPooling`` builds, for every agent i, a grid of n×n cells of side
``cell_side`` metres centred on i, writes into the cell where neighbour j stands a value of j,
and embeds the flattened grid to the pooling width. The kinds:

- ``social``: j's hidden state, compressed to ``latent`` channels by a linear map;
- ``directional``: j's velocity relative to i's (2 channels);
- ``dir_social``: both (2 + latent channels).

With pose the pooling reads ``[h ⊕ p]`` (the adapter's ``widths.pooling_in``): the social
channels compress ``[h_j ⊕ p_j]``; the directional grid, which reads no hidden state, gets
``latent`` channels compressing the neighbour's pose ``p_j``. With ``own_pose`` the embedding also
reads the agent's own pose feature ``p_i`` beside its grid, so an agent's pose reaches its own
prediction (the grid holds neighbours only).

Vectorised over scenes and agents: the pairs (i, j) of a batch form [B, N, N] tensors (only
agents of the same scene pair up), masked by presence, i ≠ j and inside-the-grid, and the values
land in their cells with one ``scatter_add`` into a [B, N, n·n, C] grid. Trajnet++ assigns
(``occ[i, cell] = value``), so of two neighbours in one cell the last one written wins; summing
keeps both and does not depend on the agents' order.
"""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from torch import nn

GRID_KINDS = ("social", "directional", "dir_social")
EMBEDDING_ARCHS = ("one_layer", "two_layer")
# where a grid-pooling recurrent model's agent reads its own pose (the grid holds neighbours only):
# "input", its LSTM cell beside the embedded displacement and the pooled vector; "grid", the grid
# embedding beside the grid (``GridPooling(own_pose=True)``); "off", nowhere
OWN_POSE = ("input", "grid", "off")


def own_pose_of(value) -> str:
    """``own_pose`` as one of OWN_POSE; the saved configs before 2026-12-18 hold a bool: True was
    the grid path, False none."""
    if isinstance(value, bool):
        return "grid" if value else "off"
    return value


class GridPooling(nn.Module):
    """``forward(states, pos, vel, present, queries=None) -> [B, Q, out_dim]``, the per-step pooling
    of a recurrence.

    states [B, N, hidden + d_pose] (``[h ⊕ p]``), pos [B, N, 2] positions (metres), vel [B, N, 2]
    the step's displacements, present [B, N] bool (agents taking part in this step). The grids are
    those of the first ``queries`` agents of each scene (Q; default all N), each over all N.
    """

    def __init__(self, kind: str, hidden: int, d_pose: int, out_dim: int, n: int = 12, cell_side: float = 0.6,
                 latent: int = 16, embedding_arch: str = "one_layer", layer_dim: int = 1024, own_pose: bool = True):
        super().__init__()
        if kind not in GRID_KINDS:
            raise ValueError(f"grid pooling kind must be one of {', '.join(GRID_KINDS)}, got {kind!r}")
        if embedding_arch not in EMBEDDING_ARCHS:
            raise ValueError(f"embedding_arch must be one of {', '.join(EMBEDDING_ARCHS)}, got {embedding_arch!r}")
        self.kind, self.hidden, self.d_pose = kind, hidden, d_pose
        self.n, self.cell_side, self.out_dim = n, float(cell_side), out_dim
        self.reads_hidden = kind in ("social", "dir_social")
        self.directional = kind in ("directional", "dir_social")
        self.own_pose = own_pose and d_pose > 0
        # social channels read [h ⊕ p]; the directional grid reads only the neighbour's pose
        encoded = hidden + d_pose if self.reads_hidden else d_pose
        # named as Trajnet++'s (gridbased_pooling.py:62), as is ``embedding``: its weights map by name
        self.hidden_dim_encoding = nn.Linear(encoded, latent) if encoded > 0 else None
        self.channels = (2 if self.directional else 0) + (latent if self.hidden_dim_encoding is not None else 0)
        in_dim = n * n * self.channels + (d_pose if self.own_pose else 0)
        if embedding_arch == "one_layer":
            self.embedding = nn.Sequential(nn.Linear(in_dim, out_dim), nn.ReLU())
        else:  # Trajnet++'s two_layer (its Social-LSTM reference: n 16, 1024 -> 256)
            self.embedding = nn.Sequential(nn.Linear(in_dim, layer_dim), nn.ReLU(), nn.Linear(layer_dim, out_dim), nn.ReLU())

    def cells(self, pos: torch.Tensor, present: torch.Tensor, queries: int):
        """Where neighbour j lands in agent i's grid (i < ``queries``): flat cell index [B, Q, N]
        (x-major, as Trajnet++) and whether the pair counts [B, Q, N] (both present, j ≠ i, j
        inside the grid)."""
        n_agents = pos.shape[1]
        rel = pos[:, None, :, :] - pos[:, :queries, None, :]  # [B, i, j, 2]: j relative to i
        ij = torch.floor(rel / self.cell_side + self.n / 2)
        inside = ((ij >= 0) & (ij < self.n)).all(dim=-1)
        others = ~torch.eye(queries, n_agents, dtype=torch.bool, device=pos.device)
        ok = present[:, :queries, None] & present[:, None, :] & others & inside
        ij = ij.clamp(0, self.n - 1).long()
        return ij[..., 0] * self.n + ij[..., 1], ok

    def pair_values(self, states: torch.Tensor, vel: torch.Tensor, queries: int) -> torch.Tensor:
        """[B, Q, N, C]: what neighbour j writes into agent i's grid."""
        b, n_agents = vel.shape[:2]
        parts = []
        if self.directional:
            parts.append(vel[:, None, :, :] - vel[:, :queries, None, :])  # j's velocity relative to i's
        if self.hidden_dim_encoding is not None:
            source = states if self.reads_hidden else states[..., self.hidden:]
            parts.append(self.hidden_dim_encoding(source)[:, None].expand(b, queries, n_agents, -1))
        return torch.cat(parts, dim=-1)

    def grid(self, states: torch.Tensor, pos: torch.Tensor, vel: torch.Tensor, present: torch.Tensor,
             queries: Optional[int] = None) -> torch.Tensor:
        """[B, Q, C, n, n]: the first ``queries`` agents' grids (channel-major, as Trajnet++'s
        occupancy tensor)."""
        b, n_agents = pos.shape[:2]
        queries = n_agents if queries is None else queries
        index, ok = self.cells(pos, present, queries)
        values = self.pair_values(states, vel, queries) * ok[..., None]
        grid = values.new_zeros(b, queries, self.n * self.n, self.channels)
        grid = grid.scatter_add(2, index[..., None].expand(-1, -1, -1, self.channels), values)
        return grid.transpose(2, 3).reshape(b, queries, self.channels, self.n, self.n)

    def forward(self, states, pos, vel, present, queries: Optional[int] = None):
        queries = pos.shape[1] if queries is None else queries
        first = self.embedding[0]
        # a hooked first layer (tracing, profiling, the adapter's warm start) must see its input
        if not self.sparse or first._forward_pre_hooks or first._forward_hooks:
            return self.embedding(self.dense_input(states, pos, vel, present, queries))
        return self.embedding[1:](self.embed_sparse(states, pos, vel, present, queries))

    # The grid is sparse: agent i's n·n·C cells hold C values per neighbour inside its grid, and
    # most of a crowd's agents are outside it. The first layer of the embedding,
    # ``W · flatten(grid) + b``, is therefore computed without building the grid: every counted pair
    # (i, j) adds ``Σ_c v_ijc · W[:, c·n·n + cell_ij]`` — an ``embedding_bag`` (sum, with per-sample
    # weights, one bag per agent) over the columns of W, on the pairs that count only (both
    # present, j inside i's grid). The dense path (``sparse = False``) is the plain eager reference
    # the tests and benchmarks compare against.
    sparse = True

    def dense_input(self, states, pos, vel, present, queries: Optional[int] = None):
        """The dense embedding input [B, Q, C·n·n (+ d_pose)]: the flattened grid (⊕ own pose)."""
        queries = pos.shape[1] if queries is None else queries
        grid = self.grid(states, pos, vel, present, queries).flatten(2)  # [B, Q, C·n·n]
        if self.own_pose:
            grid = torch.cat([grid, states[:, :queries, self.hidden:]], dim=-1)
        return grid

    def embed_sparse(self, states, pos, vel, present, queries: Optional[int] = None):
        """``embedding[0](dense_input(...))`` without the dense grid: [B, Q, first layer width]."""
        first = self.embedding[0]
        b, n_agents = pos.shape[:2]
        queries = n_agents if queries is None else queries
        index, ok = self.cells(pos, present, queries)  # [B, Q, N]
        cells = self.n * self.n
        table, own, use = self._weights(first.weight, cells * self.channels)
        base = first.bias.expand(b, queries, -1)  # what an empty grid gives
        if self.own_pose:
            base = base + states[:, :queries, self.hidden:] @ own
        if not bool(ok.any()):  # no neighbour inside any grid (one walker a scene): every grid is zero
            return self._linked_once(base, use)
        use["linked"] = True
        scene, i, j = ok.nonzero(as_tuple=True)  # the counted pairs, grouped by agent (row-major)
        row_i, row_j = scene * n_agents + i, scene * n_agents + j
        parts = []
        if self.directional:
            flat_vel = vel.reshape(b * n_agents, 2)
            parts.append(flat_vel[row_j] - flat_vel[row_i])  # j's velocity relative to i's
        if self.hidden_dim_encoding is not None:
            source = states if self.reads_hidden else states[..., self.hidden:]
            parts.append(self.hidden_dim_encoding(source).reshape(b * n_agents, -1)[row_j])
        values = torch.cat(parts, dim=-1)  # [pairs, C]
        channel = torch.arange(self.channels, device=pos.device) * cells  # channel-major columns
        columns = (index[scene, i, j][:, None] + channel).reshape(-1)
        per_agent = torch.bincount(scene * queries + i, minlength=b * queries) * self.channels
        offsets = torch.cumsum(per_agent, 0) - per_agent  # an agent with no counted pair: an empty bag, 0
        out = F.embedding_bag(columns, table, offsets, per_sample_weights=values.reshape(-1).to(table.dtype), mode="sum")  # bf16 under autocast
        return out.view(b, queries, -1) + base

    def _linked_once(self, out, use: dict):
        """``embed_sparse``'s output where no pair counts (``out``: the first layer's bias + the
        own-pose term), computed with no embedding_bag, whose backward writes a gradient of the whole
        table at every step.

        The dense path gives every parameter of the pooling a gradient, zero where nobody was in a
        grid, so weight decay moves those parameters too; one zero-valued link per optimiser step
        (the first use of this copy of the weight) keeps that, without a table-sized gradient per
        step. A later forward before the same update adds to gradients that the first one gave."""
        if torch.is_grad_enabled() and not use["linked"]:
            use["linked"] = True
            out = out + sum(p.sum() for p in self.parameters()) * 0
        return out

    def __getstate__(self):
        # the cached table may be part of an autograd graph, which copy.deepcopy refuses
        state = self.__dict__.copy()
        state.pop("_weights_cache", None)
        return state

    def _weights(self, weight: torch.Tensor, grid_dim: int) -> tuple[torch.Tensor, torch.Tensor, dict]:
        """The first layer's weight as (its grid columns as a contiguous [C·n·n, out] table, its
        own-pose columns transposed [d_pose, out], whether this copy has been in a forward's graph:
        ``{"linked": bool}``, for ``_linked_once``).

        ``embedding_bag`` is fast only on a contiguous table, so the transposed copy is made once and
        kept until the weight changes (its version counter moves on every optimiser step or load).
        With gradients both are part of the graph: a recurrence's steps then share them, and their
        backward (a transposed copy, a zero-padded slice, each the whole weight's size) runs once
        per forward, not once per step. That is safe because these backward functions save no
        tensor: a second backward through them is as correct as the first.
        """
        grad = torch.is_grad_enabled() and weight.requires_grad
        key = (weight.data_ptr(), weight._version, weight.shape, grid_dim, weight.device, weight.dtype, grad)
        cached = self.__dict__.get("_weights_cache")
        if cached is None or cached[0] != key:
            with torch.set_grad_enabled(grad):
                cached = (key, (weight[:, :grid_dim].t().contiguous(), weight[:, grid_dim:].t(), {"linked": False}))
            self.__dict__["_weights_cache"] = cached
        return cached[1]
