"""The ``sdf_prb`` integrator: differentiable path tracing of scenes with SDFs."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
from mitsuba.ad.integrators.common import RBIntegrator, mis_weight, solid_angle_to_area_jacobian

from .plan import ScenePlan
from .resolve import SceneTracer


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


class SDFPRBIntegrator(RBIntegrator):
    r"""
    .. _integrator-sdf_prb:

    Differentiable SDF path tracer (:monosp:`sdf_prb`)
    --------------------------------------------------

    .. pluginparameters::

     * - max_depth
       - |int|
       - Longest path depth (-1: unbounded). (Default: 6)
     * - rr_depth
       - |int|
       - Depth at which Russian roulette starts. (Default: 5)
     * - hide_emitters
       - |bool|
       - Hide directly visible emitters. (Default: |false|)
     * - band
       - |float|
       - Width of the silhouette band, as a fraction of each SDF's
         bounding-box diagonal. (Default: 0.005)

    Path replay backpropagation (Mitsuba's ``prb``) in which every ray query
    sees ``sdf`` shapes, with gradients of node parameters (radii, centres,
    smooth-blend k, transforms...) as well as of BSDFs, emitters and
    textures, through ``mi.render(scene, params, ...)``, ``dr.backward`` and
    ``dr.forward``. Primal images are those of ``sdf_path``.

    *Interior terms*: the march is detached and each SDF hit re-attached to
    the parameters by the implicit function theorem (t = t* - f_θ(x*)/(∇f·d),
    :meth:`SDFShape.interaction`), so shading, normals and light sampling
    move with the surface.

    *Visibility terms* (silhouettes seen from the camera, SDF shadows): the
    boundary integral is spread over a thin band of rays that pass within
    ``band`` of a surface without reaching it (Wang et al. 2024, "A Simple
    Approach to Differentiable Rendering of SDFs"). For a ray whose closest
    approach g = min_t f/L along it lies in (0, band), the coarea formula
    turns the boundary term into ΔL · (-∂g/∂θ) / band, where ∂g/∂θ is the
    derivative of f at the closest point (envelope theorem) and ΔL is the
    radiance just inside the silhouette minus the ray's own: for a camera
    ray, a second path traced just inside; for a shadow ray, minus the
    light it delivers. The estimate is biased by O(band) and its variance
    grows as 1/band. Silhouettes seen only through reflections or
    refractions get no boundary term.
    """

    def __init__(self, props):
        super().__init__(props)
        self.band = props.get("band", 0.005)
        if not isinstance(self.band, (int, float)) or not 0 < self.band < 1:
            raise ValueError(f"sdf_prb: parameter 'band' must be a number in (0, 1), "
                             f"got {self.band!r}")

    @dr.syntax
    def sample(self, mode, scene, sampler, ray, δL, state_in, active, **kwargs):
        primal = mode == dr.ADMode.Primal
        plan = ScenePlan(scene, self.max_depth)
        tracer = SceneTracer(scene, plan)
        ray = mi.Ray3f(dr.detach(ray))
        state = self._path(mode, scene, tracer, plan, sampler, ray,
                           mi.Spectrum(0.0 if primal else state_in),
                           mi.Spectrum(δL if δL is not None else 0.0), active)
        if dr.hint(not primal and bool(plan.sdfs), mode="scalar"):
            # Silhouettes seen by the camera: radiance just inside them
            # (a second path) against this ray's own.
            self._camera_boundary(mode, scene, tracer, plan, sampler, ray, state, state_in,
                                  active)
        return (state.L if primal else state.δL), state.valid, [], state.L

    # ------------------------------------------------------------------ paths
    @dr.syntax
    def _path(self, mode, scene, tracer, plan, sampler, ray, L, δL, active):
        state = PathState(ray, L, δL, active)
        if dr.hint(plan.unrolled, mode="scalar"):
            # Direct lighting: at most two vertices, unrolled (no loop).
            for k in range(self.max_depth):
                state = self._vertex(mode, scene, tracer, plan, sampler, state,
                                     last=k == self.max_depth - 1)
        else:
            while dr.hint(state.active, max_iterations=self.max_depth,
                          label=f"sdf_prb ({mode.name})"):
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
            self._backpropagate(mode, s, Le)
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
                    boundary = self._band_term(tracer, shadow, -delivered,
                                               *self._band(tracer, shadow, active_em))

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
                self._backpropagate(mode, s, Le + Lr_dir + Lr_ind + boundary)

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

    # ------------------------------------------------------- derivatives
    @staticmethod
    def _backpropagate(mode, s, Lo):
        """Send this vertex's attached contribution ``Lo`` along the adjoint
        radiance (reverse mode) or collect its tangent (forward mode)."""
        if mode == dr.ADMode.Primal:
            return
        # (A vertex's contribution may not depend on the parameters at all.)
        flags = dr.ADFlag.Default | dr.ADFlag.AllowNoGrad
        with dr.resume_grad():
            if mode == dr.ADMode.Backward:
                dr.backward_from(s.δL * Lo, flags=flags)
            else:
                s.δL += dr.forward_to(Lo, flags=flags)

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

    def _band(self, tracer, ray, active):
        """Where ``ray`` passes next to an SDF silhouette (detached):
        (found, shape index, t, band width)."""
        with dr.suspend_grad():
            return tracer.silhouette(ray, self.band, active)

    @staticmethod
    def _band_term(tracer, ray, delta, found, index, t, width):
        """The boundary term of ``ray``'s visibility: ``delta`` (radiance
        just inside the silhouette minus the ray's own) times -∂g/∂θ /
        band, where the ray misses the SDF by g within the band."""
        g, _ = tracer.silhouette_field(ray, t, index, found)
        g0 = dr.detach(g)
        in_band = found & (g0 > 0) & (g0 < width)
        return dr.select(in_band, delta * (g0 - g) / width, 0.0)

    def _camera_boundary(self, mode, scene, tracer, plan, sampler, ray, state, state_in,
                         active):
        """Camera rays next to a silhouette: trace a path just inside it (a
        ray towards the closest surface point, moved inwards by the band),
        and send (L_inside - L) · (-∂g/∂θ) / band along the adjoint."""
        first = mi.Ray3f(ray.o, ray.d, dr.minimum(ray.maxt, state.t_first), ray.time,
                         ray.wavelengths)
        band = self._band(tracer, first, active)
        found, index, t, width = band
        g, n = tracer.silhouette_field(first, t, index, found)
        inside_point = first(t) - n * (g + width)
        inside_ray = mi.Ray3f(ray.o, dr.normalize(inside_point - ray.o), ray.maxt, ray.time,
                              ray.wavelengths)
        inside = self._path(dr.ADMode.Primal, scene, tracer, plan, sampler, inside_ray,
                            mi.Spectrum(0.0), mi.Spectrum(0.0), found)
        with dr.resume_grad():
            term = self._band_term(tracer, first, inside.L - state_in, *band)
        self._backpropagate(mode, state, term)

    def to_string(self):
        return (f"SDFPRBIntegrator[max_depth={self.max_depth}, rr_depth={self.rr_depth}, "
                f"band={self.band}]")


def register():
    mi.register_integrator("sdf_prb", lambda props: SDFPRBIntegrator(props))
