"""Shared test settings.

One torch thread: tiny models run faster on one thread, and a loaded 2-core machine makes
multi-threaded torch spin (the suite's parallelism is pytest-xdist's processes, one per core).

``@pytest.mark.slow``: an end-to-end check that starts several processes of its own and takes tens
of CPU seconds (the GPU check's CPU dry run, the two-rank trainings, a SIGKILL and resume, the two
models side by side against one after the other, the template plugin's run, speed.py). Each has a
cheaper sibling in the default run where one exists (test_side_training trains the two models in
two processes through the Python API; test_engine interrupts and resumes a training in-process).
Skipped unless ``--slow`` is given or a ``-m`` expression chooses; CI (.ci/run) runs ``-m slow``
after the default run, and so every test.

``SOCIALPOSE_FIGURES=off``: a run's PNGs cost more than its smoke training; the tests of the
figures set it back on.
"""

import os

import pytest
import torch

torch.set_num_threads(1)
# runs skip their PNGs (5 s of a 13 s smoke run, matplotlib's import and Agg), here and in the processes tests
# start; the tests of the figures turn them on (engine/report.py, figures_wanted)
os.environ["SOCIALPOSE_FIGURES"] = "off"


def pytest_addoption(parser):
    parser.addoption("--slow", action="store_true", help="also run the tests marked slow (CI does)")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: tens of CPU seconds and processes of its own; run with --slow (CI does)")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--slow") or config.getoption("markexpr"):
        return
    skip = pytest.mark.skip(reason="slow: run with --slow (CI does)")
    for item in items:
        if item.get_closest_marker("slow"):
            item.add_marker(skip)
