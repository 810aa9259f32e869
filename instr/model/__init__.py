"""The INSTR network: backbones, the stereo correlation, position encoding, the axial-attention
encoder and transformer decoder, the mask and disparity heads, the presets that build them, and the
inference-only rewrites (folded BatchNorm, fused pointwise ops, factored decoder convs, bf16).

May import: torch, numpy, and instr's I/O modules (``instr.checkpoint``). Nothing of the read, of
training or of evaluation."""
