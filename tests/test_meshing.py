"""Node.to_mesh: closed, outward-oriented, sharp at CSG edges and corners,
within the distance to the surface each test states per resolution, down to
grids of a few cells across; max_error picks a resolution that meets it, and
meshes too large for the grid or the memory are refused before they are made."""

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from mi_sdf.core import meshing, meshing_adaptive, meshing_creases
from mi_sdf.core.meshing_topology import is_closed_manifold, weld
from mi_sdf.apps.mesh_files import mesh_arrays


def default_part():
    """scenes/default.xml's part: (box & sphere) minus three cylinders."""
    bore = mi_sdf.infinite_cylinder(radius=0.42)
    holes = (bore | bore.rotate((1, 0, 0), 90) | bore.rotate((0, 0, 1), 90))
    return (mi_sdf.box(half_extents=(0.75,) * 3) & mi_sdf.sphere(radius=1.0)) - holes


def carved_corner():
    """A box with one corner scooped out by a sphere: volume 8 - pi/6, and
    corners where the sphere meets three of the box's edges."""
    return mi_sdf.box() - mi_sdf.sphere(radius=1.0, center=(1, 1, 1))


def arrays(mesh):
    vertices, triangles, normals = mesh_arrays(mesh)
    return vertices, triangles, normals


def signed_volume(vertices, triangles):
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    return np.einsum("ni,ni->n", a, np.cross(b, c)).sum() / 6


def cell(node, resolution):
    return meshing.Grid(node.bbox(), resolution).h


PARTS = {
    "sphere": lambda: mi_sdf.sphere(),
    "box": lambda: mi_sdf.box(),
    "carved_corner": carved_corner,
    "default_part": default_part,
    "thin_wedges": lambda: mi_sdf.box() - mi_sdf.sphere(radius=1.2),
    "smooth_blend": lambda: mi_sdf.smooth_union(mi_sdf.sphere(radius=0.6),
                                                mi_sdf.torus().translate((0.5, 0, 0)), k=0.2),
    "blobs": lambda: blobs(),
}


def blobs():
    """40 small balls, some nearly touching: features near the cell size,
    faces with four sign changes (the ambiguous case) and cells with two
    patches."""
    rng = np.random.default_rng(1)
    node = None
    for c in rng.uniform(-1, 1, (40, 3)):
        ball = mi_sdf.sphere(radius=float(rng.uniform(0.05, 0.15)), center=tuple(c))
        node = ball if node is None else node | ball
    return node


@pytest.mark.parametrize("name", sorted(PARTS))
def test_closed_and_outward(name):
    """Split along its creases, the mesh is closed by position: welded, a
    closed, outward, consistently oriented manifold."""
    node = PARTS[name]()
    vertices, triangles = weld(*arrays(node.to_mesh(resolution=24))[:2])
    directed = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    # Closed: every edge is in exactly two triangles ...
    _, count = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    assert np.all(count == 2), f"{np.sum(count != 2)} edges not shared by exactly two faces"
    # ... which run through it in opposite directions (consistent orientation).
    _, count = np.unique(directed, axis=0, return_counts=True)
    assert np.all(count == 1)
    # Every vertex is used, and no triangle repeats a vertex.
    assert len(np.unique(triangles)) == len(vertices)
    assert np.all((triangles[:, 0] != triangles[:, 1]) & (triangles[:, 1] != triangles[:, 2])
                  & (triangles[:, 2] != triangles[:, 0]))
    assert signed_volume(vertices, triangles) > 0  # outward


@pytest.mark.parametrize("node, volume, tolerance", [
    (mi_sdf.sphere(), 4 / 3 * math.pi, 0.005),
    (mi_sdf.box(half_extents=(1.0, 0.5, 0.25)), 1.0, 0.001),
    (carved_corner(), 8 - math.pi / 6, 0.005),
], ids=["sphere", "box", "carved_corner"])
def test_volume_matches_the_analytic_one(node, volume, tolerance):
    vertices, triangles, _ = arrays(node.to_mesh(resolution=32))
    assert signed_volume(vertices, triangles) == pytest.approx(volume, rel=tolerance)


