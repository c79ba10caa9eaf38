"""The mesh that Mitsuba's own integrators see of an ``sdf`` shape (its proxy).

Mitsuba 3.9.1 cannot call Python intersection code from its ray traversal,
so an ``sdf`` shape is, to Mitsuba, a triangle mesh: its proxy.
The proxy carries the shape's BSDF, media, area emitter and id, so ``path``,
``volpath``, ``aov``, ``direct``, ``prb`` and ``ptracer`` render the shape
approximately: the proxy is a closed, outward-oriented mesh of the part,
``resolution`` cells along the longest side of its bounds,

- a sphere or a box, placed by an affine map, in closed form (no meshing:
  a box is exact, 12 triangles; a sphere a geodesic mesh with vertices on
  the sphere, about 2.7 cells between them);
- any other tree by the project's dual contouring (:mod:`mi_sdf.core.meshing`:
  CSG edges kept sharp), decimated once (flat faces merged first, at about
  the uniform mesh's face error: Embree's build at scene creation grows
  with the triangles), its vertices split along creases
  (:mod:`mi_sdf.core.meshing_creases`), each copy with the analytic gradient
  of its side as its normal, so that shading stays sharp at CSG edges.
  Copies of one tree placed by translations and uniform scales share one
  mesh, moved (:func:`_meshed`).

``resolution`` 0 keeps the zero-area triangle of the bounds that Embree never
hits: the shape is then invisible to Mitsuba's integrators.

The integrators of this package never hit the proxy: their tracer queries a
scene of the other shapes (:func:`tracer_shapes`, ``plugins/scene/queries.py``),
and traces the exact SDF.
"""

import collections
import functools
import threading

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_sdf.core import meshing, meshing_adaptive, meshing_creases
from mi_sdf.core.primitives import Box, Sphere
from mi_sdf.core.node import normalize_or
from mi_sdf.core.transforms import Transform, placed_leaf

#: Cells along the longest side of the bounds: fine enough that the faces
#: lie within a small fraction of a percent of the part's size off its
#: surface, coarse enough that a part meshes in a fraction of a second at
#: load (benchmarks/proxy_cost.py measures both against the resolution).
DEFAULT_RESOLUTION = 32

#: After parameter changes a dual-contoured proxy is refit (its vertices
#: projected onto the new surface); once its faces lie farther off than this
#: many times the fresh mesh's error, a warning suggests meshing it anew.
#: (Small changes keep about the fresh error; larger ones let it grow.)
REFIT_TOLERANCE = 2.0

#: A dual-contoured proxy is decimated once to this fraction of its
#: triangles (flat faces merged first), kept where its largest face error
#: stays within DECIMATION_GROWTH times the uniform mesh's, else merged
#: where faces are coplanar only: what Embree's build at scene creation
#: costs grows with the triangles (docs/meshing.md). None: not decimated.
DECIMATION_KEPT = 0.35
DECIMATION_GROWTH = 1.25
#: Bytes of meshed trees kept (:func:`_meshed`; float64 vertices and
#: offsets, uint32 faces: about 40 bytes a triangle), the least recently
#: used dropped first; 0: none kept.
CACHE_BYTES = 64 << 20
_cache, _cache_lock = collections.OrderedDict(), threading.Lock()


def check_resolution(value):
    """``proxy_resolution`` as an int: 0 or a mesher resolution; else one
    ValueError line naming the parameter."""
    ok = not isinstance(value, bool) and isinstance(value, (int, np.integer))
    if ok and (value == 0 or meshing.MIN_RESOLUTION <= value <= meshing.MAX_RESOLUTION):
        return int(value)
    raise ValueError(f"parameter 'proxy_resolution' must be 0 (no mesh: the shape "
                     f"is invisible to Mitsuba's own integrators) or an integer number of "
                     f"cells between {meshing.MIN_RESOLUTION} and {meshing.MAX_RESOLUTION}, "
                     f"got {value!r}")


