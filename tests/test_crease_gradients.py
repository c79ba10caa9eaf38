"""Gradients of crease-heavy parts at the default band against finite
differences: a box's frame (rays pass the silhouettes of two bars within
the band) and a blind bore (the rim of its bottom is the capped cylinder's
own crease). benchmarks/gradient_accuracy.py measures the same cases
(``CREASES``) at two bands."""

import functools

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
import test_differentiable as td


#: An area light to the side of the bore, above the part.
BORE_LIGHT = {"type": "rectangle",
              "to_world": td.T().translate([-1.2, 2.0, 0.8]).rotate([1, 0, 0], 90),
              "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 3.0}}}

#: Crease-heavy parts (name: part, key, value, FD step, scene arguments):
#: a box turned 30° about (1, 1, 1) minus a sphere that leaves only the
#: box's frame, under the sun (rays pass the silhouettes of two bars
#: within the band; the frame thins as the radius grows, so the central
#: difference takes a small step); a blind bore (a capped cylinder cut from
#: the top of a rounded box) seen from above under an area light (the
#: bore's bottom rim is the capped cylinder's own crease).
CREASES = {
    "frame left of a box by a sphere, sun": (
        mi_sdf.box((0.6, 0.6, 0.6)).rotate((1, 1, 1), 30) - mi_sdf.sphere(0.8),
        "obj.root.1.radius", 0.8, 0.005, {}),
    "radius of a blind bore seen from above, area light": (
        mi_sdf.rounded_box((0.6, 0.3, 0.6), 0.1) - mi_sdf.capped_cylinder(0.25, 0.3,
                                                                          center=(0, 0.3, 0)),
        "obj.root.1.radius", 0.25, 0.01,
        {"sun": False, "extra": {"light": BORE_LIGHT}, "origin": (0.05, 4.0, 0.1)}),
}


def per_seed(sc, key, x0, h, seeds, fd_seeds=4):
    """(reverse-mode gradients, one per seed; central differences, one
    per seed of 1024 spp, the same seed on both sides)."""
    params = mi.traverse(sc)
    ad = []
    for s in range(seeds):
        x = mi.Float(x0)
        dr.enable_grad(x)
        params[key] = x
        params.update()
        dr.backward(td.loss(mi.render(sc, params, spp=256, seed=s, seed_grad=s + 100)))
        ad.append(dr.grad(x)[0])
    sides = []
    for x in (x0 - h, x0 + h):
        params[key] = x
        params.update()
        sides.append(np.array([td.loss(mi.render(sc, spp=1024, seed=s)).array[0]
                               for s in range(fd_seeds)]))
    params[key] = x0
    params.update()
    return np.array(ad), (sides[1] - sides[0]) / (2 * h)


def ratio(ad, fd):
    """AD / FD of the means, and its standard error (the two estimates'
    standard errors combined)."""
    r = ad.mean() / fd.mean()
    rel = [x.std(ddof=1) / np.sqrt(len(x)) / abs(x.mean()) for x in (ad, fd)]
    return r, abs(r) * float(np.hypot(*rel))


#: Reverse-mode renders per case (256 spp each): enough that the standard
#: error of AD/FD is a few per cent.
SEEDS = 32


@functools.lru_cache(maxsize=None)  # (two tests read the frame's)
def ratio_of(case):
    part, key, x0, h, extra = CREASES[case]
    ad, fd = per_seed(td.scene(part, **extra), key, x0, h, SEEDS)
    return ratio(ad, fd)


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
