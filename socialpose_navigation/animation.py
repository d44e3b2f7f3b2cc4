"""Animated GIFs of navigation episodes: the robot, the pedestrians and their predicted paths.

One frame per simulation step (0.25 s, played at 4 frames per second, real time): the robot
(filled circle of its radius, its path so far, start and goal), each pedestrian (circle of its
radius; red while closer than the collision distance) and, with a predictor, each sensed
pedestrian's most likely predicted path from that step on (dashed). Written with matplotlib's
Pillow writer.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_gif(record: dict, path, title: str = "", span_m: float = 7.0, fps: float = None) -> Path:
    """Write the episode ``record`` (``simulate(..., record=[i])[i].record``) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.patches import Circle

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    robot = np.asarray(record["robot"])
    start, goal = record["start"], record["goal"]
    centre = 0.5 * (start + goal)
    fig, ax = plt.subplots(figsize=(5, 5), dpi=80)
    frames = len(record["peds"])

    def draw(i):
        ax.clear()
        ax.set_xlim(centre[0] - span_m, centre[0] + span_m)
        ax.set_ylim(centre[1] - span_m, centre[1] + span_m)
        ax.set_aspect("equal")
        ax.set_title(f"{title}\nt = {i * record['dt']:.2f} s  ({record['result']})", fontsize=9)
        ax.plot(*start, "ks", ms=5)
        ax.plot(*goal, "k*", ms=10)
        ax.plot(robot[: i + 1, 0], robot[: i + 1, 1], "-", color="tab:blue", lw=1)
        contact = record["robot_radius"] + record["ped_radius"]
        peds, valid = record["peds"][i], record["valid"][i]
        pred = record["pred"][i]
        for j in np.flatnonzero(valid):
            close = np.linalg.norm(peds[j] - robot[i]) < contact
            ax.add_patch(Circle(peds[j], record["ped_radius"], color="tab:red" if close else "tab:orange", alpha=0.8))
            if pred is not None and np.isfinite(pred[j]).all():
                line = np.concatenate([peds[j][None], pred[j]])
                ax.plot(line[:, 0], line[:, 1], "--", color="tab:green", lw=0.8)
        ax.add_patch(Circle(robot[i], record["robot_radius"], color="tab:blue"))
        return []

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps or 1.0 / record["dt"]))
    plt.close(fig)
    return path
