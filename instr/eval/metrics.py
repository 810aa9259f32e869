"""Evaluation metrics: the published STIOS protocol, Xie et al.'s overlap/boundary P/R/F, disparity error.

All functions are pure numpy/scipy on one image; aggregation lives in evaluate.py.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment


def gt_masks(gt: np.ndarray) -> np.ndarray:
    """(H, W) ids -> (T, H, W) bool, one channel per present non-zero id (ascending)."""
    ids = np.unique(gt)
    ids = ids[ids > 0]
    return gt[None] == ids[:, None, None]


def stios_scores(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """The published per-image protocol on binary query masks.

    pred: (Q, H, W) bool (sigmoid >= 0.5 per query, overlaps allowed); gt: (H, W) ids.
    Hungarian matching on dice, TP/FP/FN pooled over matched pairs, queries matched to nothing
    count all their pixels as FP. Returns iou, f1, precision, recall (fractions, not percent).
    """
    q = pred.shape[0]  # may be 0: nothing predicted
    pred = pred.reshape(q, gt.size).astype(bool, copy=False)
    labels = np.ascontiguousarray(gt, dtype=np.intp).ravel()
    m = int(labels.max()) + 1 if labels.size else 1
    counts = np.bincount(labels, minlength=m)
    objs = np.nonzero(counts[1:])[0] + 1  # the present non-zero ids, ascending (as gt_masks)
    area = pred.sum(1).astype(np.float64)
    tp = fp = fn = 0.0
    matched = np.zeros(q, bool)
    if len(objs):
        # each query's overlap with every gt object: one bincount of the ids under its mask
        inter = np.zeros((max(q, len(objs)), len(objs)))  # more objects than queries: empty masks pad
        for i in range(q):
            inter[i] = np.bincount(labels[pred[i]], minlength=m)[objs]
        sizes = np.concatenate([area, np.zeros(len(inter) - q)])
        tsum = counts[objs].astype(np.float64)
        denom = sizes[:, None] + tsum[None]
        cost = -2 * inter / np.where(denom == 0, 1e-10, denom)
        qi, ti = linear_sum_assignment(cost)
        qi, ti = qi[qi < q], ti[qi < q]  # a padding mask adds nothing
        matched[qi] = True
        tp = float(inter[qi, ti].sum())
        fp = float(area[qi].sum() - tp)
        fn = float(tsum.sum() - tp)
    fp += float(area[~matched].sum())
    iou = tp / (tp + fp + fn + 1e-10)
    p = tp / (tp + fp + 1e-10)
    r = tp / (tp + fn + 1e-10)
    return {"iou": iou, "f1": 2 * p * r / (p + r + 1e-10), "precision": p, "recall": r}


def _boundary(mask: np.ndarray) -> np.ndarray:
    m = mask.astype(np.uint8)
    return (m - cv2.erode(m, np.ones((3, 3), np.uint8))).astype(bool)


def _boundary_fscore(pred: np.ndarray, gt: np.ndarray, tol: int) -> tuple[float, float]:
    """Boundary precision and recall with a pixel tolerance (dilated boundary matching)."""
    bp, bg = _boundary(pred), _boundary(gt)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * tol + 1, 2 * tol + 1))
    bg_d = cv2.dilate(bg.astype(np.uint8), k).astype(bool)
    bp_d = cv2.dilate(bp.astype(np.uint8), k).astype(bool)
    prec = (bp & bg_d).sum() / max(bp.sum(), 1)
    rec = (bg & bp_d).sum() / max(bg.sum(), 1)
    return float(prec), float(rec)


def _f(p: float, r: float) -> float:
    return 2 * p * r / (p + r) if p + r > 0 else 0.0


def xie_scores(instances: np.ndarray, gt: np.ndarray, boundary_tol: int | None = None) -> dict[str, float]:
    """Unseen-object metrics of Xie et al. (UOIS, used on OCID/OSD): overlap and boundary P/R/F.

    instances, gt: (H, W) ids (exclusive masks). Predictions are matched to gt by Hungarian on F;
    P = sum_i |c_i ∩ g(c_i)| / sum_i |c_i|, R = sum_j |g_j ∩ c(g_j)| / sum_j |g_j| (overlap), and
    the same with boundary pixels (tolerance ~ image diagonal / 400 by default). Also the fraction
    of gt objects segmented with overlap F >= 0.75.
    """
    pm = gt_masks(instances)
    tm = gt_masks(gt)
    tol = boundary_tol or max(1, int(round(np.hypot(*gt.shape) / 400)))
    out = {"overlap_p": 0.0, "overlap_r": 0.0, "overlap_f": 0.0, "boundary_p": 0.0, "boundary_r": 0.0,
           "boundary_f": 0.0, "obj_f75": 0.0}
    if len(pm) == 0 or len(tm) == 0:
        if len(pm) == 0 and len(tm) == 0:
            out.update({k: 1.0 for k in out})
        return out
    inter = np.einsum("phw,thw->pt", pm.astype(np.float32), tm.astype(np.float32))
    ap, at = pm.sum((1, 2)).astype(np.float64), tm.sum((1, 2)).astype(np.float64)
    prec = inter / ap[:, None]
    rec = inter / at[None]
    fmat = np.where(prec + rec > 0, 2 * prec * rec / np.maximum(prec + rec, 1e-12), 0)
    pi, ti = linear_sum_assignment(-fmat)
    out["overlap_p"] = float(inter[pi, ti].sum() / ap.sum())
    out["overlap_r"] = float(inter[pi, ti].sum() / at.sum())
    out["overlap_f"] = _f(out["overlap_p"], out["overlap_r"])
    bp_num = bp_den = br_num = br_den = 0.0
    for p, t in zip(pi, ti):
        bpr, brr = _boundary_fscore(pm[p], tm[t], tol)
        np_, nt = _boundary(pm[p]).sum(), _boundary(tm[t]).sum()
        bp_num, bp_den = bp_num + bpr * np_, bp_den + np_
        br_num, br_den = br_num + brr * nt, br_den + nt
    bp_den += sum(_boundary(pm[p]).sum() for p in set(range(len(pm))) - set(pi.tolist()))
    br_den += sum(_boundary(tm[t]).sum() for t in set(range(len(tm))) - set(ti.tolist()))
    out["boundary_p"] = float(bp_num / max(bp_den, 1))
    out["boundary_r"] = float(br_num / max(br_den, 1))
    out["boundary_f"] = _f(out["boundary_p"], out["boundary_r"])
    out["obj_f75"] = float((fmat[pi, ti] >= 0.75).sum() / len(tm))
    return out


def disparity_errors(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """End-point error and >3 px rate over ``mask`` pixels with valid (> 0) gt disparity."""
    valid = mask & (gt > 0) & np.isfinite(pred)
    if not valid.any():
        return {"epe": float("nan"), "bad3": float("nan"), "pixels": 0}
    err = np.abs(pred[valid] - gt[valid])
    return {"epe": float(err.mean()), "bad3": float((err > 3).mean()), "pixels": int(valid.sum())}


def false_instances(instances: np.ndarray, gt: np.ndarray) -> int:
    """Predicted instances (ids > 0 of ``instances``) that are not an object: less than half of
    their pixels lie on any single gt object (background, or smeared over several objects)."""
    if instances.shape != gt.shape:
        instances = cv2.resize(instances, gt.shape[::-1], interpolation=cv2.INTER_NEAREST)
    false = 0
    for k in np.unique(instances[instances > 0]):
        on = gt[instances == k]
        ids, counts = np.unique(on[on > 0], return_counts=True)
        if not len(ids) or counts.max() < 0.5 * on.size:
            false += 1
    return false


FLATNESS_DEPTH_M, FLATNESS_BAND_M = 0.6, 0.1  # table flatness "at about 0.6 m": gt depth 0.5-0.7 m


def table_flatness(pred_depth: np.ndarray, gt_depth: np.ndarray, gt: np.ndarray, camera,
                   inlier_m: float = 0.003) -> dict[str, float]:
    """How flat the predicted point cloud is where the table is.

    Table pixels: background (gt == 0) pixels whose gt points lie within ``inlier_m`` of the
    dominant plane of the gt background (least squares, refit twice on its inliers). A plane is
    fitted to the predicted points of those pixels; returns the RMS of their distances to it
    ("plane_rms_m"), the pixels used and the mean gt depth there ("depth_m").

    "plane_rms_06_m": the same, on the table pixels whose gt depth lies within ``FLATNESS_BAND_M``
    of ``FLATNESS_DEPTH_M`` (their own plane fit; NaN with fewer than 500 such pixels), the
    flatness "at about 0.6 m" that the model-quality target names. Rendered tables lie 0.3-3.6 m
    away, and one pixel of disparity error is 1 cm of depth at 0.6 m but 5 cm at 1.4 m (ZED), so
    the RMS over the whole table mostly says how far its far end was.
    """
    nan = {"plane_rms_m": float("nan"), "plane_rms_06_m": float("nan"), "depth_m": float("nan")}
    table = (gt == 0) & (gt_depth > 0)
    if table.sum() < 100:
        return {**nan, "pixels": 0}
    pts, _ = camera.backproject(np.where(table, gt_depth, 0))
    inl = np.ones(len(pts), bool)
    for _ in range(3):
        if inl.sum() < 100:  # no dominant plane in the background (a wall-filling view, say)
            return {**nan, "pixels": 0}
        normal, d = _fit_plane(pts[inl])
        inl = np.abs(pts @ normal + d) < max(inlier_m, 0.0)
    mask = np.zeros_like(table)
    mask[table] = inl
    mask &= pred_depth > 0
    if mask.sum() < 100:
        return {**nan, "pixels": int(mask.sum())}
    band = mask & (np.abs(gt_depth - FLATNESS_DEPTH_M) <= FLATNESS_BAND_M)
    return {"plane_rms_m": _plane_rms(camera.backproject(np.where(mask, pred_depth, 0))[0]),
            "plane_rms_06_m": _plane_rms(camera.backproject(np.where(band, pred_depth, 0))[0])
            if band.sum() >= 500 else float("nan"),
            "pixels": int(mask.sum()), "depth_m": float(gt_depth[mask].mean())}


def _plane_rms(points: np.ndarray) -> float:
    """RMS distance of (N, 3) points to their least-squares plane."""
    normal, d = _fit_plane(points)
    return float(np.sqrt(np.mean((points @ normal + d) ** 2)))


def _fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane n.x + d = 0 (|n| = 1) through (N, 3) points."""
    c = points.mean(0)
    normal = np.linalg.svd(points - c, full_matrices=False)[2][-1]
    return normal, float(-normal @ c)
