"""Hart sphere tracing against analytic intersections (``method="hart"``: the
default, ``auto``, would trace these trees by ray-CSG)."""

import numpy as np
import pytest
import mitsuba as mi

import mi_sdf
from helpers import unit


def rays(o, d, maxt=None):
    o = np.asarray(o, np.float32)
    d = np.asarray(d, np.float32)
    r = mi.Ray3f(mi.Point3f(*o.T), mi.Vector3f(*d.T))
    if maxt is not None:
        r.maxt = mi.Float(np.asarray(maxt, np.float32))
    return r


def sphere_t(o, d, r):
    b = (o * d).sum(1)
    c = (o * o).sum(1) - r * r
    disc = b * b - c
    t = -b - np.sqrt(np.maximum(disc, 0))
    t_exit = -b + np.sqrt(np.maximum(disc, 0))
    return np.where(disc > 0, np.where(t >= 0, t, t_exit), np.inf)


def box_t(o, d, h):
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-h - o) / d, (h - o) / d
    tn = np.minimum(t1, t2).max(1)
    tf = np.maximum(t1, t2).min(1)
    hit = (tn <= tf) & (tf >= 0)
    return np.where(hit, np.where(tn >= 0, tn, tf), np.inf)


def _camera_rays(rng, n, target_radius):
    """Rays from a shell of radius 3 aimed at points within target_radius."""
    o = unit(rng, n) * 3.0
    aim = rng.uniform(-target_radius, target_radius, size=(n, 3))
    d = aim - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def test_hits_analytic_sphere_to_1e5_relative(rng):
    o, d = _camera_rays(rng, 4000, 0.6)
    r = mi_sdf.trace(mi_sdf.sphere(radius=1.0), rays(o, d), eps=1e-6, max_iter=512, method="hart")
    t = sphere_t(o, d, 1.0)
    hit = np.array(r.hit)
    np.testing.assert_array_equal(hit, np.isfinite(t))
    assert hit.mean() > 0.9
    # Away from grazing incidence the eps-shell maps to < 1e-5 relative error.
    cos = np.abs((o + d * np.where(hit, t, 0)[:, None]) * d).sum(1)
    ok = hit & (cos > 0.2)
    np.testing.assert_allclose(np.array(r.t)[ok], t[ok], rtol=1e-5)
    assert not np.any(np.array(r.exhausted))


def test_hits_analytic_box_to_1e5_relative(rng):
    h = np.array([0.8, 0.5, 0.6])
    o, d = _camera_rays(rng, 4000, 0.4)
    r = mi_sdf.trace(mi_sdf.box(half_extents=tuple(h)), rays(o, d), eps=1e-6, max_iter=512,
                     method="hart")
    t = box_t(o, d, h)
    hit = np.array(r.hit)
    np.testing.assert_array_equal(hit, np.isfinite(t))
    np.testing.assert_allclose(np.array(r.t)[hit], t[hit], rtol=1e-5)


def test_missing_rays_report_no_hit(rng):
    n = 1000
    o = unit(rng, n) * 3.0
    # Directions pointing away from the origin never meet the unit sphere.
    d = unit(rng, n)
    d = np.where(((d * o).sum(1) < 0)[:, None], -d, d)
    r = mi_sdf.trace(mi_sdf.sphere(radius=1.0), rays(o, d), method="hart")
    assert not np.any(np.array(r.hit))
    assert np.all(np.isinf(np.array(r.t)))


def test_rays_from_inside_find_the_exit(rng):
    o = unit(rng, 1000) * rng.uniform(0, 0.9, size=(1000, 1))
    d = unit(rng, 1000)
    r = mi_sdf.trace(mi_sdf.sphere(radius=1.0), rays(o, d), eps=1e-6, method="hart")
    assert np.all(np.array(r.hit)) and np.all(np.array(r.inside))
    np.testing.assert_allclose(np.array(r.t), sphere_t(o, d, 1.0), rtol=1e-5, atol=1e-6)


