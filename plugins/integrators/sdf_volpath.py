"""The ``sdf_volpath`` integrator: Mitsuba's ``volpath`` with SDF shapes."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
from mitsuba.python.ad.integrators.common import mis_weight
from mitsuba.python.ad.integrators.prbvolpath import index_spectrum

from mi_sdf.plugins.integrators.base import SDFSamplingIntegrator
from mi_sdf.plugins.scene.queries import Hit


class VolumeState:
    """What one path carries from event to event (the loop state). ``si``
    and ``offset`` are the nearest surface ahead (kept while the path moves
    through a medium by null collisions); ``prev`` is the last real
    scattering event (surface or medium), ``prev_pdf`` the pdf of the
    direction sampled there."""
    DRJIT_STRUCT = {
        "ray": mi.Ray3f, "depth": mi.UInt32, "L": mi.Spectrum, "β": mi.Spectrum,
        "η": mi.Float, "active": mi.Bool, "valid": mi.Bool,
        "si": mi.SurfaceInteraction3f, "offset": mi.Float, "needs_intersection": mi.Bool,
        "medium": mi.MediumPtr, "prev": mi.Interaction3f, "prev_pdf": mi.Float,
        "specular_chain": mi.Bool,
    }

    def __init__(self, ray=None, medium=None, active=None, valid=None, hide_emitters=False):
        if ray is None:
            return  # (Dr.Jit builds empty instances)
        self.ray, self.depth = mi.Ray3f(ray), mi.UInt32(0)
        self.L, self.β, self.η = mi.Spectrum(0.0), mi.Spectrum(1.0), mi.Float(1.0)
        self.active, self.valid = mi.Bool(active), mi.Bool(valid)
        self.si, self.offset = dr.zeros(mi.SurfaceInteraction3f), mi.Float(0.0)
        self.needs_intersection = mi.Bool(True)
        self.medium = mi.MediumPtr(medium) if medium is not None else dr.zeros(mi.MediumPtr)
        self.prev, self.prev_pdf = dr.zeros(mi.Interaction3f), mi.Float(1.0)
        self.specular_chain = mi.Bool(active) & (not hide_emitters)


class SDFVolpathIntegrator(SDFSamplingIntegrator):
    r"""
    .. _integrator-sdf_volpath:

    SDF-aware volumetric path tracer (:monosp:`sdf_volpath`)
    --------------------------------------------------------

    .. pluginparameters::

     * - max_depth
       - |int|
       - Longest path depth (-1: unbounded, as in Mitsuba's ``volpath``):
         surface and medium scattering events count, null interfaces and
         null collisions do not. 1 shows only directly visible emitters, 2
         direct illumination. (Default: 6)
     * - rr_depth
       - |int|
       - Depth after which Russian roulette starts. (Default: 5)
     * - hide_emitters
       - |bool|
       - Hide directly visible emitters. (Default: |false|)

    Mitsuba's ``volpath`` (free-flight sampling of one colour channel, delta
    tracking through heterogeneous media, emitter sampling with MIS from
    surfaces and from medium scattering events, shadow rays that pass null
    interfaces and attenuate through media) in which every ray query sees
    ``sdf`` shapes as well as Mitsuba's own shapes. The ``interior`` and
    ``exterior`` media of an ``sdf`` shape are entered and left as on
    Mitsuba's shapes; give it a ``null`` BSDF for an index-matched boundary
    (a fog volume), a ``dielectric`` for a refracting one (coloured glass).

    The scene plan decides what is simulated: without media, no medium code
    is generated; null collisions only for heterogeneous media; closed-form
    shadow-ray transmittance only for homogeneous ones.
    """

    NAME = "sdf_volpath"

    def sample(self, scene, sampler, ray, medium=None, active=True):
        prepared = self.prepared(scene)
        state = self.trace(scene, prepared.queries, prepared.lights, prepared.plan, sampler, ray,
                           medium, active)
        return state.L, state.valid, []

    @dr.syntax
    def trace(self, scene, queries, lights, plan, sampler, ray, medium, active):
        """Trace one path per lane from ``ray``, starting in ``medium``;
        returns its final :class:`VolumeState`. ``lights``: the scene's
        :class:`~.lights.SDFLights` (emitters on SDFs sampled too)."""
        active = mi.Bool(active)
        valid = active & (not self.hide_emitters) & (scene.environment() is not None)
        s = VolumeState(ray, medium, active, valid, self.hide_emitters)
        # One colour channel drives the free-flight distances of this path.
        channel = mi.UInt32(0)
        if dr.hint(mi.is_rgb, mode="scalar"):
            n = dr.size_v(mi.Spectrum)
            channel = mi.UInt32(dr.minimum(n * sampler.next_1d(active), n - 1))
        while dr.hint(s.active, label="sdf_volpath"):
            s = self._event(scene, queries, lights, plan, sampler, channel, s)
        return s

    def _event(self, scene, queries, lights, plan, sampler, channel, s):
        """One event of a path, as in Mitsuba's ``volpath``: Russian roulette;
        inside a medium a free-flight sample (scattering, a null collision,
        or the surface ahead); at a surface emission, emitter sampling and
        BSDF sampling."""
        β_max = dr.max(mi.unpolarized_spectrum(s.β))
        s.active &= β_max != 0.0
        q = dr.minimum(β_max * dr.square(s.η), 0.95)
        rr = s.active & (s.depth > self.rr_depth)
        s.active &= (sampler.next_1d(s.active) < q) | ~rr
        s.β = dr.select(rr, s.β * dr.rcp(dr.maximum(q, 1e-30)), s.β)
        s.active &= s.depth < self.max_depth

        in_medium = s.active & (s.medium != None) if plan.media else mi.Bool(False)  # noqa: E711
        on_surface = s.active & ~in_medium
        scatter = collided = mi.Bool(False)
        if plan.media:
            mei, collided, scatter, escaped = self._free_flight(queries, plan, sampler, channel,
                                                                s, in_medium)
            on_surface |= escaped

        self._intersect(queries, s, on_surface & s.needs_intersection)

        # Emitters hit on the way from the last real scattering event.
        emitter = s.si.emitter(scene)
        hit_emitter = on_surface & (emitter != None) & \
            ~((s.depth == 0) & self.hide_emitters)  # noqa: E711
        count_direct = (s.depth == 0) | s.specular_chain
        em_pdf = lights.pdf_direction(s.prev, mi.DirectionSample3f(scene, s.si, s.prev),
                                      hit_emitter & ~count_direct)
        mis = dr.select(count_direct, 1.0, mis_weight(s.prev_pdf, em_pdf))
        s.L += dr.select(hit_emitter, s.β * mis * emitter.eval(s.si, hit_emitter), 0.0)

        on_surface &= s.si.is_valid()
        bsdf = s.si.bsdf(s.ray)
        ctx = mi.BSDFContext()
        phase_ctx = mi.PhaseFunctionContext(sampler)
        phase = mei.medium.phase_function() if plan.media else None

        # Emitter sampling, from the surface or from the scattering event
        # (one shadow loop for both).
        nee_surface = on_surface & (s.depth + 1 < self.max_depth) & \
            mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth) if plan.emitter_sampling else \
            mi.Bool(False)
        nee_medium = mi.Bool(False)
        if plan.medium_emitter_sampling:
            sample_emitters = mei.medium.use_emitter_sampling()
            s.specular_chain = dr.select(scatter, ~sample_emitters, s.specular_chain)
            nee_medium = scatter & sample_emitters
        if plan.emitter_sampling or plan.medium_emitter_sampling:
            emitted, ds = self._sample_emitter(queries, lights, plan, sampler, channel, s,
                                               mei if plan.media else None, nee_surface,
                                               nee_medium)
            bsdf_val, bsdf_pdf = bsdf.eval_pdf(ctx, s.si, s.si.to_local(ds.d), nee_surface)
            value, pdf = bsdf_val, bsdf_pdf
            if plan.medium_emitter_sampling:
                phase_val, phase_pdf = phase.eval_pdf(phase_ctx, mei, ds.d, nee_medium)
                value = dr.select(nee_medium, phase_val, value)
                pdf = dr.select(nee_medium, phase_pdf, pdf)
            mis_em = mis_weight(ds.pdf, dr.select(ds.delta, 0.0, pdf))
            s.L += dr.select(nee_surface | nee_medium, s.β * value * mis_em * emitted, 0.0)

        if plan.media:
            self._scatter_in_medium(sampler, phase, phase_ctx, mei, s, scatter)

        self._scatter_at_surface(queries, sampler, bsdf, ctx, s, on_surface)
        s.active &= on_surface | collided
        return s

    def _free_flight(self, queries, plan, sampler, channel, s, in_medium):
        """A free-flight distance in the medium of the lanes ``in_medium``
        (their surface ahead found on the way): -> (the medium interaction,
        the lanes that collide before the surface, those of them that
        scatter, the lanes that reach the surface)."""
        mei = s.medium.sample_interaction(s.ray, sampler.next_1d(in_medium), channel, in_medium)
        # A homogeneous medium stops the ray there: trace no further.
        short = in_medium & s.medium.is_homogeneous() & mei.is_valid()
        s.ray.maxt = dr.select(short, mei.t, s.ray.maxt)
        self._intersect(queries, s, in_medium & s.needs_intersection)
        s.needs_intersection &= ~in_medium
        mei.t = dr.select(in_medium & (s.si.t < mei.t), dr.inf, mei.t)
        tr, pdf = s.medium.transmittance_eval_pdf(mei, s.si, in_medium)
        s.β = dr.select(in_medium, s.β * _ratio(tr, index_spectrum(pdf, channel)), s.β)
        escaped = in_medium & ~mei.is_valid()
        collided = in_medium & mei.is_valid()

        # A collision is real with probability σt/majorant (of the channel).
        majorant = index_spectrum(mei.combined_extinction, channel)
        u_real = sampler.next_1d(collided)  # (drawn as volpath does, also when homogeneous)
        scatter = collided
        if plan.heterogeneous:
            p_real = _ratio(index_spectrum(mei.sigma_t, channel), majorant)
            null = collided & (u_real >= p_real)
            scatter = collided & ~null
            s.β = dr.select(null, s.β * mei.sigma_n *
                            _ratio(majorant, index_spectrum(mei.sigma_n, channel)), s.β)
            s.ray.o = dr.select(null, mei.p, s.ray.o)
            s.si.t = dr.select(null, s.si.t - mei.t, s.si.t)
        s.depth += dr.select(scatter, 1, 0)
        s.prev = dr.select(scatter, mi.Interaction3f(mei), s.prev)
        s.active &= s.depth < self.max_depth
        scatter &= s.active
        s.β = dr.select(scatter, s.β * mei.sigma_s *
                        _ratio(majorant, index_spectrum(mei.sigma_t, channel)), s.β)
        s.valid |= scatter
        return mei, collided, scatter, escaped

    @staticmethod
    def _scatter_in_medium(sampler, phase, phase_ctx, mei, s, scatter):
        """A new direction from the phase function at the lanes ``scatter``."""
        u2 = sampler.next_2d(scatter)  # (drawn first, as in volpath)
        wo, weight, pdf = phase.sample(phase_ctx, mei, sampler.next_1d(scatter), u2, scatter)
        scatter &= pdf > 0.0
        s.ray = dr.select(scatter, mei.spawn_ray(wo), s.ray)
        s.needs_intersection |= scatter
        s.prev_pdf = dr.select(scatter, pdf, s.prev_pdf)
        s.β = dr.select(scatter, s.β * weight, s.β)

    @staticmethod
    def _scatter_at_surface(queries, sampler, bsdf, ctx, s, on_surface):
        """A new direction from the BSDF at the lanes ``on_surface``; the
        medium the path enters."""
        # (volpath's C++ arguments are evaluated right to left: 2D sample first)
        u2 = sampler.next_2d(on_surface)
        bs, weight = bsdf.sample(ctx, s.si, sampler.next_1d(on_surface), u2, on_surface)
        s.β = dr.select(on_surface, s.β * weight, s.β)
        s.η = dr.select(on_surface, s.η * bs.eta, s.η)
        s.ray = dr.select(on_surface, queries.spawn_ray(_hit(s), s.si.to_world(bs.wo)), s.ray)
        s.needs_intersection |= on_surface
        # A null interface (index-matched boundary) is no scattering event.
        real = on_surface & ~mi.has_flag(bs.sampled_type, mi.BSDFFlags.Null)
        s.depth += dr.select(real, 1, 0)
        s.prev = dr.select(real, mi.Interaction3f(s.si), s.prev)
        s.prev_pdf = dr.select(real, bs.pdf, s.prev_pdf)
        s.valid |= real
        s.specular_chain |= real & mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
        s.specular_chain &= ~(on_surface & mi.has_flag(bs.sampled_type, mi.BSDFFlags.Smooth))
        crossing = on_surface & s.si.is_medium_transition()
        s.medium = dr.select(crossing, s.si.target_medium(s.ray.d), s.medium)

    @staticmethod
    def _intersect(queries, s, lanes):
        """The nearest surface (mesh or SDF) along ``s.ray`` for ``lanes``."""
        hit = queries.ray_intersect(s.ray, lanes)
        s.si = dr.select(lanes, hit.si, s.si)
        s.offset = dr.select(lanes, hit.spawn_offset, s.offset)

    def _sample_emitter(self, queries, lights, plan, sampler, channel, s, mei, surface, medium):
        """An emitter sample seen from the surface ``s.si`` (the lanes
        ``surface``) or from the medium interaction ``mei`` (the lanes
        ``medium``), with the transmittance of the media and null interfaces
        in between: -> (emitted radiance / pdf x transmittance, the direction
        sample)."""
        active = surface | medium
        hit = _hit(s)
        if plan.medium_emitter_sampling:
            # A point in a medium, as a hit without a surface (no offset).
            at_mei = dr.zeros(mi.SurfaceInteraction3f)
            at_mei.p, at_mei.time = mei.p, mei.time
            at_mei.wavelengths = mei.wavelengths
            hit = Hit(dr.select(medium, at_mei, s.si), dr.select(medium, 0.0, s.offset),
                      None, None)
        ds, emitted, target = lights.sample_direction(hit, sampler.next_2d(active), active)
        active &= ds.pdf != 0.0
        ray = queries.spawn_ray_to(hit, target)
        start = s.medium if plan.media else dr.zeros(mi.MediumPtr)
        if plan.media:
            crossing = surface & s.si.is_medium_transition()
            start = dr.select(crossing, s.si.target_medium(ds.d), start)
        tr = self._transmittance(queries, plan, sampler, channel, ray, target, start, active)
        return dr.select(active, emitted * tr, 0.0), ds

    @dr.syntax
    def _transmittance(self, queries, plan, sampler, channel, ray, target, medium, active):
        """Transmittance along the shadow ``ray`` towards ``target``, which
        starts in ``medium``: through null interfaces (their null
        transmission), homogeneous media (closed form, segment by segment)
        and heterogeneous media (ratio tracking); 0 at any other surface."""
        ray = mi.Ray3f(ray)
        active = mi.Bool(active)
        tr = mi.Spectrum(1.0)
        si, offset = dr.zeros(mi.SurfaceInteraction3f), mi.Float(0.0)
        needs_intersection = mi.Bool(True)
        while dr.hint(active, label="sdf_volpath_shadow"):
            lanes = active & needs_intersection
            hit = queries.ray_intersect(ray, lanes)
            si, offset = dr.select(lanes, hit.si, si), dr.select(lanes, hit.spawn_offset, offset)
            needs_intersection = mi.Bool(False)
            collided = mi.Bool(False)
            if dr.hint(plan.media, mode="scalar"):
                in_medium = active & (medium != None)  # noqa: E711
                weight, collided, mei = self._shadow_segment(plan, sampler, channel, ray, si,
                                                             medium, in_medium)
                tr = dr.select(in_medium, tr * weight, tr)
                # A null collision: on from there, the surface ahead kept.
                ray.o = dr.select(collided, mei.p, ray.o)
                ray.maxt = dr.select(collided, ray.maxt - mei.t, ray.maxt)
                si.t = dr.select(collided, si.t - mei.t, si.t)
            at_surface = active & ~collided & si.is_valid()
            bsdf = si.bsdf(ray)
            tr = dr.select(at_surface, tr * bsdf.eval_null_transmission(si, at_surface), tr)
            # On through the null interface, towards the target.
            surface_hit = Hit(si, offset, None, None)
            ray = dr.select(at_surface, queries.spawn_ray_to(surface_hit, target), ray)
            needs_intersection = at_surface
            if dr.hint(plan.media, mode="scalar"):
                crossing = at_surface & si.is_medium_transition()
                medium = dr.select(crossing, si.target_medium(ray.d), medium)
            active &= (at_surface | collided) & dr.any(mi.unpolarized_spectrum(tr) != 0.0)
        return tr

    @staticmethod
    def _shadow_segment(plan, sampler, channel, ray, si, medium, in_medium):
        """A shadow ray's way through ``medium`` up to the surface ahead ``si``
        (or its end): -> (its transmittance weight; the lanes where ratio
        tracking stops at a null collision first; their medium interaction).
        Homogeneous media: the closed-form transmittance of the whole
        segment. Heterogeneous: ratio tracking (σn/majorant per collision)."""
        end = mi.SurfaceInteraction3f(si)
        end.t = dr.minimum(si.t, ray.maxt)
        # (drawn as volpath does, also for homogeneous media)
        mei = medium.sample_interaction(ray, sampler.next_1d(in_medium), channel, in_medium)
        collided = in_medium & mei.is_valid() & (mei.t < end.t)
        if plan.homogeneous:
            collided &= ~medium.is_homogeneous()
        mei.t = dr.select(collided, mei.t, dr.inf)
        tr, pdf = medium.transmittance_eval_pdf(mei, end, in_medium)
        if not plan.heterogeneous:
            return tr, collided, mei
        tracked = _ratio(tr, index_spectrum(pdf, channel)) * \
            dr.select(collided, mei.sigma_n, 1.0)
        if plan.homogeneous:
            tracked = dr.select(medium.is_homogeneous(), tr, tracked)
        return tracked, collided, mei


def _hit(s):
    """The surface ahead of state ``s`` as a :class:`Hit` (to spawn rays)."""
    return Hit(s.si, s.offset, None, None)


def _ratio(num, den):
    """num / den where den > 0, else 0 (a zero pdf: a sample never drawn)."""
    return dr.select(den > 0.0, num / dr.maximum(den, 1e-30), 0.0)


def register():
    mi.register_integrator("sdf_volpath", lambda props: SDFVolpathIntegrator(props))
