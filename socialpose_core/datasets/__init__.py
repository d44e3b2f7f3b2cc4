"""Dataset plugins: the spec a reader registers, and how ``--data NAME[:PATH]`` is resolved."""

from __future__ import annotations

import math
from typing import Callable, Optional

import attrs

from socialpose_core.scene import Dataset, Protocol


class DataError(ValueError):
    """Bad dataset input; the message names the file, line or option and what was expected."""


@attrs.frozen
class DatasetSpec:
    """A registered dataset reader.

    ``load(path, options)`` returns a ``Dataset``; ``path`` is None for datasets that need none
    (the synthetic crowd). ``options`` maps each accepted ``--data-opt`` key to its help text;
    any other key is refused before ``load`` is called.
    """

    name: str
    load: Callable[[Optional[str], dict[str, str]], Dataset]
    protocol: Protocol
    description: str = ""
    needs_path: bool = True
    options: dict[str, str] = attrs.field(factory=dict)
    pose: tuple[str, ...] = ()


def parse_data_spec(spec: str) -> tuple[str, Optional[str]]:
    """``"bvh:../data/x"`` -> ("bvh", "../data/x"); ``"synthetic"`` -> ("synthetic", None)."""
    name, sep, path = spec.partition(":")
    if not name:
        raise DataError(f"--data {spec!r}: expected NAME or NAME:PATH")
    return name, (path if sep else None)


def parse_options(pairs: list[str] | tuple[str, ...] | None, flag: str = "--data-opt") -> dict[str, str]:
    """``["test=hotel", "skip_bad=true"]`` -> {"test": "hotel", "skip_bad": "true"}; ``flag`` names
    the option in the error (``--opt`` for an experiment's options)."""
    options: dict[str, str] = {}
    for pair in pairs or ():
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise DataError(f"{flag} {pair!r}: expected key=value")
        options[key.strip()] = value.strip()
    return options


def option_bool(options: dict[str, str], key: str, default: bool) -> bool:
    value = options.get(key)
    if value is None:
        return default
    if value.lower() in ("1", "true", "yes", "on"):
        return True
    if value.lower() in ("0", "false", "no", "off"):
        return False
    raise DataError(f"--data-opt {key}={value}: expected true or false")


def option_number(options: dict[str, str], key: str, default, kind=int, *, low=None, high=None,
                  low_open: bool = False, high_open: bool = False, flag: str = "--data-opt",
                  error: type[Exception] = DataError):
    """``options[key]`` as an ``int`` or a finite ``float`` within the bounds given, else ``default``.

    ``low``/``high`` are inclusive unless ``low_open``/``high_open``; NaN, inf and a value out of
    range are one ``error`` naming the option (``flag key=value``) and what it expects ("a number
    in [0, 1)"). The readers' ``--data-opt`` and the experiments' ``--opt`` both read numbers here."""
    value = options.get(key)
    if value is None:
        return default
    what = "an integer" if kind is int else "a finite number"
    if low is not None and high is not None:
        what += f" in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    elif low is not None:
        what += f" {'>' if low_open else '>='} {low:g}"
    elif high is not None:
        what += f" {'<' if high_open else '<='} {high:g}"
    try:
        number = kind(value)
    except (ValueError, OverflowError):
        number = None
    if number is None or (kind is not int and not math.isfinite(number)) or (
            low is not None and (number <= low if low_open else number < low)) or (
            high is not None and (number >= high if high_open else number > high)):
        raise error(f"{flag} {key}={value}: expected {what}") from None
    return number


def load_dataset(spec: str, options: dict[str, str] | None = None) -> Dataset:
    """Resolve ``--data NAME[:PATH]`` and ``--data-opt`` pairs through the registered readers."""
    import os

    from socialpose_core.plugins import get_manager

    name, path = parse_data_spec(spec)
    manager = get_manager()
    if name not in manager.datasets:
        raise DataError(f"--data {spec!r}: unknown dataset {name!r}; known: {', '.join(sorted(manager.datasets))}")
    reader = manager.datasets[name]
    options = dict(options or {})
    unknown = sorted(set(options) - set(reader.options))
    if unknown:
        accepted = ", ".join(sorted(reader.options)) or "none"
        raise DataError(f"--data-opt {unknown[0]}: {name} does not take this option; it accepts: {accepted}")
    if reader.needs_path and not path:
        raise DataError(f"--data {spec!r}: {name} needs a path, as --data {name}:PATH")
    if path and reader.needs_path and not os.path.exists(path):
        raise DataError(f"--data {spec!r}: no such file or folder {path!r}")
    return reader.load(path, options)
