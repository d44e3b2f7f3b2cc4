"""Binary cache of parsed datasets, and the small helpers the file readers share.

``cached_load(name, paths, options, loader)`` returns ``loader()``'s Dataset, from a safetensors
file when one was written for the same inputs. The key hashes:

- the reader: its name and a digest of its source code and of every module it imports from its
  own package or ``socialpose_core`` (``code_digest``; the module is ``loader.__module__``), so
  an edited reader never serves a cache its old code wrote, and nobody has to bump a version;
- its options;
- each input file: the split it is read as (``paths`` may map a role such as ``"train"`` to its
  files; moving a file from train/ to val/ changes the key), its path relative to the inputs'
  common folder, and the SHA-256 of its content.

Content hashes are remembered in ``hashes.json`` by (path, size, mtime, ctime, inode), so a
second load of a large unchanged folder only stats its files. ctime is the kernel's last-change
time of the file (content or metadata) and cannot be set by a program, so an edit that keeps the
size and restores the mtime (``touch -d``, ``cp -p``, ``os.utime``) still changes it. An entry is
trusted only when the file's ctime lies more than ``RACY_SECONDS`` before the moment it was
hashed: two writes within one timestamp tick can leave the same ctime, so a file hashed right
after a change is hashed again on its next load (the "racy clean" rule of git's index). Where
ctime is not a change time (Windows) every load hashes the content. Files live under
``$SOCIALPOSE_CACHE`` or ``~/.cache/socialpose``; ``SOCIALPOSE_CACHE=off`` disables the cache.

Layout of one cache file: for each split, every scene's arrays concatenated along the agent
axis (``{split}/traj [sum N, T, 2]``, ``valid``, ``agent_class``, ``pose3d``/``pose2d`` with
their masks, ``offsets [S + 1]``) plus per-scene numbers (trajectory type, fps, flags); names,
ids and sub-types are JSON in the safetensors metadata. Nothing is pickled. Writes go to a
temporary file renamed into place (``os.replace``), so a crashed or concurrent writer never
leaves a half file. A cache that cannot be read is ignored and rewritten.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterable, Mapping, Optional, Union

import numpy as np

from socialpose_core.datasets import DataError, option_bool
from socialpose_core.datasets.reader_checks import read_text
from socialpose_core.scene import Dataset, Protocol, Scene, SceneMeta

LAYOUT_VERSION = "2"  # of the cache file and its key, not of any reader
RACY_SECONDS = 2.0
TRUST_STAT = os.name != "nt"  # st_ctime is the creation time on Windows
SPLITS = ("train", "val", "test")


# ---------------------------------------------------------------------------------------------
# bad input


class Problems:
    """Bad input found while reading: raised at once, or counted and skipped with ``skip_bad``."""

    def __init__(self, skip_bad: bool):
        self.skip_bad = skip_bad
        self.count = 0
        self.reasons: dict[str, int] = {}
        self.first: Optional[str] = None

    def bad(self, where: str, message: str, reason: Optional[str] = None):
        """Report ``where`` (file:line) with ``message``; raises DataError unless skipping."""
        text = f"{where}: {message}"
        if not self.skip_bad:
            raise DataError(text + " (--data-opt skip_bad=true loads the rest)")
        self.count += 1
        key = reason or message
        self.reasons[key] = self.reasons.get(key, 0) + 1
        if self.first is None:
            self.first = text

    def summary(self) -> str:
        if not self.count:
            return ""
        why = "; ".join(f"{n} x {r}" for r, n in sorted(self.reasons.items(), key=lambda kv: -kv[1])[:5])
        return f"skipped {self.count} bad input item(s): {why} (first: {self.first})"

    def report(self, name: str) -> str:
        """Print one stderr line when something was skipped; returns the line ('' if nothing)."""
        line = self.summary()
        if line:
            print(f"socialpose: {name}: {line}", file=sys.stderr)
        return line


def read_lines(path: Path, what: str) -> list[str]:
    """The lines of a UTF-8 text file (``reader_checks.read_text``: a leading byte-order mark
    dropped, a byte that is not UTF-8 one DataError at its line and column); lines end at ``\n``
    (``\r\n`` too) only, never at the other separators ``str.splitlines`` knows (U+2028 inside a
    JSON string, a form feed). A NUL byte anywhere (no text format holds one; inside a table cell it
    would make another agent id) is one DataError saying ``what`` was expected."""
    text = read_text(path, what)
    nul = text.find("\x00")
    if nul >= 0:
        raise DataError(f"{path}:{text.count(chr(10), 0, nul) + 1}: a NUL byte; expected {what}")
    lines = text.split("\n")
    return [line[:-1] if line.endswith("\r") else line for line in lines]


def skip_bad_option(options: dict) -> bool:
    return option_bool(options, "skip_bad", False)


def split_indices(count: int, fractions: tuple[float, ...], seed: int) -> list[np.ndarray]:
    """Seeded random partition of ``range(count)``: one index array per fraction, then the rest."""
    order = np.random.default_rng(seed).permutation(count)
    out, start = [], 0
    for f in fractions:
        k = int(round(f * count))
        out.append(np.sort(order[start:start + k]))
        start += k
    out.append(np.sort(order[start:]))
    return out


# ---------------------------------------------------------------------------------------------
# cache


def cache_dir() -> Optional[Path]:
    value = os.environ.get("SOCIALPOSE_CACHE")
    if value and value.lower() in ("off", "0", "none", "false"):
        return None
    return Path(value) if value else Path.home() / ".cache" / "socialpose"


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB blocks (the cache's content hashes, checkpoints, zoo weights)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _content_hash(path: Path, index: dict) -> tuple[str, bool]:
    """(SHA-256 of the resolved ``path``, whether it was read): from ``index`` where the file's stat shows it
    unchanged (module docstring); a fresh hash is recorded in ``index``."""
    st = path.stat()
    key = str(path)
    stamp = [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino]
    entry = index.get(key)
    if (TRUST_STAT and isinstance(entry, list) and len(entry) == 6 and entry[:4] == stamp
            and st.st_ctime_ns < entry[4] - RACY_SECONDS * 1e9):
        return entry[5], False
    hashed_at = time.time_ns()
    digest = file_sha256(path)
    index[key] = stamp + [hashed_at, digest]
    return digest, True


def _load_index(directory: Path) -> dict:
    try:
        index = json.loads((directory / "hashes.json").read_text())
    except (OSError, ValueError):
        return {}
    return index if isinstance(index, dict) else {}


def _atomic_write_bytes(target: Path, data: bytes):
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=target.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _module_file(name: str) -> Optional[Path]:
    top, _, rest = name.partition(".")
    try:
        package = importlib.import_module(top)
    except ImportError:
        return None
    for base in getattr(package, "__path__", None) or []:
        stem = Path(base, *rest.split(".")) if rest else Path(base)
        for candidate in ((stem.with_suffix(".py"), stem / "__init__.py") if rest else (stem / "__init__.py",)):
            if candidate.is_file():
                return candidate
    if not rest and getattr(package, "__file__", None):
        return Path(package.__file__)
    return None


_IMPORT = re.compile(r"^[ \t]*(?:from[ \t]+(\.*[\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n#]*)|import[ \t]+([^\n#]*))",
                     re.M)


def _imported_names(path: Path, module: str) -> set[str]:
    """Every module an import statement anywhere in the file may name (``from a import b`` gives
    a and a.b). A regular expression, not the ``ast``: ten times faster, and an import it also
    finds in a docstring only widens the digest."""
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    names = set()
    for base, items, plain in _IMPORT.findall(path.read_text(encoding="utf-8")):
        if plain:
            names.update(part.split(" as ")[0].strip() for part in plain.split(","))
            continue
        dots = len(base) - len(base.lstrip("."))
        if dots:
            parent = package[:len(package) - (dots - 1)]
            base = ".".join(parent + ([base.lstrip(".")] if base.lstrip(".") else []))
        names.add(base)
        for part in items.strip("()").replace("\\", " ").split(","):
            item = part.split(" as ")[0].strip()
            if item:
                names.add(f"{base}.{item}")
    return {n for n in names if n}


@functools.lru_cache(maxsize=None)
def code_digest(module: str) -> str:
    """SHA-256 of ``module``'s source and of every module it imports, transitively, from its own
    top-level package or ``socialpose_core`` (imports inside functions included): the code that
    decides what a reader returns. Computed once per process (a few ms)."""
    scope = {module.split(".")[0], "socialpose_core"}
    files: dict[str, Path] = {}
    todo = [module]
    while todo:
        name = todo.pop()
        if name in files or name.split(".")[0] not in scope:
            continue
        path = _module_file(name)
        files[name] = path
        if path is not None:
            todo.extend(_imported_names(path, name))
    h = hashlib.sha256()
    for name, path in sorted((n, p) for n, p in files.items() if p is not None):
        h.update(f"{name}|{len(path.read_bytes())}|".encode())
        h.update(path.read_bytes())
    return h.hexdigest()


Inputs = Union[Iterable, Mapping[str, Iterable]]


def _roles(paths: Inputs) -> list[tuple[str, Path]]:
    """(role, path) pairs: a mapping gives each file the split it is read as; a plain list has one role."""
    if isinstance(paths, Mapping):
        return [(str(role), Path(p)) for role, ps in paths.items() for p in ps]
    return [("", Path(p)) for p in paths]


def cache_key(name: str, paths: Inputs, options: dict, version: str = "", directory: Optional[Path] = None,
              code: str = "") -> str:
    """Key of a cached Dataset (module docstring); ``code`` is the reader's ``code_digest``."""
    directory = directory or cache_dir() or Path(tempfile.gettempdir())
    index = _load_index(directory)
    files = _roles(paths)
    resolved = [p.resolve() for _, p in files]
    root = Path(os.path.commonpath([str(p.parent) for p in resolved])) if resolved else Path()
    h = hashlib.sha256()
    h.update(f"{name}|{LAYOUT_VERSION}|{version}|{code}|".encode())
    h.update(json.dumps({k: str(v) for k, v in sorted(options.items()) if k != "cache"}, sort_keys=True).encode())
    fresh = False
    for (role, _), full in sorted(zip(files, resolved), key=lambda x: (x[0][0], str(x[1]))):
        digest, read = _content_hash(full, index)
        fresh |= read
        h.update(f"|{role}|{full.relative_to(root).as_posix()}|{digest}".encode())
    if fresh and cache_dir() is not None:
        try:
            _atomic_write_bytes(directory / "hashes.json", json.dumps(index).encode())
        except OSError:
            pass
    return h.hexdigest()[:32]


