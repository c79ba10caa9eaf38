"""SDF shapes far from the origin render as Mitsuba's own shapes do there.

Under a sun, a secondary ray that starts inside the tracer's eps-shell (or,
far away, inside the rounding of float32 world coordinates) hits the
surface it leaves: self-shadowing acne, dark speckles on the lit side.
Spawn offsets grow with |p| as Mitsuba's do, and hits are shaded in the
frame the march runs in: the images match within noise, the normals
are within 1e-4 of the exact ones."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from mi_sdf.plugins.scene.queries import SceneQueries
from scenes_util import noise_ratio, render

#: Noise units an SDF render may differ by (as in test_render_reference).
MAX_RATIO = 1.4
SPP = 64
DISTANCES = (0.0, 1e3, 1e4, 1e5)
BSDF = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.5, 0.3]}}


def _at(distance):
    """A point ``distance`` from the origin, on the diagonal (a float32
    value: what a ``ScalarTransform4f`` holds)."""
    return np.full(3, np.float32(distance / 3 ** 0.5), dtype=np.float64)


def _scene(obj, integrator, centre, size=32):
    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene", "integrator": {"type": integrator, "max_depth": 3},
        "sensor": {"type": "perspective", "fov": 30,
                   "to_world": T().look_at(origin=list(centre + [1.0, 1.5, 5.0]),
                                           target=list(centre), up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": size, "height": size,
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": SPP}},
        "sun": {"type": "directional", "direction": [-0.4, -1.0, -0.5],
                "irradiance": {"type": "rgb", "value": 3.0}},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 0.05}},
        "obj": obj})


@pytest.mark.parametrize("distance", DISTANCES)
def test_sunlit_sphere_far_away_matches_mitsubas_sphere(distance):
    c = _at(distance)
    place = mi.ScalarTransform4f().translate(list(c))
    ref = _scene({"type": "sphere", "to_world": place, "bsdf": BSDF}, "path", c)
    test = _scene({**mi_sdf.sphere().to_dict(bsdf=BSDF), "to_world": place}, "sdf_path", c)
    a, b, t = render(ref, seed=1), render(ref, seed=2), render(test, seed=3)
    # The mean catches acne spread over the lit side; the noise ratio catches
    # it anywhere in the image.
    assert abs(t.mean() / a.mean() - 1) < 0.03
    assert noise_ratio(t, a, b) < MAX_RATIO


#: A unit sphere at the origin, alone or with a speck that moves the centre
#: of the bounds to x = 1.005, which float32 does not hold at 1e4.
PARTS = {"sphere": mi_sdf.sphere,
         "off-centre bounds": lambda: mi_sdf.sphere() | mi_sdf.sphere(0.01, (3.0, 0, 0))}


@pytest.mark.parametrize("part", sorted(PARTS))
@pytest.mark.parametrize("distance", DISTANCES)
def test_normals_far_away_are_resolved_in_the_centred_frame(distance, part):
    """1e5 from the origin float32 world coordinates are 8e-3 apart: a
    normal evaluated there is off by that much on a unit sphere. Evaluated
    where the march runs (centred on the shape), it is off by 1e-5."""
    c = _at(distance)
    scene = mi.load_dict({"type": "scene", "obj": {
        **PARTS[part]().to_dict(), "to_world": mi.ScalarTransform4f().translate(list(c))}})
    rng = np.random.default_rng(3)
    n = 2000
    # Rays from 5 units away through random points of the sphere's disc.
    aim = rng.uniform(-0.5, 0.5, size=(n, 3))
    origin = c + np.array([0.3, 0.5, 5.0])
    d = aim + c - origin
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ray = mi.Ray3f(mi.Point3f(*(float(np.float32(origin[i])) for i in range(3))),
                   mi.Vector3f(*(d[:, i].astype(np.float32) for i in range(3))))
    hit = SceneQueries(scene).ray_intersect(ray)
    assert np.all(np.array(hit.si.is_valid()))
    # The exact normal where this float32 ray meets the sphere, in float64.
    o = np.array([float(dr.slice(ray.o[i], 0)) for i in range(3)]) - c
    dd = np.stack([np.array(ray.d[i], dtype=np.float64) for i in range(3)], axis=1)
    b = dd @ o
    t = -b - np.sqrt(b * b - (o @ o - 1.0))
    exact = o + dd * t[:, None]
    got = np.stack([np.array(hit.si.n[i], dtype=np.float64) for i in range(3)], axis=1)
    # (|a - b| of unit vectors: arccos near 1 cannot resolve 1e-4.)
    error = np.linalg.norm(got / np.linalg.norm(got, axis=1, keepdims=True) - exact, axis=1)
    assert np.max(error) < 1e-4
