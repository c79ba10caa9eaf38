"""Ray-CSG tracing (``trace(method="csg")``): set operations decided on the
ray instead of through their min/max distance bound.

Sphere tracing an intersection or difference steps by max(f_a, -f_b...),
which underestimates the distance near the operands' common edges (q =
sin(α/2) at an edge of angle α, the paper's point), so rays that pass an edge
crawl. Here the Boolean top of the tree is evaluated along the ray, as in
classic ray casting of CSG (Roth 1982):

* the first point at or after t of a union is the earliest first point of
  its operands;
* of an intersection, the point where all operands' first points agree,
  found by moving t to the latest of them until they do (each move is a
  lower bound, so the march never passes the surface);
* a difference is an intersection with complements; complements are pushed
  down to the leaves (De Morgan), and affine transforms hand their child the
  ray in its own frame (same t).

Leaves that are convex primitives with a closed-form ray interval
(``Node.ray_interval``: sphere, box, half-space, capped and infinite
cylinders, capsule, octahedron, ellipsoid) are intersected once per ray,
exactly. Any other subtree (smooth blends, offsets, torus, rounded box,
warps...) is sphere-traced on its own bound, which its siblings no longer
loosen: by Hart's steps, or by local bounds if it holds a twist or bend.
Every query returns (t, exact, evaluations): ``exact`` is False where a march
or an intersection loop ran out of iterations (``max_iter`` each), and t is
then only a lower bound.
"""

import functools
import math

import drjit as dr
import mitsuba as mi

from mi_sdf.core import intervals
from mi_sdf.core.operations import Complement, Difference, Intersection, Union
from mi_sdf.core.transforms import WARPS, Transform

INF = math.inf


def primitive_count(node):
    """Leaves of the node tree: the unit in which ``csg`` reports its cost."""
    return sum(primitive_count(c) for c in node.children) if node.children else 1


class _Context:
    """What every query needs: the tolerance, the end of the ray's range,
    the iteration cap of each march and of each intersection loop, and the
    marches of :mod:`mi_sdf.core.tracing` by name (``hart``, ``local``)."""

    def __init__(self, tolerance, t_end, max_iter, marches):
        self.tolerance, self.t_end, self.max_iter = tolerance, t_end, max_iter
        self.marches = marches


def _pick(mask, a, b):
    """dr.select that folds a Python bool mask at trace time."""
    if isinstance(mask, bool):
        return a if mask else b
    return dr.select(mask, a, b)


# Each query answers entry(t, active, negate, ctx) -> (t', exact, evaluations):
# t' is the first point >= t of the solid (of its complement where
# ``negate``, a Python bool or a per-ray mask); and contains(t) ->
# (whether the point at t lies inside, evaluations).

class _Closed:
    """A convex leaf with its interval [t_in, t_out), or its complement."""

    def __init__(self, interval, flip):
        self.t_in, self.t_out = interval
        self.flip = flip

    def entry(self, t, active, negate, ctx):
        t_in, t_out = self.t_in, self.t_out
        in_solid = dr.select(t < t_in, t_in, dr.select(t < t_out, t, INF))
        in_complement = dr.select((t >= t_in) & (t < t_out), t_out, t)
        return _pick(negate != self.flip, in_complement, in_solid), mi.Bool(True), mi.Float(0.0)

    def contains(self, t):
        inside = (t >= self.t_in) & (t < self.t_out)
        return (~inside if self.flip else inside), 0.0


