"""Vertex normals that keep a mesh's creases: each vertex on a crease split
into one copy per side, each copy with the normal of its side.

A renderer interpolates vertex normals across each triangle. On a CSG edge
the analytic gradient at a vertex belongs to one face or the other, so one
normal per vertex bends the shading of the triangles on the other side
towards it: dark or bright streaks along every crease. Here each corner of a
face (a vertex in one face) reads the gradient a short step from the vertex
into its face; two faces meeting at a vertex across an edge stay joined
where those sided gradients lie within CREASE_ANGLE of each other (a smooth
surface bends far less over that short a step; a CSG edge jumps), and each
fan of faces joined so (:func:`.meshing_topology.fans`) gets a vertex of its
own. Deciding at each end of an edge, not once per edge, also splits a
crease that runs across a face rather than along its edges (off the grid's
axes), where a vertex's ring of faces meets the crease only once.

A vertex's normal is the gradient at the point ``p + offset``: offset 0
where the gradient at the vertex agrees with every corner of its fan (a
smooth surface, or the side the gradient at a crease vertex belongs to), else
a step into the fan's faces, so that it reads the field on its own side. The
offsets are kept: the proxy mesh recomputes its normals from them after a
refit.
"""

import numpy as np

from mi_sdf.core.meshing_topology import corner_pairs, fans

#: Sided gradients farther apart than this (degrees) are two sides of a
#: crease. The shallowest CSG creases of the default part meet at 34 degrees
#: (a cylinder through a box face at a shallow angle; 41 where the sphere
#: meets a box face); a smooth surface of curvature radius r turns by about
#: h / (4 r) between two corners' steps (h: the cell), 14 degrees where r = h.
CREASE_ANGLE = 25.0
#: How far from a vertex towards a face's centroid its corner reads the
#: gradient, as a fraction of the way: beyond the sag of a curved crease's
#: chords, well short of the face's far side.
NUDGE = 0.25


def _unit(g):
    length = np.linalg.norm(g, axis=1, keepdims=True)
    return np.where(length > 0, g / np.maximum(length, 1e-300), [0.0, 0.0, 1.0])


def corner_gradients(gradient, vertices, triangles):
    """The unit gradient at each corner's step into its face (3 per face,
    corner ``3 * face + slot``); ``gradient(points)``: the field's gradient
    at (n, 3) points, an (n, 3) array."""
    return _unit(gradient(_corner_steps(vertices, np.asarray(triangles, dtype=np.int64))[0]))


def _corner_steps(vertices, t):
    """(the point each corner reads its side's gradient at, the centroid of
    its face), corner by corner."""
    at = vertices[t.ravel()]
    centroid = np.repeat(vertices[t].mean(axis=1), 3, axis=0)
    return at + NUDGE * (centroid - at), centroid


def split_creases(gradient, vertices, triangles):
    """The mesh with every crease vertex split into one copy per side:
    (vertices, triangles, offsets), offsets (n, 3) the step from each vertex
    at which its normal is read (0 where the vertex's own gradient is its
    side's). The positions are the same, so welded by position it is the
    mesh given."""
    t = np.asarray(triangles, dtype=np.int64)
    cos = np.cos(np.radians(CREASE_ANGLE))
    # (The corners' steps and the vertices in one evaluation: each traces
    # the tree.)
    steps, centroid = _corner_steps(vertices, t)
    both = _unit(gradient(np.concatenate([steps, vertices])))
    side, own = both[:len(steps)], both[len(steps):][t.ravel()]
    left, right = corner_pairs(t)
    smooth = np.einsum("ij,ij->i", side[left], side[right]) > cos
    fan = fans(t, smooth)
    n = int(fan.max()) + 1
    vertex_of_fan = np.empty(n, dtype=np.int64)
    vertex_of_fan[fan] = t.ravel()
    position = vertices[vertex_of_fan]
    # Does the gradient at the vertex itself agree with every corner of the fan?
    agree = np.bincount(fan, np.einsum("ij,ij->i", own, side) <= cos, minlength=n) == 0
    # Else: a step towards the mean centroid of the fan's faces.
    toward = np.stack([np.bincount(fan, centroid[:, k], minlength=n) for k in range(3)], 1)
    toward /= np.bincount(fan, minlength=n)[:, None]
    offsets = np.where(agree[:, None], 0.0, NUDGE * (toward - position))
    return position, fan.reshape(-1, 3), offsets


def side_normals(gradient, vertices, offsets):
    """Unit normals: the gradient at each vertex plus its offset."""
    return _unit(gradient(vertices + offsets))
