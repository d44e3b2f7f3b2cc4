"""Parity with the reference implementations: the same weights, the same scenes, the same outputs.

    python benchmarks/parity.py --references DIR [--data PATH] [--per-file 12]
    python benchmarks/parity.py --write-pins      (regenerates tests/fixtures/parity/*.safetensors)
    python benchmarks/parity.py --report-only     (rewrites parity.md from benchmarks/results/parity.json)

``DIR`` holds public copies of the two references (never part of this repository)::

    git clone https://github.com/vita-epfl/trajnetplusplusbaselines DIR/trajnetplusplusbaselines
    git clone https://github.com/roggirg/AutoBots DIR/AutoBots

They are imported from there at run time; none of their code is copied here. For each backbone the
reference model is built with its published configuration (Trajnet++ README runs; the AutoBots
README's TrajNet++ command) and its own initialisation under a fixed seed; ``map_lstm`` and
``map_autobot`` set every parameter of ours from the reference's by name and shape (the few that
have no counterpart, or none that matters, are named in their docstrings). The same real Trajnet++
scenes are given to both, in each one's input format and in the same coordinates (ours: the
primary at the origin, heading +x), in eval mode without sampling; the outputs compared are the
predicted positions (AutoBots: each mode's means, scales, correlations and the mode prior). Also
compared: the LSTMs' teacher-forced training forward and AutoBots' training loss terms. Results:
benchmarks/parity.md and benchmarks/results/parity.json.

Scene selection is the reference's, done here on both sides alike: the Trajnet++ LSTMs keep the
pedestrians that come within 6 m of the primary (``drop_distant``); AutoBots keeps the 6 nearest
(its ``create_data_npys.drop_distant``), padded to 6 — both over the observed frames (``min_distance``).

The pinned outputs of tests/test_parity_pins.py are written by ``--write-pins`` from our code alone.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))

from rows import SHARED_DATA  # noqa: E402

TOLERANCE = 1e-5
FILES = ("biwi_hotel", "crowds_zara01", "crowds_zara03", "crowds_students001")
PINS = REPO / "tests" / "fixtures" / "parity"
HOW_TO_GET = ("parity.py needs the reference implementations: git clone https://github.com/vita-epfl/"
              "trajnetplusplusbaselines and https://github.com/roggirg/AutoBots into one folder DIR, then "
              "python benchmarks/parity.py --references DIR")

# the reference runs compared (Trajnet++ README; AutoBots README, TrajNet++ command), and ours alike
LSTM_RUNS = {
    "vanilla_lstm": dict(type="vanilla"),
    "social_lstm": dict(type="social", n=16, embedding_arch="two_layer", layer_dims=[1024]),
    "directional_lstm": dict(type="directional", n=12, embedding_arch="one_layer"),
}
AUTOBOT_RUN = dict(d_k=128, _M=5, c=6, T=12, L_enc=2, dropout=0.1, k_attr=2, map_attr=0, num_heads=16, L_dec=2,
                   tx_hidden_size=384, use_map_lanes=False, num_agent_types=1, predict_yaw=False)


class ParityError(RuntimeError):
    """A reference that cannot be imported or a weight that does not map: one line saying which."""


# -- the references ---------------------------------------------------------------------------------


def git_commit(path: Path) -> str:
    try:
        out = subprocess.run(["git", "-C", str(path), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return "unknown (not a git checkout)"
    return out.stdout.strip() if out.returncode == 0 else "unknown (not a git checkout)"


def _bare_package(name: str, path: Path):
    """Register ``name`` as a package at ``path`` without running its __init__ (which imports the
    reference's other models and their dependencies)."""
    if name not in sys.modules:
        module = types.ModuleType(name)
        module.__path__ = [str(path)]
        sys.modules[name] = module


def import_trajnetpp(root: Path):
    """trajnetbaselines.lstm's ``lstm`` and ``gridbased_pooling`` modules from ``root``."""
    base = root / "trajnetbaselines"
    if not (base / "lstm" / "lstm.py").is_file():
        raise ParityError(f"{base / 'lstm' / 'lstm.py'} not found: clone vita-epfl/trajnetplusplusbaselines "
                          f"into {root}")
    os.environ.setdefault("MPLBACKEND", "Agg")
    try:
        import trajnetplusplustools  # noqa: F401
    except ImportError:
        # the reference imports it at module level for its data readers and plots, which the
        # model's forward pass never calls: an empty stand-in is enough to import the model
        stub = types.ModuleType("trajnetplusplustools")
        stub.show = types.ModuleType("trajnetplusplustools.show")
        sys.modules["trajnetplusplustools"] = stub
        sys.modules["trajnetplusplustools.show"] = stub.show
    _bare_package("trajnetbaselines", base)
    _bare_package("trajnetbaselines.lstm", base / "lstm")
    try:
        return (importlib.import_module("trajnetbaselines.lstm.lstm"),
                importlib.import_module("trajnetbaselines.lstm.gridbased_pooling"))
    except Exception as exc:  # noqa: BLE001 - any import failure of third-party code is reported as one line
        raise ParityError(f"importing trajnetbaselines.lstm from {base}: {type(exc).__name__}: {exc}") from None


def import_autobots(root: Path):
    """AutoBots' ``models.autobot_joint`` and ``utils.train_helpers`` (its losses) from ``root``."""
    if not (root / "models" / "autobot_joint.py").is_file():
        raise ParityError(f"{root / 'models' / 'autobot_joint.py'} not found: clone roggirg/AutoBots into {root}")
    sys.path.insert(0, str(root))
    try:
        return (importlib.import_module("models.autobot_joint"), importlib.import_module("utils.train_helpers"))
    except Exception as exc:  # noqa: BLE001
        raise ParityError(f"importing models.autobot_joint from {root}: {type(exc).__name__}: {exc}") from None
    finally:
        sys.path.remove(str(root))


# -- scenes -----------------------------------------------------------------------------------------


def load_scenes(data: Path, per_file: int) -> list:
    """The first ``per_file`` scenes (by scene number) of each of FILES with at least 2 agents, then
    the same scenes ``spaced``."""
    from socialpose_core.datasets.trajnetpp import load

    scenes = []
    for name in FILES:
        path = data / "trajdata" / "train" / f"{name}.ndjson"
        if not path.is_file():
            raise ParityError(f"{path} not found (pass --data, the trajnetpp-real folder of ../shared/data)")
        ds = load(path, {})
        every = sorted(ds.train + ds.val + ds.test, key=lambda s: int(s.meta.scene_id.rsplit("/", 1)[1]))
        scenes += [s for s in every if s.num_agents >= 2][:per_file]
    spaced_scenes = [spaced(s) for s in scenes]
    return scenes + [s for s in spaced_scenes if s.num_agents >= 2]


def spaced(scene, gap: float = 1.0):
    """The scene with fewer pedestrians, so that none of the reference grid's special cases (GridAudit)
    arises at the observed frames: the primary, then (nearest first) each neighbour observed at every
    observed frame that stays at least ``gap`` metres (in x or y) from every agent kept so far, at
    every frame both are known. Two agents that far apart never share a 0.6 m cell."""
    import attrs

    obs = scene.meta.protocol.obs_len
    keep = [0]
    for j in np.argsort(min_distance(scene), kind="stable"):
        if j == 0 or not scene.valid[j, :obs].all():
            continue
        both = scene.valid[keep] & scene.valid[j]
        apart = np.abs(scene.traj[keep] - scene.traj[j]).max(-1) >= gap
        if (apart | ~both).all():
            keep.append(int(j))
    out = keep_agents(scene, sorted(keep))
    return attrs.evolve(out, meta=attrs.evolve(scene.meta, scene_id=f"{scene.meta.scene_id}/spaced"))


def min_distance(scene, training: bool = False) -> np.ndarray:
    """[N] each agent's smallest distance to the primary over the frames both are known: the whole
    window for a training scene (as the references' trainers select), the observed frames for
    prediction (the future is unknown) — the two cases of ours (socialpose_core/neighbours.py), so
    that our model's own rule keeps every agent of the scenes selected here."""
    t = scene.traj.shape[1] if training else scene.meta.protocol.obs_len
    d = np.linalg.norm(scene.traj[:, :t] - scene.traj[:1, :t], axis=-1)
    return np.where(scene.valid[:, :t] & scene.valid[:1, :t], d, np.inf).min(axis=1)


def keep_agents(scene, index):
    import attrs

    index = np.asarray(index)
    return attrs.evolve(scene, traj=scene.traj[index], valid=scene.valid[index], agent_class=scene.agent_class[index])


def within(scene, radius: float = 6.0, training: bool = False):
    """Trajnet++'s ``drop_distant``: the pedestrians that come within ``radius`` of the primary."""
    return keep_agents(scene, np.flatnonzero(min_distance(scene, training) < radius))


def nearest(scene, count: int = 6, training: bool = False):
    """AutoBots' ``drop_distant``: the ``count`` agents nearest the primary (primary first)."""
    return keep_agents(scene, np.argsort(min_distance(scene, training), kind="stable")[:count])


def normalised(batch) -> torch.Tensor:
    """[B, N, T_obs, 2] the batch's observed positions, NaN where unknown (the references' format)."""
    return torch.where(batch.obs_valid[..., None], batch.obs_traj, torch.full_like(batch.obs_traj, float("nan")))


# -- our models -------------------------------------------------------------------------------------


def build_ours(backbone: str, config: dict, seed: int = 0):
    from socialpose_core.engine.config import resolve_config
    from socialpose_core.engine.trainer import make_model
    from socialpose_core.plugins import get_manager

    cls = get_manager().backbone(backbone)
    train_config = resolve_config(cls, pose="none", budget="small", backbone_config=config, seed=seed,
                                  obs_len=9, pred_len=12)
    return make_model(train_config).eval()


def assign(model: torch.nn.Module, values: dict):
    """Set ``model``'s parameters from ``values`` (name -> tensor); every parameter must be named and
    every shape must match."""
    params = dict(model.named_parameters())
    missing, unknown = sorted(set(params) - set(values)), sorted(set(values) - set(params))
    if missing or unknown:
        raise ParityError(f"weight mapping: ours has no reference value for {missing}; unknown names {unknown}")
    with torch.no_grad():
        for name, value in values.items():
            if tuple(value.shape) != tuple(params[name].shape):
                raise ParityError(f"weight mapping: {name} is {tuple(params[name].shape)} in ours, the reference "
                                  f"gives {tuple(value.shape)}")
            params[name].copy_(value)


# -- the Trajnet++ LSTMs ----------------------------------------------------------------------------


def build_trajnetpp(modules, backbone: str, seed: int):
    """The reference LSTM of ``backbone`` (LSTM_RUNS), initialised by its own code under ``seed``."""
    lstm, grid = modules
    run = LSTM_RUNS[backbone]
    torch.manual_seed(seed)
    pool = None
    if run["type"] != "vanilla":
        pool = grid.GridBasedPooling(type_=run["type"], hidden_dim=128, cell_side=0.6, n=run["n"], front=False,
                                     out_dim=256, embedding_arch=run["embedding_arch"], constant=0,
                                     pretrained_pool_encoder=None, norm=0, layer_dims=run.get("layer_dims"),
                                     latent_dim=16)
    return lstm.LSTM(embedding_dim=64, hidden_dim=128, pool=pool, goal_flag=False, goal_dim=64).eval()


def our_lstm_config(backbone: str) -> dict:
    run = LSTM_RUNS[backbone]
    config = dict(embedding=64, hidden=128)
    if run["type"] != "vanilla":
        config.update(pool_dim=256, n=run["n"], cell_side=0.6, latent=16, embedding_arch=run["embedding_arch"],
                      **({"layer_dim": run["layer_dims"][0]} if "layer_dims" in run else {}))
    return config


# ours -> the reference's parameter, by name (prefix swapped); the rest of the name is the same
LSTM_NAMES = (
    ("interaction.", "pool."),  # GridBasedPooling: hidden_dim_encoding, embedding.0 (and .2)
    ("sequence_encoder.input_embedding.", "input_embedding."),  # one InputEmbedding, shared (lstm.py:70)
    ("sequence_encoder.lstm.", "encoder."),
    ("decoder.lstm.", "decoder."),
    ("decoder.hidden2normal.", "hidden2normal."),
)


def map_lstm(ref, ours) -> dict:
    """Reference LSTM -> ours: name -> tensor for every parameter of ours.

    Hidden2Normal is Linear(hidden, 5) in the reference whatever the loss; an MSE model of ours
    keeps its two mean rows (the only ones the predicted positions read).
    """
    theirs = dict(ref.named_parameters())
    values = {}
    for name, p in ours.named_parameters():
        for mine, their in LSTM_NAMES:
            if name.startswith(mine):
                value = theirs.get(their + name[len(mine):])
                break
        else:
            value = None
        if value is None:
            raise ParityError(f"weight mapping: no reference parameter for ours {name}")
        if name.startswith("decoder.hidden2normal.") and value.shape[0] == 5 and p.shape[0] == 2:
            value = value[:2]
        values[name] = value
    return values


class GridAudit:
    """Counts, per scene, the reference grid's cases our pooling treats differently (parity.md)."""

    KINDS = {
        "shared_cell": "two neighbours in one cell of an agent's grid: Trajnet++ keeps the last one written "
                       "(gridbased_pooling.py:293), ours sums both (grid_pooling.py, `GridPooling.grid`: "
                       "`scatter_add`)",
        "corner_overwrite": "a neighbour in grid cell (0, 0) while another is outside the grid: Trajnet++ writes the "
                            "outside one's zero into cell 0 too (gridbased_pooling.py:281-293), which may erase it",
        "arrival": "a neighbour known at this step but not the previous one: Trajnet++ puts it in the grid "
                   "(its hidden state; relative velocity NaN -> 0, gridbased_pooling.py:140,166,249), ours leaves it "
                   "out until a displacement is known (grid_pooling.py, `GridPooling.cells`: a pair needs both agents "
                   "`present`, i.e. known at this step and the previous one)",
    }

    def __init__(self, grid_module):
        self.counts: dict[str, int] = {}
        self.cls = grid_module.GridBasedPooling
        self.original = self.cls.occupancy
        audit = self

        def occupancy(pool, obs, other_values=None, past_obs=None):
            audit.inspect(pool, obs, past_obs)
            return audit.original(pool, obs, other_values, past_obs)

        self.cls.occupancy = occupancy

    def close(self):
        self.cls.occupancy = self.original

    def inspect(self, pool, obs, past_obs):
        obs, past = obs[0], past_obs[0]  # one scene at a time: [N, 2]
        known, was = ~torch.isnan(obs).any(-1), ~torch.isnan(past).any(-1)
        if obs.shape[0] < 2:
            return
        rel = obs[None, :, :] - obs[:, None, :]  # j relative to i
        cell = rel / pool.cell_side + pool.n / 2
        inside = ((cell >= 0) & (cell < pool.n)).all(-1) & known[None, :] & known[:, None]
        inside.fill_diagonal_(False)
        ij = cell.nan_to_num(0).long().clamp(0, pool.n - 1)
        flat = ij[..., 0] * pool.n + ij[..., 1]
        for i in (known & was).nonzero().flatten().tolist():
            cells = flat[i][inside[i]]
            if cells.numel() != cells.unique().numel():
                self.counts["shared_cell"] = 1
            outside = (~inside[i]).sum() - 1  # minus i itself
            if bool((cells == 0).any()) and outside > 0:
                self.counts["corner_overwrite"] = 1
            if bool((inside[i] & ~was).any()):
                self.counts["arrival"] = 1


def every_agent_from_positions_2(ref, obs_len: int):
    """Diagnosis only: the reference with every agent's first decoder displacement starting from the
    encoder's one-step prediction of its last observed position (``positions[-2]``), where the
    reference does this for the primary alone (lstm.py:244-245). Wraps ``ref.step``; returns undo()."""
    original, state = ref.step, {"calls": 0, "prev": None}

    def step(lstm_cell, hidden_cell_state, obs1, obs2, goals, batch_split):
        call = state["calls"]
        state["calls"] += 1
        if call == obs_len - 1:  # the first decoder step
            obs1 = torch.where(torch.isnan(state["prev"]), obs1, state["prev"])
        hidden_cell_state, normal = original(lstm_cell, hidden_cell_state, obs1, obs2, goals, batch_split)
        if call == obs_len - 3:  # the encoder's step into T-2: positions[-2] = obs[T-2] + mu
            state["prev"] = obs2 + normal[:, :2]
        return hidden_cell_state, normal

    ref.step = step

    def undo():
        del ref.step

    return undo


def run_trajnetpp(ref, batch, like_ours_first_step: bool = False, teacher_forced: bool = False) -> torch.Tensor:
    """The reference's predicted positions [B, N, 12, 2] (NaN where it predicts none), scene by scene:
    as its Predictor runs them (``n_predict``), or ``teacher_forced`` as its trainer's forward
    (``prediction_truth``: the neighbours' true future, trainer.py:250-256)."""
    obs = normalised(batch)
    fut = torch.where(batch.fut_valid[..., None], batch.fut_traj, torch.full_like(batch.fut_traj, float("nan")))
    out = torch.full((batch.B, batch.N, batch.pred_len, 2), float("nan"), dtype=obs.dtype)
    with torch.no_grad():
        for s in range(batch.B):
            k = int(batch.agent_valid[s].sum())
            observed = obs[s, :k].transpose(0, 1).contiguous()  # [T_obs, k, 2]
            undo = every_agent_from_positions_2(ref, batch.obs_len) if like_ours_first_step else None
            try:
                goals, split = torch.zeros(k, 2, dtype=obs.dtype), torch.tensor([0, k])
                if teacher_forced:
                    truth = fut[s, :k, :-1].transpose(0, 1).contiguous()  # [T_pred - 1, k, 2]
                    _, positions = ref(observed, goals, split, truth)
                else:
                    _, positions = ref(observed, goals, split, n_predict=batch.pred_len)
            finally:
                if undo:
                    undo()
            out[s, :k] = positions[-batch.pred_len:].transpose(0, 1)
    return out


# -- AutoBot-Joint ----------------------------------------------------------------------------------


def build_autobot(module, seed: int):
    torch.manual_seed(seed)
    return module.AutoBotJoint(**AUTOBOT_RUN).eval()


def our_autobot_config() -> dict:
    r = AUTOBOT_RUN
    return dict(hidden=r["d_k"], heads=r["num_heads"], tx_hidden=r["tx_hidden_size"], layers=r["L_enc"],
                decoder_layers=r["L_dec"], temporal_depth=2, modes=r["c"], dropout=r["dropout"], likelihood="laplace")


def _attention(prefix: str, mha) -> dict:
    """nn.MultiheadAttention (packed q, k, v) -> our Attention (q; k and v packed; out)."""
    d = mha.embed_dim
    w, b = mha.in_proj_weight, mha.in_proj_bias
    return {f"{prefix}.q.weight": w[:d], f"{prefix}.q.bias": b[:d], f"{prefix}.kv.weight": w[d:],
            f"{prefix}.kv.bias": b[d:], **_linear(f"{prefix}.out", mha.out_proj)}


def _encoder_layer(prefix: str, layer) -> dict:
    """nn.TransformerEncoderLayer -> our EncoderLayer (post-norm, ReLU)."""
    return {**_attention(f"{prefix}.attn", layer.self_attn), **_linear(f"{prefix}.ff.0", layer.linear1),
            **_linear(f"{prefix}.ff.3", layer.linear2), **_linear(f"{prefix}.norm1", layer.norm1),
            **_linear(f"{prefix}.norm2", layer.norm2)}


def _decoder_layer(prefix: str, layer) -> dict:
    """nn.TransformerDecoderLayer -> our DecoderLayer."""
    return {**_attention(f"{prefix}.self_attn", layer.self_attn),
            **_attention(f"{prefix}.cross_attn", layer.multihead_attn),
            **_linear(f"{prefix}.ff.0", layer.linear1), **_linear(f"{prefix}.ff.3", layer.linear2),
            **_linear(f"{prefix}.norm1", layer.norm1), **_linear(f"{prefix}.norm2", layer.norm2),
            **_linear(f"{prefix}.norm3", layer.norm3)}


def _linear(prefix: str, module) -> dict:
    return {f"{prefix}.weight": module.weight, f"{prefix}.bias": module.bias}


def map_autobot(ref, ours) -> dict:
    """AutoBotJoint -> ours: name -> tensor.

    The encoder's block i is temporal_attn_layers[i] then social_attn_layers[i]; ours splits block
    0's temporal part into the sequence encoder (the pose fusion point) and keeps the rest in order.
    The reference has one agent type; ours' agent-type columns of the other classes are zero (no
    agent of the scenes has them). The mode prior's key/value/output biases and the score's bias
    add the same number to every mode's logit (a query's key bias shifts all its scores alike; a
    value bias passes through the softmax unchanged), so they cancel in the softmax; ours has none.
    """
    from socialpose_core.scene import PEDESTRIAN

    v = _linear("sequence_encoder.embed", ref.agents_dynamic_encoder[0])
    for j, layer in enumerate(ref.temporal_attn_layers[0].layers):
        v.update(_encoder_layer(f"sequence_encoder.temporal.layers.{j}", layer))
    for i, block in enumerate(ref.social_attn_layers):
        v.update(_encoder_layer(f"interaction.social.{i}.layer", block.layers[0]))
    for i, block in enumerate(ref.temporal_attn_layers[1:]):
        for j, layer in enumerate(block.layers):
            v.update(_encoder_layer(f"interaction.temporal.{i}.layers.{j}", layer))
    v["decoder.queries"] = ref.Q[:, 0, :, 0, :]  # [T, 1, c, 1, d] -> [T, K, d]
    types_w = ours.decoder.agent_type.weight.detach().clone().zero_()
    types_w[:, PEDESTRIAN] = ref.emb_agent_types[0].weight[:, 0]  # the reference's one agent type
    v["decoder.agent_type.weight"], v["decoder.agent_type.bias"] = types_w, ref.emb_agent_types[0].bias
    v.update(_linear("decoder.query_mlp.0", ref.dec_agenttypes_encoder[0]))
    v.update(_linear("decoder.query_mlp.2", ref.dec_agenttypes_encoder[2]))
    for i, block in enumerate(ref.temporal_attn_decoder_layers):
        for j, layer in enumerate(block.layers):
            v.update(_decoder_layer(f"decoder.temporal.{i}.{j}", layer))
    for i, block in enumerate(ref.social_attn_decoder_layers):
        v.update(_encoder_layer(f"decoder.social.{i}.layer", block.layers[0]))
    for ours_i, ref_i in ((0, 0), (2, 2), (4, 4)):
        v.update(_linear(f"decoder.output.{ours_i}", ref.output_model.observation_model[ref_i]))
    v["decoder.mode_queries"] = ref.P[:, 0, 0, :]  # [c, 1, 1, d] -> [K, d]
    mode = _attention("decoder.mode_attention", ref.prob_decoder)
    for key in ("kv.bias", "out.bias"):
        mode.pop(f"decoder.mode_attention.{key}")
    v.update(mode)
    v["decoder.mode_score.weight"] = ref.prob_predictor.weight
    return v


def autobot_inputs(batch, slots: int):
    """The reference's (ego_in, agents_in, roads, agent_types): positions and an existence flag per
    step, unknown steps (0, 0, 0) as its TrajNetPPDataset gives them, padded to ``slots`` agents."""
    known = batch.obs_valid & batch.agent_valid[..., None]
    pos = torch.where(known[..., None], batch.obs_traj, torch.zeros_like(batch.obs_traj))
    x = torch.cat([pos, known[..., None].to(pos.dtype)], dim=-1)  # [B, N, T, 3]
    if batch.N > slots:
        raise ParityError(f"AutoBots' reference takes {slots} agents a scene, the batch has {batch.N}")
    x = torch.cat([x, x.new_zeros(batch.B, slots - batch.N, *x.shape[2:])], dim=1).transpose(1, 2)  # [B, T, M, 3]
    b = batch.B
    return x[:, :, 0], x[:, :, 1:], torch.ones(b, 1, 1, dtype=pos.dtype), torch.ones(b, slots, 1, dtype=pos.dtype)


def run_autobot(ref, batch) -> dict:
    """The reference's outputs, laid out as ours: means [B, N, K, T, 2], scales, corr, log prior [B, K]."""
    with torch.no_grad():
        out, probs = ref(*autobot_inputs(batch, ref._M + 1))  # [c, T, B, M, 5], [B, c]
    out = out.permute(2, 3, 0, 1, 4)[:, :batch.N]  # [B, N, c, T, 5]
    return {"mean": out[..., :2], "scale": out[..., 2:4], "corr": out[..., 4], "log_prior": probs.log()}


def ours_autobot(model, batch) -> dict:
    with torch.no_grad():
        p = model(batch)
    return {"mean": p.traj, "scale": p.scale, "corr": p.corr,
            "log_prior": torch.log_softmax(p.mode_logits[:, 0], dim=-1)}


# -- comparing --------------------------------------------------------------------------------------


class default_dtype:
    """Run with ``dtype`` as torch's default (the references make tensors in their forward passes)."""

    def __init__(self, dtype):
        self.dtype, self.before = dtype, torch.get_default_dtype()

    def __enter__(self):
        torch.set_default_dtype(self.dtype)

    def __exit__(self, *exc):
        torch.set_default_dtype(self.before)


def batch_as(batch, dtype):
    import attrs

    fields = ("obs_traj", "fut_traj", "origin", "rotation")
    return attrs.evolve(batch, **{k: getattr(batch, k).to(dtype) for k in fields})


def _max(x: torch.Tensor) -> float:
    return float(x.max()) if x.numel() else 0.0


def compact(rows: list[dict]) -> dict:
    """The per-scene rows as stored: figures to 3 significant digits, zero counts left out."""
    def value(v):
        if isinstance(v, float):
            return float(f"{v:.3g}")
        return {k: value(x) for k, x in v.items()} if isinstance(v, dict) else v

    return {"scenes": [{k: value(v) for k, v in r.items() if not (k in ("ours_only", "reference_only") and v == 0)}
                       for r in rows]}


def compare_lstm(backbone: str, modules, scenes, seed: int, dtype, training: bool = False) -> dict:
    """Per scene: the largest |ours - reference| over the agents both predict, the agents only one of
    them predicts, and the reference grid's cases ours treats differently (GridAudit). ``training``:
    the teacher-forced forward of training (the LSTMs have no dropout: still deterministic), where
    the primary alone is compared (the loss reads it alone; the vanilla LSTM of ours does not
    teacher-force, which changes only the neighbours' own rows)."""
    from socialpose_core.batch import collate

    ref = build_trajnetpp(modules, backbone, seed)
    ours = build_ours(backbone, our_lstm_config(backbone), seed)
    assign(ours, map_lstm(ref, ours))
    ref, ours = ref.to(dtype), ours.to(dtype).train(training)
    batch = batch_as(collate(scenes, rotate=True), dtype)
    with torch.no_grad():
        p = ours(batch)
    mine, predicted = p.traj[:, :, 0], p.pred_valid
    audit = GridAudit(modules[1]) if ref.pool is not None else None
    rows = []
    try:
        with default_dtype(dtype):
            for s in range(batch.B):
                if audit:
                    audit.counts = {}
                theirs = run_trajnetpp(ref, batch.select([s]), teacher_forced=training)[0]
                both = predicted[s] & ~theirs.isnan().any(-1).any(-1)
                if training:
                    both = both & (torch.arange(batch.N) == 0)
                diff = (mine[s] - theirs).abs()
                rows.append({
                    "scene": scenes[s].meta.scene_id,
                    "max_abs": _max(diff[both]), "primary": _max(diff[:1][both[:1]]),
                    "neighbours": _max(diff[1:][both[1:]]), "compared": int(both.sum()),
                    "ours_only": int((predicted[s] & ~both).sum()),
                    "reference_only": int((~predicted[s] & ~theirs.isnan().any(-1).any(-1)).sum()),
                    "cases": sorted(audit.counts) if audit else [],
                })
                if rows[-1]["max_abs"] > TOLERANCE and dtype == torch.float32 and not training:  # the first step?
                    variant = run_trajnetpp(ref, batch.select([s]), like_ours_first_step=True)[0]
                    rows[-1]["like_ours_first_step"] = _max((mine[s] - variant).abs()[both])
    finally:
        if audit:
            audit.close()
    return compact(rows)


def compare_autobot_loss(modules, scenes, seed: int) -> dict:
    """Per scene (float64): our joint loss terms against the reference's ``nll_loss_multimodes_joint``
    (TrajNet++ command: entropy 40, KL 20, the ADE/FDE term) on the two models' own outputs, which
    agree (compare_autobot); whether every agent slot is a real agent with a full future."""
    from socialpose_core.batch import collate
    from socialpose_plugin_autobots.autobot import joint_loss

    model_module, helpers = modules
    ref = build_autobot(model_module, seed).double()
    ours = build_ours("autobots", our_autobot_config(), seed)
    assign(ours, map_autobot(ref, ours))
    ours = ours.double()
    config = attrs_evolve(ours.backbone.config, entropy_weight=40.0, kl_weight=20.0)
    slots = ref._M + 1
    rows = []
    batches = [batch_as(collate([scene], rotate=True), torch.float64) for scene in scenes]
    with default_dtype(torch.float64):
        for scene, batch in zip(scenes, batches):
            with torch.no_grad():
                out, probs = ref(*autobot_inputs(batch, slots))
                known = batch.fut_valid & batch.agent_valid[..., None]
                fut = torch.cat([torch.where(known[..., None], batch.fut_traj, torch.zeros_like(batch.fut_traj)),
                                 known[..., None].double()], dim=-1)
                fut = torch.cat([fut, fut.new_zeros(1, slots - batch.N, *fut.shape[2:])], dim=1).transpose(1, 2)
                nll_entropy, kl, _, adefde = helpers.nll_loss_multimodes_joint(
                    out, fut[:, :, 0], fut[:, :, 1:], probs, entropy_weight=40.0, kl_weight=20.0,
                    use_FDEADE_aux_loss=True, agent_types=torch.ones(1, slots, 1), predict_yaw=False)
                terms = joint_loss(ours(batch), batch, config)
            theirs = {"nll + entropy": float(nll_entropy), "kl": float(kl), "adefde": float(adefde)}
            mine = {"nll + entropy": float(terms["nll"] + terms["entropy"]), "kl": float(terms["kl"]),
                    "adefde": float(terms["adefde"])}
            predicted = batch.agent_valid & batch.obs_valid[:, :, -1]
            alike = bool((predicted == batch.agent_valid).all()) and bool(known[batch.agent_valid].all())
            kind = "full" if batch.N == slots and alike else "padded" if alike else "partial"
            rows.append({"scene": scene.meta.scene_id, "kind": kind,
                         **{k: abs(mine[k] - theirs[k]) for k in mine}, "reference": theirs})
    return compact(rows)


def attrs_evolve(instance, **changes):
    import attrs

    return attrs.evolve(instance, **changes)


def compare_autobot(modules, scenes, seed: int, dtype) -> dict:
    """Per scene: the largest |ours - reference| of the means, scales and correlations (agents both
    predict, every mode and step) and of the log mode prior; whether the scene has all 6 agents
    observed at every step (where the reference's prior is defined the same way, see parity.md)."""
    from socialpose_core.batch import collate

    ref = build_autobot(modules[0], seed)
    ours = build_ours("autobots", our_autobot_config(), seed)
    assign(ours, map_autobot(ref, ours))
    ref, ours = ref.to(dtype), ours.to(dtype)
    batch = batch_as(collate(scenes, rotate=True), dtype)
    with default_dtype(dtype):
        theirs = run_autobot(ref, batch)
    mine = ours_autobot(ours, batch)
    predicted = batch.agent_valid & batch.obs_valid[:, :, -1]
    full = (batch.agent_valid.sum(1) == ref._M + 1) & (batch.obs_valid | ~batch.agent_valid[..., None]).all(-1).all(-1)
    rows = []
    for s in range(batch.B):
        row = {"scene": scenes[s].meta.scene_id, "compared": int(predicted[s].sum()),
               "all_observed": bool(full[s])}
        for key in ("mean", "scale", "corr"):
            row[key] = _max((mine[key][s] - theirs[key][s]).abs()[predicted[s]])
        row["log_prior"] = _max((mine["log_prior"][s] - theirs["log_prior"][s]).abs())
        row["max_abs"] = max(row["mean"], row["scale"], row["corr"], row["log_prior"] if full[s] else 0.0)
        rows.append(row)
    return compact(rows)


def run_all(references: Path, data: Path, per_file: int, seed: int, backbones) -> dict:
    trajnetpp_root, autobots_root = references / "trajnetplusplusbaselines", references / "AutoBots"
    lstm_modules = import_trajnetpp(trajnetpp_root) if any(b != "autobots" for b in backbones) else None
    autobot_module = import_autobots(autobots_root) if "autobots" in backbones else None
    scenes = load_scenes(data, per_file)
    result = {"references": {"vita-epfl/trajnetplusplusbaselines": git_commit(trajnetpp_root),
                             "roggirg/AutoBots": git_commit(autobots_root)},
              "ours": git_commit(REPO), "seed": seed, "files": list(FILES), "per_file": per_file,
              "torch": torch.__version__, "backbones": {}}
    for backbone in backbones:
        started = time.time()
        entry = {}
        for dtype in (torch.float32, torch.float64):
            if backbone == "autobots":
                out = compare_autobot(autobot_module, [nearest(s) for s in scenes], seed, dtype)
                if dtype == torch.float64:
                    training_scenes = [nearest(s, training=True) for s in scenes]
                    entry["loss"] = compare_autobot_loss(autobot_module, training_scenes, seed)
            else:
                out = compare_lstm(backbone, lstm_modules, [within(s) for s in scenes], seed, dtype)
                entry[f"training_{dtype}".replace("torch.", "")] = compare_lstm(
                    backbone, lstm_modules, [within(s, training=True) for s in scenes], seed, dtype, training=True)
            entry[str(dtype).replace("torch.", "")] = out
        entry["seconds"] = round(time.time() - started, 1)
        result["backbones"][backbone] = entry
        print(f"{backbone}: {summary(entry)['line']}", flush=True)
    return result


def summary(entry: dict) -> dict:
    """The figures of parity.md for one backbone: max |Δ| over the scenes where the documented
    differences do not arise ('clean'), over all scenes, per dtype, and pass/fail at TOLERANCE."""
    out = {}
    for dtype in ("float32", "float64"):
        rows = entry[dtype]["scenes"]
        clean = [r for r in rows if not r.get("cases")]  # AutoBots: max_abs covers what compares on each scene
        out[dtype] = {"clean": max((r["max_abs"] for r in clean), default=float("nan")), "n_clean": len(clean),
                      "all": max(r["max_abs"] for r in rows), "n": len(rows)}
    out["pass"] = out["float32"]["clean"] <= TOLERANCE and out["float64"]["clean"] <= TOLERANCE
    out["line"] = (f"max |Δ| {out['float32']['clean']:.1e} (float32), {out['float64']['clean']:.1e} (float64) on "
                   f"{out['float32']['n_clean']} of {out['float32']['n']} scenes; "
                   f"all scenes {out['float32']['all']:.1e}"
                   f" -> {'pass' if out['pass'] else 'FAIL'}")
    return out


# -- pinned outputs (tests/test_parity_pins.py) -----------------------------------------------------

# small configurations of the four backbones: the same code paths as the defaults, a few KB of weights
PIN_CONFIGS = {
    "vanilla_lstm": {"embedding": 8, "hidden": 16},
    "social_lstm": {"embedding": 8, "hidden": 16, "pool_dim": 16, "n": 4, "latent": 4, "embedding_arch": "two_layer",
                    "layer_dim": 16},
    "directional_lstm": {"embedding": 8, "hidden": 16, "pool_dim": 16, "n": 4, "embedding_arch": "one_layer"},
    "autobots": {"hidden": 16, "heads": 2, "tx_hidden": 16, "modes": 3, "dropout": 0.0},
}
PIN_SEED = 0
PIN_PROTOCOL = dict(obs_len=9, pred_len=12, fps=2.5)


def pin_scenes(seed: int = PIN_SEED) -> dict:
    """Three small crowds as arrays (traj [S, N, T, 2], valid [S, N, T], agent_class [S, N]): walkers
    around the primary within a few metres, with a late arrival, an early leaver, one known only at the
    last observed frame, one that never comes within 6 m and, in the last scene, 8 agents (AutoBots keeps 6)."""
    rng = np.random.default_rng(seed)
    obs, t = PIN_PROTOCOL["obs_len"], PIN_PROTOCOL["obs_len"] + PIN_PROTOCOL["pred_len"]
    n, scenes = 8, 3
    start = rng.uniform(-2.0, 2.0, (scenes, n, 2))
    start[:, 0] = 0.0
    start[:, 4] = [9.0, 9.0]  # never within 6 m
    heading = rng.uniform(-np.pi, np.pi, (scenes, n))
    speed = rng.uniform(0.2, 0.6, (scenes, n))  # metres per step (2.5 fps)
    turn = np.cumsum(rng.normal(0.0, 0.15, (scenes, n, t)), axis=-1) + heading[..., None]
    steps = speed[..., None, None] * np.stack([np.cos(turn), np.sin(turn)], axis=-1)
    traj = start[:, :, None] + np.cumsum(steps, axis=2)
    valid = np.ones((scenes, n, t), bool)
    valid[:, 1, :3] = False  # arrives at step 3
    valid[:, 2, 15:] = False  # leaves during the future
    valid[:, 3, : obs - 1] = False  # known only at the last observed frame and after
    valid[:2, 5:] = False  # the first two scenes have 5 agents
    traj = np.where(valid[..., None], traj, 0.0).astype(np.float32)
    return {"traj": torch.from_numpy(traj), "valid": torch.from_numpy(valid),
            "agent_class": torch.zeros(scenes, n, dtype=torch.int64)}


def write_pins(folder: Path) -> list[Path]:
    """Our outputs on pin_scenes for each PIN_CONFIGS model (our own initialisation under PIN_SEED),
    with the weights and the scenes, one safetensors file per backbone."""
    from safetensors.torch import save_file

    from socialpose_core.scene import Protocol
    from socialpose_core.testing import padded_scenes_batch

    folder.mkdir(parents=True, exist_ok=True)
    arrays = pin_scenes()
    batch = padded_scenes_batch(arrays, Protocol(**PIN_PROTOCOL), "parity-pins")
    written = []
    for backbone, config in PIN_CONFIGS.items():
        model = build_ours(backbone, config, PIN_SEED)
        with torch.no_grad():
            p = model(batch)
        tensors = {f"scene.{k}": v.contiguous() for k, v in arrays.items()}
        tensors.update({f"weight.{k}": v.detach().contiguous() for k, v in model.state_dict().items()})
        for key in ("traj", "mode_logits", "pred_valid", "scale", "corr"):
            value = getattr(p, key)
            if value is not None:
                tensors[f"expected.{key}"] = value.detach().contiguous()
        metadata = {"backbone": backbone, "config": json.dumps(config, sort_keys=True),
                    "protocol": json.dumps(PIN_PROTOCOL), "commit": git_commit(REPO),
                    "regenerate": "python benchmarks/parity.py --write-pins"}
        path = folder / f"{backbone}.safetensors"
        tmp = path.with_suffix(".tmp")
        save_file(tensors, str(tmp), metadata=metadata)
        os.replace(tmp, path)
        written.append(path)
    return written


# -- the report -------------------------------------------------------------------------------------

DIFFERENCES_LSTM = (
    "Agents known only at the last observed frame: ours predicts them (from a zero state); the reference's "
    "step needs two known positions (lstm.py:118 `track_mask`) and leaves them NaN. Counted as 'ours only', "
    "not compared.",
)
FIRST_STEP = (
    "Trajnet++ starts the first decoder displacement of the primary alone from the encoder's one-step "
    "prediction of its last observed position (lstm.py:244-245 overwrite `obs1` for `primary_id in "
    "batch_split[:-1]`); every neighbour's starts from its observed last position (`prediction_truth[0]` is "
    "`observed[-1]`, lstm.py:235-237), in prediction and in training alike."
)
LOSS_NOTE = (
    "'padded': the mode prior differs (above), and the reference averages the entropy over all 6 agent slots "
    "(train_helpers.py:177 `.mean(2)`) "
    "and the ADE/FDE over all 6 slots, the empty ones counted as 0 (:194-197 `.mean(-1)`); ours over the agents "
    "there (`joint_loss`: `a.sum(1)`, `m.sum((1, 3))`, `last.sum(1)`). 'partial': besides, the reference "
    "predicts and scores every slot with a known future step (its NLL masks by the future alone, :134-135, :151), "
    "agents unseen at the last observed step or never observed included; ours predicts, and scores, the agents "
    "observed at the last observed step (`pred_valid`); and the mode prior differs (above)."
)
DIFFERENCES_AUTOBOT = (
    "The mode prior: the reference's mode attention reads every observed step of every agent slot, unknown "
    "steps included (autobot_joint.py:303-304, no key mask), and sums the mode scores over all 6 slots, "
    "padding included (:311 `.sum(2)`); ours masks unknown steps and padded agents "
    "(autobot.py, `AutoBotJointDecoder.forward`: `mem_allowed`, `agent_valid`). The prior is therefore compared "
    "on scenes with "
    "6 agents observed at every step only; the trajectories, scales and correlations on every scene.",
    "float64: both sides' sinusoidal time tables are computed in float32 when the model is built (reference "
    "exp(-ln(10^4)·2i/d), ours 10^4^(-2i/d)); they differ by ~1e-7, which bounds the float64 figure.",
)


def training_figures(entry: dict) -> str:
    """'max / max (n of m scenes)' of the teacher-forced comparison on its clean scenes, or a dash."""
    if "training_float32" not in entry:
        return "—"
    out = []
    for dtype in ("float32", "float64"):
        rows = entry[f"training_{dtype}"]["scenes"]
        clean = [r["max_abs"] for r in rows if not r["cases"]]
        out.append(f"{max(clean, default=float('nan')):.1e}")
    return f"{' / '.join(out)} ({len(clean)} of {len(rows)})"


def write_report(entries: dict, path: Path):
    """parity.md from the stored rows (backbone -> its run), so a run of some backbones keeps the others."""
    order = [b for b in (*LSTM_RUNS, "autobots") if b in entries]
    first = entries[order[0]]
    result = {"references": first["references"], "seed": first["seed"], "per_file": first["per_file"],
              "files": first["files"], "backbones": {b: entries[b] for b in order}}
    lines = [
        "# Parity with the reference implementations",
        "",
        "The same weights in the reference implementation and in ours, the same real Trajnet++ scenes, eval mode, "
        "no sampling: the largest absolute difference of the outputs, per backbone. Regenerate with "
        "`python benchmarks/parity.py --references DIR` (DIR holding clones of the references; the script "
        "imports them from there and copies none of their code; `--report-only` rewrites this file from "
        "benchmarks/results/parity.json). The outputs are predicted positions in metres "
        "in our normalised frame (the primary at the origin, heading +x; both models get the same coordinates); "
        "AutoBots also the scales, correlations and log mode prior.",
        "",
        "| reference | commit |",
        "|---|---|",
    ]
    for repo, commit in result["references"].items():
        lines.append(f"| {repo} | `{commit}` |")
    ours = sorted({f"`{e['ours'][:7]}` (torch {e['torch']})" for e in result["backbones"].values()})
    lines += [
        "",
        f"Ours: commit {', '.join(ours)}; reference weights drawn by the reference's own "
        f"initialisation under seed {result['seed']}, mapped onto ours by name and shape (`map_lstm`, "
        "`map_autobot` in parity.py).",
        "",
        f"Scenes: the first {result['per_file']} scenes with two or more pedestrians of each of "
        + ", ".join(f"`{f}`" for f in result["files"])
        + " (`trajnetpp-real/trajdata/train/`) as they are ('real'), and the same scenes 'spaced' (`spaced`: "
        "the primary and the neighbours observed throughout that stay 1 m apart in x or y from every other "
        "pedestrian kept, so that the reference grid's special cases below do not arise at the observed frames). "
        "The LSTMs get the pedestrians that come within 6 m of the primary (Trajnet++'s `drop_distant`), "
        "AutoBots the 6 nearest (its `create_data_npys.drop_distant`), both measured over the observed frames, as "
        "ours selects at prediction.",
        "",
        f"Pass: max |Δ| ≤ {TOLERANCE:g} in float32 and float64 on the scenes where none of the differences listed "
        "below arises ('clean'), in prediction (eval mode, every agent decoded from its own predictions). The "
        "last column compares the LSTMs' training forward too (the neighbours teacher-forced with their true "
        "future, the reference's `prediction_truth`; scenes selected over the whole window, as in training; the "
        "primary's predictions, which the loss reads).",
        "",
        "| backbone | reference run | clean scenes | max abs diff, float32 | float64 | primaries / neighbours, "
        "float32 | all scenes, float32 | agents compared | ours only | result | teacher-forced training, "
        "clean scenes, float32 / float64 |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for backbone, entry in result["backbones"].items():
        s = summary(entry)
        rows = entry["float32"]["scenes"]
        run = "AutoBot-Joint K 6, d 128, 16 heads, tx 384, 2 + 2 layers" if backbone == "autobots" else \
            ", ".join(f"{k} {v}" for k, v in LSTM_RUNS[backbone].items())
        clean = [r for r in rows if not r.get("cases")]
        split = "—" if backbone == "autobots" else \
            f"{max((r['primary'] for r in clean), default=0):.1e} / " \
            f"{max((r['neighbours'] for r in clean), default=0):.1e}"
        lines.append(
            f"| {backbone} | {run} | {s['float32']['n_clean']} of {s['float32']['n']} | {s['float32']['clean']:.1e} | "
            f"{s['float64']['clean']:.1e} | {split} | {s['float32']['all']:.1e} | {sum(r['compared'] for r in rows)} | "
            f"{sum(r.get('ours_only', 0) for r in rows)} | {'pass' if s['pass'] else '**FAIL**'} | "
            f"{training_figures(entry)} |")
    lstm = [b for b in result["backbones"] if b != "autobots"]
    pooling = [b for b in lstm if LSTM_RUNS[b]["type"] != "vanilla"]
    if pooling:
        lines += ["", "## The LSTMs: where the reference's grid differs from ours", "",
                  "Scenes grouped by the cases the reference's grid met (counted on its side at every encoder and "
                  "decoder step), float32:", ""]
        for kind, text in GridAudit.KINDS.items():
            lines.append(f"- `{kind}`: {text}.")
        lines += ["", "| backbone | scenes | cases | count | max abs diff |", "|---|---|---|---|---|"]
        for backbone in pooling:
            groups: dict[tuple, list] = {}
            for r in result["backbones"][backbone]["float32"]["scenes"]:
                kind = "spaced" if r["scene"].endswith("/spaced") else "real"
                groups.setdefault((kind, ", ".join(r["cases"]) or "none"), []).append(r["max_abs"])
            for (kind, cases), diffs in sorted(groups.items()):
                lines.append(f"| {backbone} | {kind} | {cases} | {len(diffs)} | {max(diffs):.1e} |")
    if lstm:
        lines += ["", "## The LSTMs: other differences", ""] + [f"- {d}" for d in DIFFERENCES_LSTM]
        variants = {}
        for backbone in lstm:
            clean = [r for r in result["backbones"][backbone]["float32"]["scenes"] if not r["cases"]]
            variant = [r["like_ours_first_step"] for r in clean if "like_ours_first_step" in r]
            if variant:
                variants[backbone] = max(variant)
        if variants:
            figures = ", ".join(f"{b} {v:.1e}" for b, v in variants.items())
            lines.append(f"- The first decoder step. {FIRST_STEP} Ours starts every agent's from `positions[-2]` "
                         "(recurrent.py, `encoder_prev`). With the reference's first decoder step started that way "
                         "for every agent (a wrapper of its `step`, for this diagnosis only), the clean scenes that "
                         f"differ agree to: {figures} (float32).")
    if "autobots" in result["backbones"]:
        rows = result["backbones"]["autobots"]["float32"]["scenes"]
        full = [r for r in rows if r["all_observed"]]
        lines += ["", "## AutoBot-Joint", "",
                  "| output | max abs diff, float32 | float64 |", "|---|---|---|"]
        rows64 = result["backbones"]["autobots"]["float64"]["scenes"]
        for key in ("mean", "scale", "corr"):
            lines.append(f"| {key} (every scene) | {max(r[key] for r in rows):.1e} | "
                         f"{max(r[key] for r in rows64):.1e} |")
        lines.append(f"| log prior ({len(full)} scenes, 6 agents observed throughout) | "
                     f"{max((r['log_prior'] for r in full), default=float('nan')):.1e} | "
                     f"{max((r['log_prior'] for r in rows64 if r['all_observed']), default=float('nan')):.1e} |")
        lines.append(f"| log prior (the other {len(rows) - len(full)} scenes) | "
                     f"{max((r['log_prior'] for r in rows if not r['all_observed']), default=float('nan')):.1e} | |")
        lines += [""] + [f"- {d}" for d in DIFFERENCES_AUTOBOT]
        loss = result["backbones"]["autobots"].get("loss")
        if loss:
            rows = loss["scenes"]
            kinds = {k: [r for r in rows if r["kind"] == k] for k in ("full", "padded", "partial")}
            lines += ["", "The training loss (float64, one scene a batch, the model in eval mode so that both give the "
                      "outputs compared above; entropy weight 40, KL weight 20, the ADE/FDE term on), ours "
                      "(`joint_loss`) against the reference's `nll_loss_multimodes_joint` (utils/train_helpers.py; "
                      "it computes the mode posterior in float32, :164); scenes selected over the whole window, as "
                      "in training. 'full': 6 agents, all observed at the last observed step, all with full futures; "
                      "'padded': fewer than 6 agents, otherwise alike; 'partial': some agent not observed at the "
                      "last observed step or without a full future.", "",
                      "| term | " + " | ".join(f"{k} ({len(v)} scenes)" for k, v in kinds.items())
                      + " | the reference's value, largest |", "|---|---|---|---|---|"]
            for key in ("nll + entropy", "kl", "adefde"):
                cells = [f"{max((r[key] for r in v), default=float('nan')):.1e}" for v in kinds.values()]
                lines.append(f"| {key} | {' | '.join(cells)} | {max(abs(r['reference'][key]) for r in rows):.1f} |")
            lines += ["", f"- {LOSS_NOTE}"]
    times = ", ".join(f"{b} {e['seconds']:.0f} s" for b, e in result["backbones"].items())
    lines += ["", f"Run time: {times}, on a shared 2-core CPU (both dtypes, reference and ours).", ""]
    path.write_text("\n".join(lines))


def write_stored_report():
    """parity.md from benchmarks/results/parity.json, with rows.py's stale banner and provenance."""
    import rows

    stored = rows.Rows("parity")
    if not stored.rows:
        raise SystemExit("parity.py: no stored rows (benchmarks/results/parity.json): run it with --references DIR")
    path = HERE / "parity.md"
    write_report(stored.rows, path)
    rows.note(stored, path)
    print(f"wrote {path.relative_to(REPO)}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--references", type=Path, help="folder holding trajnetplusplusbaselines/ and AutoBots/")
    parser.add_argument("--data", type=Path, default=SHARED_DATA / "trajnetpp-real", help="the trajnetpp-real folder")
    parser.add_argument("--per-file", type=int, default=12, help="scenes taken from each file (default 12)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--backbones", default="vanilla_lstm,social_lstm,directional_lstm,autobots")
    parser.add_argument("--write-pins", action="store_true", help="regenerate tests/fixtures/parity/ from our code")
    parser.add_argument("--report-only", action="store_true", help="rewrite parity.md from the stored rows")
    args = parser.parse_args(argv)
    if args.report_only:
        write_stored_report()
        return 0
    if args.write_pins:
        for path in write_pins(PINS):
            print(f"wrote {path.relative_to(REPO)} ({path.stat().st_size // 1024} KB)")
        return 0
    if args.references is None:
        print(HOW_TO_GET, file=sys.stderr)
        return 2
    backbones = [b.strip() for b in args.backbones.split(",") if b.strip()]
    unknown = sorted(set(backbones) - set(LSTM_RUNS) - {"autobots"})
    if unknown:
        print(f"parity.py: --backbones: no reference for {', '.join(unknown)}", file=sys.stderr)
        return 2
    try:
        result = run_all(args.references.resolve(), args.data, args.per_file, args.seed, backbones)
    except ParityError as exc:
        print(f"parity.py: {exc}", file=sys.stderr)
        return 2
    from rows import Rows

    rows = Rows("parity")
    for backbone, entry in result["backbones"].items():
        rows.add(backbone, {**{k: v for k, v in result.items() if k != "backbones"}, **entry,
                            "summary": {k: v for k, v in summary(entry).items() if k != "line"}})
    write_stored_report()
    return 0 if all(summary(e)["pass"] for e in result["backbones"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