@pytest.mark.parametrize("resolution", [16, 24, 32])
def test_error_targets_on_a_csg_part(resolution):
    """From 16 cells; at 12 and below the strips of sphere along the box's
    edges (0.125 wide at their middle: one cell at 12) are too narrow for
    one vertex per cell."""
    node = default_part()
    h = cell(node, resolution)
    vertices, triangles, _ = arrays(node.to_mesh(resolution=resolution))
    at_vertices = np.abs(meshing.evaluate(node, vertices)) / h
    at_faces = meshing.face_error(node, vertices, triangles) / h
    assert at_vertices.max() <= 0.05
    assert at_faces.max() <= 0.2
    assert np.quantile(at_faces, 0.999) <= 0.05
    # (Crease vertices may leave their cell.)
    assert at_faces.max() <= 0.05
    # Marching cubes at the same resolution misses the targets (the chamfers).
    pytest.importorskip("skimage")
    mc_vertices, mc_triangles, _ = arrays(node.to_mesh(resolution=resolution,
                                                       method="marching_cubes"))
    assert meshing.face_error(node, mc_vertices, mc_triangles).max() / h > 0.2


ROTATED = {
    "box": lambda: mi_sdf.box(half_extents=(1.0, 0.6, 0.4)).rotate((1, 2, 3), 37),
    "cube": lambda: mi_sdf.box().rotate((1, 1, 0), 45),
    "cube_oblique": lambda: mi_sdf.box().rotate((1, 2, 3), 37),
    "default_part": lambda: default_part().rotate((1, 2, 3), 37),
}


@pytest.mark.parametrize("name, resolution", [
    *[(name, r) for name in ("box", "cube", "cube_oblique") for r in (4, 8, 12, 16, 24, 32)],
    ("default_part", 24), ("default_part", 32),
])
def test_error_targets_off_the_grid_axes(name, resolution):
    """Rotated parts: creases and corners that cross cells at every angle,
    down to the coarsest grids. A crease vertex whose QEF minimum lies just
    outside its cell stays on the crease (clipped into the cell it fell
    onto one face: p99.9 0.10 cells at 32 cells), and so does a corner that
    pokes into a cell without a vertex (clipped: the cube at 24 cells 0.155,
    the oblique one at 12 cells 0.073, the box at 8 cells 0.063). The boxes'
    planar faces are then exact; the default part's curved ones are not,
    and below 24 cells its strips (0.125 wide) are too narrow for one
    vertex per cell."""
    node = ROTATED[name]()
    h = cell(node, resolution)
    vertices, triangles, _ = arrays(node.to_mesh(resolution=resolution))
    at_faces = meshing.face_error(node, vertices, triangles) / h
    assert np.abs(meshing.evaluate(node, vertices)).max() / h <= 0.05
    assert at_faces.max() <= 0.2
    assert np.quantile(at_faces, 0.999) <= 0.05


@pytest.mark.parametrize("resolution", [5, 6, 7, 8])
def test_coarse_grids_of_a_curved_part_keep_the_largest_face_error(resolution):
    """Below 16 cells the default part's strips are narrower than a cell and
    p99.9 is missed, but the max target holds from 5 cells: a corner vertex
    leaves its cell only for a point on the surface (else at 6 cells 0.21)."""
    node = default_part()
    vertices, triangles, _ = arrays(node.to_mesh(resolution=resolution))
    assert meshing.face_error(node, vertices, triangles).max() / cell(node, resolution) <= 0.2


def test_quads_split_along_the_crease():
    """Each quad is split along the diagonal whose triangles lie closer to
    the surface: on a rotated box p99.9 0.010 cells at 32 cells, 0.031 with
    a fixed diagonal."""
    node = mi_sdf.box(half_extents=(1.0, 0.6, 0.4)).rotate((1, 2, 3), 37)
    vertices, triangles, _ = arrays(node.to_mesh(resolution=32))
    at_faces = meshing.face_error(node, vertices, triangles) / cell(node, 32)
    assert np.quantile(at_faces, 0.999) <= 0.02


