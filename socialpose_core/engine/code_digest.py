"""A hash of the code that trains a model, for the caches that keep trained models.

A cache keyed by the config alone would hand back a model trained by older code. The digest
covers the source files of the engine, the batch and feature contracts, the pose encoder, the
losses and metrics, the skeletons, the training-time pose corruption, the neighbour selection, the
plugin packages that build models (the ``build_model`` hook: the adapters) and the package of the
backbone itself; not the engine modules that only write down what a run did (``NOT_TRAINING``), so that a new line
in a report does not make every trained model and shipped weight stale.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import inspect
import subprocess
import sys
from pathlib import Path

TRAINING_MODULES = (
    "socialpose_core.engine", "socialpose_core.batch", "socialpose_core.features", "socialpose_core.modules",
    "socialpose_core.backbone", "socialpose_core.pose_encoder", "socialpose_core.losses", "socialpose_core.metrics",
    "socialpose_core.skeletons", "socialpose_core.pose_corruption", "socialpose_core.neighbours",
)


# engine modules that decide nothing a run trains: its report and tables, its logs, this digest, and
# the orchestration of `socialpose run` (what it decides about a model is in the model's config)
NOT_TRAINING = ("socialpose_core.engine.report", "socialpose_core.engine.logs", "socialpose_core.engine.code_digest",
                "socialpose_core.engine.run", "socialpose_core.engine.side_training")


def _package_of(module_name: str) -> str:
    """The package a module belongs to (the module itself when it is a package or stands alone)."""
    module = sys.modules.get(module_name) or importlib.import_module(module_name)
    if hasattr(module, "__path__") or "." not in module_name:
        return module_name
    return module_name.rpartition(".")[0]


def _sources(module_name: str) -> list[tuple[str, Path]]:
    """(name relative to the module's top folder, path) of the module's file, or every .py under a package."""
    module = sys.modules.get(module_name) or importlib.import_module(module_name)
    file = getattr(module, "__file__", None)
    if file is None:
        return []
    file = Path(file)
    if not hasattr(module, "__path__"):
        return [(module_name, file)]
    return [(f"{module_name}/{p.relative_to(file.parent).as_posix()}", p) for p in sorted(file.parent.rglob("*.py"))
            if _module_name(module_name, p.relative_to(file.parent)) not in NOT_TRAINING]


def _module_name(package: str, relative: Path) -> str:
    parts = relative.with_suffix("").parts
    return ".".join((package, *parts[:-1])) if parts[-1] == "__init__" else ".".join((package, *parts))


def training_modules(backbone: str) -> list[str]:
    """The modules and packages whose source trains ``backbone``'s models."""
    from socialpose_core.plugins import get_manager

    manager = get_manager()
    modules = set(TRAINING_MODULES)
    modules.add(_package_of(manager.backbone(backbone).__module__))
    for impl in manager.pm.hook.build_model.get_hookimpls():
        owner = impl.plugin if inspect.ismodule(impl.plugin) else inspect.getmodule(type(impl.plugin))
        if owner is not None:
            modules.add(_package_of(owner.__name__))
    return sorted(modules)


def source_digest(module_names) -> str:
    """12 hex digits of SHA-256 over the source files of ``module_names`` (packages: every .py in them)."""
    files = dict(item for name in module_names for item in _sources(name))
    h = hashlib.sha256()
    for name in sorted(files):
        data = files[name].read_bytes()
        h.update(f"{name} {len(data)}\n".encode() + data)
    return h.hexdigest()[:12]


@functools.lru_cache(maxsize=None)
def training_code_digest(backbone: str) -> str:
    """The digest of the code that trains ``backbone``'s models (computed once per process)."""
    return source_digest(training_modules(backbone))


def checkout_commit(folder=None) -> str:
    """HEAD of the git checkout holding ``folder`` (default: this package's), ``-dirty`` with
    uncommitted changes to tracked files; "unknown" outside a git checkout (an installed wheel)."""
    folder = Path(folder) if folder is not None else Path(__file__).resolve().parent

    def git(*args):
        return subprocess.run(["git", "-C", str(folder), *args], capture_output=True, text=True, timeout=30)

    try:
        head = git("rev-parse", "HEAD")
        if head.returncode:
            return "unknown"
        dirty = git("status", "--porcelain", "--untracked-files=no").stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head.stdout.strip() + ("-dirty" if dirty else "")
