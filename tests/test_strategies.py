"""Every tracing strategy: no overshoot, hit error within its stated bound,
agreement on hit/miss."""

import numpy as np
import pytest

import mi_sdf
from helpers import unit
from test_tracing import box_t, rays, sphere_t

STRATEGIES = [
    {"method": "hart"},
    {"method": "relaxed"},
    {"method": "hart", "refine": True},
    {"method": "relaxed", "refine": True},
    {"method": "relaxed", "relative": True},
    {"method": "local"},
    {"method": "local", "refine": True},
    {"method": "csg"},
    {"method": "csg", "refine": True},
]
IDS = ["-".join(f"{k}={v}" for k, v in s.items()) for s in STRATEGIES]


def _rays(rng, n=2000, target=0.7):
    o = unit(rng, n) * 3.0
    d = rng.uniform(-target, target, size=(n, 3)) - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("opts", STRATEGIES, ids=IDS)
@pytest.mark.slow
def test_no_step_ever_passes_the_surface(rng, opts):
    """The march after k evaluations (k from 1 to 40) lies before the first
    surface crossing (ground truth: dense sampling of the exact CSG)."""
    h = np.array([0.7, 0.5, 0.6])
    node = mi_sdf.box(half_extents=tuple(h)) - mi_sdf.sphere(radius=0.75)
    o, d = _rays(rng, 1500)
    # Ground truth: densely sampled sign changes of the exact field along the ray.
    ts = np.linspace(0, 6, 6001)
    pts = o[:, None, :] + ts[None, :, None] * d[:, None, :]
    inside_box = np.all(np.abs(pts) < h, axis=-1)
    outside_sphere = np.linalg.norm(pts, axis=-1) > 0.75
    solid = inside_box & outside_sphere
    first = np.where(solid.any(1), ts[np.argmax(solid, axis=1)], np.inf)
    previous = np.zeros(len(o))
    for k in (1, 2, 3, 4, 6, 9, 13, 19, 28, 40):
        r = mi_sdf.trace(node, rays(o, d), eps=1e-5, max_iter=k, **opts)
        t_last = np.array(r.t_last)
        reached = np.isfinite(first)
        assert np.all(t_last[reached] <= first[reached] + 1e-3), k
        # Marches only move forward (also past rejected relaxed steps).
        marching = np.array(r.exhausted)
        assert np.all(t_last[marching] >= previous[marching] - 1e-6)
        previous = t_last


@pytest.mark.parametrize("opts", STRATEGIES, ids=IDS)
def test_hit_error_within_stated_bound(rng, opts):
    o, d = _rays(rng)
    eps = 1e-3
    r = mi_sdf.trace(mi_sdf.sphere(radius=1.0), rays(o, d), eps=eps, max_iter=512, **opts)
    t_true = sphere_t(o, d, 1.0)
    hit = np.array(r.hit)
    # A ray that passes within eps of the surface converges there: a hit by
    # the definition of eps. Elsewhere hit/miss is exact.
    closest = np.linalg.norm(o - (o * d).sum(1, keepdims=True) * d, axis=1)
    clear = np.abs(closest - 1.0) > 2 * eps
    np.testing.assert_array_equal(hit[clear], np.isfinite(t_true)[clear])
    p = o + d * np.where(hit, t_true, 0)[:, None]
    cos = np.abs((p * d).sum(1))
    ok = hit & np.isfinite(t_true) & (cos > 0.2)
    err = t_true[ok] - np.array(r.t)[ok]
    assert np.all(err >= -1e-5)  # never behind the surface
    tol = eps * t_true[ok] if opts.get("relative") else eps
    if opts.get("refine"):
        # Refinement: the error is no longer bounded below by eps.
        assert np.percentile(err, 99) < 1e-2 * eps
    else:
        assert np.all(err <= 1.5 * tol / cos[ok])


