"""Set operations (the paper's min, max and negation), offsets and smooth blends.

Union, intersection and difference of exact SDFs are in general only lower
bounds of the true distance (exact outside for the union); every operation
here keeps the Lipschitz bound max(L_a, L_b), so a tracer that divides by L
never oversteps. Smooth operations use Quilez's quadratic polynomial blend,
whose gradient is a convex combination of the children's.
"""

from __future__ import annotations

import functools

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_sdf.core import validate as v
from mi_sdf.core.node import TINY, Node, infinite_bbox, scalar_bbox
from mi_sdf.core.primitives import defaults_from


def _bbox_union(boxes):
    lo = [min(b.min[i] for b in boxes) for i in range(3)]
    hi = [max(b.max[i] for b in boxes) for i in range(3)]
    return scalar_bbox(lo, hi)


def _bbox_intersection(boxes):
    lo = [max(b.min[i] for b in boxes) for i in range(3)]
    hi = [min(b.max[i] for b in boxes) for i in range(3)]
    # Disjoint operands: an empty solid. Keep a degenerate box at the first
    # operand's clipped corner so bounds stay finite and ordered.
    hi = [max(h, l) for l, h in zip(lo, hi)]
    return scalar_bbox(lo, hi)


class _Combine(Node):
    """Shared machinery of the n-ary min/max operations."""
    ARITY = (2, None)

    def __init__(self, *children):
        if len(children) < 2:
            raise ValueError(f"{self.TYPE}(): needs at least 2 children, got {len(children)}")
        super().__init__(children=children)

    def _properties(self):
        return False, max(c.lipschitz for c in self.children)

    def _fold(self, pick_first):
        def step(acc, child_result):
            (da, ga), (db, gb) = acc, child_result
            first = pick_first(da, db)
            return dr.select(first, da, db), dr.select(first, ga, gb)
        return step

    #: Union folds by min, intersection and difference by max.
    TAKES_MIN = False
    #: Children whose terms enter negated (the subtrahends of a difference).
    NEGATED_FROM = None

    def _signs(self):
        start = len(self.children) if self.NEGATED_FROM is None else self.NEGATED_FROM
        return [1.0 if i < start else -1.0 for i in range(len(self.children))]

    def tex_frame(self, p):
        """The frame of the operand that gives the value at ``p`` (the
        argument of the min or max: the surface ``p`` lies on), with ties
        broken as :meth:`eval_grad` breaks them."""
        terms = [(s * c.eval(p), c) for s, c in zip(self._signs(), self.children)]
        best_d, frame = terms[0][0], terms[0][1].tex_frame(p)
        for d, child in terms[1:]:
            better = d < best_d if self.TAKES_MIN else d > best_d
            best_d = dr.select(better, d, best_d)
            frame = dr.select(better, child.tex_frame(p), frame)
        return frame

    def crease(self, p):
        """The nearest edge of this set operation at a surface point ``p``:
        where the operand that gives the surface (the active one) meets the
        surface of another. Returns (margin, gradient): the margin is the gap
        between the active operand and the nearest competing one (0 on the
        crease, growing linearly away from it on the surface), and the
        gradient is the competing term's, the normal of the face across the
        crease. Creases inside the active operand count too. Also returns
        the margin's gradient (pointing away from the crease)."""
        signs = self._signs()
        terms = [(s * d, s * g) for s, (d, g) in zip(signs, (c.eval_grad(p)
                                                              for c in self.children))]
        best_d, active = terms[0][0], mi.UInt32(0)
        for i, (d, _) in enumerate(terms[1:], 1):
            better = d < best_d if self.TAKES_MIN else d > best_d
            best_d, active = dr.select(better, d, best_d), dr.select(better, i, active)
        g_active = terms[0][1]
        for i, (_, g) in enumerate(terms[1:], 1):
            g_active = dr.select(active == i, g, g_active)
        margin, other, ascent = mi.Float(dr.inf), mi.Vector3f(0.0), mi.Vector3f(0.0)
        for i, ((d, g), child, s) in enumerate(zip(terms, self.children, signs)):
            gap = dr.select(active == i, dr.inf, dr.abs(d - best_d))
            # (The gap grows as the active term falls below a competitor of
            # a min, or rises above one of a max.)
            up = (g - g_active) if self.TAKES_MIN else (g_active - g)
            m_in, g_in, up_in = child.crease(p)
            # The active operand's own creases, and this node's.
            gap = dr.select(active == i, m_in, gap)
            grad = dr.select(active == i, s * g_in, g)
            up = dr.select(active == i, up_in, up)
            closer = gap < margin
            margin = dr.select(closer, gap, margin)
            other, ascent = dr.select(closer, grad, other), dr.select(closer, up, ascent)
        return margin, other, ascent