class Proxy:
    """A proxy mesh as Dr.Jit arrays (so that updates never go through numpy
    buffers, whose alignment Dr.Jit specialises kernels on): ``points``
    (``mi.Point3f``), unit ``normals`` (``mi.Vector3f``), ``faces``
    (``mi.Vector3u``, outward), how it was made (``kind``) and ``error``, in
    world units: the largest |f| at its face centroids (a sphere's: its
    faces' largest depth inside it; 0 where exact). A meshed part's
    ``offsets`` (``mi.Vector3f``): where each vertex reads its normal, the
    gradient at ``point + offset`` (0, or a step into its side's faces for a
    copy on a crease: :func:`mi_sdf.core.meshing_creases.split_creases`)."""

    def __init__(self, points, normals, faces, kind, error, offsets=None):
        self.points, self.normals, self.faces = points, normals, faces
        self.kind, self.error = kind, float(error)
        self.offsets = offsets

    @property
    def has_area(self):
        return self.kind != "bounds"

    @property
    def triangle_count(self):
        return dr.width(self.faces)


def _aligned(a, dtype):
    """``a`` as a contiguous numpy array whose data starts on 64 bytes: Dr.Jit
    maps numpy memory without copying and specialises its kernels on the
    alignment of their inputs, so an array at a random address would
    compile new kernels now and then."""
    a = np.asarray(a, dtype=dtype).ravel()
    buffer = np.empty(a.size + 64 // a.itemsize, dtype=dtype)
    start = (-buffer.ctypes.data % 64) // a.itemsize
    out = buffer[start:start + a.size]
    out[...] = a
    return out


def _columns(cls, a, dtype=np.float32):
    """The three columns of the numpy array ``a`` as a ``cls`` (a Dr.Jit
    3-vector type) of aligned copies."""
    return cls(*[_aligned(a[:, k], dtype) for k in range(3)])


def _from_numpy(vertices, normals, faces, kind, root, error=None):
    """A :class:`Proxy` of numpy arrays; its ``error`` measured (one kernel)
    unless given."""
    points, faces = _columns(mi.Point3f, vertices), _columns(mi.Vector3u, faces, np.uint32)
    if error is None:
        error = _face_error(root, points, faces)
    return Proxy(points, _columns(mi.Vector3f, normals), faces, kind, error)


def _face_error(root, points, faces):
    """The largest |f| at the centroids of ``faces``: one kernel."""
    flat = dr.ravel(points)
    centroid = sum(dr.gather(mi.Point3f, flat, faces[k]) for k in range(3)) / 3.0
    return dr.max(dr.abs(root.eval(centroid)))[0]


def _placed(vertices, normals, m):
    """Points and normals mapped by the affine ``m`` (normals by the inverse
    transpose)."""
    v = vertices @ m[:3, :3].T + m[:3, 3]
    n = normals @ np.linalg.inv(m[:3, :3])
    return v, n / np.linalg.norm(n, axis=1, keepdims=True)


#: The frequency of a sphere's geodesic mesh per cell of ``resolution``:
#: at 3/8 its faces lie within 2.5 / resolution² of the radius inside the
#: sphere, no deeper than those of a latitude-longitude mesh of
#: ``resolution`` bands, in fewer triangles: what Embree's build at load
#: time costs grows with them, and it is most of what loading many spheres
#: costs.
GEODESIC_PER_CELL = 3 / 8


def _icosahedron():
    """The unit icosahedron: 12 vertices, 20 faces counter-clockwise seen
    from outside."""
    t = (1.0 + 5.0 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]],
                 dtype=float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                  [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                  [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                  [8, 6, 7], [9, 8, 1]])
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


