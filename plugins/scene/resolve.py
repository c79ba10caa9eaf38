"""Ray queries against a scene holding meshes and SDF shapes: the one place
where SDF hits are found. Every integrator of this package and every shadow
ray goes through :class:`SceneTracer`.

Mesh hits come from Mitsuba's own ``ray_intersect``, on a scene without the
SDF proxies' meshes (:func:`.mesh_scene.tracer_scene`; zero-area proxies are
never hit, and then the user's scene is asked). The SDFs are then traced along the ray,
clipped to the nearest hit found so far: one SDF directly, several front to
back through one dispatch (the plan decides); the nearest hit wins, and its
surface interaction is built once.
"""

import functools

import drjit as dr
import mitsuba as mi

from mi_sdf.core.node import normalize_or
from mi_sdf.core.raybox import ray_box
from mi_sdf.core.tracing import closest_approach, prepare_approach, trace
from mi_sdf.plugins.scene.plan import ScenePlan, sdf_shapes  # noqa: F401  (sdf_shapes: used by the CLI, tests)

#: Secondary rays leave an SDF hit this many tracing eps along the normal, so
#: they start outside the eps-shell where the tracer would report a hit again,
#: plus Mitsuba's own offset (1 + max|p|)·RayEpsilon (``SceneTracer.spawn_offset``).
SPAWN_EPS_FACTOR = 4.0


class Hit:
    """The nearest hit of a ray: its surface interaction plus what secondary
    rays and differentiation need. ``spawn_offset`` > 0 marks an SDF hit
    (distance to move off the surface); ``iterations`` counts sphere-tracing
    evaluations along the ray; ``sdf_t``, ``sdf_index`` and ``sdf_found``
    let :meth:`SceneTracer.reattach` rebuild an SDF hit's interaction with
    gradients."""

    def __init__(self, si, spawn_offset, iterations, residual, sdf_t=None, sdf_index=None,
                 sdf_found=None):
        self.si, self.spawn_offset = si, spawn_offset
        self.iterations, self.residual = iterations, residual
        self.sdf_t, self.sdf_index, self.sdf_found = sdf_t, sdf_index, sdf_found


