"""Area emitters on ``sdf`` shapes: next-event estimation and its pdfs.

An ``<emitter type="area">`` on an ``sdf`` shape attaches to the shape's
proxy as to any Mitsuba shape, so a ray that hits the SDF reads its radiance
through ``si.emitter()``. Mitsuba's area emitter samples its shape through
``sample_position``/``pdf_position``, which the proxy (a zero-area triangle)
cannot answer and Python cannot override (DESIGN.md). The integrators of
this package therefore sample SDF emitters here, and ask Mitsuba only for
the others, with Mitsuba's own choice of emitter (``scene.sample_emitter``).

The method, the same for every tree: solid-angle sampling of the cone that
the shape's bounding sphere subtends (uniform over all directions from
inside it), then a ray along the sampled direction traced against the
emitting shape alone; its first hit is the light sample. The pdf of the
direction is exactly the cone's, 1 / (2π (1 - cos θ_max)), whichever point
it finds, and a BSDF-sampled ray that hits the shape finds the same first
point, so both strategies' pdfs agree and MIS stays unbiased for any tree,
exact or not, convex or not. Directions that miss the shape are wasted
samples (pdf 0: no shadow ray), never bias. For a sphere the bounding sphere
is the sphere itself: every sample hits, and the estimator is Mitsuba's own
for its ``sphere`` (uniform cone sampling). Other trees use the sphere
around their bounding box; benchmarks/area_lights.py measures the variance
this costs against Mitsuba's emitting sphere.
"""

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_sdf.node import normalize_or, opaque
from mi_sdf.primitives import Sphere
from mi_sdf.transforms import Transform


#: How each SDF emitter is sampled, by whether its bounding sphere is tight.
SAMPLING = {True: "solid angle of its own sphere (every sample hits)",
            False: "solid angle of its bounding sphere (exact pdf; directions that miss "
                   "it are wasted)"}


