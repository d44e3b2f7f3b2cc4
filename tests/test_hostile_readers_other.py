"""Hostile input for the BVH, H3.6M, JTA, ACTEV, Urban and JRDB readers: hypothesis builds malformed
but plausible files and option values from a small clean dataset of each format.

Every case must end in valid scenes or in one DataError line that names the file (for a text
format with a changed line: ``file:line``) or the option; never another exception. Where the
change makes the input invalid (a number that is NaN, infinite, beyond float32 or not a number,
a field of the wrong type, a missing required field, a repeated row, an empty or binary file), the
scenes must equal a clean parse of the unchanged files, or the load must report what it skipped
(``skip_bad``). Changes that keep the data (a UTF-8 BOM, CRLF or CR line breaks, blank lines, an
extra JSON key) must give exactly the clean scenes. Changes to a plausible other value (-1, 0,
null, a dropped line) may change the data and must only not crash.

The run is derandomised (a fixed seed) with a few examples per format; ``HOSTILE_EXAMPLES=N`` runs
N examples per format instead.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from socialpose_core import restricted_pickle  # noqa: E402
from socialpose_core.datasets import DataError  # noqa: E402
from socialpose_core.datasets import actev, bvh, h36m, jrdb, jta, urban  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import test_datasets_actev as actev_fixture  # noqa: E402
import test_datasets_bvh as bvh_fixture  # noqa: E402
import test_datasets_h36m as h36m_fixture  # noqa: E402
import test_datasets_jrdb as jrdb_fixture  # noqa: E402
import test_datasets_jta as jta_fixture  # noqa: E402
import test_datasets_urban as urban_fixture  # noqa: E402

LONG_RUN = int(os.environ.get("HOSTILE_EXAMPLES", "0") or 0)


def examples(normal: int):
    return settings(max_examples=LONG_RUN or normal, derandomize=True, deadline=None, database=None,
                    suppress_health_check=list(HealthCheck))


@pytest.fixture(scope="module", autouse=True)
def _no_cache():
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SOCIALPOSE_CACHE", "off")
        yield


# ---------------------------------------------------------------------------------------------
# the clean datasets, written once


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    base = tmp_path_factory.mktemp("clean")
    roots = {}
    roots["bvh"] = base / "bvh"
    for i in range(2):
        bvh_fixture.write_bandai(roots["bvh"] / f"c{i}.bvh", frames=100, speed_cm=3.0 + i)
    roots["h36m"] = base / "h36m"
    for s in ("S1", "S11", "S9"):
        h36m_fixture.write_txt(roots["h36m"] / s / "walking_1.txt", h36m_fixture.walk(n=430))
    roots["jta"] = base / "jta"
    jta_fixture.write_sequence(roots["jta"] / "annotations" / "train" / "seq_1.json", num_frames=254)
    roots["actev"] = base / "actev"
    for split, video in actev_fixture.VIDEO.items():
        actev_fixture.write_video(roots["actev"], split, video, n_steps=21, start=36)
    roots["urban"] = base / "urban"
    for i, split in enumerate(("train", "validation", "test")):
        urban_fixture.write(roots["urban"], f"ped_{i}", urban_fixture.track("ped", split, n=82))
    roots["jrdb"] = base / "jrdb"
    jrdb_fixture.write_scene(roots["jrdb"], n_frames=200)
    return roots


READERS = {"bvh": bvh.load, "h36m": h36m.load, "jta": jta.load, "actev": actev.load, "urban": urban.load,
           "jrdb": jrdb.load}
BASE_OPTIONS = {"jta": {"balance": "false"}, "jrdb": {"require_pose": "false"}}
_parsed: dict = {}


def clean_parse(roots, name):
    if name not in _parsed:
        _parsed[name] = READERS[name](str(roots[name]), dict(BASE_OPTIONS.get(name, {})))
        assert _parsed[name].train or _parsed[name].val or _parsed[name].test
    return _parsed[name]


def files_of(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file())


class Copy:
    """A scratch copy of one clean dataset, removed afterwards."""

    def __init__(self, root: Path):
        self.dir = Path(tempfile.mkdtemp(prefix="hostile-"))
        self.root = self.dir / root.name
        shutil.copytree(root, self.root)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        shutil.rmtree(self.dir, ignore_errors=True)


# ---------------------------------------------------------------------------------------------
# outcomes


def load(name, root, options):
    """('ok', dataset) or ('error', message); any other exception fails the test."""
    try:
        return "ok", READERS[name](str(root), {**BASE_OPTIONS.get(name, {}), **options})
    except DataError as exc:
        message = str(exc)
        assert "\n" not in message and message, f"not one line: {message!r}"
        return "error", message


def same_scenes(a, b) -> bool:
    for split in ("train", "val", "test"):
        sa, sb = a.split(split), b.split(split)
        if [s.meta.scene_id for s in sa] != [s.meta.scene_id for s in sb]:
            return False
        for x, y in zip(sa, sb):
            if x.meta.pose2d_scale != y.meta.pose2d_scale or not np.array_equal(x.valid, y.valid):
                return False
            for field in ("traj", "pose3d", "pose2d", "joint_valid3d", "joint_valid2d", "agent_class"):
                u, v = getattr(x, field), getattr(y, field)
                if (u is None) != (v is None) or (u is not None and not np.array_equal(u, v, equal_nan=True)):
                    return False
    return True


# errors about a file as a whole, where no one line is at fault
FILE_LEVEL = ("empty file", "no joint for h36m_17", "no MOTION section", "no ROOT joint", "motion lines; 'Frames:",
              "MOTION without")


def check(name, roots, root, changed: Path, options, kind: str, line: int | None = None):
    """kind: 'same' (the data must not change), 'strict' (error, the clean scenes or a skip report)
    or 'any' (anything but a crash)."""
    status, out = load(name, root, options)
    if status == "error":
        assert changed.name in out or str(root) in out or "--data-opt" in out, f"names no file: {out}"
        if line is not None and changed.name in out and kind != "any":
            assert re.search(re.escape(changed.name) + r":\d+: ", out) or any(m in out for m in FILE_LEVEL), \
                f"no line: {out}"
        assert kind != "same", f"a change that keeps the data was refused: {out}"
        return
    if kind == "same":
        assert same_scenes(out, clean_parse(roots, name)), "a change that keeps the data changed the scenes"
    elif kind == "strict":
        assert "skipped" in out.description or same_scenes(out, clean_parse(roots, name)), \
            f"invalid input silently changed the dataset ({changed.name})"


# ---------------------------------------------------------------------------------------------
# text formats: BVH, H3.6M exp-map, ACTEV trajectories

BAD_TOKENS = ["nan", "NaN", "inf", "-inf", "1e300", "-1e300", "1e400", "abc", "0x1F", "1,5", "--1", "1e", "\x00",
              "1" + "0" * 400]
PLAUSIBLE_TOKENS = ["0", "-1", "1e30", "0.5", "12"]
BENIGN = ["bom", "crlf", "cr", "blank_lines"]

text_change = st.one_of(
    st.tuples(st.just("token"), st.integers(0, 10 ** 6), st.integers(0, 200), st.sampled_from(BAD_TOKENS)),
    st.tuples(st.just("plausible"), st.integers(0, 10 ** 6), st.integers(0, 200), st.sampled_from(PLAUSIBLE_TOKENS)),
    st.tuples(st.just("extra_token"), st.integers(0, 10 ** 6), st.sampled_from(BAD_TOKENS + ["1"])),
    st.tuples(st.just("truncate_line"), st.integers(0, 10 ** 6), st.integers(1, 3)),
    st.tuples(st.just("drop_line"), st.integers(0, 10 ** 6)),
    st.tuples(st.just("dup_line"), st.integers(0, 10 ** 6)),
    st.tuples(st.just("nul"), st.integers(0, 10 ** 6)),
    st.tuples(st.just("u2028"), st.integers(0, 10 ** 6), st.integers(0, 200)),
    st.tuples(st.just("empty")),
    st.tuples(st.just("binary"), st.binary(min_size=1, max_size=300)),
    st.tuples(st.just("cut"), st.floats(0, 1)),
    st.tuples(st.sampled_from(BENIGN)),
)


def apply_text_change(path: Path, change, dup_strict: bool):
    """Write the change into ``path``; returns (kind, changed line number or None)."""
    op = change[0]
    data = path.read_bytes()
    lines = data.decode().split("\n")
    if lines[-1] == "":
        lines.pop()
    k = change[1] % len(lines) if len(change) > 1 and isinstance(change[1], int) else 0
    kind, line = "strict", k + 1
    if op in ("token", "plausible"):
        tokens = re.split(r"([ \t,]+)", lines[k])
        values = [i for i, t in enumerate(tokens) if t and not re.fullmatch(r"[ \t,]+", t)]
        if not values:
            return "any", None
        tokens[values[change[2] % len(values)]] = change[3]
        lines[k] = "".join(tokens)
        kind = "strict" if op == "token" else "any"
    elif op == "extra_token":
        sep = "," if "," in lines[k] else " "
        lines[k] = lines[k] + sep + change[2]
    elif op == "truncate_line":
        sep = "," if "," in lines[k] else " "
        parts = lines[k].rstrip().split(sep)
        if len(parts) <= change[2]:
            return "any", None
        lines[k] = sep.join(parts[:-change[2]])
    elif op == "drop_line":
        del lines[k]
        kind, line = "any", None
    elif op == "dup_line":
        lines.insert(k, lines[k])
        kind, line = ("strict" if dup_strict else "any"), None
    elif op == "nul":
        lines[k] = lines[k] + "\x00"
    elif op == "u2028":
        p = change[2] % (len(lines[k]) + 1)
        lines[k] = lines[k][:p] + "\u2028" + lines[k][p:]
    elif op == "empty":
        path.write_bytes(b"")
        return "strict", None
    elif op == "binary":
        path.write_bytes(b"\x80" + change[1])  # 0x80 never starts a UTF-8 character
        return "strict", None
    elif op == "cut":
        path.write_bytes(data[:int(change[1] * len(data))])
        return "any", None
    text = "\n".join(lines) + "\n"
    if op == "bom":
        path.write_bytes(b"\xef\xbb\xbf" + data)
        return "same", None
    if op == "crlf":
        text = text.replace("\n", "\r\n")
    elif op == "cr":
        text = text.replace("\n", "\r")
    elif op == "blank_lines":
        text = text.replace("\n", "\n\n", 3) if "MOTION" not in text else text.replace("\nMOTION", "\n\n  \nMOTION")
    path.write_text(text, newline="")
    return ("same" if op in BENIGN else kind), (line if kind != "any" and op not in BENIGN else None)


def _text_case(name, roots, change, which, skip_bad, suffix, dup_strict):
    with Copy(roots[name]) as c:
        files = [p for p in files_of(c.root) if p.suffix == suffix]
        target = files[which % len(files)]
        kind, line = apply_text_change(target, change, dup_strict)
        check(name, roots, c.root, target, {"skip_bad": "true"} if skip_bad else {}, kind, line)


@examples(6)
@given(change=text_change, which=st.integers(0, 10), skip_bad=st.booleans())
def test_bvh_files(clean, change, which, skip_bad):
    _text_case("bvh", clean, change, which, skip_bad, ".bvh", dup_strict=False)


@examples(6)
@given(change=text_change, which=st.integers(0, 10), skip_bad=st.booleans())
def test_h36m_files(clean, change, which, skip_bad):
    _text_case("h36m", clean, change, which, skip_bad, ".txt", dup_strict=False)


@examples(6)
@given(change=text_change, which=st.integers(0, 10), skip_bad=st.booleans())
def test_actev_trajectory_files(clean, change, which, skip_bad):
    _text_case("actev", clean, change, which, skip_bad, ".txt", dup_strict=True)


# ---------------------------------------------------------------------------------------------
# JSON formats: JTA, Urban, JRDB

BIG_INT = object()  # written as a 400-digit integer literal
BAD_VALUES = [math.nan, math.inf, -math.inf, 1e300, -1e300, BIG_INT, "abc", "1", [], {}, [[[]]], {"x": 1}]
PLAUSIBLE_VALUES = [None, True, False, -1, 0, 0.5, 1e30]

json_change = st.one_of(
    st.tuples(st.just("replace"), st.lists(st.integers(0, 10 ** 6), min_size=1, max_size=7),
              st.sampled_from(BAD_VALUES)),
    st.tuples(st.just("plausible"), st.lists(st.integers(0, 10 ** 6), min_size=1, max_size=7),
              st.sampled_from(PLAUSIBLE_VALUES)),
    st.tuples(st.just("delete"), st.lists(st.integers(0, 10 ** 6), min_size=1, max_size=7)),
    st.tuples(st.just("duplicate"), st.lists(st.integers(0, 10 ** 6), min_size=1, max_size=7)),
    st.tuples(st.just("extra_key"), st.lists(st.integers(0, 10 ** 6), min_size=0, max_size=5)),
    st.tuples(st.just("empty")),
    st.tuples(st.just("binary"), st.binary(min_size=1, max_size=300)),
    st.tuples(st.just("cut"), st.floats(0, 0.999)),
    st.tuples(st.just("deep")),
    st.tuples(st.just("bom")),
)


def _walk(data, path, want_container=False):
    """(container, key) reached by following ``path`` (indices modulo the sizes) from the root."""
    parent, key, node = None, None, data
    for step in path:
        if not isinstance(node, (list, dict)) or not node:
            break
        if want_container and not any(isinstance(v, (list, dict)) for v in (node.values() if isinstance(node, dict)
                                                                              else node)):
            break
        keys = list(node) if isinstance(node, dict) else list(range(len(node)))
        parent, key = node, keys[step % len(keys)]
        node = node[key]
    return parent, key, node


def _dump(data) -> str:
    text = json.dumps(data, default=lambda o: "BIG_INT")
    return text.replace('"BIG_INT"', "1" + "0" * 400)


def apply_json_change(path: Path, change, optional_keys: set, strict_list_delete: bool):
    op = change[0]
    raw = path.read_bytes()
    if op == "empty":
        path.write_bytes(b"")
        return "strict"
    if op == "binary":
        path.write_bytes(b"\x80" + change[1])
        return "strict"
    if op == "cut":
        path.write_bytes(raw[:int(change[1] * len(raw))])
        return "strict"
    if op == "deep":
        path.write_text("[" * 50000 + "]" * 50000)
        return "strict"
    if op == "bom":
        path.write_bytes(b"\xef\xbb\xbf" + raw)
        return "same"
    data = json.loads(raw)
    kind = "strict"
    if op == "extra_key":
        _, _, node = _walk(data, change[1], want_container=True)
        if not isinstance(node, dict):
            return None
        # where the keys are data (JRDB's '000123.pcd' frames) a new key is a bad entry, elsewhere ignored
        kind = "strict" if node and all(re.fullmatch(r"\d+(\.\w+)?", str(k)) for k in node) else "same"
        node["unexpected_extra_key"] = [1, "x", None]
    else:
        parent, key, _ = _walk(data, change[1])
        if parent is None:
            return None
        if op in ("replace", "plausible"):
            parent[key] = change[2]
            kind = "strict" if op == "replace" else "any"
        elif op == "delete":
            del parent[key]
            optional = key in optional_keys if isinstance(parent, dict) else not strict_list_delete
            kind = "any" if optional else "strict"
        elif op == "duplicate":
            if not isinstance(parent, list):
                return None
            parent.insert(key, parent[key])
    path.write_text(_dump(data))
    return kind


def _json_case(name, roots, change, which, skip_bad, optional_keys, strict_list_delete):
    with Copy(roots[name]) as c:
        files = [p for p in files_of(c.root) if p.suffix == ".json"]
        target = files[which % len(files)]
        kind = apply_json_change(target, change, optional_keys, strict_list_delete)
        if kind is None:
            return
        check(name, roots, c.root, target, {"skip_bad": "true"} if skip_bad else {}, kind)


@examples(5)
@given(change=json_change, skip_bad=st.booleans())
def test_jta_files(clean, change, skip_bad):
    _json_case("jta", clean, change, 0, skip_bad, set(), strict_list_delete=True)


@examples(6)
@given(change=json_change, which=st.integers(0, 10), skip_bad=st.booleans())
def test_urban_files(clean, change, which, skip_bad):
    _json_case("urban", clean, change, which, skip_bad, set(), strict_list_delete=True)


JRDB_OPTIONAL = {"bbox", "categories", "keypoints", "attributes", "observation_angle", "num_keypoints", "category_id",
                 "id", "cz", "l", "w", "h", "rot_z", "name"}


@examples(6)
@given(change=json_change, which=st.integers(0, 10), skip_bad=st.booleans())
def test_jrdb_files(clean, change, which, skip_bad):
    _json_case("jrdb", clean, change, which, skip_bad, JRDB_OPTIONAL, strict_list_delete=False)


# ---------------------------------------------------------------------------------------------
# ACTEV keypoint pickles

BAD_KEYPOINTS = [np.full((17, 3), np.nan), np.full((17, 3), 1e300), np.zeros((15, 3)), np.zeros((17, 2)), "abc",
                 None, [1, 2], np.zeros((17, 3), dtype=np.complex128) + 1j]
BAD_KEYS = ["abc", "1_2_3", "_1", "1_", "1.5_2", "36_x"]

pickle_change = st.one_of(
    st.tuples(st.just("bytes"), st.lists(st.tuples(st.integers(0, 10 ** 6), st.integers(0, 255),
                                                   st.sampled_from(["set", "delete", "insert"])), min_size=1,
                                         max_size=4)),
    st.tuples(st.just("value"), st.integers(0, 10 ** 6), st.sampled_from(range(len(BAD_KEYPOINTS)))),
    st.tuples(st.just("key"), st.integers(0, 10 ** 6), st.sampled_from(BAD_KEYS)),
    st.tuples(st.just("code"), st.sampled_from([b"cos\nsystem\n(S'echo x'\ntR.",
                                                b"cbuiltins\neval\n(S'1'\ntR.",
                                                b"c__builtin__\nbytes\n(I1000000000000\ntR."])),
    st.tuples(st.just("not_a_dict"), st.sampled_from([[1, 2], "x", 3, None])),
)


@examples(6)
@given(change=pickle_change, which=st.integers(0, 10), skip_bad=st.booleans())
def test_actev_keypoint_pickles(clean, change, which, skip_bad):
    with Copy(clean["actev"]) as c:
        files = [p for p in files_of(c.root) if p.suffix == ".p"]
        target = files[which % len(files)]
        op, kind = change[0], "strict"
        if op == "bytes":
            b = bytearray(target.read_bytes())
            for pos, value, how in change[1]:
                i = pos % len(b)
                if how == "set":
                    b[i] = value
                elif how == "delete":
                    del b[i]
                else:
                    b.insert(i, value)
            target.write_bytes(bytes(b))
            kind = "any"  # a flipped byte inside an array's data is another valid number
        elif op == "code":
            target.write_bytes(change[1])
        elif op == "not_a_dict":
            target.write_bytes(restricted_pickle.dumps(change[1]))
        else:
            kps = restricted_pickle.load_path(target, encoding="latin1")
            key = sorted(kps)[change[1] % len(kps)]
            if op == "value":
                kps[key] = BAD_KEYPOINTS[change[2]]
            else:
                kps[change[2]] = kps.pop(key)
            target.write_bytes(restricted_pickle.dumps(kps))
        check("actev", clean, c.root, target, {"skip_bad": "true"} if skip_bad else {}, kind)


# ---------------------------------------------------------------------------------------------
# option values

OPTION_VALUES = ["-1", "0", "1", "2", "nan", "inf", "-inf", "1e300", "abc", "", "1.5", "1" + "0" * 400, "true",
                 "false", "auto", "S1", "S1,S1", "seq_1", "0.5,0.5", "1,1,1", "inf,1,1", "-1,1,1", "drop", "all",
                 "ms", "ped"]
SLOW = {("bvh", "fps"), ("bvh", "obs"), ("bvh", "pred")}  # a valid huge fps or window is slow, not wrong


@examples(20)
@given(name=st.sampled_from(sorted(READERS)), pairs=st.lists(st.tuples(st.integers(0, 100),
                                                                       st.sampled_from(OPTION_VALUES)),
                                                             min_size=1, max_size=3))
def test_option_values(clean, name, pairs):
    spec = {"bvh": bvh.SPEC, "h36m": h36m.SPEC, "jta": jta.SPEC, "actev": actev.SPEC, "urban": urban.SPEC,
            "jrdb": jrdb.SPEC}[name]
    keys = sorted(k for k in spec.options if k != "cache")
    options = {}
    for i, value in pairs:
        key = keys[i % len(keys)]
        if (name, key) in SLOW and value not in ("-1", "0", "nan", "inf", "-inf", "1e300", "abc", "", "1.5"):
            continue
        options[key] = value
    status, out = load(name, clean[name], options)
    if status == "error":
        assert "--data-opt" in out or str(clean[name]) in out, f"names neither option nor file: {out}"
