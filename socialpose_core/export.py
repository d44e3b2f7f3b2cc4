"""Export: a checkpoint as a self-contained TorchScript or ONNX predictor (``docs/export.md``).

The exported file computes what ``Predictor.predict_many`` computes for one *scene shape family*
(``num_agents`` agent slots, the checkpoint's protocol and skeleton): observed positions and pose
of a batch of scenes in, in the scenes' own frame, K modes and their probabilities out, in the
same frame. The normalisation (origin and heading of agent 0), the neighbour rule, the re-rooting
of a primary-only model and the way back to the scene's frame are traced into the file, so it
runs with ``torch.jit.load`` (or onnxruntime) and no socialpose installed. The file carries, as
JSON (TorchScript extra file ``socialpose.json``, ONNX metadata key ``socialpose``), the config
it came from, its inputs and outputs in order with their shapes, and the frame convention.

``export_checkpoint`` traces, writes and then checks the written file against the Predictor on
test scenes (to ``atol``, 1e-4 by default); a file that does not agree is removed and the export
is refused, so every backbone that exports is one whose trace is verified.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Optional, Sequence

import attrs
import numpy as np
import torch
from torch import nn

from socialpose_core.datasets.cache import file_sha256
from socialpose_core.engine.config import ConfigError

FORMATS = ("torchscript", "onnx")
EXPORT_FORMAT = "socialpose-export-1"
METADATA_KEY = "socialpose"  # ONNX metadata key; TorchScript: the extra file METADATA_FILE
METADATA_FILE = "socialpose.json"
ONNX_OPSET = 18
DEFAULT_AGENTS = 8
TRACE_BATCH = 2  # scenes in the example the model is traced on (the batch stays dynamic)

FRAME = ("inputs and outputs are in the scene's own frame (world metres, or pixels for 'px' data), "
         "the units of the checkpoint's data; inside, each scene is normalised as the Predictor does "
         "(origin: agent 0's last observed position; with normalise_heading, agent 0's last observed "
         "heading turned onto +x) and the prediction mapped back exactly")

# Backbones that cannot be exported, per format, with the reason (docs/export.md has the table).
NOT_EXPORTABLE: dict[str, dict[str, str]] = {"torchscript": {}, "onnx": {}}


class ExportError(ConfigError):
    """A checkpoint that cannot be exported in the format asked, or an exported file that is wrong."""


@attrs.frozen
class ExportReport:
    """What ``export_checkpoint`` wrote and how it checked it."""

    path: Path
    format: str
    backbone: str
    pose: str
    num_agents: int
    modes: int
    scenes_checked: int
    max_abs_diff: float  # the largest |exported - Predictor| over trajectories and probabilities
    atol: float
    runtime: str  # what ran the exported file for the check

    def describe(self) -> str:
        return (f"wrote {self.path} ({self.format}, {self.backbone}, pose {self.pose}, {self.num_agents} agents, "
                f"{self.modes} modes); checked with {self.runtime} on {self.scenes_checked} scenes: "
                f"max |exported - Predictor| = {self.max_abs_diff:.2e} (tolerance {self.atol:g})")


# -- the traced module ---------------------------------------------------------------------------


def input_spec(config, num_agents: int, stochastic: bool) -> list[dict]:
    """The exported file's inputs in order: name, shape (B: scenes, dynamic), dtype, meaning."""
    from socialpose_core.skeletons import get_skeleton

    n, t = num_agents, config.obs_len
    spec = [
        dict(name="obs_traj", shape=["B", n, t, 2], dtype="float32",
             meaning="observed positions, oldest first, the last one 'now'; any value where obs_valid is False"),
        dict(name="obs_valid", shape=["B", n, t], dtype="bool", meaning="the agent is observed at the step"),
        dict(name="agent_valid", shape=["B", n], dtype="bool",
             meaning="a real agent (False: a padding slot); agent 0 is the primary and must be observed at the last step"),
        dict(name="agent_class", shape=["B", n], dtype="int64", meaning="0 pedestrian, 1 cyclist"),
    ]
    if config.pose != "none":
        j, c = get_skeleton(config.skeleton).num_joints, 3 if config.pose == "3d" else 2
        unit = "metres, z up" if config.pose == "3d" else "pixels"
        spec += [
            dict(name="obs_pose", shape=["B", n, t, j, c], dtype="float32",
                 meaning=f"{config.pose} pose, skeleton {config.skeleton} (all its joints), pelvis-relative {unit}"),
            dict(name="pose_mask", shape=["B", n, t, j], dtype="bool", meaning="the joint is known"),
        ]
        if config.pose == "2d":
            spec.append(dict(name="pose2d_scale", shape=["B"], dtype="float32",
                             meaning="the person height in pixels each scene's 2D pose is divided by"))
    if stochastic:
        spec.append(dict(name="scene_seed", shape=["B"], dtype="int64",
                         meaning="the scene's noise seed (socialpose_core.batch.scene_seed of its metadata)"))
    return spec


