"""What became of each object, drawn: the left view coloured by each gt object's fate with every
prediction's outline, the gt objects' own panel with their ids and fates, the legend with counts and
the list a researcher reads (``instr.eval.fates`` decides the classes; this module only draws them).

Pure numpy/OpenCV: the app's 2-D view shows the images, the tests compare them with these functions.
"""

from __future__ import annotations

import cv2
import numpy as np

from instr.eval.fates import OBJECT_FATES
from instr.palette import palette

# one colour per object fate, and blue for a prediction on no object; chosen apart from each other
FATE_COLORS = {"found": (60, 200, 60), "merged": (255, 150, 30), "split": (220, 60, 220), "partial": (240, 220, 40),
               "missed": (255, 40, 40), "false": (60, 140, 255)}
OUTLINE = (255, 255, 255)  # every predicted instance's outline


def _outline(mask: np.ndarray, thickness: int) -> np.ndarray:
    return mask & ~cv2.erode(mask.astype(np.uint8), np.ones((2 * thickness + 1,) * 2, np.uint8)).astype(bool)


def fate_overlay(left: np.ndarray, instances: np.ndarray, gt: np.ndarray, fates: dict) -> np.ndarray:
    """(H, W, 3) uint8: each gt object tinted by its fate, each false prediction filled blue, every
    predicted instance outlined in white (so a split shows its cuts and a merge its one outline), over the
    darkened left view. ``instances`` and ``gt`` at the left view's size."""
    out = left.astype(np.float32) * 0.45
    for obj in fates["objects"]:
        m = gt == obj["id"]
        out[m] = out[m] * 0.4 + np.asarray(FATE_COLORS[obj["fate"]], np.float32) * 0.6
    thick = max(1, round(left.shape[1] / 320))
    for pred in fates["predictions"]:
        m = instances == pred["id"]
        if pred["fate"] == "false":
            out[m] = out[m] * 0.4 + np.asarray(FATE_COLORS["false"], np.float32) * 0.6
        out[_outline(m, thick)] = OUTLINE
    return out.astype(np.uint8)


def _label(img: np.ndarray, text: str, centre: tuple[int, int], scale: float) -> None:
    """Dark-rimmed white text centred at ``centre``: readable on any colour."""
    (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 2)
    org = (int(np.clip(centre[0] - tw // 2, 0, img.shape[1] - tw)), int(np.clip(centre[1] + th // 2, th, img.shape[0] - 2)))
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (20, 20, 20), 4, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 2, cv2.LINE_AA)


def gt_panel(left: np.ndarray, gt: np.ndarray, fates: dict) -> np.ndarray:
    """(H, W, 3) uint8: the gt objects in their id colours over the dimmed left view, each with its id
    and fate written on it and its outline in its fate's colour: what is labelled, so a false detection
    can be told from an unlabelled object."""
    colors = palette()
    out = left.astype(np.float32) * 0.35
    scale = max(0.45, left.shape[1] / 1100)
    thick = max(2, round(left.shape[1] / 240))
    for obj in fates["objects"]:
        m = gt == obj["id"]
        out[m] = out[m] * 0.3 + colors[obj["id"] % len(colors)].astype(np.float32) * 0.7
        out[_outline(m, thick)] = FATE_COLORS[obj["fate"]]
    out = out.astype(np.uint8)
    for obj in fates["objects"]:
        m = (gt == obj["id"]).astype(np.uint8)
        # the label sits at the object's most interior point, inside even a ring or an L-shape
        dist = cv2.distanceTransform(np.pad(m, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
        row, col = np.unravel_index(int(np.argmax(dist)), dist.shape)
        _label(out, f"{obj['id']} {obj['fate']}", (int(col), int(row)), scale)
    return out


def legend_html(counts: dict) -> str:
    """The legend with counts as HTML swatches in the overlay's colours (text stays readable at any
    panel size, unlike a strip drawn into the scene): 'found 4  merged 2 ... false 1'."""
    items = [(f, counts["objects"].get(f, 0)) for f in OBJECT_FATES] + [("false", counts["predictions"].get("false", 0))]
    swatch = ('<span style="display:inline-block;width:0.85em;height:0.85em;border-radius:2px;'
              'vertical-align:-0.1em;margin-right:0.25em;background:rgb{}"></span>')
    cells = [f'<span style="white-space:nowrap;margin-right:0.8em">{swatch.format(FATE_COLORS[f])}{f} <b>{n}</b></span>'
             for f, n in items]
    return '<div style="font-size:0.875em;line-height:1.7">' + " ".join(cells) + "</div>"


def fate_lines(fates: dict) -> list[str]:
    """Markdown lines, the errors first: 'gt 4 missed', 'gt 2 merged into #3 (with gt 5)', 'gt 1 found
    by #1, IoU 0.91', '#6 false (score 0.87)'. '#k' is the instance list's numbering."""
    order = {f: i for i, f in enumerate(("missed", "merged", "split", "partial", "found"))}
    preds = {p["id"]: p for p in fates["predictions"]}
    lines = []
    for obj in sorted(fates["objects"], key=lambda o: (order[o["fate"]], o["id"])):
        g, fate, p = obj["id"], obj["fate"], obj["prediction"]
        if fate == "found":
            text = f"gt {g} found by #{p}, IoU {obj['iou']:.2f}"
        elif fate == "merged":
            others = [o for o in preds[p]["covers"] if o != g] if p in preds else []
            text = f"gt {g} **merged** into #{p}" + (f" with gt {', '.join(map(str, others))}" if others else "")
        elif fate == "split":
            text = f"gt {g} **split** into " + ", ".join(f"#{k}" for k in obj["parts"])
        elif fate == "partial":
            text = f"gt {g} **partial**: #{p} holds IoU {obj['iou']:.2f}" if p else f"gt {g} **partial**"
        else:
            text = f"gt {g} **missed**"
        lines.append(text)
    for pred in fates["predictions"]:
        if pred["fate"] in ("false", "duplicate"):
            score = f" (score {pred['score']:.2f})" if pred.get("score") is not None else ""
            where = f" on gt {pred['object']}" if pred["fate"] == "duplicate" else ""
            lines.append(f"#{pred['id']} **{pred['fate']}**{where}{score}")
    return lines
