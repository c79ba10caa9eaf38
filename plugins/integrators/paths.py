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
from mitsuba.python.ad.integrators.common import mis_weight, solid_angle_to_area_jacobian

from mi_sdf.core.node import normalize_or

from mi_sdf.plugins.integrators.hit_record import BandEntry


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
        lane's index (a float sample has 2^23 values: 3.6 % of 300 k lanes
        shared one)."""
        draw = dr.reinterpret_array(mi.UInt32, sampler.clone().next_1d())
        return mi.sample_tea_32(draw, dr.arange(mi.UInt32, size))[0]

    def next_1d(self, active=True):
        return self.rng.next_float32(active)

    def next_2d(self, active=True):
        return mi.Point2f(self.rng.next_float32(active), self.rng.next_float32(active))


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
    def trace(self, mode, scene, tracer, plan, sampler, ray, L, δL, active, depth=0,
              seeds=None, after=None, record=None, *, lights):
        """Trace one path per lane from ``ray`` (its first vertex at
        ``depth``); returns its final :class:`PathState`. In a derivative
        pass, ``seeds`` (the lanes' :meth:`RandomStream.seeds`) switches on
        the boundary terms of SDF silhouettes and creases seen along camera
        rays, and along bounce rays where ``indirect_boundary``: searched
        and traced in the replay's loop, or, where ``record`` has room for
        them (``record.bands``), searched in the primal pass and written
        into the record (:meth:`trace_band_entries`). ``after``: the
        state of a path whose vertex ``ray`` leaves, whose BSDF sample
        weighs emission at the first hit (MIS) as it does for ``after``'s
        own next vertex. ``lights``: the scene's :class:`~.lights.SDFLights`
        (the prepared scene's: made outside any loop, as its kernel inputs
        must be). ``record`` (a :class:`~.hit_record.HitRecord`): the
        primal pass of a derivative pass writes each vertex's hit into it,
        and that pass's replay reads them back instead of tracing."""
        state = PathState(ray, L, δL, active, depth)
        if after is not None:
            state.prev_si, state.prev_bsdf_pdf = after.prev_si, after.prev_bsdf_pdf
            state.prev_bsdf_delta = after.prev_bsdf_delta
        if dr.hint(plan.unrolled and mode == dr.ADMode.Primal, mode="scalar"):
            # Direct lighting: at most two vertices, unrolled (no loop). Not
            # in derivative passes: outside a symbolic loop, each gradient
            # reaching a parameter is summed over the lanes at once, and
            # each such sum launches a kernel that re-runs the whole path.
            for k in range(self.max_depth):
                state = self._vertex(mode, scene, tracer, lights, plan, sampler, state,
                                     last=k == self.max_depth - 1, seeds=seeds,
                                     record=record)
        else:
            # Dr.Jit's loop optimisation records a loop body a second time
            # when a state variable comes out unchanged (here the rays'
            # time, samplers' stream constants, and in a pass's mode what
            # it does not update), and every loop nested in it with it:
            # that doubled the Python tracing of every render and
            # quadrupled it in the nested paths of a derivative pass.
            # (Unchanged variables then stay in the loop's state, where
            # LLVM's own optimiser sees them unchanged; kernel times were
            # the same within this machine's noise.)
            with dr.scoped_set_flag(dr.JitFlag.OptimizeLoops, False):
                while dr.hint(state.active, max_iterations=self.max_depth,
                              label=self.name if mode == dr.ADMode.Primal else
                              f"{self.name} ({mode.name})"):
                    state = self._vertex(mode, scene, tracer, lights, plan, sampler, state,
                                         last=False, seeds=seeds, record=record)
        return state

    def _vertex(self, mode, scene, tracer, lights, plan, sampler, s, last, seeds=None,
                record=None):
        """One path vertex, as in Mitsuba's ``prb``: emission, emitter
        sampling with a shadow ray that sees SDFs (SDF emitters sampled by
        ``lights``, :class:`~.lights.SDFLights`), BSDF sampling, Russian
        roulette; in a derivative pass, the adjoint of this vertex's
        contribution, and the shadow ray's boundary term."""
        primal = mode == dr.ADMode.Primal
        replay = record is not None and not primal
        if replay:
            found, index, t, blocked_before = record.read(s.depth, s.active)
            with dr.resume_grad():
                hit = tracer.recorded_hit(s.ray, t, index, found, s.active,
                                          coherent=s.depth == 0)
            si, hit.si = hit.si, dr.detach(hit.si)
            hit.spawn_offset = dr.detach(hit.spawn_offset)
        else:
            # (Camera rays are coherent, as in Mitsuba's path: Embree traces
            # a packet of them together.)
            hit = tracer.ray_intersect(s.ray, s.active, coherent=s.depth == 0)
            si = hit.si
        if not primal and not replay:
            with dr.resume_grad():
                si = tracer.reattach(hit, s.ray)
        in_band = mi.Bool(False)
        recorded_bands = record if replay and record.bands else None
        if primal and seeds is not None:
            in_band = self._record_bands(tracer, s, hit, record, seeds)
        elif seeds is not None or recorded_bands is not None:
            # (Derivative passes where SDFs move. After the hit is
            # re-attached: what the node parameters derive lazily for it
            # must not first be made inside a conditional.)
            self._incoming_boundary(mode, scene, tracer, lights, plan, seeds, s, hit,
                                    recorded_bands)
        with dr.resume_grad(when=not primal):
            Le, mis = self.emission(scene, lights, si, s,
                                    s.active & ~(self.hide_emitters & (s.depth == 0)))
            Le = s.β * mis * Le

        if last:
            if record is not None and primal:
                record.write(s.depth, hit, mi.Bool(False), s.active, in_band)
            s.valid |= s.active & si.is_valid()
            s.L = (s.L + Le) if primal else (s.L - Le)
            self.backpropagate(mode, s, Le)
            s.active = mi.Bool(False)
            return s

        active_next = s.active & si.is_valid() & (s.depth + 1 < self.max_depth)
        bsdf = si.bsdf(s.ray)
        ctx = mi.BSDFContext()

        Lr_dir = mi.Spectrum(0.0)
        blocked = mi.Bool(False)
        if plan.emitter_sampling:
            active_em = active_next & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
            ds, em_weight, target = lights.sample_direction(hit, sampler.next_2d(), active_em)
            active_em &= ds.pdf != 0.0
            shadow = tracer.spawn_ray_to(hit, target)
            blocked = blocked_before if replay else tracer.ray_test(shadow, active_em)
            active_em &= ~blocked
            with dr.resume_grad(when=not primal):
                if not primal:
                    ds, em_weight = self._attach_emitter_sample(scene, si, ds, em_weight,
                                                                active_em)
                wo = si.to_local(ds.d)
                if primal:
                    # One BSDF call evaluates the light sample and samples
                    # the next direction, as Mitsuba's path does (two
                    # virtual calls cost 1.3 % more instructions per sample
                    # on a scene without SDFs, benchmarks/no_sdf_overhead.py).
                    # Derivative passes evaluate attached and sample
                    # detached: two calls there.
                    bsdf_val, bsdf_pdf, bsdf_sample, bsdf_weight = bsdf.eval_pdf_sample(
                        ctx, si, wo, sampler.next_1d(), sampler.next_2d(), active_next)
                else:
                    bsdf_val, bsdf_pdf = bsdf.eval_pdf(ctx, si, wo, active_em)
                mis_em = dr.select(ds.delta, 1.0, mis_weight(ds.pdf, bsdf_pdf))
                Lr_dir = dr.select(active_em, s.β * mis_em * bsdf_val * em_weight, 0.0)
                if not primal and tracer.moving:
                    # The light this unoccluded shadow ray delivers is what
                    # an SDF silhouette next to it would take away: with
                    # its MIS weight where BSDF-sampled rays carry boundary
                    # terms too (``indirect_boundary``), else without (the light
                    # samples alone estimate the whole shadow boundary).
                    weight = mis_em if self.indirect_boundary else 1.0
                    delivered = dr.detach(s.β * weight * bsdf_val * em_weight)
                    band = self.band(tracer, shadow, active_em)

                    def shadow_term():
                        # (The moving shading point is attached again in
                        # here: AD edges must not leave the conditional.)
                        with dr.resume_grad():
                            p = tracer.moving_point(s.ray, hit.sdf_t, hit.sdf_index,
                                                    hit.sdf_found)
                            return self.band_term(tracer, _moving(shadow, p, ds),
                                                  -delivered, *band)
                    self._propagate_where(mode, s, band[0], shadow_term,
                                          "sdf_prb_shadow_boundary")

        if record is not None and primal:
            record.write(s.depth, hit, blocked, s.active, in_band)

        if not (primal and plan.emitter_sampling):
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
                self.backpropagate(mode, s, Le + Lr_dir + Lr_ind)

        if not primal and tracer.moving:  # (what the boundary terms read)
            s.prev_ray, s.prev_sdf_t = mi.Ray3f(s.ray), hit.sdf_t
            s.prev_sdf_index, s.prev_sdf_found = hit.sdf_index, hit.sdf_found
        s.ray = tracer.spawn_ray(hit, wo_world)
        s.η *= bsdf_sample.eta
        s.β *= bsdf_weight
        s.valid |= s.active & si.is_valid() & \
            ~mi.has_flag(bsdf_sample.sampled_type, mi.BSDFFlags.Null)
        # Only what emission's MIS at the next vertex reads (as Mitsuba's
        # path keeps): a whole surface interaction in the loop state cost
        # 1.5 % more instructions per sample (benchmarks/no_sdf_overhead.py).
        done = dr.detach(si, True)
        s.prev_si = mi.Interaction3f(done.t, done.time, done.wavelengths, done.p, done.n)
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

    def _incoming_boundary(self, mode, scene, tracer, lights, plan, seeds, s, hit,
                           record=None):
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

        ``record`` (the :class:`~.hit_record.HitRecord` of the primal pass,
        which found the bands and whose inside paths
        :meth:`trace_band_entries` traced in dense packets): read there.
        Else (``seeds``: the lanes' :meth:`RandomStream.seeds`) searched and
        traced here, each inside path in the packet of its lane, whose other
        lanes wait for it.

        Emission on the silhouette's own surface, just inside, is weighted
        by MIS against emitter sampling at the previous vertex. For the
        ray's origin moving that is right: emitter sampling holds its
        points fixed on the light (in area measure, where the light's limb
        needs no term) and carries the rest. For the silhouette itself
        moving (an emitting SDF's own radius or place) it is not: emitter
        sampling never sees its light move, so that part of the miss
        distance's change weighs the emission 1 (weighting it by MIS, an
        emitting sphere's radius lost 24 % of its gradient on the floor it
        lit; weighting all of it 1, a ball lit by an SDF light got +0.0075
        against a finite difference of -0.033)."""
        near = tracer.clipped(s.ray, hit.si.t)
        if record is None:
            band, on_crease, beyond = self._bands_met(tracer, s, hit, near)
            where = band[0] | on_crease
        else:
            where, slot = record.band_at(s.depth, s.active)

        def term():
            if record is None:
                at, crease = band, on_crease
                light, own_light = self._inside_light(scene, tracer, plan, lights, s.ray, band,
                                                      on_crease, beyond, s, s.depth, seeds)
            else:
                entry, light, own_light = record.band_entry(slot, where)
                at = (entry.found, entry.index, entry.t, entry.width)
                crease = where & ~entry.found
            found = at[0]
            delta = s.β * light - s.L
            with dr.resume_grad():
                p = tracer.moving_point(s.prev_ray, s.prev_sdf_t, s.prev_sdf_index,
                                        found & s.prev_sdf_found)
                moving = mi.Ray3f(near.o + (p - dr.detach(p)), near.d, near.maxt, near.time,
                                  near.wavelengths)
                result = self.band_term(tracer, moving, delta, *at)
                # (The crease margin attached again in here: AD edges must
                # not leave the conditional.)
                h, _, _ = tracer.crease(tracer.placement_interaction(
                    s.ray, hit.sdf_t, hit.sdf_index, crease, shading=False),
                    hit.sdf_index, crease, self.band_fraction)
                crease_width = tracer.band_width(self.band_fraction, hit.sdf_index, crease)
                result += dr.select(crease, delta * (dr.detach(h) - h) / crease_width, 0.0)
                if lights.lights:  # (SDF emitters: else nothing emits on an SDF)
                    # (band_term is linear in the change of the miss
                    # distance: along the fixed ray, the silhouette's own.)
                    result += self.band_term(tracer, near, s.β * own_light, *at)
            return result
        self._propagate_where(mode, s, where, term, "sdf_prb_incoming_boundary")

    def _bands_met(self, tracer, s, hit, near):
        """Where the ray arriving at this vertex (``near``: up to its hit)
        passes next to an SDF silhouette (:meth:`band`: found, index, t,
        width) or, at the camera's first hit, next to a crease
        (:meth:`_crease_band`: on the crease, and the point across it that
        a camera ray aims at)."""
        camera = s.depth == 0
        band = self.band(tracer, near,
                         s.active if self.indirect_boundary else s.active & camera)
        first = s.active & camera & hit.sdf_found
        on_crease, beyond = self._crease_band(tracer, s.ray, hit, first, band[0])
        return band, on_crease, beyond

    def _inside_light(self, scene, tracer, plan, lights, ray, band, on_crease, beyond, after,
                      depth, seeds):
        """What a path just across the silhouette that ``ray`` passes in
        ``band`` (:func:`silhouette_inside_ray`), or just across the crease
        at ``beyond``, brings (traced with :class:`RandomStream` (``seeds``,
        ``depth``), its first vertex at ``depth``, after ``after``'s vertex);
        and the share of the silhouette's own emission there that MIS gave
        emitter sampling, which never sees it move (see
        :meth:`_incoming_boundary`). Detached."""
        found, index = band[0], band[1]
        with dr.suspend_grad():  # (a primal path: nothing attached leaves it)
            inside_ray, t_own = self.inside_ray(tracer, ray, band)
            across_ray = mi.Ray3f(ray.o, dr.normalize(beyond - ray.o), ray.maxt, ray.time,
                                  ray.wavelengths)
            inside = self.trace(dr.ADMode.Primal, scene, tracer, plan,
                                RandomStream(seeds, depth),
                                dr.select(found, inside_ray, across_ray),
                                mi.Spectrum(0.0), mi.Spectrum(0.0), found | on_crease,
                                depth=depth, after=after, lights=lights)
            own_light = mi.Spectrum(0.0)
            if lights.lights:
                own = found & (t_own < dr.inf)
                si_own = tracer.placement_interaction(
                    inside_ray, dr.select(own, t_own, 0.0), index, own)
                Le_own, mis_own = self.emission(scene, lights, si_own, after, own)
                own_light = (1.0 - mis_own) * Le_own
        return inside.L, own_light

    def _record_bands(self, tracer, s, hit, record, seeds):
        """The primal pass of a derivative pass: the bands the ray arriving
        at this vertex meets (:meth:`_bands_met`), written into ``record``
        for :meth:`trace_band_entries` to trace densely and the replay to
        read. Returns the lanes that met one."""
        band, on_crease, beyond = self._bands_met(tracer, s, hit,
                                                  tracer.clipped(s.ray, hit.si.t))
        where = band[0] | on_crease
        record.write_band(s.depth, BandEntry(s.ray, band, beyond, s, seeds), where)
        return where

    def trace_band_entries(self, scene, tracer, plan, lights, record):
        """Trace the paths just inside the silhouettes (and across the
        creases) that ``record``'s primal pass met, in packets of their
        own: one entry per lane, all of them busy (traced in the replay's
        loop instead, each held the 15 other lanes of its packet; see
        :mod:`~.hit_record`)."""
        def trace(entry):
            after = PathState()
            after.prev_si, after.prev_bsdf_pdf = entry.prev_si, entry.prev_bsdf_pdf
            after.prev_bsdf_delta = entry.prev_bsdf_delta
            return self._inside_light(scene, tracer, plan, lights, entry.ray,
                                      (entry.found, entry.index, entry.t, entry.width),
                                      ~entry.found, entry.beyond, after, entry.depth,
                                      entry.seed)
        record.band_entries(trace)

    def _crease_band(self, tracer, ray, hit, first, silhouette):
        """Where the camera's first SDF hit (lanes ``first``, not in a
        ``silhouette`` band) lies within the band of a set-operation crease
        between two faces the camera sees: (on the crease, the point just
        across it that a camera ray aims at). Its band lies
        on one side only: the face seen more squarely, whose hits move least
        as the surface moves (hits on the other move as 1/cos along the
        ray). Searched in a symbolic conditional: in the replay's loop only
        the packets holding a camera ray's hit run it."""
        def test(ray):
            width = tracer.band_width(self.band_fraction, hit.sdf_index, first)
            h, other, beyond = tracer.crease(hit.si, hit.sdf_index, first, self.band_fraction)
            facing_other = -dr.dot(normalize_or(other, -ray.d), ray.d)
            on = first & ~silhouette & (h > 0) & (h < width) & (facing_other > 0) & \
                (-dr.dot(hit.si.n, ray.d) >= facing_other)
            return on, mi.Point3f(beyond)

        def none(ray):  # (an aim point off the ray's origin: a finite direction)
            return mi.Bool(False), mi.Point3f(ray.o + ray.d)
        return dr.if_stmt((ray,), first, test, none, mode="symbolic",
                          label="sdf_prb_crease_band")

    def _propagate_where(self, mode, s, where, term, label):
        """Propagate the contribution ``term()`` (built inside) of the lanes
        ``where``, in a symbolic conditional: the lanes of a boundary band
        are a few %, and the work of building the term and of its adjoint
        then runs only in the SIMD packets that hold one."""
        def attach(δL):
            t = PathState(); t.δL = δL
            self.backpropagate(mode, t, term())
            return t.δL
        s.δL = dr.if_stmt((s.δL,), where, attach, lambda δL: δL, mode="symbolic",
                          label=label)

    @staticmethod
    def emission(scene, lights, si, s, active):
        """The radiance emitted at ``si``, reached by the BSDF sample of the
        vertex that path state ``s`` leaves, and its MIS weight against
        emitter sampling there (1 after a delta BSDF)."""
        emitter = si.emitter(scene)
        # Masks keep the emitter's virtual calls off lanes that hit none.
        active = active & (emitter != None)  # noqa: E711
        ds = mi.DirectionSample3f(scene, si, s.prev_si)
        em_pdf = lights.pdf_direction(s.prev_si, ds, active & ~s.prev_bsdf_delta)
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

    def band(self, tracer, ray, active):
        """Where ``ray`` passes next to an SDF silhouette (detached):
        (found, shape index, t, band width)."""
        with dr.suspend_grad():
            return tracer.silhouette(ray, self.band_fraction, active)

    @staticmethod
    def inside_ray(tracer, ray, band):
        """The ray just inside the silhouette that ``ray`` passes in
        ``band``, and its distance to the silhouette's own surface
        (:func:`silhouette_inside_ray`)."""
        found, index, t, width = band
        with dr.suspend_grad():
            g, n = tracer.silhouette_field(ray, t, index, found, width)
        return silhouette_inside_ray(tracer, ray, t, g, n, index, found)

    @staticmethod
    def band_term(tracer, ray, delta, found, index, t, width):
        """The boundary term of ``ray``'s visibility: ``delta`` (radiance
        just inside the silhouette minus the ray's own) times -∂g/∂θ /
        band, where the ray misses the SDF by g within the band."""
        g, _ = tracer.silhouette_field(ray, t, index, found, width)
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


def silhouette_inside_ray(tracer, ray, t, g, n, index, active):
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

    def cond(k, done, t_own):
        return active & ~done & (k < INSIDE_DOUBLINGS)

    def body(k, done, t_own):
        hit = tracer.ray_intersect(aimed(k), active & ~done, shading=False)
        window = 2.0 * inset * dr.power(2.0, mi.Float(k)) / length
        done = hit.si.is_valid() & (hit.si.t < t + window)
        own = done & hit.sdf_found & (hit.sdf_index == index)
        return dr.select(done, k, k + 1), done, dr.select(own, hit.sdf_t, t_own)

    k, _, t_own = dr.while_loop((mi.UInt32(0), mi.Bool(False), mi.Float(dr.inf)), cond, body,
                                label="sdf_prb_inside_ray")
    return aimed(dr.minimum(k, INSIDE_DOUBLINGS - 1)), t_own
