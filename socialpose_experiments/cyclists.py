"""Pedestrians and cyclists (paper §IV-J, Table "Pedestrians and Cyclists"): ASWAEE per agent class
of the primary, on the Urban data or, as a stand-in, on the synthetic crowd's cyclists.

ASWAEE is ``datasets.urban.aswaee`` (Kress et al. 2022): the error at t = 0.44, 0.96, 1.48, 2.00,
2.52 s divided by t, averaged over the points, then over scenes; positions at those times by
linear interpolation of the most likely predicted path (time 0: the last observed position). A
point past the horizon is left out (``beyond="drop"``): at Urban's 5 fps the 12-step horizon
ends at 2.40 s, so 2.52 s is dropped; at the synthetic crowd's 2.5 fps (4.8 s) all five count.
"""

from __future__ import annotations

import torch

from socialpose_experiments.common import display, fmt
from socialpose_core.metrics import primary_ade, primary_fde
from socialpose_core.scene import AGENT_CLASSES, CYCLIST, PEDESTRIAN

STAND_IN_CYCLISTS = "0.3"  # synthetic crowd: the fraction of cyclists when not given (default 0.1)


def aswaee_metric(prediction, batch):
    """Per-scene ASWAEE [B] of the primary's most likely mode (NaN where no point is evaluable)."""
    from socialpose_core.datasets.urban import aswaee

    per = aswaee(prediction.most_likely()[:, 0], batch.fut_traj_original()[:, 0], batch.fut_valid[:, 0],
                 dt=batch.dt, last_obs=batch.obs_traj_original()[:, 0, -1], reduce=False)
    return torch.as_tensor(per, dtype=torch.float64)


def run_cyclists(ctx):
    ctx.title = 'Pedestrians and cyclists (Table "Pedestrians and Cyclists")'
    data, options = ctx.data, dict(ctx.data_options)
    if ctx.data_name != "urban":
        if ctx.data_name == "synthetic" and "cyclists" not in options:
            options["cyclists"] = STAND_IN_CYCLISTS
        ctx.mark_stand_in(f"the Urban data (Pedestrians and Cyclists in Road Traffic) is not available here: the "
                          f"table runs on {ctx.data_name}"
                          + (f" with `cyclists={options['cyclists']}` (so that enough test scenes have a cyclist as "
                             "primary)" if "cyclists" in options else "")
                          + "; the Urban data itself: `--data urban:FOLDER`. The published rows are on Urban.")
    pose = ctx.pose_kind("3d", data, options)
    metrics = {"aswaee": aswaee_metric, "ade": primary_ade, "fde": primary_fde}
    name = display(ctx.backbone)
    rows, results = [], {}
    for label, p in (("baseline", "none"), ("pose", pose)):
        trained = ctx.train(ctx.config(p, data=data, data_options=options), label)
        summary = ctx.evaluate(trained, metrics=metrics)
        results[label] = summary
        by = summary["by_agent_class"]
        cells = []
        for cls in (PEDESTRIAN, CYCLIST):
            g = by.get(AGENT_CLASSES[cls], {})
            cells.append(f"{fmt(g.get('aswaee'))} (n={g.get('count', 0)})")
        rows.append([name if p == "none" else f"{name} + {pose.upper()} Pose"] + cells + [fmt(summary["overall"]["aswaee"])])
    ctx.results["table"] = results
    ds = ctx.dataset(data, options)
    horizon = ds.protocol.pred_len / ds.protocol.fps
    ctx.table("Ours", ["Models", "Pedestrians", "Cyclists", "all"], rows,
              f"ASWAEE (m/s of horizon; lower is better) per class of the primary agent; n = test scenes. Time "
              f"points 0.44, 0.96, 1.48, 2.00, 2.52 s within the {horizon:.2f} s horizon "
              + ("(all five)." if horizon >= 2.52 else "(2.52 s lies beyond it and is left out)."))
    ctx.paper_table(["Models", "Pedestrians", "Cyclists"],
                    [["c_traj (Kress et al.)", "0.57", "0.68"], ["d_traj (Kress et al.)", "0.60", "0.67"],
                     ["c_traj,pose (Kress et al.)", "0.51", "0.64"], ["d_traj,pose (Kress et al.)", "0.56", "0.63"],
                     ["Autobots + 3D Pose", "0.43", "0.44"]], "Urban data, ASWAEE.")
