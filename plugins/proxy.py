"""The mesh that Mitsuba's own integrators see of an ``sdf`` shape (its proxy).

Mitsuba 3.9.1 cannot call Python intersection code from its ray traversal
(DESIGN.md), so an ``sdf`` shape is, to Mitsuba, a triangle mesh: its proxy.
The proxy carries the shape's BSDF, media, area emitter and id, so ``path``,
``volpath``, ``aov``, ``direct``, ``prb`` and ``ptracer`` render the shape
approximately: the proxy is a closed, outward-oriented mesh of the part,
``resolution`` cells along the longest side of its bounds,

- a sphere or a box, placed by an affine map, in closed form (no meshing:
  a box is exact, 12 triangles; a sphere a latitude-longitude mesh with
  vertices on the sphere and about one cell between them);
- any other tree by the project's dual contouring (:mod:`mi_sdf.meshing`:
  CSG edges kept sharp, vertex normals from the analytic gradient).

``resolution`` 0 keeps the zero-area triangle of the bounds that Embree never
hits: the shape is then invisible to Mitsuba's integrators (as before the
proxy had area).

The integrators of this package never hit the proxy: their tracer queries a
scene of the other shapes (:func:`tracer_shapes`, ``plugins/resolve.py``),
and traces the exact SDF.
"""

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_sdf import meshing
from mi_sdf.primitives import Box, Sphere
from .lights import placed_leaf

#: Cells along the longest side of the bounds. Measured on scenes/default.xml's
#: CSG part (benchmarks/proxy_cost.py): 32 cells mesh in 0.14-0.24 s into
#: 14.7 k triangles, faces at most 5e-4 of the bounding-box diagonal off the
#: surface (16: 0.07 s, 1.2e-3; 64: 0.3 s, 2.3e-4).
DEFAULT_RESOLUTION = 32

#: After a parameter change the proxy is refit (its vertices projected onto
#: the new surface) unless its faces then lie farther off the surface than
#: this many times the error of the last fresh mesh: then it is meshed anew.
REFIT_TOLERANCE = 2.0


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
    """The arrays of a proxy mesh: ``vertices`` and unit ``normals`` ((n, 3)),
    ``faces`` ((m, 3), outward), how it was made (``kind``), and ``error``:
    the largest |f| at its face centroids, in world units (0 where exact)."""

    def __init__(self, vertices, normals, faces, kind, error):
        self.vertices, self.normals, self.faces = vertices, normals, faces
        self.kind, self.error = kind, float(error)

    @property
    def has_area(self):
        return self.kind != "bounds"


def _placed(vertices, normals, m):
    """Points and normals mapped by the affine ``m`` (normals by the inverse
    transpose)."""
    v = vertices @ m[:3, :3].T + m[:3, 3]
    n = normals @ np.linalg.inv(m[:3, :3])
    return v, n / np.linalg.norm(n, axis=1, keepdims=True)


def _sphere(resolution):
    """The unit sphere as a latitude-longitude mesh with about ``resolution``
    / 2 cells per radius between its vertices (poles: fans)."""
    n_lat = max(3, int(np.ceil(np.pi * resolution / 2)))
    n_lon = 2 * n_lat
    theta = np.linspace(0.0, np.pi, n_lat + 1)[1:-1]
    phi = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)],
                    axis=-1).reshape(-1, 3)
    v = np.concatenate([[[0.0, 0.0, 1.0]], ring, [[0.0, 0.0, -1.0]]])
    top, bottom = 0, len(v) - 1

    def at(i, j):  # vertex of ring i, meridian j
        return 1 + i * n_lon + j % n_lon
    faces = []
    for j in range(n_lon):
        faces.append((top, at(0, j), at(0, j + 1)))
        faces.append((bottom, at(n_lat - 2, j + 1), at(n_lat - 2, j)))
        for i in range(n_lat - 2):
            a, b, c, d = at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)
            faces += [(a, b, c), (a, c, d)]
    return v, v.copy(), np.array(faces, dtype=np.int64)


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
    return np.array(v), np.array(n), np.array(faces, dtype=np.int64)