class Union(_Combine):
    """min of the children: the node of :func:`union`."""
    TYPE = "union"
    TAKES_MIN = True

    def step(self, p, radius):
        # The distance to a union is the smallest distance to a member.
        return functools.reduce(dr.minimum, [c.step(p, radius) for c in self.children])

    def eval_grad(self, p):
        return functools.reduce(self._fold(lambda a, b: a <= b),
                                [c.eval_grad(p) for c in self.children])

    def bbox(self, dilation=0.0):
        return _bbox_union([c.bbox(dilation) for c in self.children])


class Intersection(_Combine):
    """max of the children: the node of :func:`intersection`."""
    TYPE = "intersection"

    def step(self, p, radius):
        # Reaching the intersection means entering every member.
        return functools.reduce(dr.maximum, [c.step(p, radius) for c in self.children])

    def eval_grad(self, p):
        return functools.reduce(self._fold(lambda a, b: a >= b),
                                [c.eval_grad(p) for c in self.children])

    def bbox(self, dilation=0.0):
        return _bbox_intersection([c.bbox(dilation) for c in self.children])


class Complement(Node):
    """-f: the node of :func:`complement`."""
    TYPE = "complement"
    ARITY = (1, 1)

    def __init__(self, child):
        super().__init__(children=(child,))

    def _properties(self):
        c = self.children[0]
        return c.exact, c.lipschitz

    def eval_grad(self, p):
        d, g = self.children[0].eval_grad(p)
        return -d, -g

    def step(self, p, radius):
        return -self.children[0].step(p, radius)

    def tex_frame(self, p):
        return self.children[0].tex_frame(p)

    def crease(self, p):
        margin, g, ascent = self.children[0].crease(p)
        return margin, -g, ascent

    def bbox(self, dilation=0.0):
        return infinite_bbox()


class Difference(_Combine):
    """``a`` minus the union of the other children: max(a, -b)."""
    TYPE = "difference"
    NEGATED_FROM = 1

    def eval_grad(self, p):
        results = [c.eval_grad(p) for c in self.children]
        da, ga = results[0]
        for db, gb in results[1:]:
            keep = da >= -db
            da, ga = dr.select(keep, da, -db), dr.select(keep, ga, -gb)
        return da, ga

    def step(self, p, radius):
        steps = [c.step(p, radius) for c in self.children]
        return functools.reduce(dr.maximum, [-x for x in steps[1:]], steps[0])

    def bbox(self, dilation=0.0):
        # {max(a, -b) <= r} lies inside {a <= r}.
        return self.children[0].bbox(dilation)


class Offset(Node):
    """f - radius: dilates (radius > 0) or erodes (radius < 0)."""
    TYPE = "offset"
    ARITY = (1, 1)
    PARAMS = {"radius": (v.real, 0.0)}

    def __init__(self, child, **params):
        super().__init__(children=(child,), **params)

    def _properties(self):
        return False, self.children[0].lipschitz

    def eval_grad(self, p):
        d, g = self.children[0].eval_grad(p)
        return d - self.v["radius"], g

    def tex_frame(self, p):
        return self.children[0].tex_frame(p)

    def bbox(self, dilation=0.0):
        return self.children[0].bbox(dilation + self.p["radius"])


class Shell(Node):
    """|f| - thickness: a hollow layer of width 2·thickness around the surface."""
    TYPE = "shell"
    ARITY = (1, 1)
    PARAMS = {"thickness": (v.positive, 0.01)}

    def __init__(self, child, **params):
        super().__init__(children=(child,), **params)

    def _properties(self):
        return False, self.children[0].lipschitz

    def eval_grad(self, p):
        d, g = self.children[0].eval_grad(p)
        return dr.abs(d) - self.v["thickness"], dr.select(d < 0, -g, g)

    def tex_frame(self, p):
        return self.children[0].tex_frame(p)

    def bbox(self, dilation=0.0):
        # {|f| - t <= r} lies inside {f <= r + t}.
        return self.children[0].bbox(dilation + self.p["thickness"])


