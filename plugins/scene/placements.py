"""The placed SDFs of a scene as kernel arrays, kept between renders.

Finding the placements (matching instances to shapegroups,
:mod:`.instances`), building their arrays and the hierarchy over their
boxes (:mod:`.bvh`) costs host time that grows with their number (1000
instances: about a second), and every ``mi.render`` call asks for it. A
:class:`PlacementTable` is therefore made once per scene and reused (:class:`TableCache`) until
the scene changes: a different list of shapes, an SDF's parameters written
(its nodes' stamps), or an instance's ``to_world`` written (its kernel
variables).
"""

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_sdf.plugins.scene.bvh import PlacementBVH
from mi_sdf.plugins.scene.groups import shape_groups
from mi_sdf.plugins.scene.instances import distinct_shapes, instance_to_world, placed_bounds, sdf_placements
from mi_sdf.plugins.shape.sdf_shape import SDFShape

#: Placements from this many on are walked through the hierarchy
#: (benchmarks/many_sdfs.py times the alternatives by changing it).
BVH_MIN_PLACEMENTS = 8


class PlacementTable:
    """Per placement (the records the dispatch iterates over): its shape
    (index into ``sdfs``), its frame, its world bounds, its eps and size in
    world units, its instance; and the hierarchy over the bounds for
    BVH_MIN_PLACEMENTS placements or more (else ``bvh`` is None).

    A copy scaled by s is traced in its own frame, where its distances are
    exact: its hits are eps·s accurate in the world."""

    def __init__(self, placements):
        self.placements = placements
        #: The distinct SDF shapes they place (each traced by one kernel),
        #: and per placement the index of its shape in them (host list).
        self.sdfs, self._shape_indices = distinct_shapes(placements)
        self.bvh = None
        if not placements:
            return
        self.shape_of = mi.UInt32(self._shape_indices)
        to_world = [p.matrix() for p in placements]
        self.to_world = _matrices(to_world)
        self.to_local = _matrices([np.linalg.inv(m) for m in to_world])
        scale = [np.linalg.norm(m[:3, :3], 2) for m in to_world]
        self.eps = mi.Float([p.shape.eps * c for p, c in zip(placements, scale)])
        self.diagonal = mi.Float([p.shape.diagonal * c for p, c in zip(placements, scale)])
        boxes = [placed_bounds(p.shape.root.bbox(), m) for p, m in zip(placements, to_world)]
        lo, hi = np.array([b[0] for b in boxes]), np.array([b[1] for b in boxes])
        # (Kernel arrays copied from lists, not mapped onto numpy memory: a
        # mapped array freed while a frozen function records aborts it.)
        self.box_min = mi.Point3f(*lo.astype(np.float32).T.tolist())
        self.box_max = mi.Point3f(*hi.astype(np.float32).T.tolist())
        self.instances = mi.ShapePtr([p.instance for p in placements])
        self.shapes = mi.ShapePtr([p.shape for p in placements])
        # (An interaction names its shape and instance, never its placement:
        # its eps is its shape's, times its instance's scale.)
        self.eps_by_shape_id = _by_registry_id(self.shapes, [p.shape.eps for p in placements])
        self.scale_by_owner_id = _by_registry_id(owner_ids(self.instances, self.shapes), scale)
        if len(placements) >= BVH_MIN_PLACEMENTS:
            self.bvh = PlacementBVH(lo, hi)
        self._groups = {}

    def groups(self, two_sided):
        """The shapes' groups (:func:`.groups.shape_groups`, for the shapes'
        ``two_sided`` flags) and per placement its group and its index
        in it (``mi.UInt32``); None when no shapes share a structure. Made
        on first use, after the shapes are prepared."""
        key = tuple(two_sided)
        if key not in self._groups:
            found = shape_groups(self.sdfs, two_sided)
            if found is not None:
                groups, group_of, member_of = found
                shape = self._shape_indices
                found = (groups, mi.UInt32([group_of[k] for k in shape]),
                         mi.UInt32([member_of[k] for k in shape]))
            self._groups[key] = found
        return self._groups[key]

    def made_groups(self):
        """The ``two_sided`` flags :meth:`groups` was asked for."""
        return list(self._groups)


