"""One traced tracer for many SDF shapes of the same structure.

Every ``mi.render`` call traces the Python of each distinct shape's tracer
into the kernel, at every place a ray is traced (a ``dr.switch`` branch per
shape): 64 spheres of different radii cost 64 traced tracers per call site,
most of a render's time at low spp (README.md, "Many SDF shapes").

Shapes whose kernels differ only in their kernel inputs (every parameter is
a kernel input, :mod:`mi_sdf.core.values`) form a *group*: one member, the
representative, is traced with each of its kernel inputs replaced by a
gather, by member index, from the stacked inputs of all members.

Which shapes may share: the same node classes in the same places, the
same settings (but eps, which becomes a kernel input too), and the same
kernel. That last condition is checked, not assumed: each shape's tracer
and surface interaction are traced once into a one-lane kernel, and only
shapes whose kernels have the same hash (the same code and literals, only
the inputs' values differ) are grouped. Host values that steer the code
(a capsule with equal end points, a twist of rate 0) or reach it as
literals thus keep their shapes apart, and so does a tensor (a grid
leaf's samples): it is not stacked per member but kept by identity.
"""

import copy

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_sdf.core import tracing
from mi_sdf.core.node import Node

#: Shapes are grouped only where at least this many share a structure
#: (benchmarks/many_sdfs.py times it against one traced tracer per shape).
GROUP_MIN_SHAPES = 2


# ------------------------------------------------ a tree's kernel inputs
def _flatten(value, leaves, nodes):
    """A template of ``value`` (rebuilt by :func:`_rebuild`), its Dr.Jit
    arrays appended to ``leaves`` and the nodes it refers to to ``nodes``."""
    if isinstance(value, Node):
        nodes.append(value)
        return ("node", value)
    if isinstance(value, dr.ArrayBase) and dr.is_tensor_v(value):
        # (A tensor is not stacked per member: it is kept by identity, so
        # that shapes holding different tensors never share a group.)
        return ("tensor", value)
    if dr.is_array_v(value):
        leaves.append(value)
        return ("leaf", type(value), dr.width(value))
    if isinstance(value, mi.BoundingBox3f):
        return ("bbox", _flatten(value.min, leaves, nodes), _flatten(value.max, leaves, nodes))
    fields = getattr(type(value), "DRJIT_STRUCT", None)
    if isinstance(fields, dict):
        return ("struct", type(value), [(f, _flatten(getattr(value, f), leaves, nodes))
                                        for f in fields])
    if isinstance(value, dict):
        return ("dict", [(k, _flatten(value[k], leaves, nodes))
                         for k in sorted(value, key=repr)])
    if isinstance(value, (list, tuple)):
        return ("seq", type(value), [_flatten(v, leaves, nodes) for v in value])
    if hasattr(value, "__dict__") and not isinstance(value, type) and not callable(value):
        return ("object", value, [(k, _flatten(v, leaves, nodes))
                                  for k, v in sorted(vars(value).items())])
    return ("host", value)


def _rebuild(template, leaves):
    """``template`` with its leaves taken in order from iterator ``leaves``."""
    kind = template[0]
    if kind == "node":
        return template[1]
    if kind == "leaf":
        return next(leaves)
    if kind == "bbox":
        return mi.BoundingBox3f(_rebuild(template[1], leaves), _rebuild(template[2], leaves))
    if kind == "struct":
        out = template[1]()
        for f, t in template[2]:
            setattr(out, f, _rebuild(t, leaves))
        return out
    if kind == "dict":
        return {k: _rebuild(t, leaves) for k, t in template[1]}
    if kind == "seq":
        return template[1](_rebuild(t, leaves) for t in template[2])
    if kind == "object":
        out = copy.copy(template[1])
        for k, t in template[2]:
            setattr(out, k, _rebuild(t, leaves))
        return out
    return template[1]


