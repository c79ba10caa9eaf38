"""Properties over random trees and rays (hypothesis): no NaN or Inf,
fields within their Lipschitz bound, reported hits within tolerance and
within [0, maxt], unit normals, deterministic results, and lit renders."""

import functools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import mi_sdf
from helpers import evaluate, normal, unit
from test_tracing import rays

SETTINGS = settings(max_examples=30, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])

coord = st.floats(-0.5, 0.5)
size = st.floats(0.1, 0.8)
vec = st.tuples(coord, coord, coord)

primitives = st.one_of(
    st.builds(mi_sdf.sphere, radius=size, center=vec),
    st.builds(mi_sdf.box, half_extents=st.tuples(size, size, size), center=vec),
    st.builds(mi_sdf.torus, major_radius=st.floats(0.3, 0.8), minor_radius=st.floats(0.05, 0.25)),
    st.builds(mi_sdf.capsule, a=vec, b=vec, radius=st.floats(0.05, 0.3)),
    st.builds(mi_sdf.capped_cone, half_height=size, bottom_radius=size, top_radius=size),
    st.builds(mi_sdf.octahedron, size=size),
    st.builds(mi_sdf.ellipsoid, radii=st.tuples(size, size, size)),
    # Unbounded alone and in a union; bounded under an intersection.
    st.builds(mi_sdf.plane, normal=st.tuples(size, coord, coord), offset=coord),
)


def _combine(children):
    pair = st.tuples(children, children)
    return st.one_of(
        pair.map(lambda ab: ab[0] | ab[1]),
        pair.map(lambda ab: ab[0] & ab[1]),
        pair.map(lambda ab: ab[0] - ab[1]),
        st.tuples(children, children, st.floats(0.0, 0.3)).map(
            lambda abk: mi_sdf.smooth_union(*abk)),
        st.tuples(children, children, st.floats(0.0, 0.3)).map(
            lambda abk: mi_sdf.smooth_difference(*abk)),
        st.tuples(children, vec, st.floats(-180, 180)).map(
            lambda c: c[0].rotate((c[1][0] + 1, c[1][1], c[1][2]), c[2])),
        st.tuples(children, st.floats(0.5, 2.0)).map(lambda c: c[0].scale(c[1])),
        st.tuples(children, st.tuples(size, size, size)).map(
            lambda c: c[0].scale(tuple(2 * x for x in c[1]))),
        # (A twist refuses a child unbounded around its axis, at construction.)
        st.tuples(children, st.floats(-90, 90)).filter(lambda c: c[0].is_bounded()).map(
            lambda c: mi_sdf.twist(c[0], c[1])),
        st.tuples(children, st.floats(0.0, 0.1)).map(lambda c: c[0].offset(c[1])),
    )


trees = st.recursive(primitives, _combine, max_leaves=5)


