"""Frozen re-renders: repeated renders of one scene without re-tracing the
Python of the integrators, through Dr.Jit's ``dr.freeze``.

    render = mi_sdf.apps.frozen.FrozenRender(scene)       # or (scene, integrator=...)
    img = render(spp=16, seed=0)                     # traced and recorded
    img = render(spp=16, seed=1)                     # replayed: no Python tracing

    @mi_sdf.apps.frozen.freeze                            # any function of a scene
    def step(scene, params, ref):                    # (an optimisation step)
        loss = dr.mean(dr.square(mi.render(scene, params, spp=4) - ref), axis=None)
        dr.backward(loss)
        return loss

How ``dr.freeze`` decides (Dr.Jit 1.5): each call traverses the inputs
(Dr.Jit arrays, containers, Mitsuba objects such as the scene with their
Dr.Jit members, and the ``__dict__`` of Python plugins); their *layout*
(types, container lengths, Python values, which arrays are literals or of
width 1, AD status) is the key of a recording. A call whose layout has a
recording replays its kernels on this call's arrays; any other re-traces.
So a new value of a scene parameter (``params.update()``) replays, a new
seed replays when it is an opaque ``mi.UInt32``, and a different ``spp``
(a Python int), another scene or integrator, a changed plan (a new
emitter, a BSDF that transmits) or changed tracing settings re-trace.

What the sdf shapes' kernels read beyond the scene (node parameters held
by Python node trees, the constants derived from them, the tracer's and
the lights' arrays) is invisible to that traversal, and arrays made from
host data inside a frozen function cannot be recorded. So each call makes
them first, outside the frozen function
(:class:`mi_sdf.plugins.scene.prepared.PreparedScene`), passes them in as
inputs, and the integrators use them (never stale: a replay reads this
call's values). The node trees' :meth:`~mi_sdf.core.node.Node.structure` is in
the key too: a change that picks other code re-traces.

Mitsuba's film and sampler create their state on the first render, which
changes the layout once: the first two calls of a new scene record, later
calls replay (``recordings`` counts). Frozen and plain renders of one seed
agree to float rounding, not bit for bit, with a filter wider than a pixel
(Mitsuba's default Gaussian): samples splat into neighbouring pixels by
atomic adds, whose order differs from run to run across threads; with a box
filter, or one thread, they are equal bit for bit.
"""

from __future__ import annotations

import contextlib
import gc
from typing import TYPE_CHECKING

import drjit as dr

if TYPE_CHECKING:  # (Mitsuba is imported where the variant is set)
    import mitsuba as mi

#: How dr.freeze's message begins when the function raised while recording.
_RECORDING_FAILED = "record(): error encountered while recording"

#: dr.freeze warns when a function was recorded more often than this.
WARN_AFTER = 8


def _structure(prepared):
    return tuple((shape.root.structure(), tuple(sorted(shape.settings.items())))
                 for shape in prepared.queries.sdfs)


class Frozen:
    """``fn(scene, *args, **kwargs)`` frozen with ``dr.freeze``, the sdf
    shapes' kernel inputs prepared outside it on every call (see the
    module). ``integrator``: the one ``fn`` renders with (default: the
    scene's). ``recordings``: how often ``fn`` was traced."""

    def __init__(self, fn, integrator=None):
        self.fn, self.integrator = fn, integrator

        def inner(scene, tracer_scene, inputs, structure, args, kwargs):
            # (inputs and the tracer's own scene of the meshes: read by the
            # kernels)
            return fn(scene, *args, **kwargs)
        self._frozen = dr.freeze(inner, warn_after=WARN_AFTER)

    def __call__(self, scene, *args, **kwargs):
        from mi_sdf.plugins.scene import prepared as p
        integrator = self.integrator or scene.integrator()
        prepared = p.PreparedScene(scene, integrator)
        with p.active(prepared), _no_garbage_collection():
            try:
                return self._frozen(scene, prepared.queries.mesh_scene,
                                    p.kernel_inputs(prepared), _structure(prepared),
                                    args, kwargs)
            except RuntimeError as e:
                # dr.freeze wraps what ``fn`` raised while it recorded: the
                # caller gets ``fn``'s own exception (a ValueError naming a
                # parameter, a KeyboardInterrupt), as without freezing.
                if e.__cause__ is not None and str(e).startswith(_RECORDING_FAILED):
                    raise e.__cause__ from None
                raise

    @property
    def recordings(self):
        return self._frozen.n_recordings


@contextlib.contextmanager
def _no_garbage_collection():
    """No cyclic garbage collection while a frozen function may record:
    Mitsuba objects freed then (a scene, its Embree data) release memory
    through a host callback, which Dr.Jit cannot record and which aborts
    the process."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def freeze(fn=None, *, integrator=None):
    """Decorator: ``fn(scene, ...)`` as a :class:`Frozen` function
    (``@freeze`` or ``@freeze(integrator=...)``)."""
    if fn is None:
        return lambda f: Frozen(f, integrator)
    return Frozen(fn, integrator)


class FrozenRender:
    """Renders ``scene`` from ``sensor`` (index or sensor) with
    ``integrator`` (default: the scene's) through one frozen function:
    ``render(spp, seed)`` -> ``mi.TensorXf``, as ``mi.render(scene,
    sensor=..., integrator=..., spp=spp, seed=seed)``. The seed is passed as
    an opaque Dr.Jit value, so that a new seed replays. The CLI's passes
    and ``mi-sdf sweep`` frames render through it."""

    def __init__(self, scene: mi.Scene, sensor: int | mi.Sensor = 0,
                 integrator: mi.Integrator | None = None) -> None:
        import mitsuba as mi
        self.scene, self.sensor = scene, sensor
        self.integrator = integrator or scene.integrator()

        def render(scene, sensor, integrator, seed, spp):
            return mi.render(scene, sensor=sensor, integrator=integrator, seed=seed, spp=spp)
        self._frozen = Frozen(render, self.integrator)

    def __call__(self, spp: int, seed: int | mi.UInt32 = 0) -> mi.TensorXf:
        """The image ``mi.render`` gives for ``spp`` samples per pixel and
        ``seed``. A new seed replays the recording; a new ``spp`` (a Python
        int, part of the recording's key) records anew. ValueError for an
        ``spp`` that is no integer >= 1."""
        import mitsuba as mi
        if not isinstance(spp, int) or spp < 1:
            raise ValueError(f"FrozenRender: spp must be an integer >= 1, got {spp!r}")
        seed = dr.opaque(mi.UInt32, seed) if isinstance(seed, int) else seed
        return self._frozen(self.scene, self.sensor, self.integrator, seed, spp)

    @property
    def recordings(self) -> int:
        """How often the render was traced (recorded) so far."""
        return self._frozen.recordings
