"""A node's surface as a closed, outward-oriented triangle mesh.

Dual contouring (Ju, Losasso, Schaefer, Warren 2002, "Dual Contouring of
Hermite Data"): every grid edge whose ends differ in sign gets its exact
crossing point (bisection on the field) and the analytic normal there; every
cell places one vertex per surface patch at the minimum of the quadric error
function (QEF) of its patch's crossing planes, which lands on the CSG edges
and corners that marching cubes cuts off; each crossing edge becomes a quad
joining the vertices of the four cells around it. Like Schaefer, Ju & Warren
2007 ("Manifold Dual Contouring") a cell holds one vertex per connected patch
of its marching-cubes surface (ambiguous faces separate the inside corners,
the same rule in both cells that share the face), so a thin wall or two
surfaces sharing a cell do not merge into one non-manifold vertex. Vertices
are then projected onto the surface (Newton steps along the gradient).

Only cells near the surface are evaluated: blocks of cells are refined
coarse to fine, and a block whose centre has |f| > L * half its diagonal (L:
the node's Lipschitz bound) cannot contain surface, so it is dropped. All of
it runs in Dr.Jit kernels on integer cell coordinates (grid points computed
in the kernels): a refinement level is one kernel and a stream compaction;
the active cells are ranked by a two-level bitmap (CellIndex: the blocks of
16^3 cells that hold one, then a bitmap per such block; a neighbour is three
gathers and a bit count, no sort or search); each crossing edge is
owned by the cell at its lower end; each vertex gathers its crossings from
their owners and solves its QEF (Jacobi on the 3x3 normal matrix) and its
projection in one kernel; each crossing edge finds its four cells and splits
its quad in another. Sums are gathered, never accumulated by atomics, so the
mesh does not depend on thread timing.

``method="marching_cubes"`` meshes a dense grid with scikit-image instead (the
reference that dual contouring is compared with).
"""

from __future__ import annotations

import numbers
from typing import TYPE_CHECKING

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_sdf.core import meshing_adaptive, meshing_creases, validate
from mi_sdf.core.tracing import bounded_box

if TYPE_CHECKING:  # (annotations only: the node module imports this one's users)
    from mi_sdf.core.node import Node

METHODS = ("dual_contouring", "marching_cubes")
MIN_RESOLUTION, MAX_RESOLUTION = 4, 4096
#: Points per Dr.Jit evaluation (bounds the memory of one kernel launch).
BATCH = 1 << 22
#: Cells of padding around the bounds, so the surface never meets the grid's edge.
PAD = 1
#: QEF singular values below this fraction of the largest are dropped (a
#: flat patch or a crease then keeps its vertex near the patch's mass point);
#: Ju et al.'s 0.1. (Eigenvalues of A^T A are the squares: a crease of 146
#: degrees, a cylinder cutting a box face, has a ratio of 0.3.)
QEF_CUTOFF = 0.1
#: How far (in cells) a vertex may leave its cell. A crease that runs off
#: the grid axes passes beside cells whose crossings see both of its
#: planes, and a corner of a rotated box pokes into cells with no grid
#: point inside (no vertex of their own): their QEF minimum lies outside
#: the cell, and a vertex clipped into the cell would fall onto one face,
#: so that the triangles across the crease would cut it. A crease
#: vertex (two singular values kept) always may. A corner (three) only where
#: its QEF minimum lies within the margin, on the surface (|f| <= ON_SURFACE
#: cells), and the point clipped into the cell does not: near a curved
#: surface the tangent planes meet off the true corner, along its crease,
#: and there the cell snaps the vertex back onto the corner; on coarse grids
#: of curved parts a minimum off the surface is no corner at all.
CLIP_MARGIN = 1.0
ON_SURFACE = 0.01
#: Cyclic Jacobi sweeps for the QEF's 3x3 eigenproblem (quadratic
#: convergence: float32 precision after four).
JACOBI_SWEEPS = 5
BISECTIONS = 8
#: The band level (blocks of PREDICT_AT^3 cells) whose blocks predict the
#: mesh's size (a surface crossing a block of s^3 cells crosses about s^2
#: of them, each about two triangles) and the memory it needs, before the
#: finer levels take it.
PREDICT_AT = 16
#: Peak memory of dual contouring per triangle, in bytes (at least what
#: benchmarks/mesh_scaling.py finds, so that the check errs on the safe side).
BYTES_PER_TRIANGLE = 64
#: Cells along each side of a block of the cell index (a power of two: the
#: index's dense table has one entry per BLOCK^3 cells, each block that
#: touches the surface a bitmap of BLOCK^3 bits).
BLOCK_BITS = 4
BLOCK = 1 << BLOCK_BITS
WORDS_PER_BLOCK = BLOCK ** 3 // 32
PROJECTIONS = 3

# Cell corners: index k = x + 2y + 4z.
CORNERS = np.array([[k & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)])


def _edge_table():
    """The 12 cell edges as (axis, offset of the lower end), offsets taken
    along the two other axes in cyclic order (b, c) = (a+1, a+2)."""
    edges = []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        for u, v in ((0, 0), (1, 0), (1, 1), (0, 1)):
            lo = [0, 0, 0]
            lo[b], lo[c] = u, v
            edges.append((a, tuple(lo)))
    return edges


