"""How well a K-mode model's prior picks its modes on Bandai's walks and turns → benchmarks/mode_prior.md.

    OMP_NUM_THREADS=1 python benchmarks/mode_prior.py [--models autobots-3d-bandai,NAME=FOLDER,...] [--report-only]

Each model with K > 1 modes trained on ../shared/data/bandai-motion-2-train (a zoo name, or NAME=FOLDER
for a trained model's folder or checkpoint, e.g. a pose_gain row's run) predicts every scene of its own
test split. Per motion (the clips are named for it: walk, walk-turn-left,
walk-turn-right): the primary's ADE by the most likely mode, by the prior-weighted mean of the K
modes (one trajectory that weighs the hypotheses instead of committing to one) and by the best of
the K, the prior's
mean top probability (uniform: 1/K), how often it ranks the best mode first (chance: 1/K), and
the mode most often the best, with how often it is and the prior's mean probability of it. A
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
import math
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


def model_source(spec: str) -> tuple[str, str]:
    """``NAME=FOLDER`` -> (NAME, FOLDER); a zoo name -> (name, ``zoo:name``)."""
    name, _, folder = spec.partition("=")
    return (name, folder) if folder else (name, f"zoo:{name}")


def measure(source: str) -> dict:
    from socialpose_core.engine.run import load_data
    from socialpose_core.engine.trainer import split_scenes
    from socialpose_core.predictor import Predictor

    predictor = Predictor.from_checkpoint(source)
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
        expected = np.einsum("k,ktd->td", pred.probs[0], pred.traj[0])  # the prior-weighted mean of the modes
        mean_ade = np.linalg.norm(expected - truth, axis=-1).mean()
        first = int(np.argmax(pred.probs[0]))
        log_prior = np.log(np.clip(pred.probs[0], 1e-12, None))
        ranges.append(float(log_prior.max() - log_prior.min()))
        per_motion.setdefault(motion_of(str(scene.meta.scene_id)), []).append(
            (ade[first], ade.min(), float(pred.probs[0].max()), float(ade.argmin() == first), int(ade.argmin()),
             mean_ade, *pred.probs[0]))
    out = {"source": source, "prior": predictor.config.backbone_config.get("prior", "reference"),
           "modes": predictor.num_modes, "pose": predictor.pose, "test_scenes": len(scenes), "motions": {},
           "prior_reads": reads.summary(), "log_prior_range": float(np.mean(ranges))}
    for motion, values in per_motion.items():
        a = np.asarray(values)
        best = np.bincount(a[:, 4].astype(int), minlength=predictor.num_modes) / len(a)  # each mode's share as the best
        out["motions"][motion] = {"scenes": len(a), "ade": a[:, 0].mean(), "best_of_k_ade": a[:, 1].mean(),
                                  "top_probability": a[:, 2].mean(), "best_ranked_first": a[:, 3].mean(),
                                  "best_share": best.tolist(), "prior_mean_ade": a[:, 5].mean(),
                                  "mean_prior": a[:, 6:].mean(0).tolist()}
    return out


class PriorReads:
    """A hook on the mode attention: the encoded steps it reads, how its K queries weight them, and
    the K outputs it gives."""

    NAMES = ("step_deviation", "step_norm", "output_spread", "output_norm", "entropy", "score_range", "rows")

    def __init__(self, attention):
        self.sums = dict.fromkeys(self.NAMES, 0.0)
        self.steps = 0
        self.handle = attention.register_forward_hook(self.hook)

    def hook(self, module, args, out):
        import torch

        queries, memory, allowed = args[0], args[1], args[2][:, 0]  # [P, K, d], [P, T, d], [P, T]
        w = allowed[..., None].float()
        n = w.sum((1, 2)).clamp_min(1.0)
        mean = (memory * w).sum(1, keepdim=True) / n[:, None, None]
        h, d = module.heads, memory.shape[-1]
        q = module.q(queries).unflatten(-1, (h, d // h))  # [P, K, H, dh]
        k = module.kv(memory)[..., :d].unflatten(-1, (h, d // h))  # [P, T, H, dh]
        scores = torch.einsum("pkhd,pthd->pkht", q, k) / math.sqrt(d // h)
        hidden = ~allowed[:, None, None]
        scores = scores.masked_fill(hidden, -math.inf)
        weights = scores.softmax(-1)
        entropy = -(weights * weights.clamp_min(1e-12).log()).sum(-1)  # [P, K, H]
        score_range = scores.amax(-1) - scores.masked_fill(hidden, math.inf).amin(-1)
        values = {
            "step_deviation": ((memory - mean).norm(dim=-1) * w[..., 0]).sum(1).div(n).sum(),
            "step_norm": (memory.norm(dim=-1) * w[..., 0]).sum(1).div(n).sum(),
            "output_spread": (out - out.mean(1, keepdim=True)).norm(dim=-1).mean(1).sum(),
            "output_norm": out.norm(dim=-1).mean(1).sum(),
            "entropy": entropy.mean((1, 2)).sum(),
            "score_range": score_range.mean((1, 2)).sum(),
            "rows": memory.shape[0],
        }
        for name, value in values.items():
            self.sums[name] += float(value)
        self.steps = memory.shape[1]

    def close(self):
        self.handle.remove()

    def summary(self) -> dict:
        s = self.sums
        return {"encoded_steps": self.steps, "step_deviation": s["step_deviation"] / s["step_norm"],
                "output_spread": s["output_spread"] / s["output_norm"], "attention_entropy": s["entropy"] / s["rows"],
                "score_range": s["score_range"] / s["rows"]}


def often(motion: dict) -> str:
    """The mode that is most often the best on this motion, its share of the scenes and its mean prior."""
    if "best_share" not in motion:
        return "–"
    k = int(np.argmax(motion["best_share"]))
    return f"mode {k}: {motion['best_share'][k]:.0%}, prior {motion['mean_prior'][k]:.2f}"


def mean_ade(motion: dict) -> str:
    return f"{motion['prior_mean_ade']:.3f}" if "prior_mean_ade" in motion else "–"  # rows from before the column


def table(rows: dict) -> list[str]:
    lines = ["| model | modes | motion | scenes | ADE (most likely) | ADE (prior-weighted mean of the modes) | "
             "best of K ADE | prior's top probability | best mode ranked first | the mode most often best: its "
             "share, its mean prior |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in sorted(rows.items()):
        chance = 1 / r["modes"]
        for motion in sorted(r["motions"], key=lambda m: MOTIONS.index(m) if m in MOTIONS else 99):
            m = r["motions"][motion]
            lines.append(f"| {name} | {r['modes']} | {motion} | {m['scenes']} | {m['ade']:.3f} | {mean_ade(m)} "
                         f"| {m['best_of_k_ade']:.3f} | {m['top_probability']:.2f} (uniform {chance:.2f}) | {m['best_ranked_first']:.0%} "
                         f"(chance {chance:.0%}) | {often(m)} |")
    lines += ["", "What the prior reads (every test scene): its K queries attend over the walker's encoded observed "
              "steps; the steps' distance from their mean and the K attention outputs' distance from theirs, "
              "relative to their norms; the entropy of each query's attention over the steps (nats, mean over "
              "queries and heads; uniform over T steps: ln T) and the range of its scores over the steps; the K "
              "log priors' range (the most likely mode's log probability less the least likely's, mean over "
              "scenes).", "",
              "| model | encoded steps | steps' deviation from their mean | K outputs' spread | attention entropy "
              "(uniform) | score range over the steps | log prior range (nats) |",
              "|---|---|---|---|---|---|---|"]
    for name, r in sorted(rows.items()):
        reads = r.get("prior_reads")
        if reads and "attention_entropy" in reads:  # rows measured before these columns: rerun
            lines.append(f"| {name} | {reads['encoded_steps']} | {reads['step_deviation']:.1%} | "
                         f"{reads['output_spread']:.2%} | {reads['attention_entropy']:.3f} "
                         f"({math.log(reads['encoded_steps']):.3f}) | {reads['score_range']:.2f} | "
                         f"{r['log_prior_range']:.3f} |")
    return lines


def source_of(name: str, row: dict) -> str:
    """Where a row's model came from (rows from before sources were recorded: the zoo)."""
    return row.get("source", f"zoo:{name}")


