"""Nothing in the project loads pickles except ``socialpose_core/restricted_pickle.py`` (ARCHITECTURE §8).

The check walks the syntax tree of every .py file of the repository and fails on: importing
pickle, cPickle, _pickle, dill, cloudpickle or joblib; any ``*.load``/``*.loads``/``Unpickler`` of
those modules; ``torch.load`` without ``weights_only=True``; ``numpy.load`` with
``allow_pickle=True``; ``pandas.read_pickle``.
"""

import ast
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ALLOWED = {ROOT / "socialpose_core" / "restricted_pickle.py"}
PICKLERS = {"pickle", "cPickle", "_pickle", "dill", "cloudpickle", "joblib"}
SKIP_DIRS = {".git", "__pycache__", "build", "dist", "node_modules", "site-packages", "runs"}


def _skipped(folder: str) -> bool:
    return folder in SKIP_DIRS or folder.startswith(".") or folder.endswith(".egg-info") or "venv" in folder


def python_files():
    """Every .py file of the repository, not descending into the folders skipped (CI's .ci/venv holds
    tens of thousands of files)."""
    found = []
    for folder, subfolders, files in os.walk(ROOT):
        subfolders[:] = [d for d in subfolders if not _skipped(d)]
        found += [Path(folder) / f for f in files if f.endswith(".py")]
    return sorted(found)


def _dotted(node) -> str:
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
    return ".".join(reversed(parts))


def _keyword(call: ast.Call, name: str):
    for kw in call.keywords:
        if kw.arg == name:
            return kw.value.value if isinstance(kw.value, ast.Constant) else "not a constant"
    return None


def offences(tree: ast.AST) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, f"import {a.name}") for a in node.names if a.name.split(".")[0] in PICKLERS]
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in PICKLERS:
            found.append((node.lineno, f"from {node.module} import ..."))
        elif isinstance(node, ast.Call):
            name = _dotted(node.func)
            head, _, last = name.rpartition(".")
            if head.split(".")[0] in PICKLERS and last in ("load", "loads", "Unpickler"):
                found.append((node.lineno, f"{name}(...)"))
            elif name == "torch.load" and _keyword(node, "weights_only") is not True:
                found.append((node.lineno, "torch.load without weights_only=True"))
            elif name in ("np.load", "numpy.load") and _keyword(node, "allow_pickle") not in (None, False):
                found.append((node.lineno, f"{name}(allow_pickle=...)"))
            elif last == "read_pickle":
                found.append((node.lineno, f"{name}(...)"))
    return found


def test_no_module_but_the_restricted_unpickler_loads_pickles():
    files = list(python_files())
    assert ROOT / "socialpose_core" / "cli.py" in files and len(files) > 50
    bad = []
    for path in files:
        if path in ALLOWED:
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        bad += [f"{path.relative_to(ROOT)}:{line}: {what}" for line, what in offences(tree)]
    assert not bad, "pickle loading outside socialpose_core/restricted_pickle.py:\n" + "\n".join(bad)


def test_the_check_catches_each_pattern():
    sample = """
import pickle
from cPickle import loads
import dill as d
x = torch.load(f)
y = torch.load(f, weights_only=False)
z = np.load(f, allow_pickle=True)
w = pd.read_pickle(f)
v = pickle.loads(b"")
ok = torch.load(f, weights_only=True)
ok2 = np.load(f)
"""
    lines = sorted(line for line, _ in offences(ast.parse(sample)))
    assert lines == [2, 3, 4, 5, 6, 7, 8, 9]