@functools.lru_cache(maxsize=8)
def _sphere(resolution):
    """The unit sphere as a geodesic mesh: each face of an icosahedron cut
    into frequency² triangles (frequency: GEODESIC_PER_CELL x
    ``resolution``, rounded up), their vertices projected onto the sphere:
    about equal triangles everywhere, none of the slivers a
    latitude-longitude mesh crowds at its poles. Returns vertices, normals
    (the same), faces (outward) and the faces' largest depth inside it."""
    freq = max(2, int(np.ceil(GEODESIC_PER_CELL * resolution)))
    corners, ico_faces = _icosahedron()
    # Barycentric lattice points (i, j) of one face, i + j <= freq, and the
    # triangles between them: "up" ones at every (i, j) with i + j < freq,
    # "down" ones where i + j < freq - 1.
    i, j = (a.ravel() for a in np.meshgrid(np.arange(freq + 1), np.arange(freq + 1),
                                            indexing="ij"))
    keep = i + j <= freq
    i, j = i[keep], j[keep]
    at = -np.ones((freq + 1, freq + 1), dtype=np.int64)
    at[i, j] = np.arange(len(i))
    up, down = i + j < freq, i + j < freq - 1
    local = np.concatenate([
        np.stack([at[i[up], j[up]], at[i[up] + 1, j[up]], at[i[up], j[up] + 1]], axis=1),
        np.stack([at[i[down] + 1, j[down]], at[i[down] + 1, j[down] + 1],
                  at[i[down], j[down] + 1]], axis=1)])
    a, b = i[:, None] / freq, j[:, None] / freq
    points = np.concatenate([c0 * (1 - a - b) + c1 * a + c2 * b
                             for c0, c1, c2 in corners[ico_faces]])
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    faces = np.concatenate([local + k * len(i) for k in range(len(ico_faces))])
    # Lattice points on the icosahedron's edges and corners come once per
    # face they bound: one vertex each (a closed mesh).
    _, first, same = np.unique(np.round(points, 9), axis=0, return_index=True,
                               return_inverse=True)
    v, faces = points[first], same.ravel()[faces]
    # (Counter-clockwise seen from outside, as the icosahedron's faces.)
    normal = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    # (Its faces' largest depth inside the unit sphere: where the plane of a
    # face is nearest the centre, the foot of the perpendicular.)
    plane = np.abs(np.einsum("ij,ij->i", normal, v[faces[:, 0]])) / np.linalg.norm(normal, axis=1)
    return v, v.copy(), faces, 1.0 - plane.min()


def _box():
    """The box [-1, 1]³: 4 vertices per face (flat normals), 12 triangles."""
    v, n, faces = [], [], []
    for axis in range(3):
        for side in (-1.0, 1.0):
            b, c = (axis + 1) % 3, (axis + 2) % 3
            base = len(v)
            for u, w in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = [0.0, 0.0, 0.0]
                p[axis], p[b], p[c] = side, u, w
                v.append(p)
                n.append([side if k == axis else 0.0 for k in range(3)])
            # (b, c, axis) is right-handed: counter-clockwise seen from +axis.
            quad = (0, 1, 2, 3) if side > 0 else (0, 3, 2, 1)
            faces += [(base + quad[0], base + quad[1], base + quad[2]),
                      (base + quad[0], base + quad[2], base + quad[3])]
    return np.array(v), np.array(n), np.array(faces, dtype=np.int64), 0.0


def build(root, resolution):
    """The :class:`Proxy` of the tree ``root`` at ``resolution`` cells."""
    with dr.suspend_grad():  # (no gradients to record)
        if resolution == 0:
            b = root.bbox()
            lo, hi = np.array(b.min, dtype=float), np.array(b.max, dtype=float)
            return _from_numpy(np.array([lo, hi, lo]), np.tile([0.0, 0.0, 1.0], (3, 1)),
                               np.array([[0, 1, 2]]), "bounds", root, 0.0)
        leaf, m, _ = placed_leaf(root)
        if isinstance(leaf, (Sphere, Box)):
            # (Closed forms: their error too, with no kernel, so that scenes
            # of many spheres load quickly.)
            v, n, f, depth = _sphere(resolution) if isinstance(leaf, Sphere) else _box()
            size = leaf.p["radius"] if isinstance(leaf, Sphere) else leaf.p["half_extents"]
            local = np.diag(list(np.broadcast_to(np.asarray(size, dtype=float), 3)) + [1.0])
            local[:3, 3] = leaf.p["center"]
            v, n = _placed(v, n, m @ local)
            stretch = float(np.linalg.norm((m @ local)[:3, :3], 2))
            return _from_numpy(v, n, f, "sphere" if isinstance(leaf, Sphere) else "box", root,
                               depth * stretch)
        v, f, offsets = _meshed(root, resolution)
        # (Made with the projection and normals that a refit computes, in
        # its kernel, so that the first refit after a change compiles
        # nothing; the mesher's vertices, projected already, move by float
        # rounding only.)
        return _projected(root, _columns(mi.Point3f, v), _columns(mi.Vector3u, f, np.uint32),
                          resolution, _columns(mi.Vector3f, offsets))


