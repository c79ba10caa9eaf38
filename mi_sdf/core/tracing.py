"""Sphere tracing of an SDF node, vectorised with ``dr.while_loop``.

The reference method is Hart's algorithm as the paper's Figure 1 states it::

    t := 0; i := 0
    while i < i_max and f(p + t·v) > eps:  t := t + f(p + t·v);  i := i + 1

with three additions that rendering needs: the march is clipped to the ray's
[0, maxt] and to the node's bounding box; the step is f / L so that bounds
with Lipschitz constant L > 1 never overstep; and a ray whose start lies
inside the solid (f < 0) marches on -f and so finds where it leaves.

Options beyond Hart: over-relaxation (``method="relaxed"``), local bounds
(``method="local"``), ray-CSG (``method="csg"``, :mod:`mi_sdf.core.raycsg`: set
operations decided on the ray, closed-form convex leaves, each other subtree
marched on its own bound), a relative threshold eps·t (``relative=True``, a
cone matched to a pixel footprint of angle eps), and a final refinement
(``refine=True``) that brackets the sign change just past the converged point
and narrows it by bisection/secant, so the hit error is no longer bounded
below by eps.

The defaults (:data:`DEFAULTS`) are the ``sdf`` shape's: ``method="auto"``,
``max_iter=1024`` and eps = :data:`DEFAULT_RELATIVE_EPS` x the diagonal of the
tree's bounding box. :func:`trace` runs as steps whose state is passed
explicitly: settings, method choice, the ray centred on the bounds,
normalised and clipped to them (``_RayState``; a closed-form primitive's
ray is normalised only: its exact interval needs neither), the tolerance,
the march (which returns the sign it marched on), the refinement and the
result.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_sdf.core import raycsg
from mi_sdf.core.node import Node, is_finite_box, opaque
from mi_sdf.core.raybox import ray_box

#: Tracing strategies: ``hart`` is the paper's Figure 1; ``relaxed`` is
#: over-relaxed sphere tracing with a safe fallback (Keinert et al. 2014);
#: ``local`` steps by local distance bounds (Node.step: Lipschitz bounds of a
#: ball around the point instead of global ones), in the spirit of segment
#: tracing (Galin et al. 2020); ``csg`` decides set operations on the ray
#: (closed-form intervals of convex primitives, each other subtree traced on
#: its own bound; see :mod:`mi_sdf.core.raycsg`).
METHODS = ("hart", "relaxed", "local", "csg")

#: ``local``: the ball for the next step is this many times the last step.
LOCAL_GROWTH = 2.0

#: Over-relaxation factor of ``relaxed`` (Keinert et al. recommend 1.2-1.8).
DEFAULT_OMEGA = 1.6

#: Refinement: bracket-search probes, then bisection/secant iterations.
REFINE_PROBES = 4
REFINE_STEPS = 8

#: 8 float32 ulps, relative: the finest resolvable distance at a coordinate.
FLOAT_REL_EPS = 8 * 2.0 ** -24

#: Default eps as a fraction of the bounding-box diagonal: the cheapest
#: setting of Hart's method whose 99th-percentile hit error stays below 1e-4
#: of the size on every scene of benchmarks/accuracy_vs_time.py (grazing
#: hits, whose error is eps / cos, set the 99th percentile).
DEFAULT_RELATIVE_EPS = 4e-6

#: The tracer settings and their defaults: the one source for :func:`trace`
#: and the ``sdf`` shape (its scene parameters of the same names). ``eps``
#: None is :func:`default_eps` of the traced tree.
DEFAULTS = {"eps": None, "max_iter": 1024, "method": "auto", "omega": DEFAULT_OMEGA,
            "relative": False, "refine": False}


class TraceResult:
    """Per-ray result of :func:`trace` (every field a Dr.Jit array, one
    entry per ray, except ``method`` and ``eps``).

    Attributes:
        t: hit distance along the ray, in units of its direction's length;
            ``inf`` where ``hit`` is False.
        hit: the march converged (|f| <= eps) at t <= maxt.
        iterations: distance evaluations spent (for ``csg``, a float: the
            work in evaluations of the whole tree, see
            :func:`mi_sdf.core.raycsg.first_hit`).
        exhausted: the ray used all ``max_iter`` evaluations without
            converging or leaving the bounds; it is reported as a miss, never
            as a hit at the last position.
        inside: the ray started inside the solid, so ``t`` is where it leaves.
        residual: |f| / L at the last point.
        t_last: the last point the march reached, hit or not (for analysis).
        method: the strategy that traced (``auto`` resolved, e.g. ``csg``).
        eps: the convergence threshold used (the default resolved).

    Example: ``r = mi_sdf.trace(mi_sdf.sphere(), mi.Ray3f(mi.Point3f(0, 0, -3),
    mi.Vector3f(0, 0, 1))); r.t, r.hit, r.iterations, r.method``
    """

    t: mi.Float
    hit: mi.Bool
    iterations: mi.UInt32 | mi.Float
    exhausted: mi.Bool
    inside: mi.Bool
    residual: mi.Float
    t_last: mi.Float
    method: str | None
    eps: float | mi.Float | None

    def __init__(self, t: mi.Float, hit: mi.Bool, iterations: mi.UInt32 | mi.Float,
                 exhausted: mi.Bool, inside: mi.Bool, residual: mi.Float, t_last: mi.Float,
                 method: str | None = None, eps: float | mi.Float | None = None) -> None:
        self.t, self.hit, self.iterations = t, hit, iterations
        self.exhausted, self.inside, self.residual = exhausted, inside, residual
        self.t_last, self.method, self.eps = t_last, method, eps

    def __repr__(self) -> str:
        return (f"TraceResult(t={self.t}, hit={self.hit}, iterations={self.iterations}, "
                f"exhausted={self.exhausted}, method={self.method!r})")


def choose_method(node):
    """The strategy the accuracy-versus-time benchmark finds cheapest for a
    tree of this kind, and why (``method="auto"``)."""
    from mi_sdf.core.operations import Difference, Intersection, Union
    from mi_sdf.core.transforms import WARPS
    if raycsg.decomposes(node):
        if closed_form_primitive(node):
            return "csg", "a closed-form primitive: its hit is solved on the ray, no march"
        return "csg", ("set operations and closed-form primitives decided on the ray: "
                       "5-6.5x fewer evaluations than hart on the benchmark's CSG scenes, "
                       "exact hits on closed-form leaves")
    if any(isinstance(n, WARPS) for _, n in node.walk()):
        return "local", ("a twist/bend bound is loose away from its axis; local bounds step "
                         "farther (7-27 % fewer evaluations)")
    return "hart", "nothing for another strategy to exploit (no set operation or warp on top)"


def closed_form_primitive(node):
    """Whether ``node`` is one closed-form primitive under transforms: ray-CSG
    solves its hit exactly, with no loop, inside its bounds, so the tracer
    neither moves the ray to their centre nor clips it to them
    (:class:`_PrimitiveFrame`). (Trees with set operations keep the clip:
    it ends their loops at the bounds' exit.)"""
    from mi_sdf.core.operations import Difference, Intersection, Union
    return raycsg.decomposes(node) and not any(
        isinstance(n, (Union, Intersection, Difference)) for _, n in node.walk())


def check_settings(func, eps, max_iter, method, omega=DEFAULT_OMEGA):
    """Validate tracer settings; raise ValueError naming the parameter."""
    from mi_sdf.core import validate
    eps = validate.positive(func, "eps", eps)
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
        raise ValueError(f"{func}(): parameter 'max_iter' must be an integer >= 1, "
                         f"got {max_iter!r}")
    if method not in METHODS + ("auto",):
        raise ValueError(f"{func}(): parameter 'method' must be one of {METHODS + ('auto',)}, "
                         f"got {method!r}")
    omega = validate.real(func, "omega", omega)
    if not 1.0 <= omega < 2.0:
        raise ValueError(f"{func}(): parameter 'omega' must be in [1, 2), got {omega}")
    return eps, max_iter, method


def bounded_box(node, func="trace"):
    """The node's (scalar) bounding box; refuses unbounded trees (a
    half-space alone, a complement) with a clear error."""
    b = node.bbox()
    if not is_finite_box(b):
        corners = " to ".join("[" + ", ".join(f"{float(x):g}" for x in c) + "]"
                              for c in (b.min, b.max))
        raise ValueError(f"{func}(): the SDF tree {node.TYPE!r} is unbounded (bounding box "
                         f"{corners}); intersect infinite primitives with a bounded shape")
    return b


def bbox_diagonal(b):
    """Length of the diagonal of a (finite) bounding box: the size of a part,
    the unit of the default eps."""
    return float(np.linalg.norm(np.array(b.max) - np.array(b.min)))


def default_eps(node, func="trace"):
    """The default convergence threshold for tracing ``node`` (of :func:`trace`
    and of the ``sdf`` shape): :data:`DEFAULT_RELATIVE_EPS` x the diagonal of
    its bounding box, so that hits are rendering-grade at any scale."""
    return DEFAULT_RELATIVE_EPS * bbox_diagonal(bounded_box(node, func))


def trace(node: Node, ray: mi.Ray3f, eps: float | mi.Float | None = DEFAULTS["eps"],
          max_iter: int = DEFAULTS["max_iter"], method: str = DEFAULTS["method"],
          relative: bool = DEFAULTS["relative"], refine: bool = DEFAULTS["refine"],
          omega: float = DEFAULTS["omega"], two_sided: bool = True,
          active: bool | mi.Bool = True) -> TraceResult:
    """Sphere-trace ``node`` along ``ray`` and return a :class:`TraceResult`.

    The defaults are those of the ``sdf`` shape (:data:`DEFAULTS`), so a
    script sees the hits a render sees.

    Parameters:
        node: the SDF tree (a :class:`~mi_sdf.core.node.Node`); it must be bounded.
        ray: ``mi.Ray3f``, one ray per lane. A non-unit direction is
            normalised and ``t`` is reported in units of its length; a zero
            direction is a miss. Hits lie in [0, ``ray.maxt``].
        eps: convergence threshold on f / L, in world units (default None:
            :data:`DEFAULT_RELATIVE_EPS` x the diagonal of the node's
            bounding box, :func:`default_eps`, rendering-grade at any scale).
            Never below what float32 resolves at the ray's coordinates. A
            Dr.Jit ``Float`` is taken as a kernel input, unchecked.
        max_iter: distance evaluations per ray before the ray is reported
            ``exhausted`` (default 1024).
        method: ``hart``, ``relaxed``, ``local``, ``csg`` (:data:`METHODS`)
            or ``auto`` (default): the strategy :func:`choose_method` picks
            for this tree, as the shape does.
        relative: threshold eps·t instead of eps, a cone of half-angle eps
            (default False).
        refine: bracket the sign change after convergence and narrow it by
            regula falsi, below eps (default False).
        omega: over-relaxation factor of ``relaxed``, in [1, 2) (default 1.6).
        two_sided: also trace rays that start inside the solid, to where they
            leave it (default True). False is for shapes no ray can enter: a
            ray starting inside then reports a hit at its start.
        active: mask of the lanes to trace (default True).

    Example: ``mi_sdf.trace(mi_sdf.sphere(), mi.Ray3f(mi.Point3f(0, 0, -3),
    mi.Vector3f(0, 0, 1))).t`` is [2].
    """
    settings = _settings(node, eps, max_iter, method, relative, refine, omega, two_sided)
    frame = prepare(node)
    method = _method(node, frame, settings.method)
    closed = method == "csg" and closed_form_primitive(frame.local)
    if closed:
        frame = _PrimitiveFrame(node, frame)
    state = _RayState(frame, ray, active, clip=not closed)
    tolerance = _tolerance(settings, state.scale)
    march = _march_csg if method == "csg" else _march_spheres
    marched = march(frame, state, settings, method, tolerance)
    if settings.refine:
        marched = _refined(marched, frame, state, tolerance)
    return _result(marched, state, method, settings.eps)


# The steps of trace(), each with its inputs and outputs explicit.

class _Settings:
    """Validated tracer settings, defaults resolved (eps a number)."""

    def __init__(self, eps, max_iter, method, relative, refine, omega, two_sided):
        self.eps, self.max_iter, self.method = eps, max_iter, method
        self.relative, self.refine, self.omega = relative, refine, omega
        self.two_sided = two_sided


def _settings(node, eps, max_iter, method, relative, refine, omega, two_sided):
    """Settings: the default eps from the node's size, then validation
    (errors name ``trace()`` and the parameter). An eps given as a Dr.Jit
    value is a kernel input (one kernel for shapes that differ only in
    their eps, :mod:`mi_sdf.plugins.scene.groups`), validated by its maker."""
    if eps is None:
        eps = default_eps(node)
    kernel_eps = eps if dr.is_jit_v(eps) else None
    eps, max_iter, method = check_settings("trace", 1.0 if kernel_eps is not None else eps,
                                           max_iter, method, omega)
    return _Settings(eps if kernel_eps is None else kernel_eps, max_iter, method, relative,
                     refine, omega, two_sided)


def _method(node, frame, method):
    """Method choice: ``auto`` as :func:`choose_method` decides; ``csg`` on
    a tree with nothing to decide on the ray is Hart's march."""
    if method == "auto":
        method = choose_method(node)[0]
    if method == "csg" and not raycsg.decomposes(frame.local):
        method = "hart"
    return method


class _RayState:
    """The ray in the node's centred frame, clipped to its bounds.

    Centring: ``o`` is the origin relative to the centre of the node's bounds
    (:class:`_Frame`; a :class:`_PrimitiveFrame` has none). Direction
    normalisation: ``d`` is the unit direction, ``scale_t`` the given
    direction's length (1 for a zero direction, which is inactive), so t in the
    unit direction is ``scale_t`` times t in the given one. [``t_start``,
    ``t_end``]: the part of [0, maxt] inside the bounds; ``active``: the lanes
    with a non-empty part (``t_start`` is 0 elsewhere). ``scale``: the largest
    coordinate of ``o``, the scale of float32 resolution along the ray. Without
    ``clip`` (a closed-form primitive, whose hit lies inside its bounds), [``t_start``, ``t_end``] is [0, maxt]. ``t_miss``: the farthest a
    miss ends (its residual is evaluated there, at a finite point): the bounds'
    exit, or without ``clip`` the start. ``counted``: the lanes whose ray
    meets the bounds within [0, maxt], whose work the result reports."""

    def __init__(self, frame, ray, active, clip=True):
        length = dr.norm(ray.d)
        valid_dir = length > 0
        self.scale_t = dr.select(valid_dir, length, 1.0)
        self.o = ray.o if frame.centre is None else ray.o - frame.centre
        self.d = ray.d / self.scale_t
        maxt = ray.maxt * self.scale_t
        in_box, t0, t1 = ray_box(frame.box, self.o, self.d)
        t_start = dr.maximum(t0, 0.0)
        self.counted = mi.Bool(active) & valid_dir & in_box & (t_start <= dr.minimum(t1, maxt))
        if clip:
            self.t_end = dr.minimum(t1, maxt)
            self.active = self.counted
            self.t_start = dr.select(self.active, t_start, 0.0)
            self.t_miss = self.t_end
        else:
            self.t_start = self.t_miss = mi.Float(0.0)
            # (Finite: a miss is t = inf, which must not pass t <= t_end.)
            self.t_end = dr.minimum(maxt, dr.largest(mi.Float))
            self.active = mi.Bool(active) & valid_dir & (maxt >= 0)
        self.scale = dr.max(dr.abs(self.o))

    def at(self, t):
        return self.o + self.d * t


def _tolerance(settings, scale):
    """Tolerance: the convergence threshold at distance t, eps or eps·t,
    never below what float32 resolves at the coordinates (far-away
    objects would otherwise exhaust max_iter instead of converging)."""
    eps, relative = settings.eps, settings.relative

    def tolerance(t):
        return dr.maximum(eps * t if relative else eps, FLOAT_REL_EPS * (scale + t))
    return tolerance


def _field(frame, state, sign):
    """f / L along the ray, times ``sign`` (-1 on lanes that march out of a
    solid they start in, +1 elsewhere)."""
    local, inv_l = frame.local, frame.inv_l

    def field(t):
        return sign * local.eval(state.at(t)) * inv_l
    return field


class _Marched:
    """What a march leaves: the last point ``t`` and f there (signed by
    ``sign``), evaluations ``i``, and per lane whether it hit, used up
    max_iter, or started inside."""

    def __init__(self, t, f, i, hit, exhausted, inside, sign):
        self.t, self.f, self.i = t, f, i
        self.hit, self.exhausted, self.inside, self.sign = hit, exhausted, inside, sign


def _label(method, settings):
    return f"sphere_trace_{method}" + ("_two_sided" if settings.two_sided else "")


def _march_csg(frame, state, settings, method, tolerance):
    """March: ray-CSG (:func:`mi_sdf.core.raycsg.first_hit`)."""
    t, hit, exhausted, inside, i = raycsg.first_hit(
        frame.local, state.o, state.d, state.t_start, state.t_end, state.active, tolerance,
        settings.max_iter, settings.two_sided, {"hart": _hart, "local": _local_bounds})
    i = dr.select(state.counted, i, 0.0)
    sign = dr.select(inside, -1.0, 1.0)
    # Misses end no farther than ``state.t_miss`` (rays that never entered
    # the bounds: at their start), so the residual is evaluated at a finite point.
    t = dr.select(hit, t, dr.select(state.active, dr.minimum(t, state.t_miss), state.t_start))
    f = _field(frame, state, sign)(t)
    return _Marched(t, f, i, hit, exhausted, inside, sign)


def _march_spheres(frame, state, settings, method, tolerance):
    """March: sphere tracing by ``hart``, ``relaxed`` or ``local`` steps,
    on -f for rays that start inside the solid (``two_sided``)."""
    f_start = frame.local.eval(state.at(state.t_start)) * frame.inv_l
    if settings.two_sided:
        inside = state.active & (f_start < 0)
        sign = dr.select(inside, -1.0, 1.0)
    else:
        inside, sign = mi.Bool(False), 1.0
    start = (state.t_start, sign * f_start, mi.UInt32(dr.select(state.active, 1, 0)),
             mi.Bool(state.active))
    label = _label(method, settings)
    if method == "local":
        def local_step(t, radius):
            return sign * frame.local.step(state.at(t), radius)
        t, f, i, marching = _local_bounds(local_step, tolerance, state.t_end, settings.max_iter,
                                          start, label)
    else:
        march = _hart if method == "hart" or settings.omega == 1.0 else _relaxed
        t, f, i, marching = march(_field(frame, state, sign), tolerance, state.t_end,
                                  settings.max_iter, start, settings.omega, label)
    hit = marching & (f <= tolerance(t))
    exhausted = marching & ~hit
    return _Marched(t, f, i, hit, exhausted, inside, sign)


def _refined(marched, frame, state, tolerance):
    """Refinement: :func:`_refine` on the marched hits, same sign."""
    t, f, i = _refine(_field(frame, state, marched.sign), tolerance, marched.t, marched.f,
                      marched.i, marched.hit, state.t_end,
                      FLOAT_REL_EPS * (state.scale + marched.t))
    return _Marched(t, f, i, marched.hit, marched.exhausted, marched.inside, marched.sign)


def _result(marched, state, method, eps):
    """Result: t back in units of the given direction, inf on a miss."""
    t = marched.t / state.scale_t
    return TraceResult(t=dr.select(marched.hit, t, math.inf), hit=marched.hit,
                       iterations=marched.i, exhausted=marched.exhausted,
                       inside=marched.inside, residual=dr.abs(marched.f), t_last=t,
                       method=method, eps=eps)


class _Frame:
    """The constants of tracing one node, as kernel inputs: the centre of its
    bounds, the bounds around it, 1/L and the node re-centred there.

    Marching runs in coordinates centred on the node's bounds: a transform
    placing the object far from the origin folds the shift into its own
    (double precision) translation, so float32 resolves the object at its
    own scale rather than at the scale of its distance from the origin."""

    def __init__(self, node):
        b = bounded_box(node)
        # A float32 centre: the shift kernels subtract (ray origins) and the
        # one folded into the node (double) are then the same number.
        centre = [float(np.float32(0.5 * (b.min[i] + b.max[i]))) for i in range(3)]
        self.centre = opaque(centre, mi.Vector3f)
        self.box = mi.BoundingBox3f(
            opaque([b.min[i] - centre[i] for i in range(3)], mi.Point3f),
            opaque([b.max[i] - centre[i] for i in range(3)], mi.Point3f))
        #: The bounds where the node is (for :class:`_PrimitiveFrame`).
        self.placed_box = mi.BoundingBox3f(opaque(list(b.min), mi.Point3f),
                                           opaque(list(b.max), mi.Point3f))
        self.inv_l = node.inv_lipschitz()
        self.local = node.translate([-c for c in centre]) if any(centre) else node
        self.local.prepare()
        self.centre_host = centre

    def band_box(self, node, band):
        """The bounds of {f <= band} in the centred frame (kernel inputs)."""
        def make():
            b, c = node.bbox(band), self.centre_host
            return mi.BoundingBox3f(opaque([b.min[i] - c[i] for i in range(3)], mi.Point3f),
                                    opaque([b.max[i] - c[i] for i in range(3)], mi.Point3f))
        return node.derived(("band_box", band), make)


class _PrimitiveFrame:
    """The frame of a closed-form primitive (:func:`closed_form_primitive`):
    the node itself, not moved to the centre of its bounds, whose ray
    interval takes its roots about the ray's closest approach to the
    primitive (:mod:`mi_sdf.core.intervals`), so float32 resolves it at
    its own scale without a shift of the ray; ``inv_l`` as the centred
    frame's (``frame``); ``box``: its bounds, where it is (the ray is not
    clipped to them: they only tell which rays count as traced)."""

    centre = None

    def __init__(self, node, frame):
        self.local, self.inv_l, self.box = node, frame.inv_l, frame.placed_box


def prepare(node):
    """Make every kernel constant of tracing ``node`` (its parameters, what
    its nodes derive from them, the frame above) now, outside any kernel, so
    that kernels take them as inputs; returns the frame."""
    node.prepare()
    return node.derived("trace_frame", lambda: _Frame(node))


#: Golden-section steps that narrow a ray's closest approach to a surface.
APPROACH_REFINE_STEPS = 12
#: Smallest step of the closest-approach march, in band widths: small enough
#: to see f rise between a crease and a surface hit just behind it (for its
#: first APPROACH_PATIENCE steps; it then grows, up to one band).
APPROACH_MIN_STEP = 1.0 / 32.0
#: Local minima of the iterates up to this many band widths are narrowed down.
APPROACH_CANDIDATE = 3.0
#: After this many steps the smallest step doubles every
#: APPROACH_DOUBLING_STEPS steps, up to one band (see :func:`closest_approach`).
APPROACH_PATIENCE = 32
APPROACH_DOUBLING_STEPS = 8


def prepare_approach(node, band):
    """The bounds that :func:`closest_approach` clips rays to (kernel
    inputs, made now: see :func:`prepare`): those of {f <= 4 band}, so that
    a ray entering them from outside starts above every candidate minimum
    and a minimum is never its first iterate."""
    return prepare(node).band_box(node, 4.0 * band)


def closest_approach(node, ray, band, active=True, max_iter=256):
    """Where ``ray`` (unit direction, [0, maxt]) passes a surface of ``node``
    closer than ``band`` without reaching it: the first local minimum of
    f / L along the ray below ``band``, before any point where f <= 0.

    Returns (found, t): ``t`` is the minimum's distance along the ray (0
    where none is found). These are the rays next to a silhouette, outside
    it (differentiable rendering's boundary band). The march
    (:func:`_approach_march`) steps by f / L, never by less than
    APPROACH_MIN_STEP band widths; a step that reaches the solid ends the
    search. Callers clip ``ray`` to its first hit, so that the two
    shortcuts below, approximations for speed, cannot carry the search
    through the solid:

    - A ray that starts within the smallest step of the surface (or inside
      it) starts its search one band along (:func:`_approach_ray`): bounce
      and shadow rays spawned at a hit of this SDF, also rays leaving a mesh
      or another SDF that touches it, and camera rays starting that close.
      Stepping out of f = 0 would spend steps where no minimum is to be
      found. The moved start is not a minimum either, so a minimum within
      about a band of the start is not found: near contacts and thin gaps
      narrower than a band, where the band is biased anyway (README,
      "Known limits").
    - After APPROACH_PATIENCE steps the smallest step doubles every
      APPROACH_DOUBLING_STEPS, up to one band: a ray crawling along a
      surface (leaving a wall at a grazing angle) would otherwise step by a
      thirty-second of a band for up to max_iter steps, and every ray in its
      SIMD packet would wait for it."""
    frame = prepare(node)
    field, t_start, t_stop, active = _approach_ray(node, frame, ray, band, active)
    found, t_min = _approach_march(field, t_start, t_stop, active, band, max_iter)
    # (A narrowing bracket may reach past the ray's end.)
    found &= active & (t_min <= t_stop)
    return found, dr.select(found, t_min, 0.0)


def _approach_ray(node, frame, ray, band, active):
    """The ray of :func:`closest_approach` in the frame's centred
    coordinates: (f / L along it, where its search starts, where it stops,
    the lanes to search). It is clipped to :func:`prepare_approach`'s
    bounds; a start within the smallest step of the surface, or inside the
    solid, moves one band along (no further than the stop)."""
    local, inv_l = frame.local, frame.inv_l
    o = ray.o - frame.centre
    d = ray.d
    in_box, t0, t1 = ray_box(prepare_approach(node, band), o, d)
    t_start = dr.maximum(t0, 0.0)
    t_stop = dr.minimum(t1, ray.maxt)
    active = mi.Bool(active) & in_box & (t_start < t_stop)
    t_start = dr.select(active, t_start, 0.0)

    def field(t):
        return local.eval(o + d * t) * inv_l

    leaving = active & (field(t_start) < band * APPROACH_MIN_STEP)
    t_start = dr.select(leaving, dr.minimum(t_start + band, t_stop), t_start)
    return field, t_start, t_stop, active


def _approach_march(field, t_start, t_stop, active, band, max_iter):
    """The search of :func:`closest_approach`: march from ``t_start`` by
    ``field`` (f / L), at least by the smallest step, until a minimum in the
    band is found, f <= 0, ``t_stop`` or ``max_iter``; returns (found, t of
    the minimum).

    A local minimum of the iterates below APPROACH_CANDIDATE bands is
    narrowed down by golden-section search between the iterates around it
    (:func:`_narrow_approach`): next to a crease, where f is V-shaped along
    the ray, the nearest iterate can lie twice as high as the minimum. A
    minimum that is not in the band does not end the search (a ray may pass
    a first rim at two band widths and a second one inside the band)."""
    growth = 2.0 ** (1.0 / APPROACH_DOUBLING_STEPS)

    def narrow(a, b):
        return _narrow_approach(field, a, b)

    def cond(t_lo, t, f, f_lo, found, t_min, step, i, marching):
        return marching & ~found & (i < max_iter)

    def body(t_lo, t, f, f_lo, found, t_min, step, i, marching):
        t_next = t + dr.maximum(f, step)
        step = dr.select(i >= APPROACH_PATIENCE, dr.minimum(step * growth, band), step)
        f_next = field(t_next)
        candidate = (f_lo >= f) & (f_next > f) & (f < APPROACH_CANDIDATE * band) & (f > 0)
        t_min, g = dr.if_stmt((t_lo, t_next), candidate, narrow,
                              lambda a, b: (mi.Float(t), mi.Float(f)), label="narrow")
        found = candidate & (g < band) & (g > 0)
        marching = (f_next > 0) & (t_next <= t_stop)
        return t, t_next, f_next, f, found, t_min, step, i + 1, marching

    # (f_lo starts at -inf: the start itself is never a minimum, so rays
    # leaving a surface they start on are not near a silhouette.)
    state = (t_start, t_start, field(t_start), mi.Float(-dr.inf), mi.Bool(False), t_start,
             dr.full(mi.Float, band * APPROACH_MIN_STEP, dr.width(t_start)), mi.UInt32(0),
             mi.Bool(active))
    _, _, _, _, found, t_min, _, _, _ = dr.while_loop(
        state, cond, body,
        labels=("t_lo", "t", "f", "f_lo", "found", "t_min", "step", "i", "marching"),
        label="closest_approach")
    return found, t_min


#: The golden ratio's inverse: the inner points of a golden-section search.
_GOLDEN = (5 ** 0.5 - 1) / 2


def _narrow_approach(field, a, b):
    """Golden-section search for the minimum of ``field`` in [a, b]
    (unimodal); returns (t, field(t)). Each step keeps one inner point and
    its value for the next, so it evaluates the field once. A loop, not
    unrolled: the field is traced once for all the steps (Python tracing is
    a fixed cost of a derivative pass, and this search runs at three places
    in it)."""
    x1, x2 = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)

    def step(a, b, x1, x2, f1, f2, i):
        left = f1 < f2  # (the minimum is in [a, x2]: x1 is its upper inner point)
        a, b = dr.select(left, a, x1), dr.select(left, x2, b)
        kept, f_kept = dr.select(left, x1, x2), dr.select(left, f1, f2)
        new = dr.select(left, b - _GOLDEN * (b - a), a + _GOLDEN * (b - a))
        f_new = field(new)
        return (a, b, dr.select(left, new, kept), dr.select(left, kept, new),
                dr.select(left, f_new, f_kept), dr.select(left, f_kept, f_new), i + 1)

    a, b, x1, x2, f1, f2, _ = dr.while_loop(
        (a, b, x1, x2, field(x1), field(x2), mi.UInt32(0)),
        lambda *state: state[-1] < APPROACH_REFINE_STEPS - 1, step,
        labels=("a", "b", "x1", "x2", "f1", "f2", "i"), label="narrow_approach")
    # (The last step narrows the bracket only: its new point is never read.)
    left = f1 < f2
    a, b = dr.select(left, a, x1), dr.select(left, x2, b)
    t = 0.5 * (a + b)
    return t, field(t)