def _shape_of_template(template):
    """``template`` without host values and objects: what must agree
    between the members of a group."""
    kind = template[0]
    if kind in ("leaf", "host"):
        return template[:3] if kind == "leaf" else ("host",)
    if kind == "tensor":
        return ("tensor", id(template[1]))
    if kind == "node":
        return ("node", type(template[1]).__name__)
    if kind == "bbox":
        return ("bbox", _shape_of_template(template[1]), _shape_of_template(template[2]))
    if kind in ("struct", "seq"):
        items = template[2]
        return (kind, template[1].__name__, tuple(
            (f, _shape_of_template(t)) if kind == "struct" else _shape_of_template(t)
            for f, t in (items if kind == "struct" else ((None, t) for t in items))))
    items = template[1] if kind == "dict" else template[2]
    return (kind, type(template[1]).__name__ if kind == "object" else "",
            tuple((repr(k), _shape_of_template(t)) for k, t in items))


def _holds_tensor(template):
    """Whether ``template`` holds a tensor anywhere."""
    kind = template[0]
    if kind in ("tensor", "leaf", "host", "node"):
        return kind == "tensor"
    if kind == "bbox":
        return False
    items = template[1] if kind == "dict" else template[2]
    return any(_holds_tensor(t if kind == "seq" else t[1]) for t in items)


class _Inputs:
    """Every Dr.Jit value a shape's tree holds, in a fixed order: per node
    reachable from the root (breadth first, each once) the templates of
    its attributes that hold any."""

    def __init__(self, root):
        self.leaves, self.slots = [], []  # slots: (node, attribute, template)
        seen, todo = set(), [root]
        while todo:
            node = todo.pop(0)
            if id(node) in seen:
                continue
            seen.add(id(node))
            for name, value in sorted(vars(node).items()):
                found, nodes = [], []
                template = _flatten(value, found, nodes)
                todo += nodes
                if found or _holds_tensor(template):
                    self.leaves += found
                    self.slots.append((node, name, template))
        self.signature = tuple((type(n).__name__, name, _shape_of_template(t))
                               for n, name, t in self.slots)

    def substituted(self, leaves):
        """Set every slot to its template rebuilt from ``leaves``; returns
        what to restore."""
        saved, it = [], iter(leaves)
        for node, name, template in self.slots:
            saved.append((node, name, getattr(node, name)))
            setattr(node, name, _rebuild(template, it))
        return saved


def _stack(values):
    """Width-1 Dr.Jit values of one type -> one array of that type, an entry each."""
    kind = type(values[0])
    if dr.depth_v(kind) == 1:
        return kind(np.concatenate([np.ravel(np.array(dr.detach(v))) for v in values]).tolist())
    out = dr.zeros(kind, len(values))
    for i in range(len(values[0])):
        out[i] = _stack([v[i] for v in values])
    return out


#: Component types that travel as 32-bit words, and their numpy types.
_WORDS = {dr.VarType.Float32: np.float32, dr.VarType.UInt32: np.uint32,
          dr.VarType.Int32: np.int32}


def _components(value):
    """The 1-D arrays of a Dr.Jit value, in index order."""
    if dr.depth_v(value) == 1:
        return [value]
    return [c for i in range(len(value)) for c in _components(value[i])]


def _rebuilt(kind, components):
    """A ``kind`` value from its 1-D arrays (in :func:`_components`' order)."""
    if dr.depth_v(kind) == 1:
        return components[0]
    size = dr.size_v(kind)
    per = len(components) // size
    return kind(*(_rebuilt(dr.value_t(kind), components[i * per:(i + 1) * per])
                  for i in range(size)))


