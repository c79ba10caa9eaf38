"""The scene that this package's ray queries hand to Embree: the user's
meshes without the ``sdf`` shapes' proxies, made directly by the plugin
manager and kept until the scene's shapes or a mesh's buffers change."""

import mitsuba as mi

from mi_sdf.plugins.scene.instances import mesh_shapes


def cached_tracer_scene(scene, holder=None):
    """The shapes this package's ray queries hand to Embree
    (:func:`~.instances.mesh_shapes`: the user's meshes, shapegroups
    rebuilt without sdf shapes) and :func:`tracer_scene` of them, kept on
    ``holder`` (the integrator's :class:`~.placements.TableCache`: it goes
    with the integrator, and so with the scene) and made again only when
    ``scene``'s shapes or a mesh's buffers changed (a parameter update gives
    a mesh new ones, which its Embree geometry must see). Made anew per
    render, the scene and the shapegroups and instances made for it made
    every frozen render (:mod:`mi_sdf.apps.frozen`) record again: Mitsuba
    objects are among its inputs. Without a holder (a plan made outside an
    integrator), made anew."""
    key = _key(scene)
    held = getattr(holder, "tracer_scene", None)
    if held is not None and held[0] == key:
        return held[1]
    shapes = mesh_shapes(scene)
    made = (shapes, tracer_scene(scene, shapes))
    if holder is not None:
        holder.tracer_scene = (key, made)
    return made


def is_current(scene, holder):
    """Would :func:`cached_tracer_scene` give ``scene`` the one ``holder``
    keeps (nothing to make)?"""
    return is_current_for(id(scene), scene.shapes(), holder)


def is_current_for(scene_id, shapes, holder):
    """:func:`is_current` for the scene of id ``scene_id`` holding ``shapes``
    (what is kept of a scene, without the scene)."""
    held = getattr(holder, "tracer_scene", None)
    return held is not None and held[0] == _key_of(scene_id, shapes)


def _key(scene):
    return _key_of(id(scene), scene.shapes())


def _key_of(scene_id, shapes):
    """What the tracer's scene of a scene is made from: its shapes and the
    meshes' buffers. (What is kept holds the shapes: their ids stay theirs
    while it lives.)"""
    def buffers(shape):
        # (Not an sdf shape's: its proxy, refit on updates, is not in there.)
        if isinstance(shape, mi.Mesh) and not hasattr(shape, "root"):
            return shape.vertex_positions_buffer().index, shape.faces_buffer().index
        return None
    return scene_id, tuple((id(shape), buffers(shape)) for shape in shapes)


def tracer_scene(scene, shapes):
    """A scene of ``shapes`` (the user's shape objects: the same meshes, so
    that hits report them, their BSDFs and emitters), for the ray queries of
    this package's integrators, which must not hit the proxies. Made
    directly by the plugin manager: the loader would merge meshes that
    share a BSDF into new ones. (Each Embree geometry refers to its mesh's
    own buffers: :func:`cached_tracer_scene` makes it again when they change.)"""
    props = mi.Properties("scene")
    for k, shape in enumerate(shapes):
        props[f"shape_{k}"] = shape
    return mi.PluginManager.instance().create_object(props)
