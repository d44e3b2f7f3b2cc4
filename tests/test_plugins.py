import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from installed_apps import declared_entry_points, dist_info_folder, env_with
from socialpose_core.hookspecs import hookimpl
from socialpose_core.plugins import Manager, PluginError, get_manager

ROOT = Path(__file__).resolve().parents[1]


def test_builtin_plugins_are_found_with_versions():
    manager = Manager()
    assert {"core", "adapters", "lstm"} <= set(manager.plugins)
    assert manager.plugins["core"].distribution == "socialpose" and manager.plugins["core"].version
    assert manager.plugins["lstm"].distribution == "socialpose-plugin-lstm"
    assert "constant_velocity" in manager.backbones and "vanilla_lstm" in manager.backbones
    assert "synthetic" in manager.datasets and "ade" in manager.metrics
    assert manager.plugins["adapters"].hooks == ["build_model", "warm_start"]


def test_backbone_by_plugin_name_and_unknown_name():
    manager = Manager()
    assert manager.backbone("core") is manager.backbones["constant_velocity"]  # the core registers one
    assert len(manager.plugins["lstm"].backbones) > 1
    with pytest.raises(PluginError, match="registers several backbones"):
        manager.backbone("lstm")
    with pytest.raises(PluginError, match="unknown backbone 'nope'; known:"):
        manager.backbone("nope")


class _Broken:
    @hookimpl
    def register_backbones(self, register):
        raise RuntimeError("this plugin is broken")

    @hookimpl
    def register_commands(self, app):
        raise RuntimeError("cannot add its command")


def test_a_broken_plugin_is_reported_and_the_rest_work():
    manager = Manager()
    manager.register(_Broken(), name="broken")
    assert "vanilla_lstm" in manager.backbones
    assert "this plugin is broken" in manager.plugins["broken"].error


def _fake_distribution(tmp_path: Path, module_source: str, name="socialpose_plugin_fake"):
    """A package plus a .dist-info with an entry point, as `pip install` would leave them."""
    (tmp_path / f"{name}.py").write_text(textwrap.dedent(module_source))
    dist = tmp_path / "socialpose_plugin_fake-0.3.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: socialpose-plugin-fake\nVersion: 0.3.0\n")
    (dist / "entry_points.txt").write_text(f"[socialpose]\nfake = {name}\n")
    return tmp_path


def _run(args, path_extra, env_extra=None):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(path_extra), os.environ.get("PYTHONPATH", "")]),
           **(env_extra or {})}
    return subprocess.run([sys.executable, "-m", "socialpose_core.cli", *args], capture_output=True, text=True, env=env,
                          timeout=300)


@pytest.fixture(scope="module")
def listed(tmp_path_factory):
    """`socialpose plugins` once (it imports every backbone, torch included) with the applications'
    entry points installed beside a third-party plugin whose import fails."""
    folder = dist_info_folder(_fake_distribution(tmp_path_factory.mktemp("installed"),
                                                 "raise ImportError('needs a missing library')\n"))
    return folder, _run(["plugins"], folder)


@pytest.fixture(scope="module")
def listed_disabled(listed):
    folder, _ = listed
    off = {"SOCIALPOSE_DISABLE_PLUGINS": "lstm,experiments,navigation"}
    return folder, off, _run(["plugins"], folder, off)


def test_an_entry_point_that_fails_to_import_is_listed_with_its_error(listed):
    _, out = listed
    assert out.returncode == 0, out.stderr
    assert "fake  (socialpose-plugin-fake 0.3.0)" in out.stdout
    assert "error: ImportError: needs a missing library" in out.stdout
    assert "vanilla_lstm" in out.stdout


def test_disabled_plugins_are_not_loaded(listed_disabled):
    _, _, out = listed_disabled
    assert "vanilla_lstm" not in out.stdout and "constant_velocity" in out.stdout


def _listing(text: str) -> dict[str, list[str]]:
    """`socialpose plugins` as {plugin: [its "(distribution version)", then its indented lines]}."""
    blocks: dict[str, list[str]] = {}
    for line in text.splitlines():
        if line and not line.startswith(" "):
            name, _, dist = line.partition("  ")
            blocks[name] = [dist]
        elif line.strip() and blocks:
            blocks[list(blocks)[-1]].append(line.strip())
    return blocks


