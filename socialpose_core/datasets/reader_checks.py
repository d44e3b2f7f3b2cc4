"""Checks the binary and JSON readers share (BVH, H3.6M, JTA, ACTEV, Urban, JRDB): option values
in range, text decoded the same way everywhere, JSON parsed into one clear error, and numbers that
survive the float32 cast of a scene.

- ``number``: a ``--data-opt`` number that is finite and within its bounds (``limit=-1``,
  ``scale=nan`` or ``fps=inf`` are refused naming the option and what it takes);
- ``protocol``: the ``obs`` / ``pred`` / ``fps`` options of a reader with a configurable protocol;
- ``read_text``: UTF-8 with or without a byte-order mark; a byte that is not UTF-8 is reported with
  its line; ``text_lines`` splits on ``\\n``, ``\\r\\n`` and ``\\r`` only (``str.splitlines`` would
  also split on U+2028, form feeds and other characters that editors do not show as line breaks);
- ``load_json``: a JSON file as Python data; an integer literal too long for a float64 becomes
  ``inf`` (refused by the readers' range checks, never an OverflowError), deep nesting and syntax
  errors become one DataError line with the file and line; ``ints_as_floats`` reads every integer
  as a float (JTA, whose matrix is float64 anyway);
- ``COORD_LIMIT`` / ``PIXEL_LIMIT`` / ``within``: positions and keypoints of at most 1e5 m or
  4e5 px in magnitude (2D keypoints of a joint just in front of a camera reach 1e5 px). A scene
  refuses coordinates beyond ``scene.MAX_COORD`` (1e6) with a SceneError that names no file, and
  a value finite in float64 but not in float32 (1e300) turned into ``inf`` and silently marked
  the agent missing; the limits leave room for the pelvis-relative and rotated values the readers
  derive from the raw ones.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Optional

import numpy as np

from socialpose_core.datasets import DataError, option_number
from socialpose_core.scene import MAX_STEPS, Protocol

COORD_LIMIT = 1e5  # metres
PIXEL_LIMIT = 4e5  # pixels
EXACT_INT = 2 ** 53  # frame numbers and ids above this are not exact in float64
_LINE_BREAK = re.compile(r"\r\n|\r|\n")


def number(options: dict, key: str, default, kind=int, *, minimum: Optional[float] = None,
           above: Optional[float] = None, maximum: Optional[float] = None):
    """``--data-opt key=value`` as ``kind``: ``datasets.option_number`` with these bounds (``above``
    excludes its value, ``minimum`` and ``maximum`` include theirs)."""
    low, low_open = (above, True) if above is not None else (minimum, False)
    return option_number(options, key, default, kind, low=low, high=maximum, low_open=low_open)


MAX_FPS = 1000.0


def protocol(options: dict, default: Protocol) -> Protocol:
    """The protocol of the ``obs``, ``pred`` and ``fps`` options (1..MAX_STEPS steps each, 0 < fps <= 1000)."""
    return Protocol(number(options, "obs", default.obs_len, int, minimum=1, maximum=MAX_STEPS),
                    number(options, "pred", default.pred_len, int, minimum=1, maximum=MAX_STEPS),
                    number(options, "fps", default.fps, float, above=0, maximum=MAX_FPS), default.units)


def read_text(path: Path, expected: str = "a text file") -> str:
    """The file decoded as UTF-8 (a leading byte-order mark dropped); one DataError line otherwise."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise DataError(f"{path}: cannot read ({e.strerror or e})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        col = e.start - (data.rfind(b"\n", 0, e.start) + 1) + 1
        raise DataError(f"{path}:{line}: byte 0x{data[e.start]:02x} at column {col} is not UTF-8 text; "
                        f"expected {expected}") from None


def text_lines(text: str) -> list[str]:
    """Lines split at \\n, \\r\\n and \\r (the line numbers an editor shows); no trailing empty line."""
    lines = _LINE_BREAK.split(text)
    if lines and lines[-1] == "":
        lines.pop()
    return lines


def _int_or_float(literal: str):
    # a literal of 19 digits or more may not fit int64 or float64: as a float it is either exact
    # enough to be refused with its value (ids, frames) or inf (refused as not finite)
    return int(literal) if len(literal.lstrip("-")) < 19 else float(literal)


def load_json(path: Path, expected: str, ints_as_floats: bool = False):
    """Python data of a JSON file; ``expected`` says what the file should hold, for the error line.
    ``ints_as_floats``: every integer literal read as a float (for a reader that converts them all
    to float64 anyway: a third faster than the check of each literal's length)."""
    text = read_text(path, f"JSON: {expected}")
    try:
        return json.loads(text, parse_int=float if ints_as_floats else _int_or_float)
    except json.JSONDecodeError as e:
        raise DataError(f"{path}:{e.lineno}: not valid JSON ({e.msg} at column {e.colno}); "
                        f"expected {expected}") from None
    except RecursionError:
        raise DataError(f"{path}: JSON nested too deeply to read; expected {expected}") from None
    except ValueError as e:  # e.g. an integer literal beyond Python's digit limit
        raise DataError(f"{path}: not valid JSON ({e}); expected {expected}") from None


def split_where(text: str, path) -> tuple[str, str]:
    """("file[:line]", rest) of a DataError message that starts with ``path``, for ``Problems.bad``
    (which prefixes the place itself); (str(path), text) when it does not."""
    m = re.match(re.escape(str(path)) + r"(:\d+)?: ", text)
    return (text[:m.end() - 2], text[m.end():]) if m else (str(path), text)


def json_number(value) -> float:
    """A JSON number as float; a string, bool, null, list or object raises TypeError (``float("1")``
    and ``float(True)`` would pass them)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{value!r} is not a number")
    return float(value)


def json_numbers(values) -> np.ndarray:
    """A JSON list of numbers as a float64 array; anything else (a string or bool among them, not a
    list) raises TypeError, as ``json_number`` does for one value."""
    if not isinstance(values, list) or not {type(v) for v in values} <= {int, float}:
        raise TypeError(f"{str(values)[:60]} is not a list of numbers")
    return np.asarray(values, dtype=np.float64)


def within(values, limit: float = COORD_LIMIT) -> np.ndarray:
    """Elementwise |x| <= limit (NaN and inf are False)."""
    return np.abs(np.asarray(values, dtype=np.float64)) <= limit
