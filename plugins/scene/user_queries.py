"""The exact ray queries for code of one's own (a Python integrator, a
script): what :func:`mi_sdf.ray_intersect`, :func:`mi_sdf.ray_test`,
:func:`mi_sdf.spawn_ray` and :func:`mi_sdf.spawn_ray_to` run, and the sdf
shape's own Shape API from Python (``shape.ray_intersect``...,
``shape.sample_direction``: :class:`ShapeQueries`).

They are the queries the ``sdf_*`` integrators make
(:class:`~.queries.SceneQueries`, the one place where SDF hits are found),
for a scene and its plan made at each call from what is kept for the scene
(:class:`Kept`): the plan and the queries hold no array of their own, so a
call in a loop allocates none and compiles nothing new.
"""

import drjit as dr
import mitsuba as mi

from mi_sdf.plugins.scene import lights, mesh_scene
from mi_sdf.plugins.scene.instances import first_sdf_shape
from mi_sdf.plugins.scene.placements import TableCache
from mi_sdf.plugins.scene.plan import ScenePlan
from mi_sdf.plugins.scene.prepared import active_for, arrays_in
from mi_sdf.plugins.scene.queries import Hit, SceneQueries
from mi_sdf.plugins.shape import sdf_shape

#: The attribute of an sdf shape holding what the queries of its scene keep
#: (:class:`Kept`): a ``mi.Scene`` takes no attributes (and no weak
#: references), a Python plugin does.
KEPT = "_scene_queries_kept"
#: ... and the one holding its own queries (a scene of it alone).
KEPT_OWN = "_own_queries_kept"

#: Why a frozen function cannot query a scene whose kept queries are not
#: current (preparing them makes arrays).
STALE = ("mi_sdf ray queries: a function that dr.freeze records cannot prepare a scene's "
         "SDF queries (they make arrays): query the scene once outside it first (and "
         "after a mesh's or an instance's parameters change), or freeze it with "
         "mi_sdf.apps.frozen.freeze, which prepares every call")

#: The ray flags that ask for more than distance, point and normal.
SHADING_FLAGS = mi.RayFlags.UV | mi.RayFlags.dPdUV | mi.RayFlags.ShadingFrame


class Kept:
    """What the queries of one scene keep between calls: its placement
    table and the tracer's own scene of its meshes (a
    :class:`~.placements.TableCache`), on the scene's first sdf shape. It
    holds the scene's shapes, never the scene: the scene holds its shapes,
    and a cycle through Mitsuba's C++ objects is never collected.

    ``inputs``: the Dr.Jit arrays (and the tracer's scene) that the
    queries' kernels read, brought up to date when read (the table made
    again after an SDF's parameters changed, the shapes' constants
    prepared; dropped where that needs the scene: a mesh's buffers or an
    instance's transform written since). ``dr.freeze`` reads them where it
    traverses the scene (a Python plugin's attributes), so that a frozen
    function taking the scene replays with the parameters of each call."""

    DRJIT_STRUCT = {"inputs": list}

    def __init__(self, scene):
        self.scene_id = id(scene)
        self.tables = TableCache()

    @property
    def inputs(self):
        current = self.tables.refresh()
        table = self.tables.kept
        if table is None:
            return []
        if not current or not self._meshes_current():
            # Made again only from the scene, which a traversal does not have:
            # dropped, a frozen function that read them records again, and its
            # queries, which cannot make them then, say so (STALE).
            self.tables = TableCache()
            return []
        for shape in table.sdfs:
            shape.prepare()
        tracer = getattr(self.tables, "tracer_scene", None)
        return arrays_in([table.sdfs, vars(table)], skip=[self]) + \
            ([tracer[1][1]] if tracer is not None else [])

    @inputs.setter
    def inputs(self, value):
        """(``dr.freeze`` writes a traversed struct's fields back after a
        call: these are made from the scene, never set.)"""

    def _meshes_current(self):
        """Is the tracer's scene kept (if any) that of the meshes' buffers now?"""
        if getattr(self.tables, "tracer_scene", None) is None:
            return True
        return mesh_scene.is_current_for(self.scene_id, self.tables.scene_shapes, self.tables)

    def is_current(self, scene):
        """Can a plan of ``scene`` be made from what is kept, making nothing?"""
        proxies = any(s.proxy_has_area() for s in (self.tables.kept.sdfs
                                                   if self.tables.kept else ()))
        return self.tables.is_current(scene) and (
            not proxies or mesh_scene.is_current(scene, self.tables))


def _kept(scene, holder, attribute=KEPT):
    kept = vars(holder).get(attribute)
    if kept is None or kept.scene_id != id(scene):
        kept = Kept(scene)
        setattr(holder, attribute, kept)
    return kept


def queries_of(scene, holder=None, attribute=KEPT):
    """The :class:`~.queries.SceneQueries` of ``scene`` (None: it has no
    SDFs, Mitsuba's own queries are exact): inside a frozen render of
    :mod:`mi_sdf.apps.frozen`, those it prepared; else made from what is
    kept (:class:`Kept`). Inside a function that ``dr.freeze`` records,
    nothing can be made: a ValueError says so."""
    prepared = active_for(scene)
    if prepared is not None:
        return prepared.queries
    holder = holder or first_sdf_shape(scene)  # (keeps them: None in a scene without SDFs)
    if holder is None:
        return None
    kept = _kept(scene, holder, attribute)
    if dr.flag(dr.JitFlag.FreezingScope) and not kept.is_current(scene):
        raise ValueError(STALE)
    return SceneQueries(scene, ScenePlan(scene, tables=kept.tables))


