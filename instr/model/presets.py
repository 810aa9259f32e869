"""Named model presets as plain dicts, and the one builder that turns a preset into an INSTR.

``paper`` is the published architecture exactly (loads the released checkpoint strictly).
``lite`` keeps every concept (shared backbone, sub-pixel correlation at two levels, transformer with
expanded cross-attention, mask and disparity FPN decoders) but is small, takes any input size that
is a multiple of 16, and is meant to be trained on a CPU: its backbone levels are EfficientNet-Lite0,
so training starts from ImageNet features (``instr train --init imagenet``); it is what ships.
``lite_scratch`` is the same head on small BasicBlock ResNet levels trained from scratch (the first
shipped model; kept so its checkpoints and the comparison stay reproducible).
``lite_deep`` is lite with 6 decoder layers instead of 3 (in training, not shipped).
"""

from __future__ import annotations

import copy
from typing import Any

from torch import nn

from instr.model.axial import make_axial_stage
from instr.model.backbone import BLOCKS, make_stage, make_stem_stage
from instr.model.correlation import SubpixelCorrelation
from instr.model.disparity import CostVolumeReadout, DisparityRefinement, RefinedDisparity
from instr.model.efficientnet import LEVEL_CHANNELS, make_levels
from instr.model.heads import FPNDecoder
from instr.model.network import INSTR, CorrInjection, CorrReduction
from instr.model.transformer import Transformer

# What both lite presets share: input size, correlation, transformer and decoders.
_LITE_HEAD: dict[str, Any] = {
    "input_size": [192, 256],
    "corr": [  # per level: reduced channels, c_c, d_max at the training camera (level pixels)
        {"reduced": 16, "channels": 24, "d_max": 24.0},
        {"reduced": 16, "channels": 12, "d_max": 12.0},
    ],
    "d_model": 128,
    "nhead": 8,
    "enc_layers": 3,
    "dec_layers": 3,
    "dim_feedforward": 512,
    "dropout": 0.1,
    "num_queries": 15,
    "context_dim": 64,
    "gn_groups": [8, 8, 8, 4, 2],
    "first_kernel": 1,
    "disparity_scale": 10.0,
}

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {
        "input_size": [480, 640],  # (H, W) the network runs at; fixed by the axial kernels
        "block": "bottleneck",
        "stem_width": 64,
        "stage_planes": [64, 128],
        "stage_blocks": [3, 4],
        "corr": [  # per level: reduced channels, c_c, d_max at the training camera (level pixels)
            {"reduced": 32, "channels": 64, "d_max": 64.0},
            {"reduced": 64, "channels": 32, "d_max": 32.0},
        ],
        "reduction": 512,
        "deep": {"type": "axial", "planes": [512, 1024], "blocks": [6, 3]},
        "d_model": 256,
        "nhead": 8,
        "enc_layers": 6,
        "dec_layers": 6,
        "dim_feedforward": 2048,
        "dropout": 0.1,
        "num_queries": 15,
        "context_dim": 256,
        "gn_groups": [8, 8, 8, 8, 4],
        "first_kernel": 3,
        "disparity_scale": 1.0,
        # The published grid_sample arithmetic, bit for bit: the random-weight parity network
        # amplifies rounding (~30x per axial block), so only this reproduces the fixtures.
        "corr_method": "grid",
    },
    "lite_scratch": {
        "block": "basic",
        "stem_width": 24,
        "stage_planes": [24, 48],
        "stage_blocks": [2, 2],
        "reduction": 96,
        "deep": {"type": "basic", "planes": [128, 192], "blocks": [2, 2]},
        **_LITE_HEAD,
    },
    # EfficientNet-Lite0 levels, so training can start from ImageNet features (instr train --init
    # imagenet); [left2, corr2] enter the pretrained stride-16 blocks through a 1x1 conv initialised
    # to the identity on left2 (CorrInjection), so they first see what they were trained on.
    # Disparity: cosine correlation of learned 3x3 matching features, soft-argmin read-outs of both
    # levels plus the head's residual, refined with the left image at /2 and /1 (instr/model/disparity.py).
    # Checkpoints saved before these keys existed keep their own config and load as they were.
    "lite": {
        "backbone": "efficientnet_lite0",
        "reduction": 40,
        **_LITE_HEAD,
        "corr_normalize": True,
        "match_kernel": 3,
        "disp_refine": [16, 8],
        "refine_warp": True,  # the refinement also sees the right view warped by its input disparity
        # The size the predictor feeds by default (the network is fully convolutional but for the
        # sine position encoding, so any multiple of 16 runs; the stride-32 level rounds up).
        # Trained at 192x256, it segments better from a 240x320 view of a 480x640 pair: on rendered TRAINING-split frames
        # (benchmarks/tune.py resolution) mIoU 64.5 -> 67.1, boundary F 40.1 -> 47.1, disparity
        # EPE unchanged, for ~1.5x the compute. 192x256 stays the fast choice (--input-size).
        "infer_size": [240, 320],
    },
}
# lite with twice the decoder depth (6 layers, as DETR and the paper): more model where five data
# and schedule changes in a row left both held-out sets where they were (model card, "Training"). Fine-tuned
# from the shipped lite weights, which fill the encoder and decoder layers 0-2: a decoder layer
# only sees the layers before it, so those three predict exactly what lite did at step 0, and the
# three fresh layers on top learn to refine their queries.
PRESETS["lite_deep"] = {**copy.deepcopy(PRESETS["lite"]), "dec_layers": 6}
# lite cut down to come near OpenCV SGBM's time at 480x640 on 2 CPU cores (the
# model card's "Training": trained once, 1.12x SGBM's time, masks at the classical
# baseline's level, so not shipped): the EfficientNet levels keep the blocks that change shape and
# drop the ones with an identity skip (16 -> 7 blocks), one encoder and two decoder layers instead
# of three and three, and a 128x160 network input. Trained from the shipped lite weights, which
# fill every tensor it keeps (instr/model/efficientnet.py's state_for_levels). The correlation keeps its
# channels but searches half the level pixels, so each channel stands for the same disparity at
# 640-px width as in lite at its 240x320 input (192 px at the training camera), with 13 integer
# shifts instead of 25 at stride 4.
PRESETS["fast"] = {**copy.deepcopy(PRESETS["lite"]), "level_blocks": [[0, 1], [3], [5, 8], [11, 15]],
                   "enc_layers": 1, "dec_layers": 2, "input_size": [128, 160], "infer_size": [128, 160],
                   "corr": [{"reduced": 16, "channels": 24, "d_max": 12.0},
                            {"reduced": 16, "channels": 12, "d_max": 6.0}]}


