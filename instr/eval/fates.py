"""Every object's fate and every prediction's: which gt object each predicted instance answers, and
what kind of error each one that does not is.

The taxonomy follows the spirit of TIDE (Bolya et al., ECCV 2020: one named error type per miss or
false detection, by fixed overlap thresholds) for class-free instance masks. Predictions are matched
to gt objects as the STIOS protocol matches them (Hungarian matching on dice); a match counts at IoU
>= 0.5 (then it is one-to-one, as instances do not overlap). "On" an object means at least half of
a prediction's pixels lie on it; "covers" means at least half of the object's pixels lie under it.

gt objects (each gets exactly one):

| fate | rule, first that applies |
|---|---|
| found | matched to a prediction at IoU >= 0.5 |
| merged | a prediction covers it and covers another gt object too |
| split | two or more predictions are on it and together cover it |
| partial | a prediction is on it or overlaps it at IoU >= 0.1, but none of the above |
| missed | nothing of the above: no prediction answers it |

predictions (each gets exactly one):

| fate | rule, first that applies |
|---|---|
| merge | covers two or more gt objects |
| matched | the match of a found object |
| duplicate | on a found object it is not the match of |
| part | on an object that is not found (a split piece, or the part found of a partial object) |
| false | on no object: most of its pixels are background or unlabelled |

Pure numpy/scipy: ``instr eval`` writes the result per frame, the app shows it.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

OBJECT_FATES = ("found", "merged", "split", "partial", "missed")
PREDICTION_FATES = ("merge", "matched", "duplicate", "part", "false")
MATCH_IOU = 0.5  # a match counts from this IoU (TIDE's foreground threshold)
PARTIAL_IOU = 0.1  # TIDE's background threshold: below it an overlap is no answer
HALF = 0.5  # "on" and "covers"


def _ids(labels: np.ndarray) -> np.ndarray:
    return np.array([int(i) for i in np.unique(labels) if i > 0], np.int64)


def object_fates(instances: np.ndarray, gt: np.ndarray, scores: np.ndarray | None = None) -> dict:
    """Fates of the gt objects and predicted instances of one frame.

    instances: (H, W) int, 0 = background, k = predicted instance k (``Instances.instances``); resized
    to the gt's size with nearest neighbour when it differs. gt: (H, W) int ids, 0 = background.
    scores: (K,) the score of instance k at index k - 1, or None.

    Returns {"objects": [...], "predictions": [...], "counts": {"objects": {fate: n}, "predictions":
    {fate: n}}}; an object row: id, pixels, fate, prediction (its match or best partner, or None), iou,
    parts (the predictions on it); a prediction row: id, score, pixels, fate, object (its match or the
    object it is on, or None), iou, covers (the objects it covers).
    """
    if instances.shape != gt.shape:
        instances = cv2.resize(instances.astype(np.uint8), gt.shape[::-1], interpolation=cv2.INTER_NEAREST)
    pids, gids = _ids(instances), _ids(gt)
    # the overlap table: inter[i, j] = pixels of prediction i on object j
    inter = np.zeros((len(pids), len(gids)), np.int64)
    if len(pids) and len(gids):
        pidx = np.searchsorted(pids, instances[(instances > 0) & (gt > 0)])
        gidx = np.searchsorted(gids, gt[(instances > 0) & (gt > 0)])
        np.add.at(inter, (pidx, gidx), 1)
    psize = np.array([(instances == p).sum() for p in pids], np.int64)
    gsize = np.array([(gt == g).sum() for g in gids], np.int64)
    union = psize[:, None] + gsize[None, :] - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    on = inter >= HALF * psize[:, None]  # on[i, j]: prediction i lies mostly on object j
    covers = inter >= HALF * gsize[None, :]  # covers[i, j]: prediction i holds most of object j
    match_p = np.full(len(pids), -1)
    match_g = np.full(len(gids), -1)
    partner = np.full(len(gids), -1)  # the Hungarian partner of each object, counted or not
    if len(pids) and len(gids):
        dice = 2 * inter / (psize[:, None] + gsize[None, :])
        pi, gi = linear_sum_assignment(-dice)
        for i, j in zip(pi, gi):
            if inter[i, j] > 0:
                partner[j] = i
            if iou[i, j] >= MATCH_IOU:
                match_p[i], match_g[j] = j, i

    objects = []
    for j, g in enumerate(gids):
        parts = [i for i in range(len(pids)) if on[i, j]]
        merger = [i for i in range(len(pids)) if covers[i, j] and covers[i].sum() >= 2]
        if match_g[j] >= 0:
            fate = "found"
        elif merger:
            fate = "merged"
        elif len(parts) >= 2 and inter[parts, j].sum() >= HALF * gsize[j]:
            fate = "split"
        elif parts or (len(pids) and iou[:, j].max() >= PARTIAL_IOU):
            fate = "partial"
        else:
            fate = "missed"
        best = match_g[j] if match_g[j] >= 0 else (merger[0] if merger else partner[j])
        if best < 0 and len(pids) and iou[:, j].max() > 0:
            best = int(iou[:, j].argmax())
        objects.append({"id": int(g), "pixels": int(gsize[j]), "fate": fate,
                        "prediction": int(pids[best]) if best >= 0 else None,
                        "iou": float(iou[best, j]) if best >= 0 else 0.0,
                        "parts": [int(pids[i]) for i in parts]})

    found = {j for j, o in enumerate(objects) if o["fate"] == "found"}
    predictions = []
    for i, p in enumerate(pids):
        mostly = np.flatnonzero(on[i])  # at most one object holds half of a prediction
        j = int(match_p[i]) if match_p[i] >= 0 else (int(mostly[0]) if len(mostly) else -1)
        if covers[i].sum() >= 2:
            fate, j = "merge", (j if j >= 0 else int(inter[i].argmax()))
        elif match_p[i] >= 0:
            fate = "matched"
        elif j >= 0:
            fate = "duplicate" if j in found else "part"
        else:
            fate = "false"
        predictions.append({"id": int(p), "pixels": int(psize[i]), "fate": fate,
                            "score": float(scores[p - 1]) if scores is not None and p - 1 < len(scores) else None,
                            "object": int(gids[j]) if j >= 0 else None, "iou": float(iou[i, j]) if j >= 0 else 0.0,
                            "covers": [int(gids[k]) for k in np.flatnonzero(covers[i])]})
    counts = {"objects": {f: sum(o["fate"] == f for o in objects) for f in OBJECT_FATES},
              "predictions": {f: sum(p["fate"] == f for p in predictions) for f in PREDICTION_FATES}}
    return {"objects": objects, "predictions": predictions, "counts": counts}


def total_counts(frames: list[dict]) -> dict:
    """The fate counts of many frames (each an ``object_fates`` result, or a frame row holding one
    under "fates") summed per class."""
    out = {"objects": dict.fromkeys(OBJECT_FATES, 0), "predictions": dict.fromkeys(PREDICTION_FATES, 0)}
    for f in frames:
        counts = (f.get("fates") or f)["counts"] if ("fates" in f or "counts" in f) else None
        if counts is None:
            continue
        for side in out:
            for k, v in counts[side].items():
                out[side][k] += v
    return out


def describe_counts(counts: dict) -> str:
    """One line: 'objects: found 40, merged 3, ...; predictions: matched 40, ...' (classes with none left out)."""
    def part(side: str) -> str:
        items = [f"{k} {v}" for k, v in counts[side].items() if v]
        return ", ".join(items) if items else "none"

    return f"objects: {part('objects')}; predictions: {part('predictions')}"
