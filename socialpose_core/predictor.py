"""The Predictor API: a trained checkpoint as a function from observed scenes to predicted futures.

This is what robotics users call (``docs/predictor.md``)::

    from socialpose_core.predictor import Predictor

    predictor = Predictor.from_checkpoint("runs/my-run/pose")     # a file or a model folder
    predictor = Predictor.from_pretrained("vanilla_lstm-3d-bandai")  # or a model of the zoo (docs/zoo.md)
    scene = predictor.make_scene(positions, pose3d=pose)           # positions [N, T_obs, 2]
    out = predictor.predict(scene, dt=0.25)                        # every agent, original frame
    out.most_likely()                                              # [N, T, 2]

``predict`` returns predictions for every agent of the scene, in the scene's own (world) frame,
at the checkpoint's protocol (``pred_len`` steps of ``1 / fps`` seconds) or, with ``dt=``, at the
caller's time step (linear interpolation from the agent's last observed position over the same
horizon). A primary-only model (one that predicts only agent 0 of a scene) is run once per agent,
with that agent as the primary, all in one batch. ``predict_many`` batches many scenes. Models run
under ``torch.inference_mode`` in eval mode; the results are numpy arrays.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional, Sequence

import attrs
import numpy as np
import torch

from socialpose_core.scene import Protocol, Scene, SceneError, SceneMeta


@attrs.define(eq=False)
class Predictions:
    """The predicted futures of one scene's agents, in the scene's original frame.

    traj [N, K, T, 2]: K modes of T future positions, the first ``dt`` seconds after the last
    observed step; probs [N, K]: each mode's probability (softmax of the model's mode logits);
    valid [N]: the agent is predicted (an agent not observed at the last observed step, or not
    predicted by the model, is False and its rows are NaN); last_obs [N, 2]: each agent's last
    observed position (the time-0 anchor that ``resample`` interpolates from).
    """

    traj: np.ndarray
    probs: np.ndarray
    valid: np.ndarray
    last_obs: np.ndarray
    dt: float
    scene_id: str = ""

    @property
    def num_agents(self) -> int:
        return self.traj.shape[0]

    @property
    def num_modes(self) -> int:
        return self.traj.shape[1]

    @property
    def num_steps(self) -> int:
        return self.traj.shape[2]

    @property
    def horizon_s(self) -> float:
        return self.num_steps * self.dt

    @property
    def times(self) -> np.ndarray:
        """[T] seconds after the last observed step of each predicted position."""
        return self.dt * np.arange(1, self.num_steps + 1)

    def most_likely(self) -> np.ndarray:
        """[N, T, 2]: each agent's most probable mode (NaN for agents not predicted)."""
        best = self.probs.argmax(-1) if self.num_modes else np.zeros(self.num_agents, np.int64)
        return self.traj[np.arange(self.num_agents), best]

    def resample(self, dt: float, horizon_s: Optional[float] = None) -> "Predictions":
        """The same futures every ``dt`` seconds, by linear interpolation in time.

        The new steps are ``dt, 2 dt, …`` up to the prediction's horizon (or ``horizon_s`` when
        shorter); between the last observed position (time 0) and the first predicted step the
        path is interpolated from ``last_obs``. Nothing is extrapolated beyond the horizon.
        """
        if not dt > 0:
            raise SceneError(f"resample: dt must be > 0, got {dt}")
        horizon = self.horizon_s if horizon_s is None else min(float(horizon_s), self.horizon_s)
        steps = int(math.floor(horizon / dt + 1e-6))
        t_new = dt * np.arange(1, steps + 1)
        # source knots: time 0 (last observation), dt_src … T dt_src
        knots = np.concatenate([np.broadcast_to(self.last_obs[:, None, None], (self.num_agents, self.num_modes, 1, 2)),
                                self.traj], axis=2)
        s = t_new / self.dt
        i0 = np.clip(np.floor(s + 1e-9).astype(np.int64), 0, self.num_steps - 1) if steps else np.zeros(0, np.int64)
        w = (s - i0)[None, None, :, None]
        traj = (1 - w) * knots[:, :, i0] + w * knots[:, :, i0 + 1]
        return attrs.evolve(self, traj=traj.astype(np.float32), dt=float(dt))