class TableCache:
    """The :class:`PlacementTable` of the last scene an integrator rendered,
    kept on the integrator. (The integrator, not this module: a scene
    holds its integrator, so the table, and the shapes it refers to, go
    with the scene. Scenes kept alive would stay registered with Dr.Jit,
    and every virtual call of every later render would dispatch over
    their shapes too.)"""

    def __init__(self):
        self._scene_id, self._state, self._table, self._shapes = None, None, None, None
        #: (key, scene): the tracer's own scene of the meshes
        #: (:func:`~.mesh_scene.cached_tracer_scene`).
        self.tracer_scene = None

    def table(self, scene):
        """The table of ``scene``: the one made before if nothing it was
        made from has changed since, else a new one. (The table holds the
        scene's shapes, so their ids, which the state compares, stay
        theirs: another scene at the same address cannot match.)"""
        if self.is_current(scene):
            return self._table
        shapes = scene.shapes()
        self._table = None  # (its arrays go before the new ones are made)
        self._table = PlacementTable(sdf_placements(scene))
        self._scene_id, self._state = _key(scene), _state(shapes, self._table.sdfs)
        self._shapes = shapes
        return self._table

    def is_current(self, scene):
        """Is the table kept the one :meth:`table` gives ``scene`` (nothing
        to make)?"""
        return (self._table is not None and self._scene_id == _key(scene)
                and self._state == _state(scene.shapes(), self._table.sdfs))

    @property
    def kept(self):
        """The table kept (None: none made yet)."""
        return self._table

    def refresh(self):
        """Bring the kept table up to date without its scene (whose shapes
        cannot change): made again from its placements, with the groups the
        old one had made, when an SDF's parameters changed since. (An
        instance's transform written since needs the scene:
        :meth:`is_current` stays false until :meth:`table` has it.) Is the
        kept table then current (False: a transform was written)?"""
        if self._table is None:
            return True
        state = _state(self._shapes, self._table.sdfs)
        if state == self._state or state[2] != self._state[2]:
            return state[2] == self._state[2]
        old = self._table
        self._table = PlacementTable(old.placements)
        for two_sided in old.made_groups():
            self._table.groups(two_sided)
        self._state = state
        return True

    @property
    def scene_shapes(self):
        """The shapes of the scene the kept table was made of."""
        return self._shapes


def _key(scene):
    return id(scene), mi.variant(), BVH_MIN_PLACEMENTS


def _state(shapes, sdfs):
    """What a table is made from, as a comparable value: the scene's shapes,
    each SDF's parameter stamps and each instance's transform variables."""
    shape_ids = tuple(id(s) for s in shapes)
    stamps = tuple(s.root.stamp() for s in sdfs)
    transforms = tuple(tuple(dr.detail.collect_indices(instance_to_world(s)))
                       for s in shapes if not isinstance(s, SDFShape)
                       and s.class_name() == "Instance")
    return shape_ids, stamps, transforms


def owner_ids(instances, shapes):
    """The Dr.Jit registry id of each instance, or of its shape at top level
    (instance null): what places a shape, as a ``mi.UInt32``."""
    instance = dr.reinterpret_array(mi.UInt32, instances)
    return dr.select(instance != 0, instance, dr.reinterpret_array(mi.UInt32, shapes))


def _by_registry_id(ids, values):
    """``values`` (one per placement) at the Dr.Jit registry ids ``ids``
    (pointers or their ids): a ``mi.Float`` that an interaction, which
    names only its shape and instance, gathers from (0 at every other id)."""
    if not isinstance(ids, mi.UInt32):
        ids = dr.reinterpret_array(mi.UInt32, ids)
    ids = np.array(ids, dtype=np.int64)
    table = np.zeros(int(ids.max()) + 1)
    table[ids] = values
    return mi.Float(table.tolist())


def _matrices(ms):
    """4x4 numpy matrices -> one ``mi.Matrix4f`` array, an entry each."""
    a = np.array(ms, dtype=np.float32).reshape(-1, 4, 4)
    return mi.Matrix4f([[mi.Float(a[:, i, j].tolist()) for j in range(4)] for i in range(4)])