def output_spec(num_agents: int, modes: int, pred_len: int) -> list[dict]:
    n = num_agents
    return [
        dict(name="traj", shape=["B", n, modes, pred_len, 2], dtype="float32",
             meaning="K modes of the future positions, one step every 1/fps s, scene frame; NaN where valid is False"),
        dict(name="probs", shape=["B", n, modes], dtype="float32",
             meaning="each mode's probability (softmax of the mode logits); NaN where valid is False"),
        dict(name="valid", shape=["B", n], dtype="bool", meaning="the agent is predicted"),
    ]


class ExportModule(nn.Module):
    """Tensors in, tensors out: the Predictor's work on one batch, in a traceable form.

    ``forward(*inputs)`` takes the tensors of ``input_spec`` in order and returns (traj, probs,
    valid) of ``output_spec``. Everything data-dependent in ``collate``, ``neighbours.select``
    and the Predictor's re-rooting is replaced by a fixed-shape equivalent.
    """

    def __init__(self, model, config, num_agents: int, primary_only: bool, stochastic: bool):
        super().__init__()
        from socialpose_core.engine.trainer import joint_indices
        from socialpose_core.plugins import get_manager

        self.model = model.eval()
        self.config = config
        self.num_agents = int(num_agents)
        self.primary_only = primary_only
        self.stochastic = stochastic
        self.rule = get_manager().backbone(config.backbone)().neighbour_rule()
        index = joint_indices(config)
        self.register_buffer("joints", torch.as_tensor(index if index is not None else [], dtype=torch.long),
                             persistent=False)
        n = self.num_agents
        # row r: agent r first, the others after it in order (Predictor._rerooted)
        order = [[r] + [i for i in range(n) if i != r] for r in range(n)]
        self.register_buffer("reroot", torch.as_tensor(order, dtype=torch.long), persistent=False)

    def forward(self, *inputs):
        names = [s["name"] for s in input_spec(self.config, self.num_agents, self.stochastic)]
        x = dict(zip(names, inputs))
        obs_traj, obs_valid, agent_valid = x["obs_traj"], x["obs_valid"], x["agent_valid"]
        # as make_scene: a NaN position or joint is an unobserved one
        obs_valid = obs_valid & agent_valid[..., None] & torch.isfinite(obs_traj).all(-1)
        pose, mask = x.get("obs_pose"), x.get("pose_mask")
        if mask is not None:
            mask = mask & torch.isfinite(pose).all(-1)
        if pose is not None and self.config.pose == "2d":
            pose = pose / x["pose2d_scale"][:, None, None, None, None]
        if pose is not None and self.joints.numel():
            pose, mask = pose.index_select(3, self.joints), mask.index_select(3, self.joints)
        if mask is not None:
            mask = mask & obs_valid[..., None]
        agent_class, seed = x["agent_class"], x.get("scene_seed")
        if not self.primary_only:
            traj, logits, ok = self._run(obs_traj, obs_valid, agent_valid, agent_class, pose, mask, seed)
        else:
            traj, logits, ok = self._run_rerooted(obs_traj, obs_valid, agent_valid, agent_class, pose, mask, seed)
        ok = ok & agent_valid & obs_valid[:, :, -1]
        nan = torch.full_like(traj, math.nan)
        traj = torch.where(ok[:, :, None, None, None], traj, nan)
        probs = torch.softmax(logits.float(), -1)
        probs = torch.where(ok[:, :, None], probs, torch.full_like(probs, math.nan))
        return traj, probs, ok

    def _run_rerooted(self, obs_traj, obs_valid, agent_valid, agent_class, pose, mask, seed):
        """Each agent as the primary of its own copy of the scene: B * N scenes in one batch."""
        b, n = obs_traj.shape[0], self.num_agents

        def spread(t):
            if t is None:
                return None
            t = t[:, self.reroot]  # [B, N (root), N, ...]
            return t.reshape(b * n, *t.shape[2:])

        s = None if seed is None else seed[:, None].expand(b, n).reshape(b * n)
        traj, logits, ok = self._run(spread(obs_traj), spread(obs_valid), spread(agent_valid), spread(agent_class),
                                     spread(pose), spread(mask), s)
        k, t = traj.shape[2], traj.shape[3]
        return (traj[:, 0].reshape(b, n, k, t, 2), logits[:, 0].reshape(b, n, k), ok[:, 0].reshape(b, n))

    def _run(self, obs_traj, obs_valid, agent_valid, agent_class, pose, mask, seed):
        from socialpose_core.batch import Batch, _rotate_pose3d, rotation_matrix

        c = self.config
        obs = obs_traj.shape[2]
        b = obs_traj.shape[0]
        traj = torch.where(obs_valid[..., None], obs_traj, torch.zeros_like(obs_traj))
        origin = traj[:, 0, obs - 1]
        if c.normalise_heading:
            before = max(obs - 2, 0)
            heading = traj[:, 0, obs - 1] - traj[:, 0, before]
            moving = obs_valid[:, 0, before] & (heading.norm(dim=-1) > 1e-6)
            angle = torch.where(moving, torch.atan2(heading[:, 1], heading[:, 0]), torch.zeros_like(heading[:, 0]))
            rotation = rotation_matrix(-angle)
        else:
            rotation = torch.eye(2, dtype=traj.dtype, device=traj.device).expand(b, 2, 2)
        norm = (traj - origin[:, None, None]) @ rotation.transpose(-1, -2)[:, None]
        norm = torch.where(obs_valid[..., None], norm, torch.zeros_like(norm))
        if pose is not None:
            if c.pose == "3d" and c.normalise_heading:
                pose = _rotate_pose3d(pose, rotation)
            pose = torch.where(mask[..., None], pose, torch.zeros_like(pose))
        n = norm.shape[1]
        fut = norm.new_zeros((b, n, c.pred_len, 2))
        batch = Batch(obs_traj=norm, fut_traj=fut, obs_valid=obs_valid,
                      fut_valid=torch.zeros((b, n, c.pred_len), dtype=torch.bool, device=norm.device),
                      agent_valid=agent_valid, agent_class=agent_class, origin=origin, rotation=rotation, meta=[],
                      dt=1.0 / c.fps, pose_kind=c.pose if pose is not None else "none", obs_pose=pose, pose_mask=mask,
                      skeleton=c.skeleton, scene_seed=seed)
        pred = self._forward_model(batch).to_original(batch)
        return pred.traj, pred.mode_logits, pred.pred_valid

    def _forward_model(self, batch):
        """``model(batch)`` with the neighbour selection at a fixed width (``neighbours.select``
        sizes it from the data, which a trace would freeze)."""
        from socialpose_core.neighbours import Selection

        model, rule, n = self.model, self.rule, batch.N
        within = rule.within_m is not None and rule.within_m_at_prediction
        if not hasattr(model, "forward_selected") or rule.keeps_all(training=False) or (not within and rule.nearest >= n):
            return model(batch)  # the rule can drop nobody from this many agents
        keep = kept_agents(batch, rule)
        width = n if within else min(n, rule.nearest)
        # the kept agents first, in their order: a stable argsort of ~keep, without a sort
        k = keep.long()
        position = torch.where(keep, k.cumsum(1) - 1, k.sum(1, keepdim=True) + (1 - k).cumsum(1) - 1)
        order = torch.zeros_like(position).scatter(1, position, torch.arange(n, device=k.device).expand_as(position))
        order = order[:, :width]
        slot_valid = keep.gather(1, order)
        selection = Selection(batch.gather_agents(order, slot_valid), order, slot_valid, n)
        return selection.scatter(model.forward_selected(selection.batch))


