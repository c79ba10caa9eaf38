"""SDF tree nodes in Mitsuba's scene format.

Every core node type ``T`` is a plugin ``sdf_T`` written as a ``<texture>``
element (an SDF node is a scalar field over space, like a 3D texture; Mitsuba
3.9.1 lets Python register textures but no new element kinds). Children are
nested node elements, taken in the order they appear; any node also accepts
``to_world``. A node's ``id`` (in a dict scene, its key, unless ``root`` or
``child_N``) names its parameters' keys in ``mi.traverse``: ``<shape
id>.<node id>.<param>`` (:meth:`mi_sdf.core.node.Node.named`). Example::

    <shape type="sdf">
        <texture type="sdf_difference">
            <texture type="sdf_box"><vector name="half_extents" value="1, 1, 1"/></texture>
            <texture type="sdf_sphere"><float name="radius" value="1.3"/></texture>
        </texture>
        <bsdf type="diffuse"/>
    </shape>

A grid leaf (``sdf_grid``, :mod:`mi_sdf.core.grid`) takes a ``filename``
(``<string name="filename" value="shape.vol"/>``, a Mitsuba volume file,
resolved as Mitsuba resolves its own file names) or, in a dict scene,
``values`` (an ``mi.TensorXf`` of shape (nz, ny, nx)).

A mesh leaf (``sdf_mesh``, :func:`mi_sdf.core.mesh_leaf.from_mesh`) takes a
``filename`` (a .ply, .obj or .stl file, resolved the same way), a
``resolution`` (an integer) and ``allow_open`` (a boolean); it is made by
its factory, a grid leaf placed where the mesh is, not a node class of its
own.
"""

import functools
import inspect

import mitsuba as mi

from mi_sdf.core import grid, mesh_leaf, operations, primitives, transforms, validate, values
from mi_sdf.core.node import Node
from mi_sdf.core.transforms import Transform

#: Scene-format name -> core node class.
NODE_TYPES = {
    f"sdf_{cls.TYPE}": cls
    for module in (primitives, operations, transforms, grid)
    for cls in vars(module).values()
    if isinstance(cls, type) and issubclass(cls, Node) and cls.TYPE
}


class SceneError(ValueError):
    """A malformed SDF scene description; the message names node and parameter."""


@functools.cache
def parameter_names(cls):
    """The properties a node element of ``cls`` takes: its parameters, the
    options its constructor names besides them (keywords with a default,
    but its children: a grid leaf's ``filename``, ``normals``), and
    ``to_world``."""
    keywords = [name for name, p in inspect.signature(cls.__init__).parameters.items()
                if p.default is not p.empty and name != "children"]
    return tuple(dict.fromkeys([*cls.PARAMS, *keywords, "to_world"]))


def build_node(type_name, props, where):
    """Construct the core node described by ``props``.

    ``where`` names the element for error messages (its id or position).
    """
    cls = NODE_TYPES[type_name]
    children, params, to_world = [], {}, None
    for key in props.keys():
        value = props[key]
        if isinstance(value, NodePlugin):
            children.append(value.node)
        elif isinstance(value, mi.Object):
            raise SceneError(f"{type_name} {where}: child '{key}' is a "
                             f"{value.class_name()}, not an SDF node (sdf_*)")
        elif key == "to_world" and cls is not Transform:
            to_world = value
        elif key not in parameter_names(cls):
            raise SceneError(f"{type_name} {where}: unknown parameter '{key}'; expected "
                             f"{', '.join(parameter_names(cls))}")
        else:
            check = cls.PARAMS.get(key, (None,))[0]
            params[key] = value if check is None else values.kind_of(check).from_properties(value)
    lo, hi = cls.ARITY
    if len(children) < lo or (hi is not None and len(children) > hi):
        want = f"{lo}" if lo == hi else f"at least {lo}" if hi is None else f"{lo}..{hi}"
        raise SceneError(f"{type_name} {where}: expects {want} child node(s), "
                         f"got {len(children)}")
    try:
        node = cls(*children, **params)
        if to_world is not None:
            node = node.transform(to_world)
            node.places_element = True
    except (TypeError, ValueError, KeyError) as e:
        raise SceneError(f"{type_name} {where}: {e}") from None
    return node


def build_mesh_leaf(type_name, props, where):
    """The mesh leaf described by ``props`` (``filename``, ``resolution``,
    ``allow_open``, ``to_world``); ``where`` as for :func:`build_node`."""
    given = {key: props[key] for key in props.keys()}
    for key, value in given.items():
        if isinstance(value, mi.Object):
            raise SceneError(f"{type_name} {where}: takes no child nodes, got '{key}'")
        if key not in MESH_LEAF_PARAMS:
            raise SceneError(f"{type_name} {where}: unknown parameter '{key}'; expected "
                             f"{', '.join(MESH_LEAF_PARAMS)}")
    if "filename" not in given:
        raise SceneError(f"{type_name} {where}: missing required parameter 'filename'")
    try:
        node = mesh_leaf.from_mesh(
            given["filename"], given.get("resolution", mesh_leaf.DEFAULT_RESOLUTION),
            given.get("allow_open", False))
        if "to_world" in given:
            node = node.transform(given["to_world"])
            node.places_element = True
    except (TypeError, ValueError, ImportError) as e:  # (ImportError: the mesh extra)
        raise SceneError(f"{type_name} {where}: {e}") from None
    return node


#: The properties of ``sdf_mesh``.
MESH_LEAF_PARAMS = ("filename", "resolution", "allow_open", "to_world")
#: Scene-format name -> builder of a leaf that a factory makes (no class of its own).
MADE_LEAVES = {"sdf_mesh": build_mesh_leaf}
#: Every node plugin's name: the node classes' and the made leaves'.
TYPE_NAMES = sorted({*NODE_TYPES, *MADE_LEAVES})


class NodePlugin(mi.Texture):
    """Carries one core SDF node from the scene parser to the ``sdf`` shape.

    It is not a texture to be looked up; its only job is construction."""

    def __init__(self, type_name, props):
        super().__init__(props)
        where = f"'{props.id()}'" if props.id() else "(unnamed)"
        self.node = MADE_LEAVES.get(type_name, build_node)(type_name, props, where)
        # (Mitsuba's dict loader gives a nested dict's key as its id.)
        if props.id() and not validate.POSITIONAL_KEY.fullmatch(props.id()):
            try:
                self.node.named(props.id())
            except (TypeError, ValueError) as e:
                raise SceneError(f"{type_name} {where}: {e}") from None

    def to_string(self):
        return f"NodePlugin[{self.node!r}]"


def register():
    for type_name in TYPE_NAMES:
        mi.register_texture(type_name, lambda props, t=type_name: NodePlugin(t, props))
