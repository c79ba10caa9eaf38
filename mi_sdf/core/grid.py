"""The grid leaf: a signed distance sampled on a regular grid, with the
meaning Mitsuba's ``sdfgrid`` shape gives it.

The grid spans the unit cube [0, 1]³ of its local space; sample (i, j, k)
of an (nz, ny, nx) array (x fastest, as in a ``.vol`` file and
``mi.VolumeGrid``) sits at the lattice point (i / (nx - 1), j / (ny - 1),
k / (nz - 1)), the samples on the cube's faces included, and the field
between them is the trilinear interpolant of its cell's eight samples: the
surface ``sdfgrid`` intersects (its voxels are these cells). Values are
distances in those local units; a transform places and scales the cube.

Its normals are sdfgrid's, chosen as sdfgrid chooses them (``normals``):
"smooth" (the default, sdfgrid's too) blends the normalised gradients of
the eight cells around the lattice point nearest p, continuous across cell
faces (:meth:`Grid.smooth_normal`); "analytic" is the interpolant's own
gradient, which jumps at every cell face. The gradient the leaf reports
points along the chosen normal, and under automatic differentiation its
derivative is that same function's. "Smooth" normals are not the
surface's own: beside a silhouette one can face away from the camera
where the surface faces it, so the shape that renders them bends its
shading frame towards the viewer there and re-attaches its hits with the
field's own slope along the ray
(:func:`mi_sdf.plugins.shape.sdf_shape.face_the_viewer`). Shading
derivatives with "analytic" normals are biased, by steps of the image
that a derivative taken at a point cannot see: the normals jump where a
hit crosses a cell face.

Outside the cube the field is max(grid(clamp(p)), box(p)), the box being
the exact distance to the cube: positive, at least the distance to the
cube, so that the leaf bounds the distance to its surface everywhere and
unions with far parts trace correctly. Inside it the same max keeps the
surface of the interpolant and closes a solid that reaches the cube's
faces (negative samples there) by those faces. Its Lipschitz bound is
computed from the samples (:func:`lipschitz_bound`), at least 1 (the
box's); it is not exact.
"""

from __future__ import annotations

from typing import Any

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_sdf.core import grid_file
from mi_sdf.core import validate as v
from mi_sdf.core.node import Node, opaque, scalar_bbox
from mi_sdf.core.primitives import _box_eval_grad


#: Samples per slab of :func:`lipschitz_bound` (about 8 MB of them in double
#: precision, some 50 MB of temporaries).
SLAB_SAMPLES = 1 << 20


def lipschitz_bound(values: np.ndarray) -> float:
    """The largest |∇f| of the trilinear interpolant of ``values`` (nz, ny,
    nx) over the unit cube. In a cell, ∂f/∂x is bilinear in (y, z) and
    constant in x, and so on: |∇f|² is a sum of squares of functions linear
    in each coordinate, convex in each, so its largest value is at one of
    the cell's corners, where ∇f is the three slopes of the cell's edges
    that meet there. (Computed a slab of cells at a time, so that memory
    stays a small multiple of one slab's samples.)"""
    nz = values.shape[0]
    slab = max(1, SLAB_SAMPLES // (values.shape[1] * values.shape[2]))
    return max(_slab_bound(values[z:min(z + slab, nz - 1) + 1], values.shape)
               for z in range(0, nz - 1, slab))


def _slab_bound(v, shape):
    """:func:`lipschitz_bound` over the cells between the planes of ``v``
    (a slab of the samples of a grid of ``shape``)."""
    v64 = np.asarray(v, dtype=np.float64)
    cz, ny, nx = v64.shape[0] - 1, shape[1], shape[2]
    sx = np.diff(v64, axis=2) * (nx - 1)  # edges along x
    sy = np.diff(v64, axis=1) * (ny - 1)
    sz = np.diff(v64, axis=0) * (shape[0] - 1)
    largest = 0.0
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):  # the corner (x + a, y + b, z + c) of every cell
                gx = sx[c:c + cz, b:b + ny - 1, :]
                gy = sy[c:c + cz, :, a:a + nx - 1]
                gz = sz[:, b:b + ny - 1, a:a + nx - 1]
                largest = max(largest, float(np.max(gx * gx + gy * gy + gz * gz)))
    return float(np.sqrt(largest))


#: The leaf's choices of normals, as sdfgrid's ``normals`` property names them.
NORMALS = ("smooth", "analytic")


def _lerp(a, b, w):
    return dr.fma(w, b - a, a)


def _unit(v):
    """v normalised; zero where v is."""
    return v * dr.rsqrt(dr.maximum(dr.squared_norm(v), 1e-30))


