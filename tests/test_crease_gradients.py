"""Gradients of crease-heavy parts at the default band against finite
differences: a box's frame (rays pass the silhouettes of two bars within
the band) and a blind bore (the rim of its bottom is the capped cylinder's
own crease). The cases and their per-seed estimates are those of
benchmarks/gradient_accuracy.py (``CREASES``)."""

import functools
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
import gradient_accuracy as ga  # noqa: E402
import test_differentiable as td  # noqa: E402

#: Reverse-mode renders per case (256 spp each): enough that the standard
#: error of AD/FD is a few per cent.
SEEDS = 32


@functools.lru_cache(maxsize=None)  # (two tests read the frame's)
def ratio_of(case):
    part, key, x0, h, extra = ga.CREASES[case]
    ad, fd = ga.per_seed(td.scene(part, **extra), key, x0, h, SEEDS)
    return ga.ratio(ad, fd)


@pytest.mark.slow
def test_a_blind_bore_whose_bottom_rim_is_a_crease():
    """Without the capped cylinder's crease AD/FD is 1.45."""
    r, se = ratio_of("radius of a blind bore seen from above, area light")
    assert abs(r - 1) < 0.03 + 2 * se, (r, se)


@pytest.mark.slow
def test_a_frame_whose_bars_pass_each_other_within_the_band():
    """Rays that pass two bars' silhouettes within the band get both terms:
    with the first one's only, AD/FD is 0.85 (at band 0.0025, 0.90)."""
    r, se = ratio_of("frame left of a box by a sphere, sun")
    assert abs(r - 1) < 0.08 + 2 * se, (r, se)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="about 5 % of the frame's gradient is missing at "
                                       "every band width (docs/gradients.md)")
def test_a_frame_within_three_per_cent():
    r, se = ratio_of("frame left of a box by a sphere, sun")
    assert abs(r - 1) < 0.03 + 2 * se, (r, se)
