"""The paper's experiments (socialpose_experiments): every one at smoke on small data, the pose
corruptions, attention averaging, the latency function and the command."""

import json
import time

import attrs
import numpy as np
import pytest
import torch

from socialpose_core.batch import collate
from socialpose_core.engine.config import ConfigError
from socialpose_core import pose_corruption as corruption
from socialpose_experiments import EXPERIMENTS, run_experiment
from socialpose_core.latency import Latency, measure_latency
from socialpose_core.plugins import get_manager
from socialpose_core.skeletons import get_skeleton
from socialpose_core.testing import random_scenes

SMALL = {"train": 48, "val": 16, "test": 16}
FAST = "vanilla_lstm"  # the experiment tests' backbone (the default, autobots, is checked once below)


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return tmp_path_factory.mktemp("experiments")  # shared: experiments reuse each other's cached models


# -- every experiment at smoke --------------------------------------------------------------------

@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_every_experiment_runs_at_smoke(name, out):
    start = time.process_time()  # CPU time: a loaded machine stretches the wall clock, not this
    info = run_experiment(name, data_options=SMALL, budget="smoke", out=out, backbone=FAST, say=lambda _: None)
    assert time.process_time() - start < 10.0
    folder = out / name
    report = (folder / "report.md").read_text()
    assert "| " in report and "The paper's" in report
    results = json.loads((folder / "results.json").read_text())
    assert results["experiment"] == name and results["budget"] == "smoke" and results["models"]
    assert info["experiment"] == name
    if name in ("attention", "qualitative"):
        assert list(folder.glob("*.png"))
    if name in ("pixel-space", "jrdb", "cyclists"):
        assert "Stand-in" in report  # the paper's dataset is not here: marked


def test_main_with_the_default_backbone_at_smoke(tmp_path):
    # about 6-9 s on an idle 2-core machine (AutoBots and Social-Transmotion, shrunken); no time bound here
    # because a loaded machine doubles it; the per-experiment bound is checked above
    info = run_experiment("main", data_options=SMALL, budget="smoke", out=tmp_path, say=lambda _: None)
    default = "autobots" if "autobots" in get_manager().backbones else "vanilla_lstm"
    assert info["backbone"] == default
    assert f"{default}/none" in info["models"] and f"{default}/3d" in info["models"]


def test_cached_models_are_loaded_not_retrained(out):
    run_experiment("jrdb", data_options=SMALL, budget="smoke", out=out, backbone=FAST, say=lambda _: None)
    info = run_experiment("jrdb", data_options=SMALL, budget="smoke", out=out, backbone=FAST, say=lambda _: None)
    assert all(m["cached"] for m in info["models"].values())


def test_a_model_cached_before_a_code_change_is_not_reused_after_it(tmp_path, monkeypatch):
    from socialpose_core.engine import code_digest
    from socialpose_experiments.common import Context

    ctx = Context("main", data_options=SMALL, budget="smoke", out=tmp_path, backbone=FAST, say=lambda _: None)
    config = ctx.config(pose="none")
    first = ctx.train(config, "a")
    assert not first.cached and ctx.train(config, "a").cached
    monkeypatch.setattr(code_digest, "training_code_digest", lambda backbone: "other code")
    again = ctx.train(config, "a")
    assert not again.cached and again.folder != first.folder


def test_the_code_digest_covers_what_trains_the_model(tmp_path, monkeypatch):
    from socialpose_core.engine.code_digest import source_digest, training_code_digest, training_modules

    modules = training_modules(FAST)
    for name in ("socialpose_core.engine", "socialpose_core.pose_encoder", "socialpose_core.losses",
                 "socialpose_core.batch", "socialpose_adapters", "socialpose_plugin_lstm"):
        assert name in modules
    assert training_code_digest(FAST) == source_digest(modules)
    package = tmp_path / "fakepkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "model.py").write_text("WIDTH = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    before = source_digest(["fakepkg"])
    (package / "model.py").write_text("WIDTH = 2\n")
    assert source_digest(["fakepkg"]) != before