def test_hit_is_never_reported_beyond_maxt(rng):
    o, d = _camera_rays(rng, 1000, 0.5)
    t = sphere_t(o, d, 1.0)
    maxt = np.where(rng.uniform(size=1000) < 0.5, t * 0.999, t * 1.001)
    r = mi_sdf.trace(mi_sdf.sphere(radius=1.0), rays(o, d, maxt), eps=1e-6, method="hart")
    hit, rt = np.array(r.hit), np.array(r.t)
    assert np.all(rt[hit] <= maxt[hit])
    np.testing.assert_array_equal(hit, np.isfinite(t) & (maxt > t))


def test_exhausted_rays_are_flagged_not_hits():
    # A ray parallel to a box face at distance just above eps crawls along it.
    o = np.array([[-3.0, 0.5 + 2e-4, 0.0]])
    d = np.array([[1.0, 0.0, 0.0]])
    r = mi_sdf.trace(mi_sdf.sphere(radius=0.6) | mi_sdf.box(half_extents=(2, 0.5, 2)),
                     rays(o, d), eps=1e-4, max_iter=8, method="hart")
    assert not r.hit[0] and r.exhausted[0] and np.isinf(r.t[0])
    assert r.iterations[0] == 8


def test_lipschitz_above_one_never_tunnels(rng):
    # A sphere scaled non-uniformly through a raw shear: L stays 1 by the
    # transform's rescaling; an offset of a scaled field keeps it too.
    node = mi_sdf.sphere(radius=0.5).scale((3.0, 0.2, 1.0))
    o, d = _camera_rays(rng, 2000, 0.2)
    r = mi_sdf.trace(node, rays(o, d), eps=1e-5, max_iter=256, method="hart")
    # Ground truth: the ellipsoid x²/1.5² + y²/0.1² + z²/0.5² = 1.
    s = np.array([1.5, 0.1, 0.5])
    oo, dd = o / s, d / s
    a = (dd * dd).sum(1)
    b = (oo * dd).sum(1)
    c = (oo * oo).sum(1) - 1
    disc = b * b - a * c
    t = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / a, np.inf)
    hit, exhausted = np.array(r.hit), np.array(r.exhausted)
    # The loose bound (0.2 · child) crawls near grazing incidence: such rays
    # may exhaust max_iter, and are then flagged, never reported as hits.
    assert exhausted.mean() < 0.01
    grazing = np.abs(disc) < 1e-3 * a
    np.testing.assert_array_equal(hit[~grazing & ~exhausted],
                                  np.isfinite(t)[~grazing & ~exhausted])
    ok = hit & ~grazing
    np.testing.assert_allclose(np.array(r.t)[ok], t[ok], rtol=1e-3)


def test_unbounded_tree_is_rejected_before_tracing():
    with pytest.raises(ValueError, match="unbounded"):
        mi_sdf.trace(mi_sdf.plane(), rays([[0, 0, -3]], [[0, 0, 1]]))
    with pytest.raises(ValueError, match="unbounded"):
        mi_sdf.trace(-mi_sdf.sphere(), rays([[0, 0, -3]], [[0, 0, 1]]))


# ------------------------------------------------------- closest approach
def _reference_minimum(node, o, d, t_max, samples=200001):
    """The smallest value of the field along each ray (dense sampling)."""
    t = np.linspace(0.0, t_max, samples, dtype=np.float64)
    out = []
    for oi, di in zip(o, d):
        p = oi[None, :] + t[:, None] * di[None, :]
        f = np.asarray(node.eval(mi.Point3f(*p.T.astype(np.float32))), np.float64)
        k = int(np.argmin(f))
        out.append((t[k], f[k]))
    return np.array(out)


