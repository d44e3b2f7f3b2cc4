"""How well a K-mode model's prior picks its modes on Bandai's walks and turns → benchmarks/mode_prior.md.

    OMP_NUM_THREADS=1 python benchmarks/mode_prior.py [--models autobots-3d-bandai,...] [--report-only]

Each zoo model with K > 1 modes trained on ../shared/data/bandai-motion-2-train predicts every scene
of its own test split. Per motion (the clips are named for it: walk, walk-turn-left,
walk-turn-right): the primary's ADE by the most likely mode and by the best of the K, the prior's
mean top probability (uniform: 1/K) and how often it ranks the best mode first (chance: 1/K). A
model whose modes hold the future but whose prior ranks them at chance pays in ADE, not in the best
of K (benchmarks/pose_gain.md, "Bandai by motion").

What the prior reads: AutoBots' mode logits are K learned queries attending over the scene's encoded
steps, with no bias (as the reference's, whose biases cancel over the modes); what is common to every
encoded step cancels, so the modes' logits can differ only through how the steps differ from their
mean. Measured per model: that deviation, and how far apart the K attention outputs and the K log
priors are. One row per model in benchmarks/results/mode_prior.json; a minute a model on the 2-core CPU.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from pose_gain import MOTIONS, motion_of  # noqa: E402
from rows import SHARED_DATA, Rows, report  # noqa: E402

HERE = Path(__file__).resolve().parent
TABLE = "mode_prior"
MODELS = ("autobots-none-bandai", "autobots-3d-bandai")
DATA = SHARED_DATA / "bandai-motion-2-train"


def measure(name: str) -> dict:
    from socialpose_core.engine.run import load_data
    from socialpose_core.engine.trainer import split_scenes
    from socialpose_core.predictor import Predictor

    predictor = Predictor.from_pretrained(name)
    scenes = split_scenes(predictor.config, load_data(f"bvh:{DATA}", {}))["test"]
    per_motion: dict = {}
    ranges: list = []
    reads = PriorReads(predictor.model.decoder.mode_attention)
    predictions = predictor.predict_many(scenes)
    reads.close()
    for scene, pred in zip(scenes, predictions):
        obs = scene.meta.protocol.obs_len
        truth = scene.traj[0, obs:obs + pred.num_steps, :2]
        ade = np.linalg.norm(pred.traj[0] - truth[None], axis=-1).mean(-1)  # [K]
        first = int(np.argmax(pred.probs[0]))
        log_prior = np.log(np.clip(pred.probs[0], 1e-12, None))
        ranges.append(float(log_prior.max() - log_prior.min()))
        per_motion.setdefault(motion_of(str(scene.meta.scene_id)), []).append(
            (ade[first], ade.min(), float(pred.probs[0].max()), float(ade.argmin() == first)))
    out = {"modes": predictor.num_modes, "pose": predictor.pose, "test_scenes": len(scenes), "motions": {},
           "prior_reads": reads.summary(), "log_prior_range": float(np.mean(ranges))}
    for motion, values in per_motion.items():
        a = np.asarray(values)
        out["motions"][motion] = {"scenes": len(a), "ade": a[:, 0].mean(), "best_of_k_ade": a[:, 1].mean(),
                                  "top_probability": a[:, 2].mean(), "best_ranked_first": a[:, 3].mean()}
    return out


class PriorReads:
    """A hook on the mode attention: the encoded steps it reads and the K outputs it gives."""

    def __init__(self, attention):
        self.sums = np.zeros(5)  # step deviation, step magnitude, output spread, output magnitude, rows
        self.steps = 0
        self.handle = attention.register_forward_hook(self.hook)

    def hook(self, module, args, out):
        memory, allowed = args[1], args[2][:, 0]  # [P, T, d], [P, T]: the steps each row may read
        w = allowed[..., None].float()
        mean = (memory * w).sum(1, keepdim=True) / w.sum(1, keepdim=True).clamp_min(1.0)
        per_step = w.sum((1, 2)).clamp_min(1.0)
        self.sums += np.array([
            ((memory - mean).norm(dim=-1) * w[..., 0]).sum(1).div(per_step).sum().item(),
            (memory.norm(dim=-1) * w[..., 0]).sum(1).div(per_step).sum().item(),
            (out - out.mean(1, keepdim=True)).norm(dim=-1).mean(1).sum().item(),
            out.norm(dim=-1).mean(1).sum().item(),
            memory.shape[0]])
        self.steps = memory.shape[1]

    def close(self):
        self.handle.remove()

    def summary(self) -> dict:
        dev, mag, spread, out_mag, _ = self.sums
        return {"encoded_steps": self.steps, "step_deviation": dev / mag, "output_spread": spread / out_mag}


def table(rows: dict) -> list[str]:
    lines = ["| model | modes | motion | scenes | ADE (most likely) | best of K ADE | prior's top probability | "
             "best mode ranked first |", "|---|---|---|---|---|---|---|---|"]
    for name, r in sorted(rows.items()):
        chance = 1 / r["modes"]
        for motion in sorted(r["motions"], key=lambda m: MOTIONS.index(m) if m in MOTIONS else 99):
            m = r["motions"][motion]
            lines.append(f"| {name} | {r['modes']} | {motion} | {m['scenes']} | {m['ade']:.3f} | {m['best_of_k_ade']:.3f} "
                         f"| {m['top_probability']:.2f} (uniform {chance:.2f}) | {m['best_ranked_first']:.0%} "
                         f"(chance {chance:.0%}) |")
    lines += ["", "What the prior reads (every test scene): its K queries attend over the walker's encoded observed "
              "steps; the steps' distance from their mean and the K attention outputs' distance from theirs, "
              "relative to their norms, and the K log priors' range (the most likely mode's log probability less "
              "the least likely's, mean over scenes).", "",
              "| model | encoded steps | steps' deviation from their mean | K outputs' spread | log prior range (nats) |",
              "|---|---|---|---|---|"]
    for name, r in sorted(rows.items()):
        reads = r.get("prior_reads")
        if reads:
            lines.append(f"| {name} | {reads['encoded_steps']} | {reads['step_deviation']:.1%} | "
                         f"{reads['output_spread']:.2%} | {r['log_prior_range']:.3f} |")
    return lines


def write(rows: Rows):
    lines = ["# The mode prior on Bandai: walks and turns", "",
             "Regenerate: `OMP_NUM_THREADS=1 python benchmarks/mode_prior.py` (`--report-only` rewrites this file "
             "from benchmarks/results/mode_prior.json).", "",
             "Zoo models with K modes trained on the Bandai walks, scored on every scene of their own test split "
             "(held-out clips). Per motion: the primary's ADE (m) by the most likely mode and by the best of the K "
             "modes, the prior's mean top probability and how often it ranks the best mode first. The turns come "
             "at a set distance from the start, left or right.", ""]
    (HERE / f"{TABLE}.md").write_text("\n".join(lines + report(rows, table)) + "\n")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default=",".join(MODELS), help="zoo names, comma-separated")
    parser.add_argument("--report-only", action="store_true", help="rewrite the report from the stored rows")
    args = parser.parse_args(argv)
    rows = Rows(TABLE)
    if not args.report_only:
        if not DATA.is_dir():
            sys.exit(f"mode_prior: {DATA} is absent (the Bandai clips, ../shared/data)")
        for name in args.models.split(","):
            rows.add(name, measure(name))
            write(rows)
    write(rows)


if __name__ == "__main__":
    main()
