"""ETH / UCY pedestrian trajectories in the Social-GAN leave-one-out layout.

Files: tab-separated ``frame ped_id x y`` (metres), frame step 10 = 0.4 s (2.5 fps), laid out
as ``<test scene>/{train,val,test}/*.txt`` (``--data-opt test=eth|hotel|univ|zara1|zara2``
picks the folder under the given path; the path may also be that folder itself). Each file is
one recording: its rows go on the frame grid (step 10), windows of 8 + 12 steps slide by one
step, and every pedestrian fully seen over a window is the primary of one scene with the others
seen at its last observed step as neighbours (published ETH/UCY numbers average over all agents;
every agent appears as a primary once per window). No pose.

Social-GAN's loader slides over the frames present in a file instead of the frame grid; the two
differ only where a pedestrian would span a gap in a file's frames.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from socialpose_core.datasets import DataError, DatasetSpec, option_number
from socialpose_core.datasets.cache import Problems, cached_load, read_lines, skip_bad_option, with_warning
from socialpose_core.datasets.csv_table import rows_to_tracks
from socialpose_core.datasets.tracks import tracks_to_scenes
from socialpose_core.scene import MAX_COORD, MAX_STEPS, Dataset, Protocol

SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
PROTOCOL = Protocol(8, 12, 2.5)
FRAME_STEP = 10

OPTIONS = {
    "test": "held-out scene: eth, hotel, univ, zara1 or zara2 (default hotel where the path has all five)",
    "obs": "observed steps (default 8)",
    "pred": "predicted steps (default 12)",
    "stride": "steps between window starts (default 1)",
    "neighbour_radius": "only neighbours within this many metres at the last observed step (default: all)",
    "skip_bad": "skip malformed lines, reporting how many (default false)",
    "cache": "use the safetensors cache (default true)",
}


FIELDS = ("frame", "ped_id", "x", "y")


def read_file(path: Path, problems: Problems):
    """One ``frame ped_id x y`` file as Tracks on its frame grid (step 10, 2.5 fps)."""
    frames, ids, xy, where = [], [], [], []
    for lineno, line in enumerate(read_lines(path, "tab-separated frame ped_id x y lines"), 1):
        if not line.strip():
            continue
        w = f"{path}:{lineno}"
        cells = line.split()
        if len(cells) != 4:
            problems.bad(w, f"{len(cells)} fields; expected 4 tab-separated: frame ped_id x y", "not 4 fields")
            continue
        values, bad = [], ""
        for field, cell in zip(FIELDS, cells):
            try:
                v = float(cell)
            except ValueError:
                bad = f"field {field} is {cell!r}; expected a number (fields: frame ped_id x y)"
                break
            limit = MAX_COORD if field in ("x", "y") else math.inf
            if not (math.isfinite(v) and abs(v) <= limit):
                bad = f"field {field} is {cell!r}; expected " + (
                    f"a coordinate within ±{MAX_COORD:g}" if field in ("x", "y") else "a finite number")
                break
            values.append(v)
        if bad:
            problems.bad(w, bad, "field not a finite number")
            continue
        f, p, x, y = values
        frames.append(f)
        ids.append(int(p) if p.is_integer() else p)
        xy.append((x, y))
        where.append(w)
    if not frames:
        raise DataError(f"{path}: no usable line; expected tab-separated frame ped_id x y")
    return rows_to_tracks(np.asarray(frames), ids, np.asarray(xy, np.float32), name=path.stem,
                          fps=PROTOCOL.fps, problems=problems, where=where, frame_step=FRAME_STEP)


def eth_options(options: dict) -> dict:
    """The options, checked (one DataError naming the option) before the cache is consulted."""
    return {"obs": option_number(options, "obs", 8, low=1, high=MAX_STEPS),
            "pred": option_number(options, "pred", 12, low=1, high=MAX_STEPS),
            "stride": option_number(options, "stride", 1, low=1),
            "neighbour_radius": option_number(options, "neighbour_radius", None, float, low=0)}


def scene_folder(root: Path, options: dict) -> Path:
    test = options.get("test")
    if test is not None and test not in SCENES:
        raise DataError(f"--data-opt test={test}: expected one of {', '.join(SCENES)}")
    if (root / "train").is_dir() or (root / "test").is_dir():
        if test is not None and root.name != test:
            raise DataError(f"{root}: is the split of {root.name!r}, but --data-opt test={test}")
        return root
    folder = root / (test or "hotel")
    if not folder.is_dir():
        raise DataError(f"{root}: no {folder.name}/ folder with train/, val/, test/ (the Social-GAN layout)")
    return folder


def load(path, options: dict) -> Dataset:
    options = dict(options or {})
    folder = scene_folder(Path(path), options)
    opts = eth_options(options)
    files = {s: sorted((folder / s).glob("*.txt")) for s in ("train", "val", "test") if (folder / s).is_dir()}
    if not any(files.values()):
        raise DataError(f"{folder}: no .txt files in train/, val/ or test/")

    def loader() -> Dataset:
        problems = Problems(skip_bad_option(options))
        protocol = Protocol(opts["obs"], opts["pred"], PROTOCOL.fps)
        splits = {}
        for split in ("train", "val", "test"):
            scenes = []
            for f in files.get(split, []):
                scenes += tracks_to_scenes(read_file(f, problems), protocol, "eth_ucy", stride=opts["stride"],
                                           neighbour_radius=opts["neighbour_radius"])
            splits[split] = scenes
        warning = problems.report("eth_ucy")
        return Dataset(name="eth_ucy", protocol=protocol, **splits,
                       description=with_warning(f"ETH/UCY leave-one-out, test scene {folder.name}", warning))

    return cached_load("eth_ucy", files, options, loader)


SPEC = DatasetSpec(
    name="eth_ucy",
    load=load,
    protocol=PROTOCOL,
    description="ETH/UCY pedestrians (frame ped_id x y), leave-one-out splits, 8 + 12 at 2.5 fps",
    needs_path=True,
    options=OPTIONS,
)
