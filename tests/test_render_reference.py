"""sdf_path renders of SDF spheres and boxes agree with Mitsuba's analytic
``sphere`` and ``cube`` rendered by Mitsuba's own ``path``, to within Monte
Carlo noise measured from two seeds of the analytic render."""

import numpy as np
import pytest

import mi_sdf
from scenes_util import BSDFS, noise_ratio, render, studio

#: An SDF render may differ from the analytic one by this many noise units.
#: Measured with scenes_util.noise_ratio (every block counted, silhouettes
#: included; differences capped at the reference noise's 99th percentile),
#: 128 spp: further seeds of the analytic sphere itself score 0.92-1.14
#: (seeds 3-6, diffuse, rough gold, glass); a sphere 1 % too large scores
#: 1.23 (glass), 1.44 (diffuse), 1.45 (rough gold); 2 % too large 1.57-2.27.
MAX_RATIO = 1.3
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


def _ratio(sdf_node, shape, bsdf, **settings):
    ref = studio({**_analytic(shape), "bsdf": BSDFS[bsdf]}, integrator="path")
    test = studio({**sdf_node.to_dict(**settings), "bsdf": BSDFS[bsdf]})
    a, b = render(ref, seed=1, spp=SPP), render(ref, seed=2, spp=SPP)
    t = render(test, seed=3, spp=SPP)
    assert np.all(np.isfinite(t))
    return noise_ratio(t, a, b)


@pytest.mark.parametrize("bsdf", sorted(BSDFS))
@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_sdf_matches_analytic_within_noise(shape, bsdf):
    assert _ratio(SHAPES[shape][0](), shape, bsdf) < MAX_RATIO


@pytest.mark.parametrize("bsdf", ["diffuse", "dielectric"])
@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_ray_csg_tracing_matches_analytic_within_noise(shape, bsdf):
    assert _ratio(SHAPES[shape][0](), shape, bsdf, method="csg") < MAX_RATIO


@pytest.mark.parametrize("bsdf", sorted(BSDFS))
def test_comparison_detects_a_two_percent_geometric_error(bsdf):
    assert _ratio(mi_sdf.sphere(radius=1.02), "sphere", bsdf) > MAX_RATIO


def test_comparison_detects_a_one_percent_geometric_error_on_a_diffuse_sphere():
    assert _ratio(mi_sdf.sphere(radius=1.01), "sphere", "diffuse") > MAX_RATIO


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


MORE_BSDFS = {
    "plastic": {"type": "plastic", "diffuse_reflectance": {"type": "rgb", "value": [0.2, 0.4, 0.7]}},
    "roughplastic": {"type": "roughplastic", "alpha": 0.2},
    "principled": {"type": "principled", "roughness": 0.4, "metallic": 0.3},
    "roughdielectric": {"type": "roughdielectric", "alpha": 0.15},
    "thindielectric": {"type": "thindielectric"},
    "twosided": {"type": "twosided", "bsdf": {"type": "diffuse"}},
    "blendbsdf": {"type": "blendbsdf", "weight": 0.4, "bsdf_0": {"type": "diffuse"},
                  "bsdf_1": {"type": "roughconductor", "alpha": 0.1}},
    "mask": {"type": "mask", "opacity": 0.5, "bsdf": {"type": "diffuse"}},
}


@pytest.mark.parametrize("name", sorted(MORE_BSDFS))
@pytest.mark.slow
def test_every_bsdf_on_an_sdf_sphere_matches_the_analytic_sphere(name):
    bsdf = MORE_BSDFS[name]
    ref = studio({"type": "sphere", "radius": 1.0, "bsdf": bsdf}, integrator="path")
    test = studio({**mi_sdf.sphere(radius=1.0).to_dict(), "bsdf": bsdf})
    a, b = render(ref, seed=1, spp=SPP), render(ref, seed=2, spp=SPP)
    t = render(test, seed=3, spp=SPP)
    assert np.all(np.isfinite(t))
    assert noise_ratio(t, a, b) < MAX_RATIO


def _envmap(tmp_path):
    import mitsuba as mi
    v = np.linspace(0, 1, 16)[:, None, None]
    img = np.broadcast_to((1 - v) * [1.0, 0.9, 0.8] + v * [0.1, 0.2, 0.4], (16, 32, 3))
    path = str(tmp_path / "sky.exr")
    mi.Bitmap(np.ascontiguousarray(img, dtype=np.float32)).write(path)
    return path


def _emitters(kind, tmp_path):
    import mitsuba as mi
    T = mi.ScalarTransform4f
    return {
        "point": {"sky": {"type": "point", "position": [1.5, 2.5, 2.0], "intensity": {
            "type": "rgb", "value": [15, 15, 15]}}},
        "spot": {"sky": {"type": "spot", "cutoff_angle": 30, "intensity": {
            "type": "rgb", "value": [30, 30, 30]},
            "to_world": T().look_at(origin=[1.5, 2.5, 2.0], target=[0, 0, 0], up=[0, 1, 0])}},
        "directional": {"sky": {"type": "directional", "direction": [-0.3, -1, -0.4],
                                "irradiance": {"type": "rgb", "value": [2, 2, 2]}}},
        "envmap": {"sky": {"type": "envmap", "filename": _envmap(tmp_path)}},
    }[kind]


@pytest.mark.parametrize("kind", ["point", "spot", "directional", "envmap"])
@pytest.mark.slow
def test_every_emitter_lights_sdfs_like_analytic_shapes(kind, tmp_path):
    extra = _emitters(kind, tmp_path)
    ref = studio({"type": "sphere", "bsdf": BSDFS["roughconductor"]}, integrator="path",
                 extra=extra)
    test = studio({**mi_sdf.sphere().to_dict(), "bsdf": BSDFS["roughconductor"]}, extra=extra)
    a, b = render(ref, seed=1, spp=SPP), render(ref, seed=2, spp=SPP)
    assert noise_ratio(render(test, seed=3, spp=SPP), a, b) < MAX_RATIO


@pytest.mark.parametrize("sensor", ["orthographic", "thinlens"])
def test_other_sensors(sensor):
    import mitsuba as mi
    T = mi.ScalarTransform4f
    cam = {"type": sensor, "to_world": T().look_at(origin=[0.8, 1.6, 4.2], target=[0, 0, 0],
                                                   up=[0, 1, 0]),
           "film": {"type": "hdrfilm", "width": 48, "height": 48, "rfilter": {"type": "box"}},
           "sampler": {"type": "independent", "sample_count": SPP}}
    if sensor == "orthographic":
        cam["to_world"] = cam["to_world"] @ T().scale([1.6, 1.6, 1])
    else:
        cam.update({"aperture_radius": 0.1, "focus_distance": 4.0, "fov": 35})
    extra = {"sensor": cam}
    ref = studio({"type": "cube", "to_world": T().scale(0.7), "bsdf": BSDFS["diffuse"]},
                 integrator="path", extra=extra)
    test = studio({**mi_sdf.box(half_extents=(0.7, 0.7, 0.7)).to_dict(),
                   "bsdf": BSDFS["diffuse"]}, extra=extra)
    a, b = render(ref, seed=1, spp=SPP), render(ref, seed=2, spp=SPP)
    assert noise_ratio(render(test, seed=3, spp=SPP), a, b) < MAX_RATIO