def test_the_applications_come_in_through_their_entry_points_like_any_plugin(listed):
    assert declared_entry_points()["experiments"] == "socialpose_experiments.plugin"
    assert declared_entry_points()["navigation"] == "socialpose_navigation.plugin"
    folder, out = listed
    assert out.returncode == 0, out.stderr
    blocks = _listing(out.stdout)
    for name, command in (("experiments", "experiment"), ("navigation", "navigate")):
        assert blocks[name][0].startswith("(socialpose ")
        assert f"commands: {command}" in blocks[name] and "hooks: register_commands" in blocks[name], out.stdout
    assert not any(line.startswith("commands:") for line in blocks["core"])
    for args, served in ((["experiment", "--help"], "Run one of the paper's experiments"),
                         (["navigate", "--help"], "Robot crowd navigation")):
        out = _run(args, folder)
        assert out.returncode == 0 and served in out.stdout, out.stderr


def test_disabling_the_applications_removes_their_commands(listed_disabled):
    folder, off, listing = listed_disabled
    help_text = _run(["--help"], folder, off).stdout
    assert "run" in help_text and "experiment" not in help_text and "navigate" not in help_text
    out = _run(["experiment", "main", "--budget", "smoke"], folder, off)
    assert out.returncode == 2 and "No such command 'experiment'" in out.stderr
    assert "experiments  (" not in listing.stdout and "navigation  (" not in listing.stdout
    assert "core  (socialpose" in listing.stdout


class _Commands:
    @hookimpl
    def register_commands(self, app):
        app.command("hello")(lambda: print("hello"))


def test_register_commands_records_what_each_plugin_added_and_survives_a_broken_one():
    import typer
    from typer.testing import CliRunner

    from socialpose_core.cli import register_plugin_commands

    manager = get_manager()
    manager.register(_Commands(), name="hello-plugin")
    manager.register(_Broken(), name="broken-commands")
    try:
        app = typer.Typer()
        app.command("other")(lambda: None)
        register_plugin_commands(app)
        assert manager.plugins["hello-plugin"].commands == ["hello"]
        assert "cannot add its command" in manager.plugins["broken-commands"].error
        assert CliRunner().invoke(app, ["hello"]).output == "hello\n"
    finally:
        manager.unregister("hello-plugin")
        manager.unregister("broken-commands")


@pytest.mark.slow
def test_the_template_plugin_installs_through_its_entry_point_and_runs(tmp_path):
    template = ROOT / "examples" / "socialpose-plugin-template"
    dist = tmp_path / "socialpose_plugin_template-0.1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: socialpose-plugin-template\nVersion: 0.1.0\n")
    (dist / "entry_points.txt").write_text("[socialpose]\ntemplate = socialpose_plugin_template\n")
    path = os.pathsep.join([str(tmp_path), str(template)])
    listed = _run(["plugins"], path)
    assert "template  (socialpose-plugin-template 0.1.0)" in listed.stdout and "template_mlp" in listed.stdout
    ran = _run(["run", "--plugin", "template", "--pose", "3d", "--budget", "smoke", "--out", str(tmp_path / "runs"),
                "--data-opt", "train=40", "--data-opt", "val=10", "--data-opt", "test=10"], path)
    assert ran.returncode == 0, ran.stderr
    assert "+ 3D pose" in ran.stdout and (tmp_path / "runs" / "template_mlp-3d-synthetic-smoke" / "metrics.json").is_file()


class _ReplaceDecoder:
    """A component hook: another plugin's decoder for vanilla_lstm (here the template's MLP)."""

    @hookimpl
    def decoder(self, backbone, config, widths):
        if backbone != "vanilla_lstm":
            return None
        sys.path.insert(0, str(ROOT / "examples" / "socialpose-plugin-template"))
        from socialpose_plugin_template.model import MLPDecoder

        return MLPDecoder(widths.interaction, 16, widths.pred_len)


def test_a_component_hook_replaces_one_part_of_a_backbone():
    from socialpose_core.testing import build

    manager = get_manager()
    manager.register(_ReplaceDecoder(), name="replace-decoder")
    try:
        model, _ = build("vanilla_lstm", "3d")
        assert type(model.decoder).__name__ == "MLPDecoder"
        assert model.decoder.net[0].in_features == model.widths.interaction == model.widths.traj + model.widths.pose
    finally:
        manager.unregister("replace-decoder")
    model, _ = build("vanilla_lstm", "3d")
    assert type(model.decoder).__name__ == "DisplacementDecoder"
