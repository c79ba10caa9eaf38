"""The mesh leaf: a closed triangle mesh as a grid leaf of its signed distance.

:func:`from_mesh` reads and checks the mesh and samples its signed distance
(:mod:`mi_sdf.core.mesh_distance`, libigl's) on the cube around it; the
samples become a grid leaf (:func:`mi_sdf.core.grid.grid`) placed on that
cube by a uniform scale and a translation, so that the leaf sits where the
mesh does, in the mesh's units, and combines with every node as any leaf.
"""

from __future__ import annotations

import os

import mitsuba as mi
import numpy as np

from mi_sdf.core import mesh_distance, validate
from mi_sdf.core.grid import grid
from mi_sdf.core.node import Node

#: Samples along each side of the cube: at least enough for the margin
#: (mesh_distance.PAD) and a cell of mesh, at most what a build finishes in
#: minutes (512³ samples are 0.5 GiB).
MIN_RESOLUTION, MAX_RESOLUTION = 8, 512
DEFAULT_RESOLUTION = 128


def check_resolution(func, resolution):
    """``resolution`` as an int in [MIN_RESOLUTION, MAX_RESOLUTION], or a
    one-line error naming ``func``."""
    return validate.integer_in_range(func, "parameter 'resolution'", resolution,
                                     MIN_RESOLUTION, MAX_RESOLUTION, "samples", TypeError)


def from_mesh(mesh: str | os.PathLike | mi.Mesh, resolution: int = DEFAULT_RESOLUTION,
              allow_open: bool = False) -> Node:
    """A triangle mesh as a leaf (scene format: ``sdf_mesh``): its signed
    distance sampled on a grid of ``resolution``³ samples over the cube
    around it (2 samples of margin), a grid leaf (:func:`mi_sdf.grid`)
    placed where the mesh is.

    Parameters:
        mesh: a file name (.ply, .obj or .stl, read by trimesh; relative
            names as Mitsuba resolves them) or a ``mi.Mesh``.
        resolution: samples along each side of the cube, 8 to 512
            (default 128); the surface is resolved to about a sample
            spacing (the cube's side / (resolution - 1)).
        allow_open: take a mesh that is not closed or not consistently
            oriented (default False: refused, naming its boundary edges).
            Its inside is then where the generalised winding number
            exceeds 1/2: small holes are bridged, but a surface that
            encloses nothing has no meaningful inside.

    The sign is libigl's fast winding number, the distance its exact
    nearest point. A bound, not exact (a grid leaf); Lipschitz bound from
    the samples. A mesh without faces, with vertices that are not finite,
    open, misoriented or inside out, one that encloses no sample (an open
    mesh facing inwards, or one thinner than a sample spacing), or a file
    missing or unreadable, is a ValueError in one line naming the mesh,
    and nothing is made.

    Example: ``mi_sdf.from_mesh(mi_sdf.torus().to_mesh(resolution=32), resolution=48) - mi_sdf.sphere(radius=0.3, center=(1, 0, 0))``
    """
    func = "from_mesh"
    resolution = check_resolution(func, resolution)
    if not isinstance(allow_open, bool):
        raise TypeError(f"{func}(): parameter 'allow_open' must be True or False, "
                        f"got {allow_open!r}")
    arrays = mesh_distance.read(mesh, func)
    mesh_distance.check(arrays, func, allow_open)
    values, origin, side = mesh_distance.sampled_grid(arrays, resolution)
    mesh_distance.check_encloses(values, arrays, func)
    return grid(values=values, to_world=cube_to_world(origin, side))


def cube_to_world(origin, side) -> np.ndarray:
    """The 4x4 map (double precision) of the unit cube onto the cube at
    ``origin`` of ``side``: world = origin + side · local."""
    m = np.diag([side, side, side, 1.0])
    m[:3, 3] = origin
    return m
