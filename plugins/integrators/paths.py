"""Paths through scenes with SDFs, one vertex at a time: the one path
sampler behind ``sdf_path`` (primal) and ``sdf_prb`` (primal, and the
replayed derivative passes of path replay backpropagation).

It follows Mitsuba's ``path`` and ``prb``: emission with MIS, emitter
sampling with a shadow ray that sees SDFs, BSDF sampling, Russian roulette,
random numbers drawn in ``path``'s order (so that the same seed gives the
same image). Each vertex runs in those phases, shared by primal and
derivative passes through one :class:`Pass` (its ``mode``, the prepared
scene, the sampler, the hit record). Only the effects the scene plan calls
for are traced; direct lighting (max_depth <= 2) is unrolled, without a
loop.
"""

from __future__ import annotations

import dataclasses

import drjit as dr
import mitsuba as mi
from mitsuba.python.ad.integrators.common import mis_weight, solid_angle_to_area_jacobian

from mi_sdf.core.node import normalize_or

from mi_sdf.plugins.integrators.hit_record import BAND, BAND2, BandEntry


#: The inside ray of a silhouette enters the solid this many tracing eps.
INSIDE_EPS_FACTOR = 8.0
#: ... along the part of the normal perpendicular to the ray, at least this long.
MIN_PERP = 0.1
#: ... by at most 2^(this - 1) times its first try.
INSIDE_DOUBLINGS = 8


class PathState:
    """What one path carries from vertex to vertex (the loop state)."""
    DRJIT_STRUCT = {
        "ray": mi.Ray3f, "depth": mi.UInt32, "L": mi.Spectrum, "δL": mi.Spectrum,
        "β": mi.Spectrum, "η": mi.Float, "active": mi.Bool, "valid": mi.Bool,
        "prev_si": mi.Interaction3f, "prev_bsdf_pdf": mi.Float,
        "prev_bsdf_delta": mi.Bool,
        # The ray that found the previous vertex, and its SDF hit (if any),
        # so that a derivative pass can move the vertex it leaves.
        "prev_ray": mi.Ray3f, "prev_sdf_t": mi.Float, "prev_sdf_index": mi.UInt32,
        "prev_sdf_found": mi.Bool,
    }

    def __init__(self, ray=None, L=None, δL=None, active=None, depth=0):
        if ray is None:
            return  # (Dr.Jit builds empty instances)
        # Every field as wide as the paths: a loop whose state holds a
        # single value that the body leaves as it is (here the SDF records
        # of a pass that does not write them, a primal pass's δL) is
        # recorded a second time to drop it, and every loop nested in it.
        n = dr.width(ray)

        def full(cls, value):
            return dr.full(cls, value, n)
        self.ray, self.depth = mi.Ray3f(ray), full(mi.UInt32, 0) + depth
        self.ray.time = full(mi.Float, 0.0) + ray.time
        self.L, self.δL = full(mi.Spectrum, 0.0) + L, full(mi.Spectrum, 0.0) + δL
        self.β, self.η = full(mi.Spectrum, 1.0), full(mi.Float, 1.0)
        self.active, self.valid = full(mi.Bool, True) & active, full(mi.Bool, False)
        self.prev_si = dr.zeros(mi.Interaction3f, n)
        self.prev_bsdf_pdf, self.prev_bsdf_delta = full(mi.Float, 1.0), full(mi.Bool, True)
        self.prev_ray = mi.Ray3f(self.ray)
        self.prev_sdf_t, self.prev_sdf_index = full(mi.Float, 0.0), full(mi.UInt32, 0)
        self.prev_sdf_found = full(mi.Bool, False)


class RandomStream:
    """Random numbers for a path a derivative pass traces beside the
    replayed one (from just inside a silhouette that a camera or bounce ray
    passes, or just across a crease the camera sees): a stream of its own,
    so that the replay draws exactly the numbers its primal pass drew. One
    stream per lane and path vertex (``seed``: the lane's, from
    :meth:`seeds`; ``depth``: the vertex's), so that a path traced in the
    replay's loop and one traced apart from it, in a dense kernel of its
    own (:meth:`Paths.trace_band_entries`), draw the same numbers."""
    DRJIT_STRUCT = {"rng": mi.PCG32}

    def __init__(self, seed=None, depth=None):
        if seed is None:
            return  # (Dr.Jit builds empty instances)
        # (``seed()``, not the constructor, which offsets each lane's
        # state by its position: a lane of another kernel would differ.
        # Both words hashed from the seed and the depth: streams that differ
        # in PCG's increment only are correlated.)
        high, low = mi.sample_tea_32(seed, depth)
        self.rng = mi.PCG32()
        self.rng.seed((mi.UInt64(high) << 32) | mi.UInt64(low), mi.UInt64(seed))

    @staticmethod
    def seeds(sampler, size):
        """The lanes' seeds: from a copy of the pass's sampler (which that
        copy's draw leaves untouched), so that they change with the seed
        and are the same in a primal pass and its replay, hashed with the
        lane's index (a float sample has only 2^23 values: in a render of
        many lanes, many would share one, and draw the same paths)."""
        draw = dr.reinterpret_array(mi.UInt32, sampler.clone().next_1d())
        return mi.sample_tea_32(draw, dr.arange(mi.UInt32, size))[0]

    def next_1d(self, active=True):
        return self.rng.next_float32(active)

    def next_2d(self, active=True):
        return mi.Point2f(self.rng.next_float32(active), self.rng.next_float32(active))


