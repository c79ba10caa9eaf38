"""The SDF node: the one interface every primitive, operation and transform shares.

A node is a plain Python object holding validated scalar parameters. Its
methods build Dr.Jit expressions, so ``eval`` works on ``mi.Point3f`` in any
JIT variant and inside ``dr.while_loop`` bodies. Every node computes its
value and its analytic gradient together (``eval_grad``); ``eval`` returns
only the value and Dr.Jit drops the unused gradient from the kernel. Analytic
gradients keep creases, centres and axes NaN-free by construction, which
automatic differentiation of ``sqrt(0)`` would not.
"""

import math

import drjit as dr
import mitsuba as mi

from . import validate

#: Denominator floor for normalisations: small enough not to matter for any
#: distance the tracer resolves, large enough that 1/TINY is finite in float32.
TINY = 1e-30


def safe_norm(v):
    """|v| and a denominator that is never zero."""
    n = dr.norm(v)
    return n, dr.maximum(n, TINY)


def normalize_or(v, fallback):
    """v/|v|, or ``fallback`` where v vanishes (the defined normal at a
    singular point such as a sphere's centre)."""
    n, den = safe_norm(v)
    return dr.select(n > TINY, v / den, fallback)


class Node:
    """Base class of the SDF tree.

    Subclasses declare ``PARAMS``: parameter name -> (validator, default or
    ``REQUIRED``), and implement ``eval_grad``, ``bbox`` and ``_properties``.
    """

    #: Name of the node in the scene format (``<texture type="sdf_NAME">``).
    TYPE = None
    PARAMS = {}
    #: (min, max) number of child nodes; max None means unlimited.
    ARITY = (0, 0)
    REQUIRED = object()

    def __init__(self, children=(), **params):
        func = self.TYPE
        unknown = set(params) - set(self.PARAMS)
        if unknown:
            raise TypeError(f"{func}(): unknown parameter(s) {sorted(unknown)}; "
                            f"expected {sorted(self.PARAMS)}")
        self.children = [validate.node(func, f"child {i}", c)
                         for i, c in enumerate(children)]
        self.p = {}
        values = {}
        for name, (check, default) in self.PARAMS.items():
            value = params.get(name, default)
            if value is Node.REQUIRED:
                raise TypeError(f"{func}(): missing required parameter '{name}'")
            values[name] = value
        self.set_params(values)

    # ------------------------------------------------------------------ params
    def set_params(self, values):
        """Validate and assign parameters (construction and scene updates)."""
        func = self.TYPE
        new = dict(self.p)
        for name, value in values.items():
            if name not in self.PARAMS:
                raise KeyError(f"{func}: no parameter '{name}'")
            new[name] = self.PARAMS[name][0](func, name, value)
        self._check(new)
        self.p = new
        self.exact, self.lipschitz = self._properties()

    def _check(self, p):
        """Cross-parameter constraints; raise ValueError naming the parameter."""

    def _properties(self):
        """Return (exact, lipschitz) of this node."""
        raise NotImplementedError

    # ------------------------------------------------------------- evaluation
    def eval_grad(self, p):
        """Signed distance (or bound) at ``p`` and its gradient."""
        raise NotImplementedError

    def eval(self, p):
        """Signed distance (negative inside) or a lower bound of it."""
        return self.eval_grad(mi.Point3f(p))[0]

    def step(self, p, radius):
        """A signed lower bound of the distance to the surface that holds
        wherever it is at most ``radius`` (|step| <= distance when |step| <=
        radius): the step of local-bound tracing. The default divides by the
        global Lipschitz bound, valid at any radius; set operations combine
        their children's steps and warps use the Lipschitz bound of the ball
        of ``radius`` around p, which is smaller than the global one near
        their axis."""
        return self.eval(p) / self.lipschitz

    def ray_interval(self, o, d):
        """(t_in, t_out) with o + t·d inside the solid exactly for t_in <= t <
        t_out, in closed form, for convex primitives that have one (the
        leaves of ray-CSG tracing); None where there is none, and the tracer
        then sphere-traces the node. ``d`` need not be unit length."""
        return None

    def grad(self, p):
        """Gradient of :meth:`eval`; zero only where the field is singular."""
        return self.eval_grad(mi.Point3f(p))[1]

    def normal(self, p, fallback=(0.0, 0.0, 1.0)):
        """Unit outward normal; ``fallback`` where the gradient vanishes."""
        return normalize_or(self.grad(p), mi.Vector3f(fallback))

    def bbox(self, dilation=0.0):
        """Conservative ``mi.ScalarBoundingBox3f`` of the solid {f <= dilation}
        (infinite where unbounded). Dilation lets offsets and smooth blends
        bound their children without assuming the children are exact."""
        raise NotImplementedError

    def is_bounded(self):
        return is_finite_box(self.bbox())

    # ---------------------------------------------------------- tree building
    def __or__(self, other):
        from .operations import union
        return union(self, other)

    def __and__(self, other):
        from .operations import intersection
        return intersection(self, other)

    def __sub__(self, other):
        from .operations import difference
        return difference(self, other)

    def __neg__(self):
        from .operations import complement
        return complement(self)

    def translate(self, offset):
        from .transforms import translate
        return translate(self, offset)

    def rotate(self, axis, angle):
        from .transforms import rotate
        return rotate(self, axis, angle)

    def scale(self, factor):
        from .transforms import scale
        return scale(self, factor)

    def transform(self, to_world):
        from .transforms import transform
        return transform(self, to_world)

    def offset(self, radius):
        from .operations import offset
        return offset(self, radius)

    def shell(self, thickness):
        from .operations import shell
        return shell(self, thickness)

    # ----------------------------------------------------------- description
    def walk(self, prefix=""):
        """Yield (path, node) for this node and all descendants; paths are
        the dotted names used in ``mi.traverse`` (``root``, ``root.0``...)."""
        yield prefix, self
        for i, c in enumerate(self.children):
            yield from c.walk(f"{prefix}.{i}" if prefix else str(i))

    def to_node_dict(self):
        """This subtree in Mitsuba's dict scene format."""
        d = {"type": f"sdf_{self.TYPE}"}
        for name, value in self.p.items():
            d[name] = _to_scene_value(value)
        for i, c in enumerate(self.children):
            d[f"child_{i}"] = c.to_node_dict()
        return d

    def to_dict(self, **shape_params):
        """Dict for a ``type: sdf`` shape holding this tree; extra keyword
        arguments (``eps``, ``max_iter``, ``method``, ``bsdf``...) are added."""
        return {"type": "sdf", "root": self.to_node_dict(), **shape_params}

    def __repr__(self):
        args = ", ".join(f"{k}={v!r}" for k, v in self.p.items())
        kids = ", ".join(repr(c) for c in self.children)
        inner = ", ".join(x for x in (kids, args) if x)
        return f"{self.TYPE}({inner})"


def _to_scene_value(value):
    """Python parameter value -> a value ``mi.load_dict`` accepts."""
    if isinstance(value, tuple) and len(value) == 16:  # a 4x4 transform
        import numpy as np
        return mi.ScalarTransform4f(np.array(value).reshape(4, 4))
    if isinstance(value, tuple):
        return mi.ScalarVector3f(*value)
    return value


def vec(v):
    """Scalar 3-tuple parameter -> Dr.Jit vector literal."""
    return mi.Vector3f(v[0], v[1], v[2])


def scalar_bbox(lo, hi):
    return mi.ScalarBoundingBox3f(mi.ScalarPoint3f(*lo), mi.ScalarPoint3f(*hi))


INF = float("inf")


def is_finite_box(b):
    return all(math.isfinite(b.min[i]) and math.isfinite(b.max[i]) for i in range(3))


def infinite_bbox():
    return scalar_bbox((-INF,) * 3, (INF,) * 3)
