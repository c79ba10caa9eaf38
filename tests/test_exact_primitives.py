"""The paper's Theorem 1, numerically: for every exact primitive |f(p)| is the
distance from p to the surface, and f < 0 exactly inside."""

import numpy as np
import pytest

import mi_sdf
from helpers import (brute_distance, evaluate, sample_box, sample_capsule, sample_octahedron,
                     sample_revolved, sample_sphere, sample_torus, segment_distance,
                     segment_profile)

N_SURFACE = 100_000
N_QUERY = 300


def _cone_inside(p, h, r1, r2):
    rho = np.hypot(p[:, 0], p[:, 2])
    y = p[:, 1]
    return (np.abs(y) < h) & (rho < r1 + (r2 - r1) * (y + h) / (2 * h))


CASES = {
    "sphere": (lambda: mi_sdf.sphere(radius=0.8, center=(0.1, -0.2, 0.3)),
               lambda rng, n: sample_sphere(rng, n, 0.8, (0.1, -0.2, 0.3)),
               lambda p: np.linalg.norm(p - (0.1, -0.2, 0.3), axis=1) < 0.8),
    "box": (lambda: mi_sdf.box(half_extents=(0.9, 0.5, 0.3)),
            lambda rng, n: sample_box(rng, n, (0.9, 0.5, 0.3)),
            lambda p: np.all(np.abs(p) < (0.9, 0.5, 0.3), axis=1)),
    "torus": (lambda: mi_sdf.torus(major_radius=0.8, minor_radius=0.25),
              lambda rng, n: sample_torus(rng, n, 0.8, 0.25),
              lambda p: np.hypot(np.hypot(p[:, 0], p[:, 2]) - 0.8, p[:, 1]) < 0.25),
    "capsule": (lambda: mi_sdf.capsule(a=(-0.5, -0.2, 0.1), b=(0.4, 0.5, -0.2), radius=0.3),
                lambda rng, n: sample_capsule(rng, n, (-0.5, -0.2, 0.1), (0.4, 0.5, -0.2), 0.3),
                lambda p: segment_distance(p, (-0.5, -0.2, 0.1), (0.4, 0.5, -0.2)) < 0.3),
    "capped_cylinder": (
        lambda: mi_sdf.capped_cylinder(radius=0.6, half_height=0.4),
        lambda rng, n: sample_revolved(rng, n, segment_profile(
            [((0, -0.4), (0.6, -0.4)), ((0.6, -0.4), (0.6, 0.4)), ((0.6, 0.4), (0, 0.4))])),
        lambda p: (np.hypot(p[:, 0], p[:, 2]) < 0.6) & (np.abs(p[:, 1]) < 0.4)),
    "capped_cone": (
        lambda: mi_sdf.capped_cone(half_height=0.5, bottom_radius=0.7, top_radius=0.2),
        lambda rng, n: sample_revolved(rng, n, segment_profile(
            [((0, -0.5), (0.7, -0.5)), ((0.7, -0.5), (0.2, 0.5)), ((0.2, 0.5), (0, 0.5))])),
        lambda p: _cone_inside(p, 0.5, 0.7, 0.2)),
    "octahedron": (lambda: mi_sdf.octahedron(size=0.9),
                   lambda rng, n: sample_octahedron(rng, n, 0.9),
                   lambda p: np.abs(p).sum(axis=1) < 0.9),
}


@pytest.mark.parametrize("name", [n if n in ("sphere", "box") else pytest.param(n, marks=pytest.mark.slow)
                                  for n in sorted(CASES)])
def test_distance_equals_brute_force_distance_to_surface(name, rng):
    make, sampler, inside = CASES[name]
    node = make()
    assert node.exact and node.lipschitz == 1.0
    surface = sampler(rng, N_SURFACE)
    b = node.bbox()
    lo, hi = np.array(b.min) - 0.5, np.array(b.max) + 0.5
    q = rng.uniform(lo, hi, size=(N_QUERY, 3))
    f = evaluate(node, q)
    d = brute_distance(q, surface)
    # Surface samples only overestimate the distance, by less than their spacing.
    assert np.all(np.abs(f) <= d + 1e-5), np.max(np.abs(f) - d)
    assert np.max(d - np.abs(f)) < 0.03
    np.testing.assert_array_equal(f < 0, inside(q))


def test_rounded_box_is_box_minkowski_sum(rng):
    """rounded_box = inner box ⊕ ball(r): distance outside the inner box minus r."""
    h, r = np.array([0.8, 0.5, 0.4]), 0.15
    node = mi_sdf.rounded_box(half_extents=tuple(h), radius=r)
    q = rng.uniform(-1.5, 1.5, size=(N_QUERY, 3))
    inner = sample_box(rng, N_SURFACE, h - r)
    d_inner = brute_distance(q, inner)
    inside_inner = np.all(np.abs(q) < h - r, axis=1)
    expected = np.where(inside_inner, -d_inner, d_inner) - r
    f = evaluate(node, q)
    assert np.max(np.abs(f - expected)) < 0.02


def test_plane_and_infinite_cylinder_analytic(rng):
    q = rng.uniform(-2, 2, size=(N_QUERY, 3))
    n = np.array([1.0, 2.0, -0.5])
    f = evaluate(mi_sdf.plane(normal=tuple(n), offset=0.3), q)
    np.testing.assert_allclose(f, q @ n / np.linalg.norm(n) - 0.3, atol=1e-5)
    f = evaluate(mi_sdf.infinite_cylinder(radius=0.4, center=(0.2, 0, -0.1)), q)
    np.testing.assert_allclose(f, np.hypot(q[:, 0] - 0.2, q[:, 2] + 0.1) - 0.4, atol=1e-5)


def test_similarity_transform_keeps_exactness(rng):
    node = mi_sdf.box(half_extents=(0.5, 0.3, 0.2)).rotate((1, 1, 0), 40).translate(
        (0.3, -0.1, 0.2)).scale(1.7)
    assert node.exact
    # The transformed surface is the transformed sample set.
    surface = sample_box(rng, N_SURFACE, (0.5, 0.3, 0.2))
    m = node.matrix()
    surface = surface @ m[:3, :3].T + m[:3, 3]
    q = rng.uniform(-2, 2, size=(N_QUERY, 3))
    f, d = evaluate(node, q), brute_distance(q, surface)
    assert np.all(np.abs(f) <= d + 1e-5)
    assert np.max(d - np.abs(f)) < 0.03
    assert not mi_sdf.scale(mi_sdf.box(), (1, 2, 1)).exact
