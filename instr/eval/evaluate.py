"""`instr eval`: the published STIOS protocol over a STIOS-layout folder, plus UOIS and disparity metrics."""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import torch.nn.functional as F
from tqdm import tqdm

from instr.eval.baseline import PlaneBaseline, classical_instances
from instr.eval.fates import describe_counts, object_fates, total_counts
from instr.eval.metrics import disparity_errors, false_instances, gt_masks, stios_scores, table_flatness, xie_scores
from instr.eval.sgbm import sgbm_disparity
from instr.model.presets import format_size
from instr.predictor import Predictor
from instr.read.layer_ensemble import ENSEMBLE
from instr.read.settings import read_phrase
from instr.stios import StiosDataset, StiosError

AGREE_PX = 2.0  # the object EPE is also given where the main and mirrored passes agree this well
PROTOCOL_SIZE = (480, 640)  # the published script compares 480x640 predictions with 480x640 gt


def evaluate(predictor: Predictor, root: str | Path, sensor: str, with_sgbm: bool = True,
             limit: int | None = None, progress: bool = True,
             on_frame: Callable[[dict], None] | None = None, baseline: PlaneBaseline | None = PlaneBaseline()) -> dict:
    """INSTR on every gt frame of ``root/sensor``, scored by the published protocol, beside the
    classical baseline (``baseline=None`` skips it) on the same frames."""
    ds = StiosDataset(root, sensor)
    refs = [f for f in ds.frames if f.gt is not None][:limit]
    if not refs:
        raise StiosError(f"no frames with gt under {root}/{sensor}")
    per_frame = []
    for ref in tqdm(refs, desc=f"eval {sensor}", unit="frame", disable=not progress):
        fr = ds.load(ref)
        t0 = time.perf_counter()
        predictor.set_stereo_pair(fr.left, fr.right, fr.camera)
        latency = (time.perf_counter() - t0) * 1000
        probs = predictor.probabilities()  # the weights' mask layer, as instances below
        gt = fr.gt
        if gt.shape != PROTOCOL_SIZE:
            probs = F.interpolate(probs[None], size=PROTOCOL_SIZE, mode="bilinear", align_corners=False)[0]
            gt = cv2.resize(gt, PROTOCOL_SIZE[::-1], interpolation=cv2.INTER_NEAREST)
        rec = {"frame": ref.key, "surface": ref.surface, "latency_ms": latency}
        rec.update(stios_scores((probs >= 0.5).numpy(), gt))
        found = predictor.instances(0.5)
        inst = found.instances
        rec.update(xie_scores(inst, fr.gt))
        rec["fates"] = object_fates(inst, fr.gt, found.scores)
        rec["num_pred"] = int(inst.max())
        rec["num_false"] = false_instances(inst, fr.gt)
        rec["num_gt"] = int(len(np.unique(fr.gt)) - (fr.gt == 0).any())
        if baseline is not None:
            rec.update(score_baseline(classical_instances(fr.left, fr.right, fr.camera, baseline), fr.gt))
        if rec["num_gt"] == 0:  # a labelled frame with no object: IoU and F1 are undefined there (not 0,
            # nor the baseline's 1 for predicting nothing); its false detections still count
            rec.update({k: float("nan") for k, v in list(rec.items()) if k in SEGMENTATION_KEYS
                        or (k.startswith("baseline_") and k[9:] in SEGMENTATION_KEYS)})
        if fr.depth is not None:
            gt_disp = fr.camera.depth_to_disparity(fr.depth)
            objects = fr.gt > 0
            disp = predictor.disparity()
            rec.update({f"disp_{k}": v for k, v in disparity_errors(disp, gt_disp, objects).items()})
            if predictor.refine is not None:  # the network's own, beside its refinement
                net = disparity_errors(predictor.network_disparity(), gt_disp, objects)
                rec.update({f"disp_network_{k}": v for k, v in net.items()})
            disagreement = predictor.disparity_disagreement()
            if disagreement is not None:  # like SGBM's figure: only where the two views agree (its left-right check)
                agree = disagreement <= AGREE_PX
                rec.update({f"disp_agree_{k}": v for k, v in disparity_errors(disp, gt_disp, objects & agree).items()})
                rec["disp_agree_coverage"] = float(agree[objects].mean()) if objects.any() else float("nan")
            # Predictor.depth() of the same disparity, without computing it again
            flat = table_flatness(predictor.camera.disparity_to_depth(disp), fr.depth, fr.gt, fr.camera)
            rec.update(table_rms_m=flat["plane_rms_m"], table_rms_06_m=flat["plane_rms_06_m"], table_depth_m=flat["depth_m"])
            if with_sgbm:
                sg = sgbm_disparity(fr.left, fr.right, max_disparity=int(min(fr.left.shape[1] // 2, 256)))
                rec.update({f"sgbm_{k}": v for k, v in disparity_errors(sg, gt_disp, objects & (sg > 0)).items()})
                flat = table_flatness(fr.camera.disparity_to_depth(sg), fr.depth, fr.gt, fr.camera)
                rec.update(sgbm_table_rms_m=flat["plane_rms_m"], sgbm_table_rms_06_m=flat["plane_rms_06_m"])
                rec["sgbm_coverage"] = float((sg[objects] > 0).mean()) if objects.any() else float("nan")
                # SGBM's figures count only the pixels it answers (its left-right check drops the
                # occluded, out-of-view and blank ones, where every matcher is worst): INSTR on the
                # same pixels compares like with like
                same = disparity_errors(disp, gt_disp, objects & (sg > 0))
                rec.update({f"disp_on_sgbm_{k}": v for k, v in same.items()})
                depth = predictor.camera.disparity_to_depth(np.where(sg > 0, disp, np.nan))
                flat = table_flatness(depth, fr.depth, fr.gt, fr.camera)
                rec.update(table_on_sgbm_rms_m=flat["plane_rms_m"], table_on_sgbm_rms_06_m=flat["plane_rms_06_m"])
        per_frame.append(rec)
        if on_frame:
            on_frame(rec)
    return {**summarize(per_frame, sensor), **predictor.read.to_dict(), "read": predictor.read.describe()}


def score_baseline(instances: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """The protocol's and Xie et al.'s figures for the baseline's instances, keys prefixed "baseline_"."""
    g = gt
    if gt.shape != PROTOCOL_SIZE:
        g = cv2.resize(gt, PROTOCOL_SIZE[::-1], interpolation=cv2.INTER_NEAREST)
        inst = cv2.resize(instances, PROTOCOL_SIZE[::-1], interpolation=cv2.INTER_NEAREST)
    else:
        inst = instances
    rec = dict(stios_scores(gt_masks(inst), g))
    rec.update(xie_scores(instances, gt))
    rec["num_pred"] = int(instances.max())
    return {f"baseline_{k}": v for k, v in rec.items()}


SEGMENTATION_KEYS = ("iou", "f1", "precision", "recall", "overlap_p", "overlap_r", "overlap_f", "boundary_p",
                     "boundary_r", "boundary_f", "obj_f75")


def _mean(rows: list[dict], key: str) -> float:
    vals = [r[key] for r in rows if key in r and np.isfinite(r[key])]
    return float(np.mean(vals)) if vals else float("nan")


def summarize(per_frame: list[dict], sensor: str) -> dict:
    by_surface: dict[str, list[dict]] = defaultdict(list)
    for r in per_frame:
        by_surface[r["surface"]].append(r)
    per_surface = {s: {"miou": 100 * _mean(rows, "iou"), "f1": 100 * _mean(rows, "f1"), "frames": len(rows)}
                   for s, rows in sorted(by_surface.items())}
    empty = [r for r in per_frame if r.get("num_gt") == 0]
    keys = ["overlap_p", "overlap_r", "overlap_f", "boundary_p", "boundary_r", "boundary_f", "obj_f75"]
    base = None
    if any("baseline_iou" in r for r in per_frame):
        base = {"method": "SGBM + RANSAC table plane + above-plane connected components",
                "miou": 100 * _mean(per_frame, "baseline_iou"), "f1": 100 * _mean(per_frame, "baseline_f1"),
                "precision": 100 * _mean(per_frame, "baseline_precision"),
                "recall": 100 * _mean(per_frame, "baseline_recall"),
                "per_surface": {s: {"miou": 100 * _mean(rows, "baseline_iou"), "f1": 100 * _mean(rows, "baseline_f1"),
                                    "frames": len(rows)} for s, rows in sorted(by_surface.items())},
                "uois": {k: 100 * _mean(per_frame, f"baseline_{k}") for k in keys},
                "num_pred": _mean(per_frame, "baseline_num_pred"),
                "false_on_empty": _mean(empty, "baseline_num_pred")}
    return {
        "sensor": sensor,
        "miou": 100 * _mean(per_frame, "iou"),  # mean over all images, not over surface means
        "f1": 100 * _mean(per_frame, "f1"),
        "frames": len(per_frame),
        "per_surface": per_surface,
        "uois": {k: 100 * _mean(per_frame, k) for k in keys},
        "disparity": {"instr_epe": _mean(per_frame, "disp_epe"), "instr_bad3": 100 * _mean(per_frame, "disp_bad3"),
                      "sgbm_epe": _mean(per_frame, "sgbm_epe"), "sgbm_bad3": 100 * _mean(per_frame, "sgbm_bad3"),
                      "sgbm_coverage": 100 * _mean(per_frame, "sgbm_coverage"),
                      "instr_network_epe": _mean(per_frame, "disp_network_epe"),
                      "instr_network_bad3": 100 * _mean(per_frame, "disp_network_bad3"),
                      "instr_agree_epe": _mean(per_frame, "disp_agree_epe"),
                      "instr_agree_bad3": 100 * _mean(per_frame, "disp_agree_bad3"),
                      "instr_agree_coverage": 100 * _mean(per_frame, "disp_agree_coverage"),
                      "instr_on_sgbm_epe": _mean(per_frame, "disp_on_sgbm_epe"),
                      "instr_on_sgbm_bad3": 100 * _mean(per_frame, "disp_on_sgbm_bad3"),
                      "instr_on_sgbm_table_rms_mm": 1000 * _mean(per_frame, "table_on_sgbm_rms_m"),
                      "instr_on_sgbm_table_rms_06_mm": 1000 * _mean(per_frame, "table_on_sgbm_rms_06_m"),
                      "instr_table_rms_mm": 1000 * _mean(per_frame, "table_rms_m"),
                      "sgbm_table_rms_mm": 1000 * _mean(per_frame, "sgbm_table_rms_m"),
                      "instr_table_rms_06_mm": 1000 * _mean(per_frame, "table_rms_06_m"),
                      "sgbm_table_rms_06_mm": 1000 * _mean(per_frame, "sgbm_table_rms_06_m"),
                      "table_depth_m": _mean(per_frame, "table_depth_m"),
                      "table_06_frames": sum(bool(np.isfinite(r.get("table_rms_06_m", np.nan))) for r in per_frame)},
        "precision": 100 * _mean(per_frame, "precision"),
        "recall": 100 * _mean(per_frame, "recall"),
        "num_pred": _mean(per_frame, "num_pred"),
        "num_gt": _mean(per_frame, "num_gt"),
        "num_false": _mean(per_frame, "num_false"),
        "fates": total_counts(per_frame),  # every object's and prediction's fate, summed (instr/eval/fates.py)
        "empty_frames": len(empty),  # labelled frames with no object: scored by their false detections only
        "false_on_empty": _mean(empty, "num_false"),
        "baseline": base,
        "latency_ms": _mean(per_frame, "latency_ms"),
        "per_frame": per_frame,
    }


def _disparity_lines(d: dict) -> list[str]:
    """The disparity and table-plane lines of the table (frames with gt depth)."""
    nan = float("nan")
    lines: list[str] = []
    sgbm = np.isfinite(d.get("sgbm_epe", nan))  # instr eval --no-sgbm scores none
    lines.append(f"disparity on objects: INSTR EPE {d['instr_epe']:.2f} px, >3px {d['instr_bad3']:.1f}%"
                 + (f"  |  SGBM EPE {d['sgbm_epe']:.2f} px, >3px {d['sgbm_bad3']:.1f}% (coverage "
                    f"{d['sgbm_coverage']:.0f}%)" if sgbm else ""))
    if np.isfinite(d.get("instr_network_epe", float("nan"))):
        lines.append(f"  the network's own disparity, before the photometric refinement: EPE {d['instr_network_epe']:.2f} px, "
                     f">3px {d['instr_network_bad3']:.1f}%")
    if np.isfinite(d.get("instr_agree_epe", float("nan"))):
        lines.append(f"  INSTR where its two views agree within {AGREE_PX:g} px: EPE {d['instr_agree_epe']:.2f} px, "
                     f">3px {d['instr_agree_bad3']:.1f}% (coverage {d['instr_agree_coverage']:.0f}%)")
    if np.isfinite(d.get("instr_on_sgbm_epe", nan)):
        lines.append(f"  INSTR on the pixels SGBM answers: EPE {d['instr_on_sgbm_epe']:.2f} px, "
                     f">3px {d['instr_on_sgbm_bad3']:.1f}%; table plane RMS {d['instr_on_sgbm_table_rms_mm']:.1f} mm, "
                     f"0.5-0.7 m {d.get('instr_on_sgbm_table_rms_06_mm', nan):.1f} mm")
    sg = (lambda key: f", SGBM {d.get(key, nan):.1f} mm") if sgbm else (lambda key: "")
    near = (f"where it is 0.5-0.7 m away ({d['table_06_frames']} frames): INSTR "
            f"{d.get('instr_table_rms_06_mm', nan):.1f} mm{sg('sgbm_table_rms_06_mm')}"
            if d.get("table_06_frames", 0) else "no table 0.5-0.7 m away")
    lines.append(f"table plane RMS: INSTR {d.get('instr_table_rms_mm', nan):.1f} mm{sg('sgbm_table_rms_mm')} "
                 f"(tables {d.get('table_depth_m', nan):.2f} m away); {near}")
    return lines


def _cell(value: float, width: int) -> str:
    """A table figure; '-' where it is undefined (a surface whose frames hold no object)."""
    return f"{value:>{width}.1f}" if np.isfinite(value) else f"{'-':>{width}}"


def format_table(res: dict) -> str:
    base = res.get("baseline")
    head = f"{'surface':<24}{'frames':>7}{'mIoU':>8}{'F1':>8}" + (f"{'base mIoU':>11}{'base F1':>9}" if base else "")
    lines = [head]
    for s, v in res["per_surface"].items():
        row = f"{s:<24}{v['frames']:>7}{_cell(v['miou'], 8)}{_cell(v['f1'], 8)}"
        if base:
            b = base["per_surface"][s]
            row += f"{_cell(b['miou'], 11)}{_cell(b['f1'], 9)}"
        lines.append(row)
    row = f"{'mean (' + res['sensor'] + ')':<24}{res['frames']:>7}{res['miou']:>8.1f}{res['f1']:>8.1f}"
    lines.append(row + (f"{base['miou']:>11.1f}{base['f1']:>9.1f}" if base else ""))
    if base:
        lines.append(f"classical baseline ({base['method']}): UOIS overlap F {base['uois']['overlap_f']:.1f}, "
                     f"boundary F {base['uois']['boundary_f']:.1f}")
    u, d = res["uois"], res["disparity"]
    lines.append(f"UOIS overlap P/R/F {u['overlap_p']:.1f}/{u['overlap_r']:.1f}/{u['overlap_f']:.1f}  "
                 f"boundary P/R/F {u['boundary_p']:.1f}/{u['boundary_r']:.1f}/{u['boundary_f']:.1f}  "
                 f"objects F>=75% {u['obj_f75']:.1f}")
    nan = float("nan")
    if np.isfinite(d.get("instr_epe", nan)):
        lines += _disparity_lines(d)
    else:
        lines.append("disparity: no frame has gt depth (a labelled set without it, like the annotator's)")
    lines.append(f"instances {res['num_pred']:.1f} for {res['num_gt']:.1f} objects, not an object "
                 f"{res.get('num_false', nan):.2f} per frame")
    if "fates" in res:
        lines.append(describe_counts(res["fates"]))
    if res.get("empty_frames"):
        lines.append(f"frames with no object: {res['empty_frames']} (left out of mIoU and F1); instances on them: "
                     f"INSTR {res['false_on_empty']:.1f} per frame"
                     + (f", baseline {base['false_on_empty']:.1f}" if base else ""))
    if "input_size" in res:
        layer = read_phrase(res.get("mask_read") == ENSEMBLE, res.get("mask_layer"))
        extra = "".join(f" + {format_size(sz)}" for sz in res.get("extra_sizes", []))
        extra += " + the mirrored pair" if res.get("mirror") else ""
        refine = res.get("refine")
        planes = f", up to {refine['planes']} background planes" if refine and refine.get("planes") else ""
        refine = (f"; disparity refined photometrically (radius {refine['radius']} px, window {refine['window']}"
                  f"{planes})" if refine else "")
        lines.append(f"network input {format_size(res['input_size'])}{extra}{layer}{refine}")
    if "read" in res:
        lines.append(f"read: {res['read']}")
    return "\n".join(lines)
