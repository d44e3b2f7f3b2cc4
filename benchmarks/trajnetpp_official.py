"""Score Trajnet++ prediction files as the official evaluator does, with Trajnet++'s own tools.

The official evaluator (trajnetplusplusbaselines evaluator/trajnet_evaluator.py) is not on the
package index. ``score_file`` sums, over the scenes of one ground-truth file, what its ``aggregate``
sums, through trajnetplusplustools' Reader, average_l2, final_l2, collision and topk (a dev
requirement: `pip install -r requirements-dev.txt`); ``score_folder`` pools every file of a folder.
tests/test_trajnetpp_evaluator.py checks these sums against our metrics; benchmarks/trajnetpp_real.py
fills its "official evaluator" column with them.
"""

from __future__ import annotations

from pathlib import Path

SUMS = ("ade", "fde", "col_i", "col_ii", "topk_ade", "topk_fde")


def tools():
    import trajnetplusplustools

    return trajnetplusplustools


def score_file(gt_path, pred_path, obs: int = 9, pred: int = 12) -> dict:
    """{"n": scenes, each of SUMS summed over them, "col_i_ok": whether the evaluator would give Col-I
    (it reports -1 when a neighbour seen while observed is not predicted)}."""
    t = tools()
    reader_gt = t.Reader(str(gt_path), scene_type="paths")
    ids = list(reader_gt.scenes_by_id)
    scenes_gt = [s for _, s in reader_gt.scenes()]
    scenes_pred = [s for _, s in t.Reader(str(pred_path), scene_type="paths").scenes()]
    modes = max(row.prediction_number for row in scenes_pred[0][0]) + 1
    out = {"n": 0, **{k: 0.0 for k in SUMS}, "col_i_ok": True}
    for sid, gt, pr in zip(ids, scenes_gt, scenes_pred):
        primary_all = [row for row in pr[0] if row.scene_id == sid]
        neigh_all = [p for p in ([row for row in p if row.scene_id == sid] for p in pr[1:]) if p]
        primary = [row for row in primary_all if row.prediction_number == 0]
        neigh = [[row for row in p if row.prediction_number == 0] for p in neigh_all]
        if [row.frame for row in gt[0]][-pred:] != [row.frame for row in primary]:
            raise ValueError(f"{pred_path}: scene {sid}: the predicted frames are not the ground truth's")
        out["n"] += 1
        out["ade"] += t.metrics.average_l2(gt[0], primary, n_predictions=pred)
        out["fde"] += t.metrics.final_l2(gt[0], primary)
        first_predicted = gt[0][obs].frame
        gt = [p for p in gt if p[0].frame < first_predicted]
        out["col_ii"] += any(t.metrics.collision(primary, p, n_predictions=pred) for p in gt[1:])
        if len(gt) - 1 != len(neigh):
            out["col_i_ok"] = False
        out["col_i"] += any(t.metrics.collision(primary, p, n_predictions=pred) for p in neigh)
        if modes >= 3:
            a, f = t.metrics.topk(primary_all, gt[0], n_predictions=pred)
            out["topk_ade"] += a
            out["topk_fde"] += f
    return out


def score_folder(gt_dir, pred_dir, obs: int = 9, pred: int = 12) -> dict:
    """The means over every scene of the prediction files in ``pred_dir`` (each scored against its
    namesake in ``gt_dir``): {"scenes", "ade", "fde", "col_i" (None where the evaluator gives -1),
    "col_ii", and "topk_ade"/"topk_fde" where there are 3 modes or more}."""
    total = {"n": 0, **{k: 0.0 for k in SUMS}, "col_i_ok": True}
    for path in sorted(Path(pred_dir).glob("*.ndjson")):
        one = score_file(Path(gt_dir) / path.name, path, obs, pred)
        total = {k: (total[k] and v) if k == "col_i_ok" else total[k] + v for k, v in one.items()}
    n = total["n"]
    if not n:
        raise ValueError(f"{pred_dir}: no predicted scenes")
    out = {"scenes": n, **{k: float(total[k]) / n for k in ("ade", "fde", "col_ii")},
           "col_i": float(total["col_i"]) / n if total["col_i_ok"] else None}
    if total["topk_ade"]:
        out.update(topk_ade=float(total["topk_ade"]) / n, topk_fde=float(total["topk_fde"]) / n)
    return out
