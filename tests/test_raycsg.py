"""Ray-CSG tracing (method="csg"): closed-form leaf intervals, set operations
on the ray, sphere-traced leaves, two-sided starts, and its cost."""

import numpy as np
import pytest
import mitsuba as mi

import mi_sdf
from catalogue import CATALOGUE
from helpers import evaluate, unit
from test_tracing import box_t, rays, sphere_t


def _rays(rng, n, target=0.9, axis_aligned=0.2):
    """Rays from radius 3 towards the origin region; a fraction have
    directions with exact zero components (parallel to slabs and axes)."""
    o = unit(rng, n) * 3.0
    d = rng.uniform(-target, target, size=(n, 3)) - o
    flat = rng.random(n) < axis_aligned
    d[flat, rng.integers(0, 3, flat.sum())] = 0.0
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return o, d


def _first_crossing(node, o, d, t_max=6.0, n=6001):
    """Ground truth: first sample where the field is <= 0 (its sign is exact
    for bounds too), and the sampling step."""
    ts = np.linspace(0, t_max, n)
    pts = (o[:, None, :] + ts[None, :, None] * d[:, None, :]).reshape(-1, 3)
    inside = (evaluate(node, pts) <= 0).reshape(len(o), -1)
    return np.where(inside.any(1), ts[np.argmax(inside, axis=1)], np.inf), ts[1] - ts[0]


CLOSED_FORM = {
    "sphere": mi_sdf.sphere(radius=0.7, center=(0.1, -0.2, 0.05)),
    "box": mi_sdf.box(half_extents=(0.6, 0.3, 0.8), center=(0.0, 0.1, -0.1)),
    "capped_cylinder": mi_sdf.capped_cylinder(radius=0.5, half_height=0.7),
    "infinite_cylinder": mi_sdf.infinite_cylinder(radius=0.4, center=(0.1, 0, 0)),
    "plane": mi_sdf.plane(normal=(0.3, 1.0, -0.2), offset=0.1),
    "capsule": mi_sdf.capsule(a=(-0.5, -0.2, 0.1), b=(0.4, 0.5, -0.2), radius=0.3),
    "capsule_point": mi_sdf.capsule(a=(0.1, 0.2, 0.0), b=(0.1, 0.2, 0.0), radius=0.5),
    "octahedron": mi_sdf.octahedron(size=0.8, center=(0.1, 0.0, -0.1)),
    "ellipsoid": mi_sdf.ellipsoid(radii=(0.9, 0.4, 0.6), center=(0.0, 0.1, 0.0)),
}


@pytest.mark.parametrize("name", sorted(CLOSED_FORM))
def test_closed_form_intervals_match_the_sign_of_the_field(rng, name):
    node = CLOSED_FORM[name]
    o, d = _rays(rng, 600)
    ray_o = mi.Point3f(*o.T.astype(np.float32))
    ray_d = mi.Vector3f(*d.T.astype(np.float32))
    t_in, t_out = (np.array(x, dtype=np.float64) for x in node.ray_interval(ray_o, ray_d))
    assert not np.any(np.isnan(t_in)) and not np.any(np.isnan(t_out))
    assert np.all(t_in <= t_out)
    ts = np.linspace(-1, 7, 801)
    pts = (o[:, None, :] + ts[None, :, None] * d[:, None, :]).reshape(-1, 3)
    f = evaluate(node, pts).reshape(len(o), -1)
    in_interval = (ts[None] >= t_in[:, None]) & (ts[None] < t_out[:, None])
    clear = np.abs(f) > 1e-4  # samples on the surface itself may go either way
    np.testing.assert_array_equal(in_interval[clear], (f < 0)[clear])
    if name != "plane":
        assert np.isfinite(t_in).any() and np.isinf(t_in).any()  # hits and misses


