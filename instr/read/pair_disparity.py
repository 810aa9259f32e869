"""One stereo pair's disparity outputs at the input resolution, each computed once on first use.

The network's estimate lives at its own (stride-1 of the network input) resolution and in units
of the training camera (``instr/model/disparity.py``). ``PairDisparity`` turns it into what a user
asks a ``Predictor`` for: the disparity in pixels of the user's camera at the image's size (the
main pass's, or the mean of the main and mirrored passes' estimates, ``instr/read/mirror.py``), refined
photometrically when asked (``instr/read/photometric.py``), and the two passes' disagreement.

The refinement completes what the search could not pin from the masks, in two steps: ``read``
from the network's own (the background planes for the pixels no mask claims, the objects' planes
for each instance), which the mask refiner reads; then ``disparity`` from the final masks the
refiner made (``RefineSettings.final_masks``), whose edges are finer.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from instr.read.background_planes import complete_background
from instr.read.mirror import disagreement_at
from instr.read.object_planes import complete_objects
from instr.read.photometric import RefineSettings, Search, search_disparity, to_gray


@dataclass
class PairDisparity:
    """combined: (1, 1, h, w) the predictor's network-unit disparity (the main pass's, or its mean
    with the mirrored one); main / mirrored: the two passes' own estimates when the mirrored pass
    ran (the mirrored one at each left pixel's match), else None; scale: network units -> pixels
    of the camera at the image's width; size: the image's (H, W); left / right: the HxWx3 uint8
    views, for the refinement; refine: its settings, or None for the network's disparity;
    background: () -> (H, W) bool the pixels no mask claims, for the background planes
    (``instr/read/background_planes.py``; None: no planes); objects: () -> (H, W) int instance ids
    before edge snapping, for the objects' planes (``instr/read/object_planes.py``; None: none);
    final: () -> (H, W) int the final instance ids (after edge snapping and the mask refiner, which
    read ``read``), for the second completion (``RefineSettings.final_masks``; None: none)."""

    combined: torch.Tensor
    main: torch.Tensor | None
    mirrored: torch.Tensor | None
    scale: float
    size: tuple[int, int]
    left: np.ndarray
    right: np.ndarray
    refine: RefineSettings | None = None
    background: Callable[[], np.ndarray] | None = None
    objects: Callable[[], np.ndarray] | None = None
    final: Callable[[], np.ndarray] | None = None
    _cache: dict[str, np.ndarray | None] = field(default_factory=dict, repr=False)
    # what ``read`` computed that ``_final`` starts from: the search, the background, the grey views
    _found: Search | None = field(default=None, repr=False)
    _background: np.ndarray | None = field(default=None, repr=False)
    _gray: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    def network(self) -> np.ndarray:
        """(H, W) float32 px: the network's disparity, before any refinement (a copy)."""
        if "network" not in self._cache:
            d = self.combined
            if d.shape[-2:] != self.size:
                d = F.interpolate(d, size=self.size, mode="bilinear", align_corners=False)
            self._cache["network"] = (d[0, 0] * self.scale).numpy().astype(np.float32)
        return self._cache["network"].copy()

    def read(self) -> tuple[np.ndarray, np.ndarray | None]:
        """The refinement from the network's own masks: (disparity (H, W) float32 px, planar (H, W)
        bool: the pixels the background planes set, None without the refinement); copies. What
        the mask refiner reads; ``disparity`` is the same until the final masks complete it."""
        if self.refine is None:
            return self.network(), None
        self._read()
        return self._cache["read"].copy(), self._cache["planar_read"].copy()

    def _read(self) -> None:
        """Computes ``read``'s outputs into the cache once (refinement on)."""
        assert self.refine is not None
        if "read" not in self._cache:
            left, right, network = to_gray(self.left), to_gray(self.right), self.network()
            found = search_disparity(left, right, network, self.refine.radius, self.refine)
            disparity, planar = found.refined, np.zeros(self.size, bool)
            background = self.background() if self.refine.planes and self.background is not None else None
            if background is not None:
                disparity, planar = complete_background(left, right, network, found, background, self.refine)
            self._cache["background_read"] = disparity  # before the objects' planes, for ``_final``
            if self.refine.object_planes and self.objects is not None:
                disparity, _ = complete_objects(disparity, found.accepted, self.objects(), self.refine, (left, right))
            self._cache["read"], self._cache["planar_read"] = disparity, planar
            self._found, self._background, self._gray = found, background, (left, right)

    def matched(self) -> np.ndarray | None:
        """(H, W) bool: the pixels whose own photometric search around the network's disparity was
        accepted (``photometric.search_disparity``); None without the refinement."""
        if self.refine is None:
            return None
        self._read()
        assert self._found is not None
        return self._found.accepted.copy()

    def disparity(self) -> np.ndarray:
        """(H, W) float32 px, refined when ``refine`` says so (a copy: callers may write to it)."""
        if self.refine is None:
            return self.network()
        if "disparity" not in self._cache:
            self._cache["disparity"], self._cache["planar"] = self._final()
        return self._cache["disparity"].copy()

    def _final(self) -> tuple[np.ndarray, np.ndarray]:
        """``read`` completed again from the final masks (``RefineSettings.final_masks``), which are
        finer at object edges than the network's own: their pixels that the background planes set
        (edges the network's masks missed: the halo rule sends them to the table) keep the match
        the search found, and the objects' planes run on the final instances."""
        disparity, planar = self.read()
        assert self.refine is not None and planar is not None and self._found is not None
        if not self.refine.final_masks or self.final is None:
            return disparity, planar
        final = self.final()
        disparity = self._cache["background_read"].copy()
        if self._background is not None:
            restore = (final > 0) & self._background
            disparity[restore] = self._found.refined[restore]
            planar = planar & ~restore
        if self.refine.object_planes:
            disparity, _ = complete_objects(disparity, self._found.accepted, final, self.refine, self._gray)
        return disparity, planar

    def planar(self) -> np.ndarray | None:
        """(H, W) bool: the pixels whose ``disparity`` the background planes set (a plane's search
        or the plane itself); None without the refinement."""
        if self.refine is None:
            return None
        self.disparity()
        return self._cache["planar"].copy()

    def disagreement(self) -> np.ndarray | None:
        """(H, W) float32 |main - mirrored| px, NaN where only the left view sees the pixel
        (``mirror.disagreement``); None without the mirrored pass."""
        if self.main is None or self.mirrored is None:
            return None
        if "disagreement" not in self._cache:
            dis = disagreement_at(self.main, self.mirrored, self.size, self.scale)
            self._cache["disagreement"] = dis.numpy().astype(np.float32)
        return self._cache["disagreement"].copy()
