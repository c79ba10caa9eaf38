"""Ray queries against a scene holding meshes and SDF shapes: the one place
where SDF hits are found. Every integrator of this package and every shadow
ray goes through :class:`SceneTracer`.

Mesh hits come from Mitsuba's own ``scene.ray_intersect`` (the SDF proxies
have zero area and are never hit). Each SDF is then sphere-traced along the
ray, clipped to the nearest hit found so far, and the nearer hit wins.
"""

import drjit as dr
import mitsuba as mi

from mi_sdf.tracing import trace
from .plan import ScenePlan, sdf_shapes  # noqa: F401  (sdf_shapes: used by the CLI, tests)

#: Secondary rays leave an SDF hit this many tracing eps along the normal, so
#: they start outside the eps-shell where the tracer would report a hit again.
SPAWN_EPS_FACTOR = 4.0


def _spherical_uv(d):
    """Direction -> (u, v) in [0, 1]², the uv of an SDF hit."""
    u = dr.atan2(d.x, -d.z) * dr.inv_two_pi + 0.5
    v = dr.safe_acos(d.y) * dr.inv_pi
    return mi.Point2f(u, v)


class Hit:
    """A surface interaction plus what secondary rays need to leave it:
    ``spawn_offset`` > 0 marks an SDF hit (distance to move off the surface),
    ``iterations`` counts sphere-tracing evaluations along the ray."""

    def __init__(self, si, spawn_offset, iterations, residual):
        self.si, self.spawn_offset = si, spawn_offset
        self.iterations, self.residual = iterations, residual


class SceneTracer:
    def __init__(self, scene, plan=None):
        self.scene = scene
        self.plan = plan or ScenePlan(scene)
        self.sdfs = self.plan.sdfs

    def _trace(self, k, ray, active):
        shape = self.sdfs[k]
        return trace(shape.root, ray, active=active, two_sided=self.plan.is_two_sided(k),
                     **shape.settings)

    def _mesh_intersect(self, ray, active):
        if self.plan.embree:
            return self.scene.ray_intersect(ray, active)
        # Only SDF proxies, which are never hit: skip Embree altogether.
        si = dr.zeros(mi.SurfaceInteraction3f, dr.width(ray.o))
        si.t = dr.inf
        si.wavelengths = ray.wavelengths
        si.time = ray.time
        si.wi = -ray.d
        return si

    # ------------------------------------------------------------ queries
    def ray_intersect(self, ray, active=True):
        """Nearest hit of ``ray`` among meshes and SDFs -> :class:`Hit`."""
        active = mi.Bool(active)
        si = self._mesh_intersect(ray, active)
        offset, iterations, residual = mi.Float(0.0), mi.Float(0.0), mi.Float(0.0)
        for k, shape in enumerate(self.sdfs):
            clipped = mi.Ray3f(ray.o, ray.d, dr.minimum(ray.maxt, si.t), ray.time,
                               ray.wavelengths)
            res = self._trace(k, clipped, active)
            iterations += mi.Float(res.iterations)
            closer = res.hit
            si = dr.select(closer, self._interaction(shape, ray, res), si)
            offset = dr.select(closer, SPAWN_EPS_FACTOR * shape.eps, offset)
            residual = dr.select(closer, res.residual, residual)
        return Hit(si, offset, iterations, residual)

    def ray_test(self, ray, active=True):
        """Is anything (mesh or SDF) hit along ``ray`` before ``ray.maxt``?"""
        blocked = self.scene.ray_test(ray, active) if self.plan.embree else mi.Bool(False)
        for k in range(len(self.sdfs)):
            blocked |= self._trace(k, ray, mi.Bool(active) & ~blocked).hit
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

    # ------------------------------------------------- surface interaction
    @staticmethod
    def _interaction(shape, ray, res):
        """Complete SurfaceInteraction3f of an SDF hit, so that every Mitsuba
        BSDF, texture and emitter query works unchanged."""
        t = dr.select(res.hit, res.t, 0.0)  # finite everywhere: no inf·0
        p = ray(t)
        n = shape.root.normal(p, fallback=-ray.d)
        si = dr.zeros(mi.SurfaceInteraction3f, dr.width(t))
        si.t = res.t
        si.p = p
        si.n = n
        si.sh_frame = mi.Frame3f(n)
        si.dp_du, si.dp_dv = si.sh_frame.s, si.sh_frame.t
        b = shape.root.bbox()
        center = mi.Point3f(*[(b.min[i] + b.max[i]) * 0.5 for i in range(3)])
        si.uv = _spherical_uv(dr.normalize(p - center + n * 1e-6))
        si.time = ray.time
        si.wavelengths = ray.wavelengths
        si.shape = mi.ShapePtr(shape)
        si.wi = si.to_local(-ray.d)
        return si
