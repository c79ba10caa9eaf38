"""sdf_path renders of SDF spheres and boxes agree with Mitsuba's analytic
``sphere`` and ``cube`` rendered by Mitsuba's own ``path``, to within Monte
Carlo noise measured from two seeds of the analytic render."""

import numpy as np
import pytest

import mi_sdf
from scenes_util import BSDFS, noise_ratio, render, studio

#: An SDF render may differ from the analytic one by this many noise units.
#: A third seed of the analytic render itself scores 0.8-1.25 here (the
#: statistic's own spread at 128 spp, seeds 3-9); a sphere 1 % too large
#: scores 1.1-1.9 depending on material, 2 % too large about 2.3 (diffuse).
MAX_RATIO = 1.4
SPP = 128

SHAPES = {
    "sphere": (lambda: mi_sdf.sphere(radius=1.0), {"type": "sphere", "radius": 1.0}),
    "box": (lambda: mi_sdf.box(half_extents=(0.7, 0.7, 0.7)),
            {"type": "cube", "to_world": None}),
}


def _analytic(shape):
    import mitsuba as mi
    d = dict(SHAPES[shape][1])
    if shape == "box":
        d["to_world"] = mi.ScalarTransform4f().scale(0.7)
    return d


def _ratio(sdf_node, shape, bsdf):
    ref = studio({**_analytic(shape), "bsdf": BSDFS[bsdf]}, integrator="path")
    test = studio({**sdf_node.to_dict(), "bsdf": BSDFS[bsdf]})
    a, b = render(ref, seed=1, spp=SPP), render(ref, seed=2, spp=SPP)
    t = render(test, seed=3, spp=SPP)
    assert np.all(np.isfinite(t))
    return noise_ratio(t, a, b)


@pytest.mark.parametrize("bsdf", sorted(BSDFS))
@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_sdf_matches_analytic_within_noise(shape, bsdf):
    assert _ratio(SHAPES[shape][0](), shape, bsdf) < MAX_RATIO


def test_comparison_detects_a_two_percent_geometric_error():
    assert _ratio(mi_sdf.sphere(radius=1.02), "sphere", "diffuse") > MAX_RATIO


def test_sdf_path_matches_path_on_a_scene_without_sdfs():
    extra = {"ball": {"type": "sphere", "radius": 0.8, "bsdf": BSDFS["roughconductor"]},
             "glass": {"type": "sphere", "center": [1.2, -0.5, 0.8], "radius": 0.45,
                       "bsdf": BSDFS["dielectric"]}}
    ref = studio(None, integrator="path", extra=extra)
    test = studio(None, extra=extra)
    a, b = render(ref, seed=1, spp=SPP), render(ref, seed=2, spp=SPP)
    t = render(test, seed=3, spp=SPP)
    assert noise_ratio(t, a, b) < MAX_RATIO
    # With the same seed sdf_path draws the same samples as path: the images
    # agree to float rounding, a far tighter check than the noise level.
    same = render(test, seed=1, spp=SPP)
    np.testing.assert_allclose(same, a, rtol=1e-3, atol=1e-4)
