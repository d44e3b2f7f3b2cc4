"""The paper's experiments (§IV-F to §IV-K) as commands: ``socialpose experiment NAME``.

Each experiment trains the models its table needs (through the engine, at a budget), evaluates
them, and writes ``<out>/<NAME>/`` with ``report.md`` (the table in the paper's layout),
``results.json`` and its figures (PNG). ``docs/experiments.md`` describes each one.

The registry is deliberately light: importing this package imports no experiment module;
``get_runner`` imports one on use.
"""

from __future__ import annotations

import importlib

import attrs


@attrs.frozen
class ExperimentInfo:
    name: str
    target: str  # "module:function" under socialpose_experiments
    paper: str  # the paper's table / figure it reproduces
    description: str


EXPERIMENTS = {e.name: e for e in (
    ExperimentInfo("main", "accuracy:run_main", 'Table "Quantitative results" (tab:main_table)',
                   "every backbone with and without 3D pose, plus Social-Transmotion"),
    ExperimentInfo("pose-2d-3d", "accuracy:run_pose_2d_3d", 'Table "2D pose instead of 3D pose" (tab:ex_jta_2d)',
                   "trajectory only, + 2D pose, + 3D pose"),
    ExperimentInfo("noise", "robustness:run_noise", 'Table "noisy pose" (tab:add_noise)',
                   "trained on clean and on noisy pose (std 0.1 on 50% of scenes), evaluated clean, std 0.2, std 0.5"),
    ExperimentInfo("occlusion", "robustness:run_occlusion", 'Table "partial 2D pose" (tab:partial_pose)',
                   "a 2D-pose model under random limb occlusion, right-leg removal and missing frames"),
    ExperimentInfo("joints", "accuracy:run_joints", 'Table "selected joints" (tab:selected_joints)',
                   "full body against only the arm and leg joints"),
    ExperimentInfo("ablation", "accuracy:run_ablation", 'Table "pose encoders and fusion" (tab:ablation_pose_encoder)',
                   "LSTM vs Transformer pose encoder; concatenation vs cross-attention fusion"),
    ExperimentInfo("attention", "attention:run_attention", 'Fig. "attention map" (fig:general_att_map)',
                   "pose-encoder attention per joint and per frame over the test set"),
    ExperimentInfo("cost", "cost:run_cost", 'Table "computational cost" (tab:computatoinal_cost)',
                   "batch-1 inference time, mean ± std over 5 passes of the test set, with and without pose"),
    ExperimentInfo("pixel-space", "accuracy:run_pixel_space", 'Table "ACTEV" (tab:results_next)',
                   "ACTEV protocol in pixels: Top-1 and best-of-20, AutoBots with 2D pose"),
    ExperimentInfo("jrdb", "accuracy:run_jrdb", 'Table "JRDB" (tab:jrdb_2dp)', "trajectory only against 2D pose"),
    ExperimentInfo("cyclists", "cyclists:run_cyclists", 'Table "Pedestrians and Cyclists" (tab:urban)',
                   "ASWAEE for pedestrians and cyclists separately"),
    ExperimentInfo("qualitative", "qualitative:run_qualitative", 'Figs. "qualitative examples" (fig:vis_jta, fig:vis_h36m)',
                   "truth green, baseline red, pose model blue, other agents grey, last observed pose"),
)}


def experiment_names() -> list[str]:
    return list(EXPERIMENTS)


def get_runner(name: str):
    from socialpose_core.engine.config import ConfigError

    if name not in EXPERIMENTS:
        raise ConfigError(f"experiment {name!r}: expected one of {', '.join(EXPERIMENTS)}")
    module, _, function = EXPERIMENTS[name].target.partition(":")
    return getattr(importlib.import_module(f"socialpose_experiments.{module}"), function)


def run_experiment(name: str, **kwargs):
    """Run experiment ``name``; keyword arguments as :class:`~socialpose_experiments.common.Context`."""
    from socialpose_experiments.common import Context

    runner = get_runner(name)
    ctx = Context(name=name, **kwargs)
    return ctx.finish(runner(ctx))