@dataclasses.dataclass(eq=False)
class Pass:
    """One pass of the path sampler over a prepared scene: what every phase
    of a vertex reads, shared by primal and derivative passes through one
    ``mode``, as in Mitsuba's ``prb``.

    ``scene``, ``queries`` (:class:`~mi_sdf.plugins.scene.queries.SceneQueries`),
    ``boundary`` (:class:`~mi_sdf.plugins.scene.boundary.BoundaryGeometry`),
    ``lights`` (:class:`~mi_sdf.plugins.scene.lights.SDFLights`, made
    outside any loop, as its kernel inputs must be) and ``plan``: the
    prepared scene's (:mod:`~mi_sdf.plugins.scene.prepared`). ``sampler``:
    the pass's random numbers. ``seeds`` (the lanes'
    :meth:`RandomStream.seeds`): in a derivative pass, the boundary terms
    of SDF silhouettes and creases are searched and traced in the replay's
    loop; in its primal pass, searched and written into ``record``.
    ``record`` (a :class:`~.hit_record.HitRecord`): the primal pass of a
    derivative pass writes each vertex's hit into it, and that pass's replay
    reads them back instead of tracing.

    A dataclass, so that a loop whose body reads it carries its Dr.Jit
    fields (the sampler's state above all) as loop state."""
    mode: dr.ADMode
    scene: mi.Scene
    queries: object
    boundary: object
    lights: object
    plan: object
    sampler: object
    seeds: object = None
    record: object = None

    @classmethod
    def of(cls, mode, prepared, sampler, seeds=None, record=None):
        """The pass of ``mode`` over ``prepared`` (a
        :class:`~mi_sdf.plugins.scene.prepared.PreparedScene`)."""
        return cls(mode, prepared.scene, prepared.queries, prepared.boundary, prepared.lights,
                   prepared.plan, sampler, seeds, record)

    @property
    def primal(self):
        """A primal pass: radiance only, nothing propagated."""
        return self.mode == dr.ADMode.Primal

    @property
    def recording(self):
        """The primal pass of a derivative pass, writing its record."""
        return self.record is not None and self.primal

    @property
    def replay(self):
        """The replay of a derivative pass, reading its primal pass's record."""
        return self.record is not None and not self.primal

    @property
    def recorded_bands(self):
        """The record, where the replay reads the band entries from it."""
        return self.record if self.replay and self.record.bands else None

    def inside(self, sampler):
        """The primal pass of a path traced just inside a silhouette (or
        across a crease) with random numbers of its own (``sampler``)."""
        return Pass(dr.ADMode.Primal, self.scene, self.queries, self.boundary, self.lights,
                    self.plan, sampler)


class _Vertex:
    """What the phases of one path vertex hand on to each other (within one
    loop iteration: no loop state). ``si``: the hit's interaction, attached
    in derivative passes; ``hit.si`` stays detached."""

    def __init__(self, hit, si, blocked_before=None):
        self.hit, self.si = hit, si
        #: The replay: whether the primal pass found this vertex's shadow ray blocked.
        self.blocked_before = blocked_before
        #: The primal pass of a derivative pass: the band entries it wrote
        #: (the record's bits ``BAND``, ``BAND2``).
        self.in_band = mi.UInt32(0)
        #: Emission here, with its MIS weight and the path's throughput.
        self.Le = None
        self.active_next = self.bsdf = self.bsdf_ctx = None
        #: Emitter sampling: the light it brings, whether its shadow ray is blocked.
        self.Lr_dir, self.blocked = mi.Spectrum(0.0), mi.Bool(False)
        #: (BSDF sample, weight), where emitter sampling drew them already.
        self.sampled = None


