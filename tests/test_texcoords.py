"""Texture coordinates and tangent frames of SDF hits follow Mitsuba's own
shapes: the same uv, dp_du, dp_dv and shading frame at the same point, and
so the same image with bitmaps, checkerboards, normal maps and anisotropic
BSDFs (against Mitsuba's ``sphere``, ``cube``, ``rectangle`` and
``cylinder``, placed by the same ``to_world``)."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from mi_sdf.plugins.scene.queries import SceneQueries
from scenes_util import noise_ratio, render, studio

T = mi.ScalarTransform4f
MAX_RATIO = 1.4  # noise units, as in test_render_reference


def _unit(v):
    v = np.asarray(v, float)
    return list(v / np.linalg.norm(v))


PLACED = T().translate([0.2, 0.1, -0.1]).rotate(_unit([0.3, 1, 0.2]), 50).scale(0.9)
SQUASHED = T().rotate(_unit([0, 1, 0.3]), 25).scale([0.8, 1.2, 1.0])

#: name -> (Mitsuba's shape, the SDF shape of the same surface)
SHAPES = {
    "sphere": ({"type": "sphere"}, mi_sdf.sphere().to_dict()),
    "sphere radius and center": ({"type": "sphere", "radius": 1.5, "center": [0.2, 0, 0]},
                                 mi_sdf.sphere(1.5, (0.2, 0, 0)).to_dict()),
    "sphere placed": ({"type": "sphere", "to_world": PLACED},
                      {**mi_sdf.sphere().to_dict(), "to_world": PLACED}),
    "cube": ({"type": "cube"}, mi_sdf.box().to_dict()),
    "cube squashed": ({"type": "cube", "to_world": SQUASHED},
                      {**mi_sdf.box().to_dict(), "to_world": SQUASHED}),
    # The plane's face of a slab: Mitsuba's rectangle where they meet.
    "rectangle": ({"type": "rectangle"},
                  (mi_sdf.plane((0, 0, 1), 0) & mi_sdf.box((1, 1, 1.5), (0, 0, -1))).to_dict()),
    # Mitsuba's cylinder is open: compared where both hit the side.
    "cylinder": ({"type": "cylinder", "p0": [0, -0.5, 0], "p1": [0, 0.5, 0], "radius": 0.5},
                 mi_sdf.capped_cylinder(0.5, 0.5).to_dict()),
}


def _rays(rng, n=3000):
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = -d * 6 + rng.uniform(-0.5, 0.5, size=(n, 3))
    return mi.Ray3f(mi.Point3f(*(o[:, i].astype(np.float32) for i in range(3))),
                    mi.Vector3f(*(d[:, i].astype(np.float32) for i in range(3))))


def _np(v):
    return np.stack([np.array(v[i], dtype=np.float64) for i in range(len(v))], axis=1)


def _uv_error(a, b):
    """|uv_a - uv_b| per hit, with u taken around its seam (u = 0 is u = 1
    on a sphere or cylinder)."""
    du = np.abs(a[:, 0] - b[:, 0])
    return np.maximum(np.minimum(du, 1 - du), np.abs(a[:, 1] - b[:, 1]))


def _sdf_hits(scene, ray):
    return SceneQueries(scene).ray_intersect(ray).si


@pytest.mark.parametrize("name", sorted(SHAPES))
@pytest.mark.slow
def test_frames_match_mitsubas_shape(name, rng):
    ref_shape, sdf_shape = SHAPES[name]
    ref_scene = mi.load_dict({"type": "scene", "s": ref_shape})
    sdf_scene = mi.load_dict({"type": "scene", "s": sdf_shape})
    ray = _rays(rng)
    ref, sdf = ref_scene.ray_intersect(ray), _sdf_hits(sdf_scene, ray)
    same = np.array(ref.is_valid()) & np.array(sdf.is_valid())
    same &= np.linalg.norm(_np(ref.p) - _np(sdf.p), axis=1) < 1e-4
    assert same.sum() > 500
    assert np.max(_uv_error(_np(ref.uv)[same], _np(sdf.uv)[same])) < 1e-4
    for field in ("dp_du", "dp_dv"):
        a, b = _np(getattr(ref, field))[same], _np(getattr(sdf, field))[same]
        scale = np.linalg.norm(a, axis=1)
        assert np.percentile(np.linalg.norm(a - b, axis=1) / scale, 99.9) < 1e-3, field
    for axis in ("s", "t", "n"):
        a, b = _np(getattr(ref.sh_frame, axis))[same], _np(getattr(sdf.sh_frame, axis))[same]
        assert np.max(np.linalg.norm(a - b, axis=1)) < 1e-3, axis


@pytest.mark.parametrize("method", ["csg", "hart"])
def test_a_csg_hit_takes_the_frame_of_the_primitive_it_lies_on(method, rng):
    """A box with a spherical cavity: hits on the box's faces get Mitsuba's
    cube frame, hits in the cavity Mitsuba's sphere frame (the sphere's own
    uv, not the box's), whether set operations are decided on the ray or
    marched through their min/max."""
    part = mi_sdf.box() - mi_sdf.sphere(radius=1.25)
    ray = _rays(rng)
    sdf = _sdf_hits(mi.load_dict({"type": "scene", "s": part.to_dict(method=method)}), ray)
    cube = mi.load_dict({"type": "scene", "s": {"type": "cube"}}).ray_intersect(ray)
    p, uv = _np(sdf.p), _np(sdf.uv)
    valid = np.array(sdf.is_valid())
    on_box = valid & (np.linalg.norm(p - _np(cube.p), axis=1) < 1e-4)
    in_cavity = valid & (np.abs(np.linalg.norm(p, axis=1) - 1.25) < 1e-4)
    assert on_box.sum() > 300 and in_cavity.sum() > 300
    assert np.max(_uv_error(uv[on_box], _np(cube.uv)[on_box])) < 1e-4
    # Mitsuba's sphere: u = φ/2π around +z (φ from +x), v = θ/π from +z.
    q = p[in_cavity] / 1.25
    phi = np.mod(np.arctan2(q[:, 1], q[:, 0]), 2 * np.pi)
    expected = np.stack([phi / (2 * np.pi), np.arccos(np.clip(q[:, 2], -1, 1)) / np.pi], 1)
    assert np.max(_uv_error(uv[in_cavity], expected)) < 1e-4


def test_fallback_is_the_cube_mapping_of_the_bounds(rng):
    """A primitive Mitsuba lacks (a torus) is textured by the cube mapping of
    its bounding box: the projection of the dominant normal axis's face."""
    torus = mi_sdf.torus(1.0, 0.3)
    sdf = _sdf_hits(mi.load_dict({"type": "scene", "s": torus.to_dict()}), _rays(rng))
    valid = np.array(sdf.is_valid())
    p, n, uv = _np(sdf.p)[valid], _np(sdf.n)[valid], _np(sdf.uv)[valid]
    half = np.array([1.3, 0.3, 1.3])
    top = n[:, 1] > np.maximum(np.abs(n[:, 0]), np.abs(n[:, 2]))
    assert top.sum() > 100
    # Mitsuba's cube, face +y: u = (1 - x)/2, v = (1 - z)/2 on the unit cube.
    expected = np.stack([0.5 - 0.5 * p[top, 0] / half[0], 0.5 - 0.5 * p[top, 2] / half[2]], 1)
    np.testing.assert_allclose(uv[top], expected, atol=1e-5)


