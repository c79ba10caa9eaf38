"""Hard cases stay numerically stable. Each test states the guaranteed
behaviour; README's "Numerical behaviour" section lists them."""

import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from helpers import evaluate, normal, unit
from test_tracing import box_t, rays, sphere_t

EPS = 1e-4
#: Hart's march and ray-CSG (the shape's default for these closed-form primitives).
METHODS = ["hart", "csg"]


def _finite_result(r):
    for name in ("iterations", "residual", "t_last"):
        assert np.all(np.isfinite(np.array(getattr(r, name), dtype=np.float64))), name
    t = np.array(r.t)
    assert np.all(np.isfinite(t[np.array(r.hit)]))
    assert np.all(np.isinf(t[~np.array(r.hit)]))


# ------------------------------------------------------------ grazing rays
@pytest.mark.parametrize("method", METHODS)
def test_tangent_and_near_tangent_rays_at_a_sphere(method):
    """Rays whose closest approach to the surface exceeds 2 eps miss (a
    near miss crawls: it may exhaust max_iter, and is then flagged, still a
    miss); rays within eps may hit (within tolerance); rays entering at
    1e-3 ... 1e-6 rad from tangency hit, never past the surface."""
    n = 64
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    side = np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], axis=1)
    d = np.tile([0.0, 0.0, 1.0], (n, 1))
    for offset, expect in ((2.5 * EPS, False), (10 * EPS, False), (0.0, None)):
        o = side * (1.0 + offset) + np.array([0, 0, -3.0])
        r = mi_sdf.trace(mi_sdf.sphere(radius=1.0), rays(o, d), method=method, eps=EPS)
        _finite_result(r)
        if expect is not None:
            assert not np.any(np.array(r.hit))
        else:
            assert not np.any(np.array(r.exhausted))
    for angle in (1e-3, 1e-4, 1e-5, 1e-6):
        # Tilt tangent rays inward by `angle`: they enter the sphere.
        o = np.tile([1.0, 0.0, -3.0], (1, 1))
        dd = np.array([[-np.sin(angle), 0.0, np.cos(angle)]])
        r = mi_sdf.trace(mi_sdf.sphere(radius=1.0), rays(o, dd), method=method, eps=EPS, max_iter=1024)
        _finite_result(r)
        assert r.hit[0], angle
        t_true = sphere_t(o, dd, 1.0)[0]
        # Never behind the surface (float32 rounding of a ~3-unit t aside).
        assert r.t[0] <= t_true + 1e-5


@pytest.mark.parametrize("o,d,must_hit", [
    ((-3.0, 0.5, 0.0), (1.0, 0.0, 0.0), True),          # in the plane of the top face
    ((-3.0, 0.5, 0.5), (1.0, 0.0, 0.0), True),          # along the top-front edge
    ((-3.0, -3.0, -3.0), (1.0, 1.0, 1.0), True),        # through two corners
    ((-3.0, 0.5 + 1e-6, 0.2), (1.0, 0.0, 0.0), False),  # skimming just above the face
])
@pytest.mark.parametrize("method", METHODS)
def test_rays_along_box_faces_edges_and_corners(o, d, must_hit, method):
    """Defined behaviour: rays in a face's plane, along an edge or through
    corners enter the bounds on the surface and hit there (f <= eps). A ray
    skimming within eps outside the bounds is a miss; any hit lies within
    eps of the surface. No NaN, no exhaustion."""
    h = (1.0, 0.5, 0.5)
    o, d = np.array([o]), np.array([d]) / np.linalg.norm(d)
    r = mi_sdf.trace(mi_sdf.box(half_extents=h), rays(o, d), method=method, eps=EPS)
    _finite_result(r)
    assert not r.exhausted[0]
    assert bool(r.hit[0]) == must_hit  # the skimming ray's miss too
    if not must_hit:
        return
    p = o[0] + d[0] * r.t[0]
    assert abs(evaluate(mi_sdf.box(half_extents=h), p[None])[0]) <= EPS
    n = normal(mi_sdf.box(half_extents=h), p[None])
    np.testing.assert_allclose(np.linalg.norm(n), 1.0, atol=1e-6)


