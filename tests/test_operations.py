"""The paper's statements about operations, and properties every node keeps:
Lipschitz bound, lower bound of the distance, analytic gradients, bounds."""

import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from catalogue import CATALOGUE
from helpers import brute_distance, evaluate, gradient, normal, sample_sphere

N = 4000


def _sphere_pair():
    return (mi_sdf.sphere(radius=0.6, center=(-0.3, 0, 0)),
            mi_sdf.sphere(radius=0.5, center=(0.35, 0.1, 0)))


def _boundary(rng, keep_a, keep_b, n=100_000):
    """Samples of the boundary of a CSG of the sphere pair: each sphere's
    points where the other sphere's predicate keeps them."""
    ca, cb = np.array([-0.3, 0, 0]), np.array([0.35, 0.1, 0])
    sa, sb = sample_sphere(rng, n, 0.6, ca), sample_sphere(rng, n, 0.5, cb)
    in_a = lambda p: np.linalg.norm(p - ca, axis=1) < 0.6
    in_b = lambda p: np.linalg.norm(p - cb, axis=1) < 0.5
    return np.concatenate([sa[keep_b(in_b(sa))], sb[keep_a(in_a(sb))]])


@pytest.mark.slow
def test_union_of_exact_sdfs_is_exact_outside_and_a_bound_inside(rng):
    a, b = _sphere_pair()
    node = a | b
    surface = _boundary(rng, keep_a=lambda inside: ~inside, keep_b=lambda inside: ~inside)
    q = rng.uniform(-1.3, 1.3, size=(400, 3))
    f, d = evaluate(node, q), brute_distance(q, surface)
    out = f > 0
    assert np.max(np.abs(f[out] - d[out])) < 0.02
    assert np.all(np.abs(f[~out]) <= d[~out] + 1e-5)
    # Inside, the min is a strict under-estimate somewhere (the paper's point).
    assert np.any(d[~out] - np.abs(f[~out]) > 0.03)  # beyond the 0.02 sampling error


@pytest.mark.parametrize("op,keep_a,keep_b", [
    ("intersection", lambda inside: inside, lambda inside: inside),
    ("difference", lambda inside: inside, lambda inside: ~inside),
])
@pytest.mark.slow
def test_intersection_and_difference_are_lower_bounds(rng, op, keep_a, keep_b):
    a, b = _sphere_pair()
    node = a & b if op == "intersection" else a - b
    surface = _boundary(rng, keep_a, keep_b)
    q = rng.uniform(-1.3, 1.3, size=(400, 3))
    f, d = evaluate(node, q), brute_distance(q, surface)
    assert np.all(np.abs(f) <= d + 1e-5)
    # ...and not exact: near the rim the bound is loose.
    assert np.any(d - np.abs(f) > 0.05)


def _project_to_surface(node, p, steps=30):
    """Newton steps onto {f = 0}: samples of a surface that has no
    closed-form parametrisation (smooth blends)."""
    for _ in range(steps):
        f, g = evaluate(node, p), gradient(node, p)
        p = p - (f / np.maximum((g * g).sum(1), 1e-12))[:, None] * g
    return p[np.abs(evaluate(node, p)) < 1e-5]


@pytest.mark.parametrize("name", ["smooth_union", "smooth_intersection", "smooth_difference",
                                  "ellipsoid", "twist", "bend", "nonuniform_scale", "shear"])
@pytest.mark.slow
def test_estimates_are_lower_bounds_of_the_distance(rng, name):
    node = CATALOGUE[name]()
    assert not node.exact
    b = node.bbox()
    lo, hi = np.array(b.min) - 0.3, np.array(b.max) + 0.3
    surface = _project_to_surface(node, rng.uniform(lo, hi, size=(60_000, 3)))
    assert len(surface) > 20_000
    q = rng.uniform(lo, hi, size=(400, 3))
    f, d = evaluate(node, q), brute_distance(q, surface)
    # Surface samples over-estimate d by their spacing, so compare with L·d.
    assert np.all(np.abs(f) <= node.lipschitz * d + 1e-4), np.max(np.abs(f) - d)


