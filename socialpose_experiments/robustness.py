"""Robustness to imperfect pose (paper §IV-H): noisy pose (Table "noisy pose") and partial 2D pose
(Table "partial 2D pose"). The corruptions are pose_corruption.py (in the core); test-time corruption is seeded
per scene with the run's seed + 1000, a different stream from the training noise."""

from __future__ import annotations

from socialpose_experiments.common import display, pair

TRAIN_NOISE = {"kind": "gaussian", "std": 0.1, "fraction": 0.5}  # the paper's noisy training: std 0.1, 50% of scenes
TEST_NOISE = (0.2, 0.5)


def run_noise(ctx):
    ctx.title = 'Robustness to noisy pose (Table "noisy pose")'
    pose = ctx.pose_kind("3d")
    train_std = ctx.option("train_std", TRAIN_NOISE["std"], float, low=0)
    fraction = ctx.option("fraction", TRAIN_NOISE["fraction"], float, low=0, high=1)
    test_stds = ctx.option_numbers("test_stds", TEST_NOISE, float, low=0)
    spec = {"kind": "gaussian", "std": train_std, "fraction": fraction}
    base = ctx.train(ctx.config("none"), "baseline")
    clean = ctx.train(ctx.config(pose), "clean")
    noisy = ctx.train(ctx.config(pose, pose_corruption=spec), "noisy")
    kp, name = pose.upper(), display(ctx.backbone)
    results = {"baseline": {"clean": ctx.evaluate(base)["overall"]}}
    rows = [[name, pair(results["baseline"]["clean"])] + ["-"] * len(test_stds)]
    for label, trained in (("clean", clean), ("noisy", noisy)):
        cells = {"clean": ctx.evaluate(trained)["overall"]}
        for std in test_stds:
            cells[f"std={std:g}"] = ctx.evaluate(trained, corruption={"kind": "gaussian", "std": std})["overall"]
        results[label] = cells
        rows.append([f"{name} + {kp} Pose ({label})"] + [pair(v) for v in cells.values()])
    ctx.results["table"] = results
    units = "m" if pose == "3d" else "pose2d_scale units (about one person height)"
    ctx.table("Ours", ["Models", "clean"] + [f"noisy (std={s:g})" for s in test_stds], rows,
              f"Columns: the inference pose. (noisy) was trained with Gaussian noise (mean 0, std {train_std:g}) on "
              f"{fraction:.0%} of the training scenes; test noise is on every scene. Noise std in {units}.")
    ctx.paper_table(["Models", "clean", "noisy (std=0.2)", "noisy (std=0.5)"],
                    [["Autobots", "1.20/2.70", "-", "-"], ["Autobots + 3D Pose (clean)", "0.90/1.91", "1.93/3.50", "2.37/4.63"],
                     ["Autobots + 3D Pose (noisy)", "0.96/2.02", "0.99/2.06", "1.21/2.48"]], "JTA, ADE/FDE in metres.")


OCCLUSIONS = [
    ("T + clean 2D Pose", None),
    ("T + random leg and arm occlusion", {"kind": "occlude", "p": 0.5, "subsets": ["arms", "legs"]}),
    ("T + structured right leg occlusion", {"kind": "remove", "subset": "right_leg"}),
    ("T + complete-frame missing (50%)", {"kind": "drop_frames", "p": 0.5}),
]


def run_occlusion(ctx):
    ctx.title = 'Robustness to partial 2D pose (Table "partial 2D pose")'
    pose = ctx.pose_kind("2d")
    kp, name = pose.upper(), display(ctx.backbone)
    model = ctx.train(ctx.config(pose), "2d pose")
    base = ctx.train(ctx.config("none"), "baseline")
    rows, results = [], {}
    for label, spec in OCCLUSIONS:
        results[label] = ctx.evaluate(model, corruption=spec)["overall"]
        rows.append([label.replace("2D", kp), pair(results[label])])
    results["trajectory only"] = ctx.evaluate(base)["overall"]
    ctx.results["table"] = results
    ctx.table("Ours", ["Inference condition", f"{name} + {kp} Pose"], rows,
              "Missing joints are zero-filled and masked (as the data pipeline does). Random occlusion: each arm and "
              "leg joint (elbows, wrists, hips, knees, ankles) hidden independently in each observed frame with "
              "probability 0.5; right leg: hip, knee and ankle hidden in every frame; complete frame: all joints "
              f"of an observed frame hidden with probability 0.5. Trajectory-only {name}: "
              f"{pair(results['trajectory only'])}.")
    ctx.paper_table(["Inference condition", "Autobots + 2D Pose"],
                    [["T + clean 2D Pose", "1.02/2.17"], ["T + random leg and arm occlusion", "1.05/2.24"],
                     ["T + structured right leg occlusion", "1.03/2.19"], ["T + complete-frame missing (50%)", "1.18/2.45"]],
                    "JTA.")