def test_ray_tangent_to_torus_tube():
    torus = mi_sdf.torus(major_radius=1.0, minor_radius=0.25)
    # Tangent to the tube's top circle (y = 0.25) and just above it.
    o = np.array([[-3.0, 0.25, 0.0], [-3.0, 0.25 + 3 * EPS, 0.0]])
    d = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    r = mi_sdf.trace(torus, rays(o, d), eps=EPS, max_iter=1024)
    _finite_result(r)
    assert r.hit[0] and not r.hit[1] and not np.any(np.array(r.exhausted))


# --------------------------------------------------------- secondary rays
def _hits_on(rng, n=4000):
    """Rays from a shell of radius 3 aimed near the origin."""
    o = unit(rng, n) * 3.0
    d = -o / 3.0 + rng.normal(scale=0.1, size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return o, d


@pytest.mark.parametrize("name", ["sphere", "box"])
def test_outgoing_secondary_rays_never_rehit_their_convex_origin(rng, name):
    """Rays spawned from an SDF hit into the outer hemisphere (down to 1e-3
    from the tangent plane) see no hit on a convex object: no acne."""
    from mi_sdf.plugins.scene.queries import SceneQueries
    node = mi_sdf.sphere(radius=1.0) if name == "sphere" else mi_sdf.box(
        half_extents=(0.8, 0.6, 0.7))
    scene = mi.load_dict({"type": "scene", "obj": node.to_dict()})
    tracer = SceneQueries(scene)
    o, d = _hits_on(rng)
    hit = tracer.ray_intersect(rays(o, d))
    valid = np.array(hit.si.is_valid())
    assert valid.mean() > 0.95
    n = np.stack([np.array(hit.si.n[i]) for i in range(3)], axis=1)
    wo = unit(rng, len(o))
    wo = np.where(((wo * n).sum(1) < 0)[:, None], -wo, wo)
    # Include near-tangent directions.
    wo[:500] = wo[:500] - n[:500] * ((wo[:500] * n[:500]).sum(1) - 1e-3)[:, None]
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    secondary = tracer.spawn_ray(hit, mi.Vector3f(*(wo[:, i].astype(np.float32) for i in range(3))))
    again = tracer.ray_intersect(secondary)
    assert not np.any(np.array(again.si.is_valid())[valid])


def test_refracted_rays_find_the_exit(rng):
    """Rays spawned into a transmissive SDF trace its inside and leave where
    the analytic sphere says."""
    from mi_sdf.plugins.scene.queries import SceneQueries
    scene = mi.load_dict({"type": "scene", "obj": mi_sdf.sphere(radius=1.0).to_dict(
        bsdf={"type": "dielectric"})})
    tracer = SceneQueries(scene)
    o, d = _hits_on(rng, 2000)
    hit = tracer.ray_intersect(rays(o, d))
    valid = np.array(hit.si.is_valid())
    eps = [s for s in scene.shapes() if hasattr(s, "settings")][0].eps
    n = np.stack([np.array(hit.si.n[i]) for i in range(3)], axis=1)
    wi = unit(rng, len(o))
    wi = np.where(((wi * n).sum(1) > 0)[:, None], -wi, wi)
    inner = tracer.spawn_ray(hit, mi.Vector3f(*(wi[:, i].astype(np.float32) for i in range(3))))
    out = tracer.ray_intersect(inner)
    assert np.all(np.array(out.si.is_valid())[valid])
    # The exit lies within eps of the surface, eps / cos(exit angle) along the ray.
    q = np.stack([np.array(out.si.p[i]) for i in range(3)], axis=1)[valid]
    assert np.all(np.abs(np.linalg.norm(q, axis=1) - 1.0) <= eps * 1.01)
    ob = np.stack([np.array(inner.o[i]) for i in range(3)], axis=1).astype(np.float64)[valid]
    expected = sphere_t(ob, wi[valid], 1.0)
    exit_cos = np.abs((q / np.linalg.norm(q, axis=1, keepdims=True) * wi[valid]).sum(1))
    err = np.abs(np.array(out.si.t)[valid] - expected)
    assert np.all(err <= eps / np.maximum(exit_cos, 1e-3) + 1e-5)


# ----------------------------------------------------------- thin features
@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (1, 1, 0), (1, 2, 3)])
@pytest.mark.parametrize("method", METHODS)
def test_thin_plate_never_tunnels(rng, axis, method):
    """A plate 1e-3 thick (the object is 2 across), rotated to any
    orientation, is hit by every ray through it at every eps."""
    plate = mi_sdf.box(half_extents=(1.0, 0.5e-3, 1.0)).rotate(axis, 37.0)
    o, d = _hits_on(rng, 3000)
    m = plate.matrix()
    inv = m[:3, :3].T
    ol, dl = o @ inv.T, d @ inv.T
    t_true = box_t(ol, dl, np.array([1.0, 0.5e-3, 1.0]))
    through = np.isfinite(t_true)
    for eps in (1e-2, 1e-4, 1e-6):
        r = mi_sdf.trace(plate, rays(o, d), method=method, eps=eps, max_iter=512)
        hit, exhausted = np.array(r.hit), np.array(r.exhausted)
        # Every ray through the plate stops at or before it: a hit, or (seen
        # nearly edge-on) a crawl that exhausts max_iter before the plate,
        # flagged as such. None passes through.
        assert np.all((hit | exhausted)[through]), eps
        assert np.all(np.array(r.t_last)[through] <= t_true[through] + 1e-5)
        assert exhausted.mean() < 0.002