@pytest.mark.parametrize("name", sorted(CATALOGUE))
def test_lipschitz_bound_holds_on_random_pairs(rng, name):
    node = CATALOGUE[name]()
    b = node.bbox()
    lo, hi = np.array(b.min) - 0.5, np.array(b.max) + 0.5
    p = rng.uniform(lo, hi, size=(N, 3))
    # Far pairs and near pairs (where a wrong derivative shows).
    q = np.concatenate([rng.uniform(lo, hi, size=(N // 2, 3)),
                        p[N // 2:] + rng.normal(scale=1e-2, size=(N - N // 2, 3))])
    df = np.abs(evaluate(node, p) - evaluate(node, q))
    dist = np.linalg.norm(p - q, axis=1)
    assert np.all(df <= node.lipschitz * dist * (1 + 1e-3) + 1e-5), \
        np.max(df / np.maximum(dist, 1e-9))


@pytest.mark.parametrize("name", sorted(CATALOGUE))
def test_analytic_gradient_matches_finite_differences(rng, name):
    node = CATALOGUE[name]()
    b = node.bbox()
    lo, hi = np.array(b.min) - 0.3, np.array(b.max) + 0.3
    p = rng.uniform(lo, hi, size=(N, 3)).astype(np.float32).astype(np.float64)
    h = 1e-3
    g = gradient(node, p)
    fd, smooth = np.zeros_like(p), np.ones(len(p), bool)
    f0 = evaluate(node, p)
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        fp, fm = evaluate(node, p + e), evaluate(node, p - e)
        fd[:, i] = (fp - fm) / (2 * h)
        # Skip creases: there the one-sided slopes disagree.
        smooth &= np.abs((fp - f0) - (f0 - fm)) < 0.01 * h
    assert smooth.mean() > 0.8
    err = np.abs(g - fd)[smooth]
    # Central differences of float32 values resolve ~1e-4: the catalogue's
    # 99th percentiles are 6e-6 to 7e-5, so a gradient 0.1 % off (5e-4 on
    # most points) fails. A few points just across a crease (both one-sided
    # slopes alike at h, not at the point) may differ by more.
    assert np.percentile(err, 99) < 3e-4, np.percentile(err, 99)
    assert np.max(err) < 1e-2, np.max(err)


@pytest.mark.parametrize("name", sorted(CATALOGUE))
def test_bbox_contains_the_solid(rng, name):
    node = CATALOGUE[name]()
    b = node.bbox()
    assert node.is_bounded()
    lo, hi = np.array(b.min), np.array(b.max)
    span = hi - lo
    p = rng.uniform(lo - span, hi + span, size=(20_000, 3))
    solid = evaluate(node, p) <= 0
    assert solid.any()
    assert np.all((p[solid] >= lo - 1e-5) & (p[solid] <= hi + 1e-5))


SINGULAR = {
    "sphere centre": (mi_sdf.sphere(radius=1.0), [(0, 0, 0)]),
    "box centre and planes": (mi_sdf.box(), [(0, 0, 0), (0, 0.3, 0), (0.5, 0.5, 0), (1, 1, 1)]),
    "torus axis and core": (mi_sdf.torus(), [(0, 0, 0), (0, 0.7, 0), (1, 0, 0), (0, 0, 1)]),
    "cylinder axis": (mi_sdf.capped_cylinder(), [(0, 0, 0), (0, 0.2, 0), (0, 0.5, 0)]),
    "cone axis and apex": (mi_sdf.capped_cone(), [(0, 0, 0), (0, 0.5, 0), (0, -0.5, 0)]),
    "octahedron centre": (mi_sdf.octahedron(), [(0, 0, 0), (1, 0, 0), (0.5, 0.5, 0)]),
    "capsule segment": (mi_sdf.capsule(), [(0, 0, 0), (0, 0.5, 0)]),
    "ellipsoid centre": (mi_sdf.ellipsoid(), [(0, 0, 0)]),
    "csg crease": (mi_sdf.box() - mi_sdf.sphere(radius=1.2), [(1, 1, 1), (0, 0, 0), (1, 0.66, 0)]),
    "union tie": (mi_sdf.sphere(center=(-0.5, 0, 0)) | mi_sdf.sphere(center=(0.5, 0, 0)), [(0, 0, 0)]),
    "twist axis": (mi_sdf.twist(mi_sdf.box(), rate=45), [(0, 0, 0), (0, 0.5, 0)]),
    "bend axis": (mi_sdf.bend(mi_sdf.box(), rate=45), [(0, 0, 0), (0, 0, 0.5)]),
    "repeat cell wall": (mi_sdf.repeat(mi_sdf.sphere(radius=0.2), (1, 1, 1)), [(0.5, 0, 0), (0.5, 0.5, 0.5)]),
}


@pytest.mark.parametrize("name", sorted(SINGULAR))
def test_normals_are_finite_unit_vectors_at_singular_points(name):
    node, points = SINGULAR[name]
    p = np.array(points, dtype=float)
    n = normal(node, p)
    assert np.all(np.isfinite(n))
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert np.all(np.isfinite(gradient(node, p)))


def test_smooth_ops_with_k_zero_are_the_hard_ops():
    a, b = _sphere_pair()
    assert isinstance(mi_sdf.smooth_union(a, b, k=0), mi_sdf.core.operations.Union)
    assert isinstance(mi_sdf.smooth_difference(a, b, k=0), mi_sdf.core.operations.Difference)
    # A k that float32 holds as 0 (a denormal double) is k = 0 too, so the
    # node's scene form loads back (hypothesis found k = 5e-324 refused there).
    tiny = mi_sdf.smooth_union(a, b, k=5e-324)
    assert isinstance(tiny, mi_sdf.core.operations.Union)
    mi.load_dict({"type": "scene", "s": tiny.to_dict()})


def test_smooth_union_approaches_union_as_k_shrinks(rng):
    a, b = _sphere_pair()
    q = rng.uniform(-1, 1, size=(500, 3))
    hard = evaluate(a | b, q)
    for k in (1e-1, 1e-3, 1e-6):
        soft = evaluate(mi_sdf.smooth_union(a, b, k=k), q)
        assert np.all(soft <= hard + 1e-6)
        assert np.max(hard - soft) <= k / 4 + 1e-6


def test_large_k_stays_a_finite_bound(rng):
    """k far beyond the operands' size: the field stays finite, within k/4
    below the hard union, and 1-Lipschitz as its bound says (between
    pairs of points, float32 rounding of values near -k/4 aside)."""
    a, b = _sphere_pair()
    k = 1e4
    node = mi_sdf.smooth_union(a, b, k=k)
    q = rng.uniform(-2, 2, size=(500, 3))
    f, hard = evaluate(node, q), evaluate(a | b, q)
    assert np.all(np.isfinite(f)) and node.lipschitz == 1.0
    assert np.all(f <= hard + 1e-6) and np.all(hard - f <= k / 4 * (1 + 1e-6))
    i, j = rng.integers(0, len(q), size=(2, 4000))
    rounding = 4 * np.spacing(np.float32(k / 4))
    assert np.all(np.abs(f[i] - f[j]) <= np.linalg.norm(q[i] - q[j], axis=1) + rounding)