def _meshed(root, resolution):
    """(vertices, faces, normal offsets) of a meshed part
    (:func:`_local_mesh`), placed: a part placed by a translation and a
    uniform scale is meshed in its own frame, on the same grid scaled, and
    the mesh of each tree (:func:`_tree_key`) is kept, so that copies of
    one part at other places mesh once."""
    inner, scale, shift = _placement(root)
    key = _tree_key(inner)
    if key is None or not CACHE_BYTES:
        v, f, offsets = _local_mesh(inner, resolution)
    else:
        v, f, offsets = _cached((key, resolution, _mesh_settings()),
                                lambda: _compact(*_local_mesh(inner, resolution)))
    return v * scale + shift, f, offsets * scale


def _mesh_settings():
    """Every module setting that changes a meshed part (part of its cache
    key, so that a changed setting meshes anew)."""
    return (DECIMATION_KEPT, DECIMATION_GROWTH, meshing_creases.CREASE_ANGLE,
            meshing_creases.NUDGE)


def _compact(v, f, offsets):
    """A mesh as the cache keeps it: faces as uint32 (the proxy's own);
    vertices and offsets stay float64, as a copy's placement
    (:func:`_meshed`) is computed in double precision before it is
    rounded to the proxy's float32."""
    return v, f.astype(np.uint32), offsets


def _cached(key, make):
    """``make()``, kept under ``key``. Made outside the lock and never
    waited for: a thread waiting for a kernel runs other queued shape
    constructors meanwhile (:mod:`.load_nesting`), which would wait on it
    in turn. So that the copies of a parallel load find one mesh, each
    first waits for a small kernel (:func:`_wait_for_queued_constructors`):
    the constructors queued behind it then nest inside that wait, the
    innermost meshes, and the outer ones find its mesh as they resume
    (two threads may each mesh once)."""
    _wait_for_queued_constructors()
    with _cache_lock:
        if key in _cache:
            _cache.move_to_end(key)
            return _cache[key]
    made = make()
    if _nbytes(made) <= CACHE_BYTES:
        with _cache_lock:
            _cache[key] = made
            while sum(_nbytes(kept) for kept in _cache.values()) > CACHE_BYTES:
                _cache.popitem(last=False)
    return made


def _nbytes(arrays):
    return sum(a.nbytes for a in arrays)


def _wait_for_queued_constructors():
    """Wait for a small kernel of the thread pool: meanwhile this thread
    runs the shape constructors queued after its own (:mod:`.load_nesting`),
    so that in a parallel load the last of them meshes a tree first and the
    ones waiting here find it when they resume."""
    x = dr.arange(mi.UInt32, 1 << 16) * dr.opaque(mi.UInt32, 1)
    dr.eval(x)
    dr.sync_thread()


def _local_mesh(root, resolution):
    """(vertices, faces, normal offsets) of ``root``: dual contouring,
    decimated (:func:`mi_sdf.core.meshing_adaptive.reduce` to
    DECIMATION_KEPT of its triangles), then split along its creases."""
    v, f, _ = meshing.contour(root, resolution)
    if len(f) == 0:
        raise ValueError(f"parameter 'proxy_resolution' = {resolution}: the part is "
                         f"smaller than a cell, its mesh has no triangles (raise it, or "
                         f"0: no mesh)")
    if DECIMATION_KEPT is not None:
        v, f = meshing_adaptive.reduce(lambda p: meshing.evaluate(root, p), v, f,
                                       DECIMATION_KEPT, DECIMATION_GROWTH)

    def gradient(points):
        return meshing.evaluate_grad(root, points)[1]
    return meshing_creases.split_creases(gradient, v, f)


