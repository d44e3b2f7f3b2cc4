"""``socialpose ARGS`` inside the test process: what ``main()`` runs, without a new interpreter.

A subprocess pays ~2.5 CPU seconds to import torch before the command even starts; the tests that
check a command's exit status and stderr (one error line, no traceback) run the same code here in
milliseconds. The real entry point (``python -m socialpose_core.cli``) keeps its own tests in
test_cli.py. Not a test module (no ``test_`` prefix).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
from pathlib import Path
from typing import Optional

_registered = False


@contextlib.contextmanager
def _working_directory(path: Optional[Path]):
    before = os.getcwd()
    os.chdir(path or before)
    try:
        yield
    finally:
        os.chdir(before)


def socialpose(*args: str, cwd: Optional[Path] = None, env: Optional[dict] = None) -> subprocess.CompletedProcess:
    """Runs the command as ``main()`` does; returns its exit status, stdout and stderr apart.

    An exception the CLI lets through is raised here (a subprocess would print its traceback)."""
    global _registered
    from typer.testing import CliRunner

    from socialpose_core import cli

    if not _registered:  # main() registers these once per process
        cli.register_plugin_commands()
        _registered = True
    with _working_directory(cwd):
        result = CliRunner().invoke(cli.app, [str(a) for a in args], env=env)
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return subprocess.CompletedProcess(list(args), result.exit_code, result.stdout, result.stderr)
