"""The SDF node: the one interface every primitive, operation and transform shares.

A node is a plain Python object holding validated parameters in the two
faces of :mod:`mi_sdf.core.values`: detached host copies (``node.p``: bounds,
Lipschitz bounds, validation) and opaque Dr.Jit values (``node.v``: what its
kernels read, so a changed value reuses compiled kernels and gradients flow
from parameters to ``eval``). Its methods build Dr.Jit expressions, so
``eval`` works on ``mi.Point3f`` in any JIT variant and inside
``dr.while_loop`` bodies. Every node computes its
value and its analytic gradient together (``eval_grad``); ``eval`` returns
only the value and Dr.Jit drops the unused gradient from the kernel. Analytic
gradients keep creases, centres and axes NaN-free by construction, which
automatic differentiation of ``sqrt(0)`` would not.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Hashable, Iterator, Mapping, Sequence
from typing import Any, TypeVar

import drjit as dr
import mitsuba as mi

from mi_sdf.core import validate, values

#: Denominator floor for normalisations: small enough not to matter for any
#: distance the tracer resolves, large enough that 1/TINY is finite in float32.
TINY = 1e-18

_T = TypeVar("_T")


def root(x):
    """sqrt(x) of a squared length, floored at TINY: its derivative stays
    finite at 0 (1 / (2 TINY)), so that automatic differentiation of a field
    at a singular point (a sphere's centre, a cylinder's axis) gives finite
    gradients, never inf · 0."""
    return dr.sqrt(dr.maximum(x, TINY * TINY))


def safe_norm(v):
    """|v|, at least TINY: a denominator that is never zero."""
    return root(dr.squared_norm(v))


def normalize_or(v, fallback):
    """v/|v|, or ``fallback`` where v vanishes (the defined normal at a
    singular point such as a sphere's centre)."""
    n = safe_norm(v)
    return dr.select(n > TINY, v / n, fallback)


class Node:
    """Base class of the SDF tree: every primitive, operation and transform.

    Nodes are made by the factories of :mod:`mi_sdf` (``mi_sdf.sphere()``,
    ``a | b``, ``node.translate(...)``; ``help(mi_sdf)`` lists them); only
    :meth:`set_params` changes one. Attributes:

    - ``exact``: whether :meth:`eval` is the exact signed distance (else a
      lower bound of it whose zero set is the surface);
    - ``lipschitz``: the Lipschitz bound L of the field (tracing steps by
      f / L, so bounds with L > 1 never overstep);
    - ``p``: the validated parameters as plain host values; ``v``: the
      same as Dr.Jit kernel values; ``children``: the child nodes;
    - ``TYPE``: the name in the scene format (``sdf_TYPE``); ``PARAMS``:
      parameter name -> (validator, default or ``REQUIRED``), the one table
      of defaults that the Python factories and the scene format share;
    - ``name``: the node's id (:meth:`named`, or ``id`` in a scene), which
      names its ``mi.traverse`` keys; None: they are positional.

    ``Node(children=(), **params)``, the constructor of the subclasses, takes
    the child nodes and the parameters by name (missing ones take their
    ``PARAMS`` default). Subclasses declare ``PARAMS`` and implement
    ``eval_grad``, ``bbox`` and ``_properties``.

    Example: ``node = mi_sdf.box() - mi_sdf.sphere(radius=1.2); node.exact, node.lipschitz``
    """

    #: Name of the node in the scene format (``<texture type="sdf_NAME">``).
    TYPE: str | None = None
    PARAMS: dict[str, tuple[Callable, Any]] = {}
    #: (min, max) number of child nodes; max None means unlimited.
    ARITY: tuple[int, int | None] = (0, 0)
    REQUIRED = object()
    name: str | None = None

    exact: bool
    lipschitz: float
    p: dict[str, Any]
    children: list[Node]

    def __init__(self, children: Sequence[Node] = (), **params: Any) -> None:
        func = self.TYPE
        unknown = set(params) - set(self.PARAMS)
        if unknown:
            raise TypeError(f"{func}(): unknown parameter(s) {sorted(unknown)}; "
                            f"expected {sorted(self.PARAMS)}")
        self.children = [validate.node(func, f"child {i}", c)
                         for i, c in enumerate(children)]
        self.p, self._kernel, self._derived, self._variant = {}, {}, {}, None
        self._complete, self._prepared = None, None
        self._stamp, self._subtree_stamp = 0, (None, 0)
        given = {}
        for name, (check, default) in self.PARAMS.items():
            value = params.get(name, default)
            if value is Node.REQUIRED:
                raise TypeError(f"{func}(): missing required parameter '{name}'")
            given[name] = value
        self.set_params(given)

    # ------------------------------------------------------------------ params
    def set_params(self, values_: Mapping[str, Any],
                   kernel: Mapping[str, Any] | None = None) -> None:
        """Validate and assign parameters (construction and scene updates).

        ``values_``: parameter name -> new value; names not given keep their
        value. A value may be plain Python or a Dr.Jit array (with gradients
        enabled, for instance): the validator checks its detached host copy
        and kernels read the array itself. ``kernel`` (default None)
        optionally gives the kernel value of a parameter whose host value
        was computed more precisely on the host (folded transforms). Raises
        ValueError or TypeError naming the parameter (TypeError for a name
        the node does not have); ``exact`` and
        ``lipschitz`` are recomputed.

        Example: ``s = mi_sdf.sphere(); s.set_params({"radius": 2.0})``"""
        func = self.TYPE
        new, new_kernel = dict(self.p), dict(self._kernel)
        for name, value in values_.items():
            if name not in self.PARAMS:
                raise TypeError(f"{func}(): no parameter '{name}' "
                                 f"(its parameters: {', '.join(self.PARAMS)})")
            check = self.PARAMS[name][0]
            kind = values.kind_of(check)
            new[name] = check(func, name, kind.host(value))
            given = (kernel or {}).get(name, value if values.is_jit(value) else None)
            if given is not None and _has_gradient(given) and not kind.differentiable:
                raise ValueError(f"{func}(): parameter '{name}' cannot have a gradient "
                                 f"(it is a {kind.name} parameter)")
            new_kernel[name] = None if given is None else kind.adopt(given)
        self._check(new)
        self.p, self._kernel = new, new_kernel
        self._derived, self._stamp = {}, next(_STAMPS)
        _Changes.note()  # (after the stamp is in place: see :meth:`stamp`)
        self.exact, self.lipschitz = self._properties()
        if mi.variant() is not None and not mi.variant().startswith("scalar"):
            self.v  # kernel values now, outside any kernel

    def prepare(self) -> None:
        """Make the kernel values of the whole tree, and the constants that
        its nodes derive from them, before a kernel is traced (inside a
        symbolic loop or call they could only be literals). No parameters;
        :func:`mi_sdf.trace` calls it.

        Example: ``mi_sdf.sphere().prepare()``"""
        # (Once per state of the tree: kernels call it for every query they
        # trace, and each walk costs Python time.)
        made_for = (mi.variant(), self.stamp())
        if self._prepared == made_for:
            return
        for _, node in self.walk():
            node.inv_lipschitz()
            node._tex_box()
            node._prepare()
        if not in_symbolic_code():  # (else nothing was kept)
            self._prepared = made_for

    def inv_lipschitz(self) -> mi.Float:
        """1/L as a kernel value (the step scale of sphere tracing); no
        parameters.

        Example: ``mi_sdf.sphere().inv_lipschitz()``"""
        return self.derived("inv_lipschitz", lambda: opaque(1.0 / self.lipschitz))

    def _prepare(self):
        """Make this node's derived kernel constants (:meth:`derived`)."""

    @property
    def v(self) -> dict[str, Any]:
        """Kernel values of the parameters (opaque Dr.Jit arrays of their
        natural types), created from the host values on first use.

        Example: ``mi_sdf.sphere().v["radius"]``"""
        if self._variant != mi.variant():
            # Kernel values of another variant are of no use in this one.
            if self._variant is not None:
                self._kernel = {k: None for k in self._kernel}
                # (A new stamp: what was made from the old values, this
                # node's constants and the tree's prepare(), is stale.)
                self._stamp = next(_STAMPS)
                _Changes.note()
            self._variant, self._derived = mi.variant(), {}
        elif self._complete is self._kernel:  # (all made; set_params makes a new dict)
            return self._kernel
        missing = [k for k, x in self._kernel.items() if x is None]
        if not missing:
            self._complete = self._kernel
            return self._kernel
        symbolic = in_symbolic_code()
        made = {k: values.kind_of(self.PARAMS[k][0]).kernel(self.p[k], opaque=not symbolic)
                for k in missing}
        if symbolic:
            return {**self._kernel, **made}  # literals, not kept
        self._kernel.update(made)
        return self._kernel

    def derived(self, key: Hashable, make: Callable[[], _T]) -> _T:
        """A kernel value computed from the host parameters (``make()``),
        kept under ``key`` until they change: host-derived constants stay
        kernel inputs.
        It carries no gradient (it may be made inside a primal pass, whose
        graph is not kept); code that needs one attaches it where the
        value is used (:func:`mi_sdf.core.values.attach`)."""
        self.v  # (resets the cache on a variant change)
        # A change below this node (a child's set_params) makes its
        # constants stale too: they are kept for one state of the subtree.
        stamp = self.stamp()
        if self._derived.get(None) != stamp:
            self._derived = {None: stamp}
        if key not in self._derived:
            with dr.suspend_grad():
                value = make()
            if in_symbolic_code():
                return value  # literals, not kept
            self._derived[key] = value
        return self._derived[key]

    def stamp(self) -> int:
        """A number that changes whenever a parameter of this subtree is set
        (:meth:`set_params`): what caches of values derived from it compare.
        No parameters.

        Example: ``s = mi_sdf.sphere(); a = s.stamp(); s.set_params({}); s.stamp() != a``"""
        # (Asked for each derived constant as kernels are traced: kept while
        # no parameter anywhere was set since, so that the tree is not
        # walked for each one, a cost a derivative pass would pay in Python.)
        latest = _Changes.latest  # (read before the walk)
        if self._subtree_stamp[0] != latest:
            self._subtree_stamp = (latest, max(n._stamp for _, n in self.walk()))
        return self._subtree_stamp[1]

    def requires_grad(self) -> bool:
        """Does any parameter of this subtree carry a gradient? (Whether or
        not gradient tracking is suspended where it is asked.) No parameters.

        Example: ``mi_sdf.sphere().requires_grad()`` is False"""
        with dr.resume_grad():  # (once for the tree: every shape asks at every render)
            return any(value is not None and dr.grad_enabled(value)
                       for _, n in self.walk() for value in n._kernel.values())

    def _check(self, p):
        """Cross-parameter constraints; raise ValueError naming the parameter."""

    def _properties(self):
        """Return (exact, lipschitz) of this node."""
        raise NotImplementedError

    # ------------------------------------------------------------- evaluation
    def eval_grad(self, p: mi.Point3f) -> tuple[mi.Float, mi.Vector3f]:
        """Signed distance (or bound) at ``p`` (``mi.Point3f``) and its
        analytic gradient, as (``mi.Float``, ``mi.Vector3f``).

        Example: ``d, g = mi_sdf.sphere().eval_grad(mi.Point3f(0, 0, 2))``"""
        raise NotImplementedError

    def eval(self, p: mi.Point3f) -> mi.Float:
        """Signed distance at ``p`` (``mi.Point3f`` or anything it takes),
        negative inside, as ``mi.Float``; a lower bound of it where the node
        is not ``exact``.

        Example: ``mi_sdf.sphere().eval(mi.Point3f(0, 0, 2))`` is [1]"""
        return self.eval_grad(mi.Point3f(p))[0]

    def step(self, p: mi.Point3f, radius: float | mi.Float) -> mi.Float:
        """A signed lower bound of the distance to the surface that holds
        wherever it is at most ``radius`` (|step| <= distance when |step| <=
        radius): the step of local-bound tracing. The default divides by the
        global Lipschitz bound, valid at any radius; set operations combine
        their children's steps and warps use the Lipschitz bound of the ball
        of ``radius`` around p, which is smaller than the global one near
        their axis.

        Example: ``mi_sdf.twist(mi_sdf.box(), 90).step(mi.Point3f(0, 0, 2), 0.5)``"""
        return self.eval(p) / self.lipschitz

    def ray_interval(self, o: mi.Point3f,
                     d: mi.Vector3f) -> tuple[mi.Float, mi.Float] | None:
        """(t_in, t_out) with o + t·d inside the solid exactly for t_in <= t <
        t_out, in closed form, for convex primitives that have one (the
        leaves of ray-CSG tracing); None where there is none, and the tracer
        then sphere-traces the node. ``o``, ``d``: the ray's origin and
        direction (``d`` need not be unit length).

        Example: ``mi_sdf.sphere().ray_interval(mi.Point3f(0, 0, -3), mi.Vector3f(0, 0, 1))``"""
        return None

    def crease(self, p: mi.Point3f) -> tuple[mi.Float, mi.Vector3f, mi.Vector3f]:
        """The nearest crease that a set operation below this node makes at
        the surface point ``p``: (margin, gradient of the competing operand,
        gradient of the margin); an infinite margin where there is none (see
        :meth:`mi_sdf.core.operations._Combine.crease`). Creases inside warps,
        blends and offsets are not reported.

        Example: ``(mi_sdf.box() - mi_sdf.sphere(radius=1.2)).crease(mi.Point3f(1, 0.6, 0.6))``"""
        return mi.Float(dr.inf), mi.Vector3f(0.0), mi.Vector3f(0.0)

    def grad(self, p: mi.Point3f) -> mi.Vector3f:
        """Gradient of :meth:`eval` at ``p`` (analytic, NaN-free); zero only
        where the field is singular.

        Example: ``mi_sdf.sphere().grad(mi.Point3f(0, 0, 2))``"""
        return self.eval_grad(mi.Point3f(p))[1]

    def normal(self, p: mi.Point3f,
               fallback: Sequence[float] = (0.0, 0.0, 1.0)) -> mi.Vector3f:
        """Unit outward normal at ``p``: the normalised gradient, or
        ``fallback`` (default (0, 0, 1)) where the gradient vanishes.

        Example: ``mi_sdf.box().normal(mi.Point3f(2, 0, 0))``"""
        return normalize_or(self.grad(p), mi.Vector3f(fallback))

    def tex_frame(self, p: mi.Point3f) -> tuple[mi.Point2f, mi.Vector3f, mi.Vector3f]:
        """Texture coordinates and tangents at the surface point ``p``:
        (uv as ``mi.Point2f``, dp_du, dp_dv as ``mi.Vector3f``), in the
        conventions of Mitsuba's own shapes where it has this one (see
        :mod:`mi_sdf.core.texcoords`). Set operations answer with the operand
        whose surface ``p`` lies on (the one that gives their value);
        nodes without a parameterisation of their own, with the cube
        mapping of their bounding box (the face of the dominant normal axis).

        Example: ``uv, dp_du, dp_dv = mi_sdf.sphere().tex_frame(mi.Point3f(1, 0, 0))``"""
        from mi_sdf.core import texcoords
        centre, half = self._tex_box()
        return texcoords.cube(p - centre, half, self.grad(p))

    def _tex_box(self):
        """The cube of :meth:`tex_frame`'s fallback mapping (kernel inputs)."""
        from mi_sdf.core import texcoords

        def make():
            centre, half = texcoords.mapping_box(self.bbox())
            return opaque(centre, mi.Vector3f), opaque(half, mi.Vector3f)
        return self.derived("tex_box", make)

    def bbox(self, dilation: float = 0.0) -> mi.ScalarBoundingBox3f:
        """Conservative ``mi.ScalarBoundingBox3f`` of the solid {f <= dilation}
        (infinite where unbounded). Dilation lets offsets and smooth blends
        bound their children without assuming the children are exact.
        ``dilation`` defaults to 0 (the solid itself).

        Example: ``mi_sdf.sphere().bbox()``"""
        raise NotImplementedError

    def is_bounded(self) -> bool:
        """Is the bounding box finite (can the tree be traced)? No parameters.

        Example: ``mi_sdf.plane().is_bounded()`` is False"""
        return is_finite_box(self.bbox())

    def to_mesh(self, resolution: int | None = None, max_error: float | None = None,
                method: str = "dual_contouring", name: str = "sdf",
                creases: bool = True) -> mi.Mesh:
        """The surface as a closed, outward-oriented, indexed ``mi.Mesh`` with
        vertex normals from the analytic gradient (:mod:`mi_sdf.core.meshing`).

        Give one of ``resolution`` (cells along the longest side of the
        bounds, an integer from 4 to 4096) or ``max_error`` (a distance: an
        adaptive mesh, fine where the surface bends and coarse where it is
        flat, with |f| at most this at every vertex and face centre).
        ``method``: "dual_contouring" (default; keeps CSG edges
        and corners sharp) or "marching_cubes" (scikit-image, the
        reference). ``name``: the mesh's name. ``creases``: split the
        vertices on CSG edges, one copy per side with that side's normal, so
        that shading stays sharp there (closed by position; False: one
        vertex, one gradient each). Raises ValueError for a bad
        resolution or an unbounded tree.

        Example: ``(mi_sdf.box() - mi_sdf.sphere(radius=1.2)).to_mesh(resolution=32)``"""
        from mi_sdf.core.meshing import to_mesh
        return to_mesh(self, resolution, max_error, method, name, creases)

    # ---------------------------------------------------------- tree building
    def __or__(self, other: Node) -> Node:
        """``a | other``: :func:`mi_sdf.union` (a bound, exact outside for
        exact operands; Lipschitz bound the larger of the two).

        Example: ``mi_sdf.sphere() | mi_sdf.box().translate((1, 0, 0))``"""
        from mi_sdf.core.operations import union
        return union(self, other)

    def __and__(self, other: Node) -> Node:
        """``a & other``: :func:`mi_sdf.intersection` (a bound; Lipschitz
        bound the larger of the two).

        Example: ``mi_sdf.sphere() & mi_sdf.box(half_extents=(0.8,) * 3)``"""
        from mi_sdf.core.operations import intersection
        return intersection(self, other)

    def __sub__(self, other: Node) -> Node:
        """``a - other``: :func:`mi_sdf.difference` (a bound; Lipschitz bound
        the larger of the two).

        Example: ``mi_sdf.box() - mi_sdf.sphere(radius=1.2)``"""
        from mi_sdf.core.operations import difference
        return difference(self, other)

    def __neg__(self) -> Node:
        """``-a``: :func:`mi_sdf.complement`, everything outside (exact where
        ``a`` is, same Lipschitz bound; unbounded). No parameters.

        Example: ``mi_sdf.box() & -mi_sdf.sphere(radius=1.2)``"""
        from mi_sdf.core.operations import complement
        return complement(self)

    def translate(self, offset: Sequence[float] | mi.Vector3f) -> Node:
        """This node moved by ``offset`` (3 numbers): :func:`mi_sdf.translate`,
        exact where the node is, same Lipschitz bound.

        Example: ``mi_sdf.sphere().translate((1, 0, 0))``"""
        from mi_sdf.core.transforms import translate
        return translate(self, offset)

    def rotate(self, axis: Sequence[float], angle: float | mi.Float) -> Node:
        """This node rotated by ``angle`` degrees around ``axis`` (3 numbers)
        through the origin: :func:`mi_sdf.rotate`, exact where the node is,
        same Lipschitz bound.

        Example: ``mi_sdf.box().rotate(axis=(0, 1, 0), angle=30)``"""
        from mi_sdf.core.transforms import rotate
        return rotate(self, axis, angle)

    def scale(self, factor: float | Sequence[float] | mi.Float | mi.Vector3f) -> Node:
        """This node scaled about the origin by ``factor`` (a number: exact
        where the node is; 3 numbers: a bound): :func:`mi_sdf.scale`, same
        Lipschitz bound.

        Example: ``mi_sdf.sphere().scale(2.0)``"""
        from mi_sdf.core.transforms import scale
        return scale(self, factor)

    def transform(self, to_world: mi.ScalarTransform4f | mi.Transform4f
                  | Sequence[Sequence[float]]) -> Node:
        """This node placed by the affine 4x4 ``to_world``:
        :func:`mi_sdf.transform` (exact for similarities of an exact node,
        a bound otherwise; same Lipschitz bound).

        Example: ``mi_sdf.box().transform(mi.ScalarTransform4f().translate([0, 1, 0]))``"""
        from mi_sdf.core.transforms import transform
        return transform(self, to_world)

    def offset(self, radius: float | mi.Float) -> Node:
        """f - ``radius``: :func:`mi_sdf.offset` (dilate for radius > 0, erode
        for radius < 0; a bound, same Lipschitz bound).

        Example: ``mi_sdf.box().offset(0.1)``"""
        from mi_sdf.core.operations import offset
        return offset(self, radius)

    def shell(self, thickness: float | mi.Float) -> Node:
        """|f| - ``thickness``: :func:`mi_sdf.shell`, a hollow layer (a bound,
        same Lipschitz bound).

        Example: ``mi_sdf.sphere().shell(0.05)``"""
        from mi_sdf.core.operations import shell
        return shell(self, thickness)

    # ----------------------------------------------------------- description
    def named(self, name: str) -> Node:
        """Give this node the id ``name`` (a string without '.'; ``root``
        and ``child_N`` are positions) and return it. In an ``sdf`` shape
        its parameters are then the ``mi.traverse`` keys ``<shape
        id>.<name>.<param>``, its unnamed descendants' ``<name>.0.<param>``,
        ...; :meth:`to_dict` writes it under the key ``name``, which the
        scene loader reads back as its id. Ids are unique within a shape.

        Example: ``[p for p, _ in (mi_sdf.sphere().named("core") | mi_sdf.box()).walk("root")] == ["root", "core", "root.1"]`` is True"""
        self.name = validate.node_id(self.TYPE, name)
        return self

    def walk(self, prefix: str = "") -> Iterator[tuple[str, Node]]:
        """Yield (path, node) for this node and all descendants; paths are
        the dotted names used in ``mi.traverse`` (``root``, ``root.0``...),
        under ``prefix`` (default "": this node's own path is ""). A named
        descendant's path is its name (:meth:`named`), and its unnamed
        descendants' paths continue from it.

        Example: ``[path for path, _ in (mi_sdf.sphere() | mi_sdf.box()).walk("root")]``"""
        yield prefix, self
        for i, c in enumerate(self.children):
            yield from c.walk(self._child_path(prefix, i, c))

    def _child_path(self, prefix, i, child):
        """The path of child ``i`` of a node at ``prefix`` (see :meth:`walk`)."""
        if child.name is not None:
            return child.name
        return f"{prefix}.{i}" if prefix else str(i)

    def structure(self) -> Hashable:
        """What this subtree's kernel code depends on besides its kernel
        values (hashable): the node types and the host decisions that
        choose code paths (:meth:`_structure`). Frozen renders re-trace
        when it changes (:mod:`mi_sdf.apps.frozen`); no parameters."""
        return (type(self).__name__, self._structure(),
                tuple(c.structure() for c in self.children))

    def _structure(self):
        """Host decisions of this node that choose its code (none here)."""
        return None

    def to_node_dict(self) -> dict[str, Any]:
        """This subtree in Mitsuba's dict scene format (``{"type": "sdf_…",
        parameters, "child_0": …}``); no parameters.

        Example: ``mi_sdf.sphere(radius=0.5).to_node_dict()``"""
        d = {"type": f"sdf_{self.TYPE}"}
        for name, value in self.p.items():
            d[name] = values.kind_of(self.PARAMS[name][0]).scene(value)
        for i, c in enumerate(self.children):
            key = c._dict_key(f"child_{i}")
            if key in d:  # (it would overwrite what is there)
                raise ValueError(f"{self.TYPE}(): the id '{key}' of child {i} is a key of "
                                 f"its parent's already; ids are unique within a shape")
            d[key] = c.to_node_dict()
        return d

    def _dict_key(self, position: str) -> str:
        """The key this node is written under in a dict scene: its name,
        else ``position`` (``root``, ``child_N``)."""
        return position if self.name is None else self.name

    def to_dict(self, **shape_params: Any) -> dict[str, Any]:
        """Dict for a ``type: sdf`` shape holding this tree (under the key
        ``root``, or the tree's name); extra keyword arguments
        ``shape_params`` (``to_world``, ``eps``, ``max_iter``, ``method``,
        ``bsdf``...) are added.

        Example: ``mi.load_dict(mi_sdf.sphere().to_dict(bsdf={"type": "diffuse"}))``"""
        return {"type": "sdf", self._dict_key("root"): self.to_node_dict(), **shape_params}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.p.items())
        kids = ", ".join(repr(c) for c in self.children)
        inner = ", ".join(x for x in (kids, args) if x)
        return f"{self.TYPE}({inner})"