def _checker():
    return {"type": "checkerboard", "to_uv": T().scale([8, 4, 1]),
            "color0": {"type": "rgb", "value": [0.1, 0.1, 0.1]},
            "color1": {"type": "rgb", "value": [0.8, 0.6, 0.3]}}


def _picture():
    y, x = np.mgrid[0:32, 0:64]
    img = np.stack([(x // 8 + y // 8) % 2 * 0.8 + 0.1, x / 64, y / 32], -1)
    return mi.Bitmap(img.astype(np.float32))


def _bumps():
    y, x = np.mgrid[0:64, 0:64] / 64
    n = np.stack([0.5 * np.sin(8 * np.pi * x), 0.3 * np.cos(6 * np.pi * y), np.ones_like(x)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return mi.Bitmap((n * 0.5 + 0.5).astype(np.float32))


def _heights():
    y, x = np.mgrid[0:64, 0:64] / 64
    h = 0.5 + 0.5 * np.sin(8 * np.pi * x) * np.cos(6 * np.pi * y)
    return mi.Bitmap(h.astype(np.float32)[..., None])


TURNED = T().rotate([0, 1, 0], 30).scale(0.7)
#: name -> (Mitsuba's shape, SDF shape, BSDF)
RENDERS = {
    "checkerboard sphere": ({"type": "sphere"}, mi_sdf.sphere().to_dict(),
                            lambda: {"type": "diffuse", "reflectance": _checker()}),
    "checkerboard sphere placed": ({"type": "sphere", "to_world": PLACED},
                                   {**mi_sdf.sphere().to_dict(), "to_world": PLACED},
                                   lambda: {"type": "diffuse", "reflectance": _checker()}),
    "bitmap sphere": ({"type": "sphere"}, mi_sdf.sphere().to_dict(),
                      lambda: {"type": "diffuse", "reflectance": {
                          "type": "bitmap", "bitmap": _picture(), "filter_type": "nearest"}}),
    "anisotropic sphere": ({"type": "sphere"}, mi_sdf.sphere().to_dict(),
                           lambda: {"type": "roughconductor", "material": "Cu",
                                    "alpha_u": 0.05, "alpha_v": 0.4}),
    # (bumpmap differentiates the height in uv: dp_du's length matters.)
    "bump-mapped sphere": ({"type": "sphere"}, mi_sdf.sphere().to_dict(),
                           lambda: {"type": "bumpmap", "scale": 0.3,
                                    "arg": {"type": "bitmap", "bitmap": _heights(), "raw": True},
                                    "bsdf": {"type": "roughplastic", "alpha": 0.1}}),
    "normal-mapped box": ({"type": "cube", "to_world": TURNED},
                          {**mi_sdf.box().to_dict(), "to_world": TURNED},
                          lambda: {"type": "normalmap",
                                   "normalmap": {"type": "bitmap", "bitmap": _bumps(), "raw": True},
                                   "bsdf": {"type": "roughplastic", "alpha": 0.1}}),
}


@pytest.mark.parametrize("name", sorted(RENDERS))
@pytest.mark.slow
def test_textured_render_matches_mitsubas_shape(name):
    ref_shape, sdf_shape, bsdf = RENDERS[name]
    ref = studio({**ref_shape, "bsdf": bsdf()}, integrator="path", spp=64)
    test = studio({**sdf_shape, "bsdf": bsdf()}, spp=64)
    a, b, t = render(ref, seed=1), render(ref, seed=2), render(test, seed=3)

    def relative_rmse(x):
        return np.sqrt(np.mean((x - a) ** 2) / np.mean(a ** 2))
    # Within noise: about as far from the reference as a second seed of it
    # (a third seed scores 0.9-1.1 of it, 1.25 for the anisotropic metal's
    # fireflies; wrong uv or tangents scored 2-9).
    assert relative_rmse(t) < 1.5 * relative_rmse(b)
    assert noise_ratio(t, a, b) < MAX_RATIO


def test_uv_partials_of_camera_rays_match_mitsubas_aov():
    """``sdf_aov``'s duv_dx/duv_dy (from the camera rays' differentials, as
    Mitsuba's ``aov`` computes them) and uv on an SDF sphere against
    Mitsuba's ``aov`` on its sphere, pixel by pixel (the same camera rays:
    one sample per pixel, one seed)."""
    T = mi.ScalarTransform4f

    def render(obj, integrator):
        return np.array(mi.render(mi.load_dict({
            "type": "scene", "integrator": integrator,
            "sensor": {"type": "perspective", "fov": 30,
                       "to_world": T().look_at(origin=[0.3, 0.5, 4], target=[0, 0, 0],
                                               up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": 24, "height": 24,
                                "rfilter": {"type": "box"}},
                       "sampler": {"type": "independent", "sample_count": 1}},
            "obj": obj}), seed=3))
    ours = render(mi_sdf.sphere(0.8).to_dict(),
                  {"type": "sdf_aov", "aovs": "depth,uv,duv_dx,duv_dy"})[..., -7:]
    ref = render({"type": "sphere", "radius": 0.8},
                 {"type": "aov", "aovs": "d:depth,uv:uv,dx:duv_dx,dy:duv_dy"})
    hit = (ours[..., 0] > 0) & (ref[..., 0] > 0)
    assert hit.sum() > 100
    assert np.abs(ref[..., 3:][hit]).max() > 0.01  # (the partials are there to compare)
    np.testing.assert_allclose(ours[..., 1:][hit], ref[..., 1:][hit], atol=2e-5)
