"""Primitive SDFs with analytic gradients.

Formulas follow Inigo Quilez's distance-function catalogue. All primitives
except ``ellipsoid`` are exact SDFs (|f| is the Euclidean distance to the
surface, Lipschitz constant 1). Every primitive takes a ``center``; rotate or
transform it with the node methods.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence

import drjit as dr
import mitsuba as mi

from mi_sdf.core import intervals, texcoords
from mi_sdf.core import validate as v
from mi_sdf.core.node import INF, TINY, Node, root, safe_norm, scalar_bbox

_ORIGIN = (0.0, 0.0, 0.0)


def _around(center, extent, dilation):
    """Box center ± (extent + dilation), for exact fields (L = 1)."""
    r = max(dilation, 0.0)
    return scalar_bbox([c - e - r for c, e in zip(center, extent)],
                       [c + e + r for c, e in zip(center, extent)])


def _sign(x):
    """+1 or -1 (never 0, so gradients stay unit length on symmetry planes)."""
    return dr.select(x < 0, -1.0, 1.0)


def _pick3(v, i):
    """Component ``i`` (a per-lane index) of a 3-vector."""
    return dr.select(i == 0, v.x, dr.select(i == 1, v.y, v.z))


def _box_eval_grad(q, h):
    """Exact box SDF and gradient for a point ``q`` relative to the centre."""
    s = mi.Vector3f(_sign(q.x), _sign(q.y), _sign(q.z))
    d = dr.abs(q) - h
    outside = dr.maximum(d, 0.0)
    n_out = safe_norm(outside)
    inner = dr.minimum(dr.max(d), 0.0)
    # Inside: the face with the largest d is nearest; its axis is the gradient.
    ax_x = (d.x >= d.y) & (d.x >= d.z)
    ax_y = ~ax_x & (d.y >= d.z)
    g_in = mi.Vector3f(dr.select(ax_x, 1.0, 0.0), dr.select(ax_y, 1.0, 0.0),
                       dr.select(ax_x | ax_y, 0.0, 1.0))
    is_out = n_out > TINY
    g = dr.select(is_out, outside / n_out, g_in) * s
    return n_out + inner, g


def _round_2d(dx, dy):
    """SDF and 2D gradient of a 'box' in (radial, axial) coordinates."""
    ox, oy = dr.maximum(dx, 0.0), dr.maximum(dy, 0.0)
    n_out = root(ox * ox + oy * oy)
    den = n_out
    inner = dr.minimum(dr.maximum(dx, dy), 0.0)
    is_out = n_out > TINY
    along_x = dx >= dy
    gx = dr.select(is_out, ox / den, dr.select(along_x, 1.0, 0.0))
    gy = dr.select(is_out, oy / den, dr.select(along_x, 0.0, 1.0))
    return n_out + inner, gx, gy


def _radial(q):
    """Distance from the y axis and the unit radial direction in xz
    (an arbitrary fixed direction on the axis itself)."""
    rho = root(q.x * q.x + q.z * q.z)
    on_axis = rho <= TINY
    den = rho
    ux = dr.select(on_axis, 1.0, q.x / den)
    uz = dr.select(on_axis, 0.0, q.z / den)
    return rho, ux, uz


class Sphere(Node):
    """Ball around ``center``: the node of :func:`sphere`."""
    TYPE = "sphere"
    PARAMS = {"radius": (v.positive, 1.0), "center": (v.vector3, _ORIGIN)}

    def _properties(self):
        return True, 1.0

    def eval_grad(self, p):
        q = p - self.v["center"]
        n = safe_norm(q)
        # At the centre every direction is a gradient; pick +z.
        g = dr.select(n > TINY, q / n, mi.Vector3f(0, 0, 1))
        return n - self.v["radius"], g

    def ray_interval(self, o, d):
        q = o - self.v["center"]
        return intervals.ball(q, d, self.v["radius"])

    def tex_frame(self, p):
        return texcoords.sphere(p - self.v["center"], self.v["radius"])

    def bbox(self, dilation=0.0):
        return _around(self.p["center"], (self.p["radius"],) * 3, dilation)


class Box(Node):
    """Axis-aligned box: the node of :func:`box`."""
    TYPE = "box"
    PARAMS = {"half_extents": (v.positive_vector3, (1.0, 1.0, 1.0)),
              "center": (v.vector3, _ORIGIN)}

    def _properties(self):
        return True, 1.0

    def eval_grad(self, p):
        return _box_eval_grad(p - self.v["center"], self.v["half_extents"])

    def crease(self, p):
        """The box's own edges: at a point of face i the margin to face j is
        d_i - d_j (d = |q| - h), the distance to their common edge."""
        q = p - self.v["center"]
        d = dr.abs(q) - self.v["half_extents"]
        s = [_sign(q[k]) for k in range(3)]
        axes = [mi.Vector3f(*(1.0 if j == k else 0.0 for j in range(3))) for k in range(3)]
        first = mi.UInt32(0)
        for k in (1, 2):
            first = dr.select(d[k] > _pick3(d, first), k, first)
        best = _pick3(d, first)
        margin, other, ascent = mi.Float(dr.inf), mi.Vector3f(0.0), mi.Vector3f(0.0)
        n_first = mi.Vector3f(0.0)
        for k in range(3):
            n_first = dr.select(first == k, axes[k] * s[k], n_first)
        for k in range(3):
            gap = dr.select(first == k, dr.inf, best - d[k])
            closer = gap < margin
            margin = dr.select(closer, gap, margin)
            other = dr.select(closer, axes[k] * s[k], other)
            ascent = dr.select(closer, n_first - axes[k] * s[k], ascent)
        return margin, other, ascent

    def ray_interval(self, o, d):
        q, h = o - self.v["center"], self.v["half_extents"]
        return intervals.intersect(*(intervals.slab(q[i], d[i], h[i]) for i in range(3)))

    def tex_frame(self, p):
        return texcoords.cube(p - self.v["center"], self.v["half_extents"], self.grad(p))

    def bbox(self, dilation=0.0):
        return _around(self.p["center"], self.p["half_extents"], dilation)


class RoundedBox(Box):
    """Box with rounded edges: the node of :func:`rounded_box`."""
    TYPE = "rounded_box"
    crease = Node.crease  # rounded: no edges
    PARAMS = {"half_extents": (v.positive_vector3, (1.0, 1.0, 1.0)),
              "radius": (v.non_negative, 0.1), "center": (v.vector3, _ORIGIN)}

    def _check(self, p):
        if p["radius"] > min(p["half_extents"]):
            raise ValueError(f"rounded_box(): parameter 'radius' ({p['radius']}) must not "
                             f"exceed the smallest half extent ({min(p['half_extents'])})")

    def eval_grad(self, p):
        r = self.v["radius"]
        d, g = _box_eval_grad(p - self.v["center"],
                              self.v["half_extents"] - r)
        return d - r, g

    def ray_interval(self, o, d):
        return None  # rounded edges: not the box's slabs


class Torus(Node):
    """Ring in the xz-plane around the y axis."""
    TYPE = "torus"
    PARAMS = {"major_radius": (v.positive, 1.0), "minor_radius": (v.positive, 0.25),
              "center": (v.vector3, _ORIGIN)}

    def _properties(self):
        return True, 1.0

    def eval_grad(self, p):
        q = p - self.v["center"]
        rho, ux, uz = _radial(q)
        a = rho - self.v["major_radius"]
        n = root(a * a + q.y * q.y)
        on_core = n <= TINY
        den = n
        # On the tube's core circle every direction in its normal plane is a
        # gradient; pick the outward radial one.
        ga = dr.select(on_core, 1.0, a / den)
        gy = dr.select(on_core, 0.0, q.y / den)
        return n - self.v["minor_radius"], mi.Vector3f(ga * ux, gy, ga * uz)

    def bbox(self, dilation=0.0):
        R, r = self.p["major_radius"] + self.p["minor_radius"], self.p["minor_radius"]
        return _around(self.p["center"], (R, r, R), dilation)


class Capsule(Node):
    """Segment from ``a`` to ``b`` dilated by ``radius``."""
    TYPE = "capsule"
    PARAMS = {"a": (v.vector3, (0.0, -0.5, 0.0)), "b": (v.vector3, (0.0, 0.5, 0.0)),
              "radius": (v.positive, 0.25)}

    def _properties(self):
        return True, 1.0

    def eval_grad(self, p):
        a, b = self.v["a"], self.v["b"]
        pa, ba = p - a, b - a
        h = dr.clip(dr.dot(pa, ba) / dr.maximum(dr.dot(ba, ba), TINY), 0.0, 1.0)
        w = pa - ba * h
        n = safe_norm(w)
        g = dr.select(n > TINY, w / n, mi.Vector3f(0, 0, 1))
        return n - self.v["radius"], g

    def _structure(self):
        return self.p["a"] == self.p["b"]  # a ball: no side

    def ray_interval(self, o, d):
        r = self.v["radius"]
        qa, qb = o - self.v["a"], o - self.v["b"]
        caps = [intervals.ball(q, d, r) for q in (qa, qb)]
        if self.p["a"] == self.p["b"]:
            return caps[0]  # a ball
        axis = self.v["b"] - self.v["a"]
        length = dr.norm(axis)
        u = mi.Vector3f(axis / length)
        # The side: a cylinder around the axis, between the end planes.
        o_perp, d_perp = qa - u * dr.dot(qa, u), d - u * dr.dot(d, u)
        side = intervals.intersect(
            intervals.ball(o_perp, d_perp, r),
            intervals.slab(dr.dot(qa, u) - 0.5 * length, dr.dot(d, u), 0.5 * length))
        return intervals.hull(side, *caps)

    def bbox(self, dilation=0.0):
        a, b, r = self.p["a"], self.p["b"], self.p["radius"] + max(dilation, 0.0)
        return scalar_bbox([min(x, y) - r for x, y in zip(a, b)],
                           [max(x, y) + r for x, y in zip(a, b)])


class CappedCylinder(Node):
    """Cylinder along the y axis from y=-half_height to y=+half_height."""
    TYPE = "capped_cylinder"
    PARAMS = {"radius": (v.positive, 0.5), "half_height": (v.positive, 0.5),
              "center": (v.vector3, _ORIGIN)}

    def _properties(self):
        return True, 1.0

    def eval_grad(self, p):
        q = p - self.v["center"]
        rho, ux, uz = _radial(q)
        d, gr, gy = _round_2d(rho - self.v["radius"], dr.abs(q.y) - self.v["half_height"])
        return d, mi.Vector3f(gr * ux, gy * _sign(q.y), gr * uz)

    def crease(self, p):
        """The rims where the side meets a cap: as the box's edges, the
        margin is the gap between the side's and the cap's distances."""
        q = p - self.v["center"]
        rho, ux, uz = _radial(q)
        d_side, d_cap = rho - self.v["radius"], dr.abs(q.y) - self.v["half_height"]
        n_side, n_cap = mi.Vector3f(ux, 0.0, uz), mi.Vector3f(0.0, _sign(q.y), 0.0)
        on_side = d_side >= d_cap
        return (dr.abs(d_side - d_cap), dr.select(on_side, n_cap, n_side),
                dr.select(on_side, n_side - n_cap, n_cap - n_side))

    def ray_interval(self, o, d):
        q = o - self.v["center"]
        return intervals.intersect(intervals.ball([q.x, q.z], [d.x, d.z], self.v["radius"]),
                                   intervals.slab(q.y, d.y, self.v["half_height"]))

    def tex_frame(self, p):
        # The side as Mitsuba's cylinder; the caps by the cube mapping.
        q = p - self.v["center"]
        r, h = self.v["radius"], self.v["half_height"]
        on_side = dr.sqrt(q.x * q.x + q.z * q.z) - r >= dr.abs(q.y) - h
        return dr.select(on_side, texcoords.cylinder_side(q, r, h), super().tex_frame(p))

    def bbox(self, dilation=0.0):
        r, h = self.p["radius"], self.p["half_height"]
        return _around(self.p["center"], (r, h, r), dilation)


class InfiniteCylinder(Node):
    """Cylinder of infinite length along the y axis (unbounded: intersect it)."""
    TYPE = "infinite_cylinder"
    PARAMS = {"radius": (v.positive, 0.5), "center": (v.vector3, _ORIGIN)}

    def _properties(self):
        return True, 1.0

    def eval_grad(self, p):
        rho, ux, uz = _radial(p - self.v["center"])
        return rho - self.v["radius"], mi.Vector3f(ux, 0.0, uz)

    def ray_interval(self, o, d):
        q = o - self.v["center"]
        return intervals.ball([q.x, q.z], [d.x, d.z], self.v["radius"])

    def bbox(self, dilation=0.0):
        r = self.p["radius"]
        return _around(self.p["center"], (r, INF, r), dilation)


class CappedCone(Node):
    """Frustum along y: radius ``bottom_radius`` at y=-half_height and
    ``top_radius`` at y=+half_height (either may be 0, not both)."""
    TYPE = "capped_cone"
    PARAMS = {"half_height": (v.positive, 0.5), "bottom_radius": (v.non_negative, 0.5),
              "top_radius": (v.non_negative, 0.0), "center": (v.vector3, _ORIGIN)}

    def _check(self, p):
        if p["bottom_radius"] == 0 and p["top_radius"] == 0:
            raise ValueError("capped_cone(): parameters 'bottom_radius' and 'top_radius' "
                             "must not both be 0")

    def _properties(self):
        return True, 1.0

    def eval_grad(self, p):
        h, r1, r2 = self.v["half_height"], self.v["bottom_radius"], self.v["top_radius"]
        q = p - self.v["center"]
        rho, ux, uz = _radial(q)
        qy = q.y
        # Nearest point on the caps (ca) and on the slanted side (cb), in 2D.
        ca_x = rho - dr.minimum(rho, dr.select(qy < 0, r1, r2))
        ca_y = dr.abs(qy) - h
        k2x, k2y = r2 - r1, 2.0 * h
        t = dr.clip(((r2 - rho) * k2x + (h - qy) * k2y) / (k2x * k2x + k2y * k2y), 0.0, 1.0)
        cb_x = rho - r2 + k2x * t
        cb_y = qy - h + k2y * t
        inside = (cb_x < 0) & (ca_y < 0)
        s = dr.select(inside, -1.0, 1.0)
        na2 = ca_x * ca_x + ca_y * ca_y
        nb2 = cb_x * cb_x + cb_y * cb_y
        use_a = na2 < nb2
        wx = dr.select(use_a, ca_x, cb_x)
        wy = dr.select(use_a, ca_y * _sign(qy), cb_y)
        n = root(dr.minimum(na2, nb2))
        den = n
        # On the surface itself w vanishes: use the cap's or the side's normal.
        side_nx, side_ny = k2y, -k2x
        sn = dr.sqrt(side_nx * side_nx + side_ny * side_ny)
        on = n <= TINY
        on_gx = dr.select(use_a, 0.0, side_nx / sn)
        on_gy = dr.select(use_a, _sign(qy), side_ny / sn)
        gx = dr.select(on, on_gx, s * wx / den)
        gy = dr.select(on, on_gy, s * wy / den)
        return s * n, mi.Vector3f(gx * ux, gy, gx * uz)

    def bbox(self, dilation=0.0):
        h, r = self.p["half_height"], max(self.p["bottom_radius"], self.p["top_radius"])
        return _around(self.p["center"], (r, h, r), dilation)


class Plane(Node):
    """Half-space {p : dot(p, normal) <= offset} (unbounded: intersect it)."""
    TYPE = "plane"
    PARAMS = {"normal": (v.nonzero_vector3, (0.0, 1.0, 0.0)), "offset": (v.real, 0.0)}

    def _properties(self):
        return True, 1.0

    def _unit(self):
        n = self.p["normal"]
        length = sum(x * x for x in n) ** 0.5
        return tuple(x / length for x in n)

    def _unit_kernel(self):
        return dr.normalize(self.v["normal"])

    def eval_grad(self, p):
        n = self._unit_kernel()
        return dr.dot(p, n) - self.v["offset"], n

    def ray_interval(self, o, d):
        n = self._unit_kernel()
        return intervals.half_space(dr.dot(o, n) - self.v["offset"], dr.dot(d, n))

    def tex_frame(self, p):
        return texcoords.plane(p, self._unit_kernel())

    def bbox(self, dilation=0.0):
        n, o = self._unit(), self.p["offset"] + max(dilation, 0.0)
        lo, hi = [-INF] * 3, [INF] * 3
        # An axis-aligned half-space is bounded on one side.
        for i in range(3):
            if abs(n[i]) == 1.0:
                if n[i] > 0:
                    hi[i] = o
                else:
                    lo[i] = -o
        return scalar_bbox(lo, hi)


class Octahedron(Node):
    """Regular octahedron with vertices at distance ``size`` on each axis."""
    TYPE = "octahedron"
    PARAMS = {"size": (v.positive, 1.0), "center": (v.vector3, _ORIGIN)}

    def _properties(self):
        return True, 1.0

    def eval_grad(self, p):
        s = self.v["size"]
        q0 = p - self.v["center"]
        sg = mi.Vector3f(_sign(q0.x), _sign(q0.y), _sign(q0.z))
        a = dr.abs(q0)
        m = a.x + a.y + a.z - s
        cx, cy, cz = 3 * a.x < m, 3 * a.y < m, 3 * a.z < m
        # Which coordinate's condition holds first (x, then y, else z) picks
        # the edge region; none holding means the nearest point is on a face.
        use_x = cx
        use_y = ~cx & cy
        face = ~(cx | cy | cz)
        # Rotate the coordinates so the nearest edge region is the same case.
        qx = dr.select(use_x, a.x, dr.select(use_y, a.y, a.z))
        qy = dr.select(use_x, a.y, dr.select(use_y, a.z, a.x))
        qz = dr.select(use_x, a.z, dr.select(use_y, a.x, a.y))
        k_raw = 0.5 * (qz - qy + s)
        k = dr.clip(k_raw, 0.0, s)
        wx, wy, wz = qx, qy - s + k, qz - k
        n = root(wx * wx + wy * wy + wz * wz)
        den = n
        interior_k = (k_raw > 0) & (k_raw < s)
        gyz = 0.5 * (wy + wz)
        g1 = dr.select(interior_k, gyz, wy) / den
        g2 = dr.select(interior_k, gyz, wz) / den
        g0 = wx / den
        # Undo the rotation: (qx, qy, qz) was (a.x,a.y,a.z), (a.y,a.z,a.x) or (a.z,a.x,a.y).
        gx = dr.select(use_x, g0, dr.select(use_y, g2, g1))
        gy = dr.select(use_x, g1, dr.select(use_y, g0, g2))
        gz = dr.select(use_x, g2, dr.select(use_y, g1, g0))
        inv3 = 3 ** -0.5
        g = dr.select(face | (n <= TINY), mi.Vector3f(inv3, inv3, inv3),
                      mi.Vector3f(gx, gy, gz))
        d = dr.select(face, m * inv3, n)
        return d, g * sg

    def ray_interval(self, o, d):
        # |x| + |y| + |z| <= s: four slabs |n·q| <= s, n = (±1, ±1, 1).
        q, s = o - self.v["center"], self.v["size"]
        normals = [mi.Vector3f(*n) for n in ((1, 1, 1), (1, 1, -1), (1, -1, 1), (-1, 1, 1))]
        return intervals.intersect(*(intervals.slab(dr.dot(q, n), dr.dot(d, n), s)
                                     for n in normals))

    def bbox(self, dilation=0.0):
        return _around(self.p["center"], (self.p["size"],) * 3, dilation)


class Ellipsoid(Node):
    """Axis-aligned ellipsoid. Not an exact SDF: (|q/r| - 1)·min(r) is
    1-Lipschitz and vanishes exactly on the surface, hence a distance bound."""
    TYPE = "ellipsoid"
    PARAMS = {"radii": (v.positive_vector3, (1.0, 0.5, 0.5)), "center": (v.vector3, _ORIGIN)}

    def _properties(self):
        return False, 1.0

    def eval_grad(self, p):
        r = self.v["radii"]
        rmin = dr.min(r)
        u = (p - self.v["center"]) / r
        n = safe_norm(u)
        g = dr.select(n > TINY, rmin * u / (r * n), mi.Vector3f(0, 0, 1))
        return (n - 1.0) * rmin, g

    def ray_interval(self, o, d):
        # The unit ball in coordinates scaled by the radii (t is unchanged).
        r = self.v["radii"]
        q, e = (o - self.v["center"]) / r, d / r
        return intervals.ball(q, e, 1.0)

    def bbox(self, dilation=0.0):
        # f <= dilation  <=>  |q/r| <= 1 + dilation / min(r)
        grow = 1.0 + max(dilation, 0.0) / min(self.p["radii"])
        return _around(self.p["center"], [x * grow for x in self.p["radii"]], 0.0)


def defaults_from(cls: type[Node]) -> Callable[[Callable], Callable]:
    """Decorator: a factory's defaults are those of ``cls.PARAMS``, the table
    the scene format reads too, so a default changed there changes Python
    and XML alike. Every parameter of ``cls`` must be a parameter of the
    factory; those before the first one of ``cls`` (child nodes) have no
    default. Placeholders ``{name}`` in the docstring become the defaults."""
    def wrap(factory):
        spec = inspect.signature(factory).parameters
        missing = set(cls.PARAMS) - set(spec)
        if missing:
            raise TypeError(f"{factory.__name__}(): no parameter(s) {sorted(missing)} "
                            f"of {cls.__name__}.PARAMS")
        defaults = []
        for name, param in spec.items():
            if param.kind is not param.POSITIONAL_OR_KEYWORD:
                raise TypeError(f"{factory.__name__}(): parameter {name!r} must be positional")
            if name in cls.PARAMS and cls.PARAMS[name][1] is not Node.REQUIRED:
                defaults.append(cls.PARAMS[name][1])
            elif defaults:
                raise TypeError(f"{factory.__name__}(): parameter {name!r} has no default "
                                f"but follows one that has")
        factory.__defaults__ = tuple(defaults) or None
        if factory.__doc__:
            factory.__doc__ = factory.__doc__.format(
                **{name: default for name, (_, default) in cls.PARAMS.items()})
        factory.node_class = cls
        return factory
    return wrap


@defaults_from(Sphere)
def sphere(radius: float | mi.Float, center: Sequence[float] | mi.Point3f) -> Node:
    """Ball of ``radius`` around ``center`` (scene format: ``sdf_sphere``).

    Parameters:
        radius: > 0 (default {radius}).
        center: 3 numbers (default {center}).

    Exact SDF, Lipschitz bound 1; a closed-form leaf of ray-CSG.

    Example: ``mi_sdf.sphere(radius=0.5, center=(0, 1, 0))``
    """
    return Sphere(radius=radius, center=center)


@defaults_from(Box)
def box(half_extents: Sequence[float] | mi.Vector3f, center: Sequence[float] | mi.Point3f) -> Node:
    """Axis-aligned box of ``half_extents`` around ``center`` (``sdf_box``).

    Parameters:
        half_extents: 3 numbers > 0, half the side lengths (default
            {half_extents}).
        center: 3 numbers (default {center}).

    Exact SDF, Lipschitz bound 1; a closed-form leaf of ray-CSG.

    Example: ``mi_sdf.box(half_extents=(1.0, 0.5, 0.25))``
    """
    return Box(half_extents=half_extents, center=center)


@defaults_from(RoundedBox)
def rounded_box(half_extents: Sequence[float] | mi.Vector3f, radius: float | mi.Float,
                center: Sequence[float] | mi.Point3f) -> Node:
    """Box with edges and corners rounded by ``radius`` (``sdf_rounded_box``);
    the outer size stays ``half_extents``.

    Parameters:
        half_extents: 3 numbers > 0 (default {half_extents}).
        radius: >= 0 and at most the smallest half extent (default {radius}).
        center: 3 numbers (default {center}).

    Exact SDF, Lipschitz bound 1.

    Example: ``mi_sdf.rounded_box(half_extents=(1, 0.5, 0.5), radius=0.2)``
    """
    return RoundedBox(half_extents=half_extents, radius=radius, center=center)


@defaults_from(Torus)
def torus(major_radius: float | mi.Float, minor_radius: float | mi.Float,
          center: Sequence[float] | mi.Point3f) -> Node:
    """Ring in the xz-plane around the y axis (``sdf_torus``).

    Parameters:
        major_radius: > 0, from the centre to the tube's core (default
            {major_radius}).
        minor_radius: > 0, the tube's radius (default {minor_radius}).
        center: 3 numbers (default {center}).

    Exact SDF, Lipschitz bound 1.

    Example: ``mi_sdf.torus(major_radius=1.0, minor_radius=0.2)``
    """
    return Torus(major_radius=major_radius, minor_radius=minor_radius, center=center)


@defaults_from(Capsule)
def capsule(a: Sequence[float] | mi.Point3f, b: Sequence[float] | mi.Point3f,
            radius: float | mi.Float) -> Node:
    """The segment from ``a`` to ``b`` dilated by ``radius`` (``sdf_capsule``).

    Parameters:
        a: 3 numbers, one end (default {a}).
        b: 3 numbers, the other end; may equal ``a`` (a ball) (default {b}).
        radius: > 0 (default {radius}).

    Exact SDF, Lipschitz bound 1; a closed-form leaf of ray-CSG.

    Example: ``mi_sdf.capsule(a=(-1, 0, 0), b=(1, 0, 0), radius=0.3)``
    """
    return Capsule(a=a, b=b, radius=radius)


@defaults_from(CappedCylinder)
def capped_cylinder(radius: float | mi.Float, half_height: float | mi.Float,
                    center: Sequence[float] | mi.Point3f) -> Node:
    """Cylinder along the y axis, from y = -half_height to +half_height
    (``sdf_capped_cylinder``).

    Parameters:
        radius: > 0 (default {radius}).
        half_height: > 0 (default {half_height}).
        center: 3 numbers (default {center}).

    Exact SDF, Lipschitz bound 1; a closed-form leaf of ray-CSG.

    Example: ``mi_sdf.capped_cylinder(radius=0.3, half_height=1.0)``
    """
    return CappedCylinder(radius=radius, half_height=half_height, center=center)


@defaults_from(InfiniteCylinder)
def infinite_cylinder(radius: float | mi.Float, center: Sequence[float] | mi.Point3f) -> Node:
    """Cylinder of infinite length along the y axis through ``center``
    (``sdf_infinite_cylinder``). Unbounded: intersect it with a bounded
    shape, or subtract it from one, to trace it.

    Parameters:
        radius: > 0 (default {radius}).
        center: 3 numbers, a point on the axis (default {center}).

    Exact SDF, Lipschitz bound 1; a closed-form leaf of ray-CSG.

    Example: ``mi_sdf.box() - mi_sdf.infinite_cylinder(radius=0.4)``
    """
    return InfiniteCylinder(radius=radius, center=center)


@defaults_from(CappedCone)
def capped_cone(half_height: float | mi.Float, bottom_radius: float | mi.Float,
                top_radius: float | mi.Float, center: Sequence[float] | mi.Point3f) -> Node:
    """Frustum along the y axis: ``bottom_radius`` at y = -half_height and
    ``top_radius`` at y = +half_height (``sdf_capped_cone``).

    Parameters:
        half_height: > 0 (default {half_height}).
        bottom_radius: >= 0 (default {bottom_radius}).
        top_radius: >= 0; not both radii 0 (default {top_radius}).
        center: 3 numbers (default {center}).

    Exact SDF, Lipschitz bound 1.

    Example: ``mi_sdf.capped_cone(half_height=1.0, bottom_radius=0.5, top_radius=0.1)``
    """
    return CappedCone(half_height=half_height, bottom_radius=bottom_radius,
                      top_radius=top_radius, center=center)


@defaults_from(Plane)
def plane(normal: Sequence[float] | mi.Vector3f, offset: float | mi.Float) -> Node:
    """The half-space {{p : dot(p, normal / |normal|) <= offset}} (``sdf_plane``).
    Unbounded: intersect it with a bounded shape to trace it.

    Parameters:
        normal: 3 numbers, not all 0; the outward normal, normalised here
            (default {normal}).
        offset: signed distance of the plane from the origin along the unit
            normal (default {offset}).

    Exact SDF, Lipschitz bound 1; a closed-form leaf of ray-CSG.

    Example: ``mi_sdf.sphere() & mi_sdf.plane(normal=(0, 1, 0), offset=0.5)``
    """
    return Plane(normal=normal, offset=offset)


@defaults_from(Octahedron)
def octahedron(size: float | mi.Float, center: Sequence[float] | mi.Point3f) -> Node:
    """Regular octahedron with its vertices at distance ``size`` from
    ``center`` on each axis (``sdf_octahedron``).

    Parameters:
        size: > 0 (default {size}).
        center: 3 numbers (default {center}).

    Exact SDF, Lipschitz bound 1; a closed-form leaf of ray-CSG.

    Example: ``mi_sdf.octahedron(size=0.8)``
    """
    return Octahedron(size=size, center=center)


@defaults_from(Ellipsoid)
def ellipsoid(radii: Sequence[float] | mi.Vector3f, center: Sequence[float] | mi.Point3f) -> Node:
    """Axis-aligned ellipsoid with semi-axes ``radii`` (``sdf_ellipsoid``).

    Parameters:
        radii: 3 numbers > 0 (default {radii}).
        center: 3 numbers (default {center}).

    Not an exact SDF: (|q / radii| - 1) · min(radii) is a distance bound,
    Lipschitz bound 1, zero exactly on the surface; a closed-form leaf of
    ray-CSG.

    Example: ``mi_sdf.ellipsoid(radii=(1.0, 0.5, 0.25))``
    """
    return Ellipsoid(radii=radii, center=center)