class Paths:
    """Path sampling for one integrator (``name`` labels its loops) and the
    settings it takes from it at each render (:meth:`configure`)."""

    def __init__(self, name, integrator):
        self.name = name
        self.configure(integrator)

    def configure(self, integrator):
        """Take ``integrator``'s settings now (its ``sample`` calls this, so
        that one set on a loaded integrator applies): ``max_depth``,
        ``rr_depth``, ``hide_emitters``, and for derivative passes ``band``
        (a fraction of each SDF's size: the silhouette band of the boundary
        terms) and ``indirect_boundary`` (whether bounce rays get them too,
        besides camera and shadow rays). Values, not a reference to the
        integrator: a reference cycle through a Mitsuba plugin kept every
        scene and its Dr.Jit variables alive until a garbage collection."""
        self.max_depth, self.rr_depth = integrator.max_depth, integrator.rr_depth
        self.hide_emitters = integrator.hide_emitters
        self.band_fraction = getattr(integrator, "band", None)
        self.indirect_boundary = getattr(integrator, "indirect_boundary", True)

    @dr.syntax
    def trace(self, ctx, ray, L, δL, active, depth=0, after=None):
        """Trace one path per lane from ``ray`` (its first vertex at
        ``depth``) in the pass ``ctx`` (:class:`Pass`); returns its final
        :class:`PathState`. In a derivative pass, boundary terms of SDF
        silhouettes and creases are propagated along camera rays, and along
        bounce rays where ``indirect_boundary`` (see :class:`Pass` for where
        they are searched). ``after``: the state of a path whose vertex
        ``ray`` leaves, whose BSDF sample weighs emission at the first hit
        (MIS) as it does for ``after``'s own next vertex."""
        state = PathState(ray, L, δL, active, depth)
        if after is not None:
            state.prev_si, state.prev_bsdf_pdf = after.prev_si, after.prev_bsdf_pdf
            state.prev_bsdf_delta = after.prev_bsdf_delta
        if dr.hint(ctx.plan.unrolled and ctx.primal, mode="scalar"):
            # Direct lighting: at most two vertices, unrolled (no loop). Not
            # in derivative passes: outside a symbolic loop, each gradient
            # reaching a parameter is summed over the lanes at once, and
            # each such sum launches a kernel that re-runs the whole path.
            for k in range(self.max_depth):
                state = self._vertex(ctx, state, last=k == self.max_depth - 1)
        else:
            # Dr.Jit's loop optimisation records a loop body a second time
            # when a state variable comes out unchanged (here the rays'
            # time, samplers' stream constants, and in a pass's mode what
            # it does not update), and every loop nested in it with it: the
            # Python tracing of every render would double, and grow four
            # times in the nested paths of a derivative pass. (Unchanged
            # variables then stay in the loop's state, where LLVM's own
            # optimiser sees them unchanged.)
            with dr.scoped_set_flag(dr.JitFlag.OptimizeLoops, False):
                while dr.hint(state.active, max_iterations=self.max_depth,
                              label=self.name if ctx.primal else
                              f"{self.name} ({ctx.mode.name})"):
                    state = self._vertex(ctx, state, last=False)
        return state

    def _vertex(self, ctx, s, last):
        """One path vertex, in the phases of Mitsuba's ``prb``: the hit
        (:meth:`_intersection`), the boundary terms of the ray arriving
        at it (:meth:`_boundary_terms`), emission (:meth:`_emission_at`),
        emitter sampling with a shadow ray that sees SDFs and its boundary
        term (:meth:`_emitter_sampling`), BSDF sampling with the adjoint of
        the vertex's contribution (:meth:`_bsdf_sampling`), Russian
        roulette (:meth:`_russian_roulette`). ``last``: the unrolled
        path's last vertex, which emits only."""
        v = self._intersection(ctx, s)
        self._boundary_terms(ctx, s, v)
        self._emission_at(ctx, s, v)
        if last:
            return self._last_vertex(ctx, s, v)
        v.active_next = s.active & v.si.is_valid() & (s.depth + 1 < self.max_depth)
        v.bsdf, v.bsdf_ctx = v.si.bsdf(s.ray), mi.BSDFContext()
        self._emitter_sampling(ctx, s, v)
        if ctx.recording:
            ctx.record.write(s.depth, v.hit, v.blocked, s.active, v.in_band)
        self._bsdf_sampling(ctx, s, v)
        self._russian_roulette(ctx, s, v)
        return s

    # --------------------------------------------------- vertex phases
    @staticmethod
    def _intersection(ctx, s):
        """The vertex's hit: traced, or in a replay rebuilt from its record
        (re-attached as it is built, the shadow ray's outcome read too); in
        the other derivative passes re-attached after tracing."""
        queries, blocked_before = ctx.queries, None
        if ctx.replay:
            found, index, t, blocked_before = ctx.record.read(s.depth, s.active)
            with dr.resume_grad():
                hit = queries.recorded_hit(s.ray, t, index, found, s.active,
                                           coherent=s.depth == 0)
            si, hit.si = hit.si, dr.detach(hit.si)
            hit.spawn_offset = dr.detach(hit.spawn_offset)
        else:
            # (Camera rays are coherent, as in Mitsuba's path: Embree traces
            # a packet of them together.)
            hit = queries.ray_intersect(s.ray, s.active, coherent=s.depth == 0)
            si = hit.si
        if not ctx.primal and not ctx.replay:
            with dr.resume_grad():
                si = ctx.boundary.reattach(hit, s.ray)
        return _Vertex(hit, si, blocked_before)

    def _boundary_terms(self, ctx, s, v):
        """Where SDFs move: the primal pass of a derivative pass writes the
        bands the arriving ray meets into its record (:meth:`_record_bands`);
        a derivative pass propagates their terms (:meth:`_incoming_boundary`).
        (After the hit is re-attached: what the node parameters derive
        lazily for it must not first be made inside a conditional.)"""
        if ctx.primal and ctx.seeds is not None:
            v.in_band = self._record_bands(ctx, s, v.hit)
        elif ctx.seeds is not None or ctx.recorded_bands is not None:
            self._incoming_boundary(ctx, s, v.hit)

    def _emission_at(self, ctx, s, v):
        """The radiance emitted at the hit towards the path, weighted by MIS
        and the path's throughput (attached in derivative passes)."""
        with dr.resume_grad(when=not ctx.primal):
            Le, mis = self.emission(ctx, v.si, s,
                                    s.active & ~(self.hide_emitters & (s.depth == 0)))
            v.Le = s.β * mis * Le

    def _last_vertex(self, ctx, s, v):
        """The unrolled path's last vertex: its emission, and the path ends."""
        if ctx.recording:
            ctx.record.write(s.depth, v.hit, mi.Bool(False), s.active, v.in_band)
        s.valid |= s.active & v.si.is_valid()
        s.L = (s.L + v.Le) if ctx.primal else (s.L - v.Le)
        self.backpropagate(ctx.mode, s, v.Le)
        s.active = mi.Bool(False)
        return s

    def _emitter_sampling(self, ctx, s, v):
        """Emitter sampling where the plan calls for it (SDF emitters sampled
        by ``ctx.lights``), with a shadow ray that sees SDFs (not traced in
        a replay: its outcome is recorded), MIS against BSDF sampling, and
        in derivative passes the sample seen from the moving shading point
        and the shadow ray's boundary term (:meth:`_shadow_boundary`)."""
        if not ctx.plan.emitter_sampling:
            return
        queries, sampler, si = ctx.queries, ctx.sampler, v.si
        active_em = v.active_next & mi.has_flag(v.bsdf.flags(), mi.BSDFFlags.Smooth)
        ds, em_weight, target = ctx.lights.sample_direction(v.hit, sampler.next_2d(), active_em)
        active_em &= ds.pdf != 0.0
        shadow = queries.spawn_ray_to(v.hit, target)
        v.blocked = v.blocked_before if ctx.replay else queries.ray_test(shadow, active_em)
        active_em &= ~v.blocked
        with dr.resume_grad(when=not ctx.primal):
            if not ctx.primal:
                ds, em_weight = self._attach_emitter_sample(ctx.scene, si, ds, em_weight,
                                                            active_em)
            wo = si.to_local(ds.d)
            if ctx.primal:
                # One BSDF call evaluates the light sample and samples the
                # next direction, as Mitsuba's path does (two virtual calls
                # cost more per sample). Derivative passes evaluate attached
                # and sample detached: two calls there.
                bsdf_val, bsdf_pdf, bsdf_sample, bsdf_weight = v.bsdf.eval_pdf_sample(
                    v.bsdf_ctx, si, wo, sampler.next_1d(), sampler.next_2d(), v.active_next)
                v.sampled = bsdf_sample, bsdf_weight
            else:
                bsdf_val, bsdf_pdf = v.bsdf.eval_pdf(v.bsdf_ctx, si, wo, active_em)
            mis_em = dr.select(ds.delta, 1.0, mis_weight(ds.pdf, bsdf_pdf))
            v.Lr_dir = dr.select(active_em, s.β * mis_em * bsdf_val * em_weight, 0.0)
            if not ctx.primal and ctx.boundary.moving:
                # The light this unoccluded shadow ray delivers is what an
                # SDF silhouette next to it would take away: with its MIS
                # weight where BSDF-sampled rays carry boundary terms too
                # (``indirect_boundary``), else without (the light samples
                # alone estimate the whole shadow boundary).
                weight = mis_em if self.indirect_boundary else 1.0
                delivered = dr.detach(s.β * weight * bsdf_val * em_weight)
                self._shadow_boundary(ctx, s, v.hit, shadow, ds, delivered, active_em)

    def _shadow_boundary(self, ctx, s, hit, shadow, ds, delivered, active):
        """The boundary term of the unoccluded ``shadow`` ray (lanes
        ``active``) towards the emitter sample ``ds``: -``delivered`` where
        it passes within the band of an SDF silhouette, the ray leaving the
        moving shading point ``hit``."""
        boundary = ctx.boundary
        band = self.band(boundary, shadow, active)

        def shadow_term():
            # (The moving shading point is attached again in here: AD edges
            # must not leave the conditional.)
            with dr.resume_grad():
                p = boundary.moving_point(s.ray, hit.sdf_t, hit.sdf_index, hit.sdf_found)
                return self.band_term(boundary, _moving(shadow, p, ds), -delivered, *band)
        self._propagate_where(ctx, s, band[0], shadow_term, "sdf_prb_shadow_boundary")

    def _bsdf_sampling(self, ctx, s, v):
        """BSDF sampling (unless emitter sampling drew the sample already):
        the vertex's radiance added to the path's, in derivative passes its
        adjoint with that of the radiance arriving through the BSDF from
        further along the path; then the path's next ray, throughput and
        MIS state."""
        si, bsdf, bsdf_ctx = v.si, v.bsdf, v.bsdf_ctx
        if v.sampled is None:
            v.sampled = bsdf.sample(bsdf_ctx, dr.detach(si), ctx.sampler.next_1d(),
                                    ctx.sampler.next_2d(), v.active_next)
        bsdf_sample, bsdf_weight = v.sampled
        wo_world = dr.detach(si).to_world(bsdf_sample.wo)

        s.L = (s.L + v.Le + v.Lr_dir) if ctx.primal else (s.L - v.Le - v.Lr_dir)
        if not ctx.primal:
            with dr.resume_grad():
                # Radiance arriving from further along the path, through
                # this vertex's BSDF (the sampled world direction is held
                # fixed while the surface and its frame move).
                bsdf_val_next = bsdf.eval(bsdf_ctx, si, si.to_local(wo_world), v.active_next)
                Lr_ind = s.L * dr.relative_grad(bsdf_val_next)
                self.backpropagate(ctx.mode, s, v.Le + v.Lr_dir + Lr_ind)

        if not ctx.primal and ctx.boundary.moving:  # (what the boundary terms read)
            s.prev_ray, s.prev_sdf_t = mi.Ray3f(s.ray), v.hit.sdf_t
            s.prev_sdf_index, s.prev_sdf_found = v.hit.sdf_index, v.hit.sdf_found
        s.ray = ctx.queries.spawn_ray(v.hit, wo_world)
        s.η *= bsdf_sample.eta
        s.β *= bsdf_weight
        s.valid |= s.active & si.is_valid() & \
            ~mi.has_flag(bsdf_sample.sampled_type, mi.BSDFFlags.Null)
        # Only what emission's MIS at the next vertex reads (as Mitsuba's
        # path keeps): a whole surface interaction in the loop state costs
        # instructions in every sample.
        done = dr.detach(si, True)
        s.prev_si = mi.Interaction3f(done.t, done.time, done.wavelengths, done.p, done.n)
        s.prev_bsdf_pdf = bsdf_sample.pdf
        s.prev_bsdf_delta = mi.has_flag(bsdf_sample.sampled_type, mi.BSDFFlags.Delta)
        s.depth = s.depth + dr.select(si.is_valid(), 1, 0)

    def _russian_roulette(self, ctx, s, v):
        """Russian roulette from ``rr_depth`` on; the path goes on where it
        survives, has a next vertex and carries light."""
        β_max = dr.max(mi.unpolarized_spectrum(s.β))
        rr_active = s.depth >= self.rr_depth
        rr_prob = dr.minimum(β_max * dr.square(s.η), 0.95)
        rr_continue = ctx.sampler.next_1d() < rr_prob
        s.β = dr.select(rr_active, s.β * dr.rcp(dr.maximum(rr_prob, 1e-30)), s.β)
        s.active = v.active_next & (~rr_active | rr_continue) & (β_max != 0.0)

    # ------------------------------------------ boundary terms of rays
    def _incoming_boundary(self, ctx, s, hit):
        """The boundary terms of what the ray arriving at this vertex sees:
        SDF silhouettes that it passes within the band (camera rays, and
        bounce rays where ``indirect_boundary``), and at the camera's first
        hit, set-operation creases between two faces it sees
        (:meth:`_bands_met`). Each is a path traced just inside the
        silhouette or just across the crease (:meth:`_inside_light`),
        against what the rest of this path brings, ``s.L`` in the replay,
        times -∂h/∂θ / band, h being the ray's miss distance or the crease
        margin. The ray leaves the previous vertex as it moves (its
        direction held, as path replay holds sampled directions): a dent
        that grows like itself keeps the sky its points see. Propagated
        where the ray is in a band only (about 1 % of rays): in the
        replay's loop, so that camera and bounce rays share one kernel.

        Where the pass reads band entries (``ctx.recorded_bands``: the
        primal pass found the bands, and :meth:`trace_band_entries` traced
        their inside paths in dense packets): read there. Else (``ctx.seeds``)
        searched and traced here, each inside path in the packet of its
        lane, whose other lanes wait for it.

        Emission on the silhouette's own surface, just inside, is weighted
        by MIS against emitter sampling at the previous vertex. For the
        ray's origin moving that is right: emitter sampling holds its
        points fixed on the light (in area measure, where the light's limb
        needs no term) and carries the rest. For the silhouette itself
        moving (an emitting SDF's own radius or place) it is not: emitter
        sampling never sees its light move, so that part of the miss
        distance's change weighs the emission 1 (weighted by MIS, the
        gradient of an emitting SDF's own size on what it lights would
        lose the share MIS gives emitter sampling; weighted 1 throughout,
        the origin's motion would count light that emitter sampling
        carries already)."""
        boundary, record = ctx.boundary, ctx.recorded_bands
        near = ctx.queries.clipped(s.ray, hit.si.t)
        if record is None:
            band, on_crease, beyond = self._bands_met(ctx, s, hit, near)
            where = band[0] | on_crease
        else:
            where, slot = record.band_at(s.depth, s.active)

        def term():
            if record is None:
                at, crease = band, on_crease
                light, own_light = self._inside_light(
                    ctx, BandEntry(s.ray, band, beyond, s, ctx.seeds), on_crease)
            else:
                entry, light, own_light = record.band_entry(slot, where)
                at = entry.band
                crease = where & ~entry.found
            delta = s.β * light - s.L
            with dr.resume_grad():
                result = self._silhouette_term(ctx, s, near, at, delta, own_light)
                result += self._crease_term(ctx, s, hit, crease, delta)
            return result
        self._propagate_where(ctx, s, where, term, "sdf_prb_incoming_boundary")
        self._second_silhouette_boundary(ctx, s, near, band if record is None else None)

    def _silhouette_term(self, ctx, s, near, band, delta, own_light):
        """The boundary term of the silhouette that ``near`` (the ray
        arriving at this vertex, up to its hit) passes in ``band``: ``delta``
        times -∂g/∂θ / width, the ray leaving the previous vertex as it
        moves; and where SDFs emit, the silhouette's own emission just
        inside (``own_light``) for its own motion (see
        :meth:`_incoming_boundary`). Attached."""
        boundary = ctx.boundary
        p = boundary.moving_point(s.prev_ray, s.prev_sdf_t, s.prev_sdf_index,
                                  band[0] & s.prev_sdf_found)
        moving = mi.Ray3f(near.o + (p - dr.detach(p)), near.d, near.maxt, near.time,
                          near.wavelengths)
        result = self.band_term(boundary, moving, delta, *band)
        if ctx.lights.lights:  # (SDF emitters: else nothing emits on an SDF)
            # (band_term is linear in the change of the miss distance:
            # along the fixed ray, the silhouette's own.)
            result += self.band_term(boundary, near, s.β * own_light, *band)
        return result

    def _second_silhouette_boundary(self, ctx, s, near, band):
        """The boundary term of a second silhouette that ``near`` passes in
        its band, beyond the first (``band``, where this pass searches the
        bands; else both are read from the record): through the bars of a
        frame, past a rim onto another, the ray is in the bands of both, and each
        silhouette's term needs all the rays of its band (with the first
        alone, the second's band would lose the rays that pass the first).
        Its path just inside has a random stream of its own; where the
        pass reads band entries, it was traced apart from the replay as the
        first silhouettes' are, else here."""
        record = ctx.recorded_bands
        if record is None:
            second = self._second_band(ctx, near, band)
        else:
            where, slot = record.band_at(s.depth, s.active, second=True)

        def term():
            if record is None:
                light, own_light = self._inside_light(
                    ctx, self._second_entry(ctx, s, near, second), mi.Bool(False))
                at = second
            else:
                entry, light, own_light = record.band_entry(slot, where)
                at = entry.band
            with dr.resume_grad():
                return self._silhouette_term(ctx, s, near, at, s.β * light - s.L, own_light)
        self._propagate_where(ctx, s, second[0] if record is None else where, term,
                              "sdf_prb_second_silhouette")

    @staticmethod
    def _second_entry(ctx, s, near, second):
        """The :class:`~.hit_record.BandEntry` of the second silhouette
        ``second`` that ``near`` passes, its random stream its own."""
        seed = mi.sample_tea_32(ctx.seeds, mi.UInt32(1))[0]
        # (No crease: its aim point unused.)
        return BandEntry(s.ray, second, mi.Point3f(near.o + near.d), s, seed)

    def _second_band(self, ctx, near, band):
        """The silhouette band that ``near`` passes next, one band width
        beyond the silhouette of ``band`` (lanes where that is found), as
        :meth:`band` gives it, its t along ``near``; searched in a
        conditional: only the packets holding a ray in a band run it."""
        found, _, t, width = band

        def search(t, width):
            skip = t + width
            ray = mi.Ray3f(near.o + near.d * skip, near.d, dr.maximum(near.maxt - skip, 0.0),
                           near.time, near.wavelengths)
            f, index, t_next, w = self.band(ctx.boundary, ray, found & (skip < near.maxt))
            return f, mi.UInt32(index), dr.select(f, t_next + skip, 0.0), mi.Float(w)

        def none(t, width):
            return mi.Bool(False), mi.UInt32(0), mi.Float(0.0), mi.Float(1.0)
        return dr.if_stmt((t, width), found, search, none, mode="symbolic",
                          label="sdf_prb_second_band")

    def _crease_term(self, ctx, s, hit, crease, delta):
        """The boundary term of the camera's first hit ``hit`` within the
        band of a crease (lanes ``crease``): ``delta`` times -∂h/∂θ / band,
        h the crease margin. (Attached again in here: AD edges must not
        leave the conditional.)"""
        boundary = ctx.boundary
        h, _, _ = boundary.crease(ctx.queries.placement_interaction(
            s.ray, hit.sdf_t, hit.sdf_index, crease, shading=False),
            hit.sdf_index, crease, self.band_fraction)
        crease_width = boundary.band_width(self.band_fraction, hit.sdf_index, crease)
        return dr.select(crease, delta * (dr.detach(h) - h) / crease_width, 0.0)

    def _bands_met(self, ctx, s, hit, near):
        """Where the ray arriving at this vertex (``near``: up to its hit)
        passes next to an SDF silhouette (:meth:`band`: found, index, t,
        width) or, at the camera's first hit, next to a crease
        (:meth:`_crease_band`: on the crease, and the point across it that
        a camera ray aims at)."""
        camera = s.depth == 0
        band = self.band(ctx.boundary, near,
                         s.active if self.indirect_boundary else s.active & camera)
        first = s.active & camera & hit.sdf_found
        on_crease, beyond = self._crease_band(ctx, s.ray, hit, first, band[0])
        return band, on_crease, beyond

    def _inside_light(self, ctx, entry, on_crease):
        """What a path just across the silhouette that ``entry``'s ray passes
        in its band (:func:`silhouette_inside_ray`), or, where
        ``on_crease``, just across the crease at ``entry.beyond``, brings
        (a :class:`~.hit_record.BandEntry`: traced with
        :class:`RandomStream` (``entry.seed``, ``entry.depth``), its first
        vertex at that depth, after the vertex whose MIS state the entry
        holds); and the share of the silhouette's own emission there that
        MIS gave emitter sampling, which never sees it move (see
        :meth:`_incoming_boundary`). Detached."""
        ray, band = entry.ray, entry.band
        found, index = band[0], band[1]
        after = PathState()
        after.prev_si, after.prev_bsdf_pdf = entry.prev_si, entry.prev_bsdf_pdf
        after.prev_bsdf_delta = entry.prev_bsdf_delta
        with dr.suspend_grad():  # (a primal path: nothing attached leaves it)
            inside_ray, t_own = self.inside_ray(ctx, ray, band)
            across_ray = mi.Ray3f(ray.o, dr.normalize(entry.beyond - ray.o), ray.maxt, ray.time,
                                  ray.wavelengths)
            inside = self.trace(ctx.inside(RandomStream(entry.seed, entry.depth)),
                                dr.select(found, inside_ray, across_ray),
                                mi.Spectrum(0.0), mi.Spectrum(0.0), found | on_crease,
                                depth=entry.depth, after=after)
            own_light = mi.Spectrum(0.0)
            if ctx.lights.lights:
                own = found & (t_own < dr.inf)
                si_own = ctx.queries.placement_interaction(
                    inside_ray, dr.select(own, t_own, 0.0), index, own)
                Le_own, mis_own = self.emission(ctx, si_own, after, own)
                own_light = (1.0 - mis_own) * Le_own
        return inside.L, own_light

    def _record_bands(self, ctx, s, hit):
        """The primal pass of a derivative pass: the bands the ray arriving
        at this vertex meets (:meth:`_bands_met`), written into the record
        for :meth:`trace_band_entries` to trace densely and the replay to
        read, and a second silhouette's further along the ray
        (:meth:`_second_band`). Returns the record's bits of the entries
        written (``BAND``, ``BAND2``)."""
        near = ctx.queries.clipped(s.ray, hit.si.t)
        band, on_crease, beyond = self._bands_met(ctx, s, hit, near)
        where = band[0] | on_crease
        second = self._second_band(ctx, near, band)
        ctx.record.write_band(s.depth, ((BandEntry(s.ray, band, beyond, s, ctx.seeds), where),
                                        (self._second_entry(ctx, s, near, second), second[0])))
        return dr.select(where, mi.UInt32(BAND), 0) | dr.select(second[0], mi.UInt32(BAND2), 0)

    def trace_band_entries(self, ctx):
        """Trace the paths just inside the silhouettes (and across the
        creases) that the primal pass of ``ctx`` (a replay) met, written
        into its record, in packets of their own: one entry per lane, all
        of them busy (traced in the replay's loop, each would hold the
        other lanes of its SIMD packet for its whole length; see
        :mod:`~.hit_record`)."""
        ctx.record.band_entries(lambda entry: self._inside_light(ctx, entry, ~entry.found))

    def _crease_band(self, ctx, ray, hit, first, silhouette):
        """Where the camera's first SDF hit (lanes ``first``, not in a
        ``silhouette`` band) lies within the band of a set-operation crease
        between two faces the camera sees: (on the crease, the point just
        across it that a camera ray aims at). Its band lies
        on one side only: the face seen more squarely, whose hits move least
        as the surface moves (hits on the other move as 1/cos along the
        ray). Searched in a symbolic conditional: in the replay's loop only
        the packets holding a camera ray's hit run it."""
        boundary = ctx.boundary

        def test(ray):
            width = boundary.band_width(self.band_fraction, hit.sdf_index, first)
            h, other, beyond = boundary.crease(hit.si, hit.sdf_index, first, self.band_fraction)
            facing_other = -dr.dot(normalize_or(other, -ray.d), ray.d)
            on = first & ~silhouette & (h > 0) & (h < width) & (facing_other > 0) & \
                (-dr.dot(hit.si.n, ray.d) >= facing_other)
            return on, mi.Point3f(beyond)

        def none(ray):  # (an aim point off the ray's origin: a finite direction)
            return mi.Bool(False), mi.Point3f(ray.o + ray.d)
        return dr.if_stmt((ray,), first, test, none, mode="symbolic",
                          label="sdf_prb_crease_band")

    def _propagate_where(self, ctx, s, where, term, label):
        """Propagate the contribution ``term()`` (built inside) of the lanes
        ``where``, in a symbolic conditional: the lanes of a boundary band
        are a few %, and the work of building the term and of its adjoint
        then runs only in the SIMD packets that hold one."""
        def attach(δL):
            t = PathState(); t.δL = δL
            self.backpropagate(ctx.mode, t, term())
            return t.δL
        s.δL = dr.if_stmt((s.δL,), where, attach, lambda δL: δL, mode="symbolic",
                          label=label)

    # ---------------------------------------------------------- shared
    @staticmethod
    def emission(ctx, si, s, active):
        """The radiance emitted at ``si``, reached by the BSDF sample of the
        vertex that path state ``s`` leaves, and its MIS weight against
        emitter sampling there (1 after a delta BSDF)."""
        emitter = si.emitter(ctx.scene)
        # Masks keep the emitter's virtual calls off lanes that hit none.
        active = active & (emitter != None)  # noqa: E711
        ds = mi.DirectionSample3f(ctx.scene, si, s.prev_si)
        em_pdf = ctx.lights.pdf_direction(s.prev_si, ds, active & ~s.prev_bsdf_delta)
        mis = dr.select(s.prev_bsdf_delta, 1.0, mis_weight(s.prev_bsdf_pdf, em_pdf))
        return dr.select(active, emitter.eval(si, active & (s.prev_bsdf_pdf > 0)), 0.0), mis

    @staticmethod
    def backpropagate(mode, s, Lo):
        """Send this vertex's attached contribution ``Lo`` along the adjoint
        radiance (reverse mode) or collect its tangent (forward mode)."""
        if mode == dr.ADMode.Primal:
            return
        # A vertex's contribution may not depend on the parameters at all
        # (AllowNoGrad). Vertices and the boundary terms each propagate on
        # their own: forward mode must keep the input tangents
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
        # (normalize_or: lanes without a sample have ds.p = si.p.)
        ds.d = dr.replace_grad(ds.d, dr.select(is_infinite, ds.d,
                                               normalize_or(ds.p - si.p, ds.d)))
        em_val = scene.eval_emitter_direction(si, ds, active)
        inv_pdf = dr.select(ds.pdf != 0, dr.rcp(ds.pdf), 0.0)
        em_weight = dr.replace_grad(em_weight, em_val * dr.detach(inv_pdf))
        # Solid angle -> area: the sampled point stays, the shading point moves.
        is_surface = mi.has_flag(ds.emitter.flags(), mi.EmitterFlags.Surface)
        J = solid_angle_to_area_jacobian(si.p, dr.detach(ds.p), dr.detach(ds.n),
                                         active & is_surface)
        return ds, em_weight * dr.relative_grad(J)

    def band(self, boundary, ray, active):
        """Where ``ray`` passes next to an SDF silhouette (detached):
        (found, shape index, t, band width)."""
        with dr.suspend_grad():
            return boundary.silhouette(ray, self.band_fraction, active)

    @staticmethod
    def inside_ray(ctx, ray, band):
        """The ray just inside the silhouette that ``ray`` passes in
        ``band``, and its distance to the silhouette's own surface
        (:func:`silhouette_inside_ray`)."""
        found, index, t, width = band
        with dr.suspend_grad():
            g, n = ctx.boundary.silhouette_field(ray, t, index, found, width)
        return silhouette_inside_ray(ctx.queries, ray, t, g, n, index, found)

    @staticmethod
    def band_term(boundary, ray, delta, found, index, t, width):
        """The boundary term of ``ray``'s visibility: ``delta`` (radiance
        just inside the silhouette minus the ray's own) times -∂g/∂θ /
        band, where the ray misses the SDF by g within the band."""
        g, _ = boundary.silhouette_field(ray, t, index, found, width)
        g0 = dr.detach(g)
        in_band = found & (g0 > 0) & (g0 < width)
        return dr.select(in_band, delta * (g0 - g) / width, 0.0)