def test_thin_shell_is_hit_from_outside_and_inside(rng):
    shell = mi_sdf.sphere(radius=1.0).shell(0.5e-3)
    o, d = _hits_on(rng, 2000)
    r = mi_sdf.trace(shell, rays(o, d), eps=1e-4)
    t = sphere_t(o, d, 1.0005)
    hit = np.isfinite(t)
    assert np.all(np.array(r.hit)[hit])
    p = o + d * t[:, None]
    cos = np.abs((p * d).sum(1) / 1.0005)
    err = np.abs(np.array(r.t)[hit] - t[hit])
    assert np.all(err <= 1e-4 / np.maximum(cos[hit], 1e-2) + 1e-5)
    inside = rays(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))
    r = mi_sdf.trace(shell, inside, eps=1e-4)
    assert r.hit[0] and abs(r.t[0] - 0.9995) < 2e-4


@pytest.mark.parametrize("method", METHODS)
def test_coplanar_faces_in_a_difference_leave_a_zero_thickness_sheet(method):
    """Defined behaviour: subtracting a box that shares a face leaves f = 0 on
    that face, so rays stop there (a sheet). Extending the subtrahend past
    the face by more than eps removes it."""
    a = mi_sdf.box(half_extents=(1.0, 1.0, 1.0))
    flush = mi_sdf.box(half_extents=(0.5, 1.0, 1.0), center=(0.5, 0.0, 0.0))
    beyond = mi_sdf.box(half_extents=(0.5 + 1e-3, 1.0 + 1e-3, 1.0 + 1e-3),
                        center=(0.5 + 1e-3, 0.0, 0.0))
    o = np.array([[3.0, 0.2, 0.1]])
    d = np.array([[-1.0, 0.0, 0.0]])
    sheet = mi_sdf.trace(a - flush, rays(o, d), method=method, eps=1e-4)
    clean = mi_sdf.trace(a - beyond, rays(o, d), method=method, eps=1e-4)
    if method == "csg":
        # Ray-CSG subtracts the intervals themselves: where the faces' ray
        # parameters coincide (here exactly) no sheet is left.
        assert sheet.hit[0] and abs(sheet.t[0] - 3.0) < 1e-6
    else:
        assert sheet.hit[0] and abs(sheet.t[0] - 2.0) < 1e-3   # stops at x = 1
    assert clean.hit[0] and abs(clean.t[0] - 3.0) < 1e-3   # reaches the cut at x = 0


