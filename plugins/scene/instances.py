"""``sdf`` shapes placed by Mitsuba's ``instance`` shapes.

Mitsuba 3.9.1 exposes from Python, of a loaded scene: the shapegroups and
their child shapes (through ``scene.traverse``), and of every ``instance``
its ``to_world`` (``mi.traverse``), its bounds and its (effective) primitive count, but
not which shapegroup it refers to. That link is recovered here: an instance's
bounds are its shapegroup's bounds placed by its ``to_world``, and its
effective primitive count is its shapegroup's primitive count. A scene where two shapegroups
holding SDFs cannot be told apart that way is refused, naming them.

The result is a list of :class:`Placement` records, (shape, transform): the
records the ray queries iterate over (:mod:`.queries`).
"""

import mitsuba as mi
import numpy as np

from mi_sdf.plugins.shape.nodes import SceneError
from mi_sdf.plugins.shape.sdf_shape import SDFShape

#: Instance bounds match a placed shapegroup's bounds to this fraction of
#: their size (they are the same float32 corners, transformed twice) ...
BOUNDS_MATCH = 1e-5
#: ... plus this many float32 ulps of the corners' coordinates (Mitsuba
#: places them in float32: far from the origin its rounding exceeds any
#: fraction of the size).
BOUNDS_MATCH_ULPS = 8


class Placement:
    """One placed SDF: ``shape`` (an :class:`SDFShape`), and for an
    instanced copy the ``instance`` shape and its ``to_world``
    (``mi.ScalarTransform4f``); both None for a top-level shape."""

    def __init__(self, shape, instance=None, to_world=None):
        self.shape, self.instance, self.to_world = shape, instance, to_world

    def matrix(self):
        """``to_world`` as a 4x4 numpy array (the identity at top level)."""
        return np.eye(4) if self.to_world is None else _matrix(self.to_world)


def distinct_shapes(placements):
    """The distinct shapes that ``placements`` place, in order, and per
    placement the index of its shape in that list."""
    index, shapes = {}, []
    for p in placements:
        if id(p.shape) not in index:
            index[id(p.shape)] = len(shapes)
            shapes.append(p.shape)
    return shapes, [index[id(p.shape)] for p in placements]


def _matrix(transform):
    return np.array(transform.matrix, dtype=float).reshape(4, 4)


class _Puts(mi.TraversalCallback):
    """What one ``traverse`` call of ``node`` puts, by name: objects, and
    values as ``mi.traverse`` reads them (without making a
    ``SceneParameters`` of the whole subtree: 1000 instances' ``to_world``
    are read in a fifth of the time)."""

    def __init__(self, node):
        super().__init__()
        self.node, self.values = node, {}

    def put(self, name, value, flags, cpptype=None):
        if not isinstance(value, mi.Object) and cpptype is not None:
            value = mi.get_property(value, cpptype, self.node)
        self.values[name] = value


def _puts(obj):
    cb = _Puts(obj)
    obj.traverse(cb)
    return cb.values


def _children(obj):
    return {name: v for name, v in _puts(obj).items() if isinstance(v, mi.Object)}


def instance_to_world(instance):
    """An ``instance`` shape's ``to_world`` (``mi.AffineTransform4f``), as
    ``mi.traverse(instance)["to_world"]``."""
    return _puts(instance)["to_world"]


def _corners(bbox):
    lo, hi = np.array(bbox.min, dtype=float), np.array(bbox.max, dtype=float)
    return np.array([[(lo, hi)[(i >> k) & 1][k] for k in range(3)] for i in range(8)])


def placed_bounds(bbox, m):
    """Bounds of ``bbox`` placed by the 4x4 matrix ``m`` (as Mitsuba's
    instance computes its own: the box around the 8 transformed corners)."""
    p = _corners(bbox) @ m[:3, :3].T + m[:3, 3]
    return p.min(axis=0), p.max(axis=0)


def _same_bounds(a, b):
    (lo_a, hi_a), (lo_b, hi_b) = a, b
    size = max(float(np.max(hi_a - lo_a)), 1e-30)
    far = float(np.max(np.abs(np.concatenate([lo_a, hi_a, lo_b, hi_b]))))
    tol = BOUNDS_MATCH * size + BOUNDS_MATCH_ULPS * float(np.spacing(np.float32(far)))
    return bool(np.all(np.abs(lo_a - lo_b) <= tol) and np.all(np.abs(hi_a - hi_b) <= tol))


