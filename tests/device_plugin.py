"""A pytest plugin that runs the contract suite on another device (benchmarks/device_check.sh).

    SOCIALPOSE_TEST_DEVICE=cuda PYTHONPATH=tests:$PYTHONPATH python -m pytest -p device_plugin tests/test_contract.py

With ``SOCIALPOSE_TEST_DEVICE`` set, every model the engine builds (``make_model``) and every batch
it collates (``make_batch``) is moved to that device, so the contract's checks run there.
``SOCIALPOSE_TEST_REPORT=FILE`` appends one line per finished test (``outcome<TAB>nodeid``) as it
finishes, so a run cut short still leaves what it checked. Not a test module (no ``test_`` prefix).
"""

from __future__ import annotations

import os


_XDIST_WORKER = False


def pytest_configure(config):
    global _XDIST_WORKER
    _XDIST_WORKER = hasattr(config, "workerinput")  # not the environment: a worker's subprocesses inherit it
    target = os.environ.get("SOCIALPOSE_TEST_DEVICE")
    if not target:
        return
    from socialpose_core.engine import device as devices
    from socialpose_core.engine import trainer

    device = devices.resolve_device(target)
    build, collate = trainer.make_model, trainer.make_batch

    def make_model(config_):
        return build(config_).to(device)

    def make_batch(config_, scenes):
        return collate(config_, scenes).to(device)

    trainer.make_model, trainer.make_batch = make_model, make_batch
    config._socialpose_runtime = devices.use(devices.Runtime(device))
    config._socialpose_runtime.__enter__()


def pytest_unconfigure(config):
    runtime = getattr(config, "_socialpose_runtime", None)
    if runtime is not None:
        runtime.__exit__(None, None, None)


def pytest_runtest_logreport(report):
    path = os.environ.get("SOCIALPOSE_TEST_REPORT")
    if not path or not (report.when == "call" or report.outcome != "passed"):
        return
    if _XDIST_WORKER:  # under pytest-xdist the controller gets every report too
        return
    with open(path, "a") as f:
        f.write(f"{report.outcome}\t{report.nodeid}\n")
