"""Closed-form ray intervals of convex primitives (for ray-CSG tracing).

A convex solid meets a ray o + t·d in one interval of t. These helpers return
it as (t_in, t_out), inside meaning t_in <= t < t_out, with t in units of d
(which need not be unit length, so an affine transform can hand its child a
local ray without renormalising). An empty interval is (inf, inf); an
unbounded end is ±inf. Degenerate directions (d parallel to a slab or to a
cylinder's axis) are decided by the origin alone, so no 0/0 ever forms.
"""

import math

import drjit as dr

INF = math.inf


def empty_where(empty, t_in, t_out):
    """(t_in, t_out), with lanes where ``empty`` holds set to (inf, inf)."""
    return dr.select(empty, INF, t_in), dr.select(empty, INF, t_out)


def intersect(*intervals):
    """Common part of several intervals."""
    t_in = intervals[0][0]
    t_out = intervals[0][1]
    for a, b in intervals[1:]:
        t_in, t_out = dr.maximum(t_in, a), dr.minimum(t_out, b)
    return empty_where(t_in >= t_out, t_in, t_out)


def hull(*intervals):
    """Union of overlapping intervals, for a convex solid made of pieces
    (a capsule: its cylinder and two end balls), whose line sections are
    single intervals however the pieces overlap."""
    empties = [a >= INF for a, _ in intervals]
    t_in = intervals[0][0]
    t_out = dr.select(empties[0], -INF, intervals[0][1])
    for (a, b), empty in zip(intervals[1:], empties[1:]):
        t_in = dr.minimum(t_in, a)
        t_out = dr.maximum(t_out, dr.select(empty, -INF, b))
    return empty_where(t_in >= t_out, t_in, t_out)


def slab(o, d, half):
    """|o + t·d| <= half along one axis (components as Dr.Jit floats)."""
    parallel = d == 0
    inv = 1.0 / dr.select(parallel, 1.0, d)
    t1, t2 = (-half - o) * inv, (half - o) * inv
    t_in = dr.select(parallel, -INF, dr.minimum(t1, t2))
    t_out = dr.select(parallel, INF, dr.maximum(t1, t2))
    return empty_where(parallel & (dr.abs(o) > half), t_in, t_out)


def ball(o, d, radius):
    """|o + t·d| <= radius, for ``o``, ``d`` 3D vectors (a sphere) or lists
    of two components (a disc in a cylinder's cross-section). Roots are taken about the
    ray's closest approach to the centre, which keeps float32 accurate for
    origins far from the primitive (the textbook b² - 4ac cancels there)."""
    a = sum(x * x for x in d)
    moving = a > 0
    a_safe = dr.select(moving, a, 1.0)
    t_mid = -sum(x * y for x, y in zip(o, d)) / a_safe
    t_mid = dr.select(moving, t_mid, 0.0)
    closest = [x + y * t_mid for x, y in zip(o, d)]
    h2 = radius * radius - sum(x * x for x in closest)
    half = dr.sqrt(dr.maximum(h2, 0.0) / a_safe)
    t_in = dr.select(moving, t_mid - half, -INF)
    t_out = dr.select(moving, t_mid + half, INF)
    return empty_where(h2 <= 0, t_in, t_out)


def half_space(height, rate):
    """height + t·rate <= 0: the ray against a plane, with ``height`` the
    origin's signed distance and ``rate`` the direction's normal component."""
    parallel = rate == 0
    t_cross = -height / dr.select(parallel, 1.0, rate)
    t_in = dr.select(parallel | (rate > 0), -INF, t_cross)
    t_out = dr.select(parallel | (rate < 0), INF, t_cross)
    return empty_where(parallel & (height > 0), t_in, t_out)

