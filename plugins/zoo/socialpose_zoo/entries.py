"""The zoo's entries: the folders that hold them, what each says about itself, and the file
``zoo:NAME`` names.

A zoo folder holds ``manifest.json`` (the entries' names and files) and, per entry,
``NAME.safetensors`` (a socialpose checkpoint with the model's weights and config, no optimiser
state) and ``NAME.json`` (its metadata: backbone, pose, data, training command, commit, code
digest, test metrics, licence, and the SHA-256 of the weights file). The folders searched are
those of ``SOCIALPOSE_ZOO_PATH`` (separated like PATH), then the one shipped in this package; the
first to hold a name wins. Everything is read from disk: nothing is downloaded.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Optional

from socialpose_core.datasets.cache import file_sha256
from socialpose_core.engine.checkpoint import CheckpointError

MANIFEST = "manifest.json"
MANIFEST_FORMAT = "socialpose-zoo-1"
ENTRY_FORMAT = "socialpose-zoo-entry-1"
ZOO_PATH_ENV = "SOCIALPOSE_ZOO_PATH"
SHIPPED = Path(__file__).resolve().parent / "weights"
NAME = re.compile(r"[a-z0-9][a-z0-9_.-]{0,99}")


class ZooError(CheckpointError):
    """A zoo entry that cannot be used or built; the message names the entry or file and why."""


def check_name(name: str) -> str:
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise ZooError(f"zoo entry name {name!r}: expected lower-case letters, digits, '_', '.' or '-' "
                       "(at most 100, e.g. vanilla_lstm-3d-bandai)")
    return name


def zoo_folders() -> list[Path]:
    """The folders searched for entries, in order: ``SOCIALPOSE_ZOO_PATH``'s, then the shipped one."""
    extra = [Path(p) for p in os.environ.get(ZOO_PATH_ENV, "").split(os.pathsep) if p.strip()]
    return extra + [SHIPPED]


def read_json(path: Path, what: str) -> dict:
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ZooError(f"{path}: no such file ({what})") from None
    except (OSError, ValueError, RecursionError) as exc:
        raise ZooError(f"{path}: not a readable JSON {what} ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None
    if not isinstance(value, dict):
        raise ZooError(f"{path}: expected a JSON object ({what}), got {type(value).__name__}")
    return value


def read_manifest(folder: Path) -> dict:
    """{name: {"metadata": file, "weights": file}} of one zoo folder (empty where it has no manifest)."""
    path = Path(folder) / MANIFEST
    if not path.is_file():
        return {}
    manifest = read_json(path, "zoo manifest")
    if manifest.get("format") != MANIFEST_FORMAT:
        raise ZooError(f"{path}: format {manifest.get('format')!r}, expected {MANIFEST_FORMAT!r}")
    listed = manifest.get("entries")
    if not isinstance(listed, dict):
        raise ZooError(f"{path}: field 'entries' must be an object of name -> files")
    for name, files in listed.items():
        check_name(name)
        if not (isinstance(files, dict) and files.get("metadata") == f"{name}.json"
                and files.get("weights") == f"{name}.safetensors"):
            raise ZooError(f"{path}: entry {name!r} must list metadata {name}.json and weights {name}.safetensors")
    return listed


class Entry:
    """One zoo entry: its ``name``, its ``folder`` and its ``metadata`` (the entry's JSON)."""

    def __init__(self, name: str, folder: Path):
        self.name, self.folder = name, Path(folder)
        self.metadata_path = self.folder / f"{name}.json"
        self.weights_path = self.folder / f"{name}.safetensors"
        self.metadata = read_json(self.metadata_path, "zoo entry metadata")
        if self.metadata.get("format") != ENTRY_FORMAT or self.metadata.get("name") != name:
            raise ZooError(f"{self.metadata_path}: not the metadata of zoo entry {name!r} "
                           f"(format {self.metadata.get('format')!r}, name {self.metadata.get('name')!r})")
        for key in ("backbone", "pose", "code_digest"):
            if not isinstance(self.metadata.get(key), str):
                raise ZooError(f"{self.metadata_path}: field {key!r} must be a string")
        weights = self.metadata.get("weights")
        if not (isinstance(weights, dict) and isinstance(weights.get("sha256"), str)
                and isinstance(weights.get("bytes"), int)):
            raise ZooError(f"{self.metadata_path}: field 'weights' must hold the file's sha256 and bytes")

    def __getitem__(self, key):
        return self.metadata[key]

    def get(self, key, default=None):
        return self.metadata.get(key, default)

    @property
    def converged(self) -> bool:
        return bool(self.metadata.get("training", {}).get("converged"))

    def verified_weights(self) -> Path:
        """The weights file, after checking it is the one the metadata describes (size and SHA-256)."""
        expected = self.metadata["weights"]
        if not self.weights_path.is_file():
            raise ZooError(f"zoo:{self.name}: its weights file {self.weights_path} is missing")
        if self.weights_path.stat().st_size != expected["bytes"] or file_sha256(self.weights_path) != expected["sha256"]:
            raise ZooError(f"zoo:{self.name}: {self.weights_path} is not the file its metadata describes "
                           "(replaced or corrupted); rebuild the entry")
        return self.weights_path

    def recipe_status(self) -> str:
        """"current" when the code that trains its backbone has the entry's digest, else "stale"."""
        from socialpose_core.engine.code_digest import training_code_digest

        try:
            now = training_code_digest(self.metadata["backbone"])
        except Exception:  # the backbone's plugin is not installed
            return "backbone not installed"
        return "current" if now == self.metadata["code_digest"] else "stale"


def entries(folders: Optional[list] = None) -> dict[str, Entry]:
    """Every entry of the zoo folders (``zoo_folders()`` by default), the first folder's for a
    name held twice, in manifest order."""
    found: dict[str, Entry] = {}
    for folder in zoo_folders() if folders is None else folders:
        for name in read_manifest(folder):
            if name not in found:
                found[name] = Entry(name, folder)
    return found


def get(name: str) -> Entry:
    check_name(name)
    every = entries()
    if name not in every:
        held = ", ".join(sorted(every)) or "no entries"
        raise ZooError(f"zoo:{name}: no such model in the zoo (it holds {held}; `socialpose zoo` lists them)")
    return every[name]


def resolve(name: str) -> Path:
    """The checkpoint file of ``zoo:NAME`` (the ``socialpose.checkpoint_sources`` entry point)."""
    return get(name).verified_weights()