def _placement(root):
    """(tree, scale, shift): the child of ``root``'s top transform and the
    map's factor and translation where that map is a translation and a
    positive uniform scale, else ``root`` itself (1, 0)."""
    if isinstance(root, Transform):
        m = root.matrix()
        s = m[0, 0]
        if s > 0 and np.array_equal(m[:3, :3], s * np.eye(3)):
            return root.children[0], s, m[:3, 3]
    return root, 1.0, np.zeros(3)


#: The modules of the nodes whose parameters are all their state (closed
#: forms, operations, transforms): trees of them alone are cached.
_CACHED_MODULES = ("mi_sdf.core.primitives", "mi_sdf.core.operations",
                   "mi_sdf.core.transforms")


def _tree_key(root):
    """A hashable of the tree's structure and parameter values, or None
    where it holds a node of another kind (sampled leaves: their data is
    not compared)."""
    nodes = [node for _, node in root.walk()]
    if any(type(node).__module__ not in _CACHED_MODULES for node in nodes):
        return None
    return (root.structure(),
            tuple(repr(sorted(node.p.items())) for node in nodes))


def _normals(root, points, offsets):
    return normalize_or(root.eval_grad(points + offsets)[1], mi.Vector3f(0, 0, 1))


def refit(proxy, root, resolution, moved=None):
    """``proxy`` after a change of ``root``'s parameters (``params.update()``):
    a sphere's or a box's made anew (closed form); a dual-contoured mesh
    refit: its vertices moved onto the new surface by Newton steps along
    the gradient (as the mesher projects its own, each at most a cell),
    the same triangles, its ``error`` measured anew. Never meshed anew here:
    an optimisation or animation loop then pays two kernels a frame, and
    compiles nothing after its first frame (dual contouring takes a good
    part of a second and, its numpy arrays at varying addresses, compiles
    kernels now and then). :meth:`SDFShape.remesh_proxy` meshes anew.
    ``moved``: the 4x4 map by which the whole part moved (only its
    placement changed), which moves the mesh exactly."""
    if proxy.kind != "dual contouring":
        return build(root, resolution)
    with dr.suspend_grad():
        if moved is not None:
            return _moved(proxy, moved)  # (its fresh error scaled with it)
        refit = _projected(root, proxy.points, proxy.faces, resolution, proxy.offsets)
    refit.fresh_error = getattr(proxy, "fresh_error", proxy.error)
    return refit


def _projected(root, points, faces, resolution, offsets):
    """The dual-contoured proxy of ``faces`` over ``points`` projected onto
    the surface of ``root`` (:func:`mi_sdf.core.meshing.project`, steps of at
    most a cell), with the normals there, each read at its ``offset`` (one
    kernel), and its error measured anew. (The copies of a crease vertex
    start at one point, so they stay at one point.)"""
    b = root.bbox()
    cell = dr.opaque(mi.Float, float(np.max(np.array(b.max) - np.array(b.min))) / resolution)
    p = meshing.project(root, mi.Point3f(points), cell)
    n = _normals(root, p, offsets)
    dr.eval(p, n)
    return Proxy(p, n, faces, "dual contouring", _face_error(root, p, faces), offsets)