def _hart(field, tolerance, t_end, max_iter, start, omega, label):
    """The paper's Figure 1: step by f while f > eps and i < i_max."""
    def cond(t, f, i, marching):
        return marching & (f > tolerance(t)) & (i < max_iter)

    def body(t, f, i, marching):
        t = t + f
        marching = t <= t_end
        f = dr.select(marching, field(t), f)
        return t, f, i + dr.select(marching, 1, 0), marching

    return dr.while_loop(start, cond, body, labels=("t", "f", "i", "marching"), label=label)


def _relaxed(field, tolerance, t_end, max_iter, start, omega, label):
    """Over-relaxed sphere tracing (Keinert et al. 2014): step omega·f from
    the last accepted point. The step is safe when the unbounding spheres at
    both ends overlap (|f_base| + |f_new| >= step): together they cover the
    segment. When they do not, the new point is rejected, the march resumes
    with a plain Hart step from the accepted point and stays unrelaxed, so
    the no-overshoot guarantee of Hart's method is kept. One distance
    evaluation per iteration."""
    t0, f0, i0, marching0 = start

    def cond(t, f, t_base, f_base, step, w, i, marching):
        return marching & (f_base > tolerance(t_base)) & (i < max_iter)

    def body(t, f, t_base, f_base, step, w, i, marching):
        f = field(t)
        # A sign change means the step crossed the surface; spheres that only
        # touch (step == f_base + |f|) do not cover the segment either. Plain
        # Hart steps (w = 1) are always safe and always accepted.
        fail = (w > 1.0) & ((f < 0) | (step >= f_base + dr.abs(f)))
        accept = ~fail
        t_base = dr.select(accept, t, t_base)
        f_base = dr.select(accept, f, f_base)
        w = dr.select(fail, 1.0, w)
        step = w * f_base
        t = t_base + step
        marching = t_base <= t_end
        return t, f, t_base, f_base, step, w, i + 1, marching

    w0 = mi.Float(omega)
    state = (t0 + w0 * f0, f0, t0, f0, w0 * f0, w0, i0, marching0)
    t, f, t_base, f_base, step, w, i, marching = dr.while_loop(
        state, cond, body, labels=("t", "f", "t_base", "f_base", "step", "w", "i", "marching"),
        label=label)
    return t_base, f_base, i, marching


