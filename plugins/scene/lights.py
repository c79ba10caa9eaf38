"""Area emitters on ``sdf`` shapes: next-event estimation and its pdfs.

An ``<emitter type="area">`` on an ``sdf`` shape attaches to the shape's
proxy as to any Mitsuba shape, so a ray that hits the SDF reads its radiance
through ``si.emitter()``. Mitsuba's area emitter samples its shape through
``sample_position``/``pdf_position``, which for the proxy samples its mesh
(``plugins/shape/proxy.py``): approximate, the points off the exact surface, and
Python cannot override it (Mitsuba 3.9.1 has no Python shapes). The
integrators of this package therefore sample SDF emitters here, exactly,
and ask Mitsuba only for the others (their lanes masked off Mitsuba's
sampling), with Mitsuba's own choice of emitter (``scene.sample_emitter``).

Boxes (placed by similarities) are sampled uniformly by area over their six
faces, as Mitsuba samples its rectangles, with the pdf converted to solid
angle at the sampled point. Every other tree, by one method: solid-angle
sampling of the cone that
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
this costs against Mitsuba's emitting sphere and rectangle.
"""

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_sdf.core.node import normalize_or, opaque
from mi_sdf.core.primitives import Box, Sphere
from mi_sdf.core.transforms import placed_leaf


