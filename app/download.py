"""What the Display tab's download button sends: the prediction on screen, in ``instr predict``'s files.

The zip holds exactly what ``instr predict`` writes for one pair (``instr.export.write_prediction``:
instance PNG, masks + scores, disparity, depth, point cloud, and with the mirrored pass the two
views' disagreement), plus the camera as YAML, so a download and a command-line run read the same
way; and, to share a failure, the settings it was read with (``settings.json``), the left view with
the instances as shown (``overlay.png``) and, where the frame has gt, the gt instance PNG
(``gt.png``), every object's and prediction's fate (``fates.json``, ``objects.csv``: one row each,
with its counterpart and IoU) and the fates drawn (``fates.png``, ``gt_objects.png``).

The instances are the ones shown: the current score threshold and decoder layer, without the ones
the user switched off, renumbered 1..K in score order; the point cloud leaves out what the 3-D
view's disagreement filter hides.
"""

from __future__ import annotations

import csv
import io
import json
import tempfile
import zipfile
from pathlib import Path

import cv2
import numpy as np

from instr.eval.fates import object_fates
from instr.export import write_prediction
from instr.predictor import Prediction
from instr.read.postprocess import Instances

from . import compose, fate_view
from .inference import PredictionBundle


def shown_instances(inst: Instances, hidden: set[int]) -> Instances:
    """``inst`` (with its masks) without the instances whose query id is in ``hidden``; ids
    renumbered 1..K in the order kept."""
    keep = [k for k, q in enumerate(inst.query_ids) if int(q) not in hidden]
    lut = np.zeros(256, np.uint8)
    lut[[k + 1 for k in keep]] = np.arange(1, len(keep) + 1, dtype=np.uint8)
    idx = np.asarray(keep, dtype=np.int64)
    return Instances(lut[inst.instances], inst.masks[idx], inst.scores[idx], inst.query_ids[idx])


def frame_stem(label: str) -> str:
    """A file-name stem for a frame label: "rc_visard/demo/00" -> "rc_visard_demo_00"."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label.strip()) or "pair"


def archive_name(label: str) -> str:
    """A file name for a frame label such as "rc_visard/demo/00" -> "rc_visard_demo_00_prediction.zip"."""
    return f"{frame_stem(label)}_prediction.zip"


def _png(path: Path, rgb: np.ndarray) -> None:
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def _objects_csv(path: Path, fates: dict) -> None:
    """One row per gt object and per prediction: what it is, its fate, its counterpart and IoU."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["kind", "id", "fate", "counterpart", "iou", "pixels", "score", "parts_or_covers"])
        for o in fates["objects"]:
            w.writerow(["gt object", o["id"], o["fate"], o["prediction"] or "", f"{o['iou']:.4f}", o["pixels"], "",
                        " ".join(map(str, o["parts"]))])
        for p in fates["predictions"]:
            score = "" if p["score"] is None else f"{p['score']:.4f}"
            w.writerow(["prediction", p["id"], p["fate"], p["object"] or "", f"{p['iou']:.4f}", p["pixels"], score,
                        " ".join(map(str, p["covers"]))])


def failure_files(out: Path, bundle: PredictionBundle, inst: Instances, gt: np.ndarray | None, opacity: float,
                  settings: dict) -> list[Path]:
    """The files that let a colleague see the failure without the app: settings, overlays, gt, fates."""
    (out / "settings.json").write_text(json.dumps(settings, indent=1))
    _png(out / "overlay.png", compose.instance_overlay(bundle.left, inst, opacity, set()))
    files = [out / "settings.json", out / "overlay.png"]
    if gt is not None:
        fates = object_fates(inst.instances, gt, inst.scores)
        cv2.imwrite(str(out / "gt.png"), gt)
        (out / "fates.json").write_text(json.dumps(fates, indent=1))
        _objects_csv(out / "objects.csv", fates)
        _png(out / "fates.png", fate_view.fate_overlay(bundle.left, inst.instances, gt, fates))
        _png(out / "gt_objects.png", fate_view.gt_panel(bundle.left, gt, fates))
        files += [out / n for n in ("gt.png", "fates.json", "objects.csv", "fates.png", "gt_objects.png")]
    return files


def prediction_zip(bundle: PredictionBundle, score_threshold: float, layer: int | str | None,
                   hidden: set[int], max_disagreement: float = 0.0, stem: str = "left",
                   gt: np.ndarray | None = None, opacity: float = 0.5, settings: dict | None = None) -> bytes:
    """The zip's bytes: ``write_prediction``'s files for the shown instances, camera.yaml, and the
    failure files (``failure_files``; ``gt`` at the left view's size, or None).
    max_disagreement > 0 (px) leaves the points whose two views disagree more out of the PLY, as
    the 3-D view hides them (and ``instr predict --max-disagreement``)."""
    inst = shown_instances(bundle.instances(score_threshold, layer, with_masks=True), hidden)
    pred = Prediction(inst.instances, inst.masks, inst.scores, inst.query_ids, bundle.disparity, bundle.depth,
                      bundle.camera, bundle.latency_ms)
    points, pix = bundle.camera.backproject(bundle.depth, bundle.agreeing(max_disagreement))
    colors = bundle.left[pix[:, 0], pix[:, 1]]
    settings = {"score_threshold": score_threshold, "layer": layer, "hidden_queries": sorted(hidden),
                "max_disagreement_px": max_disagreement,
                "network_input": bundle.network.label if bundle.network else None,
                "mask_layer": bundle.mask_layer, "mask_read": bundle.mask_read, **(settings or {})}
    buf = io.BytesIO()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        files = write_prediction(out, stem, pred, points, colors, bundle.disagreement)
        bundle.camera.to_yaml(out / "camera.yaml")
        files += [out / "camera.yaml", *failure_files(out, bundle, inst, gt, opacity, settings)]
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
            for f in files:
                zf.write(f, f.name)
    return buf.getvalue()