def _local_bounds(local_step, tolerance, t_end, max_iter, start, label):
    """March by steps that are distance bounds valid within a ball: at each
    point the ball's radius is LOCAL_GROWTH times the last step, the step is
    the node's local bound for that ball, capped at the radius (beyond it
    the bound says nothing). Each step stays inside a ball the surface does
    not enter, so, like Hart's, the march never passes the surface. The
    first ball is sized from the global bound ``f`` at the start."""
    t0, f0, i0, marching0 = start

    def cond(t, s, i, marching):
        return marching & (s > tolerance(t)) & (i < max_iter)

    def body(t, s, i, marching):
        t = t + s
        marching = t <= t_end
        radius = LOCAL_GROWTH * s
        s = dr.select(marching, dr.minimum(local_step(t, radius), radius), s)
        return t, s, i + dr.select(marching, 1, 0), marching

    radius0 = LOCAL_GROWTH * dr.abs(f0)
    s0 = dr.minimum(local_step(t0, radius0), radius0)
    # (f0 is the global bound: never larger than the local one, always valid.)
    s0 = dr.select(f0 <= tolerance(t0), f0, dr.maximum(s0, f0))
    return dr.while_loop((t0, s0, i0, marching0), cond, body,
                         labels=("t", "s", "i", "marching"), label=label)


