"""Instance colours a person can tell apart: CIEDE2000 distances of the palette."""

from __future__ import annotations

import numpy as np
from skimage.color import deltaE_ciede2000, rgb2lab

from instr.palette import PALETTE, RESERVED, palette


def lab(colors) -> np.ndarray:
    return rgb2lab(np.asarray(colors, np.uint8)[None].astype(float) / 255)[0]


def min_distance(a: np.ndarray, b: np.ndarray | None = None) -> float:
    if b is None:
        return min(float(deltaE_ciede2000(a[i], a[j])) for i in range(len(a)) for j in range(i + 1, len(a)))
    return min(float(deltaE_ciede2000(x, y)) for x in a for y in b)


def test_fifteen_instances_are_clearly_distinct_and_none_takes_a_reserved_colour():
    first15 = lab(PALETTE[1:16])
    assert min_distance(first15) >= 19.8
    assert min_distance(lab(PALETTE[1:49])) >= 11.8
    assert min_distance(first15, lab(RESERVED)) >= 19.8
    assert min_distance(lab(PALETTE[1:49]), lab(RESERVED)) >= 11.8


def test_ids_keep_their_colour_and_background_is_black():
    assert (palette(1) == 0).all() and (PALETTE[0] == 0).all()
    assert np.array_equal(palette(20)[1:20], PALETTE[1:20])
    assert np.array_equal(PALETTE[49], PALETTE[1])  # past the table it repeats
