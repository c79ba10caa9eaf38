"""Ray against axis-aligned box, in Dr.Jit.

The same algorithm and operations as Mitsuba's ``BoundingBox3f.ray_intersect``
(Williams et al. 2005, with NaN-safe minimum and maximum), so that results
are the same bits. It exists because Mitsuba's own binding cannot be used
across variants: ``llvm_ad_rgb`` and ``llvm_ad_spectral`` share one
``BoundingBox3f`` type, whose ``ray_intersect`` accepts only the ``Ray3f`` of
the variant that was set first. (The ray-CSG intervals have their own
slabs, :func:`mi_sdf.core.intervals.slab`: intervals in the node's frame,
with empty ones as (inf, -inf); the bounds the tracer and the hierarchy clip
rays to keep Mitsuba's bits here.)
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi


def _maximum_safe(a, b):
    return dr.select((a > b) | ~dr.isfinite(b), a, b)


def _minimum_safe(a, b):
    return dr.select((a < b) | ~dr.isfinite(b), a, b)


def ray_box(box: mi.BoundingBox3f, o: mi.Point3f, d: mi.Vector3f
            ) -> tuple[mi.Bool, mi.Float, mi.Float]:
    """(hit, t_near, t_far) of the ray ``o + t d`` against ``box``: the
    ray's line meets the box where ``hit``, over [t_near, t_far]."""
    active = dr.any(d != 0)
    d_rcp = dr.rcp(d)
    forward = d_rcp >= 0
    t_min = (dr.select(forward, box.min, box.max) - o) * d_rcp
    t_max = (dr.select(forward, box.max, box.min) - o) * d_rcp
    active &= ~((t_min.x > t_max.y) | (t_min.y > t_max.x))
    near, far = _maximum_safe(t_min.x, t_min.y), _minimum_safe(t_max.x, t_max.y)
    active &= ~((near > t_max.z) | (t_min.z > far))
    return active, _maximum_safe(near, t_min.z), _minimum_safe(far, t_max.z)
