"""The ``sdf_prb`` integrator: differentiable path tracing of scenes with SDFs."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
from mitsuba.ad.integrators.common import RBIntegrator

from mi_sdf.node import normalize_or
from .paths import Paths, PathState
from .plan import ScenePlan
from .resolve import SceneTracer

#: The inside ray of a silhouette enters the solid this many tracing eps.
INSIDE_EPS_FACTOR = 8.0
#: ... along the part of the normal perpendicular to the ray, at least this long.
MIN_PERP = 0.1
#: ... by at most 2^(this - 1) times its first try.
INSIDE_DOUBLINGS = 8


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
        self.paths = Paths("sdf_prb", self.max_depth, self.rr_depth, self.hide_emitters,
                           self.band)

    @dr.syntax
    def sample(self, mode, scene, sampler, ray, δL, state_in, active, **kwargs):
        primal = mode == dr.ADMode.Primal
        plan = ScenePlan(scene, self.max_depth)
        tracer = SceneTracer(scene, plan)
        if not primal:
            tracer.prepare_silhouettes(self.band)
        ray = mi.Ray3f(dr.detach(ray))
        state = self.paths.trace(mode, scene, tracer, plan, sampler, ray,
                           mi.Spectrum(0.0 if primal else state_in),
                           mi.Spectrum(δL if δL is not None else 0.0), active)
        if dr.hint(not primal and bool(plan.sdfs), mode="scalar"):
            # Silhouettes and creases seen by the camera.
            self._camera_boundary(mode, scene, tracer, plan, sampler, ray, state, state_in,
                                  active)
        return (state.L if primal else state.δL), state.valid, [], state.L

    # ------------------------------------------------------------- boundary
    @staticmethod
    def _inside_ray(tracer, ray, t, g, n, index, active):
        """A ray from the camera just across the silhouette that ``ray``
        passes at ray(t), by g: one that meets the silhouette's own surface,
        near ray(t), rather than what lies behind it.

        Its aim point moves from ray(t) perpendicular to the ray, down the
        field's gradient, by δ = (g + INSIDE_EPS_FACTOR·eps)·2^k, k = 0, 1,
        ... until the ray towards it hits a surface before ray(t) or at most
        2δ beyond: the silhouette's own surface. At a smooth silhouette
        k = 0 does (it meets the surface sqrt(2·inset·radius) before the
        tangent point, where the normal is tilted by a fraction of a degree;
        aiming a band width inside tilted it 10° and made edges 13 % too
        bright); a face seen head-on across a hole's rim is met about g
        beyond. Next to a CSG crease, where g underestimates the distance to
        the crease, a few doublings reach the visible face. (Accepting any
        hit nearer than ``ray``'s own took the wall just behind a dent's
        rim, seen nearly edge-on, for the face across the rim: AD/FD 0.2.)"""
        n_perp = n - ray.d * dr.dot(n, ray.d)
        length = dr.maximum(dr.norm(n_perp), MIN_PERP)
        inset = g + INSIDE_EPS_FACTOR * tracer.eps_of(index, active)
        step = n_perp * (inset / (length * length))
        x = ray(t)

        def aimed(k):
            to = x - step * dr.power(2.0, mi.Float(k)) - ray.o
            return mi.Ray3f(ray.o, dr.normalize(to), dr.largest(mi.Float), ray.time,
                            ray.wavelengths)

        def cond(k, done):
            return active & ~done & (k < INSIDE_DOUBLINGS)

        def body(k, done):
            hit = tracer.ray_intersect(aimed(k), active & ~done)
            window = 2.0 * inset * dr.power(2.0, mi.Float(k)) / length
            done = hit.si.is_valid() & (hit.si.t < t + window)
            return dr.select(done, k, k + 1), done

        k, _ = dr.while_loop((mi.UInt32(0), mi.Bool(False)), cond, body,
                             label="sdf_prb_inside_ray")
        return aimed(dr.minimum(k, INSIDE_DOUBLINGS - 1))

    def _camera_boundary(self, mode, scene, tracer, plan, sampler, ray, state, state_in,
                         active):
        """The boundary terms of what the camera sees directly: SDF
        silhouettes (rays passing a surface within the band; a path traced
        just inside, :meth:`_inside_ray`) and set-operation creases on the
        visible surface (hits within the band of a crease between two
        front-facing faces; a path from a camera ray just across it). Each
        sends (L_across - L) · (-∂h/∂θ) / band along the
        adjoint, h being the ray's miss distance or the crease margin."""
        near = mi.Ray3f(ray.o, ray.d, dr.minimum(ray.maxt, state.t_first), ray.time,
                        ray.wavelengths)
        silhouette = self.paths.band(tracer, near, active)
        found, index, t, width = silhouette
        g, n = tracer.silhouette_field(near, t, index, found, width)
        inside_ray = self._inside_ray(tracer, near, t, g, n, index, found)

        hit = tracer.ray_intersect(ray, active)
        crease_width = tracer.band_width(self.band, hit.sdf_index, hit.sdf_found)
        h, other, beyond = tracer.crease(hit.si, hit.sdf_index, hit.sdf_found, self.band)
        # A crease between two faces the camera sees (else it is a
        # silhouette, above). Its band lies on one side only: the face seen
        # more squarely, whose hits move least as the surface moves (hits on
        # the other move as 1/cos along the ray).
        facing_other = -dr.dot(normalize_or(other, -ray.d), ray.d)
        on_crease = hit.sdf_found & ~found & (h > 0) & (h < crease_width) & \
            (facing_other > 0) & (-dr.dot(hit.si.n, ray.d) >= facing_other)
        across_ray = mi.Ray3f(ray.o, dr.normalize(beyond - ray.o), ray.maxt, ray.time,
                              ray.wavelengths)
        inside = self.paths.trace(dr.ADMode.Primal, scene, tracer, plan, sampler,
                                  dr.select(found, inside_ray, across_ray), mi.Spectrum(0.0),
                                  mi.Spectrum(0.0), found | on_crease)
        delta = inside.L - state_in

        def attach(δL):
            with dr.resume_grad():
                term = self.paths.band_term(tracer, near, delta, *silhouette)
                h, _, _ = tracer.crease(tracer.reattach(hit, ray), hit.sdf_index,
                                         hit.sdf_found, self.band)
                term += dr.select(on_crease, delta * (dr.detach(h) - h) / crease_width, 0.0)
            s = PathState(); s.δL = δL
            self.paths.backpropagate(mode, s, term)
            return s.δL

        state.δL = dr.if_stmt((state.δL,), found | on_crease, attach, lambda δL: δL,
                              mode="symbolic", label="sdf_prb_camera_boundary")

    def to_string(self):
        return (f"SDFPRBIntegrator[max_depth={self.max_depth}, rr_depth={self.rr_depth}, "
                f"band={self.band}]")


def register():
    mi.register_integrator("sdf_prb", lambda props: SDFPRBIntegrator(props))
