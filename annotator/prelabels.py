"""INSTR's predicted masks as new instances, without touching what the user has labelled.

A pre-label takes only unlabelled pixels unless the user paints over other instances, like every other
tool. One that mostly covers an instance already in the document (the user labelled that object, or
accepted this pre-label before) is skipped, and so is one that would keep only slivers. All the
pre-labels of one accept are one undo step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .document import Document

COVERS = 0.5  # a pre-label over this share of an instance (or with this share of itself labelled) is that object
MIN_PIECE_PX = 20  # pieces of a pre-label left smaller than this, or than MIN_PIECE_SHARE of it, are slivers
MIN_PIECE_SHARE = 0.05


@dataclass
class PrelabelResult:
    added: list[int] = field(default_factory=list)  # new instance ids, in the order they were added
    labelled: int = 0  # skipped: mostly over an instance already in the document
    slivers: int = 0  # skipped: only slivers of unlabelled pixels left

    def summary(self) -> str:
        parts = [f"{len(self.added)} added"]
        if self.labelled:
            parts.append(f"{self.labelled} skipped (already labelled)")
        if self.slivers:
            parts.append(f"{self.slivers} skipped (only slivers left unlabelled)")
        return "pre-labels: " + ", ".join(parts)


def covers_instance(mask: np.ndarray, doc: Document) -> bool:
    """Whether a predicted mask is an object the document already has: it covers most of an
    instance, or most of its own pixels are labelled already."""
    area = int(mask.sum())
    labelled = np.zeros(doc.shape, bool)
    for inst in doc.instances:
        own = int(inst.mask.sum())
        if own and (mask & inst.mask).sum() >= COVERS * own:
            return True
        labelled |= inst.mask
    return area > 0 and (mask & labelled).sum() >= COVERS * area


def drop_slivers(region: np.ndarray) -> np.ndarray:
    """The region without its 8-connected pieces too small to be part of an object."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(region.astype(np.uint8), connectivity=8)
    if n <= 1:
        return region
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.zeros(n, bool)
    keep[1:] = areas >= max(MIN_PIECE_PX, MIN_PIECE_SHARE * areas.sum())
    return keep[labels]


def place_prelabels(doc: Document, masks: list[np.ndarray], paint_over: bool = False,
                    label: str = "instr prediction") -> PrelabelResult:
    """Add each predicted (H, W) bool mask as an instance (in front), in one undo step.

    paint_over False: a new instance takes only pixels no instance holds (the ones added before it
    in this call included). True: it takes its whole mask and, being in front, owns the overlap."""
    result = PrelabelResult()
    with doc.action("prelabel", "accept pre-labels") as act:
        for m in masks:
            m = np.asarray(m, bool)
            if covers_instance(m, doc):
                result.labelled += 1
                continue
            region = m
            if not paint_over:
                labelled = np.zeros(doc.shape, bool)
                for inst in doc.instances:
                    labelled |= inst.mask
                region = drop_slivers(m & ~labelled)
            if not region.any():
                result.slivers += 1
                continue
            result.added.append(doc.add_instance(label, mask=region).id)
        n = len(result.added)
        act.what = f"accept {n} pre-label{'s' * (n != 1)} (instance{'s' * (n != 1)} {', '.join(map(str, result.added))})"
    return result
