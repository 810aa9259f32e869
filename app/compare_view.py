"""Two reads of one frame side by side: the instances of another read (a decoder layer, the mean of
the layers, the weights' full read or the single pass) drawn in their query colours (DETR's slot q is
the same slot in every layer and read, so a slot keeps its colour), with the pixels where the two reads
put a different object marked.

"A different object": the two reads' instances are matched one-to-one by IoU (Hungarian, a match from
IoU 0.5, as the STIOS protocol counts a found object); a pixel differs when it is foreground in one read
only, or belongs to instances that are not each other's match. The same slot finding the same object
in both is the usual case; a slot that swaps objects between layers still matches by its pixels.

Pure numpy/OpenCV: the app draws it, the tests check it.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from instr.palette import PALETTE
from instr.read.layer_ensemble import ENSEMBLE
from instr.read.postprocess import Instances

DIFF_COLOR = (255, 0, 60)  # the pixels the two reads disagree on
MATCH_IOU = 0.5


@dataclass(frozen=True)
class Difference:
    """diff: (H, W) bool where the reads put a different object; pairs: (k_shown, k_other, IoU) of the
    matched instances (their #k in each read); only_shown / only_other: the #k without a match."""

    diff: np.ndarray
    pairs: tuple[tuple[int, int, float], ...]
    only_shown: tuple[int, ...]
    only_other: tuple[int, ...]


def _iou(a: np.ndarray, na: int, b: np.ndarray, nb: int) -> np.ndarray:
    """(na, nb) IoU of id maps ``a`` (1..na) and ``b`` (1..nb), from one joint histogram."""
    joint = np.bincount(a.astype(np.int64).ravel() * (nb + 1) + b.astype(np.int64).ravel(),
                        minlength=(na + 1) * (nb + 1)).reshape(na + 1, nb + 1)
    inter = joint[1:, 1:].astype(np.float64)
    union = joint[1:].sum(1)[:, None] + joint[:, 1:].sum(0)[None] - inter
    return inter / np.maximum(union, 1)


_RECENT: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, Difference]] = {}  # the last few, by the maps' identity
_RECENT_LOCK = threading.Lock()


def difference(shown: np.ndarray, other: np.ndarray) -> Difference:
    """Where two (H, W) id maps (0 background, k instance #k) put a different object. The maps come
    memoised from their reads, so the redraw and the comparison's summary ask for the same pair:
    computed once (``_RECENT``)."""
    with _RECENT_LOCK:  # tabs draw on threads of their own
        hit = _RECENT.get((id(shown), id(other)))
        if hit is not None and hit[0] is shown and hit[1] is other:
            return hit[2]
    d = _difference(shown, other)
    with _RECENT_LOCK:
        if len(_RECENT) >= 8:
            _RECENT.pop(next(iter(_RECENT)), None)
        _RECENT[(id(shown), id(other))] = (shown, other, d)
    return d


def _difference(shown: np.ndarray, other: np.ndarray) -> Difference:
    na, nb = int(shown.max()), int(other.max())
    pairs: list[tuple[int, int, float]] = []
    if na and nb:
        iou = _iou(shown, na, other, nb)
        rows, cols = linear_sum_assignment(-iou)
        pairs = [(int(r) + 1, int(c) + 1, float(iou[r, c])) for r, c in zip(rows, cols) if iou[r, c] >= MATCH_IOU]
    to_shown = np.full(nb + 1, -1, np.int64)  # other's id -> its match in shown (-1: none)
    to_shown[0] = 0
    for ka, kb, _ in pairs:
        to_shown[kb] = ka
    mapped = to_shown[other.astype(np.int64)]
    diff = mapped != shown.astype(np.int64)
    matched_a, matched_b = {p[0] for p in pairs}, {p[1] for p in pairs}
    return Difference(diff, tuple(pairs), tuple(k for k in range(1, na + 1) if k not in matched_a),
                      tuple(k for k in range(1, nb + 1) if k not in matched_b))


def compare_panel(left: np.ndarray, other: Instances, diff: np.ndarray, opacity: float = 0.5) -> np.ndarray:
    """(H, W, 3) uint8: the other read's instances in their query colours over the left image, each
    outlined, and the differing pixels in ``DIFF_COLOR`` with a 1-px rim so a thin sliver shows."""
    ids = other.instances.astype(np.int64)
    lut = np.zeros((len(other.query_ids) + 1, 3), np.float32)
    for k, q in enumerate(other.query_ids, start=1):
        lut[k] = PALETTE[int(q) + 1]
    out = left.astype(np.float32)
    fg = ids > 0
    out[fg] = (1 - opacity) * out[fg] + opacity * lut[ids[fg]]
    edge = cv2.morphologyEx(ids.astype(np.uint8), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    out[edge & fg] = lut[ids[edge & fg]]
    d = diff.astype(np.uint8)
    rim = cv2.dilate(d, np.ones((3, 3), np.uint8)).astype(bool) & ~diff
    out[diff] = 0.25 * out[diff] + 0.75 * np.asarray(DIFF_COLOR, np.float32)
    out[rim] = 0.5 * out[rim] + 0.5 * np.asarray(DIFF_COLOR, np.float32)
    return out.clip(0, 255).astype(np.uint8)


def summary(name: str, shown: Instances, other: Instances, d: Difference) -> str:
    """One markdown line: how the other read differs from the one shown, by query."""
    q_a = {k: int(q) for k, q in enumerate(shown.query_ids, start=1)}
    q_b = {k: int(q) for k, q in enumerate(other.query_ids, start=1)}
    fg = int((shown.instances > 0).sum() + (other.instances > 0).sum()) // 2
    share = 100.0 * float(d.diff.sum()) / max(fg, 1)
    parts = [f"**{name}** against the read shown: {len(d.pairs)} instances matched"]
    swapped = [f"q{q_a[a]}→q{q_b[b]}" for a, b, _ in d.pairs if q_a[a] != q_b[b]]
    if swapped:
        parts.append("found by another slot: " + ", ".join(swapped))
    if d.only_shown:
        parts.append("only in the read shown: " + ", ".join(f"#{k} q{q_a[k]}" for k in d.only_shown))
    if d.only_other:
        parts.append(f"only in {name}: " + ", ".join(f"q{q_b[k]}" for k in d.only_other))
    parts.append(f"they differ on {int(d.diff.sum())} px ({share:.1f}% of the masks' area)")
    return " · ".join(parts)


NONE, WEIGHTS_READ, SINGLE_PASS, MEAN = "none", "the weights' read", "single pass", "mean of all layers"


def compare_choices(n_layers: int, has_single_pass: bool) -> list[str]:
    """The "Compare with" entries: each decoder layer, their mean, the weights' read and, where the
    weights read more than one pass, the single pass (the app's first answer)."""
    return [NONE, *(f"layer {i}" for i in range(n_layers)), MEAN, WEIGHTS_READ,
            *([SINGLE_PASS] if has_single_pass else [])]


def other_read(choice: str, bundle, single_pass, threshold: float) -> Instances | None:
    """The instances of the read ``choice`` names (``PredictionBundle.instances``), None for "none" or
    a single pass not predicted yet."""
    if choice == NONE:
        return None
    if choice == SINGLE_PASS:
        return None if single_pass is None else single_pass.instances(threshold, None)
    layer = {MEAN: ENSEMBLE, WEIGHTS_READ: None}.get(choice)
    if layer is None and choice.startswith("layer "):
        layer = int(choice.split()[1])
    return bundle.instances(threshold, layer)
