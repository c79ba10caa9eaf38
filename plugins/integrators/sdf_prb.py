"""The ``sdf_prb`` integrator: differentiable path tracing of scenes with SDFs."""

from __future__ import annotations

import contextlib
import threading

import drjit as dr
import mitsuba as mi

from mi_sdf.plugins.integrators.base import SDFRBIntegrator, checked_flag
from mi_sdf.plugins.integrators.hit_record import HitRecord
from mi_sdf.plugins.integrators.paths import Pass, Paths, RandomStream


class SDFPRBIntegrator(SDFRBIntegrator):
    r"""
    .. _integrator-sdf_prb:

    Differentiable SDF path tracer (:monosp:`sdf_prb`)
    --------------------------------------------------

    .. pluginparameters::

     * - max_depth
       - |int|
       - Longest path depth (-1: unbounded, as in Mitsuba's ``prb``). 1
         shows only directly visible emitters, 2 direct illumination.
         (Default: 6)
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
         and shadow rays again, and where SDFs move, the silhouettes its
         camera and bounce rays pass (8 bytes more, and about 130 per
         silhouette or crease met, up to 2^23 vertices), so that the paths traced
         just inside them run in full SIMD packets of their own
         (:mod:`~mi_sdf.plugins.integrators.hit_record`); without it (or beyond those
         limits) the replay traces them again, as Mitsuba's ``prb`` does,
         in memory independent of the render's size. (Default: |true|)
     * - indirect_boundary
       - |bool|
       - Boundary terms also for SDF silhouettes seen along bounce rays
         (interreflection, the sky seen past a rim); without them only the
         camera's silhouettes and shadow rays get one, which is faster
         (no silhouette searches along bounce rays, no paths traced just
         inside their silhouettes) but biased wherever indirect light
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
    ray, a second path traced just inside (and for a camera ray hitting
    within the band of a set-operation crease between two faces it sees,
    one traced just across the crease); for a shadow ray, minus the
    light it delivers (weighted by its MIS weight: bounce rays carry the
    rest); for a bounce ray, a second path from just inside, traced with
    random numbers of its own, against the rest of the replayed path, the
    ray leaving its moving vertex (emission on the silhouette's own surface
    weighs 1 for the silhouette's own motion, which emitter sampling never
    sees, and its MIS weight for the vertex's). A camera or bounce ray within
    the bands of two silhouettes (one bar of a frame seen past another) gets
    a term for each. Camera and bounce rays share one piece of code in the
    replay's loop (:meth:`.paths.Paths._incoming_boundary`).
    The estimate is biased by O(band) and its variance grows as 1/band.
    """

    NAME = "sdf_prb"
    REFUSES_GRADIENTS = False
    DESCRIBED = ("max_depth", "rr_depth", "band", "indirect_boundary")

    def __init__(self, props):
        super().__init__(props)
        self.band = props.get("band", 0.005)
        self.indirect_boundary = props.get("indirect_boundary", True)
        self.paths = Paths(self.NAME, self)
        self.record_hits = checked_flag(self.NAME, "record_hits", props.get("record_hits", True))
        #: ``.on`` while a derivative pass runs its primal pass (whose hits
        #: the replay then reads back: see ``render_backward``); per thread,
        #: so that a plain render beside it records nothing.
        self._recording = threading.local()

    # (Checked when set, on loading or later: the path sampler takes them
    # at each render.)
    @property
    def band(self):
        """The silhouette band, a fraction of each SDF's bounding-box diagonal."""
        return self._band

    @band.setter
    def band(self, value):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not 0 < value < 1:
            raise ValueError(f"sdf_prb: parameter 'band' must be a number in (0, 1), "
                             f"got {value!r}")
        self._band = value

    @property
    def indirect_boundary(self):
        """Whether bounce rays' silhouettes get boundary terms."""
        return self._indirect_boundary

    @indirect_boundary.setter
    def indirect_boundary(self, value):
        self._indirect_boundary = checked_flag(self.NAME, "indirect_boundary", value)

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

    def _hit_record(self, primal, ray, state_in, bands):
        """(``state_in``, the :class:`HitRecord` this pass writes or reads,
        or None). ``bands``: whether the record holds the band entries of
        boundary terms too."""
        if isinstance(state_in, tuple):  # (the radiance and record of the primal pass)
            # Evaluated together, in one kernel: left to the replay, the
            # radiance would be computed a second time there, the whole
            # primal pass fused into the replay's kernel after the one that
            # wrote the record.
            dr.eval(state_in)
            return state_in
        vertices = HitRecord.vertices_of(self.max_depth, dr.width(ray.o))
        if primal and getattr(self._recording, "on", False) and vertices:
            return state_in, HitRecord(dr.width(ray.o), vertices, bands)
        return state_in, None

    @dr.syntax
    def sample(self, mode, scene, sampler, ray, δL, state_in, active, **kwargs):
        primal = mode == dr.ADMode.Primal
        self.paths.configure(self)
        prepared = self.prepared(scene)
        boundary = prepared.boundary
        # (The record holds band entries where SDF surfaces move.)
        state_in, record = self._hit_record(primal, ray, state_in, boundary.moving)
        bands = record is not None and record.bands
        if not primal or bands:
            # (Made already by the prepared scene, except for instanced
            # scenes, which this refuses: an instance's to_world with a
            # gradient moves SDF surfaces that ``moving`` does not see.)
            boundary.prepare_silhouettes(self.band)
        ray = mi.Ray3f(dr.detach(ray))
        # The lanes' seeds of the paths traced just inside silhouettes: where
        # the primal pass writes their entries into the record, or where the
        # replay traces them in its loop. Boundary terms where SDF surfaces
        # move (else they are all zero).
        boundaries = not primal and boundary.moving
        seeds = RandomStream.seeds(sampler, dr.width(ray.o)) \
            if (primal and bands) or (boundaries and not bands) else None
        ctx = Pass.of(mode, prepared, sampler, seeds, record)
        if boundaries and bands:
            self.paths.trace_band_entries(ctx)
        # (Forward mode: queries over several moving shapes as a loop, see
        # ShapeDispatch.unrolled.)
        with prepared.queries.dispatch.unrolled(mode == dr.ADMode.Forward and boundary.moving):
            state = self.paths.trace(ctx, ray, mi.Spectrum(0.0 if primal else state_in),
                                     mi.Spectrum(δL if δL is not None else 0.0), active)
        state_out = (state.L, record) if primal and record is not None else state.L
        return (state.L if primal else state.δL), state.valid, [], state_out


def register():
    mi.register_integrator("sdf_prb", lambda props: SDFPRBIntegrator(props))