def _moved(proxy, m):
    """``proxy`` mapped by the affine 4x4 ``m`` (normals by the inverse
    transpose), its error scaled by the map's largest stretch."""
    matrix = mi.Matrix4f(m)
    dr.make_opaque(matrix)  # (a kernel input: a new move compiles nothing)
    to = mi.Transform4f(matrix)
    p, n = to @ proxy.points, dr.normalize(to @ mi.Normal3f(proxy.normals))
    offsets = None if proxy.offsets is None else mi.Vector3f(to @ mi.Vector3f(proxy.offsets))
    dr.eval(p, n, offsets)
    stretch = float(np.linalg.norm(m[:3, :3], 2))
    moved = Proxy(mi.Point3f(p), mi.Vector3f(n), proxy.faces, proxy.kind, proxy.error * stretch,
                  offsets)
    moved.fresh_error = getattr(proxy, "fresh_error", proxy.error) * stretch
    return moved


def drifted(proxy):
    """Has a refit left ``proxy`` more than REFIT_TOLERANCE times its fresh
    mesh's error off the surface?"""
    return proxy.error > REFIT_TOLERANCE * getattr(proxy, "fresh_error", proxy.error)


def describe(proxy):
    """'N triangles (how, error)': what Mitsuba's integrators see."""
    return (f"{proxy.triangle_count} triangles ({proxy.kind}"
            + (", exact)" if proxy.error == 0 else f", faces up to {proxy.error:.2g} off "
                                                   f"the surface)"))


# --- what Mitsuba's own integrators see, logged ----------------------------------------
#
# A shape cannot know the scene's integrator (Mitsuba tells a shape nothing
# of its scene), and this package's integrators never see the proxy: what
# the proxy is matters only to Mitsuba's own. So the shape logs it at Info
# level, which a script shows only after mi.set_log_level(mi.LogLevel.Info);
# where the integrator is known (the mi-sdf command, sweeps), the caller
# warns in a plain line of its own (mi_sdf.apps.scenes.check_integrator).

MITSUBA_INTEGRATORS = "path, volpath, aov, direct, prb, ptracer, ..."
SDF_INTEGRATORS = "sdf_path, sdf_volpath, sdf_prb and sdf_aov"
_state = {"quiet": 0}


def _logged():
    """Would an Info line be shown? (A line not shown is not made either:
    describing every shape adds up in scenes of many shapes.)"""
    return not _state["quiet"] and mi.LogLevel.Info >= mi.logger().log_level()


def log_loaded(shape):
    """Log at Info level, when ``shape`` is loaded, what Mitsuba's own
    integrators will see of it (the approximate mesh, or nothing)."""
    if not _logged():
        return
    name = f"sdf shape '{shape.id()}'" if shape.id() else "sdf shape"
    if shape.proxy.has_area:
        message = (f"{name}: Mitsuba's own integrators ({MITSUBA_INTEGRATORS}) render an "
                   f"approximate mesh of it, {describe(shape.proxy)}; the exact surface is "
                   f"traced by {SDF_INTEGRATORS}")
    else:
        message = (f"{name}: proxy_resolution=0: invisible to Mitsuba's own integrators "
                   f"({MITSUBA_INTEGRATORS}); only {SDF_INTEGRATORS} render it")
    mi.Log(mi.LogLevel.Info, message)


def drift_note(shape):
    """How far a refit has left the proxy of ``shape`` off its surface, in words."""
    fresh = getattr(shape.proxy, "fresh_error", shape.proxy.error)
    return (f"sdf shape '{shape.id()}': its proxy mesh, refit after parameter changes, now "
            f"lies up to {shape.proxy.error:.2g} off the surface ({fresh:.2g} when meshed)")


def log_drifted(shape):
    """Log at Info level that a refit left the proxy of ``shape`` farther
    off its surface than REFIT_TOLERANCE allows (:func:`drifted`)."""
    if _logged():
        mi.Log(mi.LogLevel.Info, f"{drift_note(shape)}: Mitsuba's own integrators see it so "
                                 f"(this package's trace the exact surface); "
                                 f"shape.remesh_proxy() meshes it anew")


class quiet:
    """Within: nothing logged at load or refit (a caller that knows the
    integrator says what applies itself)."""

    def __enter__(self):
        _state["quiet"] += 1

    def __exit__(self, *exc):
        _state["quiet"] -= 1
