"""Paths through scenes with SDFs, one vertex at a time: the one path
sampler behind ``sdf_path`` (primal) and ``sdf_prb`` (primal, and the
replayed derivative passes of path replay backpropagation).

It follows Mitsuba's ``path`` and ``prb``: emission with MIS, emitter
sampling with a shadow ray that sees SDFs, BSDF sampling, Russian roulette,
random numbers drawn in ``path``'s order (so that the same seed gives the
same image). Only the effects the scene plan calls for are traced; direct
lighting (max_depth <= 2) is unrolled, without a loop.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
from mitsuba.ad.integrators.common import mis_weight, solid_angle_to_area_jacobian


class PathState:
    """What one path carries from vertex to vertex (the loop state)."""
    DRJIT_STRUCT = {
        "ray": mi.Ray3f, "depth": mi.UInt32, "L": mi.Spectrum, "δL": mi.Spectrum,
        "β": mi.Spectrum, "η": mi.Float, "active": mi.Bool, "valid": mi.Bool,
        "prev_si": mi.SurfaceInteraction3f, "prev_bsdf_pdf": mi.Float,
        "prev_bsdf_delta": mi.Bool, "t_first": mi.Float,
    }

    def __init__(self, ray=None, L=None, δL=None, active=None):
        if ray is None:
            return  # (Dr.Jit builds empty instances)
        self.ray, self.depth = mi.Ray3f(ray), mi.UInt32(0)
        self.L, self.δL = mi.Spectrum(L), mi.Spectrum(δL)
        self.β, self.η = mi.Spectrum(1.0), mi.Float(1.0)
        self.active, self.valid = mi.Bool(active), mi.Bool(False)
        self.prev_si = dr.zeros(mi.SurfaceInteraction3f)
        self.prev_bsdf_pdf, self.prev_bsdf_delta = mi.Float(1.0), mi.Bool(True)
        self.t_first = mi.Float(dr.inf)


class Paths:
    """Path sampling for one integrator (``name`` labels its loops) and its
    settings. ``band`` (a fraction
    of each SDF's size) is the silhouette band of the derivative passes'
    shadow-ray boundary terms (unused in primal passes)."""

    def __init__(self, name, max_depth, rr_depth, hide_emitters, band=None):
        self.name, self.max_depth, self.rr_depth = name, max_depth, rr_depth
        self.hide_emitters, self.band_fraction = hide_emitters, band

    @dr.syntax
    def trace(self, mode, scene, tracer, plan, sampler, ray, L, δL, active):
        """Trace one path per lane from ``ray``; returns its final
        :class:`PathState`."""
        state = PathState(ray, L, δL, active)
        if dr.hint(plan.unrolled and mode == dr.ADMode.Primal, mode="scalar"):
            # Direct lighting: at most two vertices, unrolled (no loop). Not
            # in derivative passes: outside a symbolic loop, each gradient
            # reaching a parameter is summed over the lanes at once, and
            # each such sum launches a kernel that re-runs the whole path.
            for k in range(self.max_depth):
                state = self._vertex(mode, scene, tracer, plan, sampler, state,
                                     last=k == self.max_depth - 1)
        else:
            while dr.hint(state.active, max_iterations=self.max_depth,
                          label=self.name if mode == dr.ADMode.Primal else
                          f"{self.name} ({mode.name})"):
                state = self._vertex(mode, scene, tracer, plan, sampler, state, last=False)
        return state

    def _vertex(self, mode, scene, tracer, plan, sampler, s, last):
        """One path vertex, as in Mitsuba's ``prb``: emission, emitter
        sampling with a shadow ray that sees SDFs, BSDF sampling, Russian
        roulette; in a derivative pass, the adjoint of this vertex's
        contribution, and the shadow ray's boundary term."""
        primal = mode == dr.ADMode.Primal
        hit = tracer.ray_intersect(s.ray, s.active)
        s.t_first = dr.select(s.depth == 0, hit.si.t, s.t_first)
        si = hit.si
        with dr.resume_grad(when=not primal):
            if not primal:
                si = tracer.reattach(hit, s.ray)
            emitter = si.emitter(scene)
            # Masks keep the emitter's virtual calls off lanes that hit none.
            active_em_hit = s.active & (emitter != None) & \
                ~(self.hide_emitters & (s.depth == 0))  # noqa: E711
            ds = mi.DirectionSample3f(scene, si, s.prev_si)
            em_pdf = scene.pdf_emitter_direction(s.prev_si, ds,
                                                 active_em_hit & ~s.prev_bsdf_delta)
            mis = dr.select(s.prev_bsdf_delta, 1.0, mis_weight(s.prev_bsdf_pdf, em_pdf))
            Le = dr.select(active_em_hit, s.β * mis * emitter.eval(
                si, active_em_hit & (s.prev_bsdf_pdf > 0)), 0.0)

        if last:
            s.valid |= s.active & si.is_valid()
            s.L = (s.L + Le) if primal else (s.L - Le)
            self.backpropagate(mode, s, Le)
            s.active = mi.Bool(False)
            return s

        active_next = s.active & si.is_valid() & (s.depth + 1 < self.max_depth)
        bsdf = si.bsdf(s.ray)
        ctx = mi.BSDFContext()

        Lr_dir = mi.Spectrum(0.0)
        boundary = mi.Spectrum(0.0)
        if plan.emitter_sampling:
            active_em = active_next & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
            ds, em_weight = scene.sample_emitter_direction(dr.detach(si), sampler.next_2d(),
                                                           False, active_em)
            active_em &= ds.pdf != 0.0
            shadow = tracer.spawn_ray_to(hit, ds.p)
            active_em &= ~tracer.ray_test(shadow, active_em)
            with dr.resume_grad(when=not primal):
                if not primal:
                    ds, em_weight = self._attach_emitter_sample(scene, si, ds, em_weight,
                                                                active_em)
                wo = si.to_local(ds.d)
                bsdf_val, bsdf_pdf = bsdf.eval_pdf(ctx, si, wo, active_em)
                mis_em = dr.select(ds.delta, 1.0, mis_weight(ds.pdf, bsdf_pdf))
                Lr_dir = dr.select(active_em, s.β * mis_em * bsdf_val * em_weight, 0.0)
                if not primal and plan.sdfs:
                    # The light this unoccluded shadow ray delivers (without
                    # the MIS weight: the light samples alone estimate the
                    # whole shadow boundary) is what an SDF silhouette
                    # next to it would take away.
                    delivered = dr.detach(s.β * bsdf_val * em_weight)
                    boundary = self.band_term(tracer, _moving(shadow, si, ds), -delivered,
                                               *self.band(tracer, shadow, active_em))

        bsdf_sample, bsdf_weight = bsdf.sample(ctx, dr.detach(si), sampler.next_1d(),
                                               sampler.next_2d(), active_next)
        wo_world = dr.detach(si).to_world(bsdf_sample.wo)

        s.L = (s.L + Le + Lr_dir) if primal else (s.L - Le - Lr_dir)
        if not primal:
            with dr.resume_grad():
                # Radiance arriving from further along the path, through
                # this vertex's BSDF (the sampled world direction is held
                # fixed while the surface and its frame move).
                bsdf_val_next = bsdf.eval(ctx, si, si.to_local(wo_world), active_next)
                Lr_ind = s.L * dr.relative_grad(bsdf_val_next)
                self.backpropagate(mode, s, Le + Lr_dir + Lr_ind + boundary)

        s.ray = tracer.spawn_ray(hit, wo_world)
        s.η *= bsdf_sample.eta
        s.β *= bsdf_weight
        s.valid |= s.active & si.is_valid() & \
            ~mi.has_flag(bsdf_sample.sampled_type, mi.BSDFFlags.Null)
        s.prev_si = dr.detach(si, True)
        s.prev_bsdf_pdf = bsdf_sample.pdf
        s.prev_bsdf_delta = mi.has_flag(bsdf_sample.sampled_type, mi.BSDFFlags.Delta)

        s.depth = s.depth + dr.select(si.is_valid(), 1, 0)
        β_max = dr.max(mi.unpolarized_spectrum(s.β))
        rr_active = s.depth >= self.rr_depth
        rr_prob = dr.minimum(β_max * dr.square(s.η), 0.95)
        rr_continue = sampler.next_1d() < rr_prob
        s.β = dr.select(rr_active, s.β * dr.rcp(dr.maximum(rr_prob, 1e-30)), s.β)
        s.active = active_next & (~rr_active | rr_continue) & (β_max != 0.0)
        return s

    @staticmethod
    def backpropagate(mode, s, Lo):
        """Send this vertex's attached contribution ``Lo`` along the adjoint
        radiance (reverse mode) or collect its tangent (forward mode)."""
        if mode == dr.ADMode.Primal:
            return
        # A vertex's contribution may not depend on the parameters at all
        # (AllowNoGrad). Vertices and the camera's boundary term each
        # propagate on their own: forward mode must keep the input tangents
        # for the next one (no ClearInput). Callers run this inside a
        # symbolic loop or conditional, where gradients reach the
        # parameters by atomic adds inside the kernel.
        with dr.resume_grad():
            if mode == dr.ADMode.Backward:
                dr.backward_from(s.δL * Lo, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
            else:
                s.δL += dr.forward_to(Lo, flags=dr.ADFlag.ClearEdges | dr.ADFlag.AllowNoGrad)

    @staticmethod
    def _attach_emitter_sample(scene, si, ds, em_weight, active):
        """The emitter sample seen from the moving shading point (as in
        Mitsuba's ``prb``): the direction towards the sampled point, and the
        emitted radiance over the detached pdf, carry derivatives."""
        is_infinite = mi.has_flag(ds.emitter.flags(), mi.EmitterFlags.Infinite)
        ds.d = dr.replace_grad(ds.d, dr.select(is_infinite, ds.d, dr.normalize(ds.p - si.p)))
        em_val = scene.eval_emitter_direction(si, ds, active)
        inv_pdf = dr.select(ds.pdf != 0, dr.rcp(ds.pdf), 0.0)
        em_weight = dr.replace_grad(em_weight, em_val * dr.detach(inv_pdf))
        # Solid angle -> area: the sampled point stays, the shading point moves.
        is_surface = mi.has_flag(ds.emitter.flags(), mi.EmitterFlags.Surface)
        J = solid_angle_to_area_jacobian(si.p, dr.detach(ds.p), dr.detach(ds.n),
                                         active & is_surface)
        return ds, em_weight * dr.relative_grad(J)

    def band(self, tracer, ray, active):
        """Where ``ray`` passes next to an SDF silhouette (detached):
        (found, shape index, t, band width)."""
        with dr.suspend_grad():
            return tracer.silhouette(ray, self.band_fraction, active)

    @staticmethod
    def band_term(tracer, ray, delta, found, index, t, width):
        """The boundary term of ``ray``'s visibility: ``delta`` (radiance
        just inside the silhouette minus the ray's own) times -∂g/∂θ /
        band, where the ray misses the SDF by g within the band."""
        g, _ = tracer.silhouette_field(ray, t, index, found, width)
        g0 = dr.detach(g)
        in_band = found & (g0 > 0) & (g0 < width)
        return dr.select(in_band, delta * (g0 - g) / width, 0.0)


def _moving(shadow, si, ds):
    """The shadow ray ``shadow`` leaving the moving shading point ``si``
    (attached), towards the sampled emitter point (or in the sampled
    direction, for emitters at infinity): its miss distance then changes
    with the surface the shadow falls on as well as with the occluder."""
    o = shadow.o + (si.p - dr.detach(si.p))
    flags = ds.emitter.flags()
    is_infinite = mi.has_flag(flags, mi.EmitterFlags.Infinite) | \
        mi.has_flag(flags, mi.EmitterFlags.DeltaDirection)
    d = dr.select(is_infinite, shadow.d, dr.normalize(dr.detach(ds.p) - o))
    return mi.Ray3f(o, d, shadow.maxt, shadow.time, shadow.wavelengths)