def _protocol_dict(p: Protocol) -> list:
    return [p.obs_len, p.pred_len, p.fps, p.units]


def dataset_to_tensors(dataset: Dataset, extra: Optional[dict] = None):
    """(tensors, metadata) for safetensors; raises ValueError where a split mixes pose layouts."""
    tensors: dict[str, np.ndarray] = {}
    meta: dict = {"name": dataset.name, "protocol": _protocol_dict(dataset.protocol),
                  "description": dataset.description, "extra": extra or {}, "splits": {}}
    for split in SPLITS:
        scenes = dataset.split(split)
        info: dict = {"count": len(scenes)}
        meta["splits"][split] = info
        if not scenes:
            continue
        counts = np.array([s.num_agents for s in scenes], dtype=np.int64)
        tensors[f"{split}/offsets"] = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        tensors[f"{split}/traj"] = np.concatenate([s.traj for s in scenes]).astype(np.float32)
        tensors[f"{split}/valid"] = np.concatenate([s.valid for s in scenes]).astype(np.uint8)
        tensors[f"{split}/agent_class"] = np.concatenate([s.agent_class for s in scenes]).astype(np.int64)
        tensors[f"{split}/traj_type"] = np.array([s.meta.traj_type for s in scenes], dtype=np.int64)
        pkeys = [json.dumps(_protocol_dict(s.meta.protocol)) for s in scenes]
        protocols = sorted(set(pkeys))
        tensors[f"{split}/protocol"] = np.array([protocols.index(k) for k in pkeys], dtype=np.int64)
        info["protocols"] = [json.loads(k) for k in protocols]
        info["ids"] = [s.meta.scene_id for s in scenes]
        info["datasets"] = sorted({s.meta.dataset for s in scenes})
        tensors[f"{split}/dataset"] = np.array([info["datasets"].index(s.meta.dataset) for s in scenes], dtype=np.int64)
        info["subtypes"] = [list(s.meta.traj_subtypes) for s in scenes]
        tensors[f"{split}/pose2d_scale"] = np.array([s.meta.pose2d_scale for s in scenes], dtype=np.float64)
        for kind in ("3d", "2d"):
            has = [s.has_pose(kind) for s in scenes]
            if not any(has):
                continue
            if not all(has):
                raise ValueError(f"split {split}: some scenes have pose{kind} and some not")
            skels = {getattr(s.meta, f"skeleton{kind}") for s in scenes}
            if len(skels) != 1:
                raise ValueError(f"split {split}: several skeletons {sorted(skels)}")
            info[f"skeleton{kind}"] = skels.pop()
            tensors[f"{split}/pose{kind}"] = np.concatenate([getattr(s, f"pose{kind}") for s in scenes]).astype(np.float32)
            tensors[f"{split}/joint_valid{kind}"] = np.concatenate(
                [getattr(s, f"joint_valid{kind}") for s in scenes]).astype(np.uint8)
    return tensors, meta


