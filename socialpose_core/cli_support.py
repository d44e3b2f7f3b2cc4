"""What every `socialpose` command shares, the core's and the command plugins' alike.

``user_errors`` turns known mistakes into one line and exit status 2; ``runtime`` computes on
``--device`` at ``--precision``; ``DATA``, ``DATA_OPT``, ``DEVICE``, ``PRECISION`` and ``SEED``
are the options that mean the same in every command, and ``data_options`` reads ``--data-opt``;
``DATA_LIST`` is a repeatable ``--data`` (several datasets in one run, docs/training.md).
``CONFIG`` and ``PRINT_CONFIG`` give a command ``--config FILE.toml`` and ``--print-config``
(``config_options`` applies them).
A plugin's ``register_commands`` (docs/plugins.md) builds its commands from these, as
``socialpose_experiments`` and ``socialpose_navigation`` do. This module sits below cli.py and
imports nothing heavy at load time.
"""

from __future__ import annotations

import contextlib
import math
import sys
import warnings
from pathlib import Path
from typing import Optional

import typer


def _user_error_types():
    from socialpose_core.datasets import DataError
    from socialpose_core.engine.checkpoint import CheckpointError
    from socialpose_core.engine.config import ConfigError
    from socialpose_core.engine.distributed import DistributedError
    from socialpose_core.engine.trainer import TrainingError
    from socialpose_core.plugins import PluginError
    from socialpose_core.scene import SceneError

    return (DataError, CheckpointError, ConfigError, DistributedError, TrainingError, PluginError, SceneError,
            FileNotFoundError)


def _warning_line(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr if file is None else file)


@contextlib.contextmanager
def user_errors():
    """Known mistakes and bad input become one line on stderr and exit status 2; a warning
    (e.g. a damaged checkpoint skipped under --resume) is one line too."""
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _warning_line
            yield
    except KeyboardInterrupt:
        typer.echo("interrupted; resume with --resume", err=True)
        raise typer.Exit(130)
    except Exception as exc:
        if isinstance(exc, _user_error_types()):
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2)
        raise


@contextlib.contextmanager
def runtime(device: str, precision: str):
    """The command computes on --device at --precision (engine/device.py); a device this machine
    lacks is a user error (one line, exit 2)."""
    from socialpose_core.engine import device as devices

    with devices.use(devices.make_runtime(device, precision)) as active:
        yield active


def data_options(pairs) -> dict[str, str]:
    """``--data-opt key=value`` pairs (repeatable) as a dict; a pair without ``=`` is a DataError."""
    from socialpose_core.datasets import parse_options

    return parse_options(pairs)


DATA = typer.Option("synthetic", "--data", help="NAME[:PATH] of a registered dataset (see `socialpose datasets`)")
DATA_LIST = typer.Option(["synthetic"], "--data", help="NAME[:PATH] of a registered dataset (see `socialpose "
                         "datasets`); repeatable: several train on the union of their training splits and test on "
                         "each test split (--data-opt N.key=value reaches the N-th only, docs/training.md)")
DATA_OPT = typer.Option(None, "--data-opt", help="dataset option key=value (repeatable)")
DEVICE = typer.Option("auto", "--device", help="auto (CUDA when available), cpu, cuda or cuda:N")
PRECISION = typer.Option("32", "--precision", help="32, bf16 (autocast; CPU or CUDA) or fp16 (CUDA, with a "
                         "gradient scaler); the loss and the weights stay float32")
SEED = typer.Option(0, "--seed", help="seed of data sampling, initialisation and shuffling")


# -- --config FILE.toml and --print-config ---------------------------------------------------------

_FILE_VALUES = "socialpose.config"  # ctx.meta: the --config file's values, by parameter name
_NOT_IN_FILE = ("config", "print_config")
# Repeatable options that are plain lists (TOML arrays; flags replace the file's list), not key=value pairs.
LIST_OPTIONS = ("data",)


def _toml_loads(text: str) -> dict:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10: the backport (a dependency there)
        import tomli as tomllib
    return tomllib.loads(text)


def _read_config(ctx: typer.Context, param: typer.CallbackParam, path):
    """--config's eager callback: the file's values become the command's defaults (ctx.default_map),
    so every flag given overrides them; a bad file or key is one line and exit status 2."""
    if path is None:
        return None
    try:
        values = _config_values(ctx, path)
    except ValueError as exc:
        typer.echo(f"error: --config {path}: {exc}", err=True)
        raise typer.Exit(2)
    ctx.default_map = {**(ctx.default_map or {}), **values}
    ctx.meta[_FILE_VALUES] = values
    return path