def kept_agents(batch, rule) -> torch.Tensor:
    """``neighbours.kept_agents`` at prediction, its ``nearest`` ranking by pairwise comparison
    instead of a stable sort (which the ONNX exporter lacks); the export check compares the two."""
    from socialpose_core import neighbours

    keep = neighbours.kept_agents(batch, attrs.evolve(rule, nearest=None), training=False)
    keep = batch.agent_valid if keep is None else keep
    if rule.nearest is not None:
        closest = neighbours.closest_approach(batch, training=False)
        key = torch.where(keep, closest.clamp_max(torch.finfo(closest.dtype).max), torch.full_like(closest, math.inf))
        key = torch.cat([torch.full_like(key[:, :1], -1.0), key[:, 1:]], dim=1)  # the primary first
        index = torch.arange(batch.N, device=key.device)
        before = (key[:, None, :] < key[:, :, None]) | ((key[:, None, :] == key[:, :, None]) & (index[None, :] < index[:, None]))
        keep = keep & (before.sum(-1) < rule.nearest)  # rank: the agents before it, ties by agent order
    return torch.cat([batch.agent_valid[:, :1], keep[:, 1:]], dim=1)


@contextlib.contextmanager
def traceable():
    """Backbone switches that pick a path from the data, set to their data-independent path."""
    import sys

    saved = []
    autobots = sys.modules.get("socialpose_plugin_autobots.autobot")
    if autobots is not None and hasattr(autobots, "FAST"):
        saved.append((autobots, "FAST", autobots.FAST))
        autobots.FAST = False  # the fast path drops masks where every key is allowed (a data test)
    grid = sys.modules.get("socialpose_plugin_lstm.grid_pooling")
    if grid is not None and hasattr(grid, "GridPooling"):
        saved.append((grid.GridPooling, "sparse", grid.GridPooling.sparse))
        grid.GridPooling.sparse = False  # the dense grid: no pair list sized by the data
    try:
        yield
    finally:
        for module, name, value in saved:
            setattr(module, name, value)


