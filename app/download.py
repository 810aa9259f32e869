"""What the Display tab's download button sends: the prediction on screen, in ``instr predict``'s files.

The zip holds exactly what ``instr predict`` writes for one pair (``instr.export.write_prediction``:
instance PNG, masks + scores, disparity, depth, point cloud, and with the mirrored pass the two
views' disagreement), plus the camera as YAML, so a download and a command-line run read the same
way. The instances are the ones shown: the current score threshold and decoder layer, without the
ones the user switched off, renumbered 1..K in score order; the point cloud leaves out what the 3-D
view's disagreement filter hides.
"""

from __future__ import annotations

import io
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from instr.export import write_prediction
from instr.predictor import Prediction
from instr.read.postprocess import Instances

from .inference import PredictionBundle


def shown_instances(inst: Instances, hidden: set[int]) -> Instances:
    """``inst`` (with its masks) without the instances whose query id is in ``hidden``; ids
    renumbered 1..K in the order kept."""
    keep = [k for k, q in enumerate(inst.query_ids) if int(q) not in hidden]
    lut = np.zeros(256, np.uint8)
    lut[[k + 1 for k in keep]] = np.arange(1, len(keep) + 1, dtype=np.uint8)
    idx = np.asarray(keep, dtype=np.int64)
    return Instances(lut[inst.instances], inst.masks[idx], inst.scores[idx], inst.query_ids[idx])


def archive_name(label: str) -> str:
    """A file name for a frame label such as "rc_visard/demo/00" -> "rc_visard_demo_00_prediction.zip"."""
    stem = "".join(c if c.isalnum() or c in "-_." else "_" for c in label.strip()) or "pair"
    return f"{stem}_prediction.zip"


def prediction_zip(bundle: PredictionBundle, score_threshold: float, layer: int | str | None,
                   hidden: set[int], max_disagreement: float = 0.0, stem: str = "left") -> bytes:
    """The zip's bytes: ``write_prediction``'s files for the shown instances, and camera.yaml.
    max_disagreement > 0 (px) leaves the points whose two views disagree more out of the PLY, as
    the 3-D view hides them (and ``instr predict --max-disagreement``)."""
    inst = shown_instances(bundle.instances(score_threshold, layer, with_masks=True), hidden)
    pred = Prediction(inst.instances, inst.masks, inst.scores, inst.query_ids, bundle.disparity, bundle.depth,
                      bundle.camera, bundle.latency_ms)
    points, pix = bundle.camera.backproject(bundle.depth, bundle.agreeing(max_disagreement))
    colors = bundle.left[pix[:, 0], pix[:, 1]]
    buf = io.BytesIO()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        files = write_prediction(out, stem, pred, points, colors, bundle.disagreement)
        bundle.camera.to_yaml(out / "camera.yaml")
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
            for f in [*files, out / "camera.yaml"]:
                zf.write(f, f.name)
    return buf.getvalue()
