"""The ``sdf_path`` integrator."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from mi_sdf.plugins.integrators.base import SDFSamplingIntegrator
from mi_sdf.plugins.integrators.paths import Pass, Paths


class SDFPathIntegrator(SDFSamplingIntegrator):
    r"""
    .. _integrator-sdf_path:

    SDF-aware path tracer (:monosp:`sdf_path`)
    ------------------------------------------

    .. pluginparameters::

     * - max_depth
       - |int|
       - Longest path depth (-1: unbounded, as in Mitsuba's ``path``). 1
         shows only directly visible emitters, 2 direct illumination.
         (Default: 6)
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

    NAME = "sdf_path"

    def __init__(self, props):
        super().__init__(props)
        self.paths = Paths(self.NAME, self)

    def sample(self, scene, sampler, ray, medium=None, active=True):
        self.paths.configure(self)
        state = self.paths.trace(Pass.of(dr.ADMode.Primal, self.prepared(scene), sampler), ray,
                                 mi.Spectrum(0.0), mi.Spectrum(0.0), active)
        return state.L, state.valid, []


def register():
    mi.register_integrator("sdf_path", lambda props: SDFPathIntegrator(props))
