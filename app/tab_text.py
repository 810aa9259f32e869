"""The app tab's text, GUI-free: what "+refined" names, the frame's disparity figures, an instance's
label and the upload status line."""

from __future__ import annotations

import numpy as np

from instr.eval.metrics import disparity_errors
from instr.read.photometric import RefineSettings

from .state import FrameInput


def refine_note(refine: RefineSettings | None, masks_too: bool = False) -> str:
    """What "+refined" in the Network input names, for weights that refine their disparity (and,
    masks_too, their masks with it)."""
    if refine is None:
        return ""
    masks = ", then the masks with it by a small learned net (instr/read/mask_refiner.py)" if masks_too else ""
    planes = []
    if refine.planes:
        planes.append("the background's")
    if refine.object_planes:
        planes.append("each object's")
    completed = f", and sets the pixels no patch pins from {' and '.join(planes)} planes" if planes else ""
    return (f"; +refined moves each pixel's disparity to the best-matching right-view patch within "
            f"{refine.radius} px of the network's{completed} (instr/read/photometric.py, about 0.15 s){masks}")


def disparity_lines(disparity: np.ndarray, fr: FrameInput, sgbm: np.ndarray | None) -> list[str]:
    """The frame's disparity figures: EPE and > 3 px against gt (on its objects and over the frame),
    else against SGBM where it answers (a reference, not the truth)."""
    if fr.depth is not None:
        gt = fr.gt_disparity()
        whole = disparity_errors(disparity, gt, np.ones(gt.shape, bool))
        text = f"disparity vs gt: EPE **{whole['epe']:.2f}** px, > 3 px {100 * whole['bad3']:.1f}%"
        if fr.gt is not None and (fr.gt > 0).any():
            obj = disparity_errors(disparity, gt, fr.gt > 0)
            text += f"; on objects EPE **{obj['epe']:.2f}** px, > 3 px {100 * obj['bad3']:.1f}%"
        return [text]
    if sgbm is not None:
        d = disparity_errors(disparity, sgbm, np.ones(sgbm.shape, bool))
        return [f"disparity vs SGBM (no gt depth), where it answers: mean difference {d['epe']:.2f} px, "
                f"> 3 px {100 * d['bad3']:.1f}%"]
    return []


def instance_label(k: int, qid: int, score: float, iou: float | None, fate: dict | None) -> str:
    """'#1 q10 score 98% IoU 97% · matched gt 4': percentages, no decimal points (viser's labels may
    break a line after any '.') and a no-break space inside each pair, so no number is split."""
    label = f"#{k} q{qid} score\u00a0{100 * score:.0f}%" + ("" if iou is None else f" IoU\u00a0{100 * iou:.0f}%")
    if fate is not None:  # which gt object it answers, and how
        label += f" · {fate['fate']}" + (f" gt\u00a0{fate['object']}" if fate["object"] is not None else "")
    return label


def upload_status(names: dict[str, str]) -> str:
    """Which files are uploaded so far (each by name: {"left"|"right"|"camera": file name}), and what
    is still missing."""
    have = [f"{w} {names[w]}" for w in ("left", "right", "camera") if w in names]
    missing = [w for w in ("left", "right") if w not in names]
    return ("uploaded: " + ", ".join(have) + (f"; still needed: {' and '.join(missing)}" if missing else
                                              "; press Run on uploaded pair"))