def get_config(preset: str | dict[str, Any]) -> dict[str, Any]:
    """A deep copy of a named preset, or a full config dict passed through (validated by name)."""
    if isinstance(preset, dict):
        return copy.deepcopy(preset)
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    return copy.deepcopy(PRESETS[preset])


def _fixed_size(config: dict[str, Any]) -> bool:
    """An axial-attention network runs at one size only (its relative-position tables)."""
    return config.get("deep", {}).get("type") == "axial"


def inference_size(config: dict[str, Any], requested: tuple[int, int] | None = None) -> tuple[int, int]:
    """The (H, W) a predictor resizes pairs to: ``requested``, else the config's ``infer_size``, else
    (checkpoints from before that key) the named preset's current one, else the training size.
    Raises ValueError for a size this network cannot take."""
    train = (int(config["input_size"][0]), int(config["input_size"][1]))
    fixed = _fixed_size(config)
    if requested is None:
        default = config.get("infer_size") or PRESETS.get(str(config.get("preset")), {}).get("infer_size")
        requested = train if fixed or not default else (int(default[0]), int(default[1]))
    h, w = int(requested[0]), int(requested[1])
    if fixed and (h, w) != train:
        raise ValueError(f"this network only runs at {train[0]}x{train[1]} (its axial attention is fixed to it), not {h}x{w}")
    if h < 64 or w < 64 or h % 16 or w % 16:
        raise ValueError(f"network input {h}x{w}: height and width must be multiples of 16, at least 64")
    return h, w


# Network inputs offered for a lite-family model (the app's "Network input"): fast, default, fine.
INPUT_SIZE_CHOICES = [(192, 256), (240, 320), (288, 384)]


def input_size_choices(config: dict[str, Any]) -> list[tuple[int, int]]:
    """The sizes a model may be run at, its default first (just the one for a fixed-size network)."""
    default = inference_size(config)
    if _fixed_size(config):
        return [default]
    return [default, *(s for s in INPUT_SIZE_CHOICES if s != default)]


def format_sizes(sizes: tuple[tuple[int, int], ...] | list[tuple[int, int]]) -> str:
    """((240, 320), (192, 256)) -> '240x320+192x256': a main size, then extra ones."""
    return "+".join(format_size(s) for s in sizes)


def format_size(size: tuple[int, int]) -> str:
    """(240, 320) -> '240x320', the form ``parse_size`` reads."""
    return f"{size[0]}x{size[1]}"


