"""Evaluation: the STIOS protocol's metrics, the evaluation of a Predictor over a labelled set, and
the classical baseline (SGBM disparity, depth-discontinuity instances) it is scored beside.

May import: the Predictor, ``instr.model`` (presets), ``instr.read`` (layer reads) and instr's I/O
modules. Not training or the CLI."""