def _checkpoint_protocol(config: dict) -> tuple[Optional[float], str]:
    """Frame rate and units of the data a checkpoint was trained on: the config's ``fps`` when it
    records one, else the protocol of its dataset reader (with the reader's ``fps`` option when
    the run gave one). (None, "m") when no registered reader describes the data."""
    from socialpose_core.plugins import get_manager

    name = str(config.get("data", "")).partition(":")[0]
    spec = get_manager().datasets.get(name)
    units = spec.protocol.units if spec is not None else "m"
    if config.get("fps"):
        return float(config["fps"]), units
    if spec is None:
        return None, units
    options = config.get("data_options") or {}
    try:
        return float(options.get("fps", spec.protocol.fps)), units
    except (TypeError, ValueError):
        return None, units


def _label(config) -> str:
    return f"{config.backbone} ({'trajectory only' if config.pose == 'none' else config.pose + ' pose'})"


class Predictor:
    """A trained model wrapped for online use; see the module docstring and docs/predictor.md.

    ``Predictor(model, config, protocol)`` wraps a model already in memory (``config`` is its
    ``TrainConfig``); ``from_checkpoint`` loads one. ``batch_size`` caps the scenes (or, for a
    primary-only model, the re-rooted scenes) per forward pass.
    """

    def __init__(self, model, config, protocol: Protocol, batch_size: int = 256, device=None, name: str = ""):
        from socialpose_core.plugins import get_manager

        if (protocol.obs_len, protocol.pred_len) != (config.obs_len, config.pred_len):
            raise SceneError(f"predictor: protocol {protocol.describe()} differs from the model's "
                             f"{config.obs_len} + {config.pred_len} steps")
        from socialpose_core.engine import device as devices

        # None: the runtime's device (the CPU unless a command's --device says otherwise); a string
        # may be auto, cpu, cuda or cuda:N (a DeviceError where this machine lacks it)
        self.device = devices.current().device if device is None else (
            devices.resolve_device(device) if isinstance(device, str) else torch.device(device))
        self.model = model.to(self.device).eval()
        self.config = config
        self.protocol = protocol
        self.batch_size = int(batch_size)
        self.name = name or _label(config)
        self.path: Optional[Path] = None
        self.primary_only = get_manager().backbone(config.backbone).has("primary_only")

    def _autocast(self):
        """The runtime's autocast (--precision) when it computes on this predictor's device type."""
        import contextlib

        from socialpose_core.engine import device as devices

        runtime = devices.current()
        return runtime.autocast() if runtime.device.type == self.device.type else contextlib.nullcontext()

    @classmethod
    def from_checkpoint(cls, path, fps: Optional[float] = None, batch_size: int = 256, device=None) -> "Predictor":
        """Load a checkpoint file, a model folder (its best checkpoint) or ``zoo:NAME`` (the zoo).

        ``fps`` is the frame rate the model was trained at; it is read from the checkpoint's
        config (its dataset's protocol) and needs passing only for data no reader describes.
        ``device``: auto, cpu, cuda, cuda:N or a torch.device (None: the runtime's, the CPU by
        default); the float32 weights load onto it whatever device trained them.
        """
        from socialpose_core.engine.checkpoint import Checkpoint, CheckpointError, resolve_checkpoint_path

        ck = Checkpoint(resolve_checkpoint_path(path))
        config = ck.train_config()
        if not config.obs_len or not config.pred_len:
            raise CheckpointError(f"{ck.path}: the checkpoint does not record its protocol (obs_len / pred_len)")
        saved_rate, units = _checkpoint_protocol(ck.config)
        rate = fps or saved_rate
        if not (rate and math.isfinite(rate) and rate > 0):
            raise CheckpointError(f"{ck.path}: cannot tell the frame rate of its data {config.data!r}; "
                                  "pass fps= to Predictor.from_checkpoint")
        _, model = ck.build_model(config)
        protocol = Protocol(config.obs_len, config.pred_len, float(rate), units)
        predictor = cls(model, config, protocol, batch_size=batch_size, device=device)
        predictor.path = ck.path
        return predictor

    @classmethod
    def from_pretrained(cls, name: str, batch_size: int = 256, device=None) -> "Predictor":
        """A model of the installed model zoo by its name (``socialpose zoo`` lists them), e.g.
        ``"vanilla_lstm-3d-bandai"``: ``from_checkpoint("zoo:" + name)``. Nothing is downloaded;
        without the zoo distribution installed this is a CheckpointError saying so."""
        location = name if name.startswith("zoo:") else f"zoo:{name}"
        predictor = cls.from_checkpoint(location, batch_size=batch_size, device=device)
        predictor.name = location[len("zoo:"):]
        return predictor

    # ------------------------------------------------------------------------------------------
    @property
    def pose(self) -> str:
        """The pose kind the model reads: "none", "2d" or "3d"."""
        return self.config.pose

    @property
    def skeleton(self) -> Optional[str]:
        return self.config.skeleton

    @property
    def horizon_s(self) -> float:
        return self.protocol.pred_len / self.protocol.fps

    @property
    def num_modes(self) -> int:
        """K, the modes the model predicts for each agent (found by running it once on a probe scene)."""
        return self._modes()

    @property
    def history_s(self) -> float:
        """Seconds spanned by the observed window (first to last observed step)."""
        return (self.protocol.obs_len - 1) / self.protocol.fps

    def make_scene(self, positions, valid=None, pose3d=None, joint_valid3d=None, pose2d=None, joint_valid2d=None,
                   pose2d_scale: float = 1.0, agent_class=None, scene_id: str = "live") -> Scene:
        """A scene at this predictor's protocol and skeleton from raw observed arrays (see ``make_scene``)."""
        return make_scene(positions, self.protocol, valid=valid, pose3d=pose3d, joint_valid3d=joint_valid3d,
                          skeleton3d=self.skeleton if self.pose == "3d" else "h36m_17", pose2d=pose2d,
                          joint_valid2d=joint_valid2d, skeleton2d=self.skeleton if self.pose == "2d" else None,
                          pose2d_scale=pose2d_scale, agent_class=agent_class, scene_id=scene_id)

    def predict(self, scene: Scene, dt: Optional[float] = None) -> Predictions:
        """Predictions for every agent of ``scene`` (original frame); at ``dt`` seconds when given."""
        return self.predict_many([scene], dt=dt)[0]

    def predict_many(self, scenes: Sequence[Scene], dt: Optional[float] = None) -> list[Predictions]:
        """``predict`` for many scenes, batched; the results are in the order of ``scenes``."""
        from socialpose_core.engine.trainer import make_batch

        scenes = list(scenes)
        for s in scenes:
            self._check(s)
        obs = self.protocol.obs_len
        # the scenes the model runs on: each scene as it is, or (primary-only) once per observed agent
        jobs: list[tuple[int, Scene, Optional[int]]] = []  # (scene index, scene to run, agent it predicts)
        for i, s in enumerate(scenes):
            if not self.primary_only:
                jobs.append((i, s, None))
                continue
            for a in np.flatnonzero(s.valid[:, obs - 1]):
                jobs.append((i, s if a == 0 else _rerooted(s, int(a)), int(a)))
        out = [self._empty(s) for s in scenes]
        with torch.inference_mode():
            for start in range(0, len(jobs), self.batch_size):
                chunk = jobs[start:start + self.batch_size]
                batch = make_batch(self.config, [j[1] for j in chunk]).to(self.device)
                with self._autocast():
                    pred = self.model(batch)
                pred = pred.to_original(batch)
                traj = pred.traj.float().cpu().numpy()
                probs = torch.softmax(pred.mode_logits.float(), -1).cpu().numpy()
                ok = (pred.pred_valid & batch.agent_valid & batch.obs_valid[:, :, -1]).cpu().numpy()
                if ok.any() and not np.isfinite(traj[ok]).all():
                    b = int(np.flatnonzero(~np.isfinite(traj).reshape(len(chunk), -1).all(1) & ok.any(1))[0])
                    raise SceneError(f"{self.config.backbone} predicted NaN or inf for scene {chunk[b][1].meta.scene_id}")
                for b, (i, s, agent) in enumerate(chunk):
                    target = out[i]
                    if agent is None:
                        n = s.num_agents
                        keep = ok[b, :n]
                        target.traj[keep] = traj[b, :n][keep]
                        target.probs[keep] = probs[b, :n][keep]
                        target.valid[:] = keep
                    elif ok[b, 0]:
                        target.traj[agent] = traj[b, 0]
                        target.probs[agent] = probs[b, 0]
                        target.valid[agent] = True
        if dt is not None:
            out = [p.resample(dt) for p in out]
        return out

    # ------------------------------------------------------------------------------------------
    def _check(self, scene: Scene):
        p, mine = scene.meta.protocol, self.protocol
        if (p.obs_len, p.pred_len) != (mine.obs_len, mine.pred_len) or abs(p.fps - mine.fps) > 1e-6 * mine.fps:
            raise SceneError(f"scene {scene.meta.scene_id}: protocol {p.describe()}, the model needs "
                             f"{mine.describe()}; build the scene with predictor.make_scene or resample its tracks")
        if self.pose != "none":
            if not scene.has_pose(self.pose):
                raise SceneError(f"scene {scene.meta.scene_id}: the model reads {self.pose} pose, the scene has none")
            have = getattr(scene.meta, f"skeleton{self.pose}")
            if self.skeleton and have != self.skeleton:
                raise SceneError(f"scene {scene.meta.scene_id}: {self.pose} skeleton {have!r}, the model reads {self.skeleton!r}")

    def _empty(self, scene: Scene) -> Predictions:
        n, obs = scene.num_agents, self.protocol.obs_len
        k = self._modes()
        last = np.where(scene.valid[:, obs - 1, None], scene.traj[:, obs - 1], np.nan).astype(np.float32)
        return Predictions(traj=np.full((n, k, self.protocol.pred_len, 2), np.nan, np.float32),
                           probs=np.full((n, k), np.nan, np.float32), valid=np.zeros(n, bool), last_obs=last,
                           dt=self.protocol.dt, scene_id=scene.meta.scene_id)

    def _modes(self) -> int:
        if not hasattr(self, "_num_modes"):
            from socialpose_core.engine.trainer import make_batch

            probe = _probe_scene(self.protocol, self.config)
            with torch.inference_mode():
                self._num_modes = int(self.model(make_batch(self.config, [probe]).to(self.device)).traj.shape[2])
        return self._num_modes

    def __repr__(self) -> str:
        return f"Predictor({self.name}, {self.protocol.describe()})"