@pytest.mark.parametrize("opts", STRATEGIES, ids=IDS)
def test_all_strategies_agree_on_hit_and_miss(rng, opts):
    h = np.array([0.8, 0.5, 0.6])
    o, d = _rays(rng, 3000, target=1.0)
    r = mi_sdf.trace(mi_sdf.box(half_extents=tuple(h)), rays(o, d), eps=1e-5, max_iter=512,
                     **opts)
    np.testing.assert_array_equal(np.array(r.hit), np.isfinite(box_t(o, d, h)))


def test_relaxed_needs_fewer_evaluations_than_hart_at_shallow_incidence(rng):
    # Rays skimming a floor: f falls slowly along the ray, Hart's steps shrink
    # geometrically, over-relaxation takes longer ones.
    n = 2000
    o = np.stack([rng.uniform(-1, 1, n), np.full(n, 0.3), np.full(n, -3.0)], axis=1)
    d = np.stack([np.zeros(n), np.full(n, -0.1), np.ones(n)], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # (The small sphere lifts the bounding box above the ray origins.)
    node = mi_sdf.box(half_extents=(4, 0.1, 4), center=(0, -0.1, 0)) | mi_sdf.sphere(
        radius=0.2, center=(0, 1, 5))
    it = {m: np.array(mi_sdf.trace(node, rays(o, d), eps=1e-5, method=m).iterations).mean()
          for m in ("hart", "relaxed")}
    assert it["relaxed"] < it["hart"]


def test_bad_omega_is_rejected():
    with pytest.raises(ValueError, match="'omega'"):
        mi_sdf.trace(mi_sdf.sphere(), rays([[0, 0, -3]], [[0, 0, 1]]), omega=2.5)


WARPED = {
    "twist": lambda: mi_sdf.twist(mi_sdf.box(half_extents=(0.4, 0.8, 0.25)), rate=120),
    "bend": lambda: mi_sdf.bend(mi_sdf.box(half_extents=(0.8, 0.1, 0.2)), rate=90),
    "bend_in_csg": lambda: mi_sdf.bend(mi_sdf.box(half_extents=(0.8, 0.1, 0.2)), rate=90)
    - mi_sdf.sphere(radius=0.2, center=(0.0, 0.3, 0.0)),
}


@pytest.mark.parametrize("name", sorted(WARPED))
@pytest.mark.slow
def test_local_bounds_never_pass_the_surface_of_warped_shapes(rng, name):
    """Ground truth from the sign of the field on 6000 samples per ray (the
    sign is exact for bounds too): after every evaluation count k the local
    march is still before the first sign change."""
    node = WARPED[name]()
    o, d = _rays(rng, 800, target=0.6)
    ts = np.linspace(0, 6, 6001)
    pts = (o[:, None, :] + ts[None, :, None] * d[:, None, :]).reshape(-1, 3)
    from helpers import evaluate
    inside = (evaluate(node, pts) <= 0).reshape(len(o), -1)
    first = np.where(inside.any(1), ts[np.argmax(inside, axis=1)], np.inf)
    for k in (1, 2, 3, 5, 8, 13, 21, 34):
        r = mi_sdf.trace(node, rays(o, d), eps=1e-5, max_iter=k, method="local")
        t_last = np.array(r.t_last)
        reached = np.isfinite(first)
        assert np.all(t_last[reached] <= first[reached] + 1e-3), k


@pytest.mark.parametrize("name", ["bend", "bend_in_csg"])
def test_local_bounds_take_fewer_steps_where_the_global_bound_is_loose(rng, name):
    node = WARPED[name]()
    o, d = _rays(rng, 3000, target=0.6)
    hart = mi_sdf.trace(node, rays(o, d), eps=1e-5, max_iter=1024, method="hart")
    local = mi_sdf.trace(node, rays(o, d), eps=1e-5, max_iter=1024, method="local")
    np.testing.assert_array_equal(np.array(local.hit), np.array(hart.hit))
    assert np.array(local.iterations).mean() < 0.9 * np.array(hart.iterations).mean()