class Grid(Node):
    """A signed distance grid over the unit cube: the node of :func:`grid`.

    ``Grid(values=array)`` or ``Grid(filename="shape.vol")`` (one of the
    two); ``filename`` is kept as ``self.filename`` (None for an array),
    ``normals`` (one of :data:`NORMALS`) as ``self.normals``."""
    TYPE = "grid"
    PARAMS = {"values": (v.grid_values, Node.REQUIRED)}

    def __init__(self, values=None, filename=None, normals="smooth"):
        if (values is None) == (filename is None):
            raise TypeError("grid(): give one of 'values' (an array) and 'filename' "
                            "(a .vol file)")
        if normals not in NORMALS:
            raise ValueError(f"grid(): parameter 'normals' must be 'smooth' or 'analytic', "
                             f"got {normals!r}")
        self.filename, self.normals = filename, normals
        if filename is not None:
            values = grid_file.read(filename)
        super().__init__(values=values)

    def _properties(self):
        return False, max(lipschitz_bound(self.p["values"]), 1.0)

    def _structure(self):
        return self.p["values"].shape, self.normals

    def shape(self) -> tuple[int, int, int]:
        """(nz, ny, nx), the samples along z, y and x."""
        return self.p["values"].shape

    def _lattice(self):
        """Kernel inputs: the cells along x, y, z, and the index strides
        of y and z in the flat samples."""
        def make():
            nz, ny, nx = self.p["values"].shape
            return (opaque((nx - 1, ny - 1, nz - 1), mi.Vector3f),
                    opaque(nx, mi.UInt32), opaque(nx * ny, mi.UInt32))
        return self.derived("lattice", make)

    def _prepare(self):
        self._lattice()

    def _cell(self, p):
        """The lattice (:meth:`_lattice`), the cell holding ``p`` clamped to
        the cube (its first lattice index along x, y, z, as floats) and
        ``p``'s position in it (0 to 1 along each axis)."""
        cells, nx, nxy = self._lattice()
        u = dr.clip(p, 0.0, 1.0) * cells
        i = dr.minimum(dr.floor(u), cells - 1.0)
        return cells, nx, nxy, i, u - i

    def interpolate(self, p: mi.Point3f) -> tuple[mi.Float, mi.Vector3f]:
        """The trilinear interpolant at the local point ``p`` clamped to the
        cube, and its gradient (zero along an axis on which ``p`` lies
        outside), with the derivatives of the samples (``mi.traverse``)."""
        cells, nx, nxy, i, w = self._cell(p)
        base = mi.UInt32(i.x) + nx * mi.UInt32(i.y) + nxy * mi.UInt32(i.z)
        data = self.v["values"].array

        def at(dx, dy, dz):
            return dr.gather(mi.Float, data, base + (dx + dy * nx + dz * nxy))

        c = [[[at(x, y, z) for x in (0, 1)] for y in (0, 1)] for z in (0, 1)]  # c[z][y][x]
        along_x = [[_lerp(c[z][y][0], c[z][y][1], w.x) for y in (0, 1)] for z in (0, 1)]
        along_y = [_lerp(along_x[z][0], along_x[z][1], w.y) for z in (0, 1)]
        value = _lerp(along_y[0], along_y[1], w.z)
        d_x = _lerp(_lerp(c[0][0][1] - c[0][0][0], c[0][1][1] - c[0][1][0], w.y),
                    _lerp(c[1][0][1] - c[1][0][0], c[1][1][1] - c[1][1][0], w.y), w.z)
        d_y = _lerp(along_x[0][1] - along_x[0][0], along_x[1][1] - along_x[1][0], w.z)
        d_z = along_y[1] - along_y[0]
        inside = [(p[k] >= 0.0) & (p[k] <= 1.0) for k in range(3)]
        grad = mi.Vector3f(*(dr.select(inside[k], d * cells[k], 0.0)
                             for k, d in enumerate((d_x, d_y, d_z))))
        return value, grad

    def smooth_normal(self, p: mi.Point3f) -> mi.Vector3f:
        """sdfgrid's "smooth" normal at ``p`` clamped to the cube (Hansson-
        Söderlund, Evans and Akenine-Möller, JCGT 11(3), 2022): the unit
        gradients of the eight cells around the lattice point nearest
        ``p``, each evaluated at ``p`` (along each axis, the slope of the
        interpolant through ``p`` across that cell's extent: cells beyond
        the cube's upper faces have none, as sdfgrid's clamped texture
        gives), blended trilinearly between the cells' centres; the cells
        below the cube's lower faces are left out. Continuous in ``p``, and
        unit length where the blend does not cancel."""
        cells = self._lattice()[0]
        q = dr.clip(p, 0.0, 1.0)
        nearest = dr.round(q * cells)
        w = q * cells - nearest + 0.5  # 0 at the centre of the cells below, 1 above
        w = mi.Vector3f(*(dr.select(nearest[k] >= 1.0, w[k], 1.0) for k in range(3)))

        def slope(k, first):  # d f / d axis k through q, across lattice indices first, first + 1
            ends = []
            for index in (first, first + 1.0):
                at = [q[0], q[1], q[2]]
                at[k] = dr.clip(index / cells[k], 0.0, 1.0)
                ends.append(self.interpolate(mi.Point3f(*at))[0])
            return (ends[1] - ends[0]) * cells[k]

        s = [[slope(k, nearest[k] - 1.0 + a) for a in (0, 1)] for k in range(3)]
        n = mi.Vector3f(0.0)
        for a in (0, 1):
            for b in (0, 1):
                for c in (0, 1):
                    weight = ((w.x if a else 1.0 - w.x) * (w.y if b else 1.0 - w.y)
                              * (w.z if c else 1.0 - w.z))
                    n += weight * _unit(mi.Vector3f(s[0][a], s[1][b], s[2][c]))
        return _unit(n)

    def eval_grad(self, p):
        value, grad = self.interpolate(p)
        if self.normals == "smooth":
            # (The interpolant's slope, so that steps and re-attached hits
            # see the field's rate of change; the direction is the normal.
            # Floored: no NaN derivative where the slope vanishes.)
            grad = self.smooth_normal(p) * dr.sqrt(dr.maximum(dr.squared_norm(grad), 1e-30))
        box, box_grad = _box_eval_grad(p - 0.5, mi.Vector3f(0.5))
        on_grid = value >= box
        return dr.select(on_grid, value, box), dr.select(on_grid, grad, box_grad)

    def bbox(self, dilation=0.0):
        # f >= the distance to the cube: {f <= dilation} lies in the cube grown by it.
        r = max(dilation, 0.0)
        return scalar_bbox((-r,) * 3, (1.0 + r,) * 3)

    def to_node_dict(self):
        return {"type": f"sdf_{self.TYPE}", "values": mi.TensorXf(self.p["values"]),
                "normals": self.normals}

    def __repr__(self):
        nz, ny, nx = self.p["values"].shape
        source = f", filename={self.filename!r}" if self.filename else ""
        normals = f", normals={self.normals!r}" if self.normals != "smooth" else ""
        return f"grid(values=<float32 {nz}x{ny}x{nx}>{source}{normals})"


