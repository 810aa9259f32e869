"""A stateful predictor: set a stereo pair once, then ask for masks, attention, disparity, points.

numpy at the edges (HxWx3 uint8 RGB in; HxW maps at the input resolution out), torch inside.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from instr.camera import Camera
from instr.image_io import ImageError, to_rgb_uint8
from instr.model.correlation import TRAIN_BASELINE, TRAIN_FOCAL
from instr.model.fusion import channels_last_stem, fuse_for_inference, inplace_batchnorm
from instr.model.memory import keep_freed_memory
from instr.model.network import INSTR, INSTROutput
from instr.model.precision import autocast, cast_weights_bf16, resolve_precision
from instr.model.preprocess import preprocess
from instr.model.presets import inference_size
from instr.palette import instance_colors
from instr.read.layer_ensemble import ENSEMBLE, ensemble_logits
from instr.read.mask_reads import SIZES, MaskReads
from instr.read.mask_refiner import MaskRefiner
from instr.read.mirror import mirrored_inputs, read_back
from instr.read.pair_disparity import PairDisparity
from instr.read.postprocess import Instances
from instr.read.result import ReadResult
from instr.read.settings import ReadSettings, resolve_extra_sizes, resolve_mirror, resolve_refine
from instr.weights import load_model_and_refiner

__all__ = ["ENSEMBLE", "SIZES", "Prediction", "Predictor", "ReadSettings"]

@dataclass
class Prediction:
    """Everything at the input resolution. instances: (H, W) uint8, 0 = background, k+1 = masks[k];
    masks (K, H, W) bool; scores (K,); query_ids (K,); disparity (H, W) float32 px; depth (H, W) m."""

    instances: np.ndarray
    masks: np.ndarray
    scores: np.ndarray
    query_ids: np.ndarray
    disparity: np.ndarray
    depth: np.ndarray
    camera: Camera
    latency_ms: float


class _ReadField:
    """A field of the predictor's ``read``, read and set through the predictor."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Predictor | None, owner: type | None = None) -> Any:
        if obj is None:
            return self
        value = getattr(obj.read, self.name)
        return list(value) if self.name == "extra_sizes" else value

    def __set__(self, obj: Predictor, value: Any) -> None:
        obj.read = obj.read.changed(**{self.name: tuple(value) if self.name == "extra_sizes" else value})


