"""The read around the network: what the Predictor does with its outputs. Extra inputs and the
mirrored pair, the mean of the decoder layers, the disparity refinement (photometric search, the
background's and each object's planes), edge snapping, the learned mask refiner and the instances;
what one read produced, as one immutable object that answers any layer and threshold (``result``).

May import: ``instr.model``, and instr's I/O modules (``instr.camera``, ``instr.checkpoint``). Not
the Predictor, training or evaluation."""
