"""The boundary geometry of gradients: where SDF surfaces move with their
node parameters, what ``sdf_prb``'s derivative passes need besides hits:
silhouette bands that rays pass, the distance by which they miss a
surface, set-operation creases, band widths, and hits re-attached to the
parameters (the moving points). Built on the scene's exact ray queries
(:class:`~.queries.SceneQueries`), whose per-shape dispatch it shares."""

import functools

import drjit as dr
import mitsuba as mi

from mi_sdf.core.node import normalize_or
from mi_sdf.core.tracing import closest_approach, prepare_approach


class BoundaryGeometry:
    """The moving SDF surfaces of ``queries``' scene."""

    def __init__(self, queries):
        self.queries = queries
        self.sdfs = queries.sdfs
        #: Does any SDF move (:attr:`.SceneQueries.moving`)? If none does, a
        #: derivative pass has no SDF surface motion to follow: no
        #: re-attached hits, no boundary terms (they would all be zero).
        self.moving = queries.moving

    def prepare_silhouettes(self, band):
        """Make the kernel inputs of :meth:`silhouette` for ``band`` before
        kernels are traced (inside a path loop they could only be literals)."""
        if self.queries.plan.instanced:
            # The boundary terms below trace each shape in the world frame.
            raise ValueError("sdf_prb: gradients of scenes with instanced sdf shapes "
                             "(instance shapes placing shapegroups) are not supported; "
                             "place the copies as separate sdf shapes")
        for shape in self.sdfs:
            prepare_approach(shape.root, band * shape.diagonal)

    # ------------------------------------------------- moving points
    def reattach(self, hit, ray):
        """``hit`` with its SDF lanes' interaction rebuilt from the same
        detached hit distance, under gradient tracking: position, normal
        and frame then carry the derivatives of the node parameters (see
        :meth:`SDFShape.interaction`). Mesh lanes are kept as they are."""
        if not self.moving:
            return hit.si
        return dr.select(hit.sdf_found, self.queries.placement_interaction(
            ray, hit.sdf_t, hit.sdf_index, hit.sdf_found), hit.si)

    def moving_point(self, ray, t, index, found):
        """The SDF hit ray(t) of placement ``index`` as it moves with the node
        parameters (:meth:`SDFShape.interaction`); fixed where not ``found``."""
        if not self.moving:
            return ray(t)
        p = self.queries.placement_interaction(ray, t, index, found, shading=False).p
        return dr.select(found, p, dr.detach(ray(t)))

    # ------------------------------------------------ silhouette band
    # (Derivative passes refuse instanced scenes: placement k places shape
    # k, so that a placement index is also a shape index below.)
    def band_width(self, band, index, active=True):
        """``band`` (a fraction of each shape's size) in world units."""
        return band * dr.gather(mi.Float, self.queries.plan.table.diagonal, index, active)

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
            hit &= (t < t_best) & (_miss_distance(shape, near(t)) < w)
            found, index = found | hit, dr.select(hit, k, index)
            t_best, width = dr.select(hit, t, t_best), dr.select(hit, w, width)
        return found, index, dr.select(found, t_best, 0.0), width

    def silhouette_field(self, ray, t, index, found, width):
        """The distance g by which ``ray`` misses SDF ``index`` at its
        closest approach ray(t), differentiable in the node parameters, and
        the unit normal there (:func:`_miss_field`)."""
        return self.queries.dispatch.by_shape(
            index, [functools.partial(_miss_field, s) for s in self.sdfs], ray, t, width, found)

    def crease(self, si, index, found, band):
        """The nearest set-operation crease at the SDF hit ``si`` of shape
        ``index`` (:meth:`Node.crease`): (margin in the units of the shape's
        tracing, differentiable through ``si.p``; the competing operand's
        gradient; the point ``si`` stepped over the crease along the
        surface's tangent plane, about as far beyond it as ``si`` is
        before it: where a camera ray just across the crease aims)."""
        return self.queries.dispatch.by_shape(
            index, [functools.partial(_crease, s, band=band) for s in self.sdfs], si, found)


def _miss_field(shape, ray, t, width, active=True):
    """:meth:`BoundaryGeometry.silhouette_field` for ``shape``.

    At a smooth minimum of f along the ray, dg/dθ = ∂f/∂θ at the minimum
    (the envelope theorem). The minima next to CSG creases are kinks
    (two branches of a max meet), where the minimum moves along the ray
    as θ changes: dg/dθ = (s₊·∂f₋/∂θ - s₋·∂f₊/∂θ) / (s₊ - s₋), with s± the
    slopes of f along the ray just before and after it. Evaluating f
    at t ± width/8 and weighting by those slopes gives both cases: at a
    smooth minimum the weights are about 1/2 and the two sides agree.
    (The value is f at the minimum: the two side values lie above it.)
    g is a distance: f over its slope there (:func:`_surface_slope`)."""
    inv_l = dr.rcp(_surface_slope(shape, ray(t)))
    h = width * 0.125
    f_lo, g_lo = shape.root.eval_grad(ray(t - h))
    f_hi, g_hi = shape.root.eval_grad(ray(t + h))
    s_lo = dr.minimum(dr.dot(dr.detach(g_lo), ray.d), 0.0)
    s_hi = dr.maximum(dr.dot(dr.detach(g_hi), ray.d), 0.0)
    w_lo = s_hi / dr.maximum(s_hi - s_lo, 1e-12)
    w_lo = dr.select(s_hi - s_lo > 1e-12, w_lo, 0.5)
    # Its value is f at the minimum itself; the weights only shape its
    # derivative.
    g_diff = (f_lo * w_lo + f_hi * (1.0 - w_lo)) * inv_l
    g = dr.detach(shape.root.eval(ray(t)) * inv_l) + (g_diff - dr.detach(g_diff))
    n = normalize_or(dr.detach(g_lo) * w_lo + dr.detach(g_hi) * (1.0 - w_lo), -ray.d)
    return g, n


def _surface_slope(shape, p, gradient=None):
    """|∇f| at ``p`` (detached; ``gradient``: ∇f there, if known), at most
    the Lipschitz bound: f over it is the distance to the surface to first
    order, where f / L, for a bound L above the slope there (a grid's
    samples, blends), is shorter by L / |∇f| and would widen the band by as
    much in true distance."""
    if gradient is None:
        gradient = shape.root.grad(dr.detach(p))
    slope = dr.norm(dr.detach(gradient))
    return dr.clip(slope, 1e-6, dr.rcp(shape.root.inv_lipschitz()))


def _miss_distance(shape, p):
    """The distance by which the surface is missed at ``p``, to first
    order (f / |∇f|): a pass of :func:`closest_approach` within the band in
    f / L that lies outside it in true distance is left out."""
    f, gradient = shape.root.eval_grad(dr.detach(p))
    return dr.detach(f) * dr.rcp(_surface_slope(shape, p, gradient))


def _crease(shape, si, active=True, *, band):
    """:meth:`BoundaryGeometry.crease` for ``shape``."""
    margin, other, ascent = shape.root.crease(si.p)
    n, up = dr.detach(si.n), dr.detach(ascent)
    along = up - n * dr.dot(n, up)
    rate = dr.maximum(dr.norm(along), 1e-3)
    # (No crease: an infinite margin; a step of at most 2 bands.)
    gap = dr.minimum(dr.detach(margin), 2.0 * band * shape.diagonal)
    beyond = dr.detach(si.p) - along * (2.0 * gap / (rate * rate))
    return margin * shape.root.inv_lipschitz(), dr.detach(other), beyond
