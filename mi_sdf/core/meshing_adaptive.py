"""Meshes that meet an error bound in few triangles: a uniform mesh that
meets it, decimated by quadric edge collapse (Garland & Heckbert 1997, in
fast-simplification's implementation) as far as the bound, checked on the
result, allows.

A uniform grid fine enough for the most curved part of a surface is far
finer than its flat faces need; collapsing edges where the quadric error
(squared distances to the planes of the faces merged so far) stays smallest
removes the triangles of flat faces first, then those that bend least, and
keeps the vertices of CSG edges and corners on both their planes. The
quadric error is not |f|, so every candidate is checked with the tree's own
value function: |f| at every vertex and face centre at most the bound, and
the mesh closed, consistently oriented, manifold and outward. The kept
fraction is searched by bisection (in its logarithm); the uniform mesh,
which meets the bound, is the fallback when no decimation passes. Where
fast-simplification is not installed the uniform mesh is returned.

:func:`reduce` is the cheap variant for meshes that need no strict bound
(the proxy meshes Mitsuba's own integrators see): one decimation to a fixed
fraction, kept where its face error stays near the given mesh's.

(An octree dual contouring with QEF-error collapse, Ju et al. 2002, would
mesh coarse where the field is flat in one pass, but needs its own crack-free
stitching across cell sizes and manifold checks; the decimator is a
well-kept library over the mesh that already has those properties, and the
check makes its result as safe as the uniform mesh.)
"""

import numpy as np

from mi_sdf.core.meshing_topology import is_closed_manifold, signed_volume

#: fast-simplification's aggressiveness: how fast its error threshold grows
#: between passes. Lower collapses in better order, so the checked meshes
#: keep fewer triangles than at its default, 7 (docs/meshing.md).
AGGRESSIVENESS = 3.0
#: Bisection steps on the logarithm of the kept fraction, between all and
#: SMALLEST_KEPT: seven steps find it within 5 %.
SEARCH_STEPS = 7
SMALLEST_KEPT = 1.0 / 256


def surface_error(evaluate, vertices, triangles):
    """The largest |f| over the vertices and the face centres;
    ``evaluate(points)``: f at (n, 3) points."""
    points = np.concatenate([vertices, vertices[triangles].mean(axis=1)])
    return float(np.abs(evaluate(points)).max())


def closed_outward(vertices, triangles):
    """Is the mesh closed, consistently oriented, manifold and outward?"""
    return is_closed_manifold(triangles, len(vertices)) and signed_volume(vertices, triangles) > 0


def acceptable(evaluate, vertices, triangles, max_error):
    """Is the mesh closed, consistently oriented, manifold, outward, and
    within ``max_error`` at every vertex and face centre?"""
    return (closed_outward(vertices, triangles)
            and surface_error(evaluate, vertices, triangles) <= max_error)


def decimate(evaluate, vertices, triangles, max_error, steps=SEARCH_STEPS):
    """(vertices, triangles): the fewest triangles found that pass
    :func:`acceptable`, ``vertices``/``triangles`` themselves (assumed to
    pass) if no decimation does."""
    try:
        import fast_simplification
    except ImportError:
        return vertices, triangles
    best = (vertices, triangles)
    passing, failing = 0.0, np.log(SMALLEST_KEPT)  # log of the kept fraction
    for _ in range(steps):
        keep = np.exp((passing + failing) / 2)
        count = max(4, int(keep * len(triangles)))
        v, t = fast_simplification.simplify(vertices, triangles.astype(np.int64),
                                            target_count=count, agg=AGGRESSIVENESS)
        t = np.asarray(t, dtype=np.int64)
        if acceptable(evaluate, v, t, max_error):
            passing = np.log(keep)
            if len(t) < len(best[1]):
                best = (v, t.astype(triangles.dtype))
        else:
            failing = np.log(keep)
    return best


def reduce(evaluate, vertices, triangles, kept, growth):
    """(vertices, triangles): one decimation to the fraction ``kept`` of the
    triangles, if it stays closed, manifold and outward with its largest
    |f| at the face centroids within ``growth`` times the given mesh's;
    else the lossless decimation (only collapses of zero quadric error:
    coplanar faces merged, the surface unchanged) if it stays closed and
    outward; else the given mesh. No search: a bounded cost (two
    decimations and one evaluation at most) where no strict bound is
    needed. Where fast-simplification is not installed: the given mesh."""
    try:
        import fast_simplification
    except ImportError:
        return vertices, triangles
    t = np.asarray(triangles, dtype=np.int64)
    v, f = fast_simplification.simplify(vertices, t, target_count=max(4, int(kept * len(t))),
                                        agg=AGGRESSIVENESS)
    f = np.asarray(f, dtype=np.int64)
    if closed_outward(v, f):
        # (Both meshes' centroids in one evaluation: each traces the tree.)
        error = np.abs(evaluate(np.concatenate([vertices[t].mean(axis=1),
                                                v[f].mean(axis=1)])))
        if error[len(t):].max() <= growth * error[:len(t)].max():
            return v, f.astype(triangles.dtype)
    v, f = fast_simplification.simplify(vertices, t, lossless=True)
    f = np.asarray(f, dtype=np.int64)
    if closed_outward(v, f):
        return v, f.astype(triangles.dtype)
    return vertices, triangles