_STAMPS = itertools.count(1)


class _Changes:
    """The number of the latest parameter change anywhere, drawn after the
    changed node's stamp is in place: a subtree's stamp cached under it is
    valid while it stays the latest."""
    latest = 0

    @classmethod
    def note(cls):
        cls.latest = next(_STAMPS)



def _has_gradient(value):
    """Is gradient tracking enabled on ``value``, whether or not it is
    suspended where this is asked?"""
    with dr.resume_grad():
        return dr.grad_enabled(value)


def in_symbolic_code():
    """Inside a symbolic loop, call or conditional, where no variable can be
    evaluated (so none can be made opaque)."""
    return dr.flag(dr.JitFlag.SymbolicScope)


def opaque(x, cls=None):
    """A host-derived value as a kernel input, not a literal, so that a new
    value reuses the compiled kernel. (Inside symbolic code it can only be a
    literal: :meth:`Node.prepare` makes the values before kernels are traced.)"""
    cls = cls or mi.Float
    value = cls(*x) if isinstance(x, (tuple, list)) else cls(x)
    if not in_symbolic_code():
        dr.make_opaque(value)
    return value


def scalar_bbox(lo, hi):
    return mi.ScalarBoundingBox3f(mi.ScalarPoint3f(*lo), mi.ScalarPoint3f(*hi))


INF = float("inf")


def is_finite_box(b):
    return all(math.isfinite(b.min[i]) and math.isfinite(b.max[i]) for i in range(3))


def infinite_bbox():
    return scalar_bbox((-INF,) * 3, (INF,) * 3)
