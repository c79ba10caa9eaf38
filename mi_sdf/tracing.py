"""Sphere tracing of an SDF node, vectorised with ``dr.while_loop``.

The reference method is Hart's algorithm as the paper's Figure 1 states it::

    t := 0; i := 0
    while i < i_max and f(p + t·v) > eps:  t := t + f(p + t·v);  i := i + 1

with three additions that rendering needs: the march is clipped to the ray's
[0, maxt] and to the node's bounding box; the step is f / L so that bounds
with Lipschitz constant L > 1 never overstep; and a ray whose start lies
inside the solid (f < 0) marches on -f and so finds where it leaves.
"""

import math

import drjit as dr
import mitsuba as mi

METHODS = ("hart",)

#: 8 float32 ulps, relative: the finest resolvable distance at a coordinate.
FLOAT_REL_EPS = 8 * 2.0 ** -24


class TraceResult:
    """Per-ray result of :func:`trace`.

    ``t``: hit distance, ``inf`` where ``hit`` is False. ``hit``: the march
    converged (|f| <= eps) at t <= maxt. ``iterations``: number of distance
    evaluations. ``exhausted``: the ray used all ``max_iter`` evaluations
    without converging or leaving the bounds; it is reported as a miss, never
    as a hit at the last position. ``inside``: the ray started inside the
    solid, so ``t`` is where it leaves. ``residual``: |f| at the last point.
    """

    def __init__(self, t, hit, iterations, exhausted, inside, residual):
        self.t, self.hit, self.iterations = t, hit, iterations
        self.exhausted, self.inside, self.residual = exhausted, inside, residual

    def __repr__(self):
        return (f"TraceResult(t={self.t}, hit={self.hit}, iterations={self.iterations}, "
                f"exhausted={self.exhausted})")


def check_settings(func, eps, max_iter, method):
    """Validate tracer settings; raise ValueError naming the parameter."""
    from . import validate
    eps = validate.positive(func, "eps", eps)
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
        raise ValueError(f"{func}(): parameter 'max_iter' must be an integer >= 1, "
                         f"got {max_iter!r}")
    if method not in METHODS:
        raise ValueError(f"{func}(): parameter 'method' must be one of {METHODS}, "
                         f"got {method!r}")
    return eps, max_iter, method


def bounded_box(node, func="trace"):
    """The node's bounding box as a JIT ``mi.BoundingBox3f``; refuses
    unbounded trees (a half-space alone, a complement) with a clear error."""
    b = node.bbox()
    if not node.is_bounded():
        raise ValueError(f"{func}(): the SDF tree {node.TYPE!r} is unbounded (bounding box "
                         f"{b}); intersect infinite primitives with a bounded shape")
    return mi.BoundingBox3f(mi.Point3f(*b.min), mi.Point3f(*b.max))


def trace(node, ray, eps=1e-4, max_iter=256, method="hart", active=True):
    """Sphere-trace ``node`` along ``ray`` (``mi.Ray3f`` with unit direction).

    Returns a :class:`TraceResult`. ``eps`` is the absolute convergence
    threshold on f / L.
    """
    eps, max_iter, method = check_settings("trace", eps, max_iter, method)
    box = bounded_box(node)
    inv_l = 1.0 / node.lipschitz

    in_box, t0, t1 = box.ray_intersect(ray)
    t_start = dr.maximum(t0, 0.0)
    t_end = dr.minimum(t1, ray.maxt)
    active = mi.Bool(active) & in_box & (t_start <= t_end)
    t_start = dr.select(active, t_start, 0.0)

    f_start = node.eval(ray(t_start)) * inv_l
    inside = active & (f_start < 0)
    sign = dr.select(inside, -1.0, 1.0)

    # Float32 cannot resolve distances finer than a few ulps of the
    # coordinates, so the threshold never drops below that (far-away objects
    # would otherwise exhaust max_iter instead of converging).
    scale = dr.max(dr.abs(ray.o))

    def tolerance(t):
        return dr.maximum(eps, FLOAT_REL_EPS * (scale + t))

    def cond(t, f, i, marching):
        return marching & (f > tolerance(t)) & (i < max_iter)

    def body(t, f, i, marching):
        t = t + f
        marching = t <= t_end
        f = dr.select(marching, sign * node.eval(ray(t)) * inv_l, f)
        return t, f, i + dr.select(marching, 1, 0), marching

    t, f, i, marching = dr.while_loop(
        (t_start, sign * f_start, mi.UInt32(dr.select(active, 1, 0)), mi.Bool(active)),
        cond, body, labels=("t", "f", "i", "marching"), label="sphere_trace")

    hit = marching & (f <= tolerance(t))
    exhausted = marching & ~hit
    return TraceResult(t=dr.select(hit, t, math.inf), hit=hit, iterations=i,
                       exhausted=exhausted, inside=inside, residual=dr.abs(f))
