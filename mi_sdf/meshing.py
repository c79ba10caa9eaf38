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
the node's Lipschitz bound) cannot contain surface, so it is dropped. Each
evaluating stage (band test, corner patterns, crossing points with their
normals, projection, quad split) is one Dr.Jit kernel per batch of BATCH
points, which computes the grid points from integer coordinates itself; the
combinatorics are numpy on int32 indices: cells are put in grid order, so
each crossing edge is owned by the cell at its lower corner and its other
three occurrences find it by binary search (no sort of all occurrences), and
vertices are placed a slab of SLAB cells at a time (bounded memory).

``method="marching_cubes"`` meshes a dense grid with scikit-image instead (the
reference the comparison in the README measures against).
"""

import numbers

import drjit as dr
import mitsuba as mi
import numpy as np

from .tracing import bounded_box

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
#: Cells whose vertices are placed at once (bounds the QEF's arrays).
SLAB = 1 << 18
BISECTIONS = 8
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
#: Where the cell sits among the four cells around its edge, counter-clockwise
#: seen from the edge's +axis: (0,0) -> (1,0) -> (1,1) -> (0,1) in the
#: edge's offsets (u, v) along (b, c) are the cells at (-u, -v), so the cell
#: with offset (u, v) takes slot [(1,1), (0,1), (0,0), (1,0)].index((u, v)).
EDGE_SLOT = np.array([[(1, 1), (0, 1), (0, 0), (1, 0)].index(
    (lo[(a + 1) % 3], lo[(a + 2) % 3])) for a, lo in EDGES])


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
    if isinstance(resolution, bool) or not isinstance(resolution, numbers.Integral):
        raise ValueError(f"to_mesh(): {name} must be an integer number of cells, "
                         f"got {resolution!r}")
    if not MIN_RESOLUTION <= resolution <= MAX_RESOLUTION:
        raise ValueError(f"to_mesh(): {name} must be between {MIN_RESOLUTION} and "
                         f"{MAX_RESOLUTION} cells, got {resolution}")
    return int(resolution)


# --- field evaluation --------------------------------------------------------------


def _points(xyz):
    xyz = np.asarray(xyz, dtype=np.float32)
    return mi.Point3f(xyz[:, 0], xyz[:, 1], xyz[:, 2])


def _opaque(value):
    """A per-call constant as a kernel parameter, not a literal: kernels
    then compile once for every grid instead of once per resolution."""
    return dr.opaque(mi.Float, float(value))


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
        f[s:s + BATCH], g[s:s + BATCH] = np.array(value), np.array(grad).T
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

    def point(self, ijk):
        return self.origin + np.asarray(ijk, dtype=np.float64) * self.h

    def point_id(self, ijk):
        ijk = np.asarray(ijk, dtype=np.int64)
        ny, nz = self.shape[1], self.shape[2]
        return (ijk[..., 0] * ny + ijk[..., 1]) * nz + ijk[..., 2]

    def jit_point(self, ijk):
        """Grid points at the coordinates ``ijk`` (three numpy arrays or
        Dr.Jit arrays, in cells; fractions allowed) as an ``mi.Point3f``,
        computed in the kernel: the same coordinates give the same point in
        every stage, and no (n, 3) float64 array is made."""
        return mi.Point3f(*[_opaque(self.origin[a]) + mi.Float(ijk[a]) * _opaque(self.h)
                            for a in range(3)])

    def point_ijk(self, pid):
        ny, nz = self.shape[1], self.shape[2]
        return np.stack([pid // (ny * nz), (pid // nz) % ny, pid % nz], axis=-1)


def band_cells(node, grid):
    """(n, 3) integer coordinates of every cell that can contain surface:
    blocks refined coarse to fine, dropping those whose centre is farther
    than L * half-diagonal from it (Lipschitz: |f(c)| <= L |c - s| for any
    surface point s)."""
    size = 1
    while grid.dims.max() > 16 * size:
        size *= 2
    blocks = np.stack(np.meshgrid(*[np.arange(-(-d // size), dtype=np.int32)
                                    for d in grid.dims], indexing="ij"), axis=-1).reshape(-1, 3)
    # Slack for float32 evaluation and for the exact-distance rounding.
    slack = 1e-5 * grid.h * grid.dims.max()
    while True:
        reach = node.lipschitz * np.sqrt(3.0) / 2 * size * grid.h * (1 + 1e-4) + slack
        keep = np.empty(len(blocks), dtype=bool)
        for s in range(0, len(blocks), BATCH):
            b = blocks[s:s + BATCH]
            centre = grid.jit_point([(mi.Float(np.ascontiguousarray(b[:, a])) + 0.5)
                                     * _opaque(size) for a in range(3)])
            keep[s:s + BATCH] = (dr.abs(node.eval(centre)) <= _opaque(reach)).numpy()
        blocks = blocks[keep]
        if size == 1:
            return blocks
        size //= 2
        blocks = (blocks[:, None, :] * 2 + CORNERS[None].astype(np.int32)).reshape(-1, 3)
        blocks = blocks[np.all(blocks * size < grid.dims, axis=1)]


# --- dual contouring ---------------------------------------------------------------


def _crossings(node, grid, low, axis, lower_inside):
    """Points where f changes sign on the grid edges from the points ``low``
    ((n, 3) grid coordinates) one cell along ``axis`` (``lower_inside``:
    f < 0 at the lower end), and the unit normals there: bisection, then a
    linear step inside the last bracket; one kernel per batch."""
    p, n = np.empty((len(low), 3)), np.empty((len(low), 3))
    for s in range(0, len(low), BATCH):
        a = grid.jit_point([np.ascontiguousarray(low[s:s + BATCH, k]) for k in range(3)])
        ax = mi.UInt32(axis[s:s + BATCH].astype(np.uint32))
        d = mi.Vector3f(*[dr.select(ax == k, _opaque(grid.h), 0.0) for k in range(3)])
        inside = mi.Bool(lower_inside[s:s + BATCH])
        t_lo, t_hi = mi.Float(0.0), mi.Float(1.0)
        for _ in range(BISECTIONS):
            t = (t_lo + t_hi) / 2
            same = (node.eval(a + t * d) < 0) == inside
            t_lo, t_hi = dr.select(same, t, t_lo), dr.select(same, t_hi, t)
        f_lo, f_hi = node.eval(a + t_lo * d), node.eval(a + t_hi * d)
        # f_lo and f_hi have opposite signs (or f_hi is 0): interpolate.
        t = dr.clip(f_lo / dr.select(f_lo - f_hi == 0, 1.0, f_lo - f_hi), 0.0, 1.0)
        x = a + (t_lo + t * (t_hi - t_lo)) * d
        g = node.eval_grad(x)[1]
        g = g / dr.maximum(dr.norm(g), 1e-30)
        dr.eval(x, g)  # one kernel for both
        p[s:s + BATCH], n[s:s + BATCH] = x.numpy().T, g.numpy().T
    return p, n


def _project(node, x, h):
    """Newton steps onto f = 0 along the gradient, each at most one cell;
    one kernel per batch."""
    out = np.empty_like(x)
    for s in range(0, len(x), BATCH):
        p = _points(x[s:s + BATCH])
        for _ in range(PROJECTIONS):
            f, g = node.eval_grad(p)
            g2 = dr.squared_norm(g)
            step = dr.select(g2 > 0, f / dr.select(g2 > 0, g2, 1.0), 0.0) * g
            p = p - step * dr.minimum(1.0, _opaque(h) / dr.maximum(dr.norm(step), 1e-30))
        out[s:s + BATCH] = p.numpy().T
    return out


def corner_configs(node, grid, cells):
    """Per cell, the 8-bit pattern of its corners inside the solid (bit k:
    corner k has f < 0): the 8 corners of each cell evaluated in one kernel
    per batch (no array of all corners to sort the shared ones out of)."""
    config = np.empty(len(cells), dtype=np.uint8)
    for s in range(0, len(cells), BATCH):
        c = [mi.Int32(np.ascontiguousarray(cells[s:s + BATCH, a])) for a in range(3)]
        bits = mi.UInt32(0)
        for k, corner in enumerate(CORNERS):
            f = node.eval(grid.jit_point([c[a] + int(corner[a]) for a in range(3)]))
            bits |= dr.select(f < 0, mi.UInt32(1 << k), mi.UInt32(0))
        config[s:s + BATCH] = bits.numpy()
    return config


def dual_contour(node, grid):
    """(vertices (n, 3), triangles (m, 3)) of the node's surface on ``grid``."""
    cells = band_cells(node, grid)
    config = corner_configs(node, grid, cells)
    active = (config > 0) & (config < 255)
    cells, config = cells[active], config[active]
    del active
    # Cells in grid order: the edges each cell owns (those at its corner 0)
    # then come out sorted by id, and every occurrence finds its edge by
    # binary search (no sort of all occurrences).
    cell_pid = grid.point_id(cells)
    order = np.argsort(cell_pid, kind="stable")
    cells, config, cell_pid = cells[order], config[order], cell_pid[order]
    del order

    # One vertex per patch of each active cell, numbered cell by cell.
    count = PATCH_COUNT[config]
    first_vertex = np.concatenate([[0], np.cumsum(count)]).astype(np.int32)
    n_vertices = int(first_vertex[-1])
    patch = PATCH_OF_EDGE[config]  # (cells, 12)
    cell_i, local = np.nonzero(patch >= 0)
    cell_i, local = cell_i.astype(np.int32), local.astype(np.int8)
    vertex = (first_vertex[cell_i] + patch[cell_i, local]).astype(np.intp)  # bincount's type
    del patch

    # Crossing edges (each seen from its 4 cells): id = 3 * lower point id + axis.
    edge_offset = grid.point_id(EDGE_LO) * 3 + EDGE_AXIS
    edge_id = cell_pid[cell_i] * 3 + edge_offset[local]
    del cell_pid
    slot = EDGE_SLOT[local]
    owns = slot == 2  # the cell at offset (0, 0) from the edge: its lower end is corner 0
    edge_ids = edge_id[owns]
    edge_of = np.minimum(np.searchsorted(edge_ids, edge_id),
                         max(len(edge_ids) - 1, 0)).astype(np.int32)
    quads = np.full((len(edge_ids), 4), -1, dtype=np.int32)
    # The band test guarantees all four cells; float slack guards it.
    if len(edge_ids) < len(edge_id) / 4 or np.any(edge_ids[edge_of] != edge_id) or \
            not _scatter_complete(quads, edge_of, slot, vertex):
        raise RuntimeError("to_mesh(): a cell around a crossing edge fell outside the "
                           "evaluated band (is the node's Lipschitz bound right?)")
    del edge_id, slot
    # Is the edge's lower end inside? Bit 0 of its owner's pattern.
    lower_inside = (config[cell_i[owns]] & 1) == 1
    del owns

    # Exact crossing points and normals on the unique edges.
    p, n = _crossings(node, grid, grid.point_ijk(edge_ids // 3), edge_ids % 3, lower_inside)

    # Vertices placed a slab of cells at a time (the QEF sums of one slab
    # at once): occurrences are in cell order, so a run of cells owns a run
    # of occurrences and of vertices.
    x = np.empty((n_vertices, 3))
    for c0 in range(0, len(cells), SLAB):
        c1 = min(c0 + SLAB, len(cells))
        k0, k1 = np.searchsorted(cell_i, [c0, c1])
        v0, v1 = first_vertex[c0], first_vertex[c1]
        # The slab's edges, one row per occurrence (so products are per slab).
        e = edge_of[k0:k1]
        xs = _place_vertices(p[e], n[e], None, vertex[k0:k1] - v0, v1 - v0)
        cell_lo = grid.point(np.repeat(cells[c0:c1], count[c0:c1], axis=0))
        x[v0:v1] = np.clip(xs, cell_lo, cell_lo + grid.h)
    del p, n, edge_of, vertex, cell_i, local  # (a slab's arrays may not exist: no cells)
    x = _project(node, x, grid.h)

    # Outward orientation: the slots run counter-clockwise around +axis, the
    # outward direction when the edge's lower end is inside.
    quads = np.where(lower_inside[:, None], quads, quads[:, ::-1])
    return x, _split_quads(node, x, quads)


def _scatter_complete(quads, edge_of, slot, vertex):
    """quads[edge_of, slot] = vertex; whether every slot got a vertex."""
    quads[edge_of, slot] = vertex
    return not np.any(quads < 0)


def _place_vertices(p, n, edge_of, vertex, n_vertices):
    """QEF minimum of each vertex's crossing planes (crossing points ``p``
    and unit normals ``n`` of the edges; occurrence k joins edge
    ``edge_of[k]`` to vertex ``vertex[k]``; None: row k is occurrence k). Flat patches (normals so close
    that the second singular value is below the cutoff) take the closed form
    along their mean normal; only the others are decomposed."""
    def total(per_edge):
        weights = per_edge if edge_of is None else per_edge[edge_of]
        return np.bincount(vertex, weights=weights, minlength=n_vertices)

    count = np.bincount(vertex, minlength=n_vertices).astype(np.float64)
    mass = np.stack([total(p[:, i]) for i in range(3)], axis=1) / count[:, None]
    d = np.einsum("ni,ni->n", n, p)
    ata = np.empty((n_vertices, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            ata[:, i, j] = ata[:, j, i] = total(n[:, i] * n[:, j])
    atb = np.stack([total(n[:, i] * d) for i in range(3)], axis=1)
    rhs = atb - np.einsum("nij,nj->ni", ata, mass)
    # Rayleigh: lambda_1 >= |sum n|^2 / k, and lambda_2 + lambda_3 <= k - |sum n|^2 / k.
    nsum = np.stack([total(n[:, i]) for i in range(3)], axis=1)
    top = np.einsum("ni,ni->n", nsum, nsum) / count
    flat = count - top < QEF_CUTOFF ** 2 * top
    u = nsum[flat] / np.sqrt(np.maximum(top[flat] * count[flat], 1e-300))[:, None]
    x = mass
    x[flat] += u * (np.einsum("ni,ni->n", u, rhs[flat])
                    / np.maximum(np.einsum("ni,nij,nj->n", u, ata[flat], u), 1e-300))[:, None]
    sharp = ~flat
    x[sharp] += _solve_qef(ata[sharp], rhs[sharp])
    return x


def _solve_qef(ata, rhs):
    """Per vertex: the minimum-norm y with A^T A y = rhs, singular values
    below the cutoff dropped."""
    w, q = np.linalg.eigh(ata)
    keep = w > QEF_CUTOFF ** 2 * w[:, -1:]
    inv = np.where(keep, 1.0 / np.where(keep, w, 1.0), 0.0)
    return np.einsum("nij,nj,nj->ni", q, inv, np.einsum("nji,nj->ni", q, rhs))


def _split_quads(node, x, quads):
    """Two triangles per quad, along the diagonal whose triangles lie closer
    to the surface (at their centroids): along a crease, that is the crease.
    The centroids are gathered in the kernel, one per batch."""
    xs = mi.Point3f(*[mi.Float(np.ascontiguousarray(x[:, a])) for a in range(3)])
    use02 = np.empty(len(quads), dtype=bool)
    for s in range(0, len(quads), BATCH):
        v = [dr.gather(mi.Point3f, xs, mi.UInt32(quads[s:s + BATCH, k].astype(np.uint32)))
             for k in range(4)]

        def err(i, j, k):
            return dr.abs(node.eval((v[i] + v[j] + v[k]) / 3))
        use02[s:s + BATCH] = (dr.maximum(err(0, 1, 2), err(0, 2, 3))
                              <= dr.maximum(err(0, 1, 3), err(1, 2, 3))).numpy()
    q = quads
    t0 = np.where(use02[:, None], q[:, [0, 1, 2]], q[:, [0, 1, 3]])
    t1 = np.where(use02[:, None], q[:, [0, 2, 3]], q[:, [1, 2, 3]])
    return np.concatenate([t0, t1])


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
    return grid.point(verts), faces.astype(np.int64)


# --- the mesh ----------------------------------------------------------------------


def to_mesh(node, resolution=None, max_error=None, method="dual_contouring", name="sdf"):
    """The node's surface as a closed, outward-oriented, indexed ``mi.Mesh``
    with vertex normals from the analytic gradient (see :meth:`Node.to_mesh`)."""
    vertices, triangles, _ = contour(node, resolution, max_error, method)
    return make_mesh(node, vertices, triangles, name)


def contour(node, resolution=None, max_error=None, method="dual_contouring"):
    """(vertices, triangles, resolution) as numpy arrays: the work of
    :func:`to_mesh`."""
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
        errors.append(float(face_error(node, vertices, triangles).max()))
        if errors[-1] <= max_error:
            return vertices, triangles, resolution
        needed = _needed_resolution(resolution, errors, max_error)
        if needed > MAX_RESOLUTION:
            # (Refused before meshing a grid that cannot reach it: at 4096
            # cells the mesher would need tens of GB.)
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


def make_mesh(node, vertices, triangles, name="sdf"):
    """A ``mi.Mesh`` of these arrays, its vertex normals the normalised
    analytic gradient."""
    if len(triangles) == 0:
        raise ValueError(f"to_mesh(): the surface of {node.TYPE!r} has no triangles at this "
                         f"resolution (is the part smaller than a cell?)")
    _, g = evaluate_grad(node, vertices)
    length = np.linalg.norm(g, axis=1, keepdims=True)
    normals = np.where(length > 0, g / np.maximum(length, 1e-300), [0.0, 0.0, 1.0])
    mesh = mi.Mesh(name, len(vertices), len(triangles), has_vertex_normals=True)
    mesh.set_id(name)  # (the constructor's name is not the id scenes and writers use)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(vertices.astype(np.float32).ravel())
    params["vertex_normals"] = mi.Float(normals.astype(np.float32).ravel())
    params["faces"] = mi.UInt32(triangles.astype(np.uint32).ravel())
    params.update()
    return mesh