@pytest.mark.parametrize("node, top, axis", [
    (mi_sdf.sphere(1.0), 1.0, 0),  # a smooth minimum
    # Across the rim of a lens (the intersection of two spheres), max(d1,
    # d2) is V-shaped along the ray: its minimum is a kink.
    (mi_sdf.sphere(1.0, center=(0, 0, -0.5)) & mi_sdf.sphere(1.0, center=(0, 0, 0.5)),
     0.75 ** 0.5, 2),
], ids=["sphere", "lens rim"])
def test_closest_approach_finds_the_minimum_distance_along_a_ray(node, top, axis):
    from mi_sdf.core.tracing import closest_approach
    band = 0.05
    # Rays along x (z) passing over the top of the surface: misses by
    # 0.01..0.04 are in the band, 0.08 is not, -0.02 hits.
    gaps = np.array([0.01, 0.025, 0.04, 0.08, -0.02])
    o = np.zeros((5, 3))
    o[:, 1] = top + gaps
    o[:, axis] = -3.0
    d = np.zeros((5, 3))
    d[:, axis] = 1.0
    found, t = closest_approach(node, rays(o, d, maxt=6.0), band)
    found, t = np.asarray(found), np.asarray(t)
    ref = _reference_minimum(node, o, d, 6.0)
    assert found.tolist() == [True, True, True, False, False]
    assert (ref[:3, 1] > 0).all() and (ref[:3, 1] < band).all()
    f_at_t = np.asarray(node.eval(mi.Point3f(*(o + t[:, None] * d).T.astype(np.float32))))
    # Where found, the minimum's place to a fiftieth of the band and its
    # value to a thousandth (golden-section narrowing).
    assert np.abs(t[:3] - ref[:3, 0]).max() < band / 50
    assert np.abs(f_at_t[:3] - ref[:3, 1]).max() < band / 1000


def test_closest_approach_of_a_ray_leaving_a_surface_finds_a_rim_further_along():
    # A ray leaving a box's top face (its start is on the surface) passes
    # under a sphere by 0.02 (the band is 0.05), 1.6 bands along: the
    # search's start, moved one band along, does not skip it.
    from mi_sdf.core.tracing import closest_approach
    band = 0.05
    d = np.array([[1.0, 0.8, 0.0]]) / np.hypot(1.0, 0.8)
    o = np.array([[0.9, 0.5, 0.0]])
    up = np.array([-d[0, 1], d[0, 0], 0.0])
    node = mi_sdf.box((1.0, 0.5, 1.0)) | mi_sdf.sphere(0.3, center=o[0] + 0.08 * d[0] + 0.32 * up)
    found, t = closest_approach(node, rays(o, d, maxt=3.0), band)
    assert np.asarray(found).tolist() == [True]
    assert abs(float(t[0]) - 0.08) < band / 50


def test_closest_approach_of_a_ray_crawling_along_a_face_reaches_its_rim():
    # Just above a box's top face (by a 64th of the band: below the
    # smallest step) for 30 band widths, then past its rim: the search ends
    # at the rim's minimum rather than running out of steps on the way.
    from mi_sdf.core.tracing import closest_approach
    band = 0.05
    node = mi_sdf.box((1.0, 0.5, 1.0))
    o, d = np.array([[-0.5, 0.5 + band / 64, 0.0]]), np.array([[1.0, 0.0, 0.0]])
    found, t = closest_approach(node, rays(o, d, maxt=3.0), band)
    assert np.asarray(found).tolist() == [True]
    assert abs(float(t[0]) - 1.5) < band / 2


def test_closest_approach_of_a_ray_starting_off_the_surface_searches_from_its_start():
    # Only rays that leave a surface skip their first band: this one starts
    # half a band off a sphere and passes it closest 0.02 later.
    from mi_sdf.core.tracing import closest_approach
    band = 0.05
    o, d = np.array([[-0.02, 1.025, 0.0]]), np.array([[1.0, 0.0, 0.0]])
    found, t = closest_approach(mi_sdf.sphere(1.0), rays(o, d, maxt=3.0), band)
    assert np.asarray(found).tolist() == [True]
    assert abs(float(t[0]) - 0.02) < band / 50


def test_closest_approach_is_not_found_beyond_the_end_of_the_ray():
    # The ray ends just before its closest approach to the sphere: along
    # what there is of it the distance only falls, and no minimum is found.
    from mi_sdf.core.tracing import closest_approach
    band = 0.05
    o, d = np.array([[-1.0, 1.02, 0.0]] * 3), np.array([[1.0, 0.0, 0.0]] * 3)
    found, t = closest_approach(mi_sdf.sphere(1.0), rays(o, d, maxt=[0.99, 0.995, 1.02]), band)
    assert np.asarray(found).tolist() == [False, False, True]