def _rerooted(scene: Scene, agent: int) -> Scene:
    """``scene`` with ``agent`` moved to index 0 (the primary), the others after it in order."""
    order = np.array([agent] + [i for i in range(scene.num_agents) if i != agent])
    kw = {}
    for kind in ("3d", "2d"):
        if scene.has_pose(kind):
            kw[f"pose{kind}"] = getattr(scene, f"pose{kind}")[order]
            kw[f"joint_valid{kind}"] = getattr(scene, f"joint_valid{kind}")[order]
    meta = attrs.evolve(scene.meta, scene_id=f"{scene.meta.scene_id}/as{agent}")
    return Scene(traj=scene.traj[order], valid=scene.valid[order], meta=meta, agent_class=scene.agent_class[order], **kw)


def _probe_scene(protocol: Protocol, config) -> Scene:
    from socialpose_core.skeletons import get_skeleton

    t = protocol.seq_len
    traj = np.zeros((1, t, 2), np.float32)
    traj[0, :, 0] = np.arange(t) * 0.5
    kw, meta_kw = {}, {}
    if config.pose != "none":
        j = get_skeleton(config.skeleton).num_joints
        kw[f"pose{config.pose}"] = np.zeros((1, t, j, 3 if config.pose == "3d" else 2), np.float32)
        meta_kw[f"skeleton{config.pose}"] = config.skeleton
    return Scene(traj=traj, valid=np.ones((1, t), bool),
                 meta=SceneMeta(dataset="probe", scene_id="probe", protocol=protocol, **meta_kw), **kw)


