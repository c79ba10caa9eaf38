"""What a scene calls for: decided from the loaded scene before any kernel is
traced, so that code for an absent effect is never generated.

- SDF tracing only for scenes with ``sdf`` shapes; inside-the-solid tracing
  (two-sided marching) only for SDFs whose BSDF transmits.
- Embree only when the scene has shapes other than SDF proxies; where the
  proxies are meshes (``proxy_resolution`` > 0), through a scene of the
  other shapes only (:func:`.instances.mesh_shapes`), which never hits them.
- Emitter sampling only when there is an emitter, a BSDF with a smooth
  (non-delta) component to evaluate it with, and a bounce to use it.
- No bounce loop for direct lighting (max_depth <= UNROLL_MAX_DEPTH).
- One SDF traced directly; several (>= DISPATCH_MIN_SHAPES, instanced copies
  included) front to back through one dispatch.
- Participating media (``sdf_volpath``) only for scenes whose shapes or
  sensors have a medium; null collisions only for heterogeneous media, the
  closed-form transmittance of shadow rays only for homogeneous ones.

(benchmarks/effect_costs.py and many_sdfs.py time the alternatives by
changing the two constants.)
"""

import mitsuba as mi

from mi_sdf.plugins.scene.instances import distinct_shapes, sdf_placements
from mi_sdf.plugins.scene.placements import PlacementTable
from mi_sdf.plugins.scene.lights import sampling_method
from mi_sdf.plugins.scene.mesh_scene import cached_tracer_scene
from mi_sdf.plugins.shape.sdf_shape import SDFShape

#: The depth that ``max_depth`` -1 (unbounded) stands for, as in Mitsuba's
#: ``path`` and ``prb``: 2^32 - 1, the largest depth a path's UInt32 counts.
UNBOUNDED_DEPTH = 0xffffffff

#: Paths of at most this many vertices (max_depth) are unrolled, without a
#: bounce loop.
UNROLL_MAX_DEPTH = 2

#: Scenes with at least this many SDF shapes trace them through one dispatch.
DISPATCH_MIN_SHAPES = 2


def sdf_shapes(scene):
    """The distinct ``sdf`` shapes of ``scene``: top-level ones and those in
    shapegroups that instances place."""
    return distinct_shapes(sdf_placements(scene))[0]


def _has(flags, flag):
    return mi.has_flag(flags, flag)