def grid(values: np.ndarray | mi.TensorXf | None = None, filename: str | None = None,
         normals: str = "smooth", **placement: Any) -> Node:
    """A signed distance grid as a leaf (``sdf_grid``), read as Mitsuba's
    ``sdfgrid`` reads it: the grid spans the unit cube [0, 1]³ of its local
    space, samples at the lattice points (the faces' included), trilinear
    in between; values are distances in those units.

    Parameters:
        values: an array (nz, ny, nx) of signed distances (x fastest, as
            ``mi.VolumeGrid`` holds it; (nz, ny, nx, 1) is taken too), at
            least 2 along each axis, all finite; or
        filename: a Mitsuba volume file (``.vol``) of one channel.
        normals: "smooth" (default) or "analytic", as sdfgrid's ``normals``:
            the shading normal, continuous across cells, or the
            interpolant's gradient, which jumps at cell faces (see the
            module's note on the derivatives of shading).
        placement: optionally ``to_world``, the 4x4 affine map that places
            the unit cube (:func:`mi_sdf.transform`).

    Not exact; Lipschitz bound from the samples (the largest gradient
    norm of the interpolant over its cells, at least 1); its bounds are
    its cube; marched in ray-CSG. In a scene its samples are the
    ``mi.traverse`` tensor ``<shape id>.<path>.values``.

    Example: ``mi_sdf.grid(values=[[[1, 1], [1, -1]], [[1, 1], [1, 1]]], to_world=mi.ScalarTransform4f().scale(2))``
    """
    unknown = set(placement) - {"to_world"}
    if unknown:
        raise TypeError(f"grid(): unknown parameter(s) {sorted(unknown)}; expected "
                        f"['filename', 'normals', 'to_world', 'values']")
    node = Grid(values=values, filename=filename, normals=normals)
    if "to_world" in placement:
        return node.transform(placement["to_world"])
    return node


grid.node_class = Grid
