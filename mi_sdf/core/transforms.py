"""Domain transforms: affine maps, twist, bend, elongation, finite repetition.

Each transform evaluates its child at warped coordinates q(p) and rescales so
that the Lipschitz bound stays the child's: f(p) = child(q(p)) / ||Dq||.
Similarities (rotation, translation, uniform scale) keep exact SDFs exact.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_sdf.core import validate as v
from mi_sdf.core import values
from mi_sdf.core.values import MATRIX, SCALAR, VECTOR
from mi_sdf.core.node import INF, Node, infinite_bbox, is_finite_box, opaque, root, scalar_bbox
from mi_sdf.core.primitives import defaults_from


# --------------------------------------------------------------------- affine
class Transform(Node):
    """Child placed by an affine ``to_world`` matrix.

    f(p) = s_min · child(A⁻¹(p - t)), with s_min the smallest singular value
    of A: exact for similarities, a Lipschitz-preserving bound otherwise.
    """
    TYPE = "transform"
    ARITY = (1, 1)
    PARAMS = {"to_world": (v.matrix4, tuple(float(x) for x in np.eye(4).ravel()))}
    #: Made from a scene element's ``to_world`` (``<texture type="sdf_box">
    #: <transform name="to_world">``): with an id, the element's one set of
    #: keys (``id.to_world``, ``id.half_extents``) and one dict.
    places_element = False

    def __init__(self, child, **params):
        super().__init__(children=(child,), **params)

    def _child_path(self, prefix, i, child):
        if self.places_element and self.name is not None and child.name is None:
            return prefix
        return super()._child_path(prefix, i, child)

    def to_node_dict(self):
        if not (self.places_element and self.name is not None):
            return super().to_node_dict()
        return {**self.children[0].to_node_dict(),
                "to_world": MATRIX.scene(self.p["to_world"])}

    def _check(self, p):
        m = np.array(p["to_world"]).reshape(4, 4)
        a = m[:3, :3]
        sv = np.linalg.svd(a, compute_uv=False)
        self._a = a
        self._t = m[:3, 3]
        self._inv = np.linalg.inv(a)
        self._s_min = float(sv[-1])
        self._similar = bool(sv[0] - sv[-1] <= 1e-6 * sv[0])

    def matrix(self):
        return np.array(self.p["to_world"]).reshape(4, 4)

    def _properties(self):
        c = self.children[0]
        return c.exact and self._similar, c.lipschitz

    def _inverse(self):
        """Kernel values of the rows of A⁻¹ and of -A⁻¹t, the world-to-local
        map: computed in double precision on the host, carrying the
        gradient of the kernel ``to_world`` where it has one."""
        def make():
            inv, b = self._inv, -self._inv @ self._t
            rows = [opaque(tuple(float(x) for x in inv[i]), mi.Vector3f) for i in range(3)]
            return rows, opaque(tuple(float(x) for x in b), mi.Vector3f)
        rows, shift = self.derived("inverse", make)
        m = self.v["to_world"]
        if dr.grad_enabled(m):
            inv_ad = m.inverse().matrix
            rows = [values.attach(rows[i], mi.Vector3f(inv_ad[i][0], inv_ad[i][1], inv_ad[i][2]))
                    for i in range(3)]
            shift = values.attach(shift, mi.Vector3f(inv_ad[0][3], inv_ad[1][3], inv_ad[2][3]))
        return rows, shift

    def _scale(self):
        """s_min as a kernel value. For a similarity it is the length of a
        column of A and carries its gradient; for other maps (a bound, whose
        zero set does not depend on it) the detached host value."""
        s = self.derived("scale", lambda: opaque(self._s_min))
        m = self.v["to_world"]
        if self._similar and dr.grad_enabled(m):
            col = mi.Vector3f(m.matrix[0][0], m.matrix[1][0], m.matrix[2][0])
            s = values.attach(s, dr.norm(col))
        return s

    def _forward(self):
        """Kernel values of the rows of A (tangents to the world)."""
        return self.derived("forward", lambda: [
            opaque(tuple(float(x) for x in self._a[i]), mi.Vector3f) for i in range(3)])

    def _prepare(self):
        self._inverse()
        self._scale()
        self._forward()

    def _local(self, p):
        """A⁻¹(p - t) and the rows of A⁻¹ (for the chain rule)."""
        rows, shift = self._inverse()
        return mi.Point3f(*(dr.dot(rows[i], p) + shift[i] for i in range(3))), rows

    def local_ray(self, o, d):
        """The ray o + t·d in the child's frame, with the same t (the local
        direction is not renormalised)."""
        q, rows = self._local(o)
        return q, mi.Vector3f(*(dr.dot(rows[i], d) for i in range(3)))

    def eval_grad(self, p):
        q, rows = self._local(p)
        d, g = self.children[0].eval_grad(q)
        # Chain rule: grad = s_min · A⁻ᵀ g.
        gw = rows[0] * g.x + rows[1] * g.y + rows[2] * g.z
        s = self._scale()
        return d * s, gw * s

    def tex_frame(self, p):
        """The child's frame at the local point, its tangents carried to
        the world by A (uv stays)."""
        uv, dp_du, dp_dv = self.children[0].tex_frame(self._local(p)[0])
        rows = self._forward()

        def world(v):
            return mi.Vector3f(*(dr.dot(rows[i], v) for i in range(3)))
        return uv, world(dp_du), world(dp_dv)

    def crease(self, p):
        q, rows = self._local(p)
        margin, g, ascent = self.children[0].crease(q)
        s = self._scale()

        def world(v):  # a gradient, by the chain rule
            return (rows[0] * v.x + rows[1] * v.y + rows[2] * v.z) * s
        return margin * s, world(g), world(ascent)

    def step(self, p, radius):
        # A world ball of radius r maps into a local ball of radius r / s_min,
        # and local distances shrink world ones by at most s_min.
        s = self._scale()
        return self.children[0].step(self._local(p)[0], radius / s) * s

    def bbox(self, dilation=0.0):
        b = self.children[0].bbox(dilation / self._s_min)
        if not is_finite_box(b):
            return _transform_unbounded(self._a, b, self._t)
        corners = np.array([[(b.min, b.max)[(k >> i) & 1][i] for i in range(3)]
                            for k in range(8)])
        world = corners @ self._a.T + self._t
        return scalar_bbox(world.min(axis=0), world.max(axis=0))


def placed_leaf(root):
    """(leaf, 4x4 matrix, is a similarity): ``root`` or the child of its
    top transform, and the map that places it."""
    node, m = root, np.eye(4)
    if isinstance(node, Transform):
        node, m = node.children[0], node.matrix()
    sv = np.linalg.svd(m[:3, :3], compute_uv=False)
    return node, m, bool(sv[0] - sv[-1] <= 1e-6 * sv[0])


def _transform_unbounded(a, b, t):
    """Box of a transformed, partly infinite box: an axis stays bounded only
    if it depends on bounded local axes alone."""
    lo, hi = [-INF] * 3, [INF] * 3
    for i in range(3):
        terms = []
        for j in range(3):
            if a[i, j] == 0:
                continue
            ends = (a[i, j] * b.min[j], a[i, j] * b.max[j])
            terms.append((min(ends), max(ends)))
        if all(math.isfinite(x) for tr in terms for x in tr):
            lo[i] = t[i] + sum(tr[0] for tr in terms)
            hi[i] = t[i] + sum(tr[1] for tr in terms)
    return scalar_bbox(lo, hi)


def _rotation(axis, angle_deg):
    x, y, z = np.array(axis) / np.linalg.norm(axis)
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c + x * x * (1 - c), x * y * (1 - c) - z * s, x * z * (1 - c) + y * s],
                     [y * x * (1 - c) + z * s, c + y * y * (1 - c), y * z * (1 - c) - x * s],
                     [z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)]])


def _then(node, m, m_kernel=None):
    """Apply world-space matrix ``m`` after ``node``'s own placement;
    consecutive transforms fold into one node, in double precision.
    ``m_kernel`` is ``m`` as a Dr.Jit matrix when it carries a gradient; a
    gradient of either placement is carried into the result."""
    inner = node.v["to_world"].matrix if isinstance(node, Transform) else None
    if inner is not None:
        # (The folded node stands for the inner one: it keeps its id.)
        named = node
        node, m_host = node.children[0], m @ node.matrix()
    else:
        named, m_host = None, m
    result = Transform(node, to_world=m_host)
    if named is not None:
        result.name, result.places_element = named.name, named.places_element
    outer = mi.Matrix4f(m) if m_kernel is None else m_kernel
    source = outer if inner is None else outer @ inner
    if dr.grad_enabled(source):
        kernel = mi.Transform4f(values.attach(result.v["to_world"].matrix, source))
        result.set_params({"to_world": result.p["to_world"]}, kernel={"to_world": kernel})
    return result


def _kernel_matrix(value, make):
    """The Dr.Jit matrix of a transform built from a Dr.Jit argument with
    a gradient (``make(value)``), else None: plain arguments fold on the host."""
    if values.is_jit(value) and dr.grad_enabled(value):
        return make(value).matrix
    return None


@defaults_from(Transform)
def transform(node: Node, to_world: mi.ScalarTransform4f | mi.Transform4f
              | Sequence[Sequence[float]]) -> Node:
    """``node`` placed by the affine map ``to_world`` (``sdf_transform``, or
    ``to_world`` on any node; also ``node.transform(to_world)``). Consecutive
    transforms fold into one node, in double precision.

    Parameters:
        node: the SDF node.
        to_world: an invertible affine 4x4 matrix: ``mi.ScalarTransform4f``,
            nested lists or numpy (default: the identity).

    f(p) = s_min · node(A⁻¹(p - t)), s_min the smallest singular value of
    A: exact where ``node`` is and the map is a similarity (rotation,
    translation, uniform scale), a bound otherwise; ``node``'s Lipschitz
    bound either way.

    Example: ``mi_sdf.transform(mi_sdf.box(), mi.ScalarTransform4f().rotate([0, 1, 0], 45))``
    """
    m = np.array(v.matrix4("transform", "to_world", MATRIX.host(to_world))).reshape(4, 4)
    return _then(v.node("transform", "node", node), m,
                 _kernel_matrix(to_world, lambda t: mi.Transform4f(t.matrix)))


def translate(node: Node, offset: Sequence[float] | mi.Vector3f) -> Node:
    """``node`` moved by ``offset`` (also ``node.translate(offset)``).

    Parameters:
        node: the SDF node.
        offset: 3 numbers (required).

    Exact where ``node`` is, with ``node``'s Lipschitz bound (a
    :func:`transform`).

    Example: ``mi_sdf.translate(mi_sdf.sphere(), (1, 0, 0))``
    """
    o = v.vector3("translate", "offset", VECTOR.host(offset))
    m = np.eye(4)
    m[:3, 3] = o
    return _then(v.node("translate", "node", node), m,
                 _kernel_matrix(offset, lambda x: mi.Transform4f().translate(mi.Vector3f(x))))


def rotate(node: Node, axis: Sequence[float], angle: float | mi.Float) -> Node:
    """``node`` rotated by ``angle`` degrees around ``axis`` through the
    origin, like ``mi.ScalarTransform4f().rotate`` (also
    ``node.rotate(axis, angle)``).

    Parameters:
        node: the SDF node.
        axis: 3 numbers, not all 0 (required).
        angle: degrees (required).

    Exact where ``node`` is, with ``node``'s Lipschitz bound (a
    :func:`transform`).

    Example: ``mi_sdf.rotate(mi_sdf.box(), axis=(0, 1, 0), angle=30)``
    """
    axis = v.nonzero_vector3("rotate", "axis", axis)
    angle_host = v.real("rotate", "angle", SCALAR.host(angle))
    m = np.eye(4)
    m[:3, :3] = _rotation(axis, angle_host)
    return _then(v.node("rotate", "node", node), m,
                 _kernel_matrix(angle, lambda a: mi.Transform4f().rotate(mi.Vector3f(axis), a)))


def scale(node: Node, factor: float | Sequence[float] | mi.Float | mi.Vector3f) -> Node:
    """``node`` scaled about the origin (also ``node.scale(factor)``).

    Parameters:
        node: the SDF node.
        factor: a number > 0 (uniform) or 3 numbers > 0 (per axis)
            (required).

    Uniform: exact where ``node`` is; non-uniform: a bound (the distance
    scaled by the smallest factor). ``node``'s Lipschitz bound either way
    (a :func:`transform`).

    Example: ``mi_sdf.scale(mi_sdf.sphere(), (2.0, 1.0, 1.0))``
    """
    if values.is_jit(factor) and dr.width(factor) == 1 and not dr.size_v(factor) == 3:
        f = (v.positive("scale", "factor", SCALAR.host(factor)),) * 3
        make = lambda x: mi.Transform4f().scale(mi.Vector3f(x, x, x))  # noqa: E731
    elif isinstance(factor, (int, float)) and not isinstance(factor, bool):
        f, make = (v.positive("scale", "factor", factor),) * 3, None
    else:
        f = v.positive_vector3("scale", "factor", VECTOR.host(factor))
        make = lambda x: mi.Transform4f().scale(mi.Vector3f(x))  # noqa: E731
    m = np.diag([*f, 1.0])
    return _then(v.node("scale", "node", node), m,
                 _kernel_matrix(factor, make) if make else None)


# ------------------------------------------------------------ twist and bend
def _xz_radius(b):
    """Largest distance from the y axis of a point in box ``b``."""
    return math.hypot(max(abs(b.min[0]), abs(b.max[0])), max(abs(b.min[2]), abs(b.max[2])))


def _xy_radius(b):
    return math.hypot(max(abs(b.min[0]), abs(b.max[0])), max(abs(b.min[1]), abs(b.max[1])))


class _RadialWarp(Node):
    """Shared form of twist and bend: a rotation whose angle varies along
    one axis. Its Jacobian norm (``_stretch``) grows with the distance ρ
    from the rotation axis, without bound, so the warp is evaluated at p
    clamped to the cylinder ρ <= R that contains the shape, and the result
    is max'ed with the cylinder's own distance:

        f(p) = max(child(q(clamp_R(p))) / stretch(R), ρ(p) - R)

    Both terms are L_child-Lipschitz, so f is (a bound, never an overstep).
    """
    PARAMS = {"rate": (v.real, 0.0)}
    ARITY = (1, 1)

    def __init__(self, child, **params):
        super().__init__(children=(child,), **params)

    def _check(self, p):
        b = self.children[0].bbox()
        radius = self._radius_of(b)
        if not math.isfinite(radius):
            raise ValueError(f"{self.TYPE}(): child must be bounded around the warp axis "
                             f"(its bounding box is {b})")
        self._R = radius

    def _k(self, value=None):
        """The rate in radians per unit length: of the host value (bounds),
        or of ``value`` (``self.v["rate"]``, in kernels)."""
        return (self.p["rate"] if value is None else value) * (math.pi / 180.0)

    def _R_kernel(self):
        return self.derived("R", lambda: opaque(self._R))

    _prepare = _R_kernel

    def _properties(self):
        c = self.children[0]
        return c.exact and self.p["rate"] == 0, c.lipschitz

    def _identity(self):
        """Rate 0, with no gradient to carry: the warp is the child itself."""
        with dr.resume_grad():
            return self.p["rate"] == 0 and not dr.grad_enabled(self.v["rate"])

    def eval_grad(self, p):
        if self._identity():  # the identity warp: the child, exact if it is
            return self.children[0].eval_grad(p)
        R, k = self._R_kernel(), self._k(self.v["rate"])
        a, b = self._plane(p)
        rho = root(a * a + b * b)  # (never 0: a denominator)
        clamp = dr.minimum(1.0, R / rho)
        pc = self._with_plane(p, a * clamp, b * clamp)
        q, jt = self._warp(pc, k)
        d, g = self.children[0].eval_grad(q)
        stretch = self._stretch(k, R)
        gw = jt(g) / stretch
        # Through the radial clamp: (R/ρ)(I - u uᵀ) in the plane where ρ > R.
        ga, gb = self._plane(gw)
        ua, ub = a / rho, b / rho
        along = ga * ua + gb * ub
        outside = rho > R
        ga = dr.select(outside, clamp * (ga - along * ua), ga)
        gb = dr.select(outside, clamp * (gb - along * ub), gb)
        gw = self._with_plane(gw, ga, gb)
        warped = d / stretch
        cyl = rho - R
        g_cyl = self._with_plane(mi.Vector3f(0.0), ua, ub)
        use_cyl = cyl > warped
        return dr.select(use_cyl, cyl, warped), dr.select(use_cyl, g_cyl, gw)

    def step(self, p, radius):
        """Within a ball of ``radius`` the radius around the axis is at most
        rho + radius, where the warp stretches lengths by stretch(rho +
        radius), not by the global stretch(R)."""
        if self._identity():
            return self.children[0].step(p, radius)
        R = self._R_kernel()
        a, b = self._plane(p)
        rho = root(a * a + b * b)
        clamp = dr.minimum(1.0, R / rho)
        k = self._k(self.v["rate"])
        q, _ = self._warp(self._with_plane(p, a * clamp, b * clamp), k)
        local = self._stretch(k, dr.minimum(rho + radius, R))
        inner = self.children[0].step(q, radius * local) / local
        return dr.maximum(inner, rho - R)


class Twist(_RadialWarp):
    """Twist around the y axis by ``rate`` degrees per unit length of y."""
    TYPE = "twist"

    @staticmethod
    def _stretch(k, radius):
        # Dq = rotation · (I + shear of size c = kρ along y): its largest
        # singular value is (c + sqrt(c² + 4)) / 2. (Host floats or kernel
        # values alike.)
        c = dr.abs(k) * radius
        return 0.5 * (c + dr.sqrt(c * c + 4.0))

    _radius_of = staticmethod(_xz_radius)

    @staticmethod
    def _plane(p):
        return p.x, p.z

    @staticmethod
    def _with_plane(p, a, b):
        return type(p)(a, p.y, b)

    @staticmethod
    def _warp(p, k):
        c, s = dr.cos(k * p.y), dr.sin(k * p.y)
        q = mi.Point3f(c * p.x - s * p.z, p.y, s * p.x + c * p.z)

        def jt(g):
            return mi.Vector3f(c * g.x + s * g.z,
                               g.y + k * (q.x * g.z - q.z * g.x),
                               -s * g.x + c * g.z)
        return q, jt

    def bbox(self, dilation=0.0):
        b = self.children[0].bbox(max(dilation, 0.0) * self._stretch(self._k(), self._R))
        r = self._R + max(dilation, 0.0)  # the clamped term reaches r past R
        return scalar_bbox((-r, b.min[1], -r), (r, b.max[1], r))


class Bend(_RadialWarp):
    """Bend in the xy-plane: rotate (x, y) by ``rate`` degrees per unit of x."""
    TYPE = "bend"

    @staticmethod
    def _stretch(k, radius):
        # Dq = rotation · (I + k N) with |N| = ρ: norm at most 1 + kρ.
        return 1.0 + dr.abs(k) * radius

    _radius_of = staticmethod(_xy_radius)

    @staticmethod
    def _plane(p):
        return p.x, p.y

    @staticmethod
    def _with_plane(p, a, b):
        return type(p)(a, b, p.z)

    @staticmethod
    def _warp(p, k):
        c, s = dr.cos(k * p.x), dr.sin(k * p.x)
        q = mi.Point3f(c * p.x - s * p.y, s * p.x + c * p.y, p.z)

        def jt(g):
            return mi.Vector3f((c - k * q.y) * g.x + (s + k * q.x) * g.y,
                               -s * g.x + c * g.y,
                               g.z)
        return q, jt

    def bbox(self, dilation=0.0):
        b = self.children[0].bbox(max(dilation, 0.0) * self._stretch(self._k(), self._R))
        r = self._R + max(dilation, 0.0)
        return scalar_bbox((-r, -r, b.min[2]), (r, r, b.max[2]))


# ------------------------------------------------------- elongate and repeat
#: Warps whose Lipschitz bound grows with the distance from their axis, so
#: that local bounds (``trace(method="local")``) pay off.
WARPS = (Twist, Bend)


class Elongate(Node):
    """Stretch the child by inserting a slab of half-width ``amount`` at each
    centre plane (Quilez's elongation): q = p - clamp(p, -h, h)."""
    TYPE = "elongate"
    ARITY = (1, 1)
    PARAMS = {"amount": (v.non_negative_vector3, (0.0, 0.0, 0.0))}

    def __init__(self, child, **params):
        super().__init__(children=(child,), **params)

    def _properties(self):
        return False, self.children[0].lipschitz

    def eval_grad(self, p):
        h = self.v["amount"]
        q = p - dr.clip(p, -h, h)
        d, g = self.children[0].eval_grad(mi.Point3f(q))
        # dq/dp is 1 outside the slab and 0 inside it, per axis.
        return d, dr.select(dr.abs(p) >= h, g, 0.0)

    def bbox(self, dilation=0.0):
        b, h = self.children[0].bbox(dilation), self.p["amount"]
        return scalar_bbox([b.min[i] - h[i] for i in range(3)],
                           [b.max[i] + h[i] for i in range(3)])


class Repeat(Node):
    """(2·count+1) copies per axis, ``spacing`` apart, centred on the origin.

    Each point sees its own cell's copy. A neighbour's copy is at least
    (distance to the shared cell face + clearance) away, where clearance is
    the gap between the child's bounding box and its cell, so
    f = min(child(q), d_face + clearance) never oversteps. The child must
    fit in its cell; otherwise the nearest-copy rule is wrong, so that
    construction refuses it.
    """
    TYPE = "repeat"
    ARITY = (1, 1)
    PARAMS = {"spacing": (v.positive_vector3, (1.0, 1.0, 1.0)),
              "count": (v.count3, (1, 1, 1))}

    def __init__(self, child, **params):
        super().__init__(children=(child,), **params)

    def _check(self, p):
        b = self.children[0].bbox()
        gaps = []
        for i in range(3):
            if p["count"][i] == 0:
                continue
            extent = max(abs(b.min[i]), abs(b.max[i]))
            gap = p["spacing"][i] / 2 - extent
            if not gap >= 0:
                raise ValueError(
                    f"repeat(): parameter 'spacing[{i}]' ({p['spacing'][i]}) is smaller than "
                    f"the child's extent on that axis (2 x {extent}): copies would overlap")
            gaps.append(gap)
        self._clearance = min(gaps) if gaps else INF

    def _properties(self):
        return False, max(self.children[0].lipschitz, 1.0)

    def _clearance_kernel(self):
        return self.derived("clearance", lambda: opaque(self._clearance))

    _prepare = _clearance_kernel

    def eval_grad(self, p):
        s, n = self.v["spacing"], self.p["count"]
        q, d_face, g_face = [], mi.Float(INF), mi.Vector3f(0.0)
        for i in range(3):
            if n[i] == 0:
                q.append(p[i])
                continue
            cell = dr.clip(dr.round(p[i] / s[i]), -n[i], n[i])
            qi = p[i] - s[i] * cell
            q.append(qi)
            e = mi.Vector3f(*(1.0 if j == i else 0.0 for j in range(3)))
            for dist, has_face, grad in ((s[i] / 2 - qi, cell < n[i], -e),
                                         (s[i] / 2 + qi, cell > -n[i], e)):
                closer = has_face & (dist < d_face)
                d_face = dr.select(closer, dist, d_face)
                g_face = dr.select(closer, grad, g_face)
        d, g = self.children[0].eval_grad(mi.Point3f(*q))
        wall = d_face + self._clearance_kernel()
        use_wall = wall < d
        return dr.select(use_wall, wall, d), dr.select(use_wall, g_face, g)

    def bbox(self, dilation=0.0):
        if dilation >= self._clearance:
            return infinite_bbox()  # the cell walls themselves come within reach
        b, s, n = self.children[0].bbox(dilation), self.p["spacing"], self.p["count"]
        return scalar_bbox([b.min[i] - s[i] * n[i] for i in range(3)],
                           [b.max[i] + s[i] * n[i] for i in range(3)])


@defaults_from(Twist)
def twist(node: Node, rate: float | mi.Float) -> Node:
    """``node`` twisted around the y axis by ``rate`` degrees per unit of y
    (``sdf_twist``). ``node`` must be bounded around the y axis.

    Parameters:
        node: the SDF node.
        rate: degrees per unit length (default {rate}: ``node`` unchanged).

    A bound (exact only at rate 0), with ``node``'s Lipschitz bound: the
    field is divided by the warp's stretch at the node's radius.
    ``method="auto"`` traces it by local bounds.

    Example: ``mi_sdf.twist(mi_sdf.box(half_extents=(0.4, 1.0, 0.2)), rate=90)``
    """
    return Twist(node, rate=rate)


@defaults_from(Bend)
def bend(node: Node, rate: float | mi.Float) -> Node:
    """``node`` bent in the xy-plane: (x, y) rotated by ``rate`` degrees per
    unit of x (``sdf_bend``). ``node`` must be bounded around the z axis.

    Parameters:
        node: the SDF node.
        rate: degrees per unit length (default {rate}: ``node`` unchanged).

    A bound (exact only at rate 0), with ``node``'s Lipschitz bound.
    ``method="auto"`` traces it by local bounds.

    Example: ``mi_sdf.bend(mi_sdf.box(half_extents=(1.0, 0.1, 0.2)), rate=45)``
    """
    return Bend(node, rate=rate)


@defaults_from(Elongate)
def elongate(node: Node, amount: Sequence[float] | mi.Vector3f) -> Node:
    """``node`` stretched by inserting a slab of half-width ``amount[i]`` at
    each centre plane (Quilez's elongation: q = p - clamp(p, -h, h);
    ``sdf_elongate``).

    Parameters:
        node: the SDF node.
        amount: 3 numbers >= 0 (default {amount}: ``node`` unchanged).

    A bound (``exact`` is False), with ``node``'s Lipschitz bound.

    Example: ``mi_sdf.elongate(mi_sdf.sphere(radius=0.3), (0.5, 0.0, 0.0))``
    """
    return Elongate(node, amount=amount)


@defaults_from(Repeat)
def repeat(node: Node, spacing: Sequence[float] | mi.Vector3f, count: Sequence[int]) -> Node:
    """2·count[i] + 1 copies of ``node`` per axis, ``spacing[i]`` apart and
    centred on the origin (``sdf_repeat``). ``node`` must fit in its cell
    (its bounds within ±spacing/2 on every repeated axis).

    Parameters:
        node: the SDF node.
        spacing: 3 numbers > 0, the cell size (default {spacing}).
        count: 3 integers >= 0, copies on each side; 0 leaves an axis
            unrepeated (default {count}).

    A bound, Lipschitz bound max(1, ``node``'s).

    Example: ``mi_sdf.repeat(mi_sdf.sphere(radius=0.2), spacing=(0.5, 0.5, 0.5), count=(2, 0, 2))``
    """
    return Repeat(node, spacing=spacing, count=count)
