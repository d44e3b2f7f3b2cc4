"""Hypothesis strategies for hostile reader input, and the checks every outcome must pass.

Reusable by any reader's test: values that no field of their kind accepts (``number_breakers``,
``id_breakers``, ``cell_breakers``), option values (``option_breakers``), whole files (empty,
binary, NUL), edits that must not change what a file means (byte-order mark, CRLF, blank
lines, unusual line separators inside JSON strings), and the two outcomes a hostile case may
have: ``refused`` (one DataError line naming the file, the line and the field) or
``same_scenes`` (the dataset a clean parse gives, compared scene by scene).

``HOSTILE_EXAMPLES`` sets the examples per test (default 12, fixed seed); with
``HOSTILE_REPORT=FILE`` a run counts its outcomes there instead of stopping at the first failure.
"""

from __future__ import annotations

import atexit
import collections
import json
import os
import re
from typing import Callable, Optional

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from socialpose_core.datasets import DataError
from socialpose_core.scene import MAX_COORD, SceneError

EXAMPLES = int(os.environ.get("HOSTILE_EXAMPLES", "12"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                    suppress_health_check=list(HealthCheck))

# -- values ------------------------------------------------------------------------------------

WRONG_TYPES = ["\"1\"", "\"\"", "[]", "[1]", "{}", "{\"x\": 1}", "true", "false", "null"]  # JSON text
NON_FINITE = ["NaN", "Infinity", "-Infinity", "1e400", "-1e400", "1" + "0" * 400]  # JSON text past float
BEYOND_COORD = ["1e300", "-1e300", "1e7", "-2000000"]  # finite, but past scene.MAX_COORD
LINE_SEPARATORS = ["\u2028", "\u2029", "\x85"]  # str.splitlines splits at them; legal raw inside a JSON string
NOT_LINE_ENDS = st.sampled_from(LINE_SEPARATORS + ["\r", "\x0b", "\x0c", "\x1e"])  # only \n ends a line
ODD_STRINGS = st.sampled_from(LINE_SEPARATORS + ["\"", "\\", "\u00e9", "\U0001f600", "\t", " "]).map(
    lambda c: f"a{c}b")


def number_breakers(coordinate: bool = False, allow_null: bool = False) -> st.SearchStrategy[str]:
    """JSON text no number field takes (coordinates: nothing past ±MAX_COORD either)."""
    wrong = [w for w in WRONG_TYPES if not (allow_null and w == "null")]
    return st.sampled_from(wrong + NON_FINITE + (BEYOND_COORD if coordinate else []))


def id_breakers() -> st.SearchStrategy[str]:
    """JSON text no identifier (an integer or a string) takes."""
    return st.sampled_from(["[]", "[1]", "{}", "null", "true", "1.5"])


def cell_breakers(coordinate: bool = False) -> st.SearchStrategy[str]:
    """Table cells no number column takes (empty and nan are missing values, not breakers)."""
    cells = ["abc", "inf", "-inf", "1e400", "-1e999", "1e", "0x10", "--1", "1.2.3"]
    return st.sampled_from(cells + (["1e300", "-1e300", "1e7"] if coordinate else []))


FRACTION_BREAKERS = ["nan", "inf", "-inf", "-0.5", "1", "1.5", "1e400", "", "abc"]
FPS_BREAKERS = ["nan", "inf", "-inf", "0", "-2.5", "1e308", "1e400", "", "fast"]
COUNT_BREAKERS = ["0", "-1", "1.5", "nan", "", "abc", "1e3"]
SEED_BREAKERS = ["-1", "1.5", "nan", "", "abc"]
POSITIVE_BREAKERS = ["nan", "inf", "-1", "", "abc"]


def option_breakers(kind: str) -> st.SearchStrategy[str]:
    """Values an option of ``kind`` (fraction, fps, count, seed, positive) must refuse."""
    return st.sampled_from({"fraction": FRACTION_BREAKERS, "fps": FPS_BREAKERS, "count": COUNT_BREAKERS,
                            "seed": SEED_BREAKERS, "positive": POSITIVE_BREAKERS}[kind])


ANY_OPTION_VALUE = st.sampled_from(sorted(set(FRACTION_BREAKERS + FPS_BREAKERS + COUNT_BREAKERS) | {
    "1", "2", "0.5", "true", "false", "auto", "z", "tab", ",", "10", "1e-300", "1" + "0" * 50}))

# -- whole files -------------------------------------------------------------------------------

EMPTY_FILES = st.sampled_from([b"", b"\n", b"\n \n\t\n", b"\r\n", b"\xef\xbb\xbf", b"\xef\xbb\xbf\n"])
BINARY_FILES = st.one_of(st.just(bytes(range(256))), st.binary(min_size=1, max_size=64).map(lambda b: b"\xff" + b),
                         st.just(b"\x89PNG\r\n\x1a\n" + bytes(40)))
NUL_TEXT = st.integers(0, 10 ** 6)  # where to put a NUL byte in a valid file


def with_nul(text: str, at: int) -> str:
    i = at % (len(text) + 1)
    return text[:i] + "\x00" + text[i:]


# -- edits that keep a file's meaning ----------------------------------------------------------


def add_bom(data: bytes) -> bytes:
    return b"\xef\xbb\xbf" + data


def to_crlf(data: bytes) -> bytes:
    return data.replace(b"\r\n", b"\n").replace(b"\n", b"\r\n")


def insert_blank_lines(text: str, positions: list[int]) -> str:
    lines = text.split("\n")
    for p in sorted(positions, reverse=True):
        lines.insert(p % (len(lines) + 1), "")
    return "\n".join(lines)


NEUTRAL_BYTES = st.sampled_from(["bom", "crlf", "bom+crlf", "no final newline"])


def neutral_bytes(data: bytes, how: str) -> bytes:
    if how == "no final newline":
        return data.rstrip(b"\n")
    if "crlf" in how:
        data = to_crlf(data)
    return add_bom(data) if "bom" in how else data


# -- outcomes ----------------------------------------------------------------------------------

_REPORT = os.environ.get("HOSTILE_REPORT")
OUTCOMES: collections.Counter = collections.Counter()
FAILURES: list[str] = []


def write_report():
    if _REPORT:
        with open(_REPORT, "w") as f:
            json.dump({"outcomes": dict(OUTCOMES), "failures": FAILURES[:50]}, f, indent=1)


if _REPORT:
    atexit.register(write_report)


def fail(kind: str, text: str):
    """A failed case: raised, or (HOSTILE_REPORT) counted so that a long run reports them all."""
    OUTCOMES[kind] += 1
    if _REPORT:
        FAILURES.append(f"{kind}: {text}"[:600])
        return
    raise AssertionError(f"{kind}: {text}")


def fingerprint(dataset) -> list:
    """Every scene's content: split, id, meta and the agents' arrays (neighbours in sorted order,
    since their order follows the rows' order in the file)."""
    out = []
    for split in ("train", "val", "test"):
        for s in dataset.split(split):
            agents = []
            for a in range(s.num_agents):
                parts = [s.traj[a].tobytes(), s.valid[a].tobytes(), int(s.agent_class[a])]
                for kind in ("3d", "2d"):
                    pose = getattr(s, f"pose{kind}")
                    if pose is not None:
                        parts += [pose[a].tobytes(), getattr(s, f"joint_valid{kind}")[a].tobytes()]
                agents.append(tuple(parts))
            out.append((split, s.meta.scene_id, repr(s.meta), agents[0], tuple(sorted(agents[1:]))))
    return sorted(out)


def scenes_are_valid(dataset) -> Optional[str]:
    for split in ("train", "val", "test"):
        for s in dataset.split(split):
            if not (np.isfinite(s.traj).all() and (np.abs(s.traj) <= MAX_COORD).all()):
                return f"scene {s.meta.scene_id}: a coordinate not finite or beyond {MAX_COORD:g}"
            for kind in ("3d", "2d"):
                pose = getattr(s, f"pose{kind}")
                if pose is not None and not np.isfinite(pose).all():
                    return f"scene {s.meta.scene_id}: pose{kind} not finite"
    return None


def _attempt(load: Callable):
    """(dataset, None) or (None, DataError); anything else is a failure of kind 'traceback'."""
    try:
        return load(), None
    except (DataError, SceneError) as exc:
        return None, exc
    except Exception as exc:  # noqa: BLE001 - the point: no other exception may escape a reader
        import traceback

        fail("traceback", f"{type(exc).__name__}: {exc} | " + traceback.format_exc(limit=-3).replace("\n", " | "))
        return None, None


def refused(load: Callable, *, names: list[str], case: str) -> None:
    """``load`` must raise one DataError line containing each of ``names`` (file:line, field)."""
    dataset, error = _attempt(load)
    if dataset is None and error is None:
        return
    if error is None:
        fail("silently accepted", f"{case}: loaded {sum(len(dataset.split(s)) for s in ('train', 'val', 'test'))} scenes")
        return
    message = str(error)
    if not isinstance(error, DataError):
        fail("not a DataError", f"{case}: {type(error).__name__}: {message}")
    elif "\n" in message or not message:
        fail("not one line", f"{case}: {message!r}")
    else:
        missing = [n for n in names if n not in message]
        if missing:
            fail("message lacks a name", f"{case}: expected {missing} in {message!r}")
        else:
            OUTCOMES["refused"] += 1


def same_scenes(load: Callable, clean: list, *, case: str) -> None:
    """``load`` must give exactly the scenes of the clean parse (``fingerprint``)."""
    dataset, error = _attempt(load)
    if dataset is None and error is None:
        return
    if error is not None:
        fail("valid input refused", f"{case}: {type(error).__name__}: {error}")
    elif fingerprint(dataset) != clean:
        fail("silently changed", f"{case}: {len(fingerprint(dataset))} scenes, the clean parse {len(clean)}")
    else:
        OUTCOMES["same"] += 1


def loads_or_refuses(load: Callable, *, case: str, skipped: bool = False, option: Optional[str] = None,
                     path_names: tuple = ()) -> None:
    """Either valid scenes (with ``skipped``: the description says what was skipped) or one
    DataError line (naming ``--data-opt option=`` or one of ``path_names``)."""
    dataset, error = _attempt(load)
    if dataset is None and error is None:
        return
    if error is not None:
        message = str(error)
        if not isinstance(error, DataError) and not message.startswith("protocol"):
            fail("not a DataError", f"{case}: {type(error).__name__}: {message}")
        elif "\n" in message or not message:
            fail("not one line", f"{case}: {message!r}")
        elif option and not message.startswith(f"--data-opt {option}=") and not any(p in message for p in path_names):
            fail("message lacks a name", f"{case}: expected --data-opt {option}= or a file in {message!r}")
        else:
            OUTCOMES["refused"] += 1
        return
    why = scenes_are_valid(dataset)
    if why:
        fail("invalid scene", f"{case}: {why}")
    elif skipped and "skipped" not in (dataset.description or ""):
        fail("silently changed", f"{case}: skip_bad dropped input without saying so")
    else:
        OUTCOMES["loaded"] += 1


def json_with(obj: dict, key: str, raw: str) -> str:
    """``obj`` as one JSON line whose ``key`` holds the raw JSON text ``raw`` (NaN, 1e400, 10**400)."""
    marker = "\u0000MARK\u0000"
    text = json.dumps({**obj, key: marker}, ensure_ascii=False)
    return text.replace(json.dumps(marker, ensure_ascii=False), raw)


def nested_json_with(line_obj: dict, outer: str, key: str, raw: str) -> str:
    """A ``{"scene": {...}}`` / ``{"track": {...}}`` line whose inner ``key`` holds raw JSON text."""
    inner = json_with(line_obj[outer], key, raw)
    return "{" + json.dumps(outer) + ": " + inner + "}"


def line_of(message: str) -> Optional[int]:
    m = re.search(r":(\d+): ", message)
    return int(m.group(1)) if m else None