def _smooth_min(da, ga, db, gb, k):
    """Quadratic polynomial smooth minimum and its gradient."""
    # (k is floored: a positive k below float32's range is the hard operation.)
    h = dr.maximum(k - dr.abs(da - db), 0.0) / dr.maximum(k, TINY)
    a_first = da <= db
    m = dr.select(a_first, da, db)
    # d(smin)/d(min) = 1 - h/2, d(smin)/d(other) = h/2: a convex combination.
    w_other = 0.5 * h
    g = dr.select(a_first, ga * (1 - w_other) + gb * w_other, gb * (1 - w_other) + ga * w_other)
    return m - h * h * k * 0.25, g


class _Smooth(Node):
    PARAMS = {"k": (v.positive, 0.1)}
    ARITY = (2, 2)

    def __init__(self, a, b, **params):
        super().__init__(children=(a, b), **params)

    def _properties(self):
        return False, max(c.lipschitz for c in self.children)

    #: Signs of the two operands' terms and whether the blend is a smooth min.
    TERMS, TAKES_MIN = (1.0, 1.0), False

    def tex_frame(self, p):
        """The frame of the operand nearer to winning the blend (the one the
        hard operation would take)."""
        (sa, sb), (a, b) = self.TERMS, self.children
        da, db = sa * a.eval(p), sb * b.eval(p)
        first = da <= db if self.TAKES_MIN else da >= db
        return dr.select(first, a.tex_frame(p), b.tex_frame(p))


class SmoothUnion(_Smooth):
    """Quadratic smooth minimum: the node of :func:`smooth_union`."""
    TYPE = "smooth_union"
    TAKES_MIN = True

    def eval_grad(self, p):
        (da, ga), (db, gb) = (c.eval_grad(p) for c in self.children)
        return _smooth_min(da, ga, db, gb, self.v["k"])

    def bbox(self, dilation=0.0):
        # smin >= min - k/4, so {smin <= r} lies inside {min <= r + k/4}.
        r = dilation + self.p["k"] * 0.25
        return _bbox_union([c.bbox(r) for c in self.children])


class SmoothIntersection(_Smooth):
    """Smooth maximum: the node of :func:`smooth_intersection`."""
    TYPE = "smooth_intersection"

    def eval_grad(self, p):
        (da, ga), (db, gb) = (c.eval_grad(p) for c in self.children)
        d, g = _smooth_min(-da, -ga, -db, -gb, self.v["k"])
        return -d, -g

    def bbox(self, dilation=0.0):
        # smax >= max, so {smax <= r} lies inside {max <= r}.
        return _bbox_intersection([c.bbox(dilation) for c in self.children])


class SmoothDifference(_Smooth):
    """Smooth max(a, -b): the node of :func:`smooth_difference`."""
    TYPE = "smooth_difference"
    TERMS = (1.0, -1.0)

    def eval_grad(self, p):
        (da, ga), (db, gb) = (c.eval_grad(p) for c in self.children)
        d, g = _smooth_min(-da, -ga, db, gb, self.v["k"])
        return -d, -g

    def bbox(self, dilation=0.0):
        return self.children[0].bbox(dilation)


def union(*nodes: Node) -> Node:
    """Union of two or more nodes: min of their fields (``sdf_union``; also
    ``a | b``).

    Parameters:
        nodes: the SDF nodes, at least 2.

    A bound (exact outside the solid when every operand is exact), Lipschitz
    bound the largest of the operands'. Ray-CSG decides it on the ray.

    Example: ``mi_sdf.union(mi_sdf.sphere(), mi_sdf.box().translate((1, 0, 0)))``
    """
    return Union(*nodes)


def intersection(*nodes: Node) -> Node:
    """Intersection of two or more nodes: max of their fields
    (``sdf_intersection``; also ``a & b``).

    Parameters:
        nodes: the SDF nodes, at least 2.

    A bound, Lipschitz bound the largest of the operands'. Ray-CSG decides
    it on the ray.

    Example: ``mi_sdf.intersection(mi_sdf.sphere(), mi_sdf.box(half_extents=(0.8,) * 3))``
    """
    return Intersection(*nodes)


