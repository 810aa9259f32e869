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

from .metrics import disparity_errors, stios_scores, xie_scores
from .predictor import Predictor
from .sgbm import sgbm_disparity
from .stios import StiosDataset, StiosError

PROTOCOL_SIZE = (480, 640)  # the published script compares 480x640 predictions with 480x640 gt


def evaluate(predictor: Predictor, root: str | Path, sensor: str, with_sgbm: bool = True,
             limit: int | None = None, progress: bool = True,
             on_frame: Callable[[dict], None] | None = None) -> dict:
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
        probs = predictor.probabilities(-1)
        gt = fr.gt
        if gt.shape != PROTOCOL_SIZE:
            probs = F.interpolate(probs[None], size=PROTOCOL_SIZE, mode="bilinear", align_corners=False)[0]
            gt = cv2.resize(gt, PROTOCOL_SIZE[::-1], interpolation=cv2.INTER_NEAREST)
        rec = {"frame": ref.key, "surface": ref.surface, "latency_ms": latency}
        rec.update(stios_scores((probs >= 0.5).numpy(), gt))
        inst = predictor.instances(0.5).instances
        rec.update(xie_scores(inst, fr.gt))
        rec["num_pred"] = int(inst.max())
        rec["num_gt"] = int(len(np.unique(fr.gt)) - (fr.gt == 0).any())
        if fr.depth is not None:
            gt_disp = fr.camera.depth_to_disparity(fr.depth)
            objects = fr.gt > 0
            rec.update({f"disp_{k}": v for k, v in disparity_errors(predictor.disparity(), gt_disp, objects).items()})
            if with_sgbm:
                sg = sgbm_disparity(fr.left, fr.right, max_disparity=int(min(fr.left.shape[1] // 2, 256)))
                rec.update({f"sgbm_{k}": v for k, v in disparity_errors(sg, gt_disp, objects & (sg > 0)).items()})
                rec["sgbm_coverage"] = float((sg[objects] > 0).mean()) if objects.any() else float("nan")
        per_frame.append(rec)
        if on_frame:
            on_frame(rec)
    return summarize(per_frame, sensor)


def _mean(rows: list[dict], key: str) -> float:
    vals = [r[key] for r in rows if key in r and np.isfinite(r[key])]
    return float(np.mean(vals)) if vals else float("nan")


def summarize(per_frame: list[dict], sensor: str) -> dict:
    by_surface: dict[str, list[dict]] = defaultdict(list)
    for r in per_frame:
        by_surface[r["surface"]].append(r)
    per_surface = {s: {"miou": 100 * _mean(rows, "iou"), "f1": 100 * _mean(rows, "f1"), "frames": len(rows)}
                   for s, rows in sorted(by_surface.items())}
    keys = ["overlap_p", "overlap_r", "overlap_f", "boundary_p", "boundary_r", "boundary_f", "obj_f75"]
    return {
        "sensor": sensor,
        "miou": 100 * _mean(per_frame, "iou"),  # mean over all images, not over surface means
        "f1": 100 * _mean(per_frame, "f1"),
        "frames": len(per_frame),
        "per_surface": per_surface,
        "uois": {k: 100 * _mean(per_frame, k) for k in keys},
        "disparity": {"instr_epe": _mean(per_frame, "disp_epe"), "instr_bad3": 100 * _mean(per_frame, "disp_bad3"),
                      "sgbm_epe": _mean(per_frame, "sgbm_epe"), "sgbm_bad3": 100 * _mean(per_frame, "sgbm_bad3"),
                      "sgbm_coverage": 100 * _mean(per_frame, "sgbm_coverage")},
        "latency_ms": _mean(per_frame, "latency_ms"),
        "per_frame": per_frame,
    }


def format_table(res: dict) -> str:
    lines = [f"{'surface':<24}{'frames':>7}{'mIoU':>8}{'F1':>8}"]
    for s, v in res["per_surface"].items():
        lines.append(f"{s:<24}{v['frames']:>7}{v['miou']:>8.1f}{v['f1']:>8.1f}")
    lines.append(f"{'mean (' + res['sensor'] + ')':<24}{res['frames']:>7}{res['miou']:>8.1f}{res['f1']:>8.1f}")
    u, d = res["uois"], res["disparity"]
    lines.append(f"UOIS overlap P/R/F {u['overlap_p']:.1f}/{u['overlap_r']:.1f}/{u['overlap_f']:.1f}  "
                 f"boundary P/R/F {u['boundary_p']:.1f}/{u['boundary_r']:.1f}/{u['boundary_f']:.1f}  "
                 f"objects F>=75% {u['obj_f75']:.1f}")
    lines.append(f"disparity on objects: INSTR EPE {d['instr_epe']:.2f} px, >3px {d['instr_bad3']:.1f}%  |  "
                 f"SGBM EPE {d['sgbm_epe']:.2f} px, >3px {d['sgbm_bad3']:.1f}% (coverage {d['sgbm_coverage']:.0f}%)")
    return "\n".join(lines)