def _moving(shadow, p, ds):
    """The shadow ray ``shadow`` leaving the moving shading point ``p``
    (attached), towards the sampled emitter point (or in the sampled
    direction, for emitters at infinity): its miss distance then changes
    with the surface the shadow falls on as well as with the occluder."""
    o = shadow.o + (p - dr.detach(p))
    flags = ds.emitter.flags()
    is_infinite = mi.has_flag(flags, mi.EmitterFlags.Infinite) | \
        mi.has_flag(flags, mi.EmitterFlags.DeltaDirection)
    d = dr.select(is_infinite, shadow.d, dr.normalize(dr.detach(ds.p) - o))
    return mi.Ray3f(o, d, shadow.maxt, shadow.time, shadow.wavelengths)


def silhouette_inside_ray(queries, ray, t, g, n, index, active):
    """A ray from the camera just across the silhouette that ``ray``
    passes at ray(t), by g: one that meets the silhouette's own surface,
    near ray(t), rather than what lies behind it; and its distance to that
    surface (SDF ``index``), infinite where it meets another first.

    Its aim point moves from ray(t) perpendicular to the ray, down the
    field's gradient, by δ = (g + INSIDE_EPS_FACTOR·eps)·2^k, k = 0, 1,
    ... until the ray towards it hits a surface before ray(t) or at most
    2δ beyond: the silhouette's own surface. At a smooth silhouette
    k = 0 does (it meets the surface sqrt(2·inset·radius) before the
    tangent point, where the normal is tilted by a fraction of a degree;
    aiming a whole band width inside would tilt it by degrees and brighten
    the edges); a face seen head-on across a hole's rim is met about g
    beyond. Next to a CSG crease, where g underestimates the distance to
    the crease, a few doublings reach the visible face. (Accepting any
    hit nearer than ``ray``'s own would take the wall just behind a dent's
    rim, seen nearly edge-on, for the face across the rim.)"""
    n_perp = n - ray.d * dr.dot(n, ray.d)
    length = dr.maximum(dr.norm(n_perp), MIN_PERP)
    inset = g + INSIDE_EPS_FACTOR * queries.eps_of(index, active)
    step = n_perp * (inset / (length * length))
    x = ray(t)

    def aimed(k):
        to = x - step * dr.power(2.0, mi.Float(k)) - ray.o
        return mi.Ray3f(ray.o, dr.normalize(to), dr.largest(mi.Float), ray.time,
                        ray.wavelengths)

    def cond(k, done, t_own):
        return active & ~done & (k < INSIDE_DOUBLINGS)

    def body(k, done, t_own):
        hit = queries.ray_intersect(aimed(k), active & ~done, shading=False)
        window = 2.0 * inset * dr.power(2.0, mi.Float(k)) / length
        done = hit.si.is_valid() & (hit.si.t < t + window)
        own = done & hit.sdf_found & (hit.sdf_index == index)
        return dr.select(done, k, k + 1), done, dr.select(own, hit.sdf_t, t_own)

    k, _, t_own = dr.while_loop((mi.UInt32(0), mi.Bool(False), mi.Float(dr.inf)), cond, body,
                                label="sdf_prb_inside_ray")
    return aimed(dr.minimum(k, INSIDE_DOUBLINGS - 1)), t_own
