import os
import time
from pathlib import Path

import numpy as np
import pytest

from socialpose_core.datasets import cache, tools
from socialpose_core.datasets.tracks import Tracks, tracks_to_scenes
from socialpose_core.scene import Dataset, Protocol


def _dataset(n_windows=10000):
    proto = Protocol(2, 2, 1.0)
    t = n_windows + 3
    rng = np.random.default_rng(0)
    pos = np.cumsum(rng.normal(size=(1, t, 2)), 1).astype(np.float32)
    pose = rng.normal(size=(1, t, 17, 3)).astype(np.float32)
    tr = Tracks(frames=np.arange(t), positions=pos, valid=np.ones((1, t), bool), agent_ids=["a"], pose3d=pose,
                skeleton3d="h36m_17", fps=1.0, name="r")
    scenes = tracks_to_scenes(tr, proto, "toy", categorise=False)
    return Dataset(name="toy", protocol=proto, train=scenes[:-10], val=scenes[-10:-5], test=scenes[-5:])


def test_cached_load_hits_on_same_content_and_misses_on_change(tmp_path, monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "c"))
    src = tmp_path / "data.txt"
    src.write_text("one")
    calls = []
    big = _dataset()

    def loader():
        calls.append(1)
        return big

    first = cache.cached_load("toy", [src], {"a": "1"}, loader)
    again = cache.cached_load("toy", [src], {"a": "1"}, loader)
    assert len(calls) == 1  # read back from the cache (how fast is not a test's business: 1.7 s on a loaded CI)
    assert len(again.train) == len(first.train) == 9990
    a, b = first.train[123], again.train[123]
    np.testing.assert_array_equal(a.traj, b.traj)
    np.testing.assert_array_equal(a.pose3d, b.pose3d)
    assert a.meta == b.meta and again.protocol == first.protocol
    cache.cached_load("toy", [src], {"a": "2"}, loader)  # other options
    assert len(calls) == 2
    src.write_text("two")  # other content
    cache.cached_load("toy", [src], {"a": "1"}, loader)
    assert len(calls) == 3
    files = os.listdir(tmp_path / "c")
    assert not [f for f in files if f.endswith(".tmp")] and sum(f.endswith(".safetensors") for f in files) == 3
    assert not any(f.endswith((".pkl", ".pickle")) for f in files)


def test_damaged_cache_is_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "c"))
    src = tmp_path / "d.txt"
    src.write_text("x")
    small = _dataset(20)
    cache.cached_load("toy", [src], {}, lambda: small)
    (target,) = (tmp_path / "c").glob("*.safetensors")
    target.write_bytes(b"garbage")
    d = cache.cached_load("toy", [src], {}, lambda: small)
    assert len(d.train) == len(small.train)


def test_tools_summarise_convert_and_draw(tmp_path, monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "c"))
    d = _dataset(30)
    info = tools.summarise(d)
    assert info["splits"]["train"]["scenes"] == 20 and info["splits"]["train"]["joints"]["3d"]["joints"] == 17
    assert info["splits"]["test"]["agent_classes"] == {"pedestrian": 5}
    png = tools.draw_scenes(d, tmp_path / "s.png", count=4)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from socialpose_core.datasets import trajnetpp

    out = trajnetpp.write_ndjson(d.test, tmp_path / "t.ndjson")
    back = trajnetpp.load(str(out), {"obs": "2", "pred": "2", "val_fraction": "0", "test_fraction": "0"})
    np.testing.assert_allclose(back.train[0].pose3d, d.test[0].pose3d, atol=1e-4)


# -- what the key covers (issue 18) ------------------------------------------------------------


def _ndjson(path, first_ped, scenes=6):
    """Trajnet++ rows: ``scenes`` scenes of 21 frames, one pedestrian each."""
    import json

    rows = []
    for i in range(scenes):
        p = first_ped + i
        rows.append(json.dumps({"scene": {"id": p, "p": p, "s": i * 100, "e": i * 100 + 20, "fps": 2.5, "tag": [2, []]}}))
        rows += [json.dumps({"track": {"f": i * 100 + k, "p": p, "x": 0.3 * k, "y": float(p)}}) for k in range(21)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(rows) + "\n")
    return path


def _ids(scenes):
    return sorted(s.meta.scene_id for s in scenes)


def test_moving_a_file_from_train_to_val_is_not_served_the_old_split(tmp_path, monkeypatch):
    from socialpose_core.datasets import trajnetpp

    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "c"))
    root = tmp_path / "set"
    _ndjson(root / "train" / "a.ndjson", 0)
    b = _ndjson(root / "train" / "b.ndjson", 100)
    options = {"val_fraction": "0.25", "test_fraction": "0.25"}
    trajnetpp.load(str(root), options)
    (root / "val").mkdir()
    b.rename(root / "val" / "b.ndjson")
    cached = trajnetpp.load(str(root), options)
    fresh = trajnetpp.load(str(root), {**options, "cache": "false"})
    assert _ids(cached.val) == _ids(fresh.val) == [f"b/{i}" for i in range(100, 106)]
    assert _ids(cached.train) == _ids(fresh.train) and _ids(cached.test) == _ids(fresh.test)
    one = _ndjson(tmp_path / "one" / "train" / "c.ndjson", 200)  # a single file: its folder names its split
    none = {"val_fraction": "0", "test_fraction": "0"}
    assert trajnetpp.load(str(one), none).val == []
    (tmp_path / "one" / "val").mkdir()
    moved = one.rename(tmp_path / "one" / "val" / "c.ndjson")
    assert _ids(trajnetpp.load(str(moved), none).val) == [f"c/{i}" for i in range(200, 206)]


