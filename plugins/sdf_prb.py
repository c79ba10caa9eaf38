"""The ``sdf_prb`` integrator: differentiable path tracing of scenes with SDFs."""

from __future__ import annotations

import contextlib
import threading

import drjit as dr
import mitsuba as mi
from mitsuba.ad.integrators.common import RBIntegrator

from mi_sdf.node import normalize_or
from .hit_record import HitRecord
from .paths import Paths, PathState, RandomStream
from .prepared import for_render
from .placements import TableCache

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
     * - record_hits
       - |bool|
       - The primal pass of a derivative pass records each path vertex's
         hit (8 bytes per vertex and sample, up to max_depth 64 and 2 GiB
         per render), so that its replay does not trace the path's hits
         and shadow rays again (:mod:`~mi_sdf.plugins.hit_record`); without
         it (or beyond those limits) the replay traces them again, as
         Mitsuba's ``prb`` does, in memory independent of the render's
         size. (Default: |true|)
     * - indirect_boundary
       - |bool|
       - Boundary terms also for SDF silhouettes seen along bounce rays
         (interreflection, the sky seen past a rim); without them only the
         camera's silhouettes and shadow rays get one, which is faster
         (the CSG part's reverse pass: 2.7× the primal instead of 3.7×,
         benchmarks/differentiable.py) but biased wherever indirect light
         matters. (Default: |true|)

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
    light it delivers (weighted by its MIS weight: bounce rays carry the
    rest); for a bounce ray, a second path from just inside, traced with
    random numbers of its own, against the rest of the replayed path, the
    ray leaving its moving vertex (emission on the silhouette's own surface
    weighs 1 for the silhouette's own motion, which emitter sampling never
    sees, and its MIS weight for the vertex's). The estimate is biased by O(band) and
    its variance grows as 1/band.
    """

    def __init__(self, props):
        super().__init__(props)
        self.tables = TableCache()  # (the scene's placements, kept between renders)
        self.band = props.get("band", 0.005)
        if not isinstance(self.band, (int, float)) or not 0 < self.band < 1:
            raise ValueError(f"sdf_prb: parameter 'band' must be a number in (0, 1), "
                             f"got {self.band!r}")
        self.indirect_boundary = props.get("indirect_boundary", True)
        if not isinstance(self.indirect_boundary, bool):
            raise ValueError(f"sdf_prb: parameter 'indirect_boundary' must be true or false, "
                             f"got {self.indirect_boundary!r}")
        self.record_hits = props.get("record_hits", True)
        if not isinstance(self.record_hits, bool):
            raise ValueError(f"sdf_prb: parameter 'record_hits' must be true or false, "
                             f"got {self.record_hits!r}")
        #: ``.on`` while a derivative pass runs its primal pass (whose hits
        #: the replay then reads back: see ``render_backward``); per thread,
        #: so that a plain render beside it records nothing.
        self._recording = threading.local()
        self.paths = Paths("sdf_prb", self.max_depth, self.rr_depth, self.hide_emitters,
                           self.band)

    # Mitsuba's derivative passes run sample() twice: a primal pass, whose
    # last output reaches the replay as its ``state_in``, then the replay.
    # Only then is a primal pass's record of its hits read.
    def render_backward(self, *args, **kwargs):
        with self._recording_hits():
            return super().render_backward(*args, **kwargs)

    def render_forward(self, *args, **kwargs):
        with self._recording_hits():
            return super().render_forward(*args, **kwargs)

    @contextlib.contextmanager
    def _recording_hits(self):
        self._recording.on = self.record_hits
        try:
            yield
        finally:
            self._recording.on = False

    def _hit_record(self, primal, ray, state_in):
        """(``state_in``, the :class:`HitRecord` this pass writes or reads,
        or None)."""
        if isinstance(state_in, tuple):  # (the radiance and record of the primal pass)
            # Evaluated together, in one kernel: left to the replay, the
            # radiance would be computed a second time there, the whole
            # primal pass fused into the replay's kernel after the one that
            # wrote the record (+70 % instructions per sample).
            dr.eval(state_in)
            return state_in
        vertices = HitRecord.vertices_of(self.max_depth, dr.width(ray.o))
        if primal and getattr(self._recording, "on", False) and vertices:
            return state_in, HitRecord(dr.width(ray.o), vertices)
        return state_in, None

    @dr.syntax
    def sample(self, mode, scene, sampler, ray, δL, state_in, active, **kwargs):
        primal = mode == dr.ADMode.Primal
        state_in, record = self._hit_record(primal, ray, state_in)
        prepared = for_render(scene, self)
        plan, tracer, lights = prepared.plan, prepared.tracer, prepared.lights
        # Boundary terms where SDF surfaces move (else they are all zero).
        boundaries = not primal and tracer.moving
        if not primal:
            # (Made already by the prepared scene, except for instanced
            # scenes, which this refuses: an instance's to_world with a
            # gradient moves SDF surfaces that ``moving`` does not see.)
            tracer.prepare_silhouettes(self.band)
        ray = mi.Ray3f(dr.detach(ray))
        stream = RandomStream(sampler, dr.width(ray.o)) \
            if boundaries and self.indirect_boundary else None
        state = self.paths.trace(mode, scene, tracer, plan, sampler, ray,
                                 mi.Spectrum(0.0 if primal else state_in),
                                 mi.Spectrum(δL if δL is not None else 0.0), active,
                                 stream=stream, lights=lights, record=record)
        if dr.hint(boundaries, mode="scalar"):
            # Silhouettes and creases seen by the camera.
            self._camera_boundary(mode, scene, tracer, lights, plan, sampler, ray, state,
                                  state_in, active)
        state_out = (state.L, record) if primal and record is not None else state.L
        return (state.L if primal else state.δL), state.valid, [], state_out

    # ------------------------------------------------------------- boundary
    def _camera_boundary(self, mode, scene, tracer, lights, plan, sampler, ray, state,
                         state_in, active):
        """The boundary terms of what the camera sees directly: SDF
        silhouettes (rays passing a surface within the band; a path traced
        just inside, :func:`~.paths.silhouette_inside_ray`) and set-operation creases on the
        visible surface (hits within the band of a crease between two
        front-facing faces; a path from a camera ray just across it). Each
        sends (L_across - L) · (-∂h/∂θ) / band along the
        adjoint, h being the ray's miss distance or the crease margin."""
        near = tracer.clipped(ray, state.t_first)
        silhouette = self.paths.band(tracer, near, active)
        found = silhouette[0]

        # The camera ray's first SDF hit, rebuilt from the replay's record
        # of it (not traced again).
        first = state.first_sdf_found & active
        index0, t0 = state.first_sdf_index, state.first_sdf_t
        si0 = tracer.placement_interaction(ray, t0, index0, first)
        crease_width = tracer.band_width(self.band, index0, first)
        h, other, beyond = tracer.crease(si0, index0, first, self.band)
        # A crease between two faces the camera sees (else it is a
        # silhouette, above). Its band lies on one side only: the face seen
        # more squarely, whose hits move least as the surface moves (hits on
        # the other move as 1/cos along the ray).
        facing_other = -dr.dot(normalize_or(other, -ray.d), ray.d)
        on_crease = first & ~found & (h > 0) & (h < crease_width) & \
            (facing_other > 0) & (-dr.dot(si0.n, ray.d) >= facing_other)

        def attach(δL, sampler):
            # Only the lanes in a band (a few %) get here: the path across
            # the silhouette or crease is traced in the SIMD packets that
            # hold one.
            inside_ray, _ = self.paths.inside_ray(tracer, near, silhouette)
            across_ray = mi.Ray3f(ray.o, dr.normalize(beyond - ray.o), ray.maxt, ray.time,
                                  ray.wavelengths)
            inside = self.paths.trace(dr.ADMode.Primal, scene, tracer, plan, sampler,
                                      dr.select(found, inside_ray, across_ray),
                                      mi.Spectrum(0.0), mi.Spectrum(0.0), found | on_crease,
                                      lights=lights)
            delta = inside.L - state_in
            with dr.resume_grad():
                term = self.paths.band_term(tracer, near, delta, *silhouette)
                h, _, _ = tracer.crease(tracer.placement_interaction(ray, t0, index0, first),
                                        index0, first, self.band)
                term += dr.select(on_crease, delta * (dr.detach(h) - h) / crease_width, 0.0)
            s = PathState(); s.δL = δL
            self.paths.backpropagate(mode, s, term)
            return s.δL, sampler

        # (The sampler is state: the path across draws from it.)
        state.δL, _ = dr.if_stmt((state.δL, sampler), found | on_crease, attach,
                                 lambda δL, sampler: (δL, sampler), mode="symbolic",
                                 label="sdf_prb_camera_boundary")

    def to_string(self):
        return (f"SDFPRBIntegrator[max_depth={self.max_depth}, rr_depth={self.rr_depth}, "
                f"band={self.band}, indirect_boundary={self.indirect_boundary}]")


def register():
    mi.register_integrator("sdf_prb", lambda props: SDFPRBIntegrator(props))
