"""The ``socialpose`` distribution's entry points as pyproject.toml declares them, for tests.

An editable install records its entry points when it is installed; a checkout whose pyproject
has gained one since (the applications' ``experiments`` and ``navigation``) would not see it
until reinstalled. ``dist_info_folder`` writes a ``.dist-info`` of the distribution as
pyproject.toml declares it now, so importlib.metadata finds every entry point exactly as after
``pip install -e .``; put the folder first on sys.path (or PYTHONPATH for a subprocess)."""

from __future__ import annotations

import os
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]


def declared_entry_points() -> dict[str, str]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return dict(project["entry-points"]["socialpose"])


def dist_info_folder(folder: Path) -> Path:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    dist = folder / f"socialpose-{project['version']}.dist-info"
    dist.mkdir(parents=True, exist_ok=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: {project['version']}\n")
    lines = [f"{name} = {target}" for name, target in declared_entry_points().items()]
    (dist / "entry_points.txt").write_text("[socialpose]\n" + "\n".join(lines) + "\n")
    return folder


def env_with(folder: Path, **extra) -> dict[str, str]:
    """os.environ with ``folder`` first on PYTHONPATH (and ``extra`` set)."""
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(folder), os.environ.get("PYTHONPATH", "")]), **extra}