class _Marched:
    """A subtree without a closed form, sphere-traced on its own bound (on
    its negation for a complement): by Hart's steps, or by local bounds for
    a subtree with a warp (as ``auto`` picks for whole trees). In a
    transformed frame the ray moves |d| local units per unit of t, so steps
    are f / (L·|d|)."""

    def __init__(self, node, o, d, flip):
        self.node, self.o, self.d, self.flip = node, o, d, flip
        speed = dr.norm(d)
        self.inv_speed = 1.0 / dr.select(speed > 0, speed, 1.0)
        self.warped = any(isinstance(n, WARPS) for _, n in node.walk())
        self.weight = primitive_count(node)

    def entry(self, t, active, negate, ctx):
        sign = _pick(negate != self.flip, -1.0, 1.0)
        scale = sign * self.inv_speed * self.node.inv_lipschitz()

        def field(t):
            return self.node.eval(self.o + self.d * t) * scale

        start = (mi.Float(t), field(t), mi.UInt32(1), mi.Bool(active))
        if self.warped:
            def local_step(t, radius):
                # A ball of radius r in t is one of r·|d| in the local frame.
                p = self.o + self.d * t
                return self.node.step(p, radius / self.inv_speed) * sign * self.inv_speed
            t, f, i, marching = ctx.marches["local"](local_step, ctx.tolerance, ctx.t_end,
                                                     ctx.max_iter, start, "ray_csg_leaf_local")
        else:
            t, f, i, marching = ctx.marches["hart"](field, ctx.tolerance, ctx.t_end,
                                                    ctx.max_iter, start, 1.0, "ray_csg_leaf")
        converged = marching & (f <= ctx.tolerance(t))
        # A march that left [t, t_end] is an exact miss; one that ran out of
        # iterations only knows that the surface lies beyond t.
        exact = converged | ~marching
        t = dr.select(converged | marching, t, INF)
        return t, exact, mi.Float(i) * self.weight

    def contains(self, t):
        f = self.node.eval(self.o + self.d * t)
        return (f > 0 if self.flip else f < 0), float(self.weight)


class _Combine:
    """Union (earliest operand entry) or intersection (advance t to the
    latest operand entry until all agree); negation swaps the two."""

    def __init__(self, parts, conjunctive):
        self.parts, self.conjunctive = parts, conjunctive

    def _pass(self, t, active, negate, ctx):
        results = [p.entry(t, active, negate, ctx) for p in self.parts]
        ts = [r[0] for r in results]
        first = functools.reduce(dr.minimum, ts)
        latest = functools.reduce(dr.maximum, ts)
        # A union is exact if an exact operand reaches its first point: no
        # operand is entered before its own lower bound.
        any_exact = functools.reduce(lambda a, b: a | b,
                                     [r[1] & (r[0] == first) for r in results])
        all_exact = functools.reduce(lambda a, b: a & b, [r[1] for r in results])
        agree = functools.reduce(lambda a, b: a & b, [x == latest for x in ts])
        return first, any_exact, latest, all_exact, agree, sum(r[2] for r in results)

    def contains(self, t):
        results = [p.contains(t) for p in self.parts]
        join = (lambda a, b: a & b) if self.conjunctive else (lambda a, b: a | b)
        return functools.reduce(join, [r[0] for r in results]), sum(r[1] for r in results)

    def entry(self, t, active, negate, ctx):
        conj = negate != self.conjunctive
        if conj is False:
            first, exact, _, _, _, evals = self._pass(t, active, negate, ctx)
            return first, exact, evals

        def cond(t, exact, done, evals, k):
            return active & ~done & (k < ctx.max_iter)

        def body(t, exact, done, evals, k):
            first, any_exact, latest, all_exact, agree, n = self._pass(
                t, active & ~done, negate, ctx)
            t = _pick(conj, latest, first)
            exact = _pick(conj, all_exact, any_exact)
            done = ~exact | _pick(conj, agree, mi.Bool(True)) | (t > ctx.t_end)
            return t, exact, done, evals + n, k + 1

        # (All as wide as the rays: a single value the body leaves as it is
        # would have the loop recorded a second time to drop it.)
        n = max(dr.width(t), dr.width(active))
        state = (dr.full(mi.Float, 0.0, n) + t, dr.full(mi.Bool, True, n),
                 dr.full(mi.Bool, False, n), dr.full(mi.Float, 0.0, n), dr.full(mi.UInt32, 0, n))
        t, exact, done, evals, _ = dr.while_loop(state, cond, body, label="ray_csg_combine")
        exact = exact & done
        return dr.select(exact & (t > ctx.t_end), INF, t), exact, evals


