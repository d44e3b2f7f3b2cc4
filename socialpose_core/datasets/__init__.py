"""Dataset plugins: the spec a reader registers, and how ``--data NAME[:PATH]`` is resolved.

Several ``--data`` in one run (docs/training.md, "Several datasets"): the config's ``data`` holds
their specs joined by ``DATA_JOIN``, its ``data_options`` the flat ``--data-opt`` pairs, where
``N.key`` (the N-th ``--data``, from 1) or ``NAME.key`` (every dataset of that name) reach one
dataset and a plain ``key`` reaches all of them; ``mix`` is the union's own sampling rule."""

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


DATA_JOIN = " + "  # between the specs of several --data in a config's ``data``
MIX_KEY = "mix"  # the union's data option: how its training splits are sampled
MIX_RULES = {
    "concat": "every training scene of every dataset once per epoch (default)",
    "balanced": "each dataset's training scenes cycled to as many as the largest dataset's, so every "
                "dataset contributes equally per epoch",
}


def split_data_specs(data: str) -> list[str]:
    """A config's ``data`` as the ``--data`` specs it joins (one for a single dataset)."""
    return [spec.strip() for spec in data.split(DATA_JOIN)] if DATA_JOIN in data else [data]


def join_data_specs(specs) -> str:
    """Several ``--data`` specs as one config ``data`` (a single spec unchanged)."""
    specs = [str(s) for s in specs]
    for spec in specs if len(specs) > 1 else ():
        if DATA_JOIN in spec:
            raise DataError(f"--data {spec!r}: with several --data a spec may not contain {DATA_JOIN!r}")
    return DATA_JOIN.join(specs)


def mix_rule(options: dict) -> str:
    rule = str(options.get(MIX_KEY, "concat"))
    if rule not in MIX_RULES:
        raise DataError(f"--data-opt {MIX_KEY}={rule}: expected {' or '.join(MIX_RULES)}")
    return rule


def options_per_dataset(specs: list[str], options: dict, accepted: Optional[dict] = None) -> list[dict]:
    """Each spec's reader options out of the flat pairs: ``key`` for all, ``NAME.key`` for the datasets
    of that name, ``N.key`` for the N-th; the most specific wins, whatever the order (a saved config
    sorts its keys). ``accepted`` (name -> the reader's option keys): a plain key one of the readers
    refuses is a DataError that says how to reach the others alone."""
    names = [parse_data_spec(s)[0] for s in specs]
    out: list[dict] = [{} for _ in specs]
    layers: list[list] = [[], [], []]  # (targets, key, value): every dataset's, a name's, a position's
    for key, value in options.items():
        if key == MIX_KEY:
            continue
        prefix, dot, rest = str(key).partition(".")
        if dot and prefix.isdigit():
            if not 1 <= int(prefix) <= len(specs):
                raise DataError(f"--data-opt {key}={value}: there are {len(specs)} --data, numbered from 1")
            layers[2].append(([int(prefix) - 1], rest, value))
        elif dot and prefix in names:
            layers[1].append(([i for i, n in enumerate(names) if n == prefix], rest, value))
        else:
            refusing = [n for n in names if accepted and n in accepted and key not in accepted[n]]
            if refusing:
                raise DataError(f"--data-opt {key}={value}: {refusing[0]} does not take this option; with several "
                                f"--data, N.{key}=... (the N-th --data) or NAME.{key}=... reaches only some")
            layers[0].append((range(len(specs)), key, value))
    for targets, key, value in (entry for layer in layers for entry in layer):
        for i in targets:
            out[i][key] = value
    return out


def dataset_labels(specs: list[str]) -> list[str]:
    """Row names of the datasets in tables and metrics.json: the spec, numbered where it repeats."""
    return [spec if specs.count(spec) == 1 else f"{spec} #{i + 1}" for i, spec in enumerate(specs)]


@attrs.define
class DatasetUnion:
    """Several datasets of one protocol, read as one: their splits concatenated, each kept by label."""

    parts: dict[str, Dataset]  # label (dataset_labels) -> dataset, in --data order
    mix: str = "concat"

    @property
    def name(self) -> str:
        return DATA_JOIN.join(d.name for d in self.parts.values())

    @property
    def protocol(self) -> Protocol:
        return next(iter(self.parts.values())).protocol

    @property
    def description(self) -> str:
        return f"the union of {', '.join(self.parts)}"

    train = property(lambda self: self.split("train"))
    val = property(lambda self: self.split("val"))
    test = property(lambda self: self.split("test"))

    def split(self, name: str) -> list:
        return [s for d in self.parts.values() for s in d.split(name)]

    def has_pose(self, kind: str) -> bool:
        return all(d.has_pose(kind) for d in self.parts.values())

    def pose_kinds(self) -> list[str]:
        return [k for k in ("3d", "2d") if self.has_pose(k)]


def check_skeletons(dataset, pose: str):
    """Under --pose 2d/3d every dataset of a DatasetUnion must carry the same skeleton (a DataError
    names two that differ); one dataset, or --pose none, passes."""
    parts = getattr(dataset, "parts", None)
    if pose == "none" or not parts:
        return
    found = [(label, getattr((d.train or d.test)[0].meta, f"skeleton{pose}")) for label, d in parts.items()
             if d.train or d.test]
    for b, sb in found[1:]:
        a, sa = found[0]
        if sb != sa:
            raise DataError(f"--pose {pose}: --data {a} has skeleton {sa!r}, --data {b} has {sb!r}; train "
                            "them together with --pose none, or with pose one skeleton at a time")


def check_protocols(parts: dict[str, Dataset]):
    """The datasets of one run share one protocol; a DataError names the first two that differ."""
    (first, ref), *rest = parts.items()
    for label, d in rest:
        if d.protocol != ref.protocol:
            raise DataError(f"--data {first} ({ref.protocol.describe()}) and --data {label} "
                            f"({d.protocol.describe()}) have different protocols; resample them to one with the "
                            "readers' obs, pred and fps data options (e.g. --data-opt 2.fps=2.5) or train on "
                            "them separately")


def load_dataset(spec: str, options: dict[str, str] | None = None):
    """Resolve ``--data NAME[:PATH]`` and ``--data-opt`` pairs through the registered readers; a
    ``spec`` of several (``DATA_JOIN``) gives their ``DatasetUnion``."""
    specs = split_data_specs(spec)
    options = dict(options or {})
    if len(specs) == 1:
        return _load_one(spec, options)
    from socialpose_core.plugins import get_manager

    mix = mix_rule(options)
    accepted = {name: set(spec.options) for name, spec in get_manager().datasets.items()}
    loaded = [_load_one(s, o) for s, o in zip(specs, options_per_dataset(specs, options, accepted))]
    parts = dict(zip(dataset_labels(specs), loaded))
    check_protocols(parts)
    return DatasetUnion(parts, mix=mix)


def _load_one(spec: str, options: dict[str, str]) -> Dataset:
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
