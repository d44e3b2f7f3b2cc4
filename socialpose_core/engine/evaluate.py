"""Evaluation: every registered metric per scene, averaged overall, per trajectory type and per agent class."""

from __future__ import annotations

import contextlib
import math

import attrs
import torch

from socialpose_core.engine.trainer import TrainingError, iterate_batches
from socialpose_core.scene import AGENT_CLASSES, TRAJ_TYPES


def predict_batches(model, config, scenes):
    """Yield (batch, original-frame prediction) over ``scenes`` in order, in eval mode.

    Batches go where the model is (``device.model_device``) and the forward runs under the
    runtime's autocast when the model is on the runtime's device; the prediction is float32."""
    from socialpose_core.engine import device as devices

    runtime = devices.current()
    where = devices.model_device(model)
    here = attrs.evolve(runtime, device=where)
    autocast = here.autocast if where.type == runtime.device.type else contextlib.nullcontext
    model.eval()
    with torch.no_grad():
        for batch in iterate_batches(config, scenes):
            batch = here.batch(batch)
            with autocast():
                prediction = model(batch)
            prediction = devices.as_float32(prediction)
            bad = ~torch.isfinite(prediction.traj).all(dim=(2, 3, 4)) & prediction.pred_valid
            if bad.any():
                b = int(bad.any(dim=1).nonzero()[0])
                raise TrainingError(f"{config.backbone} predicted NaN or inf for scene {batch.meta[b].scene_id}")
            yield batch, prediction.to_original(batch)


def per_scene_metrics(model, config, scenes, metrics: dict) -> tuple[dict[str, torch.Tensor], int]:
    """Each metric's value per scene, and the number of modes the model predicts."""
    values = {name: [] for name in metrics}
    modes = 0
    for batch, prediction in predict_batches(model, config, scenes):
        modes = prediction.num_modes
        for name, fn in metrics.items():
            values[name].append(fn(prediction, batch).detach().double().cpu())
    return {name: torch.cat(v) if v else torch.zeros(0, dtype=torch.float64) for name, v in values.items()}, modes


def _mean(values: torch.Tensor):
    ok = ~torch.isnan(values)
    return float(values[ok].mean()) if ok.any() else None


def summarise(values: dict[str, torch.Tensor], scenes, modes: int) -> dict:
    """Means overall and per group (NaN entries — metrics that do not apply — left out)."""
    groups = {
        "by_traj_type": [TRAJ_TYPES.get(s.meta.traj_type, str(s.meta.traj_type)) for s in scenes],
        "by_agent_class": [AGENT_CLASSES[int(s.agent_class[0])] if int(s.agent_class[0]) < len(AGENT_CLASSES)
                           else str(int(s.agent_class[0])) for s in scenes],
    }
    out = {"count": len(scenes), "modes": modes, "overall": {m: _mean(v) for m, v in values.items()}}
    for group, labels in groups.items():
        out[group] = {}
        for label in sorted(set(labels)):
            idx = torch.tensor([i for i, l in enumerate(labels) if l == label])
            out[group][label] = {"count": len(idx), **{m: _mean(v[idx]) for m, v in values.items()}}
    return out


def evaluate(model, config, scenes, metrics: dict | None = None) -> dict:
    if metrics is None:
        from socialpose_core.plugins import get_manager

        metrics = get_manager().metrics
        backbone = getattr(model, "backbone", None)
        if backbone is not None and backbone.has("primary_only"):  # no predicted neighbours to collide with
            metrics = {name: fn for name, fn in metrics.items() if name != "col_i"}
    values, modes = per_scene_metrics(model, config, scenes, metrics)
    return summarise(values, scenes, modes)


def validation_ade(model, config, scenes) -> float:
    from socialpose_core.metrics import primary_ade

    value = _mean(per_scene_metrics(model, config, scenes, {"ade": primary_ade})[0]["ade"])
    return math.inf if value is None else value