def bounding_sphere(root):
    """(centre, radius, tight) of a sphere around ``root``'s surface: the
    sphere itself for a sphere placed by a similarity (``tight``), else the
    sphere around its bounding box."""
    node, m, similar = placed_leaf(root)
    if isinstance(node, Sphere) and similar:
        centre = m[:3, :3] @ np.array(node.p["center"], dtype=float) + m[:3, 3]
        return centre, float(node.p["radius"]) * float(np.linalg.norm(m[:3, 0])), True
    b = root.bbox()
    lo, hi = np.array(b.min, dtype=float), np.array(b.max, dtype=float)
    return (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2, False


def _method(root):
    """The sampling method of an emitter on a shape with tree ``root``."""
    node, _, similar = placed_leaf(root)
    return _BoxFaces if isinstance(node, Box) and similar else _Cone


def sampling_method(root):
    """How the emitter on a shape with tree ``root`` is sampled (one line)."""
    return _method(root).describe(root)


def sampler_of(root):
    """The sampler of points on the surface of a shape with tree ``root``
    as seen from a point (:class:`_Cone` or :class:`_BoxFaces`, its kernel
    inputs made now): what :func:`sample_surface` and its ``pdf`` take."""
    return _method(root)(root)


def sample_surface(queries, k, method, hit, si, sample, active):
    """A point of the surface of placement ``k`` of ``queries`` sampled by
    ``method`` (:func:`sampler_of`) as seen from ``si.p`` (``hit``: where
    the ray leaves): (direction sample, its surface interaction, found).
    The sample's pdf is in solid angle, 0 where nothing was found (a
    direction that misses the shape, a box seen from inside); it names no
    emitter."""
    ray, t, found, pdf, pdf_area = method.sample(queries, k, hit, si, sample, active)
    point = queries.placement_interaction(ray, dr.select(found, t, 0.0), k, found)
    ds = dr.zeros(mi.DirectionSample3f)
    ds.p, ds.n, ds.uv, ds.time = point.p, point.n, point.uv, si.time
    to_point = point.p - si.p
    ds.dist = dr.norm(to_point)
    ds.d = to_point / dr.maximum(ds.dist, 1e-30)
    if pdf is None:  # an area pdf: to solid angle at the point found
        cos = dr.abs(dr.dot(point.n, ds.d))
        # (Points on faces turned away emit nothing towards si.p: Mitsuba's
        # area emitter is one-sided. No shadow ray for them.)
        found &= dr.dot(point.n, ds.d) < 0
        pdf = pdf_area * dr.square(ds.dist) / dr.maximum(cos, 1e-30)
    ds.pdf = dr.select(found, pdf, 0.0)
    ds.delta = mi.Bool(False)
    return ds, point, found


class _Cone:
    """Sampling an SDF emitter through the cone its bounding sphere
    subtends; the light sample is the first hit along the sampled ray."""

    @staticmethod
    def describe(root):
        if bounding_sphere(root)[2]:
            return "by the solid angle of its own sphere (every sample hits)"
        return ("by the solid angle of its bounding sphere (exact pdf; directions that "
                "miss it are wasted)")

    def __init__(self, root):
        centre, radius, _ = bounding_sphere(root)
        self.centre = opaque(tuple(float(x) for x in centre), mi.Point3f)
        self.radius = opaque(float(radius), mi.Float)

    def _cone(self, p):
        """The frame and cos θ_max of the cone seen from ``p`` (cos θ_max =
        -1, every direction, inside the sphere)."""
        to_centre = self.centre - p
        dist2 = dr.squared_norm(to_centre)
        r2 = dr.square(self.radius)
        cos_max = dr.select(dist2 > r2, dr.safe_sqrt(1.0 - r2 / dr.maximum(dist2, r2)), -1.0)
        return mi.Frame3f(normalize_or(to_centre, mi.Vector3f(0, 0, 1))), cos_max

    def sample(self, queries, k, hit, si, sample, active):
        """(ray, hit distance, found, solid-angle pdf, None)."""
        frame, cos_max = self._cone(si.p)
        local = mi.warp.square_to_uniform_cone(sample, cos_max)
        ray = queries.spawn_ray(hit, frame.to_world(local))
        t, found, _, _ = queries.trace_placement(ray, k, active)
        return ray, t, found & active, mi.warp.square_to_uniform_cone_pdf(local, cos_max), None

    def pdf(self, ref, ds):
        frame, cos_max = self._cone(ref.p)
        return mi.warp.square_to_uniform_cone_pdf(frame.to_local(ds.d), cos_max)


class _BoxFaces:
    """Area-uniform sampling of a box placed by a similarity, over the
    faces that face the shading point (the others emit nothing towards it:
    Mitsuba's area emitter is one-sided): one chosen by its area, a uniform
    point on it, as Mitsuba samples its rectangles. The pdf, 1 / (the area
    of the faces facing the point), is known on both sides of MIS."""

    @staticmethod
    def describe(root):
        return "uniformly by area over its box's faces that face the point"

    def __init__(self, root):
        node, m, _ = placed_leaf(root)
        h = np.array(node.p["half_extents"], dtype=float)
        scale = float(np.linalg.norm(m[:3, 0]))
        inv = np.linalg.inv(m)
        self.h = opaque(tuple(float(x) for x in h), mi.Vector3f)
        self.centre = opaque(tuple(float(x) for x in node.p["center"]), mi.Vector3f)
        self.rows = [opaque(tuple(float(x) for x in m[i]), mi.Vector4f) for i in range(3)]
        self.inv_rows = [opaque(tuple(float(x) for x in inv[i]), mi.Vector4f) for i in range(3)]
        #: Face areas (across x, y, z) in world units.
        self.area = opaque(tuple(4.0 * scale * scale * float(x)
                                 for x in (h[1] * h[2], h[2] * h[0], h[0] * h[1])), mi.Vector3f)

    @staticmethod
    def _apply(rows, p):
        return [rows[i].x * p[0] + rows[i].y * p[1] + rows[i].z * p[2] + rows[i].w
                for i in range(3)]

    def _facing(self, p):
        """The box-frame offset of ``p`` from the centre, and the world area
        of the face across each axis that faces ``p`` (0 where none does)."""
        q = [x - self.centre[i] for i, x in enumerate(self._apply(self.inv_rows, p))]
        return q, [dr.select(dr.abs(q[i]) > self.h[i], self.area[i], 0.0) for i in range(3)]

    def sample(self, queries, k, hit, si, sample, active):
        """(ray from ``si.p`` to the sampled point, its distance, found,
        None, area pdf): the solid-angle pdf needs the point's normal."""
        q_ref, area = self._facing(si.p)
        total = area[0] + area[1] + area[2]
        # The axis across the chosen face, by area; the rest of sample.x is
        # one coordinate along it.
        x = sample.x * total
        axis = dr.select(x < area[0], 0, dr.select(x < area[0] + area[1], 1, 2))
        below = dr.select(axis == 0, 0.0, dr.select(axis == 1, area[0], area[0] + area[1]))
        chosen = dr.select(axis == 0, area[0], dr.select(axis == 1, area[1], area[2]))
        u = dr.clip((x - below) / dr.maximum(chosen, 1e-30), 0.0, 1.0)
        q = [dr.select(axis == i, dr.select(q_ref[i] > 0, 1.0, -1.0),
                       dr.select(axis == (i + 2) % 3, 2.0 * u - 1.0, 2.0 * sample.y - 1.0)) *
             self.h[i] + self.centre[i] for i in range(3)]
        to_point = mi.Point3f(*self._apply(self.rows, q)) - si.p
        dist = dr.norm(to_point)
        ray = mi.Ray3f(si.p, to_point / dr.maximum(dist, 1e-30))
        found = active & (total > 0) & (dist > 0)
        return ray, dist, found, None, dr.rcp(dr.maximum(total, 1e-30))

    def pdf(self, ref, ds):
        _, area = self._facing(ref.p)
        total = area[0] + area[1] + area[2]
        cos = dr.abs(dr.dot(ds.n, ds.d))
        return dr.select((cos > 0) & (total > 0),
                         dr.square(ds.dist) / dr.maximum(cos * total, 1e-30), 0.0)


class _Light:
    """One SDF emitter: its placement in the scene's queries, its index among the
    scene's emitters, and how it is sampled (kernel inputs made now)."""

    def __init__(self, placement, emitter, index, root):
        self.placement, self.emitter, self.index = placement, emitter, index
        self.method = sampler_of(root)


class SDFLights:
    """Emitter sampling for ``scene`` through ``queries``
    (:class:`~.queries.SceneQueries`): Mitsuba's for its emitters, the
    bounding-cone method above for emitters on SDF shapes."""

    def __init__(self, scene, queries):
        self.scene, self.queries = scene, queries
        emitters = scene.emitters()
        self.lights = []
        for k, placement in enumerate(queries.placements):
            emitter = placement.shape.emitter()
            if emitter is not None:
                index = next(i for i, e in enumerate(emitters) if e is emitter)
                self.lights.append(_Light(k, emitter, index, placement.shape.root))

    def _is_sdf_index(self, index):
        is_sdf = mi.Bool(False)
        for light in self.lights:
            is_sdf |= index == light.index
        return is_sdf

    # ---------------------------------------------------- emitter sampling
    def sample_direction(self, hit, sample, active):
        """Next-event estimation from ``hit`` (:class:`~.queries.Hit`), as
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
        k = mi.UInt32(light.placement)
        ds, point, found = sample_surface(self.queries, k, light.method, hit, si, sample,
                                          active)
        ds.emitter = mi.EmitterPtr(light.emitter)
        point.wi = point.to_local(-ds.d)
        weight = dr.select(found, light.emitter.eval(point, found) /
                           dr.maximum(ds.pdf, 1e-30), 0.0)
        # Shadow rays end just off the emitting surface, on the side they
        # arrive from: the emitter's own march never reaches its eps there.
        side = dr.select(dr.dot(point.n, ds.d) < 0, 1.0, -1.0)
        offset = self.queries.spawn_offset(point.p, k, found)
        target = point.p + point.n * (side * offset)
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
            pdf_l = light.method.pdf(ref, ds) * \
                self.scene.pdf_emitter(mi.UInt32(light.index), hit_light)
            pdf = dr.select(hit_light, pdf_l, pdf)
        return pdf
