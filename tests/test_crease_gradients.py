"""Gradients of crease-heavy parts at the default band against finite
differences: a box's frame (rays pass the silhouettes of two bars within
the band) and a blind bore (the rim of its bottom is the capped cylinder's
own crease). The cases (``CREASES``) are in crease_scenes.py, which
benchmarks/gradient_accuracy.py measures at two bands."""

import pytest

from crease_scenes import CREASES, per_seed, ratio
import test_differentiable as td


#: Reverse-mode renders per case (256 spp each): enough that the standard
#: error of AD/FD is a few per cent.
SEEDS = 32


def ratio_of(case):
    part, key, x0, h, extra = CREASES[case]
    ad, fd = per_seed(td.scene(part, **extra), key, x0, h, SEEDS)
    return ratio(ad, fd)


@pytest.mark.slow
def test_a_blind_bore_whose_bottom_rim_is_a_crease():
    """Guards the capped cylinder's rim term: without it AD/FD is 1.45.
    It does not resolve the bore's band bias (about 13 % over at this band,
    docs/gradients.md): the standard error over 32 renders is about 5 %,
    and one that resolves it takes some 200 renders."""
    r, se = ratio_of("radius of a blind bore seen from above, area light")
    assert abs(r - 1) < 0.03 + 2 * se, (r, se)


@pytest.mark.slow
def test_a_frame_whose_bars_pass_each_other_within_the_band():
    """Pins the frame's measured bias band. Rays that pass two bars'
    silhouettes within the band get both terms: with the first one's only,
    AD/FD is 0.85. The rest, about 5 % short at every band width, is the gap
    at the thin ends of the top face's strip, where its rim meets the box's
    edge (docs/gradients.md). These seeds give 0.940 ± 0.007, other seed
    lists 0.935-0.966 (± 0.008-0.018): a gradient that closes the gap fails
    the upper bound, to be moved deliberately."""
    r, se = ratio_of("frame left of a box by a sphere, sun")
    assert 0.90 < r < 0.985, (r, se)
