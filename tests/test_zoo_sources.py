"""``scheme:name`` checkpoint locations in the core (engine/checkpoint.py), without the zoo: the
core finds checkpoint sources through the ``socialpose.checkpoint_sources`` entry points only."""

import pytest

from socialpose_core.engine.checkpoint import CheckpointError, checkpoint_source, resolve_checkpoint_path


def test_a_location_with_a_scheme_is_a_source(tmp_path, monkeypatch):
    assert checkpoint_source("zoo:vanilla_lstm-3d-bandai") == ("zoo", "vanilla_lstm-3d-bandai")
    assert checkpoint_source("C:/runs/x/pose") is None  # a drive letter
    assert checkpoint_source("runs/a:b/pose") is None  # a folder path with a colon in it
    named = tmp_path / "zoo:kept"
    named.mkdir()
    monkeypatch.chdir(tmp_path)
    assert checkpoint_source("zoo:kept") is None  # what exists on disk is a path


def test_a_scheme_no_plugin_resolves_is_one_clear_error():
    with pytest.raises(CheckpointError, match=r"nosuch:x: no installed plugin resolves nosuch: checkpoints "
                                              r"\(entry-point group socialpose.checkpoint_sources"):
        resolve_checkpoint_path("nosuch:x")


def test_a_disabled_source_is_not_used(monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_DISABLE_PLUGINS", "zoo")
    with pytest.raises(CheckpointError, match="no installed plugin resolves zoo: checkpoints"):
        resolve_checkpoint_path("zoo:anything")
