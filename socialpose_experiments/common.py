"""What every experiment shares: the data, training with a model cache, evaluation (optionally on
corrupted pose), table formatting and the report folder.

Trained models are cached in ``<out>/_models/<backbone>-<pose>-<hash of the config and code>/`` (a
``done.json`` beside the checkpoints marks a finished one), so experiments that need the same
model (AutoBots with and without 3D pose appear in most tables) train it once, and a killed
experiment resumes: finished models load, an unfinished one resumes from its last checkpoint.
``retrain=True`` ignores the cache.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path
from typing import Callable, Optional

import attrs

from socialpose_core.engine.config import ConfigError, TrainConfig

PREFERRED_BACKBONE = "autobots"  # the paper's model for every analysis table (§IV-E)
FALLBACK_BACKBONE = "vanilla_lstm"
POSE_TEXT = {"none": "Traj", "2d": "Traj + 2D Pose", "3d": "Traj + 3D Pose"}
DISPLAY = {
    "autobots": "Autobots", "eqmotion": "EqMotion", "social_lstm": "Social-LSTM", "vanilla_lstm": "Vanilla-LSTM",
    "social_gan": "Social-GAN", "directional_gan": "Directional-GAN", "trajectory_transformer": "Trajectory Transformer",
    "directional_lstm": "Directional-LSTM", "dir_social_lstm": "Dir-social-LSTM",
    "social_transmotion": "Social-Transmotion", "constant_velocity": "Constant velocity",
}


def display(backbone: str) -> str:
    return DISPLAY.get(backbone, backbone)


@attrs.define(eq=False)
class Trained:
    label: str
    model: object
    config: TrainConfig
    steps: int
    seconds: float
    cached: bool
    folder: Path


def fmt(value, digits: int = 3) -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def pair(metrics: dict, a: str = "ade", b: str = "fde", digits: int = 3) -> str:
    """``ADE/FDE`` of a summary (``overall`` or a group), as the paper prints them."""
    m = metrics.get("overall", metrics)
    return f"{fmt(m.get(a), digits)}/{fmt(m.get(b), digits)}"


def gain(base: dict, model: dict, keys=("ade", "fde")) -> str:
    """``(25.0%/29.3%)``: the relative improvement of ``model`` over ``base`` (positive = better)."""
    b, m = base.get("overall", base), model.get("overall", model)
    parts = []
    for k in keys:
        if b.get(k) and m.get(k) is not None:
            parts.append(f"{(b[k] - m[k]) / b[k] * 100:.1f}%")
        else:
            parts.append("–")
    return "(" + "/".join(parts) + ")"


def markdown_table(header: list, rows: list) -> str:
    lines = ["| " + " | ".join(str(h) for h in header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def config_digest(config: TrainConfig) -> str:
    """A short hash of what a config trains and of the code that trains it (``training_code_digest``:
    a model cached before a code change is not reused after it); pose-encoder settings are expanded
    to all their fields, so ``{"kind": "transformer"}`` and ``{}`` (the default) name the same model."""
    from socialpose_core.engine.code_digest import training_code_digest
    from socialpose_core.pose_encoder import PoseEncoderConfig

    values = config.to_dict()
    values["pose_encoder"] = attrs.asdict(PoseEncoderConfig(**values["pose_encoder"]))
    values["code"] = training_code_digest(config.backbone)
    return hashlib.sha1(json.dumps(values, sort_keys=True, default=str).encode()).hexdigest()[:12]


class Context:
    """One experiment's run: options, data, models, and the report it writes.

    ``options`` are the experiment's own ``key=value`` settings (``--opt``), e.g. ``backbones`` for
    ``main`` or ``scenes`` for ``qualitative``.
    """

    def __init__(self, name: str, data: str = "synthetic", data_options: Optional[dict] = None, budget: str = "small",
                 out="runs/experiments", backbone: Optional[str] = None, seed: int = 0,
                 options: Optional[dict] = None, retrain: bool = False, say: Callable[[str], None] = print,
                 models_dir=None):
        from socialpose_core.engine.budgets import get_budget
        from socialpose_core.plugins import get_manager

        try:
            get_budget(budget)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        self.name, self.data, self.budget, self.seed = name, data, budget, seed
        self.data_options = {k: str(v) for k, v in (data_options or {}).items()}
        self.options = {k: str(v) for k, v in (options or {}).items()}
        self.retrain, self.say = retrain, say
        self.out = Path(out)
        self.folder = self.out / name
        self.models_dir = Path(models_dir) if models_dir else self.out / "_models"
        self.manager = get_manager()
        if backbone is not None:
            self.manager.backbone(backbone)  # an unknown name is an error now, not after training
        self.backbone = backbone or (PREFERRED_BACKBONE if PREFERRED_BACKBONE in self.manager.backbones
                                     else FALLBACK_BACKBONE)
        self.backbone = self.manager.backbone(self.backbone).name
        self.started = time.perf_counter()
        self.sections: list[str] = []
        self.notes: list[str] = []
        self.results: dict = {}
        self.models: dict[str, Trained] = {}
        self.stand_in: Optional[str] = None
        self.title = ""
        self._datasets: dict = {}
        self._used_data: Optional[tuple] = None
        self.folder.mkdir(parents=True, exist_ok=True)

    # -- options ----------------------------------------------------------------------------------

    def option(self, key: str, default, kind=str, **bounds):
        """``--opt key=value`` as text, or (``kind`` int or float) as a number checked like a
        reader's ``--data-opt`` (``datasets.option_number``: ``low``, ``high``, NaN and inf refused)."""
        if kind is str:
            return self.options.get(key, default)
        from socialpose_core.datasets import option_number

        return option_number(self.options, key, default, kind, flag="--opt", error=ConfigError, **bounds)

    def option_numbers(self, key: str, default: tuple, kind=float, **bounds) -> list:
        """``--opt key=a,b,...`` as numbers, each checked as ``option``'s (the error names the item)."""
        if key not in self.options:
            return list(default)
        from socialpose_core.datasets import option_number

        items = [x.strip() for x in self.options[key].split(",")]
        if not all(items):
            raise ConfigError(f"--opt {key}={self.options[key]}: expected comma-separated numbers")
        return [option_number({key: x}, key, None, kind, flag="--opt", error=ConfigError, **bounds) for x in items]

    # -- data -------------------------------------------------------------------------------------

    @property
    def data_name(self) -> str:
        from socialpose_core.datasets import parse_data_spec

        return parse_data_spec(self.data)[0]

    def dataset(self, data: Optional[str] = None, options: Optional[dict] = None):
        from socialpose_core.engine.run import load_data

        data = data or self.data
        options = dict(self.data_options if options is None else options)
        key = (data, tuple(sorted(options.items())))
        if key not in self._datasets:
            self._datasets[key] = load_data(data, options)
        self._used_data = key
        return self._datasets[key]

    def pose_kind(self, preferred: str, data: Optional[str] = None, options: Optional[dict] = None) -> str:
        """``preferred`` if the data has it, else the other kind (with a note); an error without pose."""
        ds = self.dataset(data, options)
        kinds = ds.pose_kinds()
        if preferred in kinds:
            return preferred
        if not kinds:
            raise ConfigError(f"experiment {self.name}: {ds.name} has no pose; it needs data with 2D or 3D pose")
        self.note(f"{ds.name} has no {preferred.upper()} pose: this table uses its {kinds[0].upper()} pose instead.")
        return kinds[0]

    # -- models -----------------------------------------------------------------------------------

    def config(self, pose: str = "3d", backbone: Optional[str] = None, data: Optional[str] = None,
               data_options: Optional[dict] = None, **overrides) -> TrainConfig:
        from socialpose_core.engine.config import resolve_config

        cls = self.manager.backbone(backbone or self.backbone)
        options = dict(self.data_options if data_options is None else data_options)
        config = resolve_config(cls, pose=pose, budget=self.budget, data=data or self.data, data_options=options,
                                seed=self.seed, **overrides)
        if config.fusion == "cross_attention" and cls.kind not in ("staged", "interleaved"):
            raise ConfigError(f"cross-attention fusion needs a staged or interleaved backbone; {cls.name} is {cls.kind}")
        return config

    def scenes(self, config: TrainConfig) -> dict:
        from socialpose_core.engine.trainer import split_scenes

        scenes = split_scenes(config, self.dataset(config.data, config.data_options))
        if not scenes["train"] or not scenes["test"]:
            raise ConfigError(f"{config.data}: {len(scenes['train'])} training and {len(scenes['test'])} test scenes; "
                              "both must be non-empty")
        return scenes

    def train(self, config: TrainConfig, label: str) -> Trained:
        """The model ``config`` describes: loaded from the cache or trained (and cached)."""
        from socialpose_core.engine.checkpoint import BEST, Checkpoint
        from socialpose_core.engine.trainer import train

        digest = config_digest(config)
        folder = self.models_dir / f"{config.backbone}-{config.pose}-{digest}"
        done = folder / "done.json"
        what = f"{display(config.backbone)} ({POSE_TEXT[config.pose]})"
        if done.is_file() and not self.retrain:
            info = json.loads(done.read_text())
            from socialpose_core.engine import device as devices

            resolved, model = Checkpoint(folder / "checkpoints" / BEST).build_model()
            model = model.to(devices.current().device)  # trained ones are on the run's device already
            trained = Trained(label, model, resolved, info["steps"], info["seconds"], True, folder)
            self.say(f"[{self.name}] {label}: {what} from the cache ({folder.name})")
        else:
            self.say(f"[{self.name}] {label}: training {what}, budget {config.budget} ...")
            start = time.perf_counter()
            if self.retrain and folder.exists():
                import shutil

                shutil.rmtree(folder)
            result = train(config, self.scenes(config), folder, resume=True)
            seconds = time.perf_counter() - start
            done.write_text(json.dumps({"config": result.config.to_dict(), "steps": result.steps, "seconds": seconds,
                                        "history": result.history}, indent=2, sort_keys=True))
            trained = Trained(label, result.model, result.config, result.steps, seconds, False, folder)
            self.say(f"[{self.name}] {label}: {result.steps} steps in {seconds:.1f} s")
        self.models[label] = trained
        return trained

    # -- evaluation -------------------------------------------------------------------------------

    def evaluate(self, trained: Trained, scenes: Optional[list] = None, corruption=None, metrics: Optional[dict] = None,
                 seed: Optional[int] = None) -> dict:
        """Summary (overall, per trajectory type, per agent class) of ``trained`` on ``scenes``
        (default: its test split), with the pose corrupted by ``corruption`` (see corruption.py)."""
        from socialpose_core.engine.evaluate import summarise

        values, modes, scenes = self.per_scene(trained, scenes, corruption, metrics, seed)
        return summarise(values, scenes, modes)

    def per_scene(self, trained: Trained, scenes=None, corruption=None, metrics=None, seed=None):
        import torch

        from socialpose_core import pose_corruption as corrupt
        from socialpose_core.engine.trainer import TrainingError, config_joint_names, iterate_batches

        config = trained.config
        scenes = self.scenes(config)["test"] if scenes is None else scenes
        metrics = dict(self.manager.metrics) if metrics is None else metrics
        names = config_joint_names(config)
        seed = self.seed + 1000 if seed is None else seed  # test noise: not the training noise's stream
        values = {m: [] for m in metrics}
        modes = 0
        model = trained.model
        model.eval()
        with torch.no_grad():
            for batch in iterate_batches(config, scenes):
                if corruption and batch.obs_pose is not None:
                    batch = corrupt.apply(batch, corruption, seed=seed, names=names)
                prediction = model(batch)
                bad = ~torch.isfinite(prediction.traj).all(dim=(2, 3, 4)) & prediction.pred_valid
                if bad.any():
                    b = int(bad.any(dim=1).nonzero()[0])
                    raise TrainingError(f"{config.backbone} predicted NaN or inf for scene {batch.meta[b].scene_id}")
                prediction = prediction.to_original(batch)
                modes = prediction.num_modes
                for m, fn in metrics.items():
                    values[m].append(fn(prediction, batch).detach().double())
        values = {m: torch.cat(v) if v else torch.zeros(0, dtype=torch.float64) for m, v in values.items()}
        return values, modes, scenes

    # -- the report -------------------------------------------------------------------------------

    def note(self, text: str):
        if text not in self.notes:
            self.notes.append(text)

    def mark_stand_in(self, text: str):
        self.stand_in = text

    def section(self, heading: Optional[str], body: str):
        self.sections.append((f"## {heading}\n\n" if heading else "") + body.strip() + "\n")

    def table(self, heading: Optional[str], header: list, rows: list, caption: str = ""):
        self.section(heading, markdown_table(header, rows) + (f"\n\n{caption}" if caption else ""))

    def paper_table(self, header: list, rows: list, caption: str):
        """The paper's own table, beside ours for its layout (its numbers are on its datasets)."""
        self.table("The paper's table (for its layout; its numbers, on its data)", header, rows, caption)

    def figure(self, filename: str, caption: str):
        self.section(None, f"![{caption}]({filename})\n\n*{caption}*")

    def finish(self, _=None) -> dict:
        seconds = time.perf_counter() - self.started
        ds = self._datasets.get(self._used_data) if self._used_data else None
        info = dict(
            experiment=self.name, paper=_paper(self.name), data=self.data, data_options=self.data_options,
            dataset=getattr(ds, "name", self.data_name), protocol=ds.protocol.describe() if ds else None,
            budget=self.budget, seed=self.seed, backbone=self.backbone, options=self.options,
            stand_in=self.stand_in, notes=self.notes, seconds=seconds,
            models={label: dict(config=t.config.to_dict(), steps=t.steps, train_seconds=t.seconds, cached=t.cached,
                                folder=str(t.folder)) for label, t in self.models.items()},
            results=self.results,
        )
        (self.folder / "results.json").write_text(json.dumps(info, indent=2, sort_keys=True, default=_json_default))
        lines = [f"# {self.title or self.name}", "",
                 f"Reproduces {_paper(self.name)} of the Social-Pose paper. `socialpose experiment {self.name}`: "
                 f"data `{self.data}`" + (f" ({', '.join(f'{k}={v}' for k, v in self.data_options.items())})"
                                           if self.data_options else "")
                 + (f" — {ds.name}, protocol {ds.protocol.describe()}" if ds else "")
                 + f"; budget `{self.budget}`; seed {self.seed}; {seconds:.0f} s.", ""]
        if self.stand_in:
            lines += [f"**Stand-in:** {self.stand_in}", ""]
        for n in self.notes:
            lines += [f"- {n}"]
        if self.notes:
            lines.append("")
        lines += self.sections
        trained = [f"- {label}: {display(t.config.backbone)}, pose {t.config.pose}, {t.steps} steps, "
                   f"{t.seconds:.1f} s{' (cached)' if t.cached else ''}" for label, t in self.models.items()]
        if trained:
            lines += ["## Models", ""] + trained + [""]
        (self.folder / "report.md").write_text("\n".join(lines))
        self.say(f"[{self.name}] wrote {self.folder / 'report.md'} ({seconds:.1f} s)")
        return info


def _paper(name: str) -> str:
    from socialpose_experiments import EXPERIMENTS

    return EXPERIMENTS[name].paper if name in EXPERIMENTS else name


def _json_default(value):
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "tolist"):
        return value.tolist()
    return str(value)


def plt():
    """matplotlib.pyplot on the Agg backend (or None where matplotlib is missing)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as pyplot
    except ImportError:  # the report stays without its figures
        return None
    return pyplot
