"""Training: the rendered data and its augmentation, Hungarian matching and the loss, the training
loop with its EMA, checkpoints and log, and the mask refiner's own training.

May import: ``instr.model``, ``instr.read``, ``instr.synth``, the Predictor and instr's I/O modules.
Not evaluation (the loop's validation uses ``instr.eval.metrics`` only) or the CLI."""
