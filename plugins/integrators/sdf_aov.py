"""The ``sdf_aov`` integrator."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from mi_sdf.plugins.integrators.base import SDFSamplingIntegrator

#: channel name -> (component names, function of (hit, ray) -> list of Floats)
CHANNELS = {
    "depth": (("depth.T",), lambda h, r: [dr.select(h.si.is_valid(), h.si.t, 0.0)]),
    "position": (("position.X", "position.Y", "position.Z"),
                 lambda h, r: [dr.select(h.si.is_valid(), h.si.p[i], 0.0) for i in range(3)]),
    "normal": (("normal.X", "normal.Y", "normal.Z"),
               lambda h, r: [dr.select(h.si.is_valid(), h.si.sh_frame.n[i], 0.0)
                             for i in range(3)]),
    "uv": (("uv.U", "uv.V"),
           lambda h, r: [dr.select(h.si.is_valid(), h.si.uv[i], 0.0) for i in range(2)]),
    # UV partials with respect to screen space, from the camera ray's
    # differentials, as Mitsuba's ``aov`` computes them (its only users in
    # Mitsuba 3: its textures filter without them).
    "duv_dx": (("duv_dx.U", "duv_dx.V"), lambda h, r: _uv_partials(h, r, 0)),
    "duv_dy": (("duv_dy.U", "duv_dy.V"), lambda h, r: _uv_partials(h, r, 1)),
    "iterations": (("iterations.Y",), lambda h, r: [mi.Float(h.iterations)]),
    "residual": (("residual.Y",), lambda h, r: [h.residual]),
}


def _uv_partials(hit, ray, axis):
    si = mi.SurfaceInteraction3f(hit.si)
    si.compute_uv_partials(ray)  # (zero without differentials, or off the surface)
    duv = si.duv_dx if axis == 0 else si.duv_dy
    return [dr.select(si.is_valid(), duv[i], 0.0) for i in range(2)]


class SDFAOVIntegrator(SDFSamplingIntegrator):
    r"""
    .. _integrator-sdf_aov:

    SDF arbitrary output variables (:monosp:`sdf_aov`)
    --------------------------------------------------

    .. pluginparameters::

     * - aovs
       - |string|
       - Comma-separated channels among ``depth``, ``position``, ``normal``,
         ``uv``, ``duv_dx``, ``duv_dy`` (as Mitsuba's ``aov`` names them),
         ``iterations`` and ``residual``. (Default: all of them)

    Primary-ray quantities of scenes with ``sdf`` shapes. ``iterations`` is
    the work tracing spent on the pixel's ray, in evaluations of the whole
    tree (ray-CSG's closed-form intervals and leaf marches count by their
    primitives), the picture of where set operations slow tracing down; ``residual``
    is |f| at the SDF hit. The colour channels hold the shading normal
    mapped to [0, 1] (its mean in spectral and mono variants; black where the
    ray escapes). Only the requested channels are computed.
    """

    NAME = "sdf_aov"
    PATH_SETTINGS = False
    # (Its channels are the camera rays' hits, values that parameters with
    # gradients leave as they are.)
    REFUSES_GRADIENTS = False

    def __init__(self, props):
        super().__init__(props)
        names = [s.strip() for s in props.get("aovs", ",".join(CHANNELS)).split(",") if s.strip()]
        unknown = [n for n in names if n not in CHANNELS]
        if unknown or not names:
            raise ValueError(f"sdf_aov: parameter 'aovs' has unknown channel(s) {unknown}; "
                             f"choose among {list(CHANNELS)}")
        self.channels = names

    def sample(self, scene, sampler, ray, medium=None, active=True):
        # (Camera rays: coherent, as Mitsuba's aov traces them.)
        hit = self.prepared(scene).queries.ray_intersect(mi.Ray3f(ray), active, coherent=True)
        valid = hit.si.is_valid()
        colour = dr.select(valid, hit.si.sh_frame.n * 0.5 + 0.5, 0.0)
        if not mi.is_rgb:  # spectral / mono variants: the grey level
            colour = (colour.x + colour.y + colour.z) / 3.0
        aovs = [x for name in self.channels for x in CHANNELS[name][1](hit, ray)]
        return mi.Spectrum(colour), mi.Bool(True), aovs

    def aov_names(self):
        return [c for name in self.channels for c in CHANNELS[name][0]]

    def to_string(self):
        return f"SDFAOVIntegrator[aovs={self.channels}]"


def register():
    mi.register_integrator("sdf_aov", lambda props: SDFAOVIntegrator(props))