class _Stacked:
    """One kernel input of every member of a group, each member's value
    gathered per lane. A value of several 32-bit components is stored
    member after member, its words together, and read by one packet
    gather (one load of contiguous words instead of a gather per
    component); others are stacked per component (:func:`_stack`)."""

    def __init__(self, values):
        self.kind = type(values[0])
        types = [dr.type_v(c) for c in _components(values[0])]
        self.packed = (len(types) > 1 and dr.size_v(self.kind) > 0
                       and all(t in _WORDS for t in types))
        if not self.packed:
            self.values = _stack(values)
            return
        self.types = types
        self.words = 1 << (len(types) - 1).bit_length()  # (a power of two)
        table = np.zeros((len(values), self.words), np.uint32)
        for row, value in zip(table, values):
            row[:len(types)] = [np.array(np.ravel(np.array(dr.detach(c)))[:1], _WORDS[t])
                                .view(np.uint32)[0] for c, t in zip(_components(value), types)]
        # (From a list, not numpy memory: see placements.PlacementTable.)
        self.values = dr.reinterpret_array(mi.Float, mi.UInt32(table.ravel().tolist()))
        dr.eval(self.values)

    def gather(self, member, active):
        if not self.packed:
            return dr.gather(self.kind, self.values, member, active)
        words = dr.gather(mi.ArrayXf, self.values, member, active,
                          shape=(self.words, dr.width(member)))
        ints = {dr.VarType.UInt32: mi.UInt32, dr.VarType.Int32: mi.Int32}
        return _rebuilt(self.kind, [words[i] if t == dr.VarType.Float32 else
                                    dr.reinterpret_array(ints[t], words[i])
                                    for i, t in enumerate(self.types)])


# ---------------------------------------------------------------- groups
class ShapeGroup:
    """Shapes (indices into the scene's ``sdfs``) traced through the first
    one's code, with the kernel inputs of the member a lane traces."""

    def __init__(self, shapes, members):
        self.members = members
        self.representative = shapes[members[0]]
        inputs = [_Inputs(shapes[k].root) for k in members]
        self._inputs = inputs[0]
        self._stacked = [_Stacked([i.leaves[j] for i in inputs])
                         for j in range(len(inputs[0].leaves))]
        self.eps = mi.Float([shapes[k].eps for k in members])

    def run(self, member, active, fn):
        """``fn()`` with the representative's kernel inputs those of
        ``member`` (per lane, an index into ``members``)."""
        gathered = [s.gather(member, active) for s in self._stacked]
        saved = self._inputs.substituted(gathered)
        try:
            return fn()
        finally:
            for node, name, value in saved:
                setattr(node, name, value)


def _kernel_hash(shape, two_sided):
    """The hash of a one-lane kernel of ``shape``'s tracer and surface
    interaction, with its eps a kernel input (what groups compare)."""
    eps = mi.Float(shape.eps)
    dr.make_opaque(eps)
    ray = mi.Ray3f(mi.Point3f(0.0, 0.0, 0.0), mi.Vector3f(0.0, 0.0, 1.0))
    dr.make_opaque(ray)
    res = tracing.trace(shape.root, ray, two_sided=two_sided,
                        **{**shape.settings, "eps": eps})
    si = shape.interaction(ray, dr.select(res.hit, res.t, 0.0))
    # (Not si.shape: every shape's pointer is a literal of its own.)
    outputs = [res.t, res.hit, res.iterations, res.residual, si.p, si.n, si.uv, si.dp_du,
               si.dp_dv, si.sh_frame.s, si.sh_frame.t, si.sh_frame.n, si.wi]
    was = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        dr.eval(*outputs)
        return tuple(k["hash"] for k in dr.kernel_history([dr.KernelType.JIT]))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, was)


def shape_groups(shapes, two_sided):
    """The groups of ``shapes`` (prepared ``SDFShape`` s; ``two_sided`` per
    shape): (list of :class:`ShapeGroup`, group of each shape, index of
    each shape in its group), or None when no two shapes can share."""
    keys = {}
    for k, shape in enumerate(shapes):
        settings = tuple(sorted((n, v) for n, v in shape.settings.items() if n != "eps"))
        keys.setdefault((_Inputs(shape.root).signature, settings, two_sided[k]), []).append(k)
    if all(len(m) < GROUP_MIN_SHAPES for m in keys.values()):
        return None
    classes = []
    for members in keys.values():
        by_hash = {}
        for k in members:
            by_hash.setdefault(_kernel_hash(shapes[k], two_sided[k]), []).append(k)
        classes += by_hash.values()
    if all(len(m) < GROUP_MIN_SHAPES for m in classes):
        return None
    groups = [ShapeGroup(shapes, members) for members in classes]
    group_of, member_of = [0] * len(shapes), [0] * len(shapes)
    for g, group in enumerate(groups):
        for i, k in enumerate(group.members):
            group_of[k], member_of[k] = g, i
    return groups, group_of, member_of