# -- inputs from scenes --------------------------------------------------------------------------


def scene_inputs(scenes: Sequence, metadata: dict) -> list[np.ndarray]:
    """The exported file's inputs (``metadata["inputs"]`` order) for ``scenes``, padded to its agents."""
    from socialpose_core.batch import scene_seed

    n, obs = metadata["num_agents"], metadata["protocol"]["obs_len"]
    pose_kind = metadata["config"]["pose"]
    b = len(scenes)
    arrays = {s["name"]: np.zeros([b if d == "B" else d for d in s["shape"]], dtype=np.dtype(s["dtype"]))
              for s in metadata["inputs"]}
    for i, s in enumerate(scenes):
        k = s.num_agents
        if k > n:
            raise ExportError(f"scene {s.meta.scene_id}: {k} agents, the exported model has {n} slots")
        arrays["obs_traj"][i, :k] = s.traj[:, :obs]
        arrays["obs_valid"][i, :k] = s.valid[:, :obs]
        arrays["agent_valid"][i, :k] = True
        arrays["agent_class"][i, :k] = s.agent_class
        if pose_kind != "none":
            arrays["obs_pose"][i, :k] = getattr(s, f"pose{pose_kind}")[:, :obs]
            arrays["pose_mask"][i, :k] = getattr(s, f"joint_valid{pose_kind}")[:, :obs]
            if pose_kind == "2d":
                arrays["pose2d_scale"][i] = s.meta.pose2d_scale
        if "scene_seed" in arrays:
            arrays["scene_seed"][i] = scene_seed(s.meta)
    if "pose2d_scale" in arrays:
        arrays["pose2d_scale"][b:] = 1.0
    return [arrays[s["name"]] for s in metadata["inputs"]]