def _shapegroups(scene):
    """Every shapegroup of ``scene``: {name: (group, its sdf shapes)}."""
    return {name: (obj, [s for s in _children(obj).values() if isinstance(s, SDFShape)])
            for name, obj in _children(scene).items()
            if obj.class_name() == "ShapeGroupPlugin"}


def _instance_groups(scene, groups):
    """(instance, the name of the shapegroup it places, its to_world) for
    every ``instance`` of ``scene``."""
    found = []
    for shape in scene.shapes():
        if shape.class_name() != "Instance":
            continue
        to_world = mi.ScalarTransform4f(_matrix(instance_to_world(shape)))
        bounds = (np.array(shape.bbox().min, dtype=float), np.array(shape.bbox().max, dtype=float))
        count = shape.effective_primitive_count()
        matches = [g for g, (group, _) in groups.items()
                   if group.primitive_count() == count and
                   _same_bounds(placed_bounds(group.bbox(), _matrix(to_world)), bounds)]
        if len(matches) > 1:
            raise SceneError(f"instance '{shape.id()}': cannot tell which of the shapegroups "
                             f"{sorted(matches)} it places (Mitsuba 3.9.1 does not expose an "
                             f"instance's shapegroup; they have the same bounds and primitive "
                             f"count): make their bounds differ")
        if not matches:
            # (Dropping it would make a copy silently invisible.)
            raise SceneError(f"instance '{shape.id()}': its bounds match no shapegroup placed "
                             f"by its to_world, so its sdf shapes cannot be placed")
        found.append((shape, matches[0], to_world))
    return found


def sdf_placements(scene):
    """Every SDF of ``scene`` as a :class:`Placement`: the top-level ``sdf``
    shapes first (in ``scene.shapes()`` order), then one record per
    ``instance`` of a shapegroup holding ``sdf`` shapes, per such shape."""
    placements = [Placement(s) for s in scene.shapes() if isinstance(s, SDFShape)]
    groups = _shapegroups(scene)
    if not any(sdfs for _, sdfs in groups.values()):
        return placements
    for instance, name, to_world in _instance_groups(scene, groups):
        # (No emitters among them: Mitsuba's shapegroup refuses them at load.)
        placements.extend(Placement(sdf, instance, to_world) for sdf in groups[name][1])
    return placements


def first_sdf_shape(scene):
    """The first ``sdf`` shape of ``scene``: a top-level one, else one in a
    shapegroup (found without placing the instances); None without any."""
    top = next((s for s in scene.shapes() if isinstance(s, SDFShape)), None)
    if top is not None:
        return top
    return next((s for _, sdfs in _shapegroups(scene).values() for s in sdfs), None)


def mesh_shapes(scene):
    """The shapes of ``scene`` other than ``sdf`` proxies, for the ray
    queries of this package's integrators (:func:`.mesh_scene.tracer_scene`):
    the user's objects, except that a shapegroup holding ``sdf`` shapes is
    replaced by one of its other shapes (new ``instance`` objects place it:
    hits on them report a different ``si.instance``), or dropped with its
    instances if it holds nothing else."""
    groups = _shapegroups(scene)
    shapes = [s for s in scene.shapes() if not isinstance(s, SDFShape)]
    if not any(sdfs for _, sdfs in groups.values()):
        return shapes + [group for group, _ in groups.values()]
    shapes = [s for s in shapes if s.class_name() != "Instance"]
    plain = {}  # shapegroup name -> the group of its non-sdf shapes (None: empty)
    for name, (group, sdfs) in groups.items():
        others = [s for s in _children(group).values()
                  if isinstance(s, mi.Shape) and not isinstance(s, SDFShape)]
        if not sdfs:
            plain[name] = group
        elif others:
            props = mi.Properties("shapegroup")
            for k, s in enumerate(others):
                props[f"shape_{k}"] = s
            plain[name] = mi.PluginManager.instance().create_object(props)
        else:
            plain[name] = None
    for instance, name, to_world in _instance_groups(scene, groups):
        if plain[name] is None:
            continue
        if not groups[name][1]:
            shapes.append(instance)
            continue
        props = mi.Properties("instance")
        props["shapegroup"] = plain[name]
        props["to_world"] = to_world
        shapes.append(mi.PluginManager.instance().create_object(props))
    return shapes + [g for g in plain.values() if g is not None]
