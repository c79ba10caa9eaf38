"""The ``sdf_path`` integrator."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .paths import Paths
from .plan import ScenePlan
from .resolve import SceneTracer


class SDFPathIntegrator(mi.SamplingIntegrator):
    r"""
    .. _integrator-sdf_path:

    SDF-aware path tracer (:monosp:`sdf_path`)
    ------------------------------------------

    .. pluginparameters::

     * - max_depth
       - |int|
       - Longest path depth (-1: unbounded). 1 shows only directly visible
         emitters, 2 direct illumination. (Default: 6)
     * - rr_depth
       - |int|
       - Depth at which Russian roulette starts. (Default: 5)
     * - hide_emitters
       - |bool|
       - Hide directly visible emitters. (Default: |false|)

    A unidirectional path tracer with emitter sampling and multiple importance
    sampling, following Mitsuba's ``path`` integrator, in which every ray
    query (camera, bounce and shadow rays) sees ``sdf`` shapes as well as
    Mitsuba's own shapes. Rays refracted into an SDF trace its inside. Its
    paths are those of the differentiable ``sdf_prb`` (:mod:`.paths`), which
    renders the same image.
    """

    def __init__(self, props):
        super().__init__(props)
        self.max_depth, self.rr_depth, self.hide_emitters = path_settings("sdf_path", props)
        self.paths = Paths("sdf_path", self.max_depth, self.rr_depth, self.hide_emitters)

    def sample(self, scene, sampler, ray, medium=None, active=True):
        # Decided per scene before tracing: only the effects it calls for.
        plan = ScenePlan(scene, self.max_depth)
        refuse_gradients(plan, "sdf_path")
        state = self.paths.trace(dr.ADMode.Primal, scene, SceneTracer(scene, plan), plan,
                                 sampler, ray, mi.Spectrum(0.0), mi.Spectrum(0.0), active)
        return state.L, state.valid, []

    def aov_names(self):
        return []

    def to_string(self):
        return (f"SDFPathIntegrator[max_depth={self.max_depth}, rr_depth={self.rr_depth}, "
                f"hide_emitters={self.hide_emitters}]")


def path_settings(name, props):
    """(max_depth, rr_depth, hide_emitters) of path tracer ``name``, checked;
    max_depth -1 (unbounded) becomes the largest depth."""
    max_depth, rr_depth = props.get("max_depth", 6), props.get("rr_depth", 5)
    for key, value, low in (("max_depth", max_depth, -1), ("rr_depth", rr_depth, 1)):
        if not isinstance(value, int) or value < low:
            raise ValueError(f"{name}: parameter '{key}' must be an integer >= {low}, "
                             f"got {value!r}")
    return (max_depth if max_depth >= 0 else 2 ** 31 - 1), rr_depth, \
        props.get("hide_emitters", False)


def refuse_gradients(plan, name):
    """Integrator ``name`` computes no derivatives: an SDF whose parameters
    carry gradients is an error, not a silent zero."""
    for shape in plan.sdfs:
        if shape.requires_grad():
            raise ValueError(f"{name}: the parameters of sdf shape '{shape.id()}' have "
                             f"gradients enabled, which {name} does not compute; "
                             f"render with the differentiable 'sdf_prb' integrator")


def register():
    mi.register_integrator("sdf_path", lambda props: SDFPathIntegrator(props))
