"""A triangle mesh's signed distance, sampled on the grid of a grid leaf.

The mesh comes from a file (PLY, OBJ or STL, read by trimesh) or a
``mi.Mesh``; it is checked before anything is sampled (triangles present,
vertices finite, closed, consistently oriented, outward), each problem one
line naming the mesh. The distances and their sign come from libigl
(``igl.AABB`` for the nearest point, ``igl.fast_winding_number`` for the
inside test): the generalised winding number is 1 inside a closed, outward
mesh and 0 outside, and degrades gracefully where the mesh has holes (about
1/2 across a hole), so a point counts as inside where it exceeds 1/2.
Both are widely used, tested implementations; the nearest-point query is
exact, the winding number's far field a controlled approximation that only
its sign is taken from.

The samples fill a cube around the mesh (PAD sample spacings of margin on
each side of its longest axis): a uniform scale keeps distances Euclidean.
The cube's own coordinates are [0,1]^3, ``world = origin + side · local``,
so a distance d in the world is d / side in them.
"""

from __future__ import annotations

import os
import re

import mitsuba as mi
import numpy as np

from mi_sdf.core import grid_file
from mi_sdf.core.meshing_topology import signed_volume, weld

#: File formats read (by their extension).
FORMATS = ("ply", "obj", "stl")
#: Sample spacings of margin between the mesh's bounds and the cube's faces,
#: along its longest axis: the surface stays inside the samples with room
#: for the interpolation on both sides.
PAD = 2
#: Points per query to libigl: bounds the memory of a query's points and
#: outputs (about 200 bytes a point, some 100 MiB) whatever the resolution,
#: while each call's set-up (the winding number's expansion) stays rare.
CHUNK = 1 << 19


class MeshArrays:
    """A triangle mesh as numpy arrays: ``vertices`` (n, 3) float64,
    ``faces`` (m, 3) int64, and ``label``, how messages name it (``mesh
    'part.ply'``)."""

    def __init__(self, vertices, faces, label):
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
        self.label = label


def read(source, func: str) -> MeshArrays:
    """The arrays of ``source``: a file name (.ply, .obj or .stl; a
    relative one as Mitsuba resolves it) or a ``mi.Mesh``. ValueError in
    one line naming ``func`` and the file for a missing, unreadable or
    malformed one."""
    if isinstance(source, (str, os.PathLike)):
        return _read_file(os.fspath(source), func)
    if isinstance(source, mi.Mesh):
        params = mi.traverse(source)
        return MeshArrays(np.array(params["vertex_positions"]), np.array(params["faces"]),
                          f"mesh '{_mesh_name(source)}'")
    raise TypeError(f"{func}(): the mesh must be a file name or a mi.Mesh, "
                    f"got {type(source).__name__}")


def _mesh_name(mesh):
    """A ``mi.Mesh``'s id, else its name (a PLY file's name, or the one it
    was made with): Mitsuba's Python binding has no accessor for the name,
    so it is read from the mesh's description."""
    if mesh.id():
        return mesh.id()
    found = re.search(r'name = "([^"]*)"', str(mesh))
    return found.group(1) if found and found.group(1) else "mi.Mesh"


def _read_file(path, func):
    name = os.path.basename(path) or path
    ext = os.path.splitext(path)[1].lower().lstrip(".")
    if ext not in FORMATS:
        raise ValueError(f"{func}(): mesh file '{path}' must end in one of "
                         f"{', '.join('.' + f for f in FORMATS)}")
    found = grid_file.resolve(path)
    if not os.path.isfile(found):
        raise ValueError(f"{func}(): mesh file '{path}' not found")
    try:
        import trimesh
    except ImportError:
        raise ImportError(f"{func}(): reading mesh files needs trimesh: "
                          f"pip install 'mi_sdf[mesh]'") from None
    try:
        # (process=False: the file's own vertices; check() merges them by position.)
        loaded = trimesh.load(found, file_type=ext, force="mesh", process=False)
        vertices, faces = np.asarray(loaded.vertices), np.asarray(loaded.faces)
    except Exception as e:  # (a reader of any file: whatever it raises, one line)
        reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"{func}(): mesh file '{path}' could not be read as "
                         f".{ext}: {reason}") from None
    return MeshArrays(vertices, faces, f"mesh '{name}'")


def check(mesh: MeshArrays, func: str, allow_open: bool = False) -> None:
    """ValueError in one line naming the mesh for the first problem found:
    no triangles, vertices that are not finite or not referenced validly;
    unless ``allow_open``, edges without a matching one (holes: 'boundary
    edges'; faces flipped against their neighbours), and an inside-out mesh
    (negative volume)."""
    v, f, label = mesh.vertices, mesh.faces, mesh.label
    if len(f) == 0:
        raise ValueError(f"{func}(): {label} has no faces")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"{func}(): {label} has faces that index missing vertices")
    bad = int((~np.isfinite(v[np.unique(f)])).any(axis=1).sum())
    if bad:
        which = "1 vertex that is" if bad == 1 else f"{bad} vertices that are"
        raise ValueError(f"{func}(): {label} has {which} not finite")
    if allow_open:
        return
    boundary, flipped = edge_defects(v, f)
    if boundary:
        raise ValueError(f"{func}(): {label} is not closed: {boundary} boundary edges "
                         f"(allow_open takes its inside from the winding number)")
    if flipped:
        raise ValueError(f"{func}(): {label} is not consistently oriented: {flipped} edges "
                         f"join faces that face opposite ways")
    if signed_volume(v, f) <= 0:
        raise ValueError(f"{func}(): {label} is inside out: its faces point inwards "
                         f"(its volume is negative)")