def _fast_scene(traj, valid, meta, agent_class, pose3d, jv3, pose2d, jv2) -> Scene:
    """A Scene from arrays that were validated when the cache was written (no re-checking)."""
    scene = object.__new__(Scene)
    for key, value in (("traj", traj), ("valid", valid), ("meta", meta), ("agent_class", agent_class),
                       ("pose3d", pose3d), ("joint_valid3d", jv3), ("pose2d", pose2d), ("joint_valid2d", jv2)):
        object.__setattr__(scene, key, value)
    return scene


def tensors_to_dataset(tensors: dict, meta: dict) -> Dataset:
    splits = {}
    for split in SPLITS:
        info = meta["splits"][split]
        if not info["count"]:
            splits[split] = []
            continue
        g = lambda k: tensors.get(f"{split}/{k}")  # noqa: E731
        off = g("offsets")
        traj, valid, ac = g("traj"), g("valid").astype(bool), g("agent_class")
        protocols = [Protocol(int(a), int(b), float(c), str(d)) for a, b, c, d in info["protocols"]]
        pidx, ttype, scale, didx = g("protocol"), g("traj_type"), g("pose2d_scale"), g("dataset")
        p3, p2 = g("pose3d"), g("pose2d")
        j3 = g("joint_valid3d").astype(bool) if p3 is not None else None
        j2 = g("joint_valid2d").astype(bool) if p2 is not None else None
        s3, s2 = info.get("skeleton3d"), info.get("skeleton2d")
        scenes = []
        for i, sid in enumerate(info["ids"]):
            a, b = int(off[i]), int(off[i + 1])
            m = SceneMeta(dataset=info["datasets"][int(didx[i])], scene_id=sid, protocol=protocols[int(pidx[i])],
                          skeleton3d=s3, skeleton2d=s2, pose2d_scale=float(scale[i]), traj_type=int(ttype[i]),
                          traj_subtypes=tuple(info["subtypes"][i]))
            scenes.append(_fast_scene(traj[a:b], valid[a:b], m, ac[a:b],
                                      None if p3 is None else p3[a:b], None if j3 is None else j3[a:b],
                                      None if p2 is None else p2[a:b], None if j2 is None else j2[a:b]))
        splits[split] = scenes
    a, b, c, d = meta["protocol"]
    return Dataset(name=meta["name"], protocol=Protocol(int(a), int(b), float(c), str(d)),
                   train=splits["train"], val=splits["val"], test=splits["test"], description=meta["description"])