EDGES = _edge_table()
EDGE_AXIS = np.array([a for a, _ in EDGES])
EDGE_LO = np.array([lo for _, lo in EDGES])
EDGE_HI = EDGE_LO + np.eye(3, dtype=int)[EDGE_AXIS]
_CORNER_INDEX = {tuple(c): k for k, c in enumerate(CORNERS)}
EDGE_CORNERS = np.array([[_CORNER_INDEX[tuple(lo)], _CORNER_INDEX[tuple(hi)]]
                         for lo, hi in zip(EDGE_LO, EDGE_HI)])
#: Where a cell sits among the four cells around one of its edges,
#: counter-clockwise seen from the edge's +axis: the cell in which the edge
#: has offsets (u, v) along (b, c) = (a+1, a+2) is at (-u, -v) from the
#: edge's owner; slot k holds offsets SLOT_OFFSETS[k].
SLOT_OFFSETS = ((1, 1), (0, 1), (0, 0), (1, 0))
#: The four edges along each axis, in EDGES' order, by their offsets (u, v).
RING = ((0, 0), (1, 0), (1, 1), (0, 1))


def _faces_of_cell():
    """Each cell face as its 4 corners in cyclic order and the 4 edges
    between consecutive corners."""
    faces = []
    for axis in range(3):
        for side in (0, 1):
            b, c = (axis + 1) % 3, (axis + 2) % 3
            ring = []
            for u, v in ((0, 0), (1, 0), (1, 1), (0, 1)):
                p = [0, 0, 0]
                p[axis], p[b], p[c] = side, u, v
                ring.append(_CORNER_INDEX[tuple(p)])
            edges = []
            for i in range(4):
                pair = {ring[i], ring[(i + 1) % 4]}
                edges.append(next(e for e in range(12) if set(EDGE_CORNERS[e]) == pair))
            faces.append((ring, edges))
    return faces


def _patch_table():
    """For each of the 256 inside/outside corner patterns: the patch (0, 1,
    ...) of the cell's marching-cubes surface that each crossing edge
    belongs to (-1: no crossing), and the number of patches. On a face with
    four crossings the inside corners are cut off separately."""
    faces = _faces_of_cell()
    table = np.full((256, 12), -1, dtype=np.int8)
    count = np.zeros(256, dtype=np.int64)
    for config in range(256):
        inside = [(config >> k) & 1 for k in range(8)]
        crossing = [inside[i] != inside[j] for i, j in EDGE_CORNERS]
        parent = list(range(12))

        def find(e):
            while parent[e] != e:
                parent[e] = parent[parent[e]]
                e = parent[e]
            return e

        for ring, edges in faces:
            cut = [e for e in edges if crossing[e]]
            if len(cut) == 2:
                parent[find(cut[0])] = find(cut[1])
            elif len(cut) == 4:
                for i in range(4):  # edges i-1 and i meet at corner ring[i]
                    if inside[ring[i]]:
                        parent[find(edges[i - 1])] = find(edges[i])
        labels = {}
        for e in range(12):
            if crossing[e]:
                table[config, e] = labels.setdefault(find(e), len(labels))
        count[config] = len(labels)
    return table, count


PATCH_OF_EDGE, PATCH_COUNT = _patch_table()


# --- validation --------------------------------------------------------------------


def check_resolution(resolution, name="resolution"):
    """``resolution`` as an int in [MIN_RESOLUTION, MAX_RESOLUTION], or
    ValueError naming ``name``."""
    return validate.integer_in_range("to_mesh", name, resolution, MIN_RESOLUTION,
                                     MAX_RESOLUTION, "cells")


# --- field evaluation --------------------------------------------------------------


def _points(xyz):
    xyz = np.asarray(xyz, dtype=np.float32)
    return mi.Point3f(xyz[:, 0], xyz[:, 1], xyz[:, 2])


def _opaque(value):
    """A per-call constant as a kernel parameter, not a literal: kernels
    then compile once for every grid instead of once per resolution."""
    return dr.opaque(mi.Float, float(value))


def _columns(v):
    """A Dr.Jit 3-vector as an (n, 3) numpy array, component by component:
    ``v.numpy()`` interleaves them in a kernel whose array size is a
    literal, compiled anew for every size."""
    dr.eval(v)  # (one kernel for the three)
    return np.stack([v[k].numpy() for k in range(3)], axis=1)


def evaluate(node, xyz):
    """f at the points ``xyz`` ((n, 3) numpy), as a float64 numpy array."""
    out = np.empty(len(xyz))
    for s in range(0, len(xyz), BATCH):
        out[s:s + BATCH] = np.array(node.eval(_points(xyz[s:s + BATCH])))
    return out


def evaluate_grad(node, xyz):
    """(f, gradient) at the points ``xyz``: (n,) and (n, 3) numpy arrays."""
    f, g = np.empty(len(xyz)), np.empty((len(xyz), 3))
    for s in range(0, len(xyz), BATCH):
        value, grad = node.eval_grad(_points(xyz[s:s + BATCH]))
        dr.eval(value, grad)  # (one kernel for both)
        f[s:s + BATCH], g[s:s + BATCH] = np.array(value), _columns(grad)
    return f, g


