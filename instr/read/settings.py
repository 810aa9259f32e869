"""The read: everything a Predictor does to a stereo pair around the network, as one frozen object.

The stages, in the order a pair goes through them (``ReadSettings.stages`` names the ones a read runs):

1. the network on the pair at ``input_size``, and at each of ``extra_sizes`` (a scale ensemble);
2. the network on the mirrored pair (``mirror``: both views flipped and swapped, ``mirror.py``);
3. masks from decoder layer ``mask_layer``, or the matched mean of every layer (``ensemble``,
   ``layer_ensemble.py``), combined over the extra inputs and the mirrored pair;
4. the disparity refined around the network's (``refine``: ``photometric.py``, then the background's
   and each object's planes, ``background_planes.py``, ``object_planes.py``);
5. the masks snapped to the left image's edges (``snap_edges``, ``edges.py``) and refined with the
   refined disparity by a small learned net (``refine_masks``, ``mask_refiner.py``);
6. instances: thresholded, de-duplicated, each pixel to one instance (``postprocess.py``).

Weights carry their read in their config (``infer_size``, ``extra_sizes``, ``mirror_read``,
``mask_layer``, ``mask_ensemble``, ``photometric_refine``, and the mask refiner beside the model);
``ReadSettings.of_weights`` resolves it, with any of a caller's changes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from instr.model.presets import format_size, inference_size
from instr.read.layer_ensemble import ENSEMBLE
from instr.read.photometric import RefineSettings

# The config keys that hold a read (the rest of a config builds the network).
READ_KEYS = ("mask_layer", "mask_ensemble", "extra_sizes", "mirror_read", "photometric_refine")


@dataclass(frozen=True)
class ReadSettings:
    """input_size, extra_sizes: (H, W) network inputs; mask_layer: 0-based, the layer read or the one
    the ensemble is matched to (its query slots and attention); refine_masks: run the mask refiner the
    weights carry (it needs ``refine`` and ``snap_edges``: ``masks_refined``)."""

    input_size: tuple[int, int]
    extra_sizes: tuple[tuple[int, int], ...] = ()
    mirror: bool = False
    mask_layer: int = 0
    ensemble: bool = False
    refine: RefineSettings | None = None
    refine_masks: bool = False
    snap_edges: bool = True

    @classmethod
    def of_weights(cls, config: dict[str, Any], n_layers: int, has_refiner: bool = False, *,
                   input_size: tuple[int, int] | None = None, extra_sizes: list[tuple[int, int]] | None = None,
                   mirror: bool | None = None, layer: int | str | None = None, refine: bool | None = None,
                   refine_masks: bool | None = None, snap_edges: bool = True) -> ReadSettings:
        """The weights' own read (their ``config``, ``n_layers`` decoder layers, a mask refiner or
        not), with what the caller changes: each argument None keeps the weights' choice.

        input_size: ValueError for a size the network cannot take. extra_sizes: [] for none. layer:
        a decoder layer or ``ENSEMBLE``. refine: True without stored settings takes
        ``RefineSettings()``. refine_masks: False drops the carried refiner; True requires one
        (ValueError otherwise)."""
        if refine_masks and not has_refiner:
            raise ValueError("these weights carry no mask refiner: drop --refine-masks (instr train-refiner adds one)")
        return cls(input_size=inference_size(config, input_size),
                   extra_sizes=tuple(resolve_extra_sizes(config, extra_sizes)),
                   mirror=resolve_mirror(config, mirror),
                   mask_layer=mask_layer(config, n_layers, layer),
                   ensemble=mask_read(config, n_layers, layer) == ENSEMBLE,
                   refine=resolve_refine(config, refine),
                   refine_masks=has_refiner if refine_masks is None else bool(refine_masks),
                   snap_edges=bool(snap_edges))

    def changed(self, **changes: Any) -> ReadSettings:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return replace(self, **changes)

    @property
    def mask_read(self) -> int | str:
        """What masks are read from by default: ``ENSEMBLE`` or the layer."""
        return ENSEMBLE if self.ensemble else self.mask_layer

    @property
    def masks_refined(self) -> bool:
        """Whether the mask refiner runs: it reads the refined disparity and the snapped masks."""
        return self.refine_masks and self.refine is not None and self.snap_edges

    def stages(self) -> list[tuple[str, str]]:
        """(stage, what it does here) for each stage this read runs, in order."""
        out = [("network", f"one pass at {format_size(self.input_size)}"
                + "".join(f", one at {format_size(s)}" for s in self.extra_sizes))]
        if self.mirror:
            out.append(("mirrored pair", "the flipped, swapped pair in the same batch; its masks and "
                                         "disparity averaged in"))
        masks = (f"the matched mean of every decoder layer (matched to layer {self.mask_layer})" if self.ensemble
                 else f"decoder layer {self.mask_layer}")
        if self.extra_sizes or self.mirror:
            masks += ", averaged over " + " and ".join(
                (["the extra inputs"] if self.extra_sizes else []) + (["the mirrored pair"] if self.mirror else []))
        out.append(("masks", masks))
        if self.refine is not None:
            r = self.refine
            planes = [f"{r.planes} background planes"] if r.planes else []
            planes += ["each object's plane"] if r.object_planes else []
            out.append(("disparity refinement", f"search +-{r.radius} px, {r.window}x{r.window} patches"
                        + (", then " + " and ".join(planes) if planes else "")))
        if self.snap_edges:
            out.append(("edge snapping", "masks follow the left image's edges (guided filter)"))
        if self.masks_refined:
            out.append(("mask refiner", "a small learned net reads masks, image and refined disparity"))
        out.append(("instances", "thresholded, duplicates dropped, each pixel to one instance"))
        return out

    def describe(self) -> str:
        """One line: the stages' names, e.g. 'network 240x320+192x256+288x384 -> mirrored pair ->
        masks: mean of 3 layers -> disparity refinement -> edge snapping -> mask refiner'."""
        names = []
        for stage, _ in self.stages():
            if stage == "network":
                names.append("network " + "+".join(format_size(s) for s in (self.input_size, *self.extra_sizes)))
            elif stage == "masks":
                names.append("masks: " + ("mean of all layers" if self.ensemble else f"layer {self.mask_layer}"))
            elif stage != "instances":
                names.append(stage)
        return " -> ".join(names)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, as evaluation results and saved reads record it."""
        return {"input_size": list(self.input_size), "extra_sizes": [list(s) for s in self.extra_sizes],
                "mirror": self.mirror, "mask_layer": self.mask_layer, "mask_read": self.mask_read,
                "refine": self.refine.to_config() if self.refine else None, "refine_masks": self.masks_refined,
                "snap_edges": self.snap_edges}


def resolve_mirror(config: dict[str, Any], requested: bool | None = None) -> bool:
    """Whether the mirrored pair is read: ``requested``, else the config's ``mirror_read``."""
    return bool(config.get("mirror_read", False)) if requested is None else bool(requested)