class Predictor(MaskReads):
    """INSTR inference on one stereo pair at a time. Thread-safe: one lock per model. The mask reads
    (logits, probabilities, instances) are ``MaskReads``'s (``instr/read/mask_reads.py``)."""

    def __init__(self, model: INSTR, config: dict[str, Any], read: ReadSettings | None = None, *,
                 device: str = "cpu", precision: str = "fp32", name: str = "", fuse: bool | None = None,
                 mask_refiner: MaskRefiner | None = None, **changes: Any) -> None:
        """read: what is done to each pair around the network (``instr/read/settings.py``); None:
        the weights' own read (``ReadSettings.of_weights`` of ``config``), with ``changes`` to it
        (input_size, extra_sizes, mirror, layer, refine, refine_masks, snap_edges). ValueError for a
        read the network cannot run.
        fuse: fold BatchNorm into the convs and the axial attention (``instr/model/fusion.py``; the same
        function up to float rounding, faster; the model is then for inference only). None (default)
        fuses except for the paper preset in fp32, which stays bit-close to the published arithmetic
        (its parity test; on the chaotic parity weights folding alone moves logits by ~0.5).
        mask_refiner: refines the default read's masks with the refined disparity (``masks_refined``,
        ``instr/read/mask_refiner.py``); ``load`` passes the one the weights carry."""
        keep_freed_memory()  # no page faults on each pass's large activations (instr/model/memory.py)
        self.model = model.eval().to(device)
        self.config = config
        self.device = device
        self.precision = resolve_precision(precision, device)
        if fuse is None:
            fuse = not (config.get("preset") == "paper" and self.precision == "fp32")
        if fuse:
            fuse_for_inference(self.model)
        else:
            inplace_batchnorm(self.model)  # bit-identical, fewer allocations
            channels_last_stem(self.model, keep=False)  # bit-identical, fewer layout copies
        if self.precision == "bf16":
            cast_weights_bf16(self.model)  # it only runs under bf16 autocast from here on
        self.fused = fuse
        self.name = name
        n_layers = len(self.model.transformer.decoder.layers)
        if read is not None and changes:
            raise TypeError("pass a ReadSettings or changes to the weights' read, not both")
        self.read = read or ReadSettings.of_weights(config, n_layers, mask_refiner is not None, **changes)
        self._mask_refiner = None if mask_refiner is None else mask_refiner.eval()
        self.lock = threading.Lock()
        self._out: INSTROutput | None = None
        self._left: np.ndarray | None = None
        self._right: np.ndarray | None = None
        self._camera: Camera | None = None
        self._pair: tuple[torch.Tensor, torch.Tensor] | None = None
        self._probs_cache: dict[int | str, torch.Tensor] = {}
        self._half_cache: dict[int | str, torch.Tensor] = {}
        self._instances_cache: dict[tuple, Instances] = {}
        self._ensemble: torch.Tensor | None = None
        self._size_reads: list[torch.Tensor] = []  # the extra inputs' default reads, at the main resolution
        self._sizes_read: torch.Tensor | None = None
        self._mirror_disparity: torch.Tensor | None = None  # the mirrored pass's, at the left pixels' matches
        self._disparities: PairDisparity | None = None  # this pair's disparity outputs
        self.latency_ms = 0.0
        if self.precision == "bf16":
            self.model = self.model.to(memory_format=torch.channels_last)

    # The read's fields, as the mask reads and callers use them; ``self.read`` holds them, and
    # assigning one (``predictor.refine = ...``) replaces the read with that field changed.
    input_size = _ReadField()
    extra_sizes = _ReadField()
    mirror = _ReadField()
    refine = _ReadField()
    mask_layer = _ReadField()
    snap_edges = _ReadField()
    mask_read = property(lambda self: self.read.mask_read)

    @property
    def mask_refiner(self) -> MaskRefiner | None:
        return self._mask_refiner

    @mask_refiner.setter
    def mask_refiner(self, refiner: MaskRefiner | None) -> None:
        """A refiner given (or taken away) after loading runs in (or leaves) the read."""
        self._mask_refiner = None if refiner is None else refiner.eval()
        self.read = self.read.changed(refine_masks=refiner is not None)

    def set_input_size(self, size: tuple[int, int] | None) -> None:
        """Resize pairs to (H, W) for the network from the next ``set_stereo_pair`` on; None: the
        weights' default. ValueError for a size the network cannot take."""
        self.read = self.read.changed(input_size=inference_size(self.config, size))

    def set_extra_sizes(self, sizes: list[tuple[int, int]] | None) -> None:
        """From the next ``set_stereo_pair`` on, also run the network at these (H, W) inputs and
        average their masks into the default read (``layer=None``): each size's read (``mask_read``)
        resized to the main input's resolution, its queries matched to the main read's
        (``layer_ensemble.matched_mean``), a scale ensemble at one network pass per size. Explicit
        layers, attention and disparity stay the main input's. None: the weights' own, []: none.
        ValueError for a size the network cannot take."""
        self.read = self.read.changed(extra_sizes=tuple(resolve_extra_sizes(self.config, sizes)))

    def set_mirror(self, mirror: bool | None) -> None:
        """From the next ``set_stereo_pair`` on, also run the network on the mirrored pair (both views
        flipped and swapped, ``instr/read/mirror.py``) at the main input: ``disparity`` becomes the mean of
        both views' estimates, and the mirrored masks, warped back to the left view with it, are
        averaged into the default read like an extra size's. Explicit layers and attention stay the
        main input's. None: the weights' own (the config's ``mirror_read``)."""
        self.read = self.read.changed(mirror=resolve_mirror(self.config, mirror))

    def set_refine(self, refine: bool | None) -> None:
        """Whether ``disparity`` (and depth, point clouds) moves each pixel's network estimate to the
        best-matching right-view patch within a few pixels (``instr/read/photometric.py``), from the next
        ``set_stereo_pair`` on. None: the weights' own (the config's ``photometric_refine``, with its
        settings); True without stored settings: ``RefineSettings()``."""
        self.read = self.read.changed(refine=resolve_refine(self.config, refine))

    @classmethod
    def load(cls, weights: str | Path = "lite", read: ReadSettings | None = None, *, device: str = "cpu",
             precision: str = "fp32", fuse: bool | None = None, **changes: Any) -> Predictor:
        """Shipped weights by name ("lite"), our checkpoint, or the released .pth (raw or Lightning),
        with the mask refiner the file carries, if any, and the read it carries with ``changes``
        (``ReadSettings.of_weights``; refine_masks False: without the refiner; True: the file must
        carry one, ValueError otherwise)."""
        model, config, _, mask_refiner = load_model_and_refiner(weights)
        if changes.get("refine_masks") and mask_refiner is None:
            raise ValueError(f"{weights} carries no mask refiner: drop --refine-masks (instr train-refiner adds one)")
        if changes.get("refine_masks") is False:
            mask_refiner = None
        return cls(model, config, read, device=device, precision=precision, name=str(weights), fuse=fuse,
                   mask_refiner=mask_refiner, **changes)

    # ----------------------------------------------------------------------------------- input
    def set_stereo_pair(self, left: np.ndarray, right: np.ndarray, camera: Camera | None = None,
                        decode: str = "mask") -> None:
        """Run the network on a rectified pair (HxWx3 uint8 RGB each, any size, same size).

        camera: the left camera at this image size (or any size: it is rescaled); default the
        training camera scaled to the image. decode: "mask" (what ``mask_read`` needs: the
        ``mask_layer`` only, or every layer for the ensemble) or "all" decoder layers (any layer asked
        for later that was not decoded runs the pair again).
        """
        left = to_rgb_uint8(left, "left image")
        right = to_rgb_uint8(right, "right image")
        if left.shape != right.shape:
            raise ImageError(f"left is {left.shape[1]}x{left.shape[0]} but right is {right.shape[1]}x{right.shape[0]}")
        h, w = left.shape[:2]
        camera = Camera.preset("train", w, h) if camera is None else camera
        if (camera.width, camera.height) != (w, h):
            camera = camera.scaled(w, h)
        self._left, self._right, self._camera = left, right, camera
        self._guide: torch.Tensor | None = None
        self._pair = (preprocess(left, self.input_size).to(self.device),
                      preprocess(right, self.input_size).to(self.device))
        self._run(decode)

    def set_camera(self, camera: Camera) -> None:
        """Re-adapt the correlation layers to another camera and run the current pair again."""
        if self._left is None:
            raise RuntimeError("set_stereo_pair first")
        h, w = self._left.shape[:2]
        self._camera = camera.scaled(w, h)
        self._run("all" if self._out is not None and len(self._out.layers) > 1 else "mask")

    def _run(self, decode: str, extra_too: bool = True) -> None:
        """extra_too False: the same pair again for more decoder layers; the extra inputs' reads,
        which do not depend on the main input's decode, are kept."""
        assert self._pair is not None and self._camera is not None
        t0 = time.perf_counter()
        with self.lock, torch.inference_mode(), autocast(self.precision, self.device):
            # the read's stages 1-3 (instr/read/settings.py): the network on the pair, the mirrored
            # pair and the extra inputs, each pass's masks read; the disparity's and the masks' later
            # stages run when first asked for (PairDisparity, MaskReads)
            self.model.adapt_to_intrinsics(self._camera.focal_640, self._camera.baseline)
            single = decode == "mask" and self.mask_read != ENSEMBLE
            left, right = self._pair
            mirror_now = extra_too and self.mirror
            if mirror_now:  # the mirrored pair rides in the main pass's batch (same size and camera)
                ml, mr = mirrored_inputs(left, right)
                left, right = torch.cat([left, ml]), torch.cat([right, mr])
            both = self._network(left, right, decode=[self.mask_layer] if single else "all")
            out = both.item(0)
            main_disparity = out.disparity.float()  # (1, 1, h, w) network units
            reads, mirror_disparity = self._size_reads, self._mirror_disparity
            if extra_too:
                main = tuple(out.logits.shape[-2:])
                reads = [self._read(self._network(preprocess(self._left, size), preprocess(self._right, size),
                                                  self._read_decode(), disparity=False), main)
                         for size in self.extra_sizes]
                mirror_disparity = None
                if mirror_now:
                    read, mirror_disparity = self._mirrored_read(main, main_disparity, both.item(1))
                    reads.append(read)
        disparity = main_disparity
        if mirror_disparity is not None:  # the two views' estimates of the same left-view pixel
            disparity = 0.5 * (disparity + mirror_disparity)
        self._out = INSTROutput(out.logits.float(), out.layers, disparity, [a.float() for a in out.attention])
        self._size_reads, self._sizes_read, self._mirror_disparity = reads, None, mirror_disparity
        self._disparities = PairDisparity(
            disparity, None if mirror_disparity is None else main_disparity, mirror_disparity,
            self._disparity_scale(), (self.camera.height, self.camera.width), self.left_image, self.right_image,
            self.refine, self.unclaimed_pixels, self.network_instances, lambda: self.instances().instances)
        self._probs_cache, self._half_cache, self._instances_cache = {}, {}, {}
        self._ensemble = None
        self.latency_ms = (time.perf_counter() - t0) * 1000

    def _network(self, left: torch.Tensor, right: torch.Tensor, decode: str | list[int],
                 disparity: bool = True) -> INSTROutput:
        """One pass over preprocessed (B, 3, h, w) views, in the layout this precision runs in;
        disparity False: the masks alone (``INSTR.forward``)."""
        left, right = left.to(self.device), right.to(self.device)
        if self.precision == "bf16":
            left, right = (t.contiguous(memory_format=torch.channels_last) for t in (left, right))
        return self.model(left, right, decode=decode, disparity=disparity)

    def _read_decode(self) -> str | list[int]:
        """The decoder layers the default read (``mask_read``) needs."""
        return "all" if self.mask_read == ENSEMBLE else [self.mask_layer]

    def _read(self, out: INSTROutput, main: tuple[int, int]) -> torch.Tensor:
        """(Q, h, w) the default read (``mask_read``) of a batch-1 pass, resized to the main input's (h, w)."""
        logits = out.logits[0].float()
        layer = out.layers.index(self.mask_layer)
        read = ensemble_logits(logits, layer) if self.mask_read == ENSEMBLE else logits[layer]
        return F.interpolate(read[None], size=main, mode="bilinear", align_corners=False)[0]

    def _mirrored_read(self, main: tuple[int, int], disparity: torch.Tensor,
                       mirrored: INSTROutput) -> tuple[torch.Tensor, torch.Tensor]:
        """The mirrored pair's pass, brought to the left view (``mirror.read_back``): (Q, h, w) its
        default read and its right-view disparity at each left pixel's match. disparity: (1, 1, h',
        w') the main pass's, in network units."""
        to_px = self._disparity_scale() / self.camera.width  # network units -> pixels per unit of map width
        return read_back(self._read(mirrored, main), mirrored.disparity.float(), disparity, to_px)

    # ---------------------------------------------------------------------------------- output
    @property
    def left_image(self) -> np.ndarray:
        if self._left is None:
            raise RuntimeError("set_stereo_pair first")
        return self._left

    @property
    def right_image(self) -> np.ndarray:
        if self._right is None:
            raise RuntimeError("set_stereo_pair first")
        return self._right

    @property
    def camera(self) -> Camera:
        if self._camera is None:
            raise RuntimeError("set_stereo_pair first")
        return self._camera

    @property
    def num_layers(self) -> int:
        return len(self._require().attention)

    def _require(self) -> INSTROutput:
        if self._out is None:
            raise RuntimeError("set_stereo_pair first")
        return self._out

    def disparity(self) -> np.ndarray:
        """(H, W) float32 disparity in pixels of this camera at the input resolution: the main
        pass's, or with the mirrored pass (``mirror``) the mean of the left view's estimate and the
        right view's at each left pixel's match, which are two estimates of the same surface point;
        with ``refine``, then moved to the best-matching right patch near it (``instr/read/photometric.py``)."""
        self._require()
        assert self._disparities is not None
        return self._disparities.disparity()

    def network_disparity(self) -> np.ndarray:
        """(H, W) float32 px: ``disparity`` before the photometric refinement (the same map when
        ``refine`` is None), to compare the two."""
        self._require()
        assert self._disparities is not None
        return self._disparities.network()

    def refiner_disparity(self) -> tuple[np.ndarray, np.ndarray | None]:
        """What the mask refiner reads of the disparity: (H, W) float32 px completed from the
        network's own masks, and the pixels its background planes set (None without the
        refinement): ``PairDisparity.read``, before the final masks complete it again."""
        self._require()
        assert self._disparities is not None
        return self._disparities.read()

    def matched_pixels(self) -> np.ndarray | None:
        """(H, W) bool: the pixels whose photometric search around the network's disparity found an
        accepted match (``instr/read/photometric.py``); None without the refinement."""
        self._require()
        assert self._disparities is not None
        return self._disparities.matched()

    def planar_pixels(self) -> np.ndarray | None:
        """(H, W) bool: the pixels whose ``disparity`` the background planes set
        (``instr/read/background_planes.py``); None without the refinement."""
        self._require()
        assert self._disparities is not None
        return self._disparities.planar()

    def disparity_disagreement(self) -> np.ndarray | None:
        """(H, W) float32 |main pass - mirrored pass| disparity in pixels of this camera, a per-pixel
        confidence like a left-right check (``mirror.disagreement``); NaN where a left pixel's match
        lies outside the right view, so only one estimate exists. None without the mirrored pass."""
        self._require()
        assert self._disparities is not None
        return self._disparities.disagreement()

    def _disparity_scale(self) -> float:
        """Network disparity units -> pixels of this camera at its width. The adapted network
        regresses the training camera's disparity for the depth it sees (depth = f_t*b_t / d_net):
        rescale to this camera (f*b, f at this width)."""
        return self.camera.fx * self.camera.baseline / (TRAIN_FOCAL * TRAIN_BASELINE)

    def depth(self) -> np.ndarray:
        """(H, W) float32 depth in metres; 0 where the disparity is zero or negative."""
        return self.camera.disparity_to_depth(self.disparity())

    def snapshot(self) -> ReadResult:
        """Everything the read of the last pair produced, as one immutable ``ReadResult`` (numpy
        copies): every decoder layer's masks and attention, the combined and refined masks of the
        default read, the refined disparity (computed here if it was not yet) and its confidence. It
        answers instances for any threshold and layer as ``instances`` does. Decode every layer
        (``set_stereo_pair(..., decode="all")``) for a layer choice other than the default's."""
        out = self._require()
        disparity = self.disparity()
        return ReadResult(
            left=self.left_image, right=self.right_image, camera=self.camera,
            logits=out.logits[0].numpy().copy(), attention=np.stack([a[0].numpy() for a in out.attention]),
            disparity=disparity, depth=self.camera.disparity_to_depth(disparity),
            guide=self.guide().numpy() if self.snap_edges else None, mask_layer=self.mask_layer,
            mask_read=self.mask_read, sizes_logits=self.logits().copy() if self.reads_combined else None,
            disagreement=self.disparity_disagreement(),
            refined=self.half_probabilities().numpy().copy() if self.masks_refined else None)

    def predict(self, score_threshold: float = 0.5, min_area: int | None = None,
                layer: int | str | None = None) -> Prediction:
        """Instances and disparity of the last pair; latency_ms: ``set_stereo_pair``'s network time
        plus this call's (instances, and the disparity's refinement the first time it is asked for)."""
        t0 = time.perf_counter()
        inst = self.instances(score_threshold, min_area, layer)
        disp = self.disparity()
        return Prediction(inst.instances, inst.masks, inst.scores, inst.query_ids, disp,
                          self.camera.disparity_to_depth(disp), self.camera,
                          self.latency_ms + (time.perf_counter() - t0) * 1000)

    def attention(self, layer: int | str | None = None, head: int | None = None) -> np.ndarray:
        """(Q, h, w) cross-attention of a decoder layer (None or ``ENSEMBLE``: ``mask_layer``, whose
        query slots the ensemble keeps) on the token grid: one head or the head mean."""
        att = self._require().attention
        layer = self.mask_layer if layer is None or layer == ENSEMBLE else layer
        if not -len(att) <= layer < len(att):
            raise IndexError(f"decoder layer {layer} out of range for {len(att)} layers")
        a = att[layer][0]  # (heads, Q, h, w)
        if head is None:
            return a.mean(0).numpy()
        if not -a.shape[0] <= head < a.shape[0]:
            raise IndexError(f"head {head} out of range for {a.shape[0]} heads")
        return a[head].numpy()

    def point_cloud(self, colors: str = "rgb", max_depth: float | None = None, stride: int = 1,
                    score_threshold: float = 0.5, max_disagreement: float | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) float32 points (left camera frame, metres) and (N, 3) uint8 colours, from the
        predicted disparity. colors: "rgb" (left image) or "instances". max_disagreement (px): keep
        only the points whose two views' estimates agree that well (``disparity_disagreement``;
        ValueError without the mirrored pass)."""
        depth = self.depth()
        mask = np.zeros_like(depth, dtype=bool)
        mask[::stride, ::stride] = True
        if max_depth is not None:
            mask &= depth <= max_depth
        if max_disagreement is not None:
            dis = self.disparity_disagreement()
            if dis is None:
                raise ValueError("max_disagreement needs the mirrored pass (mirror=True)")
            mask &= dis <= max_disagreement  # NaN (one estimate only) is dropped too
        points, pix = self.camera.backproject(depth, mask)
        if colors == "instances":
            inst = self.instances(score_threshold).instances
            col = instance_colors(inst)[pix[:, 0], pix[:, 1]]
        else:
            assert self._left is not None
            col = self._left[pix[:, 0], pix[:, 1]]
        return points, col.astype(np.uint8)
