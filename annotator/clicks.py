"""Click-to-segment on INSTR's reads: positive and negative clicks give one object's mask, refined with
each click, on the CPU, in milliseconds once the pair is predicted.

    from annotator.clicks import ClickSegmenter
    seg = ClickSegmenter(predictor)            # a Predictor whose pair is already set
    mask = seg.click(row, col, positive=True)  # (H, W) bool: the object's mask after this click
    seg.reset()                                # the next object

What a click does, on the per-query mask probabilities of the predictor's default read (every
query's, scored or not: an object the instances missed often has a query below the score threshold):

- the object is the query that best explains the clicks (positives inside, negatives outside);
  its mask is that query's probability above a threshold set by the clicks (below every positive's
  value, above every negative's), kept to the pieces that hold a positive click;
- a positive click the mask still misses adds the query strongest there (an object split over two
  queries), or, where no query fires, the smooth-disparity, similar-colour surface around it
  (``tools.stereo_fill`` on the refined disparity);
- a negative click the mask still holds takes out another query's object, or the surface under it,
  or its superpixel;
- then GrabCut, in a crop around the mask, settles its boundary on the left image: the mask as
  probable foreground, the clicks as sure foreground and background (the boundary of a
  stride-4 mask is often a few pixels off the object's; chosen on rendered training-split frames).

GUI-free: the annotator's tool, the benchmarks and the tests drive it the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Protocol

import cv2
import numpy as np
import torch

from . import click_refiner, tools
from .click_refiner import ClickRefiner

FIRES = 0.15  # a query whose probability at a click is below this does not claim it
EPS = 1e-3
FIRST_BAND = 6  # px at 640 width: after one click the refiner may move the proposal's boundary this far
FIRST_GRABCUT = 0  # GrabCut settles the boundary from this many clicks on (0: the first too)
MERGED = 6.0  # a query's piece this many times the surface under the first click holds more than one object


@lru_cache(maxsize=1)
def shipped_refiner() -> ClickRefiner | None:
    """The click refiner that ships in assets/ (None where the file is absent)."""
    from instr.weights import ASSETS

    path = ASSETS / click_refiner.WEIGHTS_NAME
    return click_refiner.load_refiner(path) if path.is_file() else None


@dataclass
class Click:
    row: int
    col: int
    positive: bool


class PairSource(Protocol):
    """What a ``ClickSegmenter`` reads of its pair: an ``instr.predictor.Predictor`` with a pair set,
    or a prediction kept elsewhere (the app's cache: ``app.inference.CachedPair``)."""

    @property
    def left_image(self) -> np.ndarray: ...  # (H, W, 3) uint8

    def probabilities(self) -> torch.Tensor: ...  # (Q, H, W) the default read's mask probabilities

    def disparity(self) -> np.ndarray: ...  # (H, W) px, refined where the read refines


@dataclass(frozen=True)
class ClickStep:
    """One click's answer: mask (H, W) bool the object's mask after it; features
    (CHANNELS, SIZE, SIZE) the click refiner's input for the crop ``box`` (None where it did not run)."""

    mask: np.ndarray
    features: np.ndarray | None
    box: click_refiner.Box | None


@dataclass
class ClickSegmenter:
    """One object at a time over a predictor's current pair (see the module docstring)."""

    predictor: PairSource  # a Predictor with a pair set
    grabcut: bool = True  # after FIRST_GRABCUT clicks, GrabCut in a crop around the mask settles its boundary
    refiner: ClickRefiner | None | str = "shipped"  # the learned click refiner ("shipped": assets/'s, when present)
    probs: np.ndarray = field(init=False)  # (Q, H, W) float32 mask probabilities at the input resolution
    clicks: list[Click] = field(default_factory=list)
    previous: np.ndarray | None = field(default=None, init=False)  # the mask shown before the last click
    shown: np.ndarray | None = field(default=None, init=False)  # the mask the last click returned

    def __post_init__(self) -> None:
        # what the clicks read, copied now: the predictor may take another pair afterwards
        self.probs = np.ascontiguousarray(self.predictor.probabilities().numpy(), dtype=np.float32)
        self.left = self.predictor.left_image.copy()
        self.disparity = self.predictor.disparity().copy()  # refined, when the read refines
        self.objectness = self.probs.max(0)
        self._superpixels: np.ndarray | None = None
        if isinstance(self.refiner, str):
            self.refiner = shipped_refiner() if self.refiner == "shipped" else click_refiner.load_refiner(self.refiner)

    @property
    def shape(self) -> tuple[int, int]:
        return self.probs.shape[1:]

    def reset(self) -> None:
        """Forget the clicks: the next click starts the next object."""
        self.clicks = []
        self.previous = self.shown = None

    def click(self, row: float, col: float, positive: bool = True) -> np.ndarray:
        """Add a click at image pixel (row, col); returns the object's (H, W) bool mask after it."""
        return self.step(row, col, positive).mask

    def step(self, row: float, col: float, positive: bool = True, features: bool = False) -> ClickStep:
        """``click``, with what the click refiner read for it; features: compute that input even
        without a refiner (what its training records)."""
        h, w = self.shape
        r, c = int(round(row)), int(round(col))
        if not (0 <= r < h and 0 <= c < w):
            raise ValueError(f"click at ({row:.0f}, {col:.0f}) is outside the {w}x{h} image")
        self.clicks.append(Click(r, c, bool(positive)))
        self.previous = self.shown
        answer = self._answer(features)
        self.shown = answer.mask
        return answer

    def mask(self) -> np.ndarray:
        """The object's mask for the clicks so far (all False before a positive click): the proposal
        from INSTR's queries, then the click refiner on a crop around it where one is loaded."""
        return self._answer(False).mask

    def _answer(self, features: bool) -> ClickStep:
        """The mask for the clicks so far, with the refiner input where the refiner ran (or
        ``features`` asks for it after a positive click)."""
        mask, q = self.proposal()
        if not any(k.positive for k in self.clicks) or (self.refiner is None and not features):
            return ClickStep(mask, None, None)
        feats, box = self.refiner_input(mask, q)
        if self.refiner is not None:
            mask = self.refined(mask, feats, box)
        return ClickStep(mask, feats, box)

    def refiner_input(self, mask: np.ndarray, q: int | None) -> tuple[np.ndarray, click_refiner.Box]:
        """The click refiner's features of the crop around a proposal (query ``q``), the clicks and the
        mask shown before the last click (``previous``)."""
        clicks = [(k.row, k.col, k.positive) for k in self.clicks]
        box = click_refiner.crop_box(mask, clicks, self.shape)
        feats = click_refiner.features(self.left, self.disparity, self.objectness,
                                       self.probs[q] if q is not None else None, mask, clicks, box, self.previous)
        return feats, box

    def refined(self, mask: np.ndarray, feats: np.ndarray, box: click_refiner.Box) -> np.ndarray:
        """The refiner's mask from a proposal and its ``refiner_input``: after one click only near the
        proposal's boundary; every click keeps its side."""
        refined = click_refiner.refine(self.refiner, feats, box, mask, click_refiner.MARGIN)
        if len(self.clicks) == 1:  # one click: the refiner only moves the boundary
            band = round(FIRST_BAND * self.shape[1] / 640)
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band + 1, 2 * band + 1))
            near = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool) & ~cv2.erode(mask.astype(np.uint8), kernel).astype(bool)
            refined = np.where(near, refined, mask)
        return self._settle(refined, [k for k in self.clicks if k.positive], [k for k in self.clicks if not k.positive])

    def proposal(self) -> tuple[np.ndarray, int | None]:
        """The mask from INSTR's queries (and GrabCut) for the clicks so far, and the query it follows
        (None where no query fires at the first positive click)."""
        pos = [k for k in self.clicks if k.positive]
        neg = [k for k in self.clicks if not k.positive]
        if not pos:
            return np.zeros(self.shape, bool), None
        q = self._best_query(pos, neg)
        mask = self._query_mask(q, pos, neg) if q is not None else np.zeros(self.shape, bool)
        if mask[pos[0].row, pos[0].col]:
            mask = self._split_merge(mask, pos[0])
        for k in pos:  # what the chosen query misses: another query, else the surface around the click
            if not mask[k.row, k.col]:
                mask |= self._cover(k, neg, mask)
        if (self.grabcut and len(self.clicks) > FIRST_GRABCUT) or (len(pos) > 1 and any(not mask[k.row, k.col] for k in pos)):
            mask = self._grabcut(mask, pos, neg)
        keep = np.zeros(self.shape, bool)
        for k in pos:
            keep[k.row, k.col] = True
        for k in neg:
            if mask[k.row, k.col]:
                mask &= ~(self._cut(k, pos) & ~keep)  # never the positive clicks' own pixels
        return _keep_clicked(mask, pos), q

    @staticmethod
    def _settle(mask: np.ndarray, pos: list[Click], neg: list[Click]) -> np.ndarray:
        """Every click keeps its side: a positive click's pixel in, a negative one's out; only the
        pieces that hold a positive click stay."""
        mask = mask.copy()
        for k in neg:
            mask[k.row, k.col] = False
        for k in pos:
            mask[k.row, k.col] = True
        return _keep_clicked(mask, pos)

    def _split_merge(self, mask: np.ndarray, first: Click) -> np.ndarray:
        """A query that holds several objects (or an object and the table): where its piece under the
        first click is many times the smooth surface the click lies on, only what lies near that
        surface stays."""
        piece = _component(mask, first)
        surface = self._surface(first)
        area = int(surface.sum())
        if area < 0.002 * surface.size or piece.sum() < MERGED * area:
            return mask
        near = cv2.dilate(surface.astype(np.uint8), np.ones((9, 9), np.uint8), iterations=2).astype(bool)
        return (mask & ~piece) | (piece & near)

    def _cut(self, k: Click, pos: list[Click]) -> np.ndarray:
        """What a negative click inside the mask takes out: another query's object where one holds the
        pixel, else the surface under it (the table, a neighbour) unless a positive click lies on that
        surface too, else its superpixel."""
        at = self.probs[:, k.row, k.col]
        others = [q for q in np.nonzero(at > 0.5)[0] if not any(self.probs[q, c.row, c.col] > 0.5 for c in pos)]
        if others:
            return _component(self.probs[others].max(0) > 0.5, k)
        surface = self._surface(k)
        if surface[k.row, k.col] and not any(surface[c.row, c.col] for c in pos):
            return surface
        return self._superpixel(k)

    # ------------------------------------------------------------------------------------ queries
    def _best_query(self, pos: list[Click], neg: list[Click]) -> int | None:
        """The query whose probabilities explain the clicks best (log-likelihood of positives inside and
        negatives outside), or None where no query fires at the first positive click."""
        first = pos[0]
        at = self.probs[:, first.row, first.col]
        if at.max() < FIRES:
            return None
        p_pos = np.stack([self.probs[:, k.row, k.col] for k in pos], 1).clip(EPS, 1 - EPS)
        score = np.log(p_pos).sum(1)
        if neg:
            p_neg = np.stack([self.probs[:, k.row, k.col] for k in neg], 1).clip(EPS, 1 - EPS)
            score += np.log(1 - p_neg).sum(1)
        score[at < FIRES] = -np.inf  # the object is a query that fires at its first click
        return int(np.argmax(score))

    def _query_mask(self, q: int, pos: list[Click], neg: list[Click]) -> np.ndarray:
        """Query ``q``'s probability above a threshold the clicks set: 0.5, lowered below the positives'
        values (to take a missed part in), raised above the negatives' (to let an extra part go)."""
        p = self.probs[q]
        t = 0.5
        inside = [p[k.row, k.col] for k in pos if p[k.row, k.col] >= FIRES]
        if inside:
            t = min(t, 0.9 * min(inside))
        outside = [p[k.row, k.col] for k in neg]
        ceiling = min(inside) if inside else 1.0
        if outside and t <= max(outside) < ceiling - 0.1:  # the negatives fall out, never a positive
            t = 0.5 * (max(outside) + ceiling)
        return p > t

    def _cover(self, k: Click, neg: list[Click], current: np.ndarray) -> np.ndarray:
        """The part to add for a positive click the mask misses."""
        at = self.probs[:, k.row, k.col]
        q = int(np.argmax(at))
        part = self._surface(k)  # the surface around the click, and the query strongest there
        if at[q] >= FIRES:
            query = self.probs[q] > min(0.5, 0.9 * at[q])
            part = query if query.sum() > 4 * max(1, part.sum()) else (part | query)
        for n in neg:  # a negative click keeps its pixel out of what is added
            if part[n.row, n.col]:
                part &= ~self._superpixel(n)
        return _component(part, k) if part[k.row, k.col] else part & False

    # ------------------------------------------------------------------------------- image cues
    def _grabcut(self, mask: np.ndarray, pos: list[Click], neg: list[Click]) -> np.ndarray:
        """GrabCut in a crop around the mask and the clicks: the mask as probable foreground, the
        clicks as sure foreground and background (a few tens of ms on the crop)."""
        h, w = self.shape
        rows = [k.row for k in pos] + ([int(v) for v in np.nonzero(mask.any(1))[0][[0, -1]]] if mask.any() else [])
        cols = [k.col for k in pos] + ([int(v) for v in np.nonzero(mask.any(0))[0][[0, -1]]] if mask.any() else [])
        pad = max(8, round(24 * w / 640))
        y0, y1 = max(0, min(rows) - pad), min(h, max(rows) + pad + 1)
        x0, x1 = max(0, min(cols) - pad), min(w, max(cols) + pad + 1)
        crop = mask[y0:y1, x0:x1]
        gc = np.where(crop, cv2.GC_PR_FGD, cv2.GC_PR_BGD).astype(np.uint8)
        radius = max(2, round(4 * w / 640))
        for k, v in [(k, cv2.GC_FGD) for k in pos] + [(k, cv2.GC_BGD) for k in neg]:
            if y0 <= k.row < y1 and x0 <= k.col < x1:
                cv2.circle(gc, (k.col - x0, k.row - y0), radius, int(v), -1)
        bgr = np.ascontiguousarray(self.left[y0:y1, x0:x1, ::-1])
        bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
        cv2.setRNGSeed(0)  # GrabCut's k-means draws from OpenCV's global RNG: the same clicks give the same mask
        try:
            cv2.grabCut(bgr, gc, None, bgd, fgd, 3, cv2.GC_INIT_WITH_MASK)
        except cv2.error:  # a crop GrabCut cannot model (one colour): keep the mask
            return mask
        out = mask.copy()
        out[y0:y1, x0:x1] = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
        return out

    def _superpixel(self, k: Click) -> np.ndarray:
        if self._superpixels is None:  # once per pair, on the first negative click that needs it
            self._superpixels = tools.superpixels(self.left, n_segments=1200, compactness=10.0)
        return self._superpixels == self._superpixels[k.row, k.col]

    def _surface(self, k: Click) -> np.ndarray:
        """Where no query fires: the smooth-disparity, similar-colour surface around the click, at most
        a tenth of the image (the refined disparity, ``tools.stereo_fill``)."""
        h, w = self.shape
        scale = w / 640
        for tighten in (1.0, 0.7, 0.5):
            region = tools.stereo_fill(self.disparity, (k.col, k.row), self.left,
                                       max_step=0.4 * scale * tighten, max_total=4.0 * scale * tighten,
                                       color_tol=20.0 * tighten)
            if region.mean() <= 0.1:
                return region
        return self._superpixel(k)


def _component(mask: np.ndarray, k: Click) -> np.ndarray:
    """The 8-connected piece of ``mask`` that holds the click."""
    _, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    return labels == labels[k.row, k.col]


def _keep_clicked(mask: np.ndarray, pos: list[Click]) -> np.ndarray:
    """Only the 8-connected pieces of the mask that hold a positive click."""
    if not mask.any():
        return mask
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    for k in pos:
        if labels[k.row, k.col]:
            keep[labels[k.row, k.col]] = True
    return keep[labels]