def edge_defects(vertices, faces) -> tuple[int, int]:
    """(boundary edges, misoriented edges) of the mesh, its vertices merged
    by position (an STL file, or seams of uv or normals, repeat them):
    an edge used by an odd number of faces is a boundary edge; one used an
    even number of times but more often in one direction than the other
    joins faces of opposite orientation. Degenerate faces are left out."""
    _, f = weld(vertices, faces)
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    a = f.reshape(-1)
    b = np.roll(f, -1, axis=1).reshape(-1)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    edges, inverse = np.unique(np.stack([lo, hi], axis=1), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    uses = np.bincount(inverse, minlength=len(edges))
    balance = np.bincount(inverse, weights=np.where(a < b, 1, -1), minlength=len(edges))
    boundary = int((uses % 2 == 1).sum())
    flipped = int(((uses % 2 == 0) & (balance != 0)).sum())
    return boundary, flipped


def enclosing_cube(mesh: MeshArrays, resolution: int) -> tuple[np.ndarray, float]:
    """(origin, side) of the cube of ``resolution`` samples along each side
    (sample i at origin + side · i / (resolution - 1)) centred on the
    bounds of the mesh's faces (vertices no face uses are left out), with
    PAD sample spacings of margin along their longest axis."""
    used = mesh.vertices[np.unique(mesh.faces)]
    lo, hi = used.min(axis=0), used.max(axis=0)
    extent = float((hi - lo).max())
    if extent <= 0:  # (a single point: any cube around it)
        extent = 1.0
    cells = resolution - 1
    side = extent * cells / (cells - 2 * PAD)
    return (lo + hi) / 2 - side / 2, side


def sample_points(resolution: int, start: int, stop: int) -> np.ndarray:
    """Samples start..stop of the cube's resolution³, x fastest (the order
    of a (z, y, x) grid), sample (i, j, k) at (i, j, k) / (resolution - 1)
    in its [0,1]^3: a (stop - start, 3) array."""
    index = np.arange(start, stop)
    x, y, z = index % resolution, (index // resolution) % resolution, index // resolution ** 2
    return np.stack([x, y, z], axis=1) / (resolution - 1)


class SignedDistance:
    """libigl's signed distance from ``mesh`` (:class:`MeshArrays`): the
    exact distance to the nearest point (its AABB tree, built once),
    negative where the winding number exceeds 1/2. Call it on (n, 3) points."""

    def __init__(self, mesh: MeshArrays):
        try:
            import igl
        except ImportError:
            raise ImportError("the signed distance of a mesh needs libigl: "
                              "pip install 'mi_sdf[mesh]'") from None
        self.igl, self.mesh = igl, mesh
        self.tree = igl.AABB()
        self.tree.init(mesh.vertices, mesh.faces)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        v, f = self.mesh.vertices, self.mesh.faces
        points = np.ascontiguousarray(points, dtype=np.float64)
        squared = self.tree.squared_distance(v, f, points)[0]
        winding = self.igl.fast_winding_number(v, f, points)
        return np.where(winding > 0.5, -1.0, 1.0) * np.sqrt(squared)


def check_encloses(values: np.ndarray, mesh: MeshArrays, func: str) -> None:
    """ValueError in one line naming the mesh where no sample of its grid
    (:func:`sampled_grid`) lies inside it: the leaf would be empty (an
    open mesh facing inwards has winding number -1 inside, so every
    sample counts as outside; a closed one may be thinner than a sample
    spacing)."""
    if not (values < 0).any():
        raise ValueError(f"{func}(): {mesh.label} encloses nothing at resolution "
                         f"{values.shape[0]}: no sample lies inside it (are its faces "
                         f"turned inwards, or is it thinner than a sample spacing? flip "
                         f"its faces, or raise the resolution)")


def sampled_grid(mesh: MeshArrays, resolution: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(values, origin, side): the signed distance at the samples of the
    enclosing cube (:func:`enclosing_cube`, :func:`sample_points`), as a
    (z, y, x) float32 array in the cube's units (world distance / side),
    computed CHUNK points at a time."""
    origin, side = enclosing_cube(mesh, resolution)
    distance = SignedDistance(mesh)
    count = resolution ** 3
    values = np.empty(count, dtype=np.float32)
    for s in range(0, count, CHUNK):
        local = sample_points(resolution, s, min(s + CHUNK, count))
        values[s:s + len(local)] = distance(origin + side * local) / side
    return values.reshape(resolution, resolution, resolution), origin, side