class SceneTracer:
    def __init__(self, scene, plan=None):
        self.scene = scene
        self.plan = plan or ScenePlan(scene)
        #: The scene whose Embree answers mesh queries.
        self.mesh_scene = scene
        if self.plan.embree and self.plan.tracer_shapes is not None:
            self.mesh_scene = self.plan.tracer_scene
        self.sdfs = self.plan.sdfs
        self.placements = self.plan.placements
        for shape in self.sdfs:
            shape.prepare()
        #: Does any SDF move, i.e. do node parameters (or a shape's
        #: ``to_world``) carry gradients? If none does, a derivative pass
        #: has no SDF surface motion to follow: no re-attached hits, no
        #: boundary terms (they would all be zero).
        self.moving = any(shape.requires_grad() for shape in self.sdfs)
        #: Shapes of one structure traced by one member's code
        #: (:mod:`.groups`): (groups, group and index in it per placement),
        #: or None. Not under gradients: a member's own parameters carry them.
        self._grouped = None
        #: Derivative queries over several shapes as a loop over the shapes,
        #: each lane taking its own shape's result, instead of one
        #: ``dr.switch``: set for forward-mode passes (:meth:`_by_shape`).
        self.shapes_unrolled = False
        if self.placements:
            self._placement_arrays()
            if len(self.sdfs) > 1 and not self.moving:
                self._grouped = self.plan.table.groups(self.plan.two_sided)

    def shapes_read(self):
        """The sdf shapes whose own node values this tracer's kernels read:
        every one, or, where shapes are grouped, the groups' representatives
        only (the other members' values reach the kernels through their
        group's stacked arrays, :mod:`.groups`)."""
        if self._grouped is None:
            return self.sdfs
        return [group.representative for group in self._grouped[0]]

    def _placement_arrays(self):
        table = self.plan.table
        self._shape_of, self._to_world, self._to_local = (table.shape_of, table.to_world,
                                                          table.to_local)
        self._eps, self._diagonal = table.eps, table.diagonal
        self._box_min, self._box_max = table.box_min, table.box_max
        self._instances, self._bvh = table.instances, table.bvh

    def _trace(self, k, ray, active):
        """Trace SDF shape ``k`` (of ``sdfs``) along ``ray``, in its frame."""
        shape = self.sdfs[k]
        return trace(shape.root, ray, active=active, two_sided=self.plan.is_two_sided(k),
                     **shape.settings)

    def _local_ray(self, ray, index, active=True):
        """``ray`` in the frame of placement ``index`` (its direction keeps
        the scale, so that distances along it stay world distances)."""
        if not self.plan.instanced:
            return ray
        m = dr.gather(mi.Matrix4f, self._to_local, index, active)
        return mi.Ray3f(_affine(m, ray.o, 1.0), _affine(m, ray.d, 0.0), ray.maxt, ray.time,
                        ray.wavelengths)

    def trace_placement(self, ray, index, active):
        """Trace placement ``index`` along ``ray``: one ``dr.switch`` over the
        distinct shapes (not over the placements: 1000 copies of a part
        are one kernel branch)."""
        local = self._local_ray(ray, index, active)
        if len(self.sdfs) == 1:
            res = self._trace(0, local, active)
            return res.t, res.hit, mi.Float(res.iterations), res.residual
        if self._grouped is not None:
            return self._grouped_call(self._group_tracer, index, active, local)

        def tracer(j):
            def run(ray, live):
                res = self._trace(j, ray, live)
                return res.t, res.hit, mi.Float(res.iterations), res.residual
            return run
        shape = dr.gather(mi.UInt32, self._shape_of, index, active)
        return dr.switch(shape, [tracer(j) for j in range(len(self.sdfs))], local, active)

    def _grouped_call(self, make, index, active, *args):
        """``make(group)(*args, member, live)`` for the group of placement
        ``index``: directly for one group, else one ``dr.switch`` branch
        per group."""
        groups, group_of, member_of = self._grouped
        member = dr.gather(mi.UInt32, member_of, index, active)
        if len(groups) == 1:
            return make(groups[0])(*args, member, active)
        group = dr.gather(mi.UInt32, group_of, index, active)
        return dr.switch(group, [make(g) for g in groups], *args, member, active)

    def _by_shape(self, index, targets, *args):
        """``targets[index](*args)`` per lane (``args`` ends with the lanes'
        mask): one ``dr.switch``, each lane running only its own shape's
        code; or, where ``shapes_unrolled``, every target in turn, each
        lane keeping its own's result. Forward-mode AD cannot go through a
        ``dr.switch`` whose targets read parameters with gradients inside a
        symbolic loop (Dr.Jit: "forward-propagate derivatives across edge
        ... outside of the current dr.isolate_grad() scope"); reverse mode
        can. The loop costs every lane every shape's code."""
        if not self.shapes_unrolled:
            return dr.switch(index, targets, *args)
        out = None
        for k, target in enumerate(targets):
            mine = target(*args)
            out = mine if out is None else dr.select(index == k, mine, out)
        return out

    def _group_tracer(self, group):
        k = self.sdfs.index(group.representative)

        def run(ray, member, live):
            settings = {**group.representative.settings,
                        "eps": dr.gather(mi.Float, group.eps, member, live)}
            res = group.run(member, live, lambda: trace(
                group.representative.root, ray, active=live,
                two_sided=self.plan.is_two_sided(k), **settings))
            return res.t, res.hit, mi.Float(res.iterations), res.residual
        return run

    @staticmethod
    def _group_interaction(group, shading=True):
        def run(ray, t, member, live):
            return group.run(member, live, lambda: group.representative.interaction(
                ray, t, live, shading=shading))
        return run

    def _mesh_intersect(self, ray, active, coherent=False):
        if self.plan.embree:
            return self.mesh_scene.ray_intersect(ray, mi.RayFlags.All, coherent, active)
        # Only SDF proxies, which must not be hit: skip Embree altogether.
        si = dr.zeros(mi.SurfaceInteraction3f, dr.width(ray.o))
        si.t = dr.inf
        si.wavelengths = ray.wavelengths
        si.time = ray.time
        si.wi = -ray.d
        return si

    # ------------------------------------------------------------ queries
    def ray_intersect(self, ray, active=True, coherent=False, shading=True):
        """Nearest hit of ``ray`` among meshes and SDFs -> :class:`Hit`.
        ``coherent``: Embree's hint that the rays of a SIMD packet travel
        together (camera rays; Mitsuba's ``path`` sets it at depth 0).

        Each SDF is traced clipped to the nearest hit so far; only scalars
        are kept per shape. The surface interaction is built once, for the
        winning shape: directly for one SDF, through one ``dr.switch`` over
        the shapes for several (each lane runs only its own shape's normal).
        ``shading=False``: the SDF hits' interaction has no texture or
        shading frame (:meth:`placement_interaction`)."""
        active = mi.Bool(active)
        si = self._mesh_intersect(ray, active, coherent)
        if not self.sdfs:
            return self._hit(ray, si)
        nearest = self._nearest_by_dispatch if self.plan.dispatch else self._nearest_by_chain
        t_best, found, index, iterations, residual = nearest(ray, si.t, active)
        t = dr.select(found, t_best, 0.0)  # finite everywhere: no inf·0
        return self._hit(ray, si, t, index, found, iterations, residual, shading)

    def recorded_hit(self, ray, t, index, found, active=True, coherent=False):
        """The hit that :meth:`ray_intersect` found for ``ray`` before, from
        its record (:class:`~.hit_record.HitRecord`: the SDF placement
        ``index`` at ``t`` where ``found``): no SDF is traced, and only the
        other lanes ask the meshes again. Built under gradient tracking
        where the caller tracks them (the replay of a derivative pass), its
        SDF lanes' interaction is then already re-attached
        (:meth:`reattach`)."""
        with dr.suspend_grad():  # (mesh hits stay detached, as in ray_intersect)
            si = self._mesh_intersect(ray, mi.Bool(active) & ~found, coherent)
        zero = mi.Float(0.0)
        return self._hit(ray, si, t, index, found, zero, zero)

    def _hit(self, ray, si, t=None, index=None, found=None, iterations=None, residual=None,
             shading=True):
        """The :class:`Hit` of SDF placement ``index`` at ``t`` where
        ``found``, else of the mesh interaction ``si``."""
        if not self.sdfs:  # (no SDF hit anywhere: what a hit record writes)
            zero = mi.Float(0.0)
            return Hit(si, zero, zero, zero, zero, mi.UInt32(0), mi.Bool(False))
        sdf_si = self.placement_interaction(ray, t, index, found, shading)
        offset = self.spawn_offset(sdf_si.p, index, found)
        return Hit(dr.select(found, sdf_si, si), dr.select(found, offset, 0.0), iterations,
                   residual, t, index, found)

    def eps_of(self, index, active=True):
        """The tracing eps of placed SDF ``index``, in world units."""
        return dr.gather(mi.Float, self._eps, index, active)

    def spawn_offset(self, p, index, active=True):
        """How far rays leaving the hit ``p`` (world) on placed SDF ``index``
        start off it: the eps-shell the tracer reports hits in
        (SPAWN_EPS_FACTOR·eps) plus Mitsuba's offset for its own shapes,
        (1 + max|p|)·RayEpsilon (``Interaction::offset_p``), which grows
        with the coordinates: far from the origin the rounding of p itself
        exceeds any fixed distance."""
        return (SPAWN_EPS_FACTOR * self.eps_of(index, active)
                + (1.0 + dr.max(dr.abs(p))) * mi.math.RayEpsilon)

    def placement_interaction(self, ray, t, index, found, shading=True):
        """The surface interaction of the SDF hit at ``t`` (of placement
        ``index``): directly for one SDF, through one ``dr.switch`` over the
        shapes for several (each lane runs only its own shape's normal);
        an instanced copy's is made in its frame and placed in the world.
        ``shading=False``: only its distance, point and normal
        (:meth:`SDFShape.interaction`)."""
        local = self._local_ray(ray, index, found)
        if len(self.sdfs) == 1:
            sdf_si = self.sdfs[0].interaction(local, t, shading=shading)
        elif self._grouped is not None:
            sdf_si = self._grouped_call(functools.partial(self._group_interaction,
                                                          shading=shading),
                                        index, found, local, t)
            # (The representative's interaction names the representative.)
            sdf_si.shape = dr.gather(mi.ShapePtr, self.plan.table.shapes, index, found)
        else:
            shape = dr.gather(mi.UInt32, self._shape_of, index, found)
            sdf_si = self._by_shape(shape, [functools.partial(s.interaction, shading=shading)
                                            for s in self.sdfs], local, t, found)
        if self.plan.instanced:
            sdf_si = self._placed(sdf_si, ray, index, found, shading)
        sdf_si.t = dr.select(found, sdf_si.t, dr.inf)
        return sdf_si

    def _placed(self, si, ray, index, active, shading=True):
        """The interaction ``si`` made in the frame of placement ``index``,
        placed in the world as Mitsuba's ``instance`` places its shapes'
        (normals by the inverse transpose, tangents by the matrix, the
        shading frame rebuilt from them)."""
        m = dr.gather(mi.Matrix4f, self._to_world, index, active)
        m_inv = dr.gather(mi.Matrix4f, self._to_local, index, active)
        si.p = ray(si.t)
        si.n = dr.normalize(_affine(m_inv, si.n, 0.0, transpose=True))
        si.instance = dr.gather(mi.ShapePtr, self._instances, index, active)
        if not shading:
            return si
        si.sh_frame.n = dr.normalize(_affine(m_inv, si.sh_frame.n, 0.0, transpose=True))
        si.dp_du, si.dp_dv = _affine(m, si.dp_du, 0.0), _affine(m, si.dp_dv, 0.0)
        si.initialize_sh_frame()
        si.wi = si.to_local(-ray.d)
        return si

    def reattach(self, hit, ray):
        """``hit`` with its SDF lanes' interaction rebuilt from the same
        detached hit distance, under gradient tracking: position, normal
        and frame then carry the derivatives of the node parameters (see
        :meth:`SDFShape.interaction`). Mesh lanes are kept as they are."""
        if not self.moving:
            return hit.si
        return dr.select(hit.sdf_found, self.placement_interaction(
            ray, hit.sdf_t, hit.sdf_index, hit.sdf_found), hit.si)

    def moving_point(self, ray, t, index, found):
        """The SDF hit ray(t) of placement ``index`` as it moves with the node
        parameters (:meth:`SDFShape.interaction`); fixed where not ``found``."""
        if not self.moving:
            return ray(t)
        p = self.placement_interaction(ray, t, index, found, shading=False).p
        return dr.select(found, p, dr.detach(ray(t)))

    @staticmethod
    def clipped(ray, t):
        """``ray`` ending at ``t`` if that is nearer than its own end."""
        return mi.Ray3f(ray.o, ray.d, dr.minimum(ray.maxt, t), ray.time, ray.wavelengths)

    def _nearest_by_chain(self, ray, t_best, active):
        found, index = mi.Bool(False), mi.UInt32(0)
        iterations, residual = mi.Float(0.0), mi.Float(0.0)
        for k in range(len(self.placements)):
            t, hit, it, res = self.trace_placement(self.clipped(ray, t_best), mi.UInt32(k),
                                                    active)
            iterations += it
            t_best = dr.select(hit, t, t_best)
            index = dr.select(hit, k, index)
            residual = dr.select(hit, res, residual)
            found |= hit
        return t_best, found, index, iterations, residual

    def _entry(self, ray, j, active=True):
        """Where ``ray`` enters the bounds of placement ``j`` (inf: never)."""
        box = mi.BoundingBox3f(dr.gather(mi.Point3f, self._box_min, j, active),
                               dr.gather(mi.Point3f, self._box_max, j, active))
        hit, t0, t1 = ray_box(box, ray.o, ray.d)
        return dr.select(hit & (t1 >= 0), dr.maximum(t0, 0.0), dr.inf)

    def _placement_scan(self, ray, active):
        """``next(t_last, k_last)``: the placement whose bounds ``ray``
        enters nearest after entry ``t_last`` of placement ``k_last`` (ties
        broken by index: each is visited once, in order), and its entry;
        (0, inf) when none is left. Every entry is found once per ray and
        each step compares them all (unrolled): for a few placements
        (below :data:`.placements.BVH_MIN_PLACEMENTS`) that is cheaper than walking a tree."""
        n = len(self.placements)
        entries = [self._entry(ray, mi.UInt32(j), active) for j in range(n)]

        def next_unrolled(t_last, k_last):
            k, t_k = mi.UInt32(0), mi.Float(dr.inf)
            for j in range(n):
                after = (entries[j] > t_last) | ((entries[j] == t_last) & (j > k_last))
                nearer = after & (entries[j] < t_k)
                k, t_k = dr.select(nearer, j, k), dr.select(nearer, entries[j], t_k)
            return k, t_k
        return next_unrolled

    def _placement_walk(self, ray, active):
        """``(first, advance)``: how the dispatch meets the placements along
        ``ray``. ``advance(k, t_k, cursor, t_best, live)`` -> the next
        placement, its box entry (inf: none left before ``t_best``) and
        the walk's own state (``cursor``); ``first`` is the first triple.
        Through the hierarchy (:mod:`.bvh`) from BVH_MIN_PLACEMENTS
        placements on, about front to back; else by the unrolled scan, in
        order of entry."""
        if self._bvh is not None:
            cursor, end = self._bvh.start(ray)

            def advance(k, t_k, cursor, t_best, live):
                cursor, k, t_k = self._bvh.next_leaf(ray, cursor, end, t_best, live)
                return k, t_k, cursor
            return advance(mi.UInt32(0), mi.Float(0.0), cursor, ray.maxt, active), advance

        scan = self._placement_scan(ray, active)

        def advance(k, t_k, cursor, t_best, live):
            return (*scan(t_k, k), cursor)
        return advance(mi.UInt32(0), mi.Float(-dr.inf), mi.UInt32(0), ray.maxt, active), advance

    def _nearest_by_dispatch(self, ray, t_best, active, any_hit=False):
        """The placements whose bounds the ray enters before its nearest hit
        so far, one ``dr.switch`` over the shapes per step: each lane
        traces only the placement it reaches next, and stops when no box is
        left before its hit (at its first hit when ``any_hit``: shadow
        rays)."""
        # The loop carries the next placement and its entry, so that the
        # walk to it runs once per step.
        def cond(t_best, found, index, iterations, residual, k, t_k, cursor):
            more = active & (t_k < t_best)
            return more & ~found if any_hit else more

        def body(t_best, found, index, iterations, residual, k, t_k, cursor):
            live = active & (t_k < t_best)
            t, hit, it, res = self.trace_placement(self.clipped(ray, t_best), k, live)
            hit &= live
            t_best = dr.select(hit, t, t_best)
            k_next, t_next, cursor = advance(k, t_k, cursor, t_best, live)
            return (t_best, found | hit, dr.select(hit, k, index),
                    iterations + dr.select(live, it, 0.0), dr.select(hit, res, residual),
                    k_next, t_next, cursor)

        first, advance = self._placement_walk(self.clipped(ray, t_best), active)
        state = (mi.Float(t_best), mi.Bool(False), mi.UInt32(0), mi.Float(0.0), mi.Float(0.0),
                 *first)
        t_best, found, index, iterations, residual, _, _, _ = dr.while_loop(
            state, cond, body, label="sdf_dispatch")
        return t_best, found, index, iterations, residual

    def ray_test(self, ray, active=True):
        """Is anything (mesh or SDF) hit along ``ray`` before ``ray.maxt``?"""
        active = mi.Bool(active)
        blocked = self.mesh_scene.ray_test(ray, active) if self.plan.embree else mi.Bool(False)
        if self.plan.dispatch:
            return blocked | self._nearest_by_dispatch(ray, ray.maxt, active & ~blocked,
                                                       any_hit=True)[1]
        for k in range(len(self.placements)):
            blocked |= self.trace_placement(ray, mi.UInt32(k), active & ~blocked)[1]
        return blocked

    # ---------------------------------------------------- secondary rays
    def _origin(self, hit, d):
        """Ray origin leaving ``hit`` in direction ``d``: Mitsuba's offset for
        meshes; for SDFs a move along the normal, to the side ``d`` points to
        (outside for reflection, inside for refraction)."""
        si = hit.si
        side = dr.select(dr.dot(si.n, d) >= 0, 1.0, -1.0)
        return si.p + si.n * (side * hit.spawn_offset)

    def spawn_ray(self, hit, d):
        ray = hit.si.spawn_ray(d)
        is_sdf = hit.spawn_offset > 0
        ray.o = dr.select(is_sdf, self._origin(hit, d), ray.o)
        return ray

    def spawn_ray_to(self, hit, target):
        ray = hit.si.spawn_ray_to(target)
        is_sdf = hit.spawn_offset > 0
        o = self._origin(hit, target - hit.si.p)
        to = target - o
        dist = dr.norm(to)
        ray_sdf = mi.Ray3f(o, to / dr.maximum(dist, 1e-30),
                           dist * (1.0 - mi.math.ShadowEpsilon), ray.time, ray.wavelengths)
        return dr.select(is_sdf, ray_sdf, ray)

    # ------------------------------------------------ silhouette band
    def prepare_silhouettes(self, band):
        """Make the kernel inputs of :meth:`silhouette` for ``band`` before
        kernels are traced (inside a path loop they could only be literals)."""
        if self.plan.instanced:
            # The boundary terms below trace each shape in the world frame.
            raise ValueError("sdf_prb: gradients of scenes with instanced sdf shapes "
                             "(instance shapes placing shapegroups) are not supported; "
                             "place the copies as separate sdf shapes")
        for shape in self.sdfs:
            prepare_approach(shape.root, band * shape.diagonal)

    def silhouette(self, ray, band, active=True):
        """The nearest point where ``ray`` passes an SDF closer than its
        band without reaching it (:func:`mi_sdf.core.tracing.closest_approach`),
        before ``ray.maxt``: the rays of differentiable rendering's boundary
        term. ``band`` is a fraction of each shape's bounding-box diagonal.

        Returns (found, index of the shape, t, the shape's band width)."""
        found, index = mi.Bool(False), mi.UInt32(0)
        t_best, width = mi.Float(ray.maxt), mi.Float(1.0)
        for k, shape in enumerate(self.sdfs):
            w = band * shape.diagonal
            near = mi.Ray3f(ray.o, ray.d, t_best, ray.time, ray.wavelengths)
            hit, t = closest_approach(shape.root, near, w, active)
            hit &= t < t_best
            found, index = found | hit, dr.select(hit, k, index)
            t_best, width = dr.select(hit, t, t_best), dr.select(hit, w, width)
        return found, index, dr.select(found, t_best, 0.0), width

    def crease(self, si, index, found, band):
        """The nearest set-operation crease at the SDF hit ``si`` of shape
        ``index`` (:meth:`Node.crease`): (margin in the units of the shape's
        tracing, differentiable through ``si.p``; the competing operand's
        gradient; the point ``si`` stepped over the crease along the
        surface's tangent plane, about as far beyond it as ``si`` is
        before it: where a camera ray just across the crease aims)."""
        def crease(shape, si, active=True):  # (dr.switch passes its mask on)
            margin, other, ascent = shape.root.crease(si.p)
            n, up = dr.detach(si.n), dr.detach(ascent)
            along = up - n * dr.dot(n, up)
            rate = dr.maximum(dr.norm(along), 1e-3)
            # (No crease: an infinite margin; a step of at most 2 bands.)
            gap = dr.minimum(dr.detach(margin), 2.0 * band * shape.diagonal)
            beyond = dr.detach(si.p) - along * (2.0 * gap / (rate * rate))
            return margin * shape.root.inv_lipschitz(), dr.detach(other), beyond
        if len(self.sdfs) == 1:
            return crease(self.sdfs[0], si)
        return self._by_shape(index, [functools.partial(crease, s) for s in self.sdfs], si,
                              found)

    def band_width(self, band, index, active=True):
        """``band`` (a fraction of each shape's size) in world units."""
        return band * dr.gather(mi.Float, self._diagonal, index, active)

    def silhouette_field(self, ray, t, index, found, width):
        """The distance g by which ``ray`` misses SDF ``index`` at its
        closest approach ray(t), differentiable in the node parameters, and
        the unit normal there.

        At a smooth minimum of f along the ray, dg/dθ = ∂f/∂θ at the minimum
        (the envelope theorem). The minima next to CSG creases are kinks
        (two branches of a max meet), where the minimum moves along the ray
        as θ changes: dg/dθ = (s₊·∂f₋/∂θ - s₋·∂f₊/∂θ) / (s₊ - s₋), with s± the
        slopes of f along the ray just before and after it. Evaluating f
        at t ± width/8 and weighting by those slopes gives both cases: at a
        smooth minimum the weights are about 1/2 and the two sides agree.
        (The value is f at the minimum: the two side values lie above it.)"""
        def field(shape, ray, t, width, active=True):  # (dr.switch passes its mask on)
            inv_l = shape.root.inv_lipschitz()
            h = width * 0.125
            f_lo, g_lo = shape.root.eval_grad(ray(t - h))
            f_hi, g_hi = shape.root.eval_grad(ray(t + h))
            s_lo = dr.minimum(dr.dot(dr.detach(g_lo), ray.d), 0.0)
            s_hi = dr.maximum(dr.dot(dr.detach(g_hi), ray.d), 0.0)
            w_lo = s_hi / dr.maximum(s_hi - s_lo, 1e-12)
            w_lo = dr.select(s_hi - s_lo > 1e-12, w_lo, 0.5)
            # Its value is f at the minimum itself; the weights only shape
            # its derivative.
            g_diff = (f_lo * w_lo + f_hi * (1.0 - w_lo)) * inv_l
            g = dr.detach(shape.root.eval(ray(t)) * inv_l) + (g_diff - dr.detach(g_diff))
            n = normalize_or(dr.detach(g_lo) * w_lo + dr.detach(g_hi) * (1.0 - w_lo), -ray.d)
            return g, n
        if len(self.sdfs) == 1:
            return field(self.sdfs[0], ray, t, width)
        return self._by_shape(index, [functools.partial(field, s) for s in self.sdfs],
                              ray, t, width, found)


def _affine(m, v, w, transpose=False):
    """``m`` (or its transpose) applied to ``v`` with homogeneous coordinate
    ``w`` (1: a point; 0: a vector), without the projective division."""
    def at(i, j):
        return m[j][i] if transpose else m[i][j]
    return type(v)(*(at(i, 0) * v.x + at(i, 1) * v.y + at(i, 2) * v.z + at(i, 3) * w
                     for i in range(3)))