def build(node, o, d, flip, closed):
    """The query tree of ``node`` (of its complement if ``flip``) for the ray
    o + t·d; closed-form leaves are appended to ``closed``. Nested unions of
    unions and intersections of intersections are flattened into one loop,
    and the convex closed-form operands of an intersection into one leaf."""
    if isinstance(node, Complement):
        return build(node.children[0], o, d, not flip, closed)
    if isinstance(node, Transform):
        lo, ld = node.local_ray(o, d)
        return build(node.children[0], lo, ld, flip, closed)
    if isinstance(node, (Union, Intersection, Difference)):
        flips = [i > 0 and isinstance(node, Difference) for i in range(len(node.children))]
        conjunctive = isinstance(node, (Intersection, Difference)) != flip
        parts = []
        for child, f in zip(node.children, flips):
            part = build(child, o, d, flip != f, closed)
            same = isinstance(part, _Combine) and part.conjunctive == conjunctive
            parts.extend(part.parts if same else [part])
        if conjunctive:
            # Convex leaves intersect into one convex leaf: one interval,
            # no loop (a wedge of half-spaces, a box ∩ sphere).
            convex = [p for p in parts if isinstance(p, _Closed) and not p.flip]
            if len(convex) > 1:
                merged = _Closed(intervals.intersect(*((p.t_in, p.t_out) for p in convex)),
                                 False)
                parts = [merged] + [p for p in parts if not any(p is c for c in convex)]
        return parts[0] if len(parts) == 1 else _Combine(parts, conjunctive)
    interval = node.ray_interval(o, d)
    if interval is None:
        return _Marched(node, o, d, flip)
    closed.append(node)
    return _Closed(interval, flip)


def decomposes(node):
    """Whether ray-CSG has anything to decide: a set operation or a
    closed-form leaf under the (transformed) top of the tree."""
    while isinstance(node, (Transform, Complement)):
        node = node.children[0]
    return isinstance(node, (Union, Intersection, Difference)) or \
        node.ray_interval(mi.Point3f(0.0), mi.Vector3f(0.0, 0.0, 1.0)) is not None


def first_hit(node, o, d, t_start, t_end, active, tolerance, max_iter, two_sided, marches):
    """Trace ``node`` along o + t·d (d unit) over [t_start, t_end].

    Returns (t, hit, exhausted, inside, cost): ``inside`` where the ray
    starts in the solid, more than the tolerance behind its surface along
    the ray (then, if ``two_sided``, t is where it leaves); ``cost`` counts
    closed-form leaf intervals plus leaf evaluations weighted by their
    primitive count, in units of one evaluation of the whole tree.
    """
    ctx = _Context(tolerance, t_end, max_iter, marches)
    closed = []
    query = build(node, o, d, False, closed)
    prims = float(primitive_count(node))
    inside, cost = mi.Bool(False), float(len(closed))
    if two_sided:
        # The ray starts inside if the point a tolerance behind its start is
        # in the solid: then it leaves the solid (a refracted ray, spawned
        # 4 eps inside). A start on the surface, heading in (a bounding-box
        # face that is a face of the solid), has that point outside: a hit at
        # the start, as for the other methods. Closed-form leaves answer by
        # comparisons, marched ones by the sign of one evaluation.
        behind, evaluations = query.contains(t_start - tolerance(t_start))
        inside = active & behind
        cost += evaluations
    t, exact, evals = query.entry(t_start, active, inside if two_sided else False, ctx)
    hit = active & exact & (t <= t_end)
    exhausted = active & ~exact
    return t, hit, exhausted, inside, dr.select(active, (cost + evals) / prims, 0.0)
