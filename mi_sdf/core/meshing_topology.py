"""Connectivity of indexed triangle meshes (numpy): which faces meet at each
edge, the fans of faces around each vertex, and whether a mesh is a closed,
consistently oriented 2-manifold.

A corner is one vertex slot of one face, numbered ``3 * face + slot``. Two
faces sharing an edge join their corners at its two ends; the connected
groups of corners are the fans around each vertex. On a closed manifold mesh
a vertex has one fan (its faces form a single ring); a vertex split into
several fans (a crease's sides, :mod:`.meshing_creases`) becomes one vertex
per fan.
"""

import numpy as np


def edge_pairs(triangles):
    """The edges shared by exactly two faces running through them in
    opposite directions: (first corner, second corner) per edge, as two
    arrays of half-edge ids ``3 * face + slot`` (the half-edge from corner
    ``slot`` to corner ``slot + 1`` of its face). Other edges (on a broken
    mesh) are left out."""
    t = np.asarray(triangles, dtype=np.int64)
    start, end = t.ravel(), t[:, [1, 2, 0]].ravel()
    key = np.minimum(start, end) * (int(t.max(initial=0)) + 1) + np.maximum(start, end)
    order = np.argsort(key, kind="stable")
    k = key[order]
    # Runs of exactly two equal keys.
    first = np.flatnonzero((k[:-1] == k[1:])
                           & np.r_[True, k[1:-1] != k[:-2]] & np.r_[k[2:] != k[1:-1], True])
    a, b = order[first], order[first + 1]
    opposite = start[a] == end[b]
    return a[opposite], b[opposite]


def _after(h):
    """The corner after ``h`` in its face."""
    return h - h % 3 + (h % 3 + 1) % 3


def corner_pairs(triangles):
    """The corners that meet across shared edges: (left, right) arrays of
    corner ids, each pair two faces' corners of one vertex (two pairs per
    edge of :func:`edge_pairs`, one at each end)."""
    a, b = edge_pairs(triangles)
    # Half-edge a runs u -> v in its face, b v -> u: corner a (u) meets the
    # corner after b (u), and the corner after a (v) meets corner b (v).
    return np.concatenate([a, _after(a)]), np.concatenate([_after(b), b])


def fans(triangles, joined=None):
    """The fan of each corner: an id per corner, equal for corners of one
    vertex joined through shared edges (all of them, or the pairs of
    :func:`corner_pairs` where the mask ``joined`` is True), numbered
    0..n-1 in the order of their smallest corner."""
    left, right = corner_pairs(triangles)
    if joined is None:
        joined = np.ones(len(left), dtype=bool)
    # Around a vertex, each corner steps to the next across the edge its
    # half-edge starts (the first half of the pairs left -> right, the
    # second right -> left); a corner whose edge is not joined stays.
    half = len(left) // 2
    step = np.arange(3 * len(triangles))
    first, second = joined[:half], joined[half:]
    step[left[:half][first]] = right[:half][first]
    step[right[half:][second]] = left[half:][second]
    # Pointer doubling: a ring ends with the smallest corner on it as its
    # label, a ring cut open with its last corner (where the steps stop).
    # After k doublings each corner has seen the 2^k corners after it: enough
    # once 2^k reaches the largest ring (the most corners of one vertex).
    ring = int(np.bincount(np.asarray(triangles).ravel()).max())
    label, reach = np.minimum(np.arange(len(step)), step), step.copy()
    for _ in range(int(np.ceil(np.log2(max(ring, 2))))):
        label, reach = np.minimum(label, label[reach]), reach[reach]
    cut = step[reach] == reach
    return np.unique(np.where(cut, reach, label), return_inverse=True)[1]


def is_closed_manifold(triangles, vertex_count=None):
    """Is every edge shared by exactly two faces running through it in
    opposite directions, every vertex (of ``vertex_count``, if given) used
    by one ring of faces, and no face degenerate (a repeated vertex)?"""
    t = np.asarray(triangles, dtype=np.int64)
    if len(t) == 0:
        return False
    if np.any((t[:, 0] == t[:, 1]) | (t[:, 1] == t[:, 2]) | (t[:, 2] == t[:, 0])):
        return False
    a, _ = edge_pairs(t)
    if 2 * len(a) != 3 * len(t):
        return False
    used = np.unique(t)
    if vertex_count is not None and len(used) != vertex_count:
        return False
    # One fan per vertex: as many fans as vertices used.
    return int(fans(t).max()) + 1 == len(used)


def weld(vertices, triangles):
    """``triangles`` over one vertex per distinct position (the copies a
    crease split made merged again): (vertices, triangles)."""
    unique, inverse = np.unique(np.asarray(vertices), axis=0, return_inverse=True)
    return unique, inverse.ravel()[np.asarray(triangles)]


def signed_volume(vertices, triangles):
    """The volume the triangles enclose, positive for outward faces."""
    a, b, c = (np.asarray(vertices)[np.asarray(triangles)[:, k]] for k in range(3))
    return float(np.einsum("ni,ni->", a, np.cross(b, c)) / 6.0)