def _random_rays(seed, node, n=256):
    rng = np.random.default_rng(seed)
    b = node.bbox()
    lo, hi = np.array(b.min), np.array(b.max)
    centre, span = (lo + hi) / 2, np.maximum(hi - lo, 1e-3)
    # Outside, inside the bounds, and aimed at the middle.
    o = np.concatenate([centre + unit(rng, n // 2) * span.max() * 2,
                        rng.uniform(lo, hi, size=(n - n // 2, 3))])
    target = rng.uniform(lo, hi, size=(n, 3))
    d = target - o
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return o, d


@SETTINGS
@given(tree=trees, seed=st.integers(0, 2 ** 16), method=st.sampled_from(["hart", "relaxed", "local", "csg"]))
@pytest.mark.slow
def test_tracing_random_trees_is_finite_bounded_and_deterministic(tree, seed, method):
    if not tree.is_bounded():
        # (A half-space, or a union with one: trace refuses it, never
        # marches an infinite range.)
        with pytest.raises(ValueError, match="unbounded"):
            mi_sdf.trace(tree, rays(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])),
                         method=method)
        return
    o, d = _random_rays(seed, tree)
    maxt = np.random.default_rng(seed).uniform(0.5, 10, size=len(o))
    eps = 1e-4
    r1 = mi_sdf.trace(tree, rays(o, d, maxt), eps=eps, max_iter=512, method=method)
    r2 = mi_sdf.trace(tree, rays(o, d, maxt), eps=eps, max_iter=512, method=method)
    t, hit = np.array(r1.t, np.float64), np.array(r1.hit)
    np.testing.assert_array_equal(t, np.array(r2.t))
    np.testing.assert_array_equal(hit, np.array(r2.hit))
    assert np.all(np.isfinite(t[hit])) and np.all(np.isinf(t[~hit]))
    for name in ("iterations", "residual", "t_last"):
        assert np.all(np.isfinite(np.array(getattr(r1, name), np.float64))), name
    assert np.all((t[hit] >= 0) & (t[hit] <= maxt[hit] * (1 + 1e-6)))
    if hit.any():
        p = o[hit] + d[hit] * t[hit][:, None]
        f = evaluate(tree, p)
        # |f| at the hit within the threshold (f / L <= tol, float32 rounding aside).
        tol = np.maximum(eps, 8 * 2.0 ** -24 * (np.abs(o[hit]).max(1) + t[hit]))
        assert np.all(np.abs(f) <= tree.lipschitz * tol * 1.05 + 1e-5)
        n = normal(tree, p)
        assert np.all(np.isfinite(n))
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)


@SETTINGS
@given(tree=trees, seed=st.integers(0, 2 ** 16))
@pytest.mark.slow
def test_fields_are_finite_and_within_their_lipschitz_bound_normals_unit(tree, seed):
    rng = np.random.default_rng(seed)
    b = tree.bbox()
    lo = np.where(np.isfinite(b.min), b.min, -2.0) - 0.5
    hi = np.where(np.isfinite(b.max), b.max, 2.0) + 0.5
    p = rng.uniform(lo, hi, size=(512, 3))
    # Include the special points: origin, centre of the bounds, axes.
    p[:3] = [(0, 0, 0), (lo + hi) / 2, (0, 0.3, 0)]
    f = evaluate(tree, p)
    n = normal(tree, p)
    assert np.all(np.isfinite(f)) and np.all(np.isfinite(n))
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    # The field changes no faster than its Lipschitz bound (float32 rounding aside).
    i, j = rng.integers(0, len(p), size=(2, 4096))
    rounding = 1e-5 * (1 + np.abs(f).max())
    assert np.all(np.abs(f[i] - f[j])
                  <= tree.lipschitz * np.linalg.norm(p[i] - p[j], axis=1) * (1 + 1e-5) + rounding)


@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(tree=trees, bsdf=st.sampled_from(["diffuse", "roughconductor", "dielectric"]))
def test_rendered_radiance_of_random_trees_is_finite(tree, bsdf):
    from scenes_util import BSDFS, studio
    import mitsuba as mi
    if not tree.is_bounded():
        # (Mitsuba's loader passes the shape's error on as a RuntimeError.)
        with pytest.raises(RuntimeError, match="unbounded"):
            studio({**tree.to_dict(), "bsdf": BSDFS[bsdf]}, size=12, spp=4)
        return
    scene = studio({**tree.to_dict(), "bsdf": BSDFS[bsdf]}, size=12, spp=4)
    img = np.array(mi.render(scene, seed=0))
    assert np.all(np.isfinite(img)) and np.all(img >= 0)
    # Lit: an object in the studio hides part of its sky and floor, never
    # most of their light (a black image, or a dark one, is a defect).
    assert img.mean() > 0.3 * _empty_studio().mean()


@functools.cache
def _empty_studio():
    import mitsuba as mi
    from scenes_util import studio
    return np.array(mi.render(studio(None, size=12, spp=4), seed=0))
