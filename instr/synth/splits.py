"""The renderer's split names and scene conditions, in a module with no imports: the CLI offers
them without loading the renderer (open3d) at start-up.

- "train": the training split.
- "val": the validation split: its textures from families training never sees half the time, its
  shapes 40% of the time.
- "domain2": the second held-out domain: unseen shapes and textures under all three ``CONDITIONS``.
- "train2": the training split with more variety: the families and textures of TRAIN2_SHAPES /
  TRAIN2_TEXTURES on top of the training ones, and a random taper / twist / lean on half the
  objects. It consumes random numbers differently, so it is a split of its own: "train" renders what
  it always rendered, and the validation and domain-2 sets are untouched.
- "train3": train2's families and textures, each scene under each of the ``CONDITIONS`` with
  probability 0.5: domain 2's scene conditions, never its shapes or textures.
"""

SPLITS = ("train", "val", "domain2", "train2", "train3")

# The scene conditions in which the second held-out domain differs from the others, besides its
# shapes and textures: "clutter" (8-16 objects instead of 4-12), "lights" (one to three low, raking
# lights with less ambient light instead of two overhead ones), "camera" (elevation 15-40 degrees
# instead of 30-89, roll up to 60 degrees instead of 45).
CONDITIONS = ("clutter", "lights", "camera")