def test_a_same_size_edit_that_keeps_the_mtime_is_seen(tmp_path, monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "c"))
    src = tmp_path / "d.txt"
    src.write_text("one")
    small, other = _dataset(20), _dataset(30)
    assert cache.cached_load("toy", [src], {}, lambda: small) is small
    mtime = src.stat().st_mtime_ns
    src.write_text("two")  # the same size, within the same second
    os.utime(src, ns=(mtime, mtime))
    assert cache.cached_load("toy", [src], {}, lambda: other) is other


def _one_file_with_counted_hashes(tmp_path, monkeypatch):
    """A file 'd.txt' in an empty cache, and the list every content hash of the cache appends to."""
    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "c"))
    src = tmp_path / "d.txt"
    src.write_text("one")
    reads = []
    sha = cache.file_sha256
    monkeypatch.setattr(cache, "file_sha256", lambda p: reads.append(p) or sha(p))
    return src, reads


def test_an_old_unchanged_file_is_not_read_again_but_an_edit_is_seen(tmp_path, monkeypatch):
    src, reads = _one_file_with_counted_hashes(tmp_path, monkeypatch)
    now = time.time_ns()
    monkeypatch.setattr(cache.time, "time_ns", lambda: now + 10 ** 10)  # hashed as if 10 s after the last write
    key = cache.cache_key("toy", [src], {})
    assert cache.cache_key("toy", [src], {}) == key and len(reads) == 1  # the stat is trusted
    time.sleep(0.05)  # past the file system's timestamp tick
    mtime = src.stat().st_mtime_ns
    src.write_text("two")
    os.utime(src, ns=(mtime, mtime))
    assert cache.cache_key("toy", [src], {}) != key and len(reads) == 2  # ctime moved: hashed again


def test_a_file_hashed_right_after_a_change_is_hashed_again(tmp_path, monkeypatch):
    src, reads = _one_file_with_counted_hashes(tmp_path, monkeypatch)
    key = cache.cache_key("toy", [src], {})
    assert cache.cache_key("toy", [src], {}) == key and len(reads) == 2  # racy: its ctime is within 2 s


def test_the_key_covers_the_readers_code_and_what_it_imports(tmp_path, monkeypatch):
    import sys

    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "c"))
    pkg = tmp_path / "src" / "toy_reader"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "helper.py").write_text("SCALE = 1\n")
    (pkg / "main.py").write_text("def load(make):\n    from toy_reader.helper import SCALE\n\n"
                                 "    def loader():\n        return make(SCALE)\n    return loader\n")
    monkeypatch.syspath_prepend(str(tmp_path / "src"))
    src = tmp_path / "d.txt"
    src.write_text("x")
    made = []

    def make(scale):
        made.append(scale)
        return _dataset(20)

    import importlib

    main = importlib.import_module("toy_reader.main")
    cache.code_digest.cache_clear()
    cache.cached_load("toy", [src], {}, main.load(make))
    cache.cached_load("toy", [src], {}, main.load(make))
    assert made == [1]
    # an imported module, not the reader's own file; another size, so that a .pyc written within the
    # same second (its stamp is the source's size and whole-second mtime) is not taken for it
    (pkg / "helper.py").write_text("SCALE = 2  # changed\n")
    cache.code_digest.cache_clear()  # a new process
    sys.modules.pop("toy_reader.helper", None)
    cache.cached_load("toy", [src], {}, main.load(make))
    assert made == [1, 2]
    assert "socialpose_core.datasets.tracks" in cache._imported_names(
        Path(cache.__file__).with_name("trajnetpp.py"), "socialpose_core.datasets.trajnetpp")


def test_the_synthetic_crowd_is_generated_once_and_read_back_exactly(tmp_path, monkeypatch):
    from socialpose_core.datasets import load_dataset, synthetic

    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "c"))
    generated = []
    real = synthetic.generate_dataset
    monkeypatch.setattr(synthetic, "generate_dataset", lambda *a, **k: generated.append(1) or real(*a, **k))
    options = {"train": "6", "val": "2", "test": "2", "units": "px"}
    first, again = load_dataset("synthetic", options), load_dataset("synthetic", options)
    assert len(generated) == 1 and len(list((tmp_path / "c").glob("synthetic-*.safetensors"))) == 1
    for a, b in zip(first.train + first.test, again.train + again.test):
        assert a.meta == b.meta
        for field in ("traj", "valid", "agent_class", "pose3d", "joint_valid3d", "pose2d", "joint_valid2d"):
            x, y = getattr(a, field), getattr(b, field)
            assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True), field
    load_dataset("synthetic", {**options, "seed": "1"})  # other options: generated anew
    assert len(generated) == 2
