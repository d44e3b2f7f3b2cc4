"""Neighbour selection: a backbone's ``NeighbourRule`` applied to a batch, and the way back.

``select(batch, rule, training)`` gives a ``Selection``: ``selection.batch`` holds, per scene, the
primary and the neighbours the rule keeps, in their original order, padded to the largest kept
count (what ``collate`` would give for the reduced scenes), and ``selection.scatter(prediction)``
puts a prediction on that batch back on the original agents, the dropped ones marked
``pred_valid = False``. Everything is batched (one sort and one gather per batch); a rule that
drops nobody in this batch gives the batch itself and a scatter that returns its argument.

``AgentRows(keep)`` is the same idea inside a model: the rows of a flat [B*N, ...] agent tensor
that hold agents worth computing, packed (``take``) and put back (``put``), so a padded or an
unpredicted agent costs nothing where that pays (``PACK_DEVICES``).

The closest approach of an agent is its smallest distance to the primary over the frames where
both are known: the whole window in training, the observed frames otherwise (``NeighbourRule``
cites the references for both rules).
"""

from __future__ import annotations

import math
from typing import Optional

import attrs
import torch

from socialpose_core.backbone import NeighbourRule


@attrs.frozen
class Selection:
    """What the model runs on (``batch``) and how its prediction maps back (``scatter``).

    index [B, M]: each slot's position in the original scene; slot_valid [B, M]: a kept agent
    (not padding); num_agents: the original N. ``index`` is None when nothing was dropped.
    """

    batch: object
    index: Optional[torch.Tensor] = None
    slot_valid: Optional[torch.Tensor] = None
    num_agents: int = 0

    @property
    def keeps_all(self) -> bool:
        return self.index is None

    def scatter(self, prediction):
        """The prediction on the original agents; dropped agents invalid, predicted at zero with unit
        scale (so a likelihood loss that masks them after computing stays finite)."""
        if self.index is None:
            return prediction
        b, m = self.index.shape
        n = self.num_agents
        # invalid slots write to a spare column n, cut off afterwards, so no kept agent is overwritten
        target = torch.where(self.slot_valid, self.index, torch.full_like(self.index, n))

        def put(x, fill=None):
            if x is None:
                return None
            out = x.new_zeros((b, n + 1, *x.shape[2:])) if fill is None else fill
            idx = target.reshape(b, m, *([1] * (x.dim() - 2))).expand_as(x)
            return out.scatter(1, idx, x)[:, :n]

        logits = prediction.mode_logits
        if prediction.joint_modes:  # scene-level modes: every agent carries the scene's logits
            base = logits[:, :1].expand(b, n + 1, logits.shape[-1]).clone()
            logits = put(logits, base)
        else:
            logits = put(logits)
        return attrs.evolve(
            prediction,
            traj=put(prediction.traj),
            mode_logits=logits,
            pred_valid=put(prediction.pred_valid & self.slot_valid),
            scale=None if prediction.scale is None else put(prediction.scale, prediction.scale.new_ones(
                (b, n + 1, *prediction.scale.shape[2:]))),
            corr=put(prediction.corr),
        )


# Devices where ``AgentRows`` packs: on the CPU a padded agent costs as much as a real one and
# finding the real ones costs nothing; on an accelerator packing needs their count on the host
# (``nonzero``: a synchronisation every step), so there the padded slots are computed and masked.
PACK_DEVICES = frozenset({"cpu"})


