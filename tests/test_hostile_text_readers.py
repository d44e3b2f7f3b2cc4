"""Structured hostile input for the text readers (trajnetpp, csv, eth_ucy), issue 18.

Each case starts from small valid files and makes one change a real file may have:

- a field given a value no field of its kind takes (wrong JSON type, NaN, inf, 1e400, an integer
  of 400 digits, a coordinate past 1e6, a malformed tag, a negative or absurd fps), a required
  field removed, a row or scene duplicated: one DataError line naming the file, the line and
  the field; with ``skip_bad=true`` valid scenes and a description that says what was skipped;
- an empty, binary or NUL-holding file: one DataError line naming the file;
- a change that keeps the meaning (byte-order mark, CRLF, blank lines, comment lines, rows in
  another order, unknown keys holding U+2028 and other separators, other JSON spacing): exactly
  the scenes of the clean parse;
- an option value that is no value of its kind (split fractions, fps, counts, seeds, patterns):
  one DataError line naming the option; any other value: valid scenes or one DataError line.

``tests/hostile_strategies.py`` holds the strategies and the outcome checks.
``HOSTILE_EXAMPLES=2000 HOSTILE_REPORT=out.json pytest tests/test_hostile_text_readers.py`` runs
a long hunt and counts the outcomes instead of stopping at the first failure.
"""

from __future__ import annotations

import functools
import json
import re
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).parent))  # the readers' own tests write the clean tables

import hostile_strategies as hs  # noqa: E402
from inprocess_cli import socialpose  # noqa: E402
from socialpose_core.datasets import load_dataset  # noqa: E402


