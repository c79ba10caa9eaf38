"""The ``sdf_path`` integrator."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from mi_sdf.plugins.integrators.integrator_settings import path_settings, refuse_gradients
from mi_sdf.plugins.integrators.paths import Pass, Paths
from mi_sdf.plugins.scene.prepared import for_render
from mi_sdf.plugins.scene.placements import TableCache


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
        self.paths = Paths("sdf_path", self)
        self.tables = TableCache()  # (the scene's placements, kept between renders)

    def sample(self, scene, sampler, ray, medium=None, active=True):
        self.paths.configure(self)
        # Decided per scene before tracing: only the effects it calls for.
        prepared = for_render(scene, self)
        plan = prepared.plan
        refuse_gradients(plan, "sdf_path")
        state = self.paths.trace(Pass.of(dr.ADMode.Primal, prepared, sampler), ray,
                                 mi.Spectrum(0.0), mi.Spectrum(0.0), active)
        return state.L, state.valid, []

    def aov_names(self):
        return []

    def to_string(self):
        return (f"SDFPathIntegrator[max_depth={self.max_depth}, rr_depth={self.rr_depth}, "
                f"hide_emitters={self.hide_emitters}]")


def register():
    mi.register_integrator("sdf_path", lambda props: SDFPathIntegrator(props))