def build(root, resolution):
    """The :class:`Proxy` of the tree ``root`` at ``resolution`` cells."""
    if resolution == 0:
        b = root.bbox()
        lo, hi = np.array(b.min, dtype=float), np.array(b.max, dtype=float)
        return Proxy(np.array([lo, hi, lo]), np.tile([0.0, 0.0, 1.0], (3, 1)),
                     np.array([[0, 1, 2]]), "bounds", 0.0)
    leaf, m, _ = placed_leaf(root)
    with dr.suspend_grad():  # (host values: no gradients to record)
        if isinstance(leaf, Sphere):
            v, n, f = _sphere(resolution)
            local = np.diag([float(leaf.p["radius"])] * 3 + [1.0])
            local[:3, 3] = leaf.p["center"]
            v, n = _placed(v, n, m @ local)
            return Proxy(v, n, f, "sphere", meshing.face_error(root, v, f).max())
        if isinstance(leaf, Box):
            v, n, f = _box()
            local = np.diag(list(np.asarray(leaf.p["half_extents"], dtype=float)) + [1.0])
            local[:3, 3] = leaf.p["center"]
            v, n = _placed(v, n, m @ local)
            return Proxy(v, n, f, "box", 0.0)
        v, f, _ = meshing.contour(root, resolution)
        if len(f) == 0:
            raise ValueError(f"parameter 'proxy_resolution' = {resolution}: the part is "
                             f"smaller than a cell, its mesh has no triangles (raise it, or "
                             f"0: no mesh)")
        return Proxy(v, _normals(root, v), f, "dual contouring",
                     meshing.face_error(root, v, f).max())


def _normals(root, vertices):
    _, g = meshing.evaluate_grad(root, vertices)
    length = np.linalg.norm(g, axis=1, keepdims=True)
    return np.where(length > 0, g / np.maximum(length, 1e-300), [0.0, 0.0, 1.0])


def refit(proxy, root, resolution):
    """``proxy`` after a change of ``root``'s parameters: a sphere or a box
    made anew (closed form: cheap); a dual-contoured mesh refit, its
    vertices projected onto the new surface with the same triangles, and
    meshed anew only when that leaves faces more than REFIT_TOLERANCE times
    its fresh error off the surface (or a cell, if the fresh mesh was exact)."""
    if proxy.kind != "dual contouring":
        return build(root, resolution)
    with dr.suspend_grad():
        cell = _cell(root, resolution)
        v = meshing._project(root, proxy.vertices, cell)
        error = meshing.face_error(root, v, proxy.faces).max()
        if error > REFIT_TOLERANCE * max(proxy.error, 1e-3 * cell):
            return build(root, resolution)
        # (The mesh's error stays the fresh one's: what the refit is held to.)
        return Proxy(v, _normals(root, v), proxy.faces, proxy.kind, proxy.error)


def _cell(root, resolution):
    """The cell size of the proxy's grid: the longest side of the bounds
    over ``resolution``."""
    b = root.bbox()
    return float(np.max(np.array(b.max, dtype=float) - np.array(b.min, dtype=float))) / resolution


def describe(proxy):
    """'N triangles (how, error)': what Mitsuba's integrators see."""
    return (f"{len(proxy.faces)} triangles ({proxy.kind}"
            + (", exact)" if proxy.error == 0 else f", faces up to {proxy.error:.2g} off "
                                                   f"the surface)"))


# --- the warning ------------------------------------------------------------------------

MITSUBA_INTEGRATORS = "path, volpath, aov, direct, prb, ptracer, ..."
SDF_INTEGRATORS = "sdf_path, sdf_volpath, sdf_prb and sdf_aov"
_state = {"warned": False, "quiet": 0}


def log_loaded(shape):
    """Say, when a shape is loaded, what Mitsuba's own integrators will see of
    it: at load time the shape cannot know the scene's integrator (Mitsuba
    tells a shape nothing of its scene), so the line says what is true for
    any: Warn for the first shape of the process, Info for the others."""
    if _state["quiet"]:
        return
    name = f"sdf shape '{shape.id()}'" if shape.id() else "sdf shape"
    if shape.proxy.has_area:
        message = (f"{name}: Mitsuba's own integrators ({MITSUBA_INTEGRATORS}) render an "
                   f"approximate mesh of it, {describe(shape.proxy)}; the exact surface is "
                   f"traced by {SDF_INTEGRATORS}")
    else:
        message = (f"{name}: proxy_resolution=0: invisible to Mitsuba's own integrators "
                   f"({MITSUBA_INTEGRATORS}); only {SDF_INTEGRATORS} render it")
    mi.Log(mi.LogLevel.Info if _state["warned"] else mi.LogLevel.Warn, message)
    _state["warned"] = True


class quiet:
    """Within: no load-time line (the ``mi-sdf`` command, which knows the
    integrator, says what applies itself)."""

    def __enter__(self):
        _state["quiet"] += 1

    def __exit__(self, *exc):
        _state["quiet"] -= 1


# --- the scene our tracer queries -------------------------------------------------------


def tracer_scene(scene, shapes):
    """A scene of ``shapes`` (the user's shape objects: the same meshes, so
    that hits report them, their BSDFs and emitters), for the ray queries of
    this package's integrators, which must not hit the proxies. Made
    directly by the plugin manager: the loader would merge meshes that
    share a BSDF into new ones. (Each Embree geometry refers to its mesh's
    own buffers; the scene is made per render, after any parameter update.)"""
    props = mi.Properties("scene")
    for k, shape in enumerate(shapes):
        props[f"shape_{k}"] = shape
    return mi.PluginManager.instance().create_object(props)