def make_scene(positions, protocol: Protocol, valid=None, pose3d=None, joint_valid3d=None, skeleton3d: str = "h36m_17",
               pose2d=None, joint_valid2d=None, skeleton2d: Optional[str] = None, pose2d_scale: float = 1.0,
               agent_class=None, scene_id: str = "live", dataset: str = "live") -> Scene:
    """A Scene from raw observed arrays, its future steps left unknown.

    positions [N, T_obs, 2] (metres, world frame; NaN marks a missing observation), or
    [N, obs_len + pred_len, 2] when the future is known too; valid [N, T] optional (default: the
    finite positions); pose3d [N, T, J, 3] pelvis-relative metres, z up (``skeleton3d``, default
    h36m_17); pose2d [N, T, J, 2] pelvis-relative pixels (``skeleton2d``, divided by
    ``pose2d_scale``). Agent 0 is the primary and must be observed at the last observed step.
    """
    pos = np.asarray(positions, dtype=np.float32)
    if pos.ndim != 3 or pos.shape[2] != 2:
        raise SceneError(f"make_scene: positions must be [N, T_obs, 2], got {pos.shape}")
    n, t, _ = pos.shape
    obs, total = protocol.obs_len, protocol.seq_len
    if t not in (obs, total):
        raise SceneError(f"make_scene: positions have {t} steps; the protocol observes {obs} "
                         f"(or {total} with the future) at {protocol.fps:g} fps")
    ok = np.isfinite(pos).all(-1) if valid is None else (np.asarray(valid, bool) & np.isfinite(pos).all(-1))
    if ok.shape != (n, t):
        raise SceneError(f"make_scene: valid must be [{n}, {t}], got {ok.shape}")
    if not ok[0, obs - 1]:
        raise SceneError("make_scene: agent 0 (the primary) must be observed at the last observed step")

    def pad(a, fill=0.0):
        if a is None or a.shape[1] == total:
            return a
        extra = np.full((a.shape[0], total - a.shape[1]) + a.shape[2:], fill, dtype=a.dtype)
        return np.concatenate([a, extra], axis=1)

    traj = pad(np.where(ok[..., None], pos, 0.0).astype(np.float32))
    ok = pad(ok, False)
    kw, meta_kw = {}, {}
    for kind, pose, jv, skeleton in (("3d", pose3d, joint_valid3d, skeleton3d), ("2d", pose2d, joint_valid2d, skeleton2d)):
        if pose is None:
            continue
        pose = np.asarray(pose, np.float32)
        if pose.ndim != 4 or pose.shape[:2] != (n, t):
            raise SceneError(f"make_scene: pose{kind} must be [{n}, {t}, J, {3 if kind == '3d' else 2}], got {pose.shape}")
        if skeleton is None:
            raise SceneError(f"make_scene: pose{kind} given without skeleton{kind}")
        jv = np.isfinite(pose).all(-1) if jv is None else (np.asarray(jv, bool) & np.isfinite(pose).all(-1))
        kw[f"pose{kind}"] = pad(np.where(jv[..., None], pose, 0.0).astype(np.float32))
        kw[f"joint_valid{kind}"] = pad(jv, False)
        meta_kw[f"skeleton{kind}"] = skeleton
    meta = SceneMeta(dataset=dataset, scene_id=scene_id, protocol=protocol, pose2d_scale=pose2d_scale, **meta_kw)
    return Scene(traj=traj, valid=ok, meta=meta, agent_class=agent_class, **kw)