@pytest.fixture(autouse=True)
def _no_cache(monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", "off")
    yield
    hs.write_report()  # after every test: a long run that is stopped keeps its counts


# -- the clean files ---------------------------------------------------------------------------

J = 17


def _trajnet_lines() -> list[str]:
    """Three scenes over pedestrians 1..3, 3D and 2D joints (but for pedestrian 3), visibility and
    one missing joint."""
    lines = []
    for sid, (p, s) in enumerate([(1, 0), (2, 0), (3, 10)]):
        lines.append(json.dumps({"scene": {"id": sid, "p": p, "s": s, "e": s + 20, "fps": 2.5,
                                           "tag": [3, [1, 2]] if sid == 1 else [2, []]}}))
    for f in range(31):
        for p in (1, 2, 3):
            row = {"f": f, "p": p, "x": round(0.3 * f, 3), "y": float(p)}
            for i in range(J if p < 3 else 0):
                row.update({f"x{i}": round(0.3 * f + 0.01 * i, 3), f"y{i}": float(p), f"z{i}": round(0.05 * i, 3),
                            f"xx{i}": 100.0 + i, f"yy{i}": 200.0 + 3 * i, f"v{i}": 1})
            if f == 4 and p == 1:
                row.update({"x5": None, "y5": None, "z5": None})
            lines.append(json.dumps({"track": row}))
    return lines


def _make_trajnet(root: Path) -> Path:
    target = root / "train" / "a.ndjson"
    target.parent.mkdir(parents=True)
    target.write_text("\n".join(_trajnet_lines()) + "\n")
    return target


def _make_csv(root: Path) -> Path:
    from test_datasets_csv import _table

    return _table(root / "t.csv", frames=40, pose=True)


def _make_eth(root: Path) -> Path:
    from test_datasets_eth_ucy import _layout

    _layout(root)
    return root / "hotel" / "train" / "x_train.txt"


READERS = {
    "trajnetpp": (_make_trajnet, "trajnetpp:{root}", {"val_fraction": "0.34", "test_fraction": "0"}),
    "csv": (_make_csv, "csv:{root}/t.csv", {"columns": "frame,agent,px,py", "pose3d": "j{i}_{c}",
                                             "skeleton3d": "h36m_17", "obs": "4", "pred": "4", "split": "0.5,0.25,0.25"}),
    "eth_ucy": (_make_eth, "eth_ucy:{root}", {"test": "hotel"}),
}


def _run(name: str, edit, options=None):
    """Write the clean files, apply ``edit(target)`` and return a loader of the result (and the target)."""
    make, spec, base = READERS[name]
    folder = tempfile.TemporaryDirectory(prefix="hostile-")
    root = Path(folder.name)
    target = make(root)
    edit(target)
    opts = {**base, **(options or {})}

    return (lambda: load_dataset(spec.format(root=root), opts)), target, folder


@functools.lru_cache(maxsize=None)
def clean_fingerprint(name: str) -> list:
    load, _, folder = _run(name, lambda target: None)
    with folder:
        dataset = load()
    assert dataset.train and (dataset.val or dataset.test), name
    return hs.fingerprint(dataset)


def _lines(target: Path) -> list[str]:
    return target.read_text(encoding="utf-8").split("\n")


def _put(target: Path, lines: list[str]):
    target.write_text("\n".join(lines), encoding="utf-8")


def test_the_clean_files_load():
    for name in READERS:
        assert clean_fingerprint(name)


# -- one field broken --------------------------------------------------------------------------

TAG_BREAKERS = ["[\"a\"]", "[3, [\"a\"]]", "[3, [null]]", "[9, []]", "\"x\"", "{}", "true", "[3, [7]]", "[]",
                "[3, [1], 5]", "-1", "[3, 1]"]
FPS_JSON = ["\"fast\"", "[1]", "0", "-2.5", "1e308", "true", "NaN", "Infinity", "1" + "0" * 400, "{}"]
SCALE_JSON = ["\"big\"", "0", "-1", "NaN", "[1]", "1e400", "1e300"]
VISIBILITY_JSON = ["2", "-1", "0.5", "\"a\"", "[1]", "{}"]


def _trajnet_field(kind: str, pose: bool = True):
    """(key, breaker) pairs for a scene or a track row (``pose``: one with joint fields)."""
    if kind == "scene":
        return st.one_of(
            st.tuples(st.sampled_from(["id", "p"]), hs.id_breakers()),
            st.tuples(st.sampled_from(["s", "e"]), hs.number_breakers()),
            st.tuples(st.just("fps"), st.sampled_from(FPS_JSON)),
            st.tuples(st.just("tag"), st.sampled_from(TAG_BREAKERS)),
            st.tuples(st.just("pose2d_scale"), st.sampled_from(SCALE_JSON)),
            st.tuples(st.just("pose_frame"), st.sampled_from(["\"world\"", "3", "null", "[]"])),
            st.tuples(st.sampled_from(["skeleton3d", "skeleton2d"]), st.sampled_from(["22", "[]", "{}", "\"nope\""])),
        )
    joint = st.integers(0, J - 1)
    plain = [st.tuples(st.just("f"), hs.number_breakers()), st.tuples(st.just("p"), hs.id_breakers()),
             st.tuples(st.sampled_from(["x", "y"]), hs.number_breakers(coordinate=True))]
    if not pose:
        return st.one_of(*plain)
    return st.one_of(
        *plain,
        st.tuples(st.builds(lambda c, i: f"{c}{i}", st.sampled_from(["x", "y", "z", "xx", "yy"]), joint),
                  hs.number_breakers(coordinate=True, allow_null=True)),
        st.tuples(st.builds(lambda i: f"v{i}", joint), st.sampled_from(VISIBILITY_JSON)),
    )


@st.composite
def trajnet_breaks(draw):
    """(description, edit, names the error must hold)."""
    lines = _trajnet_lines()
    i = draw(st.integers(0, len(lines) - 1))
    obj = json.loads(lines[i])
    outer = "scene" if "scene" in obj else "track"
    how = draw(st.sampled_from(["field", "field", "field", "drop", "duplicate", "joined"]))
    if how == "joined" and i < len(lines) - 1:
        sep = draw(hs.NOT_LINE_ENDS)
        return (f"lines {i + 1}, {i + 2} joined by {sep!r}", (lambda ls: ls[:i] + [ls[i] + sep + ls[i + 1]] + ls[i + 2:]),
                [f"a.ndjson:{i + 1}:"])
    how = "duplicate" if how == "joined" else how
    if how == "field":
        key, raw = draw(_trajnet_field(outer, pose="x0" in obj[outer]))
        text = hs.nested_json_with(obj, outer, key, raw)
        return f"line {i + 1} {key}={raw[:20]}", (lambda ls: ls[:i] + [text] + ls[i + 1:]), [f"a.ndjson:{i + 1}:", repr(key)]
    if how == "drop":
        keys = ["id", "p", "s", "e"] if outer == "scene" else ["f", "p", "x", "y", "x3", "yy16", "z0"]
        key = draw(st.sampled_from([k for k in keys if k in obj[outer]]))
        inner = {k: v for k, v in obj[outer].items() if k != key}
        text = json.dumps({outer: inner})
        return f"line {i + 1} without {key}", (lambda ls: ls[:i] + [text] + ls[i + 1:]), [f"a.ndjson:{i + 1}:", repr(key)]
    return f"line {i + 1} twice", (lambda ls: ls[:i + 1] + [ls[i]] + ls[i + 1:]), [f"a.ndjson:{i + 2}:"]


def _table_field(name: str):
    if name == "csv":
        keypoint = st.builds(lambda i, c: f"j{i}_{c}", st.integers(0, 16), st.sampled_from("xyz"))
        return st.one_of(
            st.tuples(st.just("frame"), st.one_of(hs.cell_breakers(), st.sampled_from(["", "nan", "3", "1e300"]))),
            st.tuples(st.just("agent"), st.just("")),
            st.tuples(st.sampled_from(["px", "py"]), st.one_of(hs.cell_breakers(coordinate=True),
                                                               st.sampled_from(["", "nan"]))),
            st.tuples(keypoint, hs.cell_breakers(coordinate=True)),
        )
    return st.one_of(
        st.tuples(st.just("frame"), st.one_of(hs.cell_breakers(), st.sampled_from(["nan", "5", "1e300"]))),
        st.tuples(st.just("ped_id"), st.one_of(hs.cell_breakers(), st.just("nan"))),
        st.tuples(st.sampled_from(["x", "y"]), st.one_of(hs.cell_breakers(coordinate=True), st.just("nan"))),
    )


@st.composite
def table_breaks(draw, name: str):
    """(description, edit of the lines, names) for a csv or eth_ucy table."""
    sep, file, header = ((",", "t.csv", None) if name == "csv" else ("\t", "x_train.txt", ["frame", "ped_id", "x", "y"]))
    first = 1 if name == "csv" else 0  # the csv table has a header row
    rows = 80 if name == "csv" else 50
    i = draw(st.integers(first, first + rows - 1))
    how = draw(st.sampled_from(["cell", "cell", "cell", "fewer", "more", "duplicate", "joined"]))
    line = f"{file}:{i + 1}:"
    if how == "joined" and i < first + rows - 1:
        sep = draw(hs.NOT_LINE_ENDS)
        return f"lines {i + 1}, {i + 2} joined by {sep!r}", (lambda ls: ls[:i] + [ls[i] + sep + ls[i + 1]] + ls[i + 2:]), [line]
    how = "duplicate" if how == "joined" else how
    if how == "cell":
        column, cell = draw(_table_field(name))

        def edit(ls):
            names = header or ls[0].split(sep)
            cells = ls[i].split(sep)
            cells[names.index(column)] = cell
            return ls[:i] + [sep.join(cells)] + ls[i + 1:]

        return f"line {i + 1} {column}={cell!r}", edit, [line, column]
    if how == "fewer":
        return f"line {i + 1} one cell short", (lambda ls: ls[:i] + [ls[i].rsplit(sep, 1)[0]] + ls[i + 1:]), [line, "fields"]
    if how == "more":
        return f"line {i + 1} one cell more", (lambda ls: ls[:i] + [ls[i] + sep + "7"] + ls[i + 1:]), [line, "fields"]
    return f"line {i + 1} twice", (lambda ls: ls[:i + 1] + [ls[i]] + ls[i + 1:]), [f"{file}:{i + 2}:"]


def _check_break(name: str, case: str, edit, names: list[str]):
    for skip in (False, True):
        load, target, folder = _run(name, lambda t: _put(t, edit(_lines(t))), {"skip_bad": str(skip).lower()})
        with folder:
            if skip:
                hs.loads_or_refuses(load, case=case + " (skip_bad)", skipped=True)
            else:
                hs.refused(load, names=names, case=f"{name}: {case}")


@hs.SETTINGS
@given(case=trajnet_breaks())
def test_trajnetpp_a_broken_field_row_or_scene_is_one_line_naming_it(case):
    _check_break("trajnetpp", *case)


@pytest.mark.parametrize("name", ["csv", "eth_ucy"])
@hs.SETTINGS
@given(data=st.data())
def test_tables_a_broken_cell_or_row_is_one_line_naming_it(name, data):
    _check_break(name, *data.draw(table_breaks(name)))


# -- whole files -------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(READERS))
@hs.SETTINGS
@given(kind=st.sampled_from(["empty", "binary", "nul"]), empty=hs.EMPTY_FILES, binary=hs.BINARY_FILES, at=hs.NUL_TEXT)
def test_an_empty_binary_or_nul_file_is_one_line_naming_it(name, kind, empty, binary, at):
    def edit(target):
        if kind == "nul":
            target.write_text(hs.with_nul(target.read_text(), at))
        else:
            target.write_bytes(empty if kind == "empty" else binary)

    load, target, folder = _run(name, edit)
    with folder:
        hs.refused(load, names=[target.name], case=f"{name}: {kind} file")


# -- edits that keep the meaning ---------------------------------------------------------------


@st.composite
def neutral_edits(draw, name: str):
    """(description, edit of the target file) that must leave the scenes as they are."""
    how = draw(st.sampled_from(["bytes", "blank lines", "order"] + (["json"] if name == "trajnetpp" else ["spacing"])))
    if how == "bytes":
        variant = draw(hs.NEUTRAL_BYTES)
        return variant, lambda t: t.write_bytes(hs.neutral_bytes(t.read_bytes(), variant))
    if how == "blank lines":
        at = draw(st.lists(st.integers(1, 10 ** 6), min_size=1, max_size=4))
        comment = name == "csv" and draw(st.booleans())

        def blank(t):
            text = hs.insert_blank_lines(t.read_text(), at)
            t.write_text(text.replace("\n\n", "\n# a comment\n") if comment else text)

        return f"blank lines at {at}" + (" as comments" if comment else ""), blank
    if how == "order":
        seed = draw(st.integers(0, 2 ** 16))

        def shuffle(t):
            import random

            ls = _lines(t)
            body = [k for k, ln in enumerate(ls) if ln.strip() and not ln.startswith("{\"scene\"")
                    and not (name == "csv" and k == 0)]
            moved = [ls[k] for k in body]
            random.Random(seed).shuffle(moved)
            for k, ln in zip(body, moved):
                ls[k] = ln
            _put(t, ls)

        return f"rows shuffled ({seed})", shuffle
    if how == "spacing":
        sep = draw(st.sampled_from([" , ", ",  "] if name == "csv" else ["  ", " \t ", " "]))
        return f"separator {sep!r}", lambda t: _put(t, [ln.replace("," if name == "csv" else "\t", sep) for ln in _lines(t)])
    i = draw(st.integers(0, 150))
    note = draw(hs.ODD_STRINGS)
    variant = draw(st.sampled_from(["extra key", "reversed keys", "compact"]))

    def rewrite(t):
        ls = _lines(t)
        k = i % (len(ls) - 1)
        obj = json.loads(ls[k])
        outer = next(iter(obj))
        if variant == "extra key":
            ls[k] = json.dumps({outer: {**obj[outer], "note": note}}, ensure_ascii=False)
        elif variant == "reversed keys":
            ls[k] = json.dumps({outer: dict(reversed(list(obj[outer].items())))})
        else:
            ls[k] = json.dumps(obj, separators=(",", ":"))
        _put(t, ls)

    return f"line {i}: {variant} {note!r}", rewrite


@pytest.mark.parametrize("name", sorted(READERS))
@hs.SETTINGS
@given(data=st.data())
def test_an_edit_that_keeps_the_meaning_gives_the_same_scenes(name, data):
    case, edit = data.draw(neutral_edits(name))
    load, _, folder = _run(name, edit)
    with folder:
        hs.same_scenes(load, clean_fingerprint(name), case=f"{name}: {case}")


# -- options -----------------------------------------------------------------------------------

MUST_REFUSE = {
    "trajnetpp": {"obs": "count", "pred": "count", "fps": "fps", "val_fraction": "fraction",
                  "test_fraction": "fraction", "seed": "seed", "pose2d_scale": "positive",
                  "pose_up": ["x", "", "Z", "up"], "skeleton3d": ["nope", ""], "categorise": ["maybe", "2", ""],
                  "skip_bad": ["maybe", ""]},
    "csv": {"obs": "count", "pred": "count", "stride": "count", "fps": "fps", "protocol_fps": "fps",
            "frame_step": "positive", "neighbour_radius": ["nan", "inf", "-1", "", "abc"],
            "split": ["nan,0,0", "1,1", "a,b,c", "-1,1,1", "0,0,0", "inf,1,1", ""],
            "delimiter": ["ab", "\"", "x", "1", ""], "pose3d": ["{k}", "j{i", "j{i}", "{0}", "{i.x}"],
            "units": ["km", ""], "columns": ["a,b", "frame,frame,px,py", ",,,"], "time": ["maybe"],
            "header": ["maybe"]},
    "eth_ucy": {"obs": "count", "pred": "count", "stride": "count", "neighbour_radius": ["nan", "inf", "-1", "abc"],
                "test": ["mars", ""]},
}


@st.composite
def refused_options(draw, name: str):
    key = draw(st.sampled_from(sorted(MUST_REFUSE[name])))
    kind = MUST_REFUSE[name][key]
    value = draw(st.sampled_from(kind) if isinstance(kind, list) else hs.option_breakers(kind))
    return key, value


@pytest.mark.parametrize("name", sorted(READERS))
@hs.SETTINGS
@given(data=st.data())
def test_an_option_value_of_the_wrong_kind_is_one_line_naming_it(name, data):
    key, value = data.draw(refused_options(name))
    load, _, folder = _run(name, lambda t: None, {key: value})
    with folder:
        hs.refused(load, names=[f"--data-opt {key}="], case=f"{name}: {key}={value!r}")


@pytest.mark.parametrize("name", sorted(READERS))
@hs.SETTINGS
@given(data=st.data())
def test_any_option_value_gives_scenes_or_one_line(name, data):
    from socialpose_core.plugins import get_manager

    key = data.draw(st.sampled_from(sorted(get_manager().datasets[name].options)))
    value = data.draw(hs.ANY_OPTION_VALUE)
    load, target, folder = _run(name, lambda t: None, {key: value})
    with folder:
        hs.loads_or_refuses(load, case=f"{name}: {key}={value!r}", option=key, path_names=(str(Path(folder.name)),))


# -- how the user sees it ----------------------------------------------------------------------


@pytest.mark.parametrize("name, edit, options, expected", [
    ("trajnetpp", lambda t: _put(t, _lines(t)[:6] + [_lines(t)[5]] + _lines(t)[6:]), [],
     r"^error: \S+a\.ndjson:7: pedestrian 3 has a second row at frame 0 \(the first is line 6\)"),
    ("csv", lambda t: None, ["frame_step=-2"], r"^error: --data-opt frame_step=-2: expected a finite number > 0$"),
], ids=["trajnetpp repeated row", "csv frame_step"])  # the command as main() runs it; the other cases: the readers' tests
def test_the_cli_prints_one_line_and_exits_2(name, edit, options, expected):
    _, spec, base = READERS[name]
    folder = tempfile.TemporaryDirectory(prefix="hostile-cli-")
    with folder:
        root = Path(folder.name)
        edit(READERS[name][0](root))
        args = [f"--data-opt={k}={v}" for k, v in base.items()] + [f"--data-opt={o}" for o in options]
        out = socialpose("datasets", "show", spec.format(root=root), *args, env={"SOCIALPOSE_CACHE": "off"})
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().split("\n")
    assert len(lines) == 1 and re.search(expected, lines[0]), out.stderr