# --- the grid ----------------------------------------------------------------------


class Grid:
    """Cells of size ``h`` covering the bounds plus PAD cells on every side;
    ``resolution`` cells along the longest side of the bounds."""

    def __init__(self, bbox, resolution):
        lo, hi = np.array(bbox.min, dtype=np.float64), np.array(bbox.max, dtype=np.float64)
        extent = hi - lo
        self.h = float(extent.max()) / resolution
        inner = np.maximum(np.ceil(extent / self.h - 1e-9).astype(np.int64), 1)
        self.dims = inner + 2 * PAD
        self.origin = (lo + hi) / 2 - self.dims * self.h / 2
        self.shape = self.dims + 1  # grid points
        self.resolution = resolution
        self._kernel_origin = self._kernel_h = None

    def point(self, ijk):
        return self.origin + np.asarray(ijk, dtype=np.float64) * self.h

    def jit_point(self, ijk):
        """Grid points at the coordinates ``ijk`` (three numpy arrays or
        Dr.Jit arrays, in cells; fractions allowed) as an ``mi.Point3f``,
        computed in the kernel: the same coordinates give the same point in
        every stage, and no (n, 3) float64 array is made."""
        if self._kernel_h is None:  # (made once: each opaque value costs a launch)
            self._kernel_origin = [_opaque(o) for o in self.origin]
            self._kernel_h = _opaque(self.h)
        return mi.Point3f(*[self._kernel_origin[a] + mi.Float(ijk[a]) * self._kernel_h
                            for a in range(3)])

    def kernel_h(self):
        """The cell size as a kernel parameter."""
        self.jit_point([0, 0, 0])
        return self._kernel_h


def _read_text(path):
    try:
        with open(path) as f:
            return f.read().strip()
    except OSError:
        return None


def _available_memory():
    """Bytes this process may still take: Linux's MemAvailable, lowered to
    what its cgroup (a container, a Slurm job) leaves (v2, else v1); None
    where neither is known."""
    read = _read_text
    available = None
    meminfo = read("/proc/meminfo")
    if meminfo:
        for line in meminfo.splitlines():
            if line.startswith("MemAvailable:"):
                available = int(line.split()[1]) * 1024
    for limit_path, usage_path in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                                   ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                                    "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        limit, usage = read(limit_path), read(usage_path)
        if limit and usage and limit.isdigit() and usage.isdigit():
            left = int(limit) - int(usage)
            available = left if available is None else min(available, left)
            break
    return available


def check_memory(grid, surface_cells):
    """ValueError, before the memory is taken, where the mesh of about
    ``surface_cells`` cells would not fit in the host memory available now
    (:func:`_available_memory`; no check where it is unknown)."""
    available = _available_memory()
    if available is None:
        return
    triangles = 2 * surface_cells
    needed = triangles * BYTES_PER_TRIANGLE
    if needed > available:
        raise ValueError(
            f"to_mesh(): at resolution {grid.resolution} the mesh would have about "
            f"{triangles / 1e6:.1f} million triangles and need about {needed / 1e9:.1f} GB, "
            f"more than the {available / 1e9:.1f} GB of memory available now; give a lower "
            f"resolution (half of it needs a quarter)")


