"""The ``sdf_path`` integrator."""

from __future__ import annotations

import functools

import drjit as dr
import mitsuba as mi
from mitsuba.ad.integrators.common import mis_weight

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
    Mitsuba's own shapes. Rays refracted into an SDF trace its inside.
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

    @dr.syntax
    def sample(self, scene, sampler, ray, medium=None, active=True):
        # Decided per scene before tracing: only the effects it calls for.
        plan = ScenePlan(scene, self.max_depth)
        tracer = SceneTracer(scene, plan)
        # (The sampler is passed in the loop body by name, so that the loop
        # carries its random state from one iteration to the next.)
        vertex = functools.partial(self._vertex, scene, tracer, plan.emitter_sampling)

        state = (mi.Ray3f(ray), mi.UInt32(0), mi.Spectrum(0.0), mi.Spectrum(1.0), mi.Float(1.0),
                 mi.Bool(active), mi.Bool(False), dr.zeros(mi.SurfaceInteraction3f),
                 mi.Float(1.0), mi.Bool(True))
        if dr.hint(plan.unrolled, mode="scalar"):
            # Direct lighting (or only visible emitters): at most two
            # vertices, unrolled, with no bounce loop; the last one only adds
            # the emission its ray finds.
            for k in range(self.max_depth):
                state = vertex(sampler, state, last=k == self.max_depth - 1)
        else:
            while dr.hint(state[5], label="sdf_path"):
                state = vertex(sampler, state, last=False)
        return state[2], state[6], []

    def _vertex(self, scene, tracer, emitter_sampling, sampler, state, last):
        """One path vertex: emission found there (MIS-weighted against light
        sampling), then, unless ``last``, light sampling with a shadow ray
        that sees SDFs, the BSDF sample to continue with and Russian
        roulette. Random numbers are drawn in the order of Mitsuba's
        ``path``, so that the same seed gives the same paths."""
        ray, depth, L, beta, eta, active, valid_ray, prev_si, prev_bsdf_pdf, prev_bsdf_delta = state
        hit = tracer.ray_intersect(ray, active)
        si = hit.si

        # ---- emission found by the BSDF-sampled ray (MIS with emitter sampling)
        emitter = si.emitter(scene)
        # Masks keep the emitter's virtual calls off lanes that hit none.
        active_hit_em = active & (emitter != None) & ~(self.hide_emitters & (depth == 0))  # noqa: E711
        ds = mi.DirectionSample3f(scene, si, prev_si)
        em_pdf = scene.pdf_emitter_direction(prev_si, ds, active_hit_em & ~prev_bsdf_delta)
        mis_bsdf = dr.select(prev_bsdf_delta, 1.0, mis_weight(prev_bsdf_pdf, em_pdf))
        L += dr.select(active_hit_em,
                       beta * mis_bsdf * emitter.eval(si, active_hit_em & (prev_bsdf_pdf > 0)),
                       0.0)
        if last:
            # (Mitsuba's path samples the BSDF here with every lane masked off,
            # so only validity counts.)
            valid_ray |= active & si.is_valid()
            return (ray, depth, L, beta, eta, mi.Bool(False), valid_ray, prev_si, prev_bsdf_pdf,
                    prev_bsdf_delta)

        active_next = active & si.is_valid() & (depth + 1 < self.max_depth)
        bsdf = si.bsdf(ray)
        bsdf_ctx = mi.BSDFContext()

        # ---- emitter sampling, with a shadow ray that sees SDFs
        if emitter_sampling:
            active_em = active_next & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
            ds, em_weight = scene.sample_emitter_direction(si, sampler.next_2d(), False,
                                                           active_em)
            sample_1, sample_2 = sampler.next_1d(), sampler.next_2d()
            active_em &= ds.pdf != 0.0
            shadow = tracer.spawn_ray_to(hit, ds.p)
            active_em &= ~tracer.ray_test(shadow, active_em)
            wo = si.to_local(ds.d)
            bsdf_val, bsdf_pdf, bsdf_sample, bsdf_weight = bsdf.eval_pdf_sample(
                bsdf_ctx, si, wo, sample_1, sample_2, active_next)
            mis_em = dr.select(ds.delta, 1.0, mis_weight(ds.pdf, bsdf_pdf))
            L += dr.select(active_em, beta * em_weight * bsdf_val * mis_em, 0.0)
        else:
            sample_1, sample_2 = sampler.next_1d(), sampler.next_2d()
            bsdf_sample, bsdf_weight = bsdf.sample(bsdf_ctx, si, sample_1, sample_2, active_next)

        # ---- continue along the BSDF sample
        ray = tracer.spawn_ray(hit, si.to_world(bsdf_sample.wo))
        beta *= bsdf_weight
        eta *= bsdf_sample.eta
        valid_ray |= active & si.is_valid() & \
            ~mi.has_flag(bsdf_sample.sampled_type, mi.BSDFFlags.Null)
        prev_bsdf_delta = mi.has_flag(bsdf_sample.sampled_type, mi.BSDFFlags.Delta)

        depth = depth + dr.select(si.is_valid(), 1, 0)
        beta_max = dr.max(mi.unpolarized_spectrum(beta))
        rr_active = depth >= self.rr_depth
        rr_prob = dr.minimum(beta_max * dr.square(eta), 0.95)
        rr_continue = sampler.next_1d() < rr_prob
        beta = dr.select(rr_active, beta * dr.rcp(dr.maximum(rr_prob, 1e-30)), beta)
        active = active_next & (~rr_active | rr_continue) & (beta_max != 0.0)
        return (ray, depth, L, beta, eta, active, valid_ray, si, bsdf_sample.pdf,
                prev_bsdf_delta)

    def aov_names(self):
        return []

    def to_string(self):
        return (f"SDFPathIntegrator[max_depth={self.max_depth}, rr_depth={self.rr_depth}, "
                f"hide_emitters={self.hide_emitters}]")


def register():
    mi.register_integrator("sdf_path", lambda props: SDFPathIntegrator(props))