def wants_shading(ray_flags):
    """Do ``ray_flags`` ask for texture coordinates, tangents or the shading frame?"""
    return bool(int(ray_flags) & int(SHADING_FLAGS))


def ray_intersect(scene, ray, active=True, coherent=False, ray_flags=mi.RayFlags.All):
    """:func:`mi_sdf.ray_intersect`."""
    queries = queries_of(scene)
    if queries is None:
        return scene.ray_intersect(ray, ray_flags, coherent, active)
    return queries.ray_intersect(mi.Ray3f(ray), active, coherent, wants_shading(ray_flags),
                                 ray_flags).si


def ray_test(scene, ray, active=True):
    """:func:`mi_sdf.ray_test`."""
    queries = queries_of(scene)
    if queries is None:
        return scene.ray_test(ray, active)
    return queries.ray_test(mi.Ray3f(ray), active)


def _hit(queries, si):
    """The :class:`~.queries.Hit` of an interaction that names only its
    shape and instance (what :func:`ray_intersect` returns)."""
    zero = mi.Float(0.0)
    return Hit(si, queries.spawn_offset_of(si), zero, zero)


def spawn_ray(scene, si, d):
    """:func:`mi_sdf.spawn_ray`."""
    queries = queries_of(scene)
    if queries is None:
        return si.spawn_ray(d)
    return queries.spawn_ray(_hit(queries, si), d)


def spawn_ray_to(scene, si, target):
    """:func:`mi_sdf.spawn_ray_to`."""
    queries = queries_of(scene)
    if queries is None:
        return si.spawn_ray_to(target)
    return queries.spawn_ray_to(_hit(queries, si), target)


class OneShapeScene:
    """What the scene plan reads of a scene (its shapes, emitters and
    sensors, and its traversal, which finds its shapegroups), for a scene
    holding ``shape`` alone: the shape's own queries, without a Mitsuba
    scene (whose Embree data of the proxy no query would read, and which,
    kept on the shape, would hold it for ever)."""

    def __init__(self, shape):
        self.shape = shape

    def shapes(self):
        return [self.shape]

    def emitters(self):
        return [e for e in (self.shape.emitter(),) if e is not None]

    def sensors(self):
        return []

    def traverse(self, callback):
        """(No shapegroup: nothing to put.)"""


class ShapeQueries:
    """The sdf shape's Shape API from Python (:class:`SDFShape`'s
    ``ray_intersect``, ``ray_test``, ``ray_intersect_preliminary``,
    ``compute_surface_interaction``, ``sample_direction`` and
    ``pdf_direction``): the queries of a scene holding the shape alone
    (:class:`OneShapeScene`), kept on it; its directions sampled as its
    area emitter's are (:func:`~.lights.sample_surface`)."""

    @staticmethod
    def _queries(shape):
        scene = vars(shape).get("_one_shape_scene")
        if scene is None:
            scene = OneShapeScene(shape)
            shape._one_shape_scene = scene
        return queries_of(scene, shape, KEPT_OWN)

    def ray_intersect(self, shape, ray, ray_flags, active):
        return self._queries(shape).ray_intersect(
            mi.Ray3f(ray), active, shading=wants_shading(ray_flags), ray_flags=ray_flags).si

    def ray_test(self, shape, ray, active):
        return self._queries(shape).ray_test(mi.Ray3f(ray), active)

    def preliminary(self, shape, ray, active):
        """The hit distance of the exact surface as a
        ``mi.PreliminaryIntersection3f`` (t = inf on a miss)."""
        hit = self._queries(shape).ray_intersect(mi.Ray3f(ray), active, shading=False)
        pi = dr.zeros(mi.PreliminaryIntersection3f, dr.width(hit.si.t))
        pi.t = dr.detach(hit.si.t)
        pi.shape = dr.select(hit.sdf_found, mi.ShapePtr(shape), dr.zeros(mi.ShapePtr))
        pi.valid = hit.sdf_found
        return pi

    def interaction(self, shape, ray, pi, ray_flags, active):
        """The surface interaction of the preliminary intersection ``pi``."""
        found = mi.Bool(active) & pi.is_valid()
        return self._queries(shape).recorded_hit(
            mi.Ray3f(ray), dr.select(found, pi.t, 0.0), mi.UInt32(0), found, active,
            shading=wants_shading(ray_flags), ray_flags=ray_flags).si

    @staticmethod
    def _sampler(shape):
        """The shape's sampler of directions (:func:`~.lights.sampler_of`),
        kept until its parameters change."""
        return shape.root.derived("direction_sampler", lambda: lights.sampler_of(shape.root))

    def sample_direction(self, shape, it, sample, active):
        """A point of the exact surface seen from ``it.p``, as a
        ``mi.DirectionSample3f`` with its solid-angle pdf (0: none found)."""
        queries = self._queries(shape)
        # (A hit on an SDF leaves its surface by the SDF's offset.)
        hit = _hit(queries, it) if isinstance(it, mi.SurfaceInteraction3f) else \
            Hit(it, mi.Float(0.0), mi.Float(0.0), mi.Float(0.0))
        ds, _, _ = lights.sample_surface(queries, mi.UInt32(0), self._sampler(shape), hit, it,
                                         mi.Point2f(sample), mi.Bool(active))
        return ds

    def pdf_direction(self, shape, it, ds, active):
        """The solid-angle pdf with which :meth:`sample_direction` from
        ``it`` samples the surface point ``ds``."""
        return dr.select(active, self._sampler(shape).pdf(it, ds), 0.0)


sdf_shape.SHAPE_QUERIES = ShapeQueries()