class ScenePlan:
    def __init__(self, scene, max_depth=None, tables=None):
        """``tables``: the integrator's :class:`~.placements.TableCache`
        (None: the placements are found anew)."""
        shapes = scene.shapes()
        #: Where what is kept between renders lives (None: nowhere).
        self.tables = tables
        #: The placed SDFs and their kernel arrays (kept between renders).
        self.table = (tables.table(scene) if tables is not None else
                      PlacementTable(sdf_placements(scene)))
        #: Every placed SDF (:class:`~.instances.Placement`): the top-level
        #: shapes first, then the copies that ``instance`` shapes place.
        self.placements = self.table.placements
        #: The distinct SDF shapes they place (each traced by one kernel).
        self.sdfs = self.table.sdfs
        self.instanced = any(p.instance is not None for p in self.placements)
        self.meshes = [s for s in shapes if not isinstance(s, SDFShape)]
        self.emitters = list(scene.emitters())
        bsdfs = [s.bsdf() for s in shapes + self.sdfs if s.bsdf() is not None]
        self.smooth_bsdf = any(_has(b.flags(), mi.BSDFFlags.Smooth) for b in bsdfs)
        self.max_depth = max_depth
        bounce = max_depth is None or max_depth > 1
        self.emitter_sampling = bool(self.emitters) and self.smooth_bsdf and bounce
        #: Per SDF shape (in ``sdfs`` order): does its BSDF transmit, so that
        #: rays travel inside it?
        self.two_sided = [_has(s.bsdf().flags(), mi.BSDFFlags.Transmission) for s in self.sdfs]
        #: The shapes this package's ray queries hand to Embree: None where
        #: the scene itself can be asked (no proxy has area, none is hit).
        self.tracer_shapes, self.tracer_scene = (
            cached_tracer_scene(scene, tables) if any(s.proxy_has_area() for s in self.sdfs)
            else (None, None))
        self.embree = bool(self.meshes if self.tracer_shapes is None else
                           [s for s in self.tracer_shapes if s.class_name() != "ShapeGroupPlugin"])
        self.unrolled = max_depth is not None and max_depth <= UNROLL_MAX_DEPTH
        self.dispatch = len(self.placements) >= DISPATCH_MIN_SHAPES
        self.media = _media(shapes, scene.sensors())
        self.heterogeneous = any(not m.is_homogeneous() for m in self.media)
        self.homogeneous = any(m.is_homogeneous() for m in self.media)
        #: Emitter sampling from scattering points inside media (their phase
        #: functions are never delta).
        self.medium_emitter_sampling = bool(self.emitters) and bool(self.media) and bounce

    def is_two_sided(self, index):
        return self.two_sided[index]

    def explain(self):
        """Human-readable lines: what will be simulated, what is left out, why."""
        yes, no = "simulated", "left out"
        lines = []
        if self.sdfs:
            for k, s in enumerate(self.sdfs):
                st = s.settings
                side = ("two-sided (its BSDF transmits: rays refracted into it trace the inside)"
                        if self.is_two_sided(k) else
                        "one-sided (its BSDF does not transmit: no inside tracing)")
                lines.append(f"sdf '{s.id()}': {st['method']} tracing ({s.method_reason}), "
                             f"eps={st['eps']:.3g}"
                             f"{' relative' if st['relative'] else ''}, max_iter={st['max_iter']}"
                             f"{', refined' if st['refine'] else ''}; exact={s.root.exact}, "
                             f"L={s.root.lipschitz:g}; {side}")
        else:
            lines.append(f"SDF tracing: {no} (the scene has no 'sdf' shape)")
        if len(self.placements) > 1:
            lines.append(f"{len(self.placements)} SDF shapes: " + (
                "traced front to back through one dispatch" if self.dispatch else
                "traced one after another") + (
                ", walking a hierarchy over their bounds" if self.dispatch and
                self.table.bvh is not None else ""))
        copies = len(self.placements) - sum(p.instance is None for p in self.placements)
        if copies:
            lines.append(f"{copies} of the SDF shapes are instanced copies (instance shapes "
                         f"placing shapegroups), each traced in its instance's frame")
        lines.append(f"Embree ray queries: {yes if self.embree else no} "
                     f"({len(self.meshes)} Mitsuba shape(s)"
                     + (", through a scene without the sdf shapes' proxy meshes)"
                        if self.tracer_shapes is not None and self.embree else ")"))
        if self.max_depth is not None:
            depth = "unbounded" if self.max_depth == UNBOUNDED_DEPTH else self.max_depth
            lines.append(f"bounce loop: {no} (max_depth {depth}: direct lighting, "
                         f"unrolled)" if self.unrolled else
                         f"bounce loop: {yes} (max_depth {depth})")
        if self.emitter_sampling:
            lines.append(f"emitter sampling (next-event estimation, MIS): {yes} "
                         f"({len(self.emitters)} emitter(s))")
            for s in self.sdfs:
                if s.emitter() is not None:
                    lines.append(f"area emitter on sdf '{s.id()}': sampled "
                                 f"{sampling_method(s.root)}")
        else:
            why = ("no emitters" if not self.emitters else
                   "every BSDF is delta (specular)" if not self.smooth_bsdf else
                   "max_depth <= 1: no bounce to light")
            lines.append(f"emitter sampling: {no} ({why})")
        if self.media:
            kinds = [k for k, there in (("homogeneous", self.homogeneous),
                                        ("heterogeneous: null collisions", self.heterogeneous))
                     if there]
            lines.append(f"participating media: {len(self.media)} medium(s) "
                         f"({', '.join(kinds)}): {yes} by sdf_volpath (sdf_path and "
                         f"sdf_prb ignore them, as Mitsuba's path does)")
            if self.medium_emitter_sampling:
                lines.append(f"emitter sampling from scattering events in media: {yes}")
        else:
            lines.append(f"participating media: {no} (no shape or sensor has a medium)")
        return lines


def _media(shapes, sensors):
    """The distinct media of the shapes' interiors and exteriors and of the
    sensors, in scene order."""
    found = []
    candidates = [m for s in shapes for m in (s.interior_medium(), s.exterior_medium())]
    for m in candidates + [s.get_medium() for s in sensors]:
        if m is not None and not any(m is f for f in found):
            found.append(m)
    return found
