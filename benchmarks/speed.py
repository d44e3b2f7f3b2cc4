"""Training throughput against the reference trainers, batch-1 latency, pose overhead, FLOPs and memory → benchmarks/speed.md.

    python benchmarks/speed.py --references DIR [--minutes 10] [--fraction 0.2] [--out PATH]
    python benchmarks/speed.py --report-only

DIR holds clones of vita-epfl/trajnetplusplusbaselines and roggirg/AutoBots (parity.py's; imported
from there, none of their code copied here); without it the reference columns say "not measured".
Each measured row is kept in benchmarks/results/speed.json (``--out PATH``: PATH and its rows beside
it, as PATH with the suffix .json), so a killed or time-boxed run resumes where it stopped; rows
stored and current are not measured again unless ``--remeasure``. In this order, while the
``--minutes`` time box lasts (fewer timed steps first, then fewer rows, the cut ones named in the
report; a row starts only when the time it took when last measured, else a minute, is left):

- side by side (``SIDE_BY_SIDE``: vanilla, directional and social LSTM, directional Social-GAN k 3,
  AutoBot-Joint K 6, each in the reference run's configuration and batch size), at 1 and 2 threads,
  on a seeded ``--fraction`` of the real Trajnet++ training files: the reference trainer's step, ours
  on the reference's agent selection ("like": neighbours never within 6 m dropped, the 6 nearest for
  AutoBots) and ours through the CLI's data path ("as is": every pedestrian), stepping in turn on the
  same scenes (data loading excluded on both sides); the median step, after one untimed step that
  the FLOP counter watches; then batch-1 latency of the reference and ours, in turn; the targets
  (``TARGETS``) and the roofline (this CPU's measured float32 matmul peak over our FLOPs per scene);
- memory: AutoBots' peak RSS at batch 64 on the largest real crowds of the sample, in its own process;
- every backbone (synthetic scenes of ~10 agents, ``--threads``), as before: the model without and
  with 3D pose in turn (train scenes/s, pose overhead), batch-1 latency
  (``socialpose_core.latency.measure_latency``), FLOPs per scene of a training step and a batch-1
  forward (``count_flops``: matmuls, attention, convolutions, the sparse grid embedding's
  ``embedding_bag``) and the fraction of the matmul peak they run at, fast path == eager path to
  1e-5; then autobots + 3D pose training memory at batch 64 through ``engine.trainer.train`` (1 and 3
  epochs, and with ``checkpoint_decoder``), each in its own process. Where a CUDA GPU is available
  the same models are timed there too and the table gains a GPU column.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from rows import SHARED_DATA, Rows, fmt, report  # noqa: E402

# ours / the reference trainer in training scenes/s (issue 19), side by side on real Trajnet++ scenes
TARGETS = {"vanilla_lstm": 20, "directional_lstm": 20, "social_lstm": 20, "directional_gan": 20, "autobots": 5}


def variants(name: str, backbone_cls) -> list[tuple[str, dict, int | None]]:
    """(label, backbone config, batch size or None for the backbone's default) to benchmark."""
    out = [("ours", {}, None)]
    if name == "social_lstm":
        out.append(("reference: n 16, two-layer 1024 → 256", dict(backbone_cls.trajnetpp_reference), None))
    elif name == "directional_gan":
        out.append(("reference: k 3", {"k": 3}, None))
    elif name == "autobots":
        out[0] = ("ours = reference: K 6, hidden 128, tx 384, 16 heads, batch 64", {}, 64)
    return out


# -- the pieces --------------------------------------------------------------------------------


def matmul_peak(threads: int) -> float:
    """This CPU's float32 matmul rate (GFLOP/s): the best of a few 1536³ matmuls."""
    import torch

    a, b = torch.randn(1536, 1536), torch.randn(1536, 1536)
    a @ b
    best = 0.0
    for _ in range(8):
        start = time.perf_counter()
        a @ b
        best = max(best, 2 * 1536 ** 3 / (time.perf_counter() - start) / 1e9)
    return best


def load_scenes(data: str, n_train: int, n_test: int):
    """Scenes of about 10 agents, 9 + 12 steps, with 3D pose (synthetic crowd, every agent of its world kept)."""
    if data == "synthetic":
        from socialpose_core.datasets.synthetic import CrowdConfig, generate_dataset

        d = generate_dataset(n_train, 4, n_test, seed=0, config=CrowdConfig(neighbour_radius_m=30.0))
        return d.train, d.test
    from socialpose_core.datasets import load_dataset

    d = load_dataset(data, {})
    return d.train[:n_train], (d.test or d.val or d.train)[:n_test]


def build(name: str, backbone_config: dict, pose: str, batch_size, scenes):
    import torch

    from socialpose_core.engine.config import resolve_config
    from socialpose_core.engine.optim import Adam
    from socialpose_core.engine.trainer import make_model, resolve_layout
    from socialpose_core.plugins import get_manager

    cls = get_manager().backbone(name)
    config = resolve_config(cls, pose=pose, budget="paper", backbone_config=backbone_config or None,
                            batch_size=batch_size)
    config = resolve_layout(config, scenes)
    model = make_model(config)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizers = []
    if params:
        optimizers = (model.backbone.configure_optimizers(model, config.lr, config.weight_decay)
                      or [Adam(params, lr=config.lr, weight_decay=config.weight_decay)])
    return config, model, optimizers


def train_step(model, optimizers, config, batch, step: int):
    """The trainer's optimiser step (engine/trainer.py), without its bookkeeping."""
    import torch

    backbone = model.backbone
    model.train()
    torch.manual_seed(step)
    if backbone.training_step(model, batch, optimizers, step) is not None:
        return
    loss = backbone.loss(model(batch), batch)
    for o in optimizers:
        o.zero_grad(set_to_none=True)
    loss.backward()
    if config.grad_clip:
        torch.nn.utils.clip_grad_norm_([p for p in model.parameters() if p.requires_grad], config.grad_clip)
    for o in optimizers:
        o.step()


def _embedding_bag_flops():
    """FLOP formulas for the sparse grid embedding (flop_counter does not count embedding_bag)."""
    import torch

    def numel(shape):
        n = 1
        for s in shape:
            n *= s
        return n

    def forward(weight, indices, *args, out_shape=None, **kwargs):
        return 2 * numel(indices) * weight[1]

    def dense_backward(grad, indices, *args, out_shape=None, **kwargs):
        return 2 * numel(indices) * grad[-1]

    aten = torch.ops.aten
    return {aten._embedding_bag.default: forward, aten._embedding_bag_forward_only.default: forward,
            aten._embedding_bag_dense_backward.default: dense_backward,
            aten._embedding_bag_per_sample_weights_backward.default: dense_backward}


def count_flops(fn) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    try:
        counter = FlopCounterMode(display=False, custom_mapping=_embedding_bag_flops())
    except Exception:  # noqa: BLE001  an older flop_counter without these ops
        counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return float(counter.get_total_flops())


def set_eager(eager: bool):
    """Switch every fast path off (the plain eager path) or on."""
    try:
        import socialpose_plugin_autobots.autobot as autobot

        autobot.FAST = not eager
    except ImportError:
        pass
    try:
        from socialpose_plugin_lstm.grid_pooling import GridPooling

        GridPooling.sparse = not eager
    except ImportError:
        pass
    try:
        from socialpose_plugin_gan.pool_hidden import PoolHiddenNet

        PoolHiddenNet.sparse = not eager
    except ImportError:
        pass


def fast_equals_eager(model, batches) -> float:
    """Largest |fast − eager| over the predicted agents' trajectories (and scales) of ``batches``."""
    import torch

    model.eval()
    worst = 0.0
    with torch.inference_mode():
        for batch in batches:
            set_eager(False)
            fast = model(batch)
            set_eager(True)
            eager = model(batch)
            set_eager(False)
            ok = fast.pred_valid
            worst = max(worst, float((fast.traj - eager.traj)[ok].abs().max()) if ok.any() else 0.0)
            if fast.scale is not None:
                worst = max(worst, float((fast.scale - eager.scale)[ok].abs().max()) if ok.any() else 0.0)
            worst = max(worst, float((fast.mode_logits - eager.mode_logits).abs().max()))
    return worst


def interleaved_training(steps_of: dict, batches: dict, steps: int, device: str = "cpu", flops: dict = None,
                         max_seconds: float = 20.0, min_timed: int = 1, timed: dict = None) -> dict:
    """{key: median step seconds}: each ``steps_of[key](batch, i)`` (one optimiser step) in turn on
    ``batches[key]``, the order alternating between rounds; the first, untimed, step of each is
    counted by the FLOP counter into ``flops`` (FLOPs of the step) when given and not there yet;
    ``timed`` gets the number of timed steps of each. After ``min_timed``
    timed rounds, no new round starts that would end after ``max_seconds`` (its length taken
    as the last one's)."""
    times = {k: [] for k in steps_of}
    started = last = time.perf_counter()
    for i in range(steps + 1):
        now = time.perf_counter()
        if i > min_timed and now - started + (now - last) > max_seconds:
            break  # the next round would pass max_seconds
        last = now
        for key in (list(steps_of) if i % 2 == 0 else list(steps_of)[::-1]):
            batch = batches[key][i % len(batches[key])]
            if i == 0 and flops is not None and key not in flops:
                flops[key] = count_flops(lambda: steps_of[key](batch, i))
                continue
            start = time.perf_counter()
            steps_of[key](batch, i)
            if device != "cpu":
                import torch

                torch.cuda.synchronize()
            if i:
                times[key].append(time.perf_counter() - start)
    if timed is not None:
        timed.update({k: len(v) for k, v in times.items()})
    return {k: statistics.median(v) for k, v in times.items()}


def stepper(config, model, optimizers):
    """Our trainer's optimiser step as ``step(batch, i)``."""
    return lambda batch, i: train_step(model, optimizers, config, batch, i)


def interleaved_latency(models: dict, batches: dict, passes: int, device: str = "cpu") -> dict:
    """{key: Latency}: one ``measure_latency`` pass of each model in turn, ``passes`` times, pooled."""
    from socialpose_core.latency import Latency, measure_latency

    runs = {k: [] for k in models}
    for i in range(passes):
        for key, (_, model, _) in models.items():
            runs[key].append(measure_latency(model, batches[key], passes=1, warmup=10 if i == 0 else 3, device=device))
    out = {}
    for key, values in runs.items():
        ms = [v.passes_ms[0] for v in values]
        out[key] = Latency(statistics.fmean(ms), statistics.stdev(ms) if len(ms) > 1 else 0.0, ms, values[0].samples,
                           values[0].device, values[0].threads)
    return out


def rss_worker(epochs: int, recompute: bool):
    """Train autobots + 3D pose at batch 64 for ``epochs`` epochs; print the peak RSS (MiB) as JSON."""
    import torch

    from socialpose_core.datasets.synthetic import CrowdConfig, generate_dataset
    from socialpose_core.engine.config import resolve_config
    from socialpose_core.engine.trainer import train
    from socialpose_core.plugins import get_manager

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    d = generate_dataset(64, 8, 8, seed=0, config=CrowdConfig(neighbour_radius_m=30.0))
    config = resolve_config(get_manager().backbone("autobots"), pose="3d", budget="paper", data="synthetic",
                            batch_size=64, epochs=epochs, eval_batch_size=64, checkpoint_every=10 ** 6,
                            backbone_config={"checkpoint_decoder": recompute})
    with tempfile.TemporaryDirectory() as folder:
        train(config, {"train": d.train, "val": d.val, "test": d.test}, folder)
    print(json.dumps({"epochs": epochs, "peak_rss_mib": peak_rss_mib()}))


def peak_rss_mib() -> float:
    """This process's peak resident memory. Not ``getrusage``'s ru_maxrss: Linux carries that across
    fork and exec, so a worker started from this (large) process reported the parent's size."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def peak_rss(epochs: int, threads: int, recompute: bool = False) -> float:
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    command = [sys.executable, __file__, "--rss-worker", str(epochs)] + (["--rss-recompute"] if recompute else [])
    out = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])["peak_rss_mib"]


# -- the run -----------------------------------------------------------------------------------


EAGER_CHECK_SCENES = 8


def bench_backbone(name, label, backbone_config, batch_size, train_scenes, test_scenes, args, peak, devices):
    import torch

    from socialpose_core.engine.optim import Adam
    from socialpose_core.engine.trainer import make_batch

    rows = {}
    models, train_batches, test_batches, check_batches = {}, {}, {}, {}
    for pose in ("none", "3d"):
        config, model, optimizers = build(name, backbone_config, pose, batch_size, train_scenes)
        size = config.batch_size
        models[pose] = (config, model, optimizers)
        train_batches[pose] = [make_batch(config, train_scenes[i:i + size]) for i in range(0, 2 * size, size)]
        test_batches[pose] = [make_batch(config, [s]) for s in test_scenes[: args.latency_scenes]]
        # the fast and eager paths compared on a few training scenes too: a whole batch of the
        # heaviest backbones' eager path took minutes and 12 GB, and equality does not need it
        check_batches[pose] = test_batches[pose][:8] + [make_batch(config, train_scenes[:EAGER_CHECK_SCENES])]
    trainable = all(o for _, _, o in models.values())
    step_flops = {}
    # autobots' pose overhead is a target: its medians need every step asked for, however slow
    min_timed = args.steps if name == "autobots" else 1
    step_s = interleaved_training({k: stepper(*m) for k, m in models.items()}, train_batches, args.steps,
                                  flops=step_flops, min_timed=min_timed) if trainable else {}
    latency = interleaved_latency(models, test_batches, args.passes)
    for pose, (config, model, optimizers) in models.items():
        size = config.batch_size
        train_flops = step_flops[pose] / size if trainable else 0.0
        model.eval()
        # a model without weights does no matmul: counted, 0 (and the counter's import costs ~5 CPU s)
        infer_flops = statistics.fmean(count_flops(lambda b=b: model(b)) for b in test_batches[pose][:5]) \
            if trainable else 0.0
        scenes_s = size / step_s[pose] if trainable else None
        lat = latency[pose]
        rows[pose] = {
            "batch_size": size, "train_scenes_s": scenes_s, "step_s": step_s.get(pose),
            "latency_ms": lat.mean_ms, "latency_std_ms": lat.std_ms,
            "train_gflop_per_scene": train_flops / 1e9, "infer_gflop_per_scene": infer_flops / 1e9,
            "train_peak_fraction": (train_flops * scenes_s / 1e9 / peak) if trainable else None,
            "infer_peak_fraction": infer_flops / 1e9 / (lat.mean_ms / 1000) / peak,
            "fast_vs_eager": fast_equals_eager(model, check_batches[pose]),
        }
        for device in devices[1:]:
            from socialpose_core.latency import measure_latency

            gpu = measure_latency(model, test_batches[pose], passes=3, device=device)
            rows[pose][f"{device}_latency_ms"] = gpu.mean_ms
            rows[pose][f"{device}_latency_std_ms"] = gpu.std_ms
            if trainable:
                import copy

                cfg = config
                net = copy.deepcopy(model).to(device)
                opts = (net.backbone.configure_optimizers(net, cfg.lr, cfg.weight_decay)
                        or [Adam([p for p in net.parameters() if p.requires_grad], lr=cfg.lr)])
                on_dev = [b.to(device) for b in train_batches[pose]]
                sec = interleaved_training({"x": stepper(cfg, net, opts)}, {"x": on_dev}, args.steps, device)["x"]
                rows[pose][f"{device}_train_scenes_s"] = size / sec
    if trainable:
        rows["train_overhead"] = step_s["3d"] / step_s["none"] - 1
    rows["latency_overhead"] = latency["3d"].mean_ms / latency["none"].mean_ms - 1
    return rows


# -- side by side with the reference trainers (--references DIR) --------------------------------

# our backbone: (the name for the run, the reference's kind, its batch size, the row's weight in
# the time budget: about its share of the seconds of one row on a 2-core AMD EPYC)
SIDE_BY_SIDE = {
    "autobots": ("AutoBot-Joint K 6", "autobots", 64, 6.0),
    "vanilla_lstm": ("vanilla LSTM", "lstm", 8, 0.5),
    "directional_lstm": ("directional LSTM", "lstm", 8, 0.7),
    "social_lstm": ("social LSTM n 16, two-layer 1024", "lstm", 8, 2.0),
    "directional_gan": ("Social-GAN directional k 3", "sgan", 8, 1.5),
}
SIDE_THREADS = (1, 2)
SECONDS_PER_WEIGHT = 12.0  # the least a side-by-side row takes, per unit of its weight
SIDE_PASSES = 2  # batch-1 latency: two passes over the test scenes each, in turn
MEMORY_TARGET_MIB = 4096
OTHER_WORK_LOAD = 0.5  # load above a row's own threads that means other work ran beside it
MEMORY_THREADS = 2  # memory hardly depends on threads; two make the row quicker
FLOPS: dict = {}  # backbone -> {side: FLOPs of a training step}, for the rows of one process
MEMORY_KEY = "memory | autobots, batch 64, real Trajnet++ crowds"


def our_side_config(name: str) -> dict:
    """Our backbone configured as the reference run (parity.py's mapping for the LSTMs)."""
    import parity

    if name in parity.LSTM_RUNS:
        return parity.our_lstm_config(name)
    if name == "directional_gan":
        return {"k": 3, "k_train": 3}  # sgan/trainer.py --k 3: the variety loss over 3 samples
    return parity.our_autobot_config()


def real_scenes(path: Path, fraction: float, seed: int) -> list:
    """A seeded ``fraction`` of the Trajnet++ scenes of ``path`` (a folder of .ndjson or one file), as
    the CLI's data path reads them (``--data trajnetpp:PATH``), every split of the files together."""
    import random

    from socialpose_core.datasets import load_dataset

    d = load_dataset(f"trajnetpp:{path}", {})
    scenes = list(d.train) + list(d.val or []) + list(d.test or [])
    return random.Random(seed).sample(scenes, max(1, round(fraction * len(scenes))))


def reference_selection(kind: str, scenes: list, training: bool) -> list:
    """The reference's agent selection (parity.py): within 6 m for Trajnet++, the 6 nearest for AutoBots."""
    import parity

    pick = parity.nearest if kind == "autobots" else parity.within
    return [pick(s, training=training) for s in scenes]


class References:
    """The reference trainers imported from ``root`` (parity.py's importers, and their trainers)."""

    def __init__(self, root: Path):
        import importlib

        import parity

        self.root = root
        self.lstm, self.grid = parity.import_trajnetpp(root / "trajnetplusplusbaselines")
        base = root / "trajnetplusplusbaselines" / "trajnetbaselines"
        sys.modules["trajnetbaselines"].__version__ = "reference"  # the trainers import it for their logs
        parity._bare_package("trajnetbaselines.sgan", base / "sgan")
        try:
            self.lstm_trainer = importlib.import_module("trajnetbaselines.lstm.trainer")
            self.sgan = importlib.import_module("trajnetbaselines.sgan.sgan")
            self.sgan_trainer = importlib.import_module("trajnetbaselines.sgan.trainer")
            self.loss = importlib.import_module("trajnetbaselines.lstm.loss")
        except Exception as exc:  # noqa: BLE001 - third-party import failures as one line
            raise parity.ParityError(f"importing the Trajnet++ trainers from {base}: {type(exc).__name__}: {exc}") from None
        self.autobot, self.helpers = parity.import_autobots(root / "AutoBots")
        self.commits = {"vita-epfl/trajnetplusplusbaselines": parity.git_commit(root / "trajnetplusplusbaselines"),
                        "roggirg/AutoBots": parity.git_commit(root / "AutoBots")}

    def build(self, name: str, seed: int = 0):
        """(step(batch, i), forward module for batch-1 latency) of the reference run of ``name``."""
        import torch

        import parity

        kind = SIDE_BY_SIDE[name][1]
        if kind == "lstm":
            ref = parity.build_trajnetpp((self.lstm, self.grid), name, seed)
            trainer = self.lstm_trainer.Trainer(model=ref, criterion=self.loss.L2Loss(), batch_size=8, augment=False,
                                                val_flag=False)  # --loss L2: ours' MSE (paper §IV-D)

            def step(batch, i):
                ref.train()
                trainer.train_batch(*trajnetpp_inputs(batch))

            return step, as_module(ref, lambda m, b: parity.run_trajnetpp(m, b))
        if kind == "sgan":
            ref = self._sgan(seed)
            g = torch.optim.Adam(ref.generator.parameters(), lr=1e-3, weight_decay=1e-4)
            d = torch.optim.Adam(ref.discriminator.parameters(), lr=1e-3, weight_decay=1e-4)
            trainer = self.sgan_trainer.Trainer(
                model=ref, g_optimizer=g, g_lr_scheduler=torch.optim.lr_scheduler.StepLR(g, 10), d_optimizer=d,
                d_lr_scheduler=torch.optim.lr_scheduler.StepLR(d, 10),
                criterion=self.loss.L2Loss(keep_batch_dim=True), batch_size=8, augment=False, val_flag=False)

            def step(batch, i):  # its epoch loop steps the generator on one batch, the discriminator on the
                ref.train()      # next: both here, on this batch, so a step covers two batches of scenes
                inputs = trajnetpp_inputs(batch)
                trainer.train_batch(*inputs, step_type="g")
                trainer.train_batch(*inputs, step_type="d")

            return step, as_module(ref, sgan_forward)
        ref = parity.build_autobot(self.autobot, seed)
        optimiser = torch.optim.Adam(ref.parameters(), lr=7.5e-4, eps=1e-4)  # process_args.py defaults

        def step(batch, i):  # train.py autobotjoint_train, without its metric bookkeeping and logs
            ref.train()
            inputs, ego_out, agents_out = autobot_training_inputs(batch, ref._M + 1)
            pred, probs = ref(*inputs)
            nll, kl, _, adefde = self.helpers.nll_loss_multimodes_joint(
                pred, ego_out, agents_out, probs, entropy_weight=40.0, kl_weight=20.0, use_FDEADE_aux_loss=True,
                agent_types=inputs[3], predict_yaw=False)
            optimiser.zero_grad()
            (nll + adefde + kl).backward()
            torch.nn.utils.clip_grad_norm_(ref.parameters(), 5.0)
            optimiser.step()

        return step, as_module(ref, lambda m, b: m(*parity.autobot_inputs(b, m._M + 1)))

    def _sgan(self, seed: int):
        """sgan/trainer.py's model for ``--type directional --k 3`` (its other arguments at their defaults)."""
        import copy

        import torch

        torch.manual_seed(seed)
        pool = self.grid.GridBasedPooling(type_="directional", hidden_dim=128, cell_side=0.6, n=12, front=False,
                                          out_dim=256, embedding_arch="one_layer", constant=0,
                                          pretrained_pool_encoder=None, norm=0, layer_dims=[512], latent_dim=16)
        generator = self.sgan.LSTMGenerator(embedding_dim=64, hidden_dim=128, pool=pool, goal_flag=False, goal_dim=64,
                                            noise_dim=16, no_noise=False, noise_type="gaussian")
        discriminator = self.sgan.LSTMDiscriminator(embedding_dim=64, hidden_dim=128, pool=copy.deepcopy(pool),
                                                    goal_flag=False, goal_dim=64)
        return self.sgan.SGAN(generator=generator, discriminator=discriminator, g_steps=1, d_steps=1, k=3)


def as_module(ref, call):
    """The reference model ``ref`` as ``module(batch)`` = ``call(ref, batch)``, so that
    ``measure_latency`` times it as it times ours."""
    import torch

    class ReferenceForward(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.ref = ref

        def forward(self, batch):
            return call(self.ref, batch)

    return ReferenceForward()


def trajnetpp_inputs(batch):
    """The Trajnet++ trainers' (scene [T, tracks, 2] NaN where unknown, goals [tracks, 2], split [B + 1])."""
    import torch

    traj = torch.cat([batch.obs_traj, batch.fut_traj], dim=2)
    valid = torch.cat([batch.obs_valid, batch.fut_valid], dim=2) & batch.agent_valid[..., None]
    traj = torch.where(valid[..., None], traj, torch.full_like(traj, float("nan")))
    counts = batch.agent_valid.sum(1)
    tracks = traj[batch.agent_valid]  # [tracks, T, 2], scene by scene, primary first
    split = torch.cat([counts.new_zeros(1), counts.cumsum(0)])
    return tracks.transpose(0, 1).contiguous(), torch.zeros(tracks.shape[0], 2), split


def sgan_forward(ref, batch):
    """The reference SGAN's k predictions of each scene of ``batch``, one scene a call (its predictor's way)."""
    import torch

    import parity

    obs = parity.normalised(batch)
    with torch.no_grad():
        for s in range(batch.B):
            k = int(batch.agent_valid[s].sum())
            ref(obs[s, :k].transpose(0, 1).contiguous(), torch.zeros(k, 2), torch.tensor([0, k]), n_predict=batch.pred_len)


def autobot_training_inputs(batch, slots: int):
    """(AutoBots' model inputs, ego_out, agents_out): the futures with an existence flag, padded to ``slots``."""
    import torch

    import parity

    inputs = parity.autobot_inputs(batch, slots)
    known = batch.fut_valid & batch.agent_valid[..., None]
    fut = torch.cat([torch.where(known[..., None], batch.fut_traj, torch.zeros_like(batch.fut_traj)),
                     known[..., None].to(batch.fut_traj.dtype)], dim=-1)
    fut = torch.cat([fut, fut.new_zeros(batch.B, slots - batch.N, *fut.shape[2:])], dim=1).transpose(1, 2)
    return inputs, fut[:, :, 0], fut[:, :, 1:]


def side_by_side(name: str, threads: int, scenes: list, references, args, seconds: float, peak: float) -> dict:
    """One row: the reference trainer (when ``references``), ours on its agent selection ("like") and
    ours through the CLI's data path ("as is"), stepping in turn on the same scenes at ``threads``;
    then batch-1 latency of the reference and ours "like", in turn. ``seconds``: the row's share of
    the time budget (fewer timed steps, never fewer than one)."""
    import copy

    import torch

    from socialpose_core.engine.optim import Adam
    from socialpose_core.engine.trainer import make_batch

    torch.set_num_threads(threads)
    label, kind, size, _ = SIDE_BY_SIDE[name]
    started = time.perf_counter()
    like_scenes = reference_selection(kind, scenes, training=True)
    config, model, optimizers = build(name, our_side_config(name), "none", size, scenes)
    if config.batch_size != size:
        raise SystemExit(f"speed.py: {name}'s batch size is {config.batch_size}, its reference's {size}")
    as_is = copy.deepcopy(model)
    as_is_optimizers = (as_is.backbone.configure_optimizers(as_is, config.lr, config.weight_decay)
                        or [Adam([p for p in as_is.parameters() if p.requires_grad], lr=config.lr,
                                 weight_decay=config.weight_decay)])
    count = min(args.steps + 1, len(scenes) // size)
    chunks = [slice(i * size, (i + 1) * size) for i in range(count)]
    batches = {"like": [make_batch(config, like_scenes[c]) for c in chunks],
               "as is": [make_batch(config, scenes[c]) for c in chunks]}
    steps_of = {"like": stepper(config, model, optimizers), "as is": stepper(config, as_is, as_is_optimizers)}
    forwards = {"like": (None, model, None)}
    if references is not None:
        step, forward = references.build(name)
        batches["reference"] = batches["like"]
        steps_of = {"reference": step, **steps_of}
        forwards = {"reference": (None, forward, None), **forwards}
    flops = FLOPS.setdefault(name, {})  # counted once a model (threads change no FLOPs), the first row's warm-up
    # the latency below takes about a fifth of the row
    timed = {}
    step_s = interleaved_training(steps_of, batches, count - 1, flops=flops, max_seconds=0.8 * seconds, timed=timed)
    test = reference_selection(kind, scenes[-args.latency_scenes:], training=False)
    latency = interleaved_latency(forwards, {k: [make_batch(config, [s]) for s in test] for k in forwards},
                                  SIDE_PASSES)
    row = {"model": name, "label": label, "batch_size": size, "threads": threads, "peak_gflops": peak,
           "latency_scenes": len(test),
           "agents": {k: statistics.fmean(int(b.agent_valid.sum()) / b.B for b in v) for k, v in batches.items()},
           "padded_agents": {k: statistics.fmean(b.N for b in v) for k, v in batches.items()},
           "timed_steps": min(timed.values()), "seconds": time.perf_counter() - started}
    for key, sec in step_s.items():
        per_step = 2 * size if key == "reference" and kind == "sgan" else size
        row[key] = {"train_scenes_s": per_step / sec, "step_s": sec, "gflop_per_scene": flops[key] / per_step / 1e9,
                    "peak_fraction": flops[key] / sec / 1e9 / peak}
        if key in latency:
            row[key]["latency_ms"] = latency[key].mean_ms
    return row


def memory_worker(path: str, fraction: float):
    """Peak RSS (MiB, JSON on stdout) of this process after one AutoBots training step at batch 64 on
    real Trajnet++ crowds through the CLI's data path (every pedestrian; the model keeps its 6 nearest)."""
    import torch

    from socialpose_core.engine.trainer import make_batch

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    scenes = real_scenes(Path(path), fraction, seed=0)
    scenes = sorted(scenes, key=lambda s: -s.num_agents)[:64]  # the largest crowds: the worst batch
    config, model, optimizers = build("autobots", our_side_config("autobots"), "none", 64, scenes)
    batch = make_batch(config, scenes)
    train_step(model, optimizers, config, batch, 0)
    print(json.dumps({"peak_rss_mib": peak_rss_mib(), "agents": int(batch.agent_valid.sum()), "padded": batch.N}))


def memory_row(args) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": str(MEMORY_THREADS)}
    command = [sys.executable, __file__, "--memory-worker", "--trajnetpp", str(args.trajnetpp),
               "--fraction", str(args.fraction)]
    out = subprocess.run(command, env=env, capture_output=True, text=True)
    if out.returncode:
        raise SystemExit(f"speed.py: the memory worker failed: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def load_text(measured: list[dict]) -> str:
    """The load average around the rows, less each row's own threads (which the 1-minute average counts)."""
    loads = [x for r in measured for x in r.get("load", [])]
    if not loads:
        return "- load average unrecorded"
    text = f"- load average (1 min) before and after each row: {min(loads):.2f}–{max(loads):.2f}"
    beyond = [x - r["threads"] for r in measured if r.get("threads") for x in r.get("load", [])]
    if not beyond:
        return text + " (the rows' threads unrecorded)"
    other = max(beyond) > OTHER_WORK_LOAD
    return (text + f", at most {max(beyond):.2f} above the row's own threads: "
            + ("other work shared the cores, so absolute figures are pessimistic" if other else "the rows ran alone")
            + "; compared variants ran interleaved in one process (medians), so a load would cancel in the ratios")


def write_markdown(path: Path, rows: Rows):
    measured = [r for r in rows.rows.values() if "command" in r and "cut" not in r]
    runs = [r for r in measured if "settings" in r]
    seconds = [r["seconds"] for r in measured if "seconds" in r]
    peaks = sorted({(r.get("threads"), round(r["peak_gflops"])) for r in measured if "peak_gflops" in r},
                   key=lambda tp: (tp[0] is None, tp))
    lines = ["# Speed: training throughput, batch-1 latency, pose overhead, FLOPs, memory", "",
             "Regenerate: `python benchmarks/speed.py --references DIR` (DIR holding clones of "
             "trajnetplusplusbaselines/ and AutoBots/, as for parity.py; without it the reference columns say "
             "'not measured'): the side-by-side rows at 1 and 2 threads on real Trajnet++ scenes, then the memory "
             "row, then the every-backbone table (synthetic scenes, `--threads`, 2 by default) while the `--minutes` "
             "time box (10 by default) lasts; rows stored and current are kept (`--remeasure` measures them again); "
             "`--out PATH` writes the report there and its rows beside it; `--report-only` rewrites this file from "
             "benchmarks/results/speed.json." + (f" The rows' measuring took {sum(seconds) / 60:.1f} min." if seconds else ""),
             "",
             "- commands: " + (", ".join(f"`{c}`" for c in sorted({r["command"] for r in measured})) or "unrecorded"),
             load_text(measured),
             "- this CPU's measured float32 matmul peak: " + (", ".join(
                 f"{g} GFLOP/s ({'threads unrecorded' if t is None else f'{t} thread' + ('s' if t > 1 else '')})"
                 for t, g in peaks) or "unrecorded"),
             *(f"- data and passes of the every-backbone table: {t}" for t in sorted({settings_text(r) for r in runs})), ""]
    path.write_text("\n".join(lines + report(rows, tables)) + "\n")


def settings_text(r: dict) -> str:
    s = r["settings"]
    agents = f" of {r['agents']:.1f} agents on average" if "agents" in r else ""
    return (f"{s['data']} scenes{agents}, 9 + 12 steps, 3D pose; train batches of the backbone's batch size, "
            f"latency over {s['latency_scenes']} test scenes (batch 1, {s['passes']} passes, mean ± std), up to "
            f"{s['steps']} timed training steps (median; fewer where the next would end after 20 s)")


def ratio(ours, reference) -> str:
    return "" if ours is None or reference is None else f" ({ours / reference:.2f}×)"


def per_threads(rs: list, pick, digits=1) -> str:
    """'a / b' over the rows of one model (by thread count), a dash where a row lacks the figure."""
    values = [pick(r) for r in rs]
    return " / ".join("—" if v is None else f"{v:.{digits}f}" for v in values)


def side_tables(rows: dict) -> list[str]:
    """The side-by-side section: scenes/s and batch-1 ms against the reference trainers, the targets,
    the roofline, the memory row and the last run's cuts."""
    side = {}
    for r in rows.values():
        if "label" in r and "threads" in r:
            side.setdefault(r["model"], []).append(r)
    lines = []
    if side:
        lines += ["### Side by side with the reference trainers (real Trajnet++ training scenes)", "",
                  "Training scenes/s (optimiser steps, data loading excluded) and batch-1 ms at 1 / 2 threads, "
                  "the reference trainer and ours stepping in turn on the same scenes in one process. *like*: "
                  "ours on the reference's agent selection (neighbours never within 6 m dropped; the 6 nearest "
                  "for AutoBots), the reference's batches; *as is*: ours through the CLI's data path (every "
                  "pedestrian, padded to the batch's largest scene). Ratios: ours / the reference.", "",
                  "| model | threads | batch | reference scenes/s | ours like | ours as is | reference batch-1 ms | "
                  "ours like ms | agents a scene like / as is (padded) | timed steps |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        order = [m for m in SIDE_BY_SIDE if m in side]
        for model in order:
            rs = sorted(side[model], key=lambda r: r["threads"])
            threads = " / ".join(str(r["threads"]) for r in rs)
            measured = all("reference" in r for r in rs)

            def scenes_s(key, with_ratio):
                cells = []
                for r in rs:
                    v = r.get(key, {}).get("train_scenes_s")
                    ref = r.get("reference", {}).get("train_scenes_s") if with_ratio else None
                    cells.append("—" if v is None else f"{v:.1f}{ratio(v, ref)}")
                return " / ".join(cells)

            first = rs[0]
            agents = (f"{first['agents']['like']:.1f} / {first['agents']['as is']:.1f} "
                      f"({first['padded_agents']['like']:.1f} / {first['padded_agents']['as is']:.1f})")
            lines.append(
                f"| {first['label']} | {threads} | {first['batch_size']} | "
                f"{scenes_s('reference', False) if measured else 'not measured'} | {scenes_s('like', True)} | "
                f"{scenes_s('as is', True)} | "
                f"{per_threads(rs, lambda r: r.get('reference', {}).get('latency_ms')) if measured else 'not measured'} | "
                f"{per_threads(rs, lambda r: r['like'].get('latency_ms'))} | {agents} | "
                f"{' / '.join(str(r['timed_steps']) for r in rs)} |")
        lines += ["", "### Targets and the roofline", "",
                  "Target: ours (*like*) at ≥ 20× the Trajnet++ trainers, ≥ 5× AutoBots' trainer in training "
                  "scenes/s. The roofline bound is this CPU's measured float32 matmul peak over our FLOPs per "
                  "training scene (`count_flops`, the step's forward and backward): no implementation of the same "
                  "FLOPs trains faster. *out of reach*: the target exceeds that bound.", "",
                  "Also a target: our data path at least as fast as the reference's agent selection (*as is* / "
                  "*like* ≥ 1).", "",
                  "| model | threads | target scenes/s | ours like | GFLOP/scene ours / reference | matmul peak GFLOP/s | "
                  "ours % of peak | roofline scenes/s | target | as is / like |", "|---|---|---|---|---|---|---|---|---|---|"]
        for model in order:
            for r in sorted(side[model], key=lambda r: r["threads"]):
                target = TARGETS[model] * r["reference"]["train_scenes_s"] if "reference" in r else None
                ours = r["like"]
                bound = r["peak_gflops"] / ours["gflop_per_scene"] if ours["gflop_per_scene"] else None
                verdict = ("—" if target is None else "met" if ours["train_scenes_s"] >= target
                           else "out of reach" if bound is not None and bound < target else "not met")
                ref_flops = f"{r['reference']['gflop_per_scene']:.3f}" if "reference" in r else "—"
                lines.append(
                    f"| {r['label']} | {r['threads']} | {'not measured' if target is None else f'{target:.1f} ({TARGETS[model]}×)'} | "
                    f"{ours['train_scenes_s']:.1f} | {ours['gflop_per_scene']:.3f} / {ref_flops} | {r['peak_gflops']:.0f} | "
                    f"{100 * ours['peak_fraction']:.1f} | {fmt(bound, 1)} | {verdict} | "
                    f"{r['as is']['train_scenes_s'] / ours['train_scenes_s']:.2f} |")
    memory = next((r for k, r in rows.items() if k == MEMORY_KEY), None)
    if memory:
        met = "met" if memory["peak_rss_mib"] <= memory["target_mib"] else "**not met**"
        lines += ["", f"- {MEMORY_KEY}: peak RSS {memory['peak_rss_mib']:.0f} MiB (own process, one training step on "
                  f"the 64 largest scenes of the sample: {memory['agents']} pedestrians, padded to {memory['padded']} a "
                  f"scene, the model keeping its 6 nearest; data included), target ≤ {memory['target_mib']} MiB: {met}"]
    run = rows.get("run | last")
    if run:
        cut = run["cut"]
        lines += ["", f"- the last run (`{run['command']}`, time box {run['minutes']:g} min) took "
                  f"{run['seconds'] / 60:.1f} min" + (f"; cut to stay within it (rerun to continue, done rows are "
                                                     f"kept): {', '.join(cut)}" if cut else "; nothing was cut")]
    if side:
        commits = {f"{k} `{v[:10]}`" for r in rows.values() if r.get("references") for k, v in r["references"].items()}
        first = next(iter(side.values()))[0]
        d = first.get("data", {})
        lines += [f"- scenes: a seeded {d.get('fraction', 0):.0%} ({d.get('scenes')} scenes, seed {d.get('seed')}) of "
                  f"`{Path(d.get('path', '')).name}`; the reference trainers: " + (", ".join(sorted(commits)) or "not measured"),
                  "- the references' steps: Trajnet++'s `Trainer.train_batch` (lstm/trainer.py, sgan/trainer.py; "
                  "`--loss L2`, ours' MSE; no augmentation); its GAN loop steps the generator on one batch and the "
                  "discriminator on the next, so its scenes/s count two batches a generator + discriminator pair, "
                  "where ours steps both on each batch; AutoBots: train.py's `autobotjoint_train` step (forward, "
                  "`nll_loss_multimodes_joint`, backward, clipping at 5, Adam) without its metric bookkeeping",
                  "- batch-1 ms: `measure_latency` of each side in turn, two passes over the test scenes "
                  f"(the sample's last {first.get('latency_scenes', 12)}, the reference's selection), mean", ""]
    return lines


# how glibc's malloc ran in a memory row measured before the rows recorded it: the trainer fixed
# its mmap threshold at 1 MiB until 2026-12-17
MALLOC_BEFORE = "mmap threshold 1 MiB (the trainer fixed it then)"


def malloc_setting() -> str:
    value = os.environ.get("MALLOC_MMAP_THRESHOLD_")
    return f"MALLOC_MMAP_THRESHOLD_={value}" if value else "glibc's default"


def memory_lines(memory: dict, malloc: set) -> list[str]:
    """The synthetic-scene memory rows (autobots + 3D pose through engine.trainer.train)."""
    if not {1, 3, "recompute"} <= memory.keys():
        return []
    return ["", "### Memory: autobots + 3D pose training at batch 64 (engine.trainer.train, own process)", "",
            f"- peak RSS, 1 epoch: {memory[1]:.0f} MiB; 3 epochs: {memory[3]:.0f} MiB "
            f"({100 * (memory[3] / memory[1] - 1):+.1f} %; the reference trains in 6.5 GB); malloc: "
            f"{', '.join(sorted(malloc))} (`MALLOC_MMAP_THRESHOLD_=1048576` trades time for memory: "
            "docs/backbones_attention.md)",
            f"- the same 1-epoch run with `checkpoint_decoder` true (decoder layers recomputed in the backward "
            f"pass; its time per step: docs/backbones_attention.md): {memory['recompute']:.0f} MiB"]


def tables(rows: dict) -> list[str]:
    """The sections of speed.md for ``rows`` (the backbones' and the memory rows)."""
    results = {k: r for k, r in rows.items() if "backbone" in r}
    memory = {r["epochs"] if not r.get("recompute") else "recompute": r["peak_rss_mib"]
              for r in rows.values() if "epochs" in r}
    malloc = {r.get("malloc", MALLOC_BEFORE) for r in rows.values() if "epochs" in r}
    devices = sorted({k[: -len("_latency_ms")] for r in results.values() for p in ("none", "3d") for k in r[p]
                      if k.endswith("_latency_ms") and k != "latency_ms"})
    lines = side_tables(rows)
    if not results:
        return lines + memory_lines(memory, malloc)
    lines += ["### Every backbone", "",
             "| backbone | configuration | pose | batch | train scenes/s | batch-1 latency ms | train GFLOP/scene | "
             "train % of peak | inference GFLOP/scene | inference % of peak | fast − eager |"
             + ("".join(f" {d} latency ms | {d} train scenes/s |" for d in devices)),
             "|---|---|---|---|---|---|---|---|---|---|---|" + "---|---|" * len(devices)]
    for key, rs in sorted(results.items()):
        for pose in ("none", "3d"):
            r = rs[pose]
            peak_t = fmt(100 * r["train_peak_fraction"], 1) if r["train_peak_fraction"] is not None else "–"
            line = (f"| {rs['backbone']} | {rs['configuration']} | {pose} | {r['batch_size']} | {fmt(r['train_scenes_s'], 1)} | "
                    f"{r['latency_ms']:.2f} ± {r['latency_std_ms']:.2f} | {r['train_gflop_per_scene']:.3f} | {peak_t} | "
                    f"{r['infer_gflop_per_scene']:.3f} | {fmt(100 * r['infer_peak_fraction'], 1)} | {r['fast_vs_eager']:.1e} |")
            for d in devices:
                line += (f" {fmt(r.get(f'{d}_latency_ms'), 2)} ± {fmt(r.get(f'{d}_latency_std_ms'), 2)} | "
                         f"{fmt(r.get(f'{d}_train_scenes_s'), 1)} |")
            lines.append(line)
    lines += ["", "### Pose overhead (3D pose, Social-Pose encoder, interleaved medians)", "",
              "| backbone | configuration | training time | batch-1 latency |", "|---|---|---|---|"]
    for key, rs in sorted(results.items()):
        t = rs.get("train_overhead")
        lines.append(f"| {rs['backbone']} | {rs['configuration']} | {'—' if t is None else f'{100 * t:+.1f} %'} | "
                     f"{100 * rs['latency_overhead']:+.1f} % |")
    lines += memory_lines(memory, malloc)
    lines += ["", "### Notes", "",
              "- *fast − eager*: the largest difference of the predictions (predicted agents' positions, "
              "scales, mode logits) between the fast paths and the plain eager path (`FAST = False` in "
              "AutoBots, `GridPooling.sparse = False`, `PoolHiddenNet.sparse = False`), over test scenes and one training batch.",
              "- FLOPs: `torch.utils.flop_counter` (matmuls, attention; the sparse grid embedding's "
              "`embedding_bag` counted as 2 × entries × width); a training step's FLOPs include the "
              "backward pass. % of peak = FLOPs per scene × scenes per second / the matmul peak."]
    return lines


def side_key(name: str, threads: int) -> str:
    return f"side by side | {name} | {threads} thread{'s' if threads > 1 else ''}"


class Budget:
    """The run's time box: a row's share of what is left, and whether a row still fits."""

    def __init__(self, minutes: float):
        self.end = time.monotonic() + 60 * minutes

    def left(self) -> float:
        return self.end - time.monotonic()

    def share(self, weight: float, weights_left: float, reserve: float) -> float:
        return max(0.0, self.left() - reserve) * weight / weights_left


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    # the references were measured with OMP_NUM_THREADS=2 on 2 cores: the same by default
    parser.add_argument("--threads", type=int,
                        default=int(os.environ.get("OMP_NUM_THREADS", min(2, os.cpu_count() or 1))),
                        help="threads of the every-backbone table (the side-by-side rows run at 1 and 2)")
    parser.add_argument("--references", type=Path,
                        help="folder holding trajnetplusplusbaselines/ and AutoBots/ (parity.py's); without it "
                             "the reference columns say 'not measured'")
    parser.add_argument("--trajnetpp", type=Path, default=SHARED_DATA / "trajnetpp-real" / "trajdata" / "train",
                        help="Trajnet++ training files of the side-by-side rows (a folder of .ndjson or one file)")
    parser.add_argument("--fraction", type=float, default=0.2, help="seeded share of those scenes to use")
    parser.add_argument("--models", default=",".join(SIDE_BY_SIDE), help="side-by-side rows (backbones)")
    parser.add_argument("--side-threads", default=",".join(map(str, SIDE_THREADS)))
    parser.add_argument("--minutes", type=float, default=10.0,
                        help="time box of the whole run: fewer timed steps, then fewer rows (said in the report)")
    parser.add_argument("--steps", type=int, default=3, help="timed training steps at most, per row")
    parser.add_argument("--passes", type=int, default=5)
    parser.add_argument("--latency-scenes", type=int, default=12)
    parser.add_argument("--backbones", default="", help="rows of the every-backbone table (default every backbone)")
    parser.add_argument("--no-table", action="store_true", help="no every-backbone table rows")
    parser.add_argument("--data", default="synthetic", help="scenes of the every-backbone table")
    parser.add_argument("--no-rss", action="store_true", help="no memory rows")
    parser.add_argument("--remeasure", action="store_true", help="measure rows already stored and current too")
    parser.add_argument("--out", type=Path, default=HERE / "speed.md",
                        help="the report; its rows go to benchmarks/results/speed.json for the default, else beside it "
                             "as .json")
    parser.add_argument("--report-only", action="store_true", help="rewrite the Markdown from the stored rows")
    parser.add_argument("--rss-worker", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--rss-recompute", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--memory-worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.rss_worker:
        return rss_worker(args.rss_worker, args.rss_recompute)
    if args.memory_worker:
        return memory_worker(str(args.trajnetpp), args.fraction)
    rows = Rows.behind("speed", args.out)
    if args.report_only:
        return write_markdown(args.out, rows)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    import torch

    budget = Budget(args.minutes)
    started = time.perf_counter()
    command = "python benchmarks/speed.py" + "".join(f" {a}" for a in sys.argv[1:])

    def todo(key: str, need=()) -> bool:
        """Measure ``key``: not stored, stale, lacking a field of ``need``, or --remeasure."""
        return args.remeasure or not rows.done(key) or any(k not in rows.rows[key] for k in need)

    references = None
    if args.references is not None:
        import parity

        try:
            references = References(args.references.resolve())
        except parity.ParityError as exc:
            raise SystemExit(f"speed.py: {exc}") from None
    side_threads = [int(t) for t in args.side_threads.split(",") if t.strip()]
    peaks = {}
    for t in sorted({*side_threads, args.threads}):
        torch.set_num_threads(t)
        peaks[t] = matmul_peak(t)
    need = ("reference",) if references else ()
    # every model at one thread first, then at two: when the time box is short, the 2-thread rows go
    side = [(side_key(n, t), n, t) for t in side_threads for n in (m.strip() for m in args.models.split(",") if m.strip())
            if todo(side_key(n, t), need)]
    cut, measured = [], []
    memory = "autobots" in args.models and not args.no_rss and todo(MEMORY_KEY)
    if side:
        scenes = real_scenes(args.trajnetpp, args.fraction, seed=0)
        print(f"{len(scenes)} scenes of {args.trajnetpp} ({args.fraction:.0%}, seed 0)", flush=True)
        weights = {key: SIDE_BY_SIDE[n][3] * (0.6 if t > 1 else 1.0) for key, n, t in side}
        for key, name, threads in side:
            left = sum(weights[k] for k, _, _ in side if k not in measured and k not in cut)
            reserve = 45.0 if memory else 0.0
            least = SECONDS_PER_WEIGHT * weights[key]  # one untimed and one timed step of each side, and latency
            if budget.left() - reserve < least or len(scenes) < 2 * SIDE_BY_SIDE[name][2]:
                cut.append(key)
                continue
            share = max(least, budget.share(weights[key], left, reserve))
            t0, load = time.perf_counter(), os.getloadavg()[0]
            r = side_by_side(name, threads, scenes, references, args, share, peaks[threads])
            measured.append(key)
            rows.add(key, {**r, "command": command, "references": references.commits if references else None,
                           "data": {"path": str(args.trajnetpp), "fraction": args.fraction, "scenes": len(scenes),
                                    "seed": 0},
                           "load": [load, os.getloadavg()[0]]})
            print(f"{key}: {time.perf_counter() - t0:.0f} s",
                  {k: round(v["train_scenes_s"], 2) for k, v in r.items() if isinstance(v, dict) and "step_s" in v},
                  flush=True)
            write_markdown(args.out, rows)
    if memory:
        if budget.left() > 30:
            t0 = time.perf_counter()
            rows.add(MEMORY_KEY, {**memory_row(args), "command": command, "malloc": malloc_setting(),
                                  "seconds": time.perf_counter() - t0,
                                  "target_mib": MEMORY_TARGET_MIB, "threads": MEMORY_THREADS})
        else:
            cut.append(MEMORY_KEY)
    torch.set_num_threads(args.threads)
    if not args.no_table:
        cut += every_backbone_table(rows, args, budget, peaks[args.threads], command, todo)
    rows.add("run | last", {"command": command, "minutes": args.minutes, "cut": cut,
                            "seconds": time.perf_counter() - started})
    write_markdown(args.out, rows)
    print(f"wrote {args.out} in {(time.perf_counter() - started) / 60:.1f} min" + (f"; cut: {', '.join(cut)}" if cut else ""))


# an every-backbone row's length when it was never measured (the heaviest, trajectory_transformer, took
# about 3 min on a 2-core AMD EPYC); a measured row is expected to take as long as it last did
ROW_SECONDS = 60.0


def expected_seconds(rows: Rows, key: str, default: float = ROW_SECONDS) -> float:
    """How long the row ``key`` should take: its last measurement (current or stale), else ``default``."""
    return float(rows.rows.get(key, {}).get("seconds", default))


def every_backbone_table(rows: Rows, args, budget: Budget, peak: float, command: str, todo) -> list[str]:
    """The every-backbone rows (synthetic scenes, with and without pose) and the memory rows, while the
    time box lasts; returns the keys cut."""
    from socialpose_core.latency import available_devices
    from socialpose_core.plugins import get_manager

    settings = {"data": args.data, "steps": args.steps, "passes": args.passes, "latency_scenes": args.latency_scenes}
    manager = get_manager()
    names = [n.strip() for n in args.backbones.split(",") if n.strip()] or sorted(manager.backbones)
    keyed = [(f"{name} | {label}", name, label, config, size) for name in names
             for label, config, size in variants(name, manager.backbone(name))]
    memory = [] if args.no_rss else [(f"memory | {key}", epochs, recompute) for key, epochs, recompute in
                                     (("1 epoch", 1, False), ("3 epochs", 3, False),
                                      ("1 epoch, checkpoint_decoder", 1, True))]
    keyed = [k for k in keyed if todo(k[0])]
    memory = [m for m in memory if todo(m[0])]
    if not keyed and not memory:
        return []
    if budget.left() < 60:
        return [k[0] for k in keyed] + [m[0] for m in memory]
    train_scenes, test_scenes = load_scenes(args.data, 200, max(args.latency_scenes, 8))
    run = {"command": command, "settings": settings, "peak_gflops": peak,
           "agents": statistics.fmean(s.num_agents for s in test_scenes)}
    devices = available_devices()
    cut = []
    for key, name, label, backbone_config, batch_size in keyed:
        if budget.left() < expected_seconds(rows, key):
            cut.append(key)
            continue
        t0, load = time.perf_counter(), os.getloadavg()[0]
        r = bench_backbone(name, label, backbone_config, batch_size, train_scenes, test_scenes, args, peak, devices)
        rows.add(key, {**run, **r, "backbone": name, "configuration": label,
                       "seconds": time.perf_counter() - t0, "load": [load, os.getloadavg()[0]]})
        print(f"{key}: {time.perf_counter() - t0:.0f} s",
              {p: (r[p]["train_scenes_s"], r[p]["latency_ms"]) for p in ("none", "3d")}, flush=True)
    for key, epochs, recompute in memory:
        if budget.left() < expected_seconds(rows, key, 40.0 * epochs):
            cut.append(key)
            continue
        t0, load = time.perf_counter(), os.getloadavg()[0]
        rows.add(key, {**run, "peak_rss_mib": peak_rss(epochs, args.threads, recompute), "epochs": epochs,
                       "recompute": recompute, "malloc": malloc_setting(), "seconds": time.perf_counter() - t0,
                       "load": [load, os.getloadavg()[0]]})
    return cut


if __name__ == "__main__":
    main()