def test_the_code_digest_leaves_out_what_only_writes_a_run_down():
    from socialpose_core.engine.code_digest import _sources

    engine = {name for name, _ in _sources("socialpose_core.engine")}
    assert {"socialpose_core.engine/trainer.py", "socialpose_core.engine/stopping.py",
            "socialpose_core.engine/evaluate.py", "socialpose_core.engine/config.py"} <= engine
    assert not engine & {"socialpose_core.engine/report.py", "socialpose_core.engine/logs.py",
                         "socialpose_core.engine/code_digest.py", "socialpose_core.engine/run.py",
                         "socialpose_core.engine/side_training.py"}


def test_warm_start_benchmark_runs_are_named_by_the_code(tmp_path):
    import importlib.util
    from pathlib import Path

    from socialpose_core.engine.code_digest import training_code_digest

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "warm_start.py"
    spec = importlib.util.spec_from_file_location("warm_start_bench", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.run_dir(tmp_path, FAST, 0, "traj").name == f"{FAST}-s0-traj-{training_code_digest(FAST)}"


def test_unknown_experiment_is_an_error(tmp_path):
    with pytest.raises(ConfigError, match="expected one of"):
        run_experiment("tables", out=tmp_path)


def test_cyclists_table_counts_both_classes(out):
    info = run_experiment("cyclists", data_options=SMALL, budget="smoke", out=out, backbone=FAST, say=lambda _: None)
    by = info["results"]["table"]["pose"]["by_agent_class"]
    assert "pedestrian" in by and "cyclist" in by
    assert by["cyclist"]["aswaee"] is not None and by["cyclist"]["aswaee"] > 0


def test_cyclists_on_the_urban_format(tmp_path, monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", "off")
    from test_datasets_urban import track, write

    d = tmp_path / "urban"
    for i, (vru, split) in enumerate([("ped", "train"), ("bike", "train"), ("ped", "validation"),
                                      ("bike", "test"), ("ped", "test")]):
        write(d, f"{vru}_{i:03d}", track(vru, split, speed=5.0 if vru == "bike" else 1.5))
    info = run_experiment("cyclists", data=f"urban:{d}", budget="smoke", out=tmp_path / "out", backbone=FAST,
                          say=lambda _: None)
    assert info["stand_in"] is None and info["dataset"] == "urban"
    assert set(info["results"]["table"]["pose"]["by_agent_class"]) == {"pedestrian", "cyclist"}


# -- corruption -----------------------------------------------------------------------------------

def batch3d(count=6, seed=0):
    return collate(random_scenes(count, seed=seed), pose="3d", rotate=True)


def test_gaussian_noise_hits_the_chosen_fraction_of_scenes_only():
    b = collate(random_scenes(200, seed=1), pose="3d")
    noisy = corruption.add_gaussian_noise(b, std=0.1, fraction=0.5, seed=0)
    changed = ((noisy.obs_pose - b.obs_pose).abs().flatten(1).amax(1) > 0)
    assert 0.35 < changed.float().mean() < 0.65
    diff = (noisy.obs_pose - b.obs_pose)[changed][b.pose_mask[changed]]
    assert abs(float(diff.std()) - 0.1) < 0.01 and abs(float(diff.mean())) < 0.01
    assert torch.equal(noisy.pose_mask, b.pose_mask)
    assert (noisy.obs_pose[~noisy.pose_mask] == 0).all() and torch.isfinite(noisy.obs_pose).all()


def test_corruption_is_seeded_per_scene_not_per_batch():
    scenes = random_scenes(5, seed=2)
    whole = corruption.drop_frames(corruption.add_gaussian_noise(collate(scenes, pose="3d"), 0.2, 1.0, seed=3), 0.5, seed=3)
    for i, s in enumerate(scenes):
        alone = corruption.drop_frames(corruption.add_gaussian_noise(collate([s], pose="3d"), 0.2, 1.0, seed=3), 0.5, seed=3)
        n = s.num_agents
        assert torch.allclose(alone.obs_pose[0, :n], whole.obs_pose[i, :n])
        assert torch.equal(alone.pose_mask[0, :n], whole.pose_mask[i, :n])
    other = corruption.add_gaussian_noise(collate(scenes, pose="3d"), 0.2, 1.0, seed=4)
    assert not torch.allclose(other.obs_pose, whole.obs_pose)


def test_limb_occlusion_hides_only_arm_and_leg_joints_at_about_p():
    b = collate(random_scenes(100, seed=3), pose="3d")
    out = corruption.occlude_joints(b, p=0.5, subsets=("arms", "legs"))
    sk = get_skeleton("h36m_17")
    limbs = torch.tensor([n in set(sk.subsets["arms"]) | set(sk.subsets["legs"]) for n in sk.joints])
    hidden = b.pose_mask & ~out.pose_mask
    assert not hidden[..., ~limbs].any()
    rate = hidden[..., limbs].sum() / b.pose_mask[..., limbs].sum()
    assert 0.45 < float(rate) < 0.55
    assert (out.obs_pose[hidden] == 0).all()


def test_right_leg_removal_and_frame_dropping():
    b = batch3d(20)
    leg = get_skeleton("h36m_17").indices("right_leg")
    out = corruption.remove_joints(b, "right_leg")
    assert not out.pose_mask[..., leg].any() and (out.obs_pose[..., leg, :] == 0).all()
    others = [j for j in range(17) if j not in leg]
    assert torch.equal(out.pose_mask[..., others], b.pose_mask[..., others])
    dropped = corruption.drop_frames(b, p=0.5)
    gone = b.pose_mask.any(-1) & ~dropped.pose_mask.any(-1)  # whole frames lost
    partly = (b.pose_mask & ~dropped.pose_mask).any(-1) & dropped.pose_mask.any(-1)
    assert gone.any() and not partly.any()
    assert 0.35 < float(gone.sum() / b.pose_mask.any(-1).sum()) < 0.65


def test_corruption_spec_and_joint_subsets():
    b = collate(random_scenes(4, seed=5), pose="3d", joints=get_skeleton("h36m_17").indices("arms_legs"))
    names = list(get_skeleton("h36m_17").subsets["arms_legs"])
    out = corruption.apply(b, [{"kind": "remove", "subset": "right_leg"}, {"kind": "gaussian", "std": 0.1}], names=names)
    kept = [n for n in names if n not in ("right_knee", "right_ankle")]
    assert not out.pose_mask[..., [names.index("right_knee"), names.index("right_ankle")]].any()
    assert out.pose_mask[..., [names.index(n) for n in kept]].equal(b.pose_mask[..., [names.index(n) for n in kept]])
    with pytest.raises(ValueError, match="kind"):
        corruption.apply(b, {"kind": "blur"})
    with pytest.raises(ValueError, match="unknown options"):
        corruption.apply(b, {"kind": "gaussian", "std": 0.1, "sigma": 2})
    with pytest.raises(ValueError, match="pass the names"):
        corruption.remove_joints(b, "right_leg")  # 8 of 17 joints without their names


def test_training_on_noisy_pose_goes_through_the_config(tmp_path):
    from socialpose_core.engine.config import resolve_config
    from socialpose_core.engine.trainer import train

    scenes = random_scenes(12, seed=6)
    split = {"train": scenes[:8], "val": scenes[8:], "test": scenes[8:]}
    cls = get_manager().backbone(FAST)
    clean = resolve_config(cls, pose="3d", budget="smoke", data="contract", max_steps=2)
    noisy = attrs.evolve(clean, pose_corruption={"kind": "gaussian", "std": 5.0})
    a = train(clean, split, tmp_path / "a").model.state_dict()
    b = train(noisy, split, tmp_path / "b").model.state_dict()
    assert any(not torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(ValueError, match="pose corruption"):
        train(attrs.evolve(clean, pose_corruption={"kind": "blur"}), split, tmp_path / "c")


# -- attention averaging --------------------------------------------------------------------------

class _FixedAttention(torch.nn.Module):
    """A stand-in model whose joint-token encoder puts all attention on one joint of the last frame."""

    def __init__(self, joint, joints=17, kind="joint_token"):
        super().__init__()
        self.joint, self.joints = joint, joints
        self.pose_encoder = type("E", (), {"config": type("C", (), {"kind": kind})()})()

    def encode_pose(self, batch, return_attention=False):
        a, t = batch.A, batch.obs_len
        length = t * self.joints
        w = torch.zeros(a, 2, length, length)
        w[..., (t - 1) * self.joints + self.joint] = 1.0
        return None, [w, w]


def test_attention_is_averaged_into_per_joint_and_per_frame_shares():
    from socialpose_experiments.attention import received_attention

    scenes = random_scenes(5, seed=7)
    config = type("Cfg", (), {"pose": "3d", "normalise_heading": True, "eval_batch_size": 2, "joints": None,
                              "obs_len": 9, "skeleton": "h36m_17"})()
    result = received_attention(_FixedAttention(joint=3), config, scenes)
    tokens = result["tokens"]
    assert tokens.shape == (9, 17)
    assert np.isclose(tokens.sum(), 1.0)
    assert np.isclose(tokens.sum(0)[3], 1.0) and np.isclose(tokens.sum(1)[-1], 1.0)
    assert result["agents"] == sum(int((s.joint_valid3d[:, :9].any((1, 2)) & s.valid[:, :9].any(1)).sum())
                                   for s in scenes)


# -- latency --------------------------------------------------------------------------------------

class _Sleepy(torch.nn.Module):
    def forward(self, batch):
        time.sleep(0.002)
        return batch


class _Item:
    def to(self, device):
        return self


def test_latency_is_mean_and_std_over_passes():
    lat = measure_latency(_Sleepy(), [_Item()] * 4, passes=3, warmup=1)
    assert isinstance(lat, Latency) and len(lat.passes_ms) == 3 and lat.samples == 4
    assert lat.mean_ms >= 2.0 and lat.std_ms >= 0.0
    assert np.isclose(lat.mean_ms, np.mean(lat.passes_ms))
    assert "ms" in str(lat) and lat.device.startswith("cpu")
    with pytest.raises(ValueError):
        measure_latency(_Sleepy(), [], passes=3)


def test_batch1_latency_of_a_real_model():
    from socialpose_core.latency import batch1_latency
    from socialpose_core.testing import build

    model, config = build(FAST, "3d")
    lat = batch1_latency(model, config, random_scenes(3, seed=8), passes=2, warmup=1)
    assert lat.samples == 3 and lat.mean_ms > 0 and model.training is not None


# -- the command ----------------------------------------------------------------------------------

def test_experiment_command(tmp_path):
    import typer
    from typer.testing import CliRunner

    from socialpose_experiments import plugin

    app = typer.Typer()
    plugin.register_commands(app=app)  # what the CLI calls at start, through the entry point
    app.command("other")(lambda: None)
    args = ["experiment", "jrdb", "--budget", "smoke", "--backbone", FAST, "--out", str(tmp_path)]
    args += [x for k, v in SMALL.items() for x in ("--data-opt", f"{k}={v}")]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "| Vanilla-LSTM + 2D Pose |" in (tmp_path / "jrdb" / "report.md").read_text()
    bad = CliRunner().invoke(app, ["experiment", "nope", "--out", str(tmp_path)])
    assert bad.exit_code == 2 and "expected one of" in bad.output


def test_pixel_space_and_jrdb_on_the_real_formats(tmp_path, monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", "off")
    from test_datasets_actev import VIDEO, write_video
    from test_datasets_jrdb import write_scene

    for split, video in VIDEO.items():
        write_video(tmp_path / "actev", split, video, start=36)
    info = run_experiment("pixel-space", data=f"actev:{tmp_path / 'actev'}", budget="smoke", out=tmp_path / "out",
                          backbone=FAST, say=lambda _: None)
    assert info["stand_in"] is None and info["results"]["metrics"]["2d pose"]["overall"]["ade"] > 0
    write_scene(tmp_path / "jrdb")
    info = run_experiment("jrdb", data=f"jrdb:{tmp_path / 'jrdb'}", budget="smoke", out=tmp_path / "out",
                          backbone=FAST, say=lambda _: None)
    assert info["stand_in"] is None and info["dataset"] == "jrdb"


@pytest.mark.parametrize("value, item", [("0.2,abc", "abc"), ("0.2,-1", "-1"), ("0.2,,0.5", None)])
def test_a_bad_number_list_option_is_one_line_naming_it_before_any_training(tmp_path, value, item):
    from socialpose_core.engine.config import ConfigError
    from socialpose_experiments import run_experiment

    with pytest.raises(ConfigError) as err:
        run_experiment("noise", data_options=SMALL, budget="smoke", out=tmp_path, backbone=FAST, say=lambda _: None,
                       options={"test_stds": value})
    assert f"--opt test_stds={item if item else value}" in str(err.value) and "\n" not in str(err.value)
    assert not list(tmp_path.rglob("*.safetensors"))
