"""The import layering, named in one place (LAYERS, RULES) and checked on every module's imports.

Every ``import`` and ``from ... import`` counts, the ones inside functions too (a lazy import is
still an arrow), and so does ``importlib.import_module("...")`` with a constant name. From the
bottom up:

- the core: data and contract → engine → CLI (a layer imports its own and those below it);
- the adapters import only the core;
- a backbone plugin imports the core, the adapters and the backbone plugins its distribution
  depends on (pyproject.toml);
- the applications (experiments, navigation) import anything below them, not each other;
- benchmarks/ stand on all of it.

The core, the CLI included, never names the adapters, a backbone plugin or an application: they
reach it through the hooks (``build_model``, ``register_*``, ``register_commands``). docs/design.md
draws the same map.
"""

from __future__ import annotations

import ast
import functools
import re
from collections import defaultdict
from pathlib import Path

import pytest

from installed_apps import tomllib

ROOT = Path(__file__).resolve().parents[1]

# Core modules by layer. A core module not named here is an engine module (engine/, predictor,
# plots, latency, testing, export, ...): it may import data and contract, never the CLI.
DATA_AND_CONTRACT = (
    "socialpose_core",  # the namespace package itself (`from socialpose_core import x` names it too)
    "socialpose_core.scene", "socialpose_core.batch", "socialpose_core.features",
    "socialpose_core.skeletons", "socialpose_core.pose_encoder", "socialpose_core.backbone",
    "socialpose_core.modules", "socialpose_core.losses", "socialpose_core.metrics", "socialpose_core.neighbours",
    "socialpose_core.pose_corruption", "socialpose_core.restricted_pickle", "socialpose_core.hookspecs",
    "socialpose_core.plugins", "socialpose_core.core_plugin", "socialpose_core.datasets*",
    "socialpose_core.backbones*",
)
CLI = ("socialpose_core.cli", "socialpose_core.cli_support")
APPLICATIONS = ("socialpose_experiments", "socialpose_navigation")

# layer -> the layers it may import (besides itself)
RULES = {
    "data": set(),
    "engine": {"data"},
    "cli": {"data", "engine"},
    "adapters": {"data", "engine", "cli"},
    "backbone": {"data", "engine", "cli", "adapters"},  # + the backbone plugins it depends on
    "application": {"data", "engine", "cli", "adapters", "backbone"},
    "benchmarks": {"data", "engine", "cli", "adapters", "backbone", "application"},
}


def _matches(module: str, patterns) -> bool:
    return any(module == p or (p.endswith("*") and (module == p[:-1] or module.startswith(p[:-1] + ".")))
               for p in patterns)


@functools.cache
def backbone_packages() -> dict[str, str]:
    """{package: distribution} of every plugins/<family>/ distribution."""
    found = {}
    for project in sorted(ROOT.glob("plugins/*/pyproject.toml")):
        for package in project.parent.glob("socialpose_plugin_*/__init__.py"):
            found[package.parent.name] = tomllib.loads(project.read_text())["project"]["name"]
    return found


@functools.cache
def backbone_dependencies() -> dict[str, set[str]]:
    """{package: the backbone-plugin packages its distribution depends on}."""
    by_dist = {dist: package for package, dist in backbone_packages().items()}
    deps = {}
    for package, dist in backbone_packages().items():
        project = tomllib.loads((ROOT / "plugins" / package.removeprefix("socialpose_plugin_") /
                                 "pyproject.toml").read_text())["project"]
        names = {re.split(r"[<>=!~ \[;]", d, 1)[0] for d in project.get("dependencies", [])}
        deps[package] = {by_dist[n] for n in names if n in by_dist}
    return deps


def layer_of(module: str) -> str | None:
    top = module.split(".")[0]
    if top == "socialpose_core":
        if _matches(module, CLI):
            return "cli"
        return "data" if _matches(module, DATA_AND_CONTRACT) else "engine"
    if top == "socialpose_adapters":
        return "adapters"
    if top in backbone_packages():
        return "backbone"
    if top in APPLICATIONS:
        return "application"
    if top == "benchmarks":
        return "benchmarks"
    return None  # the standard library and third-party packages


def source_files():
    """(module name, path) of every module the layering covers."""
    roots = [ROOT / "socialpose_core", ROOT / "adapters" / "socialpose_adapters", ROOT / "benchmarks"]
    roots += [ROOT / a for a in APPLICATIONS]
    roots += [ROOT / "plugins" / p.removeprefix("socialpose_plugin_") / p for p in backbone_packages()]
    for root in roots:
        for path in sorted(root.rglob("*.py")):
            parts = (root.name, *path.relative_to(root).with_suffix("").parts)
            yield ".".join(parts[:-1] if parts[-1] == "__init__" else parts), path