def bounding_sphere(root):
    """(centre, radius, tight) of a sphere around ``root``'s surface: the
    sphere itself for a sphere, also placed by a similarity (``tight``);
    else the sphere around its bounding box."""
    node, m = root, np.eye(4)
    if isinstance(node, Transform):
        node, m = node.children[0], node.matrix()
    sv = np.linalg.svd(m[:3, :3], compute_uv=False)
    if isinstance(node, Sphere) and sv[0] - sv[-1] <= 1e-6 * sv[0]:
        centre = m[:3, :3] @ np.array(node.p["center"], dtype=float) + m[:3, 3]
        return centre, float(node.p["radius"]) * float(sv[0]), True
    b = root.bbox()
    lo, hi = np.array(b.min, dtype=float), np.array(b.max, dtype=float)
    return (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2, False


class _Light:
    """One SDF emitter: its placement in the tracer, its index among the
    scene's emitters, and its bounding sphere (kernel inputs)."""

    def __init__(self, placement, emitter, index, centre, radius, tight):
        self.placement, self.emitter, self.index = placement, emitter, index
        self.centre = opaque(tuple(float(x) for x in centre), mi.Point3f)
        self.radius = opaque(float(radius), mi.Float)
        self.tight = tight


class SDFLights:
    """Emitter sampling for ``scene`` through ``tracer``
    (:class:`~.resolve.SceneTracer`): Mitsuba's for its emitters, the
    bounding-cone method above for emitters on SDF shapes."""

    def __init__(self, scene, tracer):
        self.scene, self.tracer = scene, tracer
        emitters = scene.emitters()
        self.lights = []
        for k, placement in enumerate(tracer.placements):
            emitter = placement.shape.emitter()
            if emitter is not None:
                index = next(i for i, e in enumerate(emitters) if e is emitter)
                self.lights.append(_Light(k, emitter, index,
                                          *bounding_sphere(placement.shape.root)))

    def _cone(self, light, p):
        """The frame and cos θ_max of the cone towards ``light``'s bounding
        sphere seen from ``p`` (cos θ_max = -1, every direction, inside it)."""
        to_centre = light.centre - p
        dist2 = dr.squared_norm(to_centre)
        r2 = dr.square(light.radius)
        cos_max = dr.select(dist2 > r2, dr.safe_sqrt(1.0 - r2 / dr.maximum(dist2, r2)), -1.0)
        return mi.Frame3f(normalize_or(to_centre, mi.Vector3f(0, 0, 1))), cos_max

    def _is_sdf_index(self, index):
        is_sdf = mi.Bool(False)
        for light in self.lights:
            is_sdf |= index == light.index
        return is_sdf

    # ---------------------------------------------------- emitter sampling
    def sample_direction(self, hit, sample, active):
        """Next-event estimation from ``hit`` (:class:`~.resolve.Hit`), as
        ``scene.sample_emitter_direction`` without a visibility test:
        (direction sample, emitted radiance / pdf, the point shadow rays aim
        at). The pdf includes the choice of the emitter."""
        si = dr.detach(hit.si)
        if not self.lights:
            ds, weight = self.scene.sample_emitter_direction(si, sample, False, active)
            return ds, weight, ds.p
        index, selection_weight, reused = self.scene.sample_emitter(sample.x, active)
        is_sdf = self._is_sdf_index(index)
        ds, weight = self.scene.sample_emitter_direction(si, sample, False, active & ~is_sdf)
        target = mi.Point3f(ds.p)
        for light in self.lights:
            chosen = active & (index == light.index)
            ds_l, weight_l, target_l = self._sample_light(light, hit, si,
                                                          mi.Point2f(reused, sample.y), chosen)
            ds_l.pdf *= self.scene.pdf_emitter(index, chosen)
            weight_l *= selection_weight
            ds = dr.select(chosen, ds_l, ds)
            weight = dr.select(chosen, weight_l, weight)
            target = dr.select(chosen, target_l, target)
        return ds, weight, target

    def _sample_light(self, light, hit, si, sample, active):
        frame, cos_max = self._cone(light, si.p)
        local = mi.warp.square_to_uniform_cone(sample, cos_max)
        pdf = mi.warp.square_to_uniform_cone_pdf(local, cos_max)
        ray = self.tracer.spawn_ray(hit, frame.to_world(local))
        k = mi.UInt32(light.placement)
        t, found, _, _ = self.tracer.trace_placement(ray, k, active)
        found &= active
        point = self.tracer.placement_interaction(ray, dr.select(found, t, 0.0), k, found)
        ds = dr.zeros(mi.DirectionSample3f)
        ds.p, ds.n, ds.uv, ds.time = point.p, point.n, point.uv, si.time
        to_point = point.p - si.p
        ds.dist = dr.norm(to_point)
        ds.d = to_point / dr.maximum(ds.dist, 1e-30)
        ds.pdf = dr.select(found, pdf, 0.0)
        ds.delta = mi.Bool(False)
        ds.emitter = mi.EmitterPtr(light.emitter)
        point.wi = point.to_local(-ds.d)
        weight = dr.select(found, light.emitter.eval(point, found) / pdf, 0.0)
        # Shadow rays end just off the emitting surface, on the side they
        # arrive from: the emitter's own march never reaches its eps there.
        side = dr.select(dr.dot(point.n, ds.d) < 0, 1.0, -1.0)
        target = point.p + point.n * (side * self.tracer.spawn_offset(k, found))
        return ds, weight, target

    def pdf_direction(self, ref, ds, active):
        """The pdf with which :meth:`sample_direction` from ``ref`` samples
        direction ``ds`` (the emitter point a ray hit), emitter choice
        included: ``scene.pdf_emitter_direction``'s counterpart."""
        if not self.lights:
            return self.scene.pdf_emitter_direction(ref, ds, active)
        is_sdf = mi.Bool(False)
        for light in self.lights:
            is_sdf |= ds.emitter == mi.EmitterPtr(light.emitter)
        pdf = self.scene.pdf_emitter_direction(ref, ds, active & ~is_sdf)
        for light in self.lights:
            hit_light = active & (ds.emitter == mi.EmitterPtr(light.emitter))
            frame, cos_max = self._cone(light, ref.p)
            pdf_l = mi.warp.square_to_uniform_cone_pdf(frame.to_local(ds.d), cos_max) * \
                self.scene.pdf_emitter(mi.UInt32(light.index), hit_light)
            pdf = dr.select(hit_light, pdf_l, pdf)
        return pdf
