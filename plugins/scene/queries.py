"""Exact ray queries against a scene holding meshes and SDF shapes: the one
place where SDF hits are found. Every integrator of this package, every
shadow ray and the boundary geometry of gradients (:mod:`.boundary`) go
through :class:`SceneQueries`, which needs only the scene and its plan
(no integrator state).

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

from mi_sdf.core.raybox import ray_box
from mi_sdf.core.tracing import trace
from mi_sdf.plugins.scene.dispatch import ShapeDispatch
from mi_sdf.plugins.scene.placements import owner_ids
from mi_sdf.plugins.scene.plan import ScenePlan

#: Secondary rays leave an SDF hit this many tracing eps along the normal, so
#: they start outside the eps-shell where the tracer would report a hit again,
#: plus Mitsuba's own offset (1 + max|p|)·RayEpsilon (``SceneQueries.spawn_offset``).
SPAWN_EPS_FACTOR = 4.0


class Hit:
    """The nearest hit of a ray: its surface interaction plus what secondary
    rays and differentiation need. ``spawn_offset`` > 0 marks an SDF hit
    (distance to move off the surface); ``iterations`` counts sphere-tracing
    evaluations along the ray; ``sdf_t``, ``sdf_index`` and ``sdf_found``
    let :meth:`~.boundary.BoundaryGeometry.reattach` rebuild an SDF hit's
    interaction with gradients."""

    def __init__(self, si, spawn_offset, iterations, residual, sdf_t=None, sdf_index=None,
                 sdf_found=None):
        self.si, self.spawn_offset = si, spawn_offset
        self.iterations, self.residual = iterations, residual
        self.sdf_t, self.sdf_index, self.sdf_found = sdf_t, sdf_index, sdf_found


class SceneQueries:
    """Hits, shadow tests and secondary rays of ``scene`` (its
    :class:`~.plan.ScenePlan`: ``plan``, or one made now)."""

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
        #: has no SDF surface motion to follow (:mod:`.boundary`).
        self.moving = any(shape.requires_grad() for shape in self.sdfs)
        # Shapes of one structure are traced by one member's code
        # (:mod:`.groups`); not under gradients: a member's own parameters
        # carry them.
        grouped = None
        if self.placements:
            self._placement_arrays()
            if len(self.sdfs) > 1 and not self.moving:
                grouped = self.plan.table.groups(self.plan.two_sided)
        #: Every per-shape call of the queries goes through it.
        self.dispatch = ShapeDispatch(self.plan, grouped)

    def shapes_read(self):
        """The sdf shapes whose own node values these queries' kernels read:
        every one, or, where shapes are grouped, the groups' representatives
        only (the other members' values reach the kernels through their
        group's stacked arrays, :mod:`.groups`)."""
        if self.dispatch.groups is None:
            return self.sdfs
        return [group.representative for group in self.dispatch.groups[0]]

    def _placement_arrays(self):
        table = self.plan.table
        self._to_world, self._to_local = table.to_world, table.to_local
        self._eps = table.eps
        self._box_min, self._box_max = table.box_min, table.box_max
        self._instances, self._bvh = table.instances, table.bvh

    # ------------------------------------------------------ per shape
    def _shape_tracer(self, k):
        """Trace SDF shape ``k`` (of ``sdfs``) along a ray in its frame."""
        shape = self.sdfs[k]

        def run(ray, live):
            res = trace(shape.root, ray, active=live, two_sided=self.plan.is_two_sided(k),
                        **shape.settings)
            return res.t, res.hit, mi.Float(res.iterations), res.residual
        return run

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

    def _shape_interaction(self, k, shading=True, follow=False):
        return functools.partial(self.sdfs[k].interaction, shading=shading, follow=follow)

    @staticmethod
    def _group_interaction(group, shading=True, follow=False):
        def run(ray, t, member, live):
            return group.run(member, live, lambda: group.representative.interaction(
                ray, t, live, shading=shading, follow=follow))
        return run

    def _local_ray(self, ray, index, active=True):
        """``ray`` in the frame of placement ``index`` (its direction keeps
        the scale, so that distances along it stay world distances)."""
        if not self.plan.instanced:
            return ray
        m = dr.gather(mi.Matrix4f, self._to_local, index, active)
        return mi.Ray3f(_affine(m, ray.o, 1.0), _affine(m, ray.d, 0.0), ray.maxt, ray.time,
                        ray.wavelengths)

    def trace_placement(self, ray, index, active):
        """Trace placement ``index`` along ``ray``: (t, hit, iterations,
        residual). The march is detached: its dispatch never loops over the
        shapes (:meth:`.ShapeDispatch.unrolled`)."""
        local = self._local_ray(ray, index, active)
        return self.dispatch.by_placement(index, self._shape_tracer, self._group_tracer, local,
                                          active=active, attached=False)

    def placement_interaction(self, ray, t, index, found, shading=True,
                              ray_flags=mi.RayFlags.All):
        """The surface interaction of the SDF hit at ``t`` (of placement
        ``index``), each lane running only its own shape's normal; an
        instanced copy's is made in its frame and placed in the world.
        ``shading=False``: only its distance, point and normal
        (:meth:`SDFShape.interaction`). Of ``ray_flags``, as Mitsuba's
        shapes read them: ``FollowShape`` (the point moves with the shape)
        and ``DetachShape`` (no derivative with respect to the shapes'
        parameters; the ray's are kept)."""
        follow = mi.has_flag(ray_flags, mi.RayFlags.FollowShape)
        detach = mi.has_flag(ray_flags, mi.RayFlags.DetachShape)
        local = self._local_ray(ray, index, found)
        with dr.suspend_grad(*(self._parameters() if detach else ()), when=detach):
            sdf_si = self.dispatch.by_placement(
                index, functools.partial(self._shape_interaction, shading=shading,
                                         follow=follow),
                functools.partial(self._group_interaction, shading=shading, follow=follow),
                local, t, active=found)
        if self.dispatch.groups is not None:
            # (The representative's interaction names the representative.)
            sdf_si.shape = dr.gather(mi.ShapePtr, self.plan.table.shapes, index, found)
        if self.plan.instanced:
            sdf_si = self._placed(sdf_si, ray, index, found, shading, follow)
        sdf_si.t = dr.select(found, sdf_si.t, dr.inf)
        return sdf_si

    def _parameters(self):
        """The kernel values of every node parameter of the SDF shapes
        (their placements' included: folded into their trees)."""
        return [value for shape in self.sdfs for _, node in shape.root.walk()
                for value in node.v.values()]

    def _placed(self, si, ray, index, active, shading=True, follow=False):
        """The interaction ``si`` made in the frame of placement ``index``,
        placed in the world as Mitsuba's ``instance`` places its shapes'
        (normals by the inverse transpose, tangents by the matrix, the
        shading frame rebuilt from them). Its point is the world ray's at
        ``t``, or, where it follows the shape (``follow``), its own point placed
        (it moves with the surface, off the ray)."""
        m = dr.gather(mi.Matrix4f, self._to_world, index, active)
        m_inv = dr.gather(mi.Matrix4f, self._to_local, index, active)
        si.p = _affine(m, si.p, 1.0) if follow else ray(si.t)
        si.n = dr.normalize(_affine(m_inv, si.n, 0.0, transpose=True))
        si.instance = dr.gather(mi.ShapePtr, self._instances, index, active)
        if not shading:
            return si
        si.sh_frame.n = dr.normalize(_affine(m_inv, si.sh_frame.n, 0.0, transpose=True))
        si.dp_du, si.dp_dv = _affine(m, si.dp_du, 0.0), _affine(m, si.dp_dv, 0.0)
        si.initialize_sh_frame()
        si.wi = si.to_local(-ray.d)
        return si

    # ------------------------------------------------------------ queries
    def _mesh_intersect(self, ray, active, coherent=False, ray_flags=mi.RayFlags.All):
        if self.plan.embree:
            return self.mesh_scene.ray_intersect(ray, ray_flags, coherent, active)
        # Only SDF proxies, which must not be hit: skip Embree altogether.
        si = dr.zeros(mi.SurfaceInteraction3f, dr.width(ray.o))
        si.t = dr.inf
        si.wavelengths = ray.wavelengths
        si.time = ray.time
        si.wi = -ray.d
        return si

    def ray_intersect(self, ray, active=True, coherent=False, shading=True,
                      ray_flags=mi.RayFlags.All):
        """Nearest hit of ``ray`` among meshes and SDFs -> :class:`Hit`.
        ``coherent``: Embree's hint that the rays of a SIMD packet travel
        together (camera rays; Mitsuba's ``path`` sets it at depth 0).

        Each SDF is traced clipped to the nearest hit so far; only scalars
        are kept per shape. The search is detached (no derivative crosses
        its loops); the surface interaction is built once, for the winning
        shape (:meth:`placement_interaction`), and carries the derivatives
        where the caller tracks gradients. ``shading=False``: the SDF hits'
        interaction has no texture or shading frame. ``ray_flags``: what
        Mitsuba's shapes read of them (:meth:`placement_interaction`)."""
        active = mi.Bool(active)
        si = self._mesh_intersect(ray, active, coherent, ray_flags)
        if not self.sdfs:
            return self._hit(ray, si)
        nearest = self._nearest_by_dispatch if self.plan.dispatch else self._nearest_by_chain
        with dr.suspend_grad():
            t_best, found, index, iterations, residual = nearest(ray, si.t, active)
        t = dr.select(found, t_best, 0.0)  # finite everywhere: no inf·0
        return self._hit(ray, si, t, index, found, iterations, residual, shading, ray_flags)

    def recorded_hit(self, ray, t, index, found, active=True, coherent=False, shading=True,
                     ray_flags=mi.RayFlags.All):
        """The hit that :meth:`ray_intersect` found for ``ray`` before, from
        its record (:class:`~mi_sdf.plugins.integrators.hit_record.HitRecord`,
        or a preliminary intersection: the SDF placement ``index`` at ``t``
        where ``found``): no SDF is traced, and only the other lanes ask the
        meshes again. Built under gradient tracking where the caller tracks
        them (the replay of a derivative pass), its SDF lanes' interaction
        is then already re-attached
        (:meth:`~.boundary.BoundaryGeometry.reattach`). ``shading`` and
        ``ray_flags``: as :meth:`ray_intersect`'s."""
        with dr.suspend_grad():  # (mesh hits stay detached, as in ray_intersect)
            si = self._mesh_intersect(ray, mi.Bool(active) & ~found, coherent, ray_flags)
        zero = mi.Float(0.0)
        return self._hit(ray, si, t, index, found, zero, zero, shading, ray_flags)

    def _hit(self, ray, si, t=None, index=None, found=None, iterations=None, residual=None,
             shading=True, ray_flags=mi.RayFlags.All):
        """The :class:`Hit` of SDF placement ``index`` at ``t`` where
        ``found``, else of the mesh interaction ``si``."""
        if not self.sdfs:  # (no SDF hit anywhere: what a hit record writes)
            zero = mi.Float(0.0)
            return Hit(si, zero, zero, zero, zero, mi.UInt32(0), mi.Bool(False))
        sdf_si = self.placement_interaction(ray, t, index, found, shading, ray_flags)
        offset = self.spawn_offset(sdf_si.p, index, found)
        return Hit(dr.select(found, sdf_si, si), dr.select(found, offset, 0.0), iterations,
                   residual, t, index, found)

    def ray_test(self, ray, active=True):
        """Is anything (mesh or SDF) hit along ``ray`` before ``ray.maxt``?
        (Detached: a mask carries no derivative.)"""
        active = mi.Bool(active)
        with dr.suspend_grad():
            blocked = self.mesh_scene.ray_test(ray, active) if self.plan.embree \
                else mi.Bool(False)
            if self.plan.dispatch:
                return blocked | self._nearest_by_dispatch(ray, ray.maxt, active & ~blocked,
                                                           any_hit=True)[1]
            for k in range(len(self.placements)):
                blocked |= self.trace_placement(ray, mi.UInt32(k), active & ~blocked)[1]
            return blocked

    @staticmethod
    def clipped(ray, t):
        """``ray`` ending at ``t`` if that is nearer than its own end."""
        return mi.Ray3f(ray.o, ray.d, dr.minimum(ray.maxt, t), ray.time, ray.wavelengths)

    # ------------------------------------------- the nearest SDF hit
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

    # ---------------------------------------------------- secondary rays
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
        return offset_for_eps(self.eps_of(index, active), p)

    def spawn_offset_of(self, si, active=True):
        """:meth:`spawn_offset` of the interaction ``si``, which names only
        its shape and instance (a placement's SDF hit, read from the
        shape's eps times its instance's scale, by their registry ids); 0 off
        the SDFs."""
        if not self.placements:
            return mi.Float(0.0)
        table = self.plan.table
        shape = dr.reinterpret_array(mi.UInt32, si.shape)
        owner = owner_ids(si.instance, si.shape)
        eps = dr.gather(mi.Float, table.eps_by_shape_id, shape,
                        mi.Bool(active) & (shape < dr.width(table.eps_by_shape_id)))
        eps *= dr.gather(mi.Float, table.scale_by_owner_id, owner,
                         mi.Bool(active) & (owner < dr.width(table.scale_by_owner_id)))
        return dr.select(eps > 0, offset_for_eps(eps, si.p), 0.0)

    def _origin(self, hit, d):
        """Ray origin leaving ``hit`` in direction ``d``: Mitsuba's offset for
        meshes; for SDFs a move along the normal, to the side ``d`` points to
        (outside for reflection, inside for refraction)."""
        si = hit.si
        side = dr.select(dr.dot(si.n, d) >= 0, 1.0, -1.0)
        return si.p + si.n * (side * hit.spawn_offset)

    def spawn_ray(self, hit, d):
        """The ray leaving ``hit`` in direction ``d``."""
        ray = hit.si.spawn_ray(d)
        is_sdf = hit.spawn_offset > 0
        ray.o = dr.select(is_sdf, self._origin(hit, d), ray.o)
        return ray

    def spawn_ray_to(self, hit, target):
        """The ray leaving ``hit`` towards the point ``target``, ending just
        before it (shadow rays)."""
        ray = hit.si.spawn_ray_to(target)
        is_sdf = hit.spawn_offset > 0
        o = self._origin(hit, target - hit.si.p)
        to = target - o
        dist = dr.norm(to)
        ray_sdf = mi.Ray3f(o, to / dr.maximum(dist, 1e-30),
                           dist * (1.0 - mi.math.ShadowEpsilon), ray.time, ray.wavelengths)
        return dr.select(is_sdf, ray_sdf, ray)


def offset_for_eps(eps, p):
    """:meth:`SceneQueries.spawn_offset` of a hit ``p`` on an SDF traced
    with ``eps`` (world units)."""
    return SPAWN_EPS_FACTOR * eps + (1.0 + dr.max(dr.abs(p))) * mi.math.RayEpsilon


def _affine(m, v, w, transpose=False):
    """``m`` (or its transpose) applied to ``v`` with homogeneous coordinate
    ``w`` (1: a point; 0: a vector), without the projective division."""
    def at(i, j):
        return m[j][i] if transpose else m[i][j]
    return type(v)(*(at(i, 0) * v.x + at(i, 1) * v.y + at(i, 2) * v.z + at(i, 3) * w
                     for i in range(3)))
