from pathlib import Path

import numpy as np
import pytest

from socialpose_core.datasets import DataError
from socialpose_core.datasets import eth_ucy
from socialpose_core.datasets.cache import Problems
from socialpose_core.datasets.tracks import tracks_to_scenes

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SOCIALPOSE_CACHE", str(tmp_path / "cache"))


def _write(path, peds=2, frames=25, start=0):
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"{(start + k) * 10}\t{float(p + 1)}\t{0.3 * k:.2f}\t{2.0 * p:.2f}" for k in range(frames) for p in range(peds)]
    path.write_text("\n".join(lines) + "\n")
    return path


def _layout(root):
    for split in ("train", "val", "test"):
        _write(root / "hotel" / split / f"x_{split}.txt")
    return root


def test_leave_one_out_layout_and_windows(tmp_path):
    d = eth_ucy.load(str(_layout(tmp_path)), {"test": "hotel"})
    assert d.protocol.obs_len == 8 and d.protocol.pred_len == 12 and d.protocol.fps == 2.5
    # 25 frames -> 6 windows of 20, 2 primaries each
    assert len(d.train) == len(d.val) == len(d.test) == 12
    s = d.test[0]
    assert s.num_agents == 2 and s.meta.scene_id == "x_test/0/1" and s.pose3d is None
    np.testing.assert_allclose(s.traj[0, 19], [0.3 * 19, 0.0], atol=1e-5)
    with pytest.raises(DataError, match="test=mars"):
        eth_ucy.load(str(tmp_path), {"test": "mars"})


def test_gap_breaks_tracks_and_frame_off_grid_is_bad(tmp_path):
    f = _write(tmp_path / "g.txt", peds=1, frames=25)
    lines = f.read_text().splitlines()
    del lines[10]  # frame 100 missing: no window of 20 fits
    f.write_text("\n".join(lines) + "\n")
    tr = eth_ucy.read_file(f, Problems(False))
    assert tracks_to_scenes(tr, eth_ucy.PROTOCOL, "eth_ucy") == []
    lines.append("255\t1.0\t0.0\t0.0")
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"g.txt:25: frame 255 is off the frame step 10"):
        eth_ucy.read_file(f, Problems(False))


def test_malformed_and_nan_lines_skip_bad(tmp_path):
    root = _layout(tmp_path)
    f = root / "hotel" / "train" / "x_train.txt"
    f.write_text(f.read_text() + "10\t9.0\tabc\t1.0\n20\t9.0\tnan\t1.0\n")
    with pytest.raises(DataError, match=r"x_train.txt:51: field x is 'abc'; expected a number"):
        eth_ucy.load(str(root), {"test": "hotel"})
    d = eth_ucy.load(str(root / "hotel"), {"skip_bad": "true"})
    assert len(d.train) == 12 and "skipped 2" in d.description


@pytest.mark.skipif(not (DATA / "eth-ucy").is_dir(), reason="../shared/data/eth-ucy is absent")
def test_real_hotel_test_file():
    tr = eth_ucy.read_file(DATA / "eth-ucy" / "hotel" / "test" / "biwi_hotel.txt", Problems(False))
    assert tr.fps == 2.5 and np.all(np.diff(tr.frames) == 10)
    scenes = tracks_to_scenes(tr, eth_ucy.PROTOCOL, "eth_ucy")
    assert 800 < len(scenes) < 2000  # Social-GAN counts about 1076 hotel test windows' agents
    speeds = np.concatenate([np.linalg.norm(np.diff(s.traj[0], axis=0), axis=1) * 2.5 for s in scenes])
    assert 0.8 < np.percentile(speeds, 90) < 3.0  # walking speeds in m/s (many stand at the tram stop)


def test_a_huge_coordinate_is_named_at_its_line_not_dropped(tmp_path):
    root = _layout(tmp_path)
    f = root / "hotel" / "train" / "x_train.txt"
    lines = f.read_text().split("\n")
    lines[2] = lines[2].replace("\t0.30\t", "\t1e300\t")  # was inf after the float32 cast: 10 scenes, not 12
    f.write_text("\n".join(lines))
    with pytest.raises(DataError, match=r"x_train.txt:3: field x is '1e300'; expected a coordinate within"):
        eth_ucy.load(str(root), {"test": "hotel"})
    lines[2] = lines[2].replace("1e300", "0.30").replace("10\t", "1e300\t", 1)
    f.write_text("\n".join(lines))
    with pytest.raises(DataError, match=r"x_train.txt:3: frame 1e\+300 puts 2 agents on a grid"):
        eth_ucy.load(str(root), {"test": "hotel"})


def test_a_byte_order_mark_and_crlf_change_nothing(tmp_path):
    clean = eth_ucy.load(str(_layout(tmp_path / "a")), {"test": "hotel"})
    root = _layout(tmp_path / "b")
    f = root / "hotel" / "train" / "x_train.txt"
    f.write_bytes(b"\xef\xbb\xbf" + f.read_bytes().replace(b"\n", b"\r\n"))
    odd = eth_ucy.load(str(root), {"test": "hotel"})
    assert len(odd.train) == len(clean.train) == 12
    for x, y in zip(clean.train, odd.train):
        np.testing.assert_array_equal(x.traj, y.traj)


@pytest.mark.parametrize("key, value", [("obs", "0"), ("stride", "0"), ("neighbour_radius", "nan")])
def test_bad_options_are_named(tmp_path, key, value):
    with pytest.raises(DataError, match=rf"^--data-opt {key}={value}: expected"):
        eth_ucy.load(str(_layout(tmp_path)), {"test": "hotel", key: value})
