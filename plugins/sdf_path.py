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
        self.max_depth = props.get("max_depth", 6)
        self.rr_depth = props.get("rr_depth", 5)
        self.hide_emitters = props.get("hide_emitters", False)
        for name in ("max_depth", "rr_depth"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < -1 or (name == "rr_depth" and value < 1):
                raise ValueError(f"sdf_path: parameter '{name}' must be an integer "
                                 f"{'>= 1' if name == 'rr_depth' else '>= -1'}, got {value!r}")
        self.max_depth = self.max_depth if self.max_depth >= 0 else 2 ** 31 - 1
        self.paths = Paths("sdf_path", self.max_depth, self.rr_depth, self.hide_emitters)

    def sample(self, scene, sampler, ray, medium=None, active=True):
        # Decided per scene before tracing: only the effects it calls for.
        plan = ScenePlan(scene, self.max_depth)
        for shape in plan.sdfs:
            if shape.requires_grad():
                raise ValueError(f"sdf_path: the parameters of sdf shape '{shape.id()}' have "
                                 f"gradients enabled, which sdf_path does not compute; "
                                 f"render with the differentiable 'sdf_prb' integrator")
        state = self.paths.trace(dr.ADMode.Primal, scene, SceneTracer(scene, plan), plan,
                                 sampler, ray, mi.Spectrum(0.0), mi.Spectrum(0.0), active)
        return state.L, state.valid, []

    def aov_names(self):
        return []

    def to_string(self):
        return (f"SDFPathIntegrator[max_depth={self.max_depth}, rr_depth={self.rr_depth}, "
                f"hide_emitters={self.hide_emitters}]")


def register():
    mi.register_integrator("sdf_path", lambda props: SDFPathIntegrator(props))