def models_option(rows: Rows) -> str:
    """The ``--models`` that measures the stored rows again (none where they are the default)."""
    specs = [name if source_of(name, r) == f"zoo:{name}" else f"{name}={r['source']}"
             for name, r in sorted(rows.current().items())]
    return "" if sorted(specs) == sorted(MODELS) else f" --models {','.join(specs)}"


def write(rows: Rows):
    lines = ["# The mode prior on Bandai: walks and turns", "",
             f"Regenerate: `OMP_NUM_THREADS=1 python benchmarks/mode_prior.py{models_option(rows)}` (`--report-only` "
             "rewrites this file from benchmarks/results/mode_prior.json).", "",
             "Models with K modes trained on the Bandai walks (listed below), scored on every scene of their own "
             "test split (held-out clips). Per motion: the primary's ADE (m) by the most likely mode, by the "
             "prior-weighted mean of the K modes (one trajectory: the point estimate of least expected squared "
             "error under the model's own distribution) and by the best of the K modes, the prior's mean top "
             "probability and how often it ranks the best mode first. The turns come at a set distance from the "
             "start, left or right.", ""]
    lines += ["Models (the zoo's, or a trained folder's; prior: AutoBotsConfig.prior, where \"steps\" adds an MLP "
              "over the encoded steps to the attention, so its log prior range holds both and the attention columns "
              "the attention alone):", ""]
    lines += [f"- {name}: `{source_of(name, r)}`, prior {r.get('prior', 'reference')}"
              for name, r in sorted(rows.current().items())] + [""]
    (HERE / f"{TABLE}.md").write_text("\n".join(lines + report(rows, table)) + "\n")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default=",".join(MODELS),
                        help="zoo names or NAME=FOLDER (a trained model's folder or checkpoint), comma-separated")
    parser.add_argument("--report-only", action="store_true", help="rewrite the report from the stored rows")
    args = parser.parse_args(argv)
    rows = Rows(TABLE)
    if not args.report_only:
        if not DATA.is_dir():
            sys.exit(f"mode_prior: {DATA} is absent (the Bandai clips, ../shared/data)")
        for name, source in map(model_source, args.models.split(",")):
            rows.add(name, measure(source))
            write(rows)
    write(rows)


if __name__ == "__main__":
    main()