def _refine(field, tolerance, t, f, i, hit, t_end, resolution):
    """Bracket the sign change just past a converged point, then narrow it.

    Probes at t + tol·2^k (k < REFINE_PROBES) look for f < 0. Where one is
    found, [lo, hi] with f(lo) > 0 > f(hi) brackets the surface and
    at most REFINE_STEPS Illinois (regula falsi) steps shrink it, stopping
    once it is narrower than ``resolution`` (what float32 can tell apart
    there); the result is lo, the outside end, so a hit never lies behind the
    surface. Where no probe changes sign (grazing rays, or a near miss) t is
    kept as it is.
    """
    tol = tolerance(t)

    def probe_cond(s, k, f_hi, i):
        return hit & (f_hi >= 0) & (k < REFINE_PROBES)

    def probe_body(s, k, f_hi, i):
        s = s * 2.0
        f_hi = dr.select(t + s <= t_end, field(t + s), f_hi)
        return s, k + 1, f_hi, i + 1

    s, _, f_hi, i = dr.while_loop((tol * 0.5, mi.UInt32(0), mi.Float(f), i), probe_cond,
                                  probe_body, label="sphere_trace_bracket")
    bracketed = hit & (f_hi < 0)
    lo, f_lo, hi = mi.Float(t), mi.Float(f), t + s

    # Illinois variant of regula falsi: superlinear, and the bracket always
    # shrinks (an end kept twice in a row has its value halved).
    def cond(lo, f_lo, hi, f_hi, side, k, i):
        return bracketed & (k < REFINE_STEPS) & (hi - lo > resolution)

    def body(lo, f_lo, hi, f_hi, side, k, i):
        mid = lo + f_lo * (hi - lo) / dr.maximum(f_lo - f_hi, 1e-30)
        mid = dr.clip(mid, lo, hi)
        f_mid = field(mid)
        outside = f_mid >= 0
        f_hi = dr.select(outside & (side > 0), f_hi * 0.5, f_hi)
        f_lo = dr.select(~outside & (side < 0), f_lo * 0.5, f_lo)
        lo, f_lo = dr.select(outside, mid, lo), dr.select(outside, f_mid, f_lo)
        hi, f_hi = dr.select(outside, hi, mid), dr.select(outside, f_hi, f_mid)
        side = dr.select(outside, 1, -1)
        return lo, f_lo, hi, f_hi, side, k + 1, i + 1

    lo, f_lo, hi, f_hi, _, _, i = dr.while_loop(
        (lo, f_lo, hi, f_hi, mi.Int32(0), mi.UInt32(0), i), cond, body,
        label="sphere_trace_refine")
    return lo, f_lo, i