def parse_size(text: str) -> tuple[int, int]:
    """'240x320' (HxW) -> (240, 320); ValueError with the expected form otherwise."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"size {text!r}: expected HEIGHTxWIDTH, e.g. 240x320") from None
    return h, w


def _deep_levels(cfg: dict[str, Any]) -> tuple[nn.Module, nn.Module, int, int]:
    """layer3 and layer4 (axial or residual) and their output channels."""
    red, deep = cfg["reduction"], cfg["deep"]
    if deep["type"] == "axial":
        h, w = cfg["input_size"]
        layer3 = make_axial_stage(red, deep["planes"][0], deep["blocks"][0], (h // 8, w // 8), 2)
        c3 = deep["planes"][0] * 2
        layer4 = make_axial_stage(c3, deep["planes"][1], deep["blocks"][1], (h // 16, w // 16), 2)
        return layer3, layer4, c3, deep["planes"][1] * 2
    dblock = BLOCKS[deep["type"]]
    layer3 = make_stage(dblock, red, deep["planes"][0], deep["blocks"][0], stride=2)
    c3 = deep["planes"][0] * dblock.expansion
    layer4 = make_stage(dblock, c3, deep["planes"][1], deep["blocks"][1], stride=2)
    return layer3, layer4, c3, deep["planes"][1] * dblock.expansion


def build_model(preset: str | dict[str, Any] = "paper", corr_method: str | None = None) -> INSTR:
    """Build an INSTR from a preset name or config dict; corr_method overrides the preset's."""
    cfg = get_config(preset)
    corr_method = corr_method or cfg.get("corr_method", "shift")
    pretrained_levels = cfg.get("backbone") == "efficientnet_lite0"
    if pretrained_levels:
        layer1, layer2, layer3, layer4 = make_levels(cfg.get("level_blocks"))
        c1, c2, c3, c4 = LEVEL_CHANNELS
        if cfg["reduction"] != c2:
            raise ValueError(f"the EfficientNet backbone needs reduction == {c2} (the stride-16 blocks take {c2} channels)")
    else:
        block = BLOCKS[cfg["block"]]
        p1, p2 = cfg["stage_planes"]
        c1 = p1 * block.expansion
        c2 = p2 * block.expansion
        layer1 = make_stem_stage(block, cfg["stem_width"], p1, cfg["stage_blocks"][0])
        layer2 = make_stage(block, c1, p2, cfg["stage_blocks"][1], stride=2)
        layer3, layer4, c3, c4 = _deep_levels(cfg)
    k1, k2 = cfg["corr"]
    match = {"normalize": cfg.get("corr_normalize", False), "match_kernel": cfg.get("match_kernel", 1)}
    corr1 = SubpixelCorrelation(c1, k1["reduced"], k1["channels"], k1["d_max"], corr_method, **match)
    corr2 = SubpixelCorrelation(c2, k2["reduced"], k2["channels"], k2["d_max"], corr_method, **match)
    l1_dim, l2_dim = c1 + k1["channels"], c2 + k2["channels"]
    red = cfg["reduction"]
    d = cfg["d_model"]
    transformer = Transformer(d, cfg["nhead"], cfg["enc_layers"], cfg["dec_layers"],
                              cfg["dim_feedforward"], cfg["dropout"])
    fpn_dims = [c3, l2_dim, l1_dim]
    gn = tuple(cfg["gn_groups"])
    disp_decoder = FPNDecoder(d, fpn_dims, cfg["context_dim"], gn, cfg.get("first_kernel", 3))
    disparity = None
    if cfg.get("disp_refine"):
        readouts = [CostVolumeReadout(k["channels"], k["d_max"], s) for k, s in ((k1, 4), (k2, 8))]
        stages = [DisparityRefinement(wd, warp=cfg.get("refine_warp", False)) for wd in cfg["disp_refine"]]
        disparity = RefinedDisparity(readouts, stages)
        # the head adds a residual to the read-out: start it at zero
        nn.init.zeros_(disp_decoder.out_lay.weight)
        nn.init.zeros_(disp_decoder.out_lay.bias)
    return INSTR(
        layer1=layer1, layer2=layer2, corr_layer1=corr1, corr_layer2=corr2,
        corr_reduction=(CorrInjection if pretrained_levels else CorrReduction)(l2_dim, red), layer3=layer3, layer4=layer4,
        backbone_reduction=nn.Conv2d(c4, d, 1), transformer=transformer,
        num_queries=cfg["num_queries"],
        query_decoder=FPNDecoder(d, fpn_dims, cfg["context_dim"], gn, cfg.get("first_kernel", 3)),
        disp_decoder=disp_decoder, disparity_scale=cfg["disparity_scale"], disparity=disparity,
    )