def _box_minus_sphere_t(o, d, h, r):
    """float64 ray-CSG of box(h) minus sphere(r) for rays starting outside."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-h - o) / d, (h - o) / d
    b_in = np.nanmax(np.minimum(t1, t2), axis=1)
    b_out = np.nanmin(np.maximum(t1, t2), axis=1)
    b = (o * d).sum(1)
    disc = b * b - ((o * o).sum(1) - r * r)
    s_in = np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
    s_out = np.where(disc > 0, -b + np.sqrt(np.maximum(disc, 0)), -np.inf)
    in_box = (b_in <= b_out) & (b_out > 0)
    b_in = np.maximum(b_in, 0)
    covered = (s_in <= b_in) & (b_in < s_out)
    t = np.where(covered, s_out, b_in)
    return np.where(in_box & (t < b_out), t, np.inf)


def test_csg_hits_are_exact_whatever_eps(rng):
    """With closed-form leaves the hit is the exact ray-CSG answer, not an
    eps-shell: even at eps = 1e-2 it agrees with float64 ray casting."""
    h = np.array([0.7, 0.5, 0.6])
    node = mi_sdf.box(half_extents=tuple(h)) - mi_sdf.sphere(radius=0.75)
    o, d = _rays(rng, 3000, target=0.8, axis_aligned=0.0)
    truth = _box_minus_sphere_t(o, d, h, 0.75)
    r = mi_sdf.trace(node, rays(o, d), eps=1e-2, method="csg")
    hit = np.array(r.hit)
    assert hit.mean() > 0.3
    np.testing.assert_array_equal(hit, np.isfinite(truth))
    np.testing.assert_allclose(np.array(r.t)[hit], truth[hit], atol=2e-6)


MIXED = {
    # Marched leaves (torus, smooth blend, twist) among closed-form ones.
    "torus_minus_box": lambda: mi_sdf.torus(major_radius=0.6, minor_radius=0.2)
    - mi_sdf.box(half_extents=(0.3, 0.5, 0.9), center=(0.5, 0, 0)),
    "smooth_and_planes": lambda: mi_sdf.smooth_union(
        mi_sdf.sphere(radius=0.5, center=(-0.3, 0, 0)), mi_sdf.sphere(radius=0.4, center=(0.4, 0, 0)),
        k=0.3) & mi_sdf.plane(normal=(0, 1, 0.3), offset=0.1) & -mi_sdf.infinite_cylinder(radius=0.15),
    "twist_union_scaled_sphere": lambda: mi_sdf.union(
        mi_sdf.twist(mi_sdf.box(half_extents=(0.3, 0.6, 0.2)), rate=90),
        mi_sdf.sphere(radius=0.5).transform(mi.ScalarTransform4f().translate([0.5, 0.2, 0])
                                            .scale([1.0, 0.4, 0.7]))),
}


MIXED["bend_minus_sphere"] = lambda: mi_sdf.bend(
    mi_sdf.box(half_extents=(0.8, 0.1, 0.2)), rate=90) - mi_sdf.sphere(radius=0.2, center=(0, 0.3, 0))
TREES = {**CATALOGUE, **MIXED}


#: The trees of the fast subset (-m "not slow"): a closed-form leaf, the
#: catalogue's CSG part, marched leaves among closed forms, a warp.
FAST_TREES = ("box", "csg_part", "torus_minus_box", "bend_minus_sphere")


@pytest.mark.parametrize("name", [n if n in FAST_TREES else pytest.param(n, marks=pytest.mark.slow)
                                  for n in sorted(TREES)])
def test_csg_agrees_with_dense_sampling_and_with_hart(rng, name):
    node = TREES[name]()
    o, d = _rays(rng, 800, target=0.7)
    first, step = _first_crossing(node, o, d)
    r = mi_sdf.trace(node, rays(o, d), eps=1e-6, max_iter=1024, method="csg")
    hart = mi_sdf.trace(node, rays(o, d), eps=1e-6, max_iter=1024, method="hart")
    hit, t = np.array(r.hit), np.array(r.t)
    assert not np.any(np.array(r.exhausted))
    # Hit/miss as sampled, except rays that graze the surface between samples.
    sampled = np.isfinite(first)
    assert np.mean(hit != sampled) < 0.005
    both = hit & sampled
    assert np.all(t[both] <= first[both] + 1e-4)  # never past the surface
    assert np.all(t[both] >= first[both] - step - 1e-4)
    # Hart stops in its eps-shell before the surface (farther before it on
    # grazing rays, eps/cos): never after the csg hit, usually within 1e-5.
    same = hit & np.array(hart.hit)
    t_hart = np.array(hart.t)[same]
    assert np.all(t_hart <= t[same] + 2e-5)
    assert np.median(t[same] - t_hart) < 1e-5


@pytest.mark.parametrize("name", sorted(MIXED))
@pytest.mark.slow
def test_csg_with_few_iterations_stays_before_the_surface(rng, name):
    node = MIXED[name]()
    o, d = _rays(rng, 600, target=0.7)
    first, _ = _first_crossing(node, o, d)
    reached = np.isfinite(first)
    for k in (1, 2, 4, 8):
        r = mi_sdf.trace(node, rays(o, d), eps=1e-6, max_iter=k, method="csg")
        t_last = np.array(r.t_last)
        assert np.all(t_last[reached] <= first[reached] + 1e-4), k
        # A march that ran out is reported as exhausted, never as a hit.
        assert not np.any(np.array(r.hit) & np.array(r.exhausted))


def test_csg_two_sided_leaves_the_solid_where_hart_does(rng):
    node = CATALOGUE["csg_part"]()
    p = rng.uniform(-0.8, 0.8, size=(20000, 3))
    p = p[evaluate(node, p) < -0.02][:1500]
    d = unit(rng, len(p))
    csg = mi_sdf.trace(node, rays(p, d), eps=1e-6, method="csg")
    hart = mi_sdf.trace(node, rays(p, d), eps=1e-6, method="hart")
    assert np.all(np.array(csg.inside)) and np.all(np.array(csg.hit))
    np.testing.assert_allclose(np.array(csg.t), np.array(hart.t), atol=5e-5)
    one_sided = mi_sdf.trace(node, rays(p, d), eps=1e-6, method="csg", two_sided=False)
    np.testing.assert_array_equal(np.array(one_sided.t), 0.0)  # a hit at the start


def test_csg_agrees_with_analytic_sphere_and_box(rng):
    o, d = _rays(rng, 3000, target=0.9, axis_aligned=0.3)
    h = np.array([0.8, 0.5, 0.6])
    for node, truth in ((mi_sdf.sphere(radius=1.0), sphere_t(o, d, 1.0)),
                        (mi_sdf.box(half_extents=tuple(h)), box_t(o, d, h))):
        r = mi_sdf.trace(node, rays(o, d), method="csg")
        hit = np.array(r.hit)
        np.testing.assert_array_equal(hit, np.isfinite(truth))
        np.testing.assert_allclose(np.array(r.t)[hit], truth[hit], rtol=1e-5, atol=1e-6)


def test_csg_needs_at_most_half_the_evaluations_of_hart_on_a_csg_part(rng):
    """Cost in whole-tree evaluations (closed-form intervals and the start
    test included) for rays aimed at the part."""
    node = CATALOGUE["csg_part"]()
    o, d = _rays(rng, 4000, target=0.6, axis_aligned=0.0)
    csg = mi_sdf.trace(node, rays(o, d), eps=1e-6, method="csg")
    hart = mi_sdf.trace(node, rays(o, d), eps=1e-6, method="hart")
    np.testing.assert_array_equal(np.array(csg.hit), np.array(hart.hit))
    assert np.array(csg.iterations).mean() < 0.5 * np.array(hart.iterations).mean()


def test_csg_marches_a_warped_leaf_by_local_bounds(rng):
    """A bend under a difference: ray-CSG marches the bend alone, by local
    bounds, and so needs fewer evaluations than Hart on the whole tree."""
    node = MIXED["bend_minus_sphere"]()
    o, d = _rays(rng, 3000, target=0.6, axis_aligned=0.0)
    csg = mi_sdf.trace(node, rays(o, d), eps=1e-5, max_iter=1024, method="csg")
    hart = mi_sdf.trace(node, rays(o, d), eps=1e-5, max_iter=1024, method="hart")
    np.testing.assert_array_equal(np.array(csg.hit), np.array(hart.hit))
    assert np.array(csg.iterations).mean() < 0.8 * np.array(hart.iterations).mean()


def test_csg_on_a_tree_without_set_operations_is_harts_march(rng):
    """Nothing to decide on the ray: ``csg`` says it traced by Hart's march
    (what ``--explain`` and TraceResult.method report), and its hits are
    right, as dense sampling of the field along each ray finds them."""
    node = mi_sdf.smooth_union(mi_sdf.sphere(radius=0.5), mi_sdf.torus(), k=0.2)
    o, d = _rays(rng, 500)
    csg = mi_sdf.trace(node, rays(o, d), eps=1e-5, method="csg")
    assert csg.method == "hart"
    first, step = _first_crossing(node, o, d)
    hit, t = np.array(csg.hit), np.array(csg.t)
    sampled = np.isfinite(first)
    assert np.mean(hit != sampled) < 0.01 and hit.sum() > 100
    both = hit & sampled
    assert np.all((t[both] <= first[both] + 1e-4) & (t[both] >= first[both] - step - 1e-4))