# -- loading and running an exported file --------------------------------------------------------


class ExportedModel:
    """An exported file loaded with its own runtime: ``run(inputs)`` -> (traj, probs, valid) as numpy."""

    def __init__(self, path, metadata: dict, runner, runtime: str):
        self.path, self.metadata, self._runner, self.runtime = Path(path), metadata, runner, runtime

    def run(self, inputs: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._runner(list(inputs))

    def predict_scenes(self, scenes: Sequence) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.run(scene_inputs(scenes, self.metadata))


def read_metadata(path) -> dict:
    """The JSON an exported file carries (either format), checked for the fields a caller reads;
    nothing of the model is loaded."""
    path = _existing(path)
    if _is_zip(path):
        import zipfile

        try:
            with zipfile.ZipFile(path) as archive:
                names = [n for n in archive.namelist() if n.endswith(f"/extra/{METADATA_FILE}")]
                text = archive.read(names[0]).decode("utf-8") if names else ""
        except (zipfile.BadZipFile, UnicodeDecodeError) as exc:
            raise ExportError(f"{path}: not a readable TorchScript archive ({exc})") from None
    else:
        onnx = _require("onnx")
        try:
            props = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
        except Exception as exc:  # protobuf's DecodeError and its relatives
            raise ExportError(f"{path}: neither a TorchScript archive nor an ONNX model ({type(exc).__name__})") from None
        text = props.get(METADATA_KEY, "")
    return _parse_metadata(path, text)


def load_exported(path) -> ExportedModel:
    """Load an exported file: TorchScript through ``torch.jit.load``, ONNX through onnxruntime."""
    path = _existing(path)
    metadata = read_metadata(path)
    if _is_zip(path):
        try:
            module = torch.jit.load(str(path), map_location="cpu")
        except RuntimeError as exc:
            raise ExportError(f"{path}: torch.jit.load refused it ({str(exc).splitlines()[0]})") from None

        def run(inputs):
            with torch.inference_mode():
                out = module(*[torch.from_numpy(np.ascontiguousarray(a)) for a in inputs])
            return tuple(o.numpy() for o in out)

        return ExportedModel(path, metadata, run, "torch.jit.load")
    ort = _require("onnxruntime")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = {i.name for i in session.get_inputs()}  # the exporter drops inputs the model never reads

    def run(inputs):
        feed = {s["name"]: np.ascontiguousarray(a) for s, a in zip(metadata["inputs"], inputs) if s["name"] in names}
        return tuple(session.run([o["name"] for o in metadata["outputs"]], feed))

    return ExportedModel(path, metadata, run, f"onnxruntime {ort.__version__}")


def _existing(path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such exported model")
    return path


def _is_zip(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(4) == b"PK\x03\x04"


def _parse_metadata(path: Path, text: str) -> dict:
    try:
        meta = json.loads(text) if text else None
    except json.JSONDecodeError as exc:
        raise ExportError(f"{path}: its socialpose metadata is not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(meta, dict) or meta.get("format") != EXPORT_FORMAT:
        raise ExportError(f"{path}: not a socialpose export (no {EXPORT_FORMAT} metadata)")
    for key in ("config", "protocol", "inputs", "outputs", "num_agents", "frame"):
        if key not in meta:
            raise ExportError(f"{path}: its metadata lacks {key!r}")
    return meta


def _require(name: str):
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError:
        raise ExportError(f"the onnx format needs the {name} package (pip install 'socialpose[onnx]')") from None


# -- export and check ----------------------------------------------------------------------------


def export_checkpoint(checkpoint, format: str, out, num_agents: int = DEFAULT_AGENTS, scenes: Optional[Sequence] = None,
                      check_scenes: int = 16, atol: float = 1e-4, fps: Optional[float] = None) -> ExportReport:
    """Export ``checkpoint`` (a file or model folder) to ``out`` and check the written file.

    ``num_agents``: the agent slots of the scene shape family (scenes with fewer are padded);
    ``scenes``: the test scenes of the check (default: ``check_scenes`` synthetic scenes at the
    checkpoint's protocol and skeleton); scenes with more agents than ``num_agents`` are skipped.
    """
    from socialpose_core.predictor import Predictor

    if format not in FORMATS:
        raise ExportError(f"--format {format!r}: expected one of {', '.join(FORMATS)}")
    if not 1 <= int(num_agents) <= 256:
        raise ExportError(f"--agents {num_agents}: expected 1 to 256 agent slots")
    predictor = Predictor.from_checkpoint(checkpoint, fps=fps, device="cpu")
    config = predictor.config
    refusal = NOT_EXPORTABLE[format].get(config.backbone)
    if refusal:
        raise ExportError(f"{predictor.path}: backbone {config.backbone} does not export to {format}: {refusal}")
    if format == "onnx":
        _require("onnx"), _require("onnxruntime")
    pool = list(scenes) if scenes is not None else synthetic_scenes(predictor, check_scenes, num_agents)
    check = [s for s in pool if s.num_agents <= num_agents][:check_scenes]
    if not check:
        raise ExportError(f"none of the {len(pool)} test scenes has at most {num_agents} agents; raise --agents")
    expected = predictor.predict_many(check)  # also checks the scenes' protocol, pose and skeleton
    module, metadata = build_export(predictor, num_agents)
    metadata["checkpoint"] = {"path": str(predictor.path), "sha256": file_sha256(predictor.path)}
    out = Path(out)
    example = [torch.from_numpy(a) for a in scene_inputs(check[:TRACE_BATCH], metadata)]
    _write(module, example, metadata, format, out)
    try:
        exported = load_exported(out)
        diff = compare_with_predictor(exported, check, expected)
    except Exception:
        out.unlink(missing_ok=True)
        raise
    if not diff <= atol:
        out.unlink(missing_ok=True)
        raise ExportError(f"{config.backbone} exported to {format} differs from the Predictor by {diff:.3g} "
                          f"(tolerance {atol:g}) on its {len(check)} test scenes; nothing written")
    return ExportReport(path=out, format=format, backbone=config.backbone, pose=config.pose, num_agents=num_agents,
                        modes=metadata["modes"], scenes_checked=len(check), max_abs_diff=float(diff), atol=atol,
                        runtime=exported.runtime)


def build_export(predictor, num_agents: int) -> tuple[ExportModule, dict]:
    """The module to trace and the metadata the file will carry."""
    from socialpose_core.plugins import get_manager

    config = predictor.config
    spec = get_manager().backbone(config.backbone)
    stochastic = spec.has("stochastic")
    module = ExportModule(predictor.model.cpu(), config, num_agents, predictor.primary_only, stochastic)
    # recurrent backbones reach their shared pooling through plain references, which the tracer
    # records as constants; a constant may not require grad
    module.requires_grad_(False).eval()  # eval throughout: the ONNX exporter restores the mode it found
    modes = predictor.num_modes
    p = predictor.protocol
    metadata = {
        "format": EXPORT_FORMAT,
        "backbone": config.backbone,
        "config": config.to_dict(),
        "protocol": {"obs_len": p.obs_len, "pred_len": p.pred_len, "fps": p.fps, "units": p.units},
        "num_agents": int(num_agents),
        "modes": modes,
        "primary_only": predictor.primary_only,
        "inputs": input_spec(config, num_agents, stochastic),
        "outputs": output_spec(num_agents, modes, p.pred_len),
        "frame": FRAME,
        "torch": torch.__version__,
    }
    return module, metadata


def _write(module: ExportModule, example: list, metadata: dict, format: str, out: Path):
    """Trace ``module`` on ``example`` and write it to ``out`` atomically, the metadata inside."""
    import warnings

    out.parent.mkdir(parents=True, exist_ok=True)
    # a private folder beside the target, the file under its final name (TorchScript names its
    # archive's root folder after the file), moved into place once complete
    folder = tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.")
    tmp = os.path.join(folder, out.name)
    text = json.dumps(metadata, sort_keys=True)
    try:
        with traceable(), torch.no_grad(), warnings.catch_warnings():
            # the tracer's and exporter's warnings (frozen Python values, the exporter's deprecation)
            # say what the check after writing verifies
            for category in (torch.jit.TracerWarning, DeprecationWarning, UserWarning):
                warnings.simplefilter("ignore", category)
            if format == "torchscript":
                traced = torch.jit.trace(module, tuple(example), check_trace=False, strict=False)
                torch.jit.save(traced, tmp, _extra_files={METADATA_FILE: text})
            else:
                _write_onnx(module, example, metadata, tmp, text)
        os.replace(tmp, out)
    except ExportError:
        raise
    except Exception as exc:
        raise ExportError(f"{metadata['backbone']} does not trace to {format}: {type(exc).__name__}: "
                          f"{str(exc).splitlines()[0] if str(exc) else ''}") from exc
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _write_onnx(module, example, metadata, tmp: str, text: str):
    onnx = _require("onnx")
    names = [s["name"] for s in metadata["inputs"]]
    outputs = [s["name"] for s in metadata["outputs"]]
    dynamic = {name: {0: "B"} for name in names + outputs}
    # the TorchScript-based exporter: it keeps the dynamic batch of a traced graph; the
    # torch.export-based one (dynamo=True) refuses several backbones (docs/export.md)
    with _onnx_symbolics():
        torch.onnx.export(module, tuple(example), tmp, input_names=names, output_names=outputs, dynamic_axes=dynamic,
                          opset_version=ONNX_OPSET, dynamo=False)
    model = _bool_eyelike_as_float(onnx.load(tmp))
    entry = model.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, text
    onnx.save(model, tmp)


@contextlib.contextmanager
def _onnx_symbolics():
    """ONNX for two operators the exporter lacks: ``cummax`` (EqMotion's last-observed step) and
    integer ``xor`` (the counter-based noise of ``modules.scene_normal``)."""
    from torch.onnx import register_custom_op_symbolic, unregister_custom_op_symbolic

    def cummax(g, x, dim):
        # x [..., T] along the last axis: the max over j <= i of a [..., T, T] view masked by a lower triangle
        axis = torch.onnx.symbolic_helper._get_const(dim, "i", "dim")
        rank = torch.onnx.symbolic_helper._get_tensor_rank(x)
        if rank is None or axis not in (-1, rank - 1):
            raise ExportError("cummax over another axis than the last has no ONNX form here")
        length = g.op("Slice", g.op("Shape", x), g.op("Constant", value_t=torch.tensor([-1])),
                      g.op("Constant", value_t=torch.tensor([2**62])))
        square = g.op("Concat", length, length, axis_i=0)
        ones = g.op("ConstantOfShape", square, value_t=torch.tensor([1], dtype=torch.int64))
        lower = g.op("Cast", g.op("Trilu", ones, upper_i=0), to_i=9)  # bool [T, T]: j <= i
        rows = g.op("Unsqueeze", x, g.op("Constant", value_t=torch.tensor([-2])))  # [..., 1, T]
        low = g.op("Constant", value_t=torch.tensor(torch.iinfo(torch.int64).min))
        masked = g.op("Where", lower, rows, g.op("CastLike", low, x))
        values = g.op("ReduceMax", masked, g.op("Constant", value_t=torch.tensor([-1])), keepdims_i=0)
        indices = g.op("ArgMax", masked, axis_i=-1, keepdims_i=0, select_last_index_i=1)
        return values, indices

    def xor(g, a, b):
        return g.op("BitwiseXor", a, b)

    ops = {"aten::cummax": cummax, "aten::__xor_": xor, "aten::__xor__": xor, "aten::bitwise_xor": xor}
    for name, fn in ops.items():
        register_custom_op_symbolic(name, fn, ONNX_OPSET)
    try:
        yield
    finally:
        for name in ops:
            unregister_custom_op_symbolic(name, ONNX_OPSET)


def _bool_eyelike_as_float(model):
    """onnxruntime has no boolean EyeLike kernel (``torch.eye(n, dtype=torch.bool)``, e.g. AutoBots'
    social attention): each becomes an EyeLike of its input cast to float, cast back to bool."""
    import onnx
    from onnx import TensorProto, helper

    inferred = onnx.shape_inference.infer_shapes(model).graph
    types = {v.name: v.type.tensor_type.elem_type for v in [*inferred.value_info, *inferred.input, *inferred.output]}
    graph = model.graph
    for i in reversed(range(len(graph.node))):
        node = graph.node[i]
        if node.op_type != "EyeLike" or types.get(node.output[0]) != TensorProto.BOOL:
            continue
        source, out = node.input[0], node.output[0]
        del node.attribute[:]
        node.input[0], node.output[0] = f"{source}__{node.name}__float", f"{out}__float"
        node.attribute.append(helper.make_attribute("dtype", TensorProto.FLOAT))
        graph.node.insert(i + 1, helper.make_node("Cast", [node.output[0]], [out], to=TensorProto.BOOL,
                                                  name=f"{node.name}__to_bool"))
        graph.node.insert(i, helper.make_node("Cast", [source], [node.input[0]], to=TensorProto.FLOAT,
                                              name=f"{node.name}__to_float"))
    return model


def compare_with_predictor(exported: ExportedModel, scenes: Sequence, expected: Sequence) -> float:
    """The largest |exported - Predictor| over the scenes' trajectories and probabilities, given
    the Predictor's ``expected`` predictions of ``scenes`` (inf where the two disagree on which
    agents are predicted)."""
    worst = 0.0
    for start in range(0, len(scenes), 7):  # several batch sizes: the batch dimension is dynamic
        chunk = scenes[start:start + 7]
        traj, probs, valid = exported.predict_scenes(chunk)
        for b, (scene, want) in enumerate(zip(chunk, expected[start:start + 7])):
            k = scene.num_agents
            if not np.array_equal(valid[b, :k], want.valid) or valid[b, k:].any():
                return math.inf
            ok = want.valid
            if ok.any():
                worst = max(worst, float(np.abs(traj[b, :k][ok] - want.traj[ok]).max()),
                            float(np.abs(probs[b, :k][ok] - want.probs[ok]).max()))
    return worst


def synthetic_scenes(predictor, count: int, num_agents: int, seed: int = 0) -> list:
    """Random-walk scenes at the predictor's protocol and skeleton, 1 to ``num_agents`` agents,
    with late-appearing agents, gaps, occluded joints and one standing primary (no heading)."""
    from socialpose_core.scene import Scene, SceneMeta
    from socialpose_core.skeletons import get_skeleton

    rng = np.random.default_rng(seed)
    p, config = predictor.protocol, predictor.config
    t = p.seq_len
    scenes = []
    for i in range(count):
        n = int(rng.integers(1, num_agents + 1)) if i else num_agents
        start = rng.normal(0, 3, (n, 1, 2))
        vel = rng.normal(0, 0.6, (n, 1, 2)) + rng.normal(0, 0.05, (n, t, 2)).cumsum(1)
        if i == 1:
            vel[0] = 0.0  # a standing primary: the heading normalisation has nothing to turn by
        traj = start + (vel / p.fps).cumsum(1)
        valid = np.ones((n, t), bool)
        if n > 1:
            valid[1, : int(rng.integers(1, p.obs_len))] = False
        if n > 2:
            valid[2, p.obs_len - 1] = False  # not seen now: not predicted
        if n > 3:
            valid[3, int(rng.integers(0, p.obs_len))] = False  # a gap
        kw, meta_kw = {}, {}
        if config.pose != "none":
            j = get_skeleton(config.skeleton).num_joints
            c = 3 if config.pose == "3d" else 2
            scale = 0.3 if config.pose == "3d" else 30.0
            kw[f"pose{config.pose}"] = rng.normal(0, scale, (n, t, j, c))
            kw[f"joint_valid{config.pose}"] = rng.random((n, t, j)) > 0.15
            meta_kw[f"skeleton{config.pose}"] = config.skeleton
        scenes.append(Scene(traj=traj, valid=valid, agent_class=(rng.random(n) < 0.2).astype(np.int64),
                            meta=SceneMeta(dataset="export-check", scene_id=f"check-{i}", protocol=p,
                                           pose2d_scale=100.0, **meta_kw), **kw))
    return scenes
