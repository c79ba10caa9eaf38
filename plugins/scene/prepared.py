"""What one render of a scene reads besides the scene itself: the plan, the
ray queries, the boundary geometry of gradients and the SDF lights, made on
the host before any kernel is traced.

The integrators make them in ``sample()`` (:func:`for_render`), once per
render. A frozen render (:mod:`mi_sdf.apps.frozen`) makes them *outside* its
frozen function instead and hands their Dr.Jit arrays (node parameters,
constants derived from them, the queries' per-placement arrays, the lights'
bounding cones) to ``dr.freeze`` as inputs (:func:`kernel_inputs`): a replay
then reads this call's values, not the recorded call's. (Inside a frozen
function, arrays made from host data cannot be recorded: Dr.Jit refuses
them, or aborts when one made from numpy memory is freed.)
"""

import contextlib

import drjit as dr
import mitsuba as mi

from mi_sdf.plugins.scene.boundary import BoundaryGeometry
from mi_sdf.plugins.scene.lights import SDFLights
from mi_sdf.plugins.scene.plan import ScenePlan
from mi_sdf.plugins.scene.queries import SceneQueries

#: The scenes prepared for the frozen call in progress: (scene, integrator)
#: -> PreparedScene.
_ACTIVE = {}


class PreparedScene:
    """The plan, ray queries (:class:`~.queries.SceneQueries`), boundary
    geometry (:class:`~.boundary.BoundaryGeometry`) and lights of
    rendering ``scene`` with ``integrator``, their kernel inputs made now."""

    def __init__(self, scene, integrator):
        self.scene, self.integrator = scene, integrator
        self.plan = ScenePlan(scene, getattr(integrator, "max_depth", None),
                              getattr(integrator, "tables", None))
        self.queries = SceneQueries(scene, self.plan)
        self.boundary = BoundaryGeometry(self.queries)
        self.lights = SDFLights(scene, self.queries)
        band = getattr(integrator, "band", None)
        if band is not None and not self.plan.instanced:
            # sdf_prb's derivative passes: the silhouettes' constants too.
            self.boundary.prepare_silhouettes(band)


def for_render(scene, integrator):
    """The :class:`PreparedScene` of this render: the one a frozen call
    prepared for ``scene`` and ``integrator``, else a new one."""
    prepared = _ACTIVE.get((id(scene), id(integrator)))
    if prepared is not None and prepared.scene is scene and prepared.integrator is integrator:
        return prepared
    return PreparedScene(scene, integrator)


def active_for(scene):
    """The :class:`PreparedScene` a frozen call in progress prepared for
    ``scene`` (with whichever integrator), else None."""
    return next((prepared for prepared in _ACTIVE.values() if prepared.scene is scene), None)


@contextlib.contextmanager
def active(prepared):
    """Integrators rendering ``prepared.scene`` use ``prepared`` meanwhile."""
    key = (id(prepared.scene), id(prepared.integrator))
    _ACTIVE[key] = prepared
    try:
        yield prepared
    finally:
        _ACTIVE.pop(key, None)


def kernel_inputs(prepared):
    """Every Dr.Jit array that ``prepared``'s queries, boundary geometry and
    lights read, found by walking their attributes (node trees, their kernel
    values and derived constants, the queries' arrays), in a stable order:
    the inputs that
    ``dr.freeze`` cannot see through the scene (Python objects that are no
    Dr.Jit trees). Mitsuba's own objects are left out: freeze traverses
    them through the scene. So are the shapes whose values reach the
    kernels through their group's arrays only
    (:meth:`~.queries.SceneQueries.shapes_read`): as inputs they would be
    read by no kernel, and each costs every frozen call its share of finding
    and checking the inputs."""
    read = {id(shape) for shape in prepared.queries.shapes_read()}
    unread = [shape for shape in prepared.queries.sdfs if id(shape) not in read]
    return arrays_in([prepared.queries.sdfs, vars(prepared.queries), vars(prepared.boundary),
                      prepared.lights.lights], skip=unread)


def arrays_in(roots, skip=()):
    """Every Dr.Jit array held by ``roots`` (:func:`kernel_inputs`' walk:
    Python objects' attributes, containers, Dr.Jit structs; Mitsuba's
    objects left out, but for a Python plugin's attributes), each once, in
    a stable order, apart from what ``skip`` holds."""
    found = []
    seen = {id(x): x for x in skip}

    def walk(x):
        if id(x) in seen or x is None or isinstance(x, (bool, int, float, str)):
            return
        seen[id(x)] = x  # (kept: a temporary's id may come again)
        if dr.is_array_v(x):
            if dr.is_jit_v(x):
                found.append(x)
        elif hasattr(type(x), "DRJIT_STRUCT"):  # transforms, rays, frames, ...
            for name in type(x).DRJIT_STRUCT:
                walk(getattr(x, name))
        elif isinstance(x, mi.BoundingBox3f):  # (no DRJIT_STRUCT)
            walk([x.min, x.max])
        elif isinstance(x, dict):
            for value in x.values():
                walk(value)
        elif isinstance(x, (list, tuple)):
            for value in x:
                walk(value)
        elif isinstance(x, mi.Object):
            if hasattr(x, "__dict__"):  # a Python plugin (the sdf shape): its nodes
                walk(vars(x))
        elif hasattr(x, "__dict__"):
            walk(vars(x))

    walk(roots)
    return found