def _config_values(ctx, path) -> dict:
    params = {p.name: p for p in ctx.command.params if p.name not in _NOT_IN_FILE}
    try:
        table = _toml_loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"cannot read it ({exc.strerror or exc})") from None
    except ValueError as exc:  # tomllib.TOMLDecodeError names the line and column
        raise ValueError(f"not valid TOML: {exc}") from None
    values = {}
    for key, value in table.items():
        name = key.replace("-", "_")
        if name not in params:
            raise ValueError(f"unknown key {key!r}; {ctx.info_name} accepts: {', '.join(sorted(params))}")
        param = params[name]
        if param.multiple and name in LIST_OPTIONS:
            value = [value] if isinstance(value, str) else value
            if not (isinstance(value, list) and value and all(isinstance(v, str) for v in value)):
                raise ValueError(f"{key} must be a string or a non-empty list of strings")
        elif param.multiple:
            if isinstance(value, dict):
                value = [f"{k}={_text(v)}" for k, v in _flat_pairs(value)]
            elif not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
                raise ValueError(f"{key} must be a table of key = value (or a list of \"key=value\" strings)")
        elif isinstance(value, (dict, list)):
            raise ValueError(f"{key} must be a single value, not a {type(value).__name__}")
        try:
            param.process_value(ctx, value)
        except Exception as exc:  # click's BadParameter: "'many' is not a valid integer."
            raise ValueError(f"{key} = {value!r}: {getattr(exc, 'message', exc)}".rstrip(".")) from None
        values[name] = value
    return values


def _flat_pairs(table: dict, prefix: str = ""):
    """(dotted key, value) of a TOML table, its subtables flattened: ``2.seed = 5`` is ("2.seed", 5)."""
    for key, value in table.items():
        if isinstance(value, dict):
            yield from _flat_pairs(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def _text(value) -> str:
    return ("true" if value else "false") if isinstance(value, bool) else str(value)


def config_options(ctx: typer.Context, options: dict) -> Optional[dict]:
    """The command's options with --config applied: a repeatable key=value option given both in the
    file and as flags keeps the file's pairs and the flags' after them (a flag's key wins). Under
    --print-config: prints them as TOML (what --config reads back) and returns None."""
    from_file = ctx.meta.get(_FILE_VALUES) or {}
    options = dict(options)
    for param in ctx.command.params:
        if param.multiple and param.name in from_file and param.name not in LIST_OPTIONS:
            if ctx.get_parameter_source(param.name).name == "COMMANDLINE":
                options[param.name] = [*from_file[param.name], *(options[param.name] or ())]
    if options.get("print_config"):
        typer.echo(config_toml(ctx, options), nl=False)
        return None
    return options


def config_toml(ctx: typer.Context, options: dict) -> str:
    """``options`` as TOML: every parameter but --config / --print-config and those without a
    value; repeatable key=value options as tables, after the rest."""
    params = {p.name: p for p in ctx.command.params if p.name not in _NOT_IN_FILE}
    lines, tables = [f"# socialpose {ctx.info_name} --config FILE (flags given with it override it)"], []
    for name, value in options.items():
        if name not in params or value is None:
            continue
        if name in LIST_OPTIONS:
            value = list(value)
            lines.append(f"{name} = " + (_toml_value(value[0]) if len(value) == 1 else
                                         "[" + ", ".join(_toml_value(v) for v in value) + "]"))
        elif params[name].multiple:  # key=value pairs; a later pair's key wins, as parse_options reads them
            pairs = {k.strip(): v.strip() for k, _, v in (str(p).partition("=") for p in value)}
            tables += ["", f"[{name}]", *(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in pairs.items())]
        else:
            lines.append(f"{name} = {_toml_value(value)}")
    return "\n".join(lines + tables) + "\n"


def _toml_key(key: str) -> str:
    return key if key and all(c.isalnum() or c in "-_" for c in key) else _toml_value(key)


def _toml_value(value) -> str:
    """A TOML literal of a bool, int, finite float or (anything else) its text as a basic string."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int) or (isinstance(value, float) and math.isfinite(value)):
        return repr(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    text = str(value).replace("\\", "\\\\").replace('"', '\\"')
    return '"' + "".join(c if c >= " " and c != "\x7f" else f"\\u{ord(c):04x}" for c in text) + '"'


CONFIG = typer.Option(None, "--config", is_eager=True, callback=_read_config, metavar="FILE.toml",
                      help="read the options from a TOML file (the options' names as keys: budget = \"tiny\", "
                           "[data_opt] train = 48); flags given as well override it")
PRINT_CONFIG = typer.Option(False, "--print-config", help="print the resolved options as the TOML that --config "
                            "reads, and exit without running")
