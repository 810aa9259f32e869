"""Selecting one object in the 2-D view: what was clicked (a predicted instance or a gt object), its
counterpart (``instr.eval.fates``), the sentence a researcher reads and the outlines that mark both.

A selection is kept as a *target*, ("prediction", query id) or ("object", gt id), not as pixels or
instance numbers: it survives a new threshold or decoder layer (the instance numbers change, the query
and the gt id do not) and is resolved again on every redraw.

Pure numpy/OpenCV: the app draws the result, the tests check it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from instr.read.postprocess import Instances

PREDICTION, OBJECT = "prediction", "object"
RIM, LINE = (0, 0, 0), (255, 255, 255)  # the highlight: a white line on a black rim, unlike every fill colour
DIM = 0.45  # what is not selected keeps this much of its brightness


@dataclass(frozen=True)
class Selection:
    """The resolved selection: instance ids k (the instance list's #k) and gt ids to outline, the
    query whose attention goes with it (None: none), and one markdown line that says what it is."""

    predictions: tuple[int, ...]
    objects: tuple[int, ...]
    query: int | None
    text: str


def pick(inst: Instances, gt: np.ndarray | None, col: float, row: float) -> tuple[str, int] | None:
    """The target under image pixel (col, row): the predicted instance there, else the gt object there,
    else None (background)."""
    h, w = inst.instances.shape
    r, c = int(round(row)), int(round(col))
    if not (0 <= r < h and 0 <= c < w):
        return None
    k = int(inst.instances[r, c])
    if k > 0:
        return PREDICTION, int(inst.query_ids[k - 1])
    if gt is not None and gt.shape == (h, w) and int(gt[r, c]) > 0:
        return OBJECT, int(gt[r, c])
    return None


def best_query(logits: np.ndarray, scores: np.ndarray, mask: np.ndarray) -> tuple[int, float, float]:
    """The query whose own mask (logit >= 0 at the network resolution, every query, shown or not) best
    fits ``mask``: (query, IoU, score). It says whether a missed object is a scoring miss (a query
    segments it well but scores under the threshold) or a mask miss (no query outlines it).
    logits: (Q, h, w); scores: (Q,); mask: (H, W) bool at the frame's size."""
    q, h, w = logits.shape
    small = cv2.resize(mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool).ravel()
    fg = (logits >= 0).reshape(q, -1)
    inter = (fg & small).sum(1)
    union = fg.sum(1) + small.sum() - inter
    iou = inter / np.maximum(union, 1)
    best = int(np.argmax(iou))
    return best, float(iou[best]), float(scores[best])


def _k_list(ks) -> str:
    return ", ".join(f"#{k}" for k in ks)


def resolve(target: tuple[str, int], inst: Instances, fates: dict | None, threshold: float,
            candidate=None) -> Selection | None:
    """The selection for ``target`` on this read. fates: ``object_fates`` of these instances (None
    without gt). candidate: a callable gt id -> ``best_query``'s answer, asked for an object no shown
    instance answers. None when the target is not in the frame (a gt id it does not have)."""
    kind, ident = target
    k_of_q = {int(q): k + 1 for k, q in enumerate(inst.query_ids)}
    preds = {p["id"]: p for p in fates["predictions"]} if fates else {}
    objs = {o["id"]: o for o in fates["objects"]} if fates else {}
    if kind == PREDICTION:
        k = k_of_q.get(ident)
        if k is None:
            return Selection((), (), ident, f"query {ident} has no mask at this threshold ({threshold:.2f}) and "
                                            "layer")
        head = f"#{k} (query {ident}, score {float(inst.scores[k - 1]):.2f})"
        p = preds.get(k)
        if p is None:
            return Selection((k,), (), ident, head)
        objects, ks = set(p["covers"]), {k}
        if p["object"] is not None:
            objects.add(p["object"])
        for g in objects:  # a split piece comes with its siblings
            if objs[g]["fate"] == "split":
                ks |= set(objs[g]["parts"])
        fate, g = p["fate"], p["object"]
        if fate == "matched":
            text = f"{head}: **matched** to gt {g}, IoU {p['iou']:.2f}"
        elif fate == "merge":
            text = f"{head}: **merge** of gt {', '.join(map(str, sorted(p['covers'])))}"
        elif fate == "duplicate":
            text = f"{head}: **duplicate** on gt {g} (found by #{objs[g]['prediction']})"
        elif fate == "part":
            o = objs[g]
            text = f"{head}: **part** of gt {g}, which is {o['fate']}" + (
                f" into {_k_list(sorted(o['parts']))}" if o["fate"] == "split" else "")
        else:
            text = f"{head}: **false**: on no labelled object"
        return Selection(tuple(sorted(ks)), tuple(sorted(objects)), ident, text)
    o = objs.get(ident)
    if o is None:
        return None
    fate, p = o["fate"], o["prediction"]
    ks = set(o["parts"]) | ({p} if p is not None else set())
    objects = {ident}
    head = f"gt {ident} ({o['pixels']} px)"
    q_of = {k + 1: int(q) for k, q in enumerate(inst.query_ids)}
    query = q_of.get(p) if p is not None else (q_of.get(min(ks)) if ks else None)
    if fate == "found":
        text = f"{head}: **found** by #{p} (query {query}), IoU {o['iou']:.2f}"
    elif fate == "merged":
        objects |= set(preds[p]["covers"])
        others = sorted(objects - {ident})
        text = f"{head}: **merged** into #{p} (query {query})" + (
            f" with gt {', '.join(map(str, others))}" if others else "")
    elif fate == "split":
        text = f"{head}: **split** into {_k_list(sorted(o['parts']))}"
    elif fate == "partial":
        text = f"{head}: **partial**" + (f": #{p} (query {query}) holds IoU {o['iou']:.2f}" if p else "")
    else:
        text = f"{head}: **missed**"
    if fate in ("missed", "partial") and candidate is not None:
        bq, biou, bscore = candidate(ident)
        why = ("a scoring miss: its mask is there, its score is under the threshold" if biou >= 0.5 and
               bscore < threshold else "no query outlines it" if biou < 0.5 else "its pixels go to other instances")
        text += (f"; the query that outlines it best is {bq} (IoU {biou:.2f} at the network's resolution, "
                 f"score {bscore:.2f} against the threshold {threshold:.2f}): {why}")
        if query is None:
            query = bq
    return Selection(tuple(sorted(ks)), tuple(sorted(objects)), query, text)


def _edge(mask: np.ndarray, width: int) -> np.ndarray:
    m = mask.astype(np.uint8)
    return mask & ~cv2.erode(m, np.ones((2 * width + 1,) * 2, np.uint8)).astype(bool)


def highlight(image: np.ndarray, masks: list[np.ndarray], dashed: list[np.ndarray] | None = None) -> np.ndarray:
    """``image`` with everything outside the masks dimmed and each mask outlined: a white line on a
    black rim (solid for predicted instances in ``masks``, dashed for gt objects in ``dashed``), so
    the selection reads on any fill colour. masks: (H, W) bool at the image's size."""
    dashed = dashed or []
    every = masks + dashed
    if not every:
        return image
    keep = np.logical_or.reduce(every)
    out = image.astype(np.float32)
    out[~keep] *= DIM
    w = max(1, round(image.shape[1] / 320))
    rows, cols = np.indices(image.shape[:2])
    dash = ((rows + cols) // (6 * w)) % 2 == 0
    for m, is_dashed in [(m, False) for m in masks] + [(m, True) for m in dashed]:
        rim, line = _edge(m, 2 * w), _edge(m, w)
        if is_dashed:
            rim, line = rim & dash, line & dash
        out[rim] = RIM
        out[line] = LINE
    return out.astype(np.uint8)


def current(bundle, gt: np.ndarray | None, target, threshold: float, layer) -> Selection | None:
    """``target`` resolved on this read (``selection.resolve``), or None without one."""
    if bundle is None or target is None:
        return None
    inst = bundle.instances(threshold, layer)
    fates = bundle.fates(gt, threshold, layer) if gt is not None else None
    fit = (lambda g: bundle.query_fit(gt == g, layer)) if gt is not None else None
    return resolve(target, inst, fates, threshold, fit)


def outlined(sel: Selection | None, panels: dict[str, np.ndarray], inst_ids: np.ndarray,
             gt: np.ndarray | None, names=("left", "attention", "disparity")) -> None:
    """Mark ``sel`` on the named panels in place of what they show (the predictions solid, the gt
    objects dashed)."""
    if sel is None or not (sel.predictions or sel.objects):
        return
    preds = [inst_ids == k for k in sel.predictions]
    objs = [gt == g for g in sel.objects] if gt is not None else []
    for name in names:
        img = panels.get(name)
        if img is not None and img.shape[:2] == inst_ids.shape:
            panels[name] = highlight(img, preds, objs)


def choices(inst: Instances, fates: dict | None) -> dict[str, tuple[str, int]]:
    """The "Select" dropdown's entries, label -> target: the gt objects, errors first (a missed object
    has no pixels to click on the predictions), then every shown instance."""
    out: dict[str, tuple[str, int]] = {}
    if fates:
        order = {f: i for i, f in enumerate(("missed", "merged", "split", "partial", "found"))}
        for o in sorted(fates["objects"], key=lambda o: (order[o["fate"]], o["id"])):
            out[f"gt {o['id']}: {o['fate']}"] = (OBJECT, int(o["id"]))
    fate_of = {p["id"]: p["fate"] for p in fates["predictions"]} if fates else {}
    for k, q in enumerate(inst.query_ids, start=1):
        out[f"#{k} (query {int(q)})" + (f": {fate_of[k]}" if k in fate_of else "")] = (PREDICTION, int(q))
    return out