def band_cells(node, grid):
    """Integer coordinates (three ``mi.UInt32``) of every cell that can
    contain surface: blocks refined coarse to fine, dropping those whose
    centre is farther than L * half-diagonal from it (Lipschitz: |f(c)| <= L
    |c - s| for any surface point s). Each level is one kernel over the
    children of the blocks kept so far, then a stream compaction."""
    size = 1
    while grid.dims.max() > 16 * size:
        size *= 2
    # (Sizes as kernel parameters, not literals: the kernels of every level
    # compile once for every grid, not once per level and resolution.)
    dims = [dr.opaque(mi.UInt32, int(d)) for d in grid.dims]
    n = [-(-int(d) // size) for d in grid.dims]
    first = dr.arange(mi.UInt32, n[0] * n[1] * n[2])
    ny, nz = dr.opaque(mi.UInt32, n[1]), dr.opaque(mi.UInt32, n[2])
    blocks = [first // (ny * nz), (first // nz) % ny, first % nz]
    # Slack for float32 evaluation and for the exact-distance rounding.
    slack = 1e-5 * grid.h * grid.dims.max()
    while True:
        reach = node.lipschitz * np.sqrt(3.0) / 2 * size * grid.h * (1 + 1e-4) + slack
        centre = grid.jit_point([(mi.Float(b) + 0.5) * _opaque(size) for b in blocks])
        kept = dr.compress(dr.abs(node.eval(centre)) <= _opaque(reach))
        blocks = [dr.gather(mi.UInt32, b, kept) for b in blocks]
        if size == PREDICT_AT:
            check_memory(grid, len(blocks[0]) * size ** 2)
        if size == 1:
            return blocks
        size //= 2
        # The (up to) eight children of every kept block, inside the grid.
        child = dr.arange(mi.UInt32, 8 * len(blocks[0]))
        coords = [2 * dr.gather(mi.UInt32, b, child >> 3) + ((child >> a) & 1) for a, b in enumerate(blocks)]
        size_k = dr.opaque(mi.UInt32, size)
        inside = (coords[0] * size_k < dims[0]) & (coords[1] * size_k < dims[1]) \
            & (coords[2] * size_k < dims[2])
        kept = dr.compress(inside)
        blocks = [dr.gather(mi.UInt32, c, kept) for c in coords]
        dr.eval(blocks)
        del coords, inside, kept
        _release()


class CellIndex:
    """The rank of a cell among a set of cells, in two levels so that its
    memory follows the surface, not the grid's volume: the grid is cut into
    blocks of BLOCK^3 cells; a dense table over the blocks numbers those
    that hold a cell (a flag and its prefix sum: 8 bytes per block, 134 MB
    for cubic bounds at 4096 cells), and each of those gets a bitmap of its cells (BLOCK^3
    bits) with the prefix sum of its words' bit counts. A lookup is three
    gathers and a bit count (no sort, no hash), and the ranks number the
    cells block by block (blocks in grid order, cells in grid order inside
    their block). (A flat bitmap of the grid would take 8 bytes per 32
    cells: 17 GB at 4096 cells.)"""

    def __init__(self, grid, cells):
        blocks = [-(-int(d) // BLOCK) for d in grid.dims]
        # (Kernel parameters, not literals: the lookups compile once for every grid.)
        self.dims = [dr.opaque(mi.UInt32, int(d)) for d in grid.dims]
        self.blocks = [dr.opaque(mi.UInt32, b) for b in blocks]
        block = self._block(cells)
        self.used = dr.zeros(mi.UInt32, blocks[0] * blocks[1] * blocks[2])
        dr.scatter(self.used, mi.UInt32(1), block)
        self.slot = dr.prefix_sum(self.used)  # (exclusive: the slot of a used block)
        n_used = int(dr.sum(self.used)[0])
        word, bit = self._word_bit(dr.gather(mi.UInt32, self.slot, block), cells)
        self.words = dr.zeros(mi.UInt32, n_used * WORDS_PER_BLOCK)
        # Each bit once: add is or. (Direct: atomics; Dr.Jit's default here
        # copies the target per thread, its size a literal of the kernel.)
        dr.scatter_add(self.words, mi.UInt32(1) << bit, word, mode=dr.ReduceMode.Direct)
        self.before = dr.prefix_sum(dr.popcnt(self.words))
        dr.eval(self.slot, self.words, self.before)

    def _block(self, c):
        b = [k >> BLOCK_BITS for k in c]
        return (b[0] * self.blocks[1] + b[1]) * self.blocks[2] + b[2]

    @staticmethod
    def _word_bit(slot, c):
        m = BLOCK - 1
        local = (((c[0] & m) << BLOCK_BITS | (c[1] & m)) << BLOCK_BITS) | (c[2] & m)
        return slot * WORDS_PER_BLOCK + (local >> 5), local & 31

    def rank(self, c, active=True):
        """(rank, present) of the cells ``c``; cells outside the grid (or
        not ``active``) are not present."""
        active = active & (c[0] < self.dims[0]) & (c[1] < self.dims[1]) & (c[2] < self.dims[2])
        block = self._block(c)
        active &= dr.gather(mi.UInt32, self.used, block, active) == 1
        word, bit = self._word_bit(dr.gather(mi.UInt32, self.slot, block, active), c)
        w = dr.gather(mi.UInt32, self.words, word, active)
        below = w & ((mi.UInt32(1) << bit) - 1)
        return dr.gather(mi.UInt32, self.before, word, active) + dr.popcnt(below), \
            active & (((w >> bit) & 1) == 1)


def _crossings(node, grid, low, axis, lower_inside):
    """Where f changes sign on the grid edges from the grid points ``low``
    (three ``mi.UInt32``) one cell along ``axis``: the fraction t of the
    edge and the unit normal there (bisection, then a linear step inside the
    last bracket); one kernel."""
    a = grid.jit_point(low)
    d = mi.Vector3f(*[dr.select(axis == k, grid.kernel_h(), 0.0) for k in range(3)])
    t_lo, t_hi = mi.Float(0.0), mi.Float(1.0)
    for _ in range(BISECTIONS):
        t = (t_lo + t_hi) / 2
        same = (node.eval(a + t * d) < 0) == lower_inside
        t_lo, t_hi = dr.select(same, t, t_lo), dr.select(same, t_hi, t)
    f_lo, f_hi = node.eval(a + t_lo * d), node.eval(a + t_hi * d)
    # f_lo and f_hi have opposite signs (or f_hi is 0): interpolate.
    t = dr.clip(f_lo / dr.select(f_lo - f_hi == 0, 1.0, f_lo - f_hi), 0.0, 1.0)
    t = t_lo + t * (t_hi - t_lo)
    g = node.eval_grad(a + t * d)[1]
    g = g / dr.maximum(dr.norm(g), 1e-30)
    dr.eval(t, g)  # one kernel for both
    return t, g


def project(node, p, h):
    """Newton steps onto f = 0 along the gradient, each at most one cell."""
    for _ in range(PROJECTIONS):
        f, g = node.eval_grad(p)
        g2 = dr.squared_norm(g)
        step = dr.select(g2 > 0, f / dr.select(g2 > 0, g2, 1.0), 0.0) * g
        p = mi.Point3f(p - step * dr.minimum(1.0, h / dr.maximum(dr.norm(step), 1e-30)))
    return p


def corner_configs(node, grid, cells):
    """Per cell, the 8-bit pattern of its corners inside the solid (bit k:
    corner k has f < 0): the 8 corners of each cell evaluated in one kernel
    (no array of all corners to sort the shared ones out of)."""
    bits = mi.UInt32(0)
    for k, corner in enumerate(CORNERS):
        f = node.eval(grid.jit_point([cells[a] + int(corner[a]) for a in range(3)]))
        bits |= dr.select(f < 0, mi.UInt32(1 << k), mi.UInt32(0))
    return bits


def _table(values, unsigned=False):
    """A small lookup table (numpy) as a Dr.Jit array, flattened row-major."""
    values = np.ascontiguousarray(np.asarray(values).ravel(), dtype=np.uint32 if unsigned else np.int32)
    return mi.UInt32(values) if unsigned else mi.Int32(values)


def _eigh3(a):
    """Eigenvalues and eigenvectors (columns of V) of symmetric 3x3 matrices
    ``a`` (nested lists of ``mi.Float``): cyclic Jacobi rotations, each
    written with a safe tangent (no division by a vanishing off-diagonal)."""
    A = [list(row) for row in a]
    V = [[mi.Float(1.0 if i == j else 0.0) for j in range(3)] for i in range(3)]
    for _ in range(JACOBI_SWEEPS):
        for p, q in ((0, 1), (0, 2), (1, 2)):
            r = 3 - p - q
            apq, d = A[p][q], A[q][q] - A[p][p]
            t = 2 * apq * dr.select(d >= 0, 1.0, -1.0) \
                / dr.maximum(dr.abs(d) + dr.sqrt(d * d + 4 * apq * apq), 1e-30)
            c = dr.rsqrt(1 + t * t)
            s = t * c
            arp, arq = A[r][p], A[r][q]
            A[p][p], A[q][q] = A[p][p] - t * apq, A[q][q] + t * apq
            A[p][q] = A[q][p] = mi.Float(0.0)
            A[r][p] = A[p][r] = c * arp - s * arq
            A[r][q] = A[q][r] = s * arp + c * arq
            for k in range(3):
                V[k][p], V[k][q] = c * V[k][p] - s * V[k][q], s * V[k][p] + c * V[k][q]
    return [A[i][i] for i in range(3)], V


def qef_minimum(count, point_sum, ata, atb, normal_sum):
    """The QEF minimum of each vertex's crossing planes, from its sums over
    its crossings (``mi.Float``/``mi.Vector3f``; ``ata`` a nested 3x3 list):
    the mass point plus the minimum-norm correction. Flat patches (normals
    so close that the second singular value is below the cutoff) take the
    closed form along their mean normal; the others drop the singular values
    below the cutoff."""
    mass = point_sum / dr.maximum(count, 1.0)
    rhs = mi.Vector3f(*[atb[i] - sum(ata[i][j] * mass[j] for j in range(3)) for i in range(3)])
    # Rayleigh: lambda_1 >= |sum n|^2 / k, and lambda_2 + lambda_3 <= k - |sum n|^2 / k.
    top = dr.squared_norm(normal_sum) / dr.maximum(count, 1.0)
    flat = count - top < QEF_CUTOFF ** 2 * top
    u = normal_sum / dr.sqrt(dr.maximum(top * count, 1e-30))
    uau = sum(u[i] * ata[i][j] * u[j] for i in range(3) for j in range(3))
    along = u * (dr.dot(u, rhs) / dr.maximum(uau, 1e-30))
    w, V = _eigh3(ata)
    largest = dr.maximum(dr.maximum(w[0], w[1]), w[2])
    sharp, kept = mi.Vector3f(0.0), mi.Float(0.0)
    for k in range(3):
        v = mi.Vector3f(V[0][k], V[1][k], V[2][k])
        keep = w[k] > QEF_CUTOFF ** 2 * largest
        sharp += v * (dr.dot(v, rhs) * dr.select(keep, 1.0, 0.0) / dr.maximum(w[k], 1e-30))
        kept += dr.select(keep, 1.0, 0.0)
    return mass + dr.select(flat, along, sharp), dr.select(flat, 1.0, kept)


def dual_contour(node, grid):
    """(vertices (n, 3) float64, triangles (m, 3) uint32, as Mitsuba stores
    them) of the node's surface on ``grid``."""
    cells = band_cells(node, grid)
    config = corner_configs(node, grid, cells)
    dr.eval(config)  # (else the gather below would evaluate the corners again)
    active = dr.compress((config != 0) & (config != 255))
    if len(active) == 0:
        return np.empty((0, 3)), np.empty((0, 3), dtype=np.uint32)
    cells = [dr.gather(mi.UInt32, c, active) for c in cells]
    config = dr.gather(mi.UInt32, config, active)
    dr.eval(cells, config)
    del active
    _release()
    # Active cells in the index's order, so that its rank is their position.
    index = CellIndex(grid, cells)
    rank, _ = index.rank(cells)
    n = len(config)
    cells = [_scatter_to(c, rank, n) for c in cells]
    config = _scatter_to(config, rank, n)
    dr.eval(cells, config)
    _release()
    ids = dr.arange(mi.UInt32, n)

    # One vertex per patch of each active cell, numbered cell by cell.
    count = dr.gather(mi.UInt32, _table(PATCH_COUNT, unsigned=True), config)
    first_vertex = dr.prefix_sum(count)
    n_vertices = int(dr.sum(count)[0])
    cell_of_vertex = dr.zeros(mi.UInt32, n_vertices)
    for k in range(int(PATCH_COUNT.max())):
        dr.scatter(cell_of_vertex, ids, first_vertex + k, k < count)
    # Each crossing edge is owned by the cell at its lower end (its corner 0),
    # edges numbered owner by owner, then by axis.
    owned = mi.UInt32(0)
    for a in range(3):
        owned |= ((config ^ (config >> (1 << a))) & 1) << a
    first_edge = dr.prefix_sum(dr.popcnt(owned))
    n_edges = int(dr.sum(dr.popcnt(owned))[0])
    edge_cell, edge_axis = dr.zeros(mi.UInt32, n_edges), dr.zeros(mi.UInt32, n_edges)
    for a in range(3):
        slot = first_edge + dr.popcnt(owned & ((1 << a) - 1))
        dr.scatter(edge_cell, ids, slot, ((owned >> a) & 1) == 1)
        dr.scatter(edge_axis, mi.UInt32(a), slot, ((owned >> a) & 1) == 1)
    dr.eval(cells, config, first_vertex, cell_of_vertex, owned, first_edge, edge_cell, edge_axis)

    # Exact crossing points (as fractions of their edges) and normals.
    low = [dr.gather(mi.UInt32, c, edge_cell) for c in cells]
    lower_inside = (dr.gather(mi.UInt32, config, edge_cell) & 1) == 1
    t, normal = _crossings(node, grid, low, edge_axis, lower_inside)

    x, missing = _place_vertices(node, grid, index, cells, config, first_vertex,
                                 cell_of_vertex, owned, first_edge, t, normal)
    # (Arrays are freed as soon as no stage needs them: the peak memory.)
    del cells, ids, rank, count, cell_of_vertex, owned, first_edge, t, normal
    _release()
    quads, missing_cell = _quads(index, config, first_vertex, low, edge_cell, edge_axis,
                                 lower_inside)
    del index, config, first_vertex, low, edge_cell, edge_axis, lower_inside
    _release()
    if dr.any(missing | missing_cell)[0]:
        raise RuntimeError("to_mesh(): a cell around a crossing edge fell outside the "
                           "evaluated band (is the node's Lipschitz bound right?)")
    triangles = _split_quads(node, x, quads)
    return _columns(x).astype(np.float64), triangles


def _release():
    """Hands Dr.Jit's cache of freed buffers back to the system: each stage
    makes arrays of other sizes than the last, so the cache would only add
    to the peak memory."""
    dr.flush_malloc_cache()


def _scatter_to(values, position, n):
    out = dr.zeros(type(values), n)
    dr.scatter(out, values, position)
    return out


def _place_vertices(node, grid, index, cells, config, first_vertex, cell_of_vertex, owned,
                    first_edge, t, normal):
    """Per vertex (one kernel): the sums of the QEF over its patch's crossing
    edges, gathered from their owners (no atomics: deterministic), the QEF
    minimum, kept in its cell or within CLIP_MARGIN cells of it (see there),
    projected onto the surface. Returns (positions, whether an owner was missing)."""
    cell = cell_of_vertex
    patch = mi.Int32(dr.arange(mi.UInt32, len(cell)) - dr.gather(mi.UInt32, first_vertex, cell))
    cfg = dr.gather(mi.UInt32, config, cell)
    c = [dr.gather(mi.UInt32, k, cell) for k in cells]
    patch_of_edge = _table(PATCH_OF_EDGE)
    count, point_sum, normal_sum = mi.Float(0.0), mi.Vector3f(0.0), mi.Vector3f(0.0)
    ata = [[mi.Float(0.0)] * 3 for _ in range(3)]
    atb = mi.Vector3f(0.0)
    missing = mi.Bool(False)
    for e in range(12):
        axis, lo = int(EDGE_AXIS[e]), EDGE_LO[e]
        mine = dr.gather(mi.Int32, patch_of_edge, cfg * 12 + e) == patch
        owner, present = index.rank([c[k] + int(lo[k]) for k in range(3)], mine)
        missing |= mine & ~present
        edge = dr.gather(mi.UInt32, first_edge, owner, present) \
            + dr.popcnt(dr.gather(mi.UInt32, owned, owner, present) & ((1 << axis) - 1))
        n = dr.gather(mi.Vector3f, normal, edge, present)
        # The crossing in cell units from the cell's lower corner.
        q = mi.Vector3f(*[float(lo[k]) for k in range(3)])
        q[axis] = q[axis] + dr.gather(mi.Float, t, edge, present)
        w = dr.select(present, 1.0, 0.0)
        count += w
        point_sum += w * q
        normal_sum += n
        nq = dr.dot(n, q)
        atb += n * nq
        for i in range(3):
            for j in range(3):
                ata[i][j] = ata[i][j] + n[i] * n[j]
    x, rank = qef_minimum(count, point_sum, ata, atb, normal_sum)
    def position(x):
        return grid.jit_point([mi.Float(c[k]) + x[k] for k in range(3)])
    inside, reach = dr.clip(x, 0.0, 1.0), dr.clip(x, -CLIP_MARGIN, 1 + CLIP_MARGIN)
    tolerance = _opaque(ON_SURFACE * grid.h)
    leaves = dr.all(x == reach) & (dr.abs(node.eval(position(reach))) <= tolerance) \
        & (dr.abs(node.eval(position(inside))) > tolerance)
    x = dr.select((rank == 2) | ((rank == 3) & leaves), reach, inside)
    p = project(node, position(x), grid.kernel_h())
    dr.eval(p, missing)
    return p, dr.any(missing)


def _quads(index, config, first_vertex, low, edge_cell, edge_axis, lower_inside):
    """Per crossing edge, the vertices of the four cells around it, counter-
    clockwise seen from outside (one kernel). Returns (four ``mi.UInt32``,
    whether a cell was missing)."""
    patch_of_edge = _table(PATCH_OF_EDGE)
    quad, missing = [], mi.Bool(False)
    for slot, (u, v) in enumerate(SLOT_OFFSETS):
        # The cell at (-u, -v) along the edge's (b, c) axes sees it at offsets (u, v).
        offset = _table([[-(u if k == (a + 1) % 3 else 0) - (v if k == (a + 2) % 3 else 0)
                          for k in range(3)] for a in range(3)])
        nb = [low[k] + mi.UInt32(dr.gather(mi.Int32, offset, edge_axis * 3 + k)) for k in range(3)]
        if (u, v) == (0, 0):
            r, present = edge_cell, mi.Bool(True)
        else:
            r, present = index.rank(nb)
        missing |= ~present
        local = edge_axis * 4 + RING.index((u, v))
        cfg = dr.gather(mi.UInt32, config, r, present)
        quad.append(dr.gather(mi.UInt32, first_vertex, r, present)
                    + mi.UInt32(dr.gather(mi.Int32, patch_of_edge, cfg * 12 + local, present)))
    # The slots run counter-clockwise around +axis, the outward direction
    # when the edge's lower end is inside.
    quad = [dr.select(lower_inside, quad[k], quad[3 - k]) for k in range(4)]
    dr.eval(quad, missing)
    return quad, dr.any(missing)


def _split_quads(node, x, quads):
    """Two triangles per quad, along the diagonal whose triangles lie closer
    to the surface (at their centroids): along a crease, that is the crease
    (one kernel)."""
    v = [dr.gather(mi.Point3f, x, q) for q in quads]

    def err(i, j, k):
        return dr.abs(node.eval((v[i] + v[j] + v[k]) / 3))
    use02 = dr.maximum(err(0, 1, 2), err(0, 2, 3)) <= dr.maximum(err(0, 1, 3), err(1, 2, 3))
    q = quads
    t0 = [q[0], q[1], dr.select(use02, q[2], q[3])]
    t1 = [dr.select(use02, q[0], q[1]), q[2], q[3]]
    dr.eval(t0, t1)
    del v, use02
    _release()
    # Filled column by column: no (m, 3) temporaries besides the result.
    triangles = np.empty((2 * len(q[0]), 3), dtype=np.uint32)
    for k in range(3):
        triangles[:len(q[0]), k], triangles[len(q[0]):, k] = t0[k].numpy(), t1[k].numpy()
    return triangles


# --- marching cubes ----------------------------------------------------------------


def marching_cubes(node, grid):
    """(vertices, triangles) by scikit-image's marching cubes on the dense grid."""
    try:
        from skimage.measure import marching_cubes as skimage_marching_cubes
    except ImportError:
        raise ImportError("to_mesh(method='marching_cubes') needs scikit-image: "
                          "pip install 'mi_sdf[mesh]'") from None
    nx, ny, nz = grid.shape
    values = np.empty((nx, ny, nz), dtype=np.float32)
    jk = np.stack(np.meshgrid(np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 2)
    slab = max(1, BATCH // len(jk))
    for i in range(0, nx, slab):
        ii = np.arange(i, min(i + slab, nx))
        ijk = np.concatenate([np.repeat(ii, len(jk))[:, None], np.tile(jk, (len(ii), 1))], 1)
        values[ii] = evaluate(node, grid.point(ijk)).reshape(len(ii), ny, nz)
    verts, faces, _, _ = skimage_marching_cubes(values, 0.0)
    return grid.point(verts), faces.astype(np.uint32)


# --- the mesh ----------------------------------------------------------------------


def to_mesh(node: Node, resolution: int | None = None, max_error: float | None = None,
            method: str = "dual_contouring", name: str = "sdf",
            creases: bool = True) -> mi.Mesh:
    """The node's surface as a closed, outward-oriented, indexed ``mi.Mesh``
    with vertex normals from the analytic gradient, split along creases
    (see :meth:`Node.to_mesh`)."""
    vertices, triangles, _ = contour(node, resolution, max_error, method)
    return make_mesh(node, vertices, triangles, name, creases)


def contour(node, resolution=None, max_error=None, method="dual_contouring", adaptive=True):
    """(vertices, triangles, resolution) as numpy arrays: the work of
    :func:`to_mesh`. With ``max_error``: the uniform mesh of the coarsest
    resolution that meets it (the one returned), decimated as far as the
    bound allows (:mod:`.meshing_adaptive`) unless ``adaptive`` is False."""
    if method not in METHODS:
        raise ValueError(f"to_mesh(): method must be one of {METHODS}, got {method!r}")
    if (resolution is None) == (max_error is None):
        raise ValueError("to_mesh(): give either resolution or max_error")
    bbox = bounded_box(node, "to_mesh")
    mesher = dual_contour if method == "dual_contouring" else marching_cubes
    if resolution is not None:
        resolution = check_resolution(resolution)
        return (*mesher(node, Grid(bbox, resolution)), resolution)
    if not isinstance(max_error, numbers.Real) or not max_error > 0:
        raise ValueError(f"to_mesh(): max_error must be a positive distance, got {max_error!r}")
    resolution, errors = 32, []
    while True:
        vertices, triangles = mesher(node, Grid(bbox, resolution))
        # The bound holds at the vertices too: where dual contouring places
        # one off the surface (a feature of a sampled field), faces alone
        # would not show it.
        errors.append(max(float(face_error(node, vertices, triangles).max()),
                          float(np.abs(evaluate(node, vertices)).max(initial=0.0))))
        if errors[-1] <= max_error:
            if adaptive:
                vertices, triangles = meshing_adaptive.decimate(
                    lambda p: evaluate(node, p), vertices, triangles, max_error)
            return vertices, triangles, resolution
        needed = _needed_resolution(resolution, errors, max_error)
        if needed > MAX_RESOLUTION:
            # (Refused before meshing a grid that cannot reach it: the
            # finest grids take gigabytes of memory and minutes.)
            raise ValueError(f"to_mesh(): max_error={max_error} is not reached at resolution "
                             f"{resolution} (error {errors[-1]:.3g}); about {needed:.0f} cells "
                             f"would be needed, the largest is {MAX_RESOLUTION}")
        resolution *= 2


def _needed_resolution(resolution, errors, max_error):
    """The resolution at which the face error would fall to ``max_error``,
    extrapolated from the errors of the resolutions tried so far (each
    twice the last): at the rate the last doubling showed, at most h^2
    (smooth surfaces), at least h^0.5 (features below a cell shrink slowly);
    h^2 before a second level exists. At least the next level."""
    rate = 2.0 if len(errors) < 2 else \
        min(max(np.log2(max(errors[-2], 1e-300) / max(errors[-1], 1e-300)), 0.5), 2.0)
    return max(2 * resolution, resolution * (errors[-1] / max_error) ** (1.0 / rate))


def face_error(node, vertices, triangles):
    """|f| at the centroid of every triangle."""
    return np.abs(evaluate(node, vertices[triangles].mean(axis=1)))


def make_mesh(node, vertices, triangles, name="sdf", creases=True):
    """A ``mi.Mesh`` of these arrays, its vertex normals the normalised
    analytic gradient; with ``creases``, each vertex on a crease split into
    one copy per side with the normal of its side
    (:func:`.meshing_creases.split_creases`)."""
    if len(triangles) == 0:
        raise ValueError(f"to_mesh(): the surface of {node.TYPE!r} has no triangles at this "
                         f"resolution (is the part smaller than a cell?)")
    vertices, triangles, normals = vertex_normals(node, vertices, triangles, creases)
    mesh = mi.Mesh(name, len(vertices), len(triangles), has_vertex_normals=True)
    mesh.set_id(name)  # (the constructor's name is not the id scenes and writers use)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(vertices.astype(np.float32).ravel())
    params["vertex_normals"] = mi.Float(normals.astype(np.float32).ravel())
    params["faces"] = mi.UInt32(triangles.astype(np.uint32, copy=False).ravel())
    params.update()
    return mesh


def vertex_normals(node, vertices, triangles, creases=True):
    """(vertices, triangles, unit normals): the analytic gradient at every
    vertex, or with ``creases`` the mesh split along its creases, each copy
    with its side's normal."""
    def gradient(points):
        return evaluate_grad(node, points)[1]
    if not creases:
        return vertices, triangles, meshing_creases.side_normals(gradient, vertices, 0.0)
    vertices, triangles, offsets = meshing_creases.split_creases(gradient, vertices, triangles)
    return vertices, triangles, meshing_creases.side_normals(gradient, vertices, offsets)