def difference(a: Node, *subtract: Node) -> Node:
    """``a`` minus the union of the ``subtract`` nodes: max(a, -b)
    (``sdf_difference``; also ``a - b``).

    Parameters:
        a: the SDF node to cut from.
        subtract: the SDF nodes cut away, at least 1.

    A bound, Lipschitz bound the largest of the operands'. Ray-CSG decides
    it on the ray.

    Example: ``mi_sdf.difference(mi_sdf.box(), mi_sdf.sphere(radius=1.2))``
    """
    return Difference(a, *subtract)


def complement(a: Node) -> Node:
    """Everything outside ``a``: -f (``sdf_complement``; also ``-a``).
    Unbounded: intersect it with a bounded shape to trace it.

    Parameters:
        a: the SDF node.

    Exact where ``a`` is, with ``a``'s Lipschitz bound.

    Example: ``mi_sdf.box() & mi_sdf.complement(mi_sdf.sphere(radius=1.2))``
    """
    return Complement(a)


@defaults_from(Offset)
def offset(a: Node, radius: float | mi.Float) -> Node:
    """f - radius: dilates ``a`` (radius > 0) or erodes it (radius < 0)
    (``sdf_offset``; also ``a.offset(radius)``).

    Parameters:
        a: the SDF node.
        radius: any real number (default {radius}: ``a`` unchanged).

    A bound (``exact`` is False), with ``a``'s Lipschitz bound.

    Example: ``mi_sdf.offset(mi_sdf.box(), 0.1)``
    """
    return Offset(a, radius=radius)


@defaults_from(Shell)
def shell(a: Node, thickness: float | mi.Float) -> Node:
    """|f| - thickness: a hollow layer of width 2·thickness around ``a``'s
    surface (``sdf_shell``; also ``a.shell(thickness)``).

    Parameters:
        a: the SDF node.
        thickness: > 0, half the layer's width (default {thickness}).

    A bound (``exact`` is False), with ``a``'s Lipschitz bound.

    Example: ``mi_sdf.shell(mi_sdf.sphere(), 0.05)``
    """
    return Shell(a, thickness=thickness)


def _smooth(cls, plain, a, b, k):
    k = v.non_negative(cls.TYPE, "k", k)
    # k = 0 is the hard operation; the polynomial blend would divide by zero.
    # So is a k that float32 (the kernels, the scene format) holds as 0: its
    # node would not load back from to_dict().
    return plain(a, b) if np.float32(k) == 0 else cls(a, b, k=k)


@defaults_from(SmoothUnion)
def smooth_union(a: Node, b: Node, k: float | mi.Float) -> Node:
    """Union of ``a`` and ``b`` blended over a width of about ``k``
    (Quilez's quadratic smooth minimum; ``sdf_smooth_union``).

    Parameters:
        a, b: the SDF nodes.
        k: >= 0, the blend width (default {k}); 0 is :func:`union`.

    A bound, Lipschitz bound the larger of the operands' (the gradient is a
    convex combination of theirs).

    Example: ``mi_sdf.smooth_union(mi_sdf.sphere(), mi_sdf.box().translate((1, 0, 0)), k=0.2)``
    """
    return _smooth(SmoothUnion, union, a, b, k)


@defaults_from(SmoothIntersection)
def smooth_intersection(a: Node, b: Node, k: float | mi.Float) -> Node:
    """Intersection of ``a`` and ``b`` blended over a width of about ``k``
    (``sdf_smooth_intersection``).

    Parameters:
        a, b: the SDF nodes.
        k: >= 0, the blend width (default {k}); 0 is :func:`intersection`.

    A bound, Lipschitz bound the larger of the operands'.

    Example: ``mi_sdf.smooth_intersection(mi_sdf.sphere(), mi_sdf.box(half_extents=(0.8,) * 3), k=0.1)``
    """
    return _smooth(SmoothIntersection, intersection, a, b, k)


@defaults_from(SmoothDifference)
def smooth_difference(a: Node, b: Node, k: float | mi.Float) -> Node:
    """``a`` minus ``b``, the cut blended over a width of about ``k``
    (``sdf_smooth_difference``).

    Parameters:
        a: the SDF node to cut from.
        b: the SDF node cut away.
        k: >= 0, the blend width (default {k}); 0 is :func:`difference`.

    A bound, Lipschitz bound the larger of the operands'.

    Example: ``mi_sdf.smooth_difference(mi_sdf.box(), mi_sdf.sphere(radius=1.2), k=0.1)``
    """
    return _smooth(SmoothDifference, difference, a, b, k)