def resolve_refine(config: dict[str, Any], requested: bool | None = None) -> RefineSettings | None:
    """The disparity refinement: None (requested) the config's ``photometric_refine``, False none, True
    the stored settings or ``RefineSettings()`` where none are stored."""
    stored = RefineSettings.from_config(config.get("photometric_refine"))
    return stored if requested is None else ((stored or RefineSettings()) if requested else None)


def resolve_extra_sizes(config: dict[str, Any], requested: list[tuple[int, int]] | None = None
                        ) -> list[tuple[int, int]]:
    """Further network inputs whose masks a predictor averages into its default read (a scale
    ensemble): ``requested`` ([] for none), else the config's ``extra_sizes`` (chosen per weights on
    training-split frames), else none. ValueError for a size the network cannot take."""
    sizes = (config.get("extra_sizes") or []) if requested is None else requested
    return [inference_size(config, (int(s[0]), int(s[1]))) for s in sizes]


def mask_layer(config: dict[str, Any], n_layers: int, requested: int | str | None = None) -> int:
    """The decoder layer (0-based) whose masks a predictor reads: ``requested``, else the config's
    ``mask_layer`` (chosen per weights on training-split frames), else the last one, as published.
    With the ensemble (``requested`` ``ENSEMBLE``) this is the layer the others are matched to.
    Raises ValueError for a layer the network does not have."""
    if requested == ENSEMBLE:
        requested = None
    if isinstance(requested, str):
        raise ValueError(f"decoder layer {requested!r}: expected an index or {ENSEMBLE!r}")
    layer = requested if requested is not None else config.get("mask_layer", n_layers - 1)
    if not -n_layers <= int(layer) < n_layers:
        raise ValueError(f"decoder layer {layer} out of range: this network has {n_layers} (0-{n_layers - 1})")
    return int(layer) % n_layers


def mask_read(config: dict[str, Any], n_layers: int, requested: int | str | None = None) -> int | str:
    """What a predictor's masks come from by default: ``ENSEMBLE`` (the matched mean of every decoder
    layer, ``layer_ensemble.py``) when requested, or with nothing requested when the config says
    ``mask_ensemble`` (chosen per weights on training-split frames); else ``mask_layer``'s layer."""
    if requested == ENSEMBLE or (requested is None and config.get("mask_ensemble", False)):
        return ENSEMBLE
    return mask_layer(config, n_layers, requested)


def read_phrase(ensemble: bool, layer: int | None) -> str:
    """How command output names where masks come from: ', masks from decoder layer K', ', masks
    the matched mean of all decoder layers (matched to decoder layer K)', or '' for no stored layer."""
    if ensemble:
        return ", masks the matched mean of all decoder layers" + ("" if layer is None else
                                                                  f" (matched to decoder layer {layer})")
    return "" if layer is None else f", masks from decoder layer {layer}"