def test_rotated_box_volume():
    node = mi_sdf.box(half_extents=(1.0, 0.6, 0.4)).rotate((1, 2, 3), 37)
    vertices, triangles, _ = arrays(node.to_mesh(resolution=32))
    assert signed_volume(vertices, triangles) == pytest.approx(1.92, rel=0.0005)


def test_cell_index_ranks_cells_block_by_block():
    """Ranks 0..n-1 in the index's order (blocks of 16^3 cells in grid
    order, cells in grid order inside their block), whatever order the
    cells come in; other cells, and cells outside the grid, are absent."""
    grid = meshing.Grid(mi.ScalarBoundingBox3f([0, 0, 0], [1.0, 0.5, 2.0]), 40)
    rng = np.random.default_rng(3)
    cells = np.unique(rng.integers(0, grid.dims, (500, 3)), axis=0)
    assert len(np.unique(cells // meshing.BLOCK, axis=0)) == 6  # (dims 22, 12, 42)
    order = np.lexsort([*(cells % meshing.BLOCK).T[::-1], *(cells // meshing.BLOCK).T[::-1]])
    chosen = [mi.UInt32(cells[:, a].astype(np.uint32)) for a in range(3)]
    index = meshing.CellIndex(grid, [dr.reverse(c) for c in chosen])  # any order in
    rank, present = index.rank(chosen)
    assert np.array_equal(rank.numpy(), np.argsort(order)) and np.all(present.numpy())
    others = np.array([c for c in rng.integers(0, grid.dims, (300, 3))
                       if not (cells == c).all(axis=1).any()]
                      + [grid.dims - 1, [int(grid.dims[0]), 0, 0], [2**32 - 1, 0, 0]])
    _, present = index.rank([mi.UInt32(others[:, a].astype(np.uint32)) for a in range(3)])
    assert not np.any(present.numpy())


def test_cell_index_memory_follows_the_cells_not_the_grid():
    """On a 2048-cell grid, a bitmap only for the blocks that hold a cell
    (a flat bitmap of the grid would be 2.2 GB)."""
    grid = meshing.Grid(mi.ScalarBoundingBox3f([0, 0, 0], [1, 1, 1]), 2048)
    cells = np.array([[0, 0, 0], [5, 9, 15], [16, 0, 0], [2049, 2049, 2049], [1000, 17, 300]])
    index = meshing.CellIndex(grid, [mi.UInt32(cells[:, a].astype(np.uint32)) for a in range(3)])
    assert len(index.words) == 4 * meshing.WORDS_PER_BLOCK  # the first two share a block
    assert len(index.used) == (-(-2050 // meshing.BLOCK)) ** 3
    rank, present = index.rank([mi.UInt32(cells[:, a].astype(np.uint32)) for a in range(3)])
    # Blocks (0, 0, 0) twice, (1, 0, 0), (128, 128, 128), (62, 1, 18).
    assert np.all(present.numpy()) and list(rank.numpy()) == [0, 1, 2, 4, 3]
    # Unused blocks are absent, also where the next used block has that bit.
    absent = np.array([[0, 0, 16], [16, 0, 16], [2047, 2047, 2047]])
    _, present = index.rank([mi.UInt32(absent[:, a].astype(np.uint32)) for a in range(3)])
    assert not np.any(present.numpy())


def test_qef_vertex_lands_on_a_rotated_corner():
    """Three orthogonal planes in a general orientation meet at one point:
    rank 3 and the vertex there (the eigen-solver must rotate)."""
    rotation = np.linalg.qr(np.random.default_rng(5).normal(size=(3, 3)))[0]
    corner = np.array([0.3, 0.6, 0.45])
    points, normals = [], []
    for axis in range(3):  # 1, 2, 3 crossings: A^T A is not diagonal in any axes but these
        for offset in (0.2, 0.5, 0.7)[:axis + 1]:
            tangent = rotation[:, (axis + 1) % 3] * offset + rotation[:, (axis + 2) % 3] * 0.3
            points.append(corner + tangent)
            normals.append(rotation[:, axis])
    x, rank = qef(np.array(points), np.array(normals))
    assert rank == 3
    assert np.allclose(x, corner, atol=1e-5)


def test_corners_are_sharp():
    """The vertices nearest the true corners sit on them: the box's own
    corner, and the points where the sphere meets the box's edges."""
    node, resolution = carved_corner(), 24
    h = cell(node, resolution)
    vertices, _, _ = arrays(node.to_mesh(resolution=resolution))
    for corner in [(-1, -1, -1), (1, -1, -1), (1, 1, 0), (1, 0, 1), (0, 1, 1)]:
        nearest = np.linalg.norm(vertices - np.array(corner), axis=1).min()
        assert nearest <= 0.05 * h, (corner, nearest / h)


def test_marching_cubes_is_closed_and_outward():
    pytest.importorskip("skimage")
    node = mi_sdf.sphere()
    vertices, triangles, _ = arrays(node.to_mesh(resolution=24, method="marching_cubes"))
    _, count = np.unique(np.sort(np.concatenate(
        [triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1),
        axis=0, return_counts=True)
    assert np.all(count == 2)
    assert signed_volume(vertices, triangles) == pytest.approx(4 / 3 * math.pi, rel=0.02)


def test_vertex_normals_are_the_analytic_gradient():
    """Without the crease split, and on a smooth surface with it."""
    node = carved_corner().scale((1.0, 2.0, 0.5))  # a bound: |gradient| != 1
    ball = mi_sdf.sphere().scale((1.0, 2.0, 0.5))
    for part, creases in [(node, False), (ball, True)]:
        vertices, _, normals = arrays(part.to_mesh(resolution=16, creases=creases))
        _, g = meshing.evaluate_grad(part, vertices)
        g /= np.linalg.norm(g, axis=1, keepdims=True)
        assert np.allclose(normals, g, atol=1e-5)
        assert np.allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)


def face_normals(vertices, triangles):
    n = np.cross(vertices[triangles[:, 1]] - vertices[triangles[:, 0]],
                 vertices[triangles[:, 2]] - vertices[triangles[:, 0]])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


@pytest.mark.parametrize("name, resolution", [("box", 12), ("cube", 8), ("cube_oblique", 12),
                                              ("box", 32)])
def test_normals_on_each_side_of_a_box_edge_are_its_faces_normals(name, resolution):
    """Every corner of a face lying in one of a box's faces carries that
    face's normal, on creases along the grid axes and across them: the
    vertices on an edge are split, one copy per side (one normal per vertex
    gives a quarter of those corners the other side's normal)."""
    node = ROTATED[name]()
    vertices, triangles, normals = arrays(node.to_mesh(resolution=resolution))
    n = face_normals(vertices, triangles)
    _, g = meshing.evaluate_grad(node, vertices[triangles].mean(axis=1))
    flat = np.einsum("ij,ij->i", n, g / np.linalg.norm(g, axis=1, keepdims=True)) > 0.99999
    assert flat.mean() > 0.9
    corner = np.einsum("fkj,fj->fk", normals[triangles[flat]], n[flat])
    assert corner.min() > 0.9999
    assert len(vertices) > len(weld(vertices, triangles)[0])  # (split)


@pytest.mark.parametrize("name", ["sphere", "smooth_blend"])
@pytest.mark.parametrize("resolution", [12, 24])
def test_smooth_surfaces_are_not_split(name, resolution):
    node = PARTS[name]()
    vertices, triangles, _ = meshing.contour(node, resolution=resolution)
    mesh = node.to_mesh(resolution=resolution)
    assert mesh.vertex_count() == len(vertices) and mesh.face_count() == len(triangles)


def test_crease_split_meshes_weld_back_to_the_contour():
    """Split copies sit where their vertex was: welded by position, the
    faces of the dual contouring (the faces' vertices, face by face)."""
    node = default_part()
    vertices, triangles, _ = meshing.contour(node, resolution=16)
    split_v, split_t, normals = arrays(node.to_mesh(resolution=16))
    assert len(split_v) > len(vertices)
    assert np.array_equal(split_v[split_t], vertices[triangles])
    # Each copy's normal is its side's: within a few degrees of the gradient
    # at the centroid of every face it belongs to that lies on one side
    # (its corners' sided gradients agree), where one normal per vertex is
    # 90 degrees off at the bores' rims.
    side = meshing_creases.corner_gradients(lambda p: meshing.evaluate_grad(node, p)[1],
                                            split_v, split_t).reshape(-1, 3, 3)
    one_side = np.einsum("fki,fli->fkl", side, side).min(axis=(1, 2)) > 0.95
    whole_v, whole_t, whole_n = arrays(node.to_mesh(resolution=16, creases=False))
    assert np.array_equal(whole_v[whole_t], split_v[split_t])
    for n, t, split in [(normals, split_t, True), (whole_n, whole_t, False)]:
        cos = np.einsum("fki,fki->fk", n[t][one_side], side[one_side])
        assert (cos.min() > np.cos(np.radians(20))) == split


def test_qef_vertex_lands_on_a_sharp_crease():
    """Two planes whose normals are 146 degrees apart (a cylinder cutting a
    box face at a shallow angle): the singular values are 1.35 and 0.41,
    both kept (the cutoff is Ju et al.'s 0.1 of singular values, not of
    their squares), so the vertex is on the crease line (x = z = 0)."""
    n1 = np.array([-1.0, 0.0, 0.0])
    n2 = np.array([np.cos(np.radians(146)), 0.0, np.sin(np.radians(146))])
    points = np.array([[0, 0.1, 0.0], [0, 0.9, 0.0], [0, 0.5, 0.0],
                       [0, 0.2, 0.0], [0, 0.7, 0.0], [0, 0.4, 0.0]])
    points[3:] += 0.3 * np.cross(n2, [0, 1, 0])  # on plane 2, off the crease
    normals = np.array([n1] * 3 + [n2] * 3)
    x, rank = qef(points, normals)
    assert rank == 2
    assert np.allclose(x[[0, 2]], 0.0, atol=1e-6)


def qef(points, normals):
    """meshing.qef_minimum of one vertex with these crossing planes: (x, rank)."""
    f = lambda v: mi.Float(float(v))  # noqa: E731
    vec = lambda v: mi.Vector3f(*[f(c) for c in v])  # noqa: E731
    ata = [[f(normals[:, i] @ normals[:, j]) for j in range(3)] for i in range(3)]
    nq = np.einsum("ni,ni->n", normals, points)
    x, rank = meshing.qef_minimum(f(len(points)), vec(points.sum(0)), ata,
                                  vec(normals.T @ nq), vec(normals.sum(0)))
    return np.array([x[i][0] for i in range(3)]), rank[0]


def test_an_unreachable_max_error_is_refused_before_meshing_huge_grids(monkeypatch):
    """1e-9 of a unit sphere would need millions of cells: refused after the
    first levels, not by meshing at every resolution up to 4096."""
    sizes = []
    real = meshing.dual_contour

    def counting(node, grid):
        sizes.append(grid)
        return real(node, grid)

    monkeypatch.setattr(meshing, "dual_contour", counting)
    # (A smaller largest resolution keeps a broken prediction cheap to catch.)
    monkeypatch.setattr(meshing, "MAX_RESOLUTION", 256)
    with pytest.raises(ValueError, match=r"max_error=1e-09 is not reached at resolution 32 "
                                         r".*cells would be needed, the largest is 256"):
        mi_sdf.sphere().to_mesh(max_error=1e-9)
    assert len(sizes) == 1


def test_max_error_picks_a_resolution_that_meets_it():
    node = mi_sdf.sphere()
    vertices, triangles, resolution = meshing.contour(node, max_error=2e-4)
    assert meshing.face_error(node, vertices, triangles).max() <= 2e-4
    coarser = meshing.contour(node, resolution=resolution // 2)
    assert meshing.face_error(node, *coarser[:2]).max() > 2e-4  # the smallest that does


def test_mesh_is_a_mitsuba_shape_that_renders():
    mesh = mi_sdf.sphere().to_mesh(resolution=16, name="ball")
    assert mesh.id() == "ball" and mesh.class_name() == "Mesh"
    scene = mi.load_dict({"type": "scene", "ball": mesh,
                          "sensor": {"type": "perspective", "film": {
                              "type": "hdrfilm", "width": 8, "height": 8},
                              "to_world": mi.ScalarTransform4f().look_at(
                                  origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])}})
    hit = scene.ray_intersect(mi.Ray3f(mi.Point3f(0, 0, 4), mi.Vector3f(0, 0, -1)))
    assert bool(hit.is_valid()[0]) and float(hit.t[0]) == pytest.approx(3.0, abs=1e-2)


@pytest.mark.parametrize("value, words", [
    (3, "between 4 and 4096"), (4097, "between 4 and 4096"), (2.5, "integer"),
    (True, "integer"), ("32", "integer"),
])
def test_bad_resolution_is_refused(value, words):
    with pytest.raises(ValueError, match="resolution") as e:
        mi_sdf.sphere().to_mesh(resolution=value)
    assert words in str(e.value)


@pytest.mark.parametrize("node", [mi_sdf.plane(), -mi_sdf.sphere()], ids=["plane", "complement"])
def test_unbounded_tree_is_refused(node):
    with pytest.raises(ValueError, match="unbounded"):
        node.to_mesh(resolution=16)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="max_error"):
        mi_sdf.sphere().to_mesh(max_error=0.0)
    with pytest.raises(ValueError, match="either resolution or max_error"):
        mi_sdf.sphere().to_mesh(resolution=16, max_error=0.01)
    with pytest.raises(ValueError, match="method"):
        mi_sdf.sphere().to_mesh(resolution=16, method="voxels")


def test_a_mesh_too_large_for_the_memory_is_refused_before_it_is_made(monkeypatch):
    """The band's coarse blocks predict the triangles (within 1.5x of the
    count on the default part), and a mesh that would not fit in the
    memory available is refused there, with one clear line."""
    predicted = []
    check = meshing.check_memory
    monkeypatch.setattr(meshing, "check_memory",
                        lambda grid, cells: predicted.append(2 * cells) or check(grid, cells))
    _, triangles, _ = meshing.contour(default_part(), resolution=128)
    assert len(predicted) == 1 and 1.0 <= predicted[0] / len(triangles) <= 1.5
    monkeypatch.setattr(meshing, "BYTES_PER_TRIANGLE", 10 ** 12)
    with pytest.raises(ValueError, match=r"at resolution 128 the mesh would have about 0.3 "
                                         r"million triangles and need about .* GB, more than"):
        meshing.contour(default_part(), resolution=128)


def test_the_memory_available_is_what_the_container_leaves(monkeypatch):
    """Inside a cgroup (a container, a Slurm job) the limit it leaves counts,
    not the machine's MemAvailable, which ignores it."""
    files = {"/proc/meminfo": "MemTotal: 64000000 kB\nMemAvailable: 32000000 kB",
             "/sys/fs/cgroup/memory.max": "8000000000",
             "/sys/fs/cgroup/memory.current": "3000000000"}
    monkeypatch.setattr(meshing, "_read_text", files.get)
    assert meshing._available_memory() == 5_000_000_000
    files["/sys/fs/cgroup/memory.max"] = "max"  # (no limit)
    assert meshing._available_memory() == 32_000_000 * 1024
    del files["/proc/meminfo"]
    assert meshing._available_memory() is None


# --- adaptive meshes (max_error) -------------------------------------------------------


def check_bound(node, vertices, triangles, max_error):
    """|f| at every vertex and face centre within the bound, and the mesh a
    closed, consistently oriented, outward manifold."""
    at = np.concatenate([vertices, vertices[triangles].mean(axis=1)])
    assert np.abs(meshing.evaluate(node, at)).max() <= max_error
    assert is_closed_manifold(triangles, len(vertices))
    assert signed_volume(vertices, triangles) > 0


@pytest.mark.parametrize("name, max_error, share", [
    ("default_part", 5e-4, 0.25), ("smooth_blend", 1e-3, 0.25), ("carved_corner", 1e-3, 0.05),
])
def test_max_error_meets_the_bound_in_a_fraction_of_the_uniform_triangles(name, max_error,
                                                                          share):
    """Decimated as far as the checked bound allows: flat faces take few
    triangles, bent ones more."""
    node = PARTS[name]()
    vertices, triangles, resolution = meshing.contour(node, max_error=max_error)
    check_bound(node, vertices, triangles, max_error)
    uniform = meshing.contour(node, max_error=max_error, adaptive=False)
    assert uniform[2] == resolution
    assert len(triangles) <= share * len(uniform[1])


@pytest.mark.parametrize("resolution", [6, 8, 12])
def test_max_error_keeps_features_narrower_than_a_cell(resolution):
    """The targets of the uniform meshes (p99.9 0.05 cells) as a bound, at
    resolutions where the default part's strips of sphere are narrower than
    a cell (which one vertex per cell misses), met in fewer triangles than
    the uniform mesh that meets them."""
    node = default_part()
    max_error = 0.05 * cell(node, resolution)
    vertices, triangles, _ = meshing.contour(node, max_error=max_error)
    check_bound(node, vertices, triangles, max_error)
    assert len(triangles) < len(meshing.contour(node, max_error=max_error, adaptive=False)[1])
    mesh = node.to_mesh(max_error=max_error)  # (split along its creases, closed by position)
    welded_v, welded_t = weld(*arrays(mesh)[:2])
    assert is_closed_manifold(welded_t, len(welded_v)) and len(welded_t) == len(triangles)


def test_a_decimation_that_fails_the_check_falls_back_to_the_uniform_mesh(monkeypatch):
    """Every candidate is checked: a decimator that breaks the mesh (here a
    face dropped: not closed) leaves the uniform mesh."""
    fast_simplification = pytest.importorskip("fast_simplification")
    real = fast_simplification.simplify
    monkeypatch.setattr(fast_simplification, "simplify",
                        lambda *a, **k: (lambda v, t: (v, t[1:]))(*real(*a, **k)))
    node = mi_sdf.sphere()
    vertices, triangles, _ = meshing.contour(node, max_error=1e-3)
    uniform_v, uniform_t, _ = meshing.contour(node, max_error=1e-3, adaptive=False)
    assert np.array_equal(triangles, uniform_t) and np.array_equal(vertices, uniform_v)


def test_the_check_refuses_open_inward_and_distant_meshes():
    node = mi_sdf.sphere()
    vertices, triangles, _ = meshing.contour(node, resolution=12)
    ok = lambda v, t: meshing_adaptive.acceptable(  # noqa: E731
        lambda p: meshing.evaluate(node, p), v, t, 0.05)
    assert ok(vertices, triangles)
    assert not ok(vertices, triangles[1:])  # open
    assert not ok(vertices, triangles[:, ::-1])  # inward
    assert not ok(vertices * 1.06, triangles)  # off the surface


@pytest.mark.slow
@pytest.mark.parametrize("name", ["default_part", "smooth_blend"])
def test_max_error_2e4_takes_at_most_a_quarter_of_the_uniform_triangles(name):
    node = PARTS[name]()
    vertices, triangles, _ = meshing.contour(node, max_error=2e-4)
    check_bound(node, vertices, triangles, 2e-4)
    uniform = meshing.contour(node, max_error=2e-4, adaptive=False)[1]
    assert len(triangles) <= 0.25 * len(uniform)
