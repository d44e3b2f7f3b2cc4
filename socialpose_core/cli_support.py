"""What every `socialpose` command shares, the core's and the command plugins' alike.

``user_errors`` turns known mistakes into one line and exit status 2; ``runtime`` computes on
``--device`` at ``--precision``; ``DATA``, ``DATA_OPT``, ``DEVICE``, ``PRECISION`` and ``SEED``
are the options that mean the same in every command, and ``data_options`` reads ``--data-opt``.
A plugin's ``register_commands`` (docs/plugins.md) builds its commands from these, as
``socialpose_experiments`` and ``socialpose_navigation`` do. This module sits below cli.py and
imports nothing heavy at load time.
"""

from __future__ import annotations

import contextlib
import sys
import warnings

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
DATA_OPT = typer.Option(None, "--data-opt", help="dataset option key=value (repeatable)")
DEVICE = typer.Option("auto", "--device", help="auto (CUDA when available), cpu, cuda or cuda:N")
PRECISION = typer.Option("32", "--precision", help="32, bf16 (autocast; CPU or CUDA) or fp16 (CUDA, with a "
                         "gradient scaler); the loss and the weights stay float32")
SEED = typer.Option(0, "--seed", help="seed of data sampling, initialisation and shuffling")
