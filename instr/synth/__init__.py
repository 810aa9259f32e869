"""The renderer: procedural table-top scenes (shapes, textures, cameras) rendered to STIOS-layout
stereo frames with ground-truth instances and depth; the bundled demo scenes come from it.

May import: numpy, scikit-image, and instr's I/O modules (``instr.camera``, ``instr.stios``)."""