@pytest.mark.parametrize("method", METHODS)
def test_coplanar_faces_in_a_union(method):
    """Defined behaviour: min(a, b) vanishes on a face that two touching
    solids share, so it is a zero set inside the union. Rays from outside
    never reach it (the outer surface comes first); a ray travelling inside
    (refraction) stops there as if leaving. Overlapping the solids by more
    than eps removes the inner face."""
    def pair(overlap):
        return mi_sdf.box(half_extents=(0.5 + overlap, 1, 1), center=(-0.5, 0, 0)) | \
            mi_sdf.box(half_extents=(0.5, 1, 1), center=(0.5, 0, 0))
    o = np.array([[0.0, 3.0, 0.0], [-0.5, 0.0, 0.0]])
    d = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
    touching = mi_sdf.trace(pair(0.0), rays(o, d), method=method, eps=1e-5)
    assert abs(touching.t[0] - 2.0) < 1e-4   # the top face from outside
    # Ray-CSG unites the intervals: no inner face; Hart stops on it.
    t_inner = 1.5 if method == "csg" else 0.5
    assert touching.inside[1] and abs(touching.t[1] - t_inner) < 1e-4
    overlapping = mi_sdf.trace(pair(1e-3), rays(o, d), method=method, eps=1e-5)
    assert abs(overlapping.t[1] - 1.5) < 1e-4  # leaves at x = 1


# ------------------------------------------------------ scale and position
@pytest.mark.parametrize("size", [1e-3, 1.0, 1e3])
@pytest.mark.parametrize("method", METHODS)
def test_tiny_and_huge_objects(rng, size, method):
    """With eps proportional to the object's size, relative hit error is the
    same at every scale (the sdf shape's default does exactly this)."""
    node = mi_sdf.sphere(radius=1.0).scale(size)
    o, d = _hits_on(rng, 2000)
    o = o * size
    r = mi_sdf.trace(node, rays(o, d), method=method, eps=5e-5 * size)
    t = sphere_t(o / size, d, 1.0) * size
    hit = np.array(r.hit)
    np.testing.assert_array_equal(hit, np.isfinite(t))
    assert np.percentile(np.abs(np.array(r.t)[hit] - t[hit]) / size, 99) < 1e-4


@pytest.mark.parametrize("method", METHODS)
def test_object_far_from_the_origin(method):
    """An object 1e4 units away, placed by a transform, viewed from 5 units:
    the march runs in coordinates centred on the object, so the hit error is
    set by the object's scale, not by its distance from the origin."""
    far = np.array([1e4, -2e4, 5e3])
    node = mi_sdf.sphere(radius=1.0).translate(tuple(far))
    rng = np.random.default_rng(3)
    o_local, d = _hits_on(rng, 1000)
    o = o_local + far
    r = mi_sdf.trace(node, rays(o, d), method=method, eps=1e-4)
    hit = np.array(r.hit)
    assert hit.mean() > 0.9
    # float32 ray origins 2e4 away carry ~1e-3 of rounding themselves; the
    # march adds nothing beyond that.
    o32 = rays(o, d).o
    o_rounded = np.stack([np.array(o32[i], dtype=np.float64) for i in range(3)], axis=1)
    t_rounded = sphere_t(o_rounded - far, d, 1.0)
    np.testing.assert_allclose(np.array(r.t)[hit], t_rounded[hit], atol=5e-4)


# --------------------------------------------------- degenerate parameters
def test_twist_of_zero_is_the_child(rng):
    box = mi_sdf.box(half_extents=(0.3, 0.6, 0.2))
    q = rng.uniform(-1, 1, size=(500, 3))
    twisted = mi_sdf.twist(box, rate=0.0)
    np.testing.assert_array_equal(evaluate(twisted, q), evaluate(box, q))
    assert twisted.exact