class AgentRows:
    """The rows of a flat [B*N, ...] agent tensor the parts compute: where ``keep`` [B, N] is True
    when packing (``PACK_DEVICES``), every row otherwise (``index`` None: no copies at all).

    ``take`` packs [B*N, ...] -> [P, ...]; ``put`` unpacks (zeros in the other rows); ``to_groups``
    / ``from_groups`` turn packed rows of L tokens each into the attention groups [B*L, N, c] of a
    scene's agents at one token position, and back.
    """

    def __init__(self, keep: torch.Tensor):
        self.b, self.n = keep.shape
        self.index = keep.flatten().nonzero().squeeze(1) if keep.device.type in PACK_DEVICES else None

    def take(self, x: torch.Tensor) -> torch.Tensor:
        return x if self.index is None else x.index_select(0, self.index)

    def put(self, x: torch.Tensor) -> torch.Tensor:
        if self.index is None:
            return x
        return x.new_zeros((self.b * self.n, *x.shape[1:])).index_copy(0, self.index, x)

    def to_groups(self, x: torch.Tensor) -> torch.Tensor:
        """[P, L, c] -> [B*L, N, c] (absent agents zero)."""
        length, c = x.shape[1], x.shape[2]
        return self.put(x).view(self.b, self.n, length, c).transpose(1, 2).reshape(self.b * length, self.n, c)

    def from_groups(self, y: torch.Tensor) -> torch.Tensor:
        """[B*L, N, c] -> [P, L, c]."""
        length, c = y.shape[0] // self.b, y.shape[2]
        return self.take(y.view(self.b, length, self.n, c).transpose(1, 2).reshape(self.b * self.n, length, c))


def closest_approach(batch, training: bool) -> torch.Tensor:
    """[B, N] each agent's smallest squared distance to the primary over the frames both are known
    (the whole window in training, the observed frames otherwise); inf where never both known."""
    if training:
        traj = torch.cat([batch.obs_traj, batch.fut_traj], dim=2)
        valid = torch.cat([batch.obs_valid, batch.fut_valid], dim=2)
    else:
        traj, valid = batch.obs_traj, batch.obs_valid
    d2 = ((traj - traj[:, :1]) ** 2).sum(-1)  # [B, N, T]
    both = valid & valid[:, :1]
    return torch.where(both, d2, torch.full_like(d2, math.inf)).amin(dim=-1)


def kept_agents(batch, rule: NeighbourRule, training: bool) -> Optional[torch.Tensor]:
    """[B, N] bool: the agents ``rule`` keeps (the primary always), or None where it keeps all."""
    if rule.keeps_all(training):
        return None
    closest = closest_approach(batch, training)
    keep = batch.agent_valid.clone()
    if rule.within_m is not None and (training or rule.within_m_at_prediction):
        keep &= closest < rule.within_m ** 2
    if rule.nearest is not None:
        n = batch.N
        big = torch.finfo(closest.dtype).max  # never seen with the primary: after every seen agent
        key = torch.where(keep, closest.clamp_max(big), torch.full_like(closest, math.inf))
        key[:, 0] = -1.0  # the primary first
        order = key.sort(dim=1, stable=True).indices  # ties keep the agents' order
        rank = torch.empty_like(order).scatter_(1, order, torch.arange(n, device=order.device).expand_as(order))
        keep &= rank < rule.nearest
    keep[:, 0] = batch.agent_valid[:, 0]
    return keep


def select(batch, rule: NeighbourRule, training: bool) -> Selection:
    """The compact batch of the agents ``rule`` keeps (module docstring).

    Host synchronisations: none for a ``nearest`` rule, whose compact width is known from the
    shapes (``min(nearest, N)``: a batch ``collate`` made has a scene of N agents, which keeps
    ``nearest``); one (the widest kept count and the dropped count, in one ``tolist``) where
    ``within_m`` applies, whose kept counts only the data can tell.
    """
    within = rule.within_m is not None and (training or rule.within_m_at_prediction)
    if rule.keeps_all(training) or (not within and batch.N <= rule.nearest):
        return Selection(batch)  # nobody can be dropped
    keep = kept_agents(batch, rule, training)
    if within:
        count = keep.sum(dim=1)
        widest, dropped = torch.stack([count.max(), (batch.agent_valid & ~keep).sum()]).tolist()
        if dropped == 0:
            return Selection(batch)
    else:
        widest = rule.nearest
    order = (~keep).to(torch.uint8).argsort(dim=1, stable=True)[:, :widest]  # kept agents first, in order
    slot_valid = keep.gather(1, order)
    return Selection(batch.gather_agents(order, slot_valid), order, slot_valid, batch.N)