def save_dataset(dataset: Dataset, target: Path, extra: Optional[dict] = None):
    from safetensors.numpy import save

    tensors, meta = dataset_to_tensors(dataset, extra)
    if not tensors:
        tensors = {"empty": np.zeros(1, dtype=np.uint8)}
    data = save(tensors, metadata={"socialpose": json.dumps(meta)})
    _atomic_write_bytes(target, data)


def load_cached(target: Path) -> tuple[Dataset, dict]:
    from safetensors import safe_open
    from safetensors.numpy import load

    data = target.read_bytes()
    with safe_open(str(target), framework="numpy") as f:
        meta = json.loads(f.metadata()["socialpose"])
    tensors = load(data)
    return tensors_to_dataset(tensors, meta), meta.get("extra", {})


def cached_load(name: str, paths: Inputs, options: dict, loader: Callable[[], Dataset],
                version: str = "", warn: Optional[str] = None) -> Dataset:
    """``loader()``'s Dataset, cached in safetensors keyed by the reader's code, options and files.

    ``paths``: the input files, or a mapping from the split each is read as to its files (pass
    the mapping wherever a file's folder decides its split). ``version`` is optional: the code
    digest of ``loader.__module__`` already changes with the reader. ``--data-opt cache=false``
    (or ``SOCIALPOSE_CACHE=off``) bypasses the cache. A skipped-input line the reader printed on
    the first load is stored and printed again on cached loads.
    """
    directory = cache_dir()
    if directory is None or not option_bool(options, "cache", True):
        return loader()
    if not isinstance(paths, Mapping):
        paths = list(paths)
    code = code_digest(getattr(loader, "__module__", None) or __name__)
    key = cache_key(name, paths, options, version, directory, code)
    target = directory / f"{name}-{key}.safetensors"
    if target.exists():
        try:
            dataset, extra = load_cached(target)
            if extra.get("warning"):
                print(f"socialpose: {name}: {extra['warning']}", file=sys.stderr)
            return dataset
        except Exception:  # a damaged or foreign file: rebuild it
            pass
    dataset = loader()
    try:
        save_dataset(dataset, target, {"warning": getattr(dataset, "_warning", "") or _warning_of(dataset)})
    except (OSError, ValueError):
        pass
    return dataset


def _warning_of(dataset: Dataset) -> str:
    marker = "[skipped "
    d = dataset.description or ""
    i = d.find(marker)
    return d[i + 1:].rstrip("]") if i >= 0 else ""


def with_warning(description: str, warning: str) -> str:
    """Append the skipped-input summary to a dataset description (how readers report it)."""
    return f"{description} [{warning}]" if warning else description