# ------------------------------------------------------------- exhaustion
@pytest.mark.parametrize("method", METHODS)
def test_ray_starting_on_the_surface_hits_at_zero(method):
    r = mi_sdf.trace(mi_sdf.sphere(radius=1.0), rays([[0.0, 0.0, -1.0]], [[0.0, 0.0, -1.0]]), method=method)
    assert r.hit[0] and r.t[0] == 0.0


@pytest.mark.parametrize("method", METHODS)
def test_zero_and_unnormalised_directions(method):
    """A zero direction is a miss; a direction of length 2 reports t in its
    own units (half the distance)."""
    o = np.array([[0.0, 0.0, -3.0], [0.0, 0.0, -3.0]])
    d = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    r = mi_sdf.trace(mi_sdf.sphere(radius=1.0), rays(o, d), method=method, eps=1e-6)
    assert not r.hit[0] and np.isinf(r.t[0])
    assert r.hit[1] and abs(r.t[1] - 1.0) < 1e-5


@pytest.mark.parametrize("method", METHODS)
def test_eps_larger_than_a_feature(method):
    """eps above a plate's thickness: rays are still stopped by it (no
    tunnelling), at most eps before it."""
    plate = mi_sdf.box(half_extents=(1, 1e-3, 1))
    r = mi_sdf.trace(plate, rays([[0.2, 2.0, 0.1]], [[0.0, -1.0, 0.0]]), method=method, eps=0.05)
    assert r.hit[0] and 2.0 - 1e-3 - 0.05 <= r.t[0] <= 2.0 - 1e-3


@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_zero_acne_pixels_against_the_analytic_shape(shape):
    """Direct light from a single directional emitter (no random light
    sampling) on a diffuse SDF and on Mitsuba's analytic shape, same seed:
    away from silhouettes every pixel agrees; a self-shadowed (acne) pixel
    would be dark in the SDF image."""
    from scenes_util import studio
    T = mi.ScalarTransform4f
    sun = {"sky": {"type": "directional", "direction": [-0.4, -1.0, -0.6],
                   "irradiance": {"type": "rgb", "value": [3, 3, 3]}},
           # the studio's area light, switched off
           "light": {"type": "rectangle", "to_world": T().translate([0, 0, 40]).scale(0.01)}}
    if shape == "sphere":
        sdf, ana = mi_sdf.sphere(radius=1.0), {"type": "sphere", "radius": 1.0}
    else:
        sdf = mi_sdf.box(half_extents=(0.7, 0.7, 0.7))
        ana = {"type": "cube", "to_world": T().scale(0.7)}
    bsdf = {"type": "diffuse"}
    ref = studio({**ana, "bsdf": bsdf}, integrator="path", size=64, max_depth=2, extra=sun)
    test = studio({**sdf.to_dict(), "bsdf": bsdf}, size=64, max_depth=2, extra=sun)
    a = np.array(mi.render(ref, spp=4, seed=5))
    b = np.array(mi.render(test, spp=4, seed=5))
    aov = {"integrator": {"type": "aov", "aovs": "pp:position"}, **sun}
    pos = np.array(mi.render(studio(ana, size=64, extra=aov), spp=4, seed=5))[..., :3]
    # Pixels whose 3x3 neighbourhood lies wholly on the object (its surface,
    # not the floor): no silhouette.
    on = (np.abs(evaluate(sdf, pos.reshape(-1, 3))) < 1e-3).reshape(pos.shape[:2])
    inner = on.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            inner &= np.roll(np.roll(on, dy, 0), dx, 1)
    assert inner.sum() > 200
    lum_a, lum_b = a[..., :3].mean(-1)[inner], b[..., :3].mean(-1)[inner]
    acne = lum_b < lum_a - 0.05 * np.maximum(lum_a, 0.05)
    assert acne.sum() == 0, acne.sum()