@functools.cache
def imports(module: str, path: Path) -> tuple[tuple[int, str], ...]:
    """(line, imported module) of every import in the file, relative ones resolved (parsed once a
    file: the tests that add an import check the project again with one file replaced)."""
    return tuple(_imports(module, path))


def _imports(module: str, path: Path):
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            yield node.lineno, base
            for alias in node.names:  # `from socialpose_core import cli` imports socialpose_core.cli
                yield node.lineno, f"{base}.{alias.name}"
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            yield node.lineno, node.args[0].value


def _known(name: str, modules: set[str]) -> str:
    """``name`` itself when it is a module, else its package (a name imported from a module)."""
    return name if name in modules or "." not in name else _known(name.rpartition(".")[0], modules)


def violations(files: dict[str, Path] | None = None) -> list[str]:
    """One line per import against RULES: file:line, the importer's layer and module, the imported."""
    files = dict(source_files()) if files is None else files
    modules = set(files)
    deps = backbone_dependencies()
    found = []
    for module, path in files.items():
        mine = layer_of(module)
        top = module.split(".")[0]
        by_line = defaultdict(set)
        for line, imported in imports(module, path):
            by_line[line].add(_known(imported, modules))
        for line, names in sorted(by_line.items()):
            # `from a import b` names a and a.b: the most specific module stands for both
            for name in sorted(n for n in names if not any(m.startswith(n + ".") for m in names)):
                theirs = layer_of(name)
                if theirs is None or name.split(".")[0] == top and (theirs == mine):
                    continue  # outside the project, or inside the importer's own package and layer
                allowed = theirs in RULES[mine] or (theirs == mine and mine in ("data", "engine", "cli"))
                allowed |= mine == "backbone" and theirs == "backbone" and name.split(".")[0] in deps[top]
                if not allowed:
                    where = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name
                    found.append(f"{where}:{line}: {mine} module {module} imports {theirs} {name}")
    return found


def test_every_import_follows_the_layering():
    assert violations() == []


def test_the_layering_covers_the_project():
    files = dict(source_files())
    assert {"socialpose_core.cli", "socialpose_core.cli_support", "socialpose_core.engine.trainer",
            "socialpose_adapters.model", "socialpose_plugin_gan.gan", "socialpose_experiments.common",
            "socialpose_navigation.command"} <= set(files)
    assert {layer_of(m) for m in files} == set(RULES)
    stale = [p for p in DATA_AND_CONTRACT[1:] + CLI if not any(_matches(m, [p]) for m in files)]
    assert not stale, "LAYERS names modules that are gone"
    assert backbone_dependencies()["socialpose_plugin_gan"] == {"socialpose_plugin_lstm"}


@pytest.mark.parametrize("source, message", [
    ("from socialpose_core import cli\n", "data module socialpose_core.scene imports cli socialpose_core.cli"),
    ("def f():\n    import socialpose_experiments.common\n",
     "data module socialpose_core.scene imports application socialpose_experiments.common"),
    ("import importlib\nimportlib.import_module('socialpose_adapters.model')\n",
     "data module socialpose_core.scene imports adapters socialpose_adapters.model"),
    ("from .engine import trainer\n", "data module socialpose_core.scene imports engine socialpose_core.engine.trainer"),
    ("from socialpose_navigation import crowd\n",
     "data module socialpose_core.scene imports application socialpose_navigation.crowd"),
])
def test_an_import_against_the_layering_is_named_with_its_file_and_line(source, message, tmp_path):
    files = dict(source_files())
    text = files["socialpose_core.scene"].read_text() + "\n" + source
    fake = tmp_path / "scene.py"
    fake.write_text(text)
    files["socialpose_core.scene"] = fake
    found = violations(files)
    line = len(text.splitlines())  # the import is the last line
    assert found == [f"scene.py:{line}: {message}"]


def test_an_application_may_not_import_another_and_a_plugin_only_what_it_depends_on(tmp_path):
    files = dict(source_files())
    for module, source in (("socialpose_navigation.metrics", "from socialpose_experiments import common\n"),
                           ("socialpose_plugin_lstm.vanilla", "import socialpose_plugin_gan.gan\n"),
                           ("socialpose_adapters.widths", "from socialpose_plugin_lstm import vanilla\n")):
        fake = tmp_path / f"{module}.py"
        fake.write_text(files[module].read_text() + "\n" + source)
        files[module] = fake
    assert sorted(v.split(": ", 1)[1] for v in violations(files)) == [
        "adapters module socialpose_adapters.widths imports backbone socialpose_plugin_lstm.vanilla",
        "application module socialpose_navigation.metrics imports application socialpose_experiments.common",
        "backbone module socialpose_plugin_lstm.vanilla imports backbone socialpose_plugin_gan.gan",
    ]
