"""Writing meshes: PLY through Mitsuba, OBJ and STL through trimesh.

Mitsuba writes PLY itself (``mi.Mesh.write_ply``: binary, with the vertex
normals). For OBJ and STL the optional extra ``mi_sdf[mesh]`` brings trimesh,
a well-kept library whose writers (binary STL, OBJ with normals) and readers
are widely used; tests read the files back with it. Every file is written
to a temporary name and renamed into place (:func:`mi_sdf.output.atomic_path`).
"""

import os

import mitsuba as mi
import numpy as np

from .output import atomic_path

FORMATS = ("ply", "obj", "stl")


def mesh_arrays(mesh):
    """(vertices (n, 3), triangles (m, 3), vertex normals (n, 3) or None) of
    a ``mi.Mesh``, as numpy arrays."""
    params = mi.traverse(mesh)
    vertices = np.array(params["vertex_positions"], dtype=np.float64).reshape(-1, 3)
    triangles = np.array(params["faces"], dtype=np.int64).reshape(-1, 3)
    normals = None
    if mesh.has_vertex_normals():
        normals = np.array(params["vertex_normals"], dtype=np.float64).reshape(-1, 3)
    return vertices, triangles, normals


def format_of(path):
    """The format a file name asks for (its extension), or ValueError."""
    ext = os.path.splitext(path)[1].lower().lstrip(".")
    if ext not in FORMATS:
        raise ValueError(f"write_mesh(): path {path!r} must end in one of "
                         f"{', '.join('.' + f for f in FORMATS)}")
    return ext


def write_mesh(mesh, path):
    """Write ``mesh`` (a ``mi.Mesh``) to ``path``, the format given by its
    extension (.ply, .obj or .stl); the folder is created if missing."""
    fmt = format_of(path)
    if fmt != "ply":
        try:
            import trimesh
        except ImportError:
            raise ImportError(f"writing .{fmt} needs trimesh: pip install 'mi_sdf[mesh]' "
                              f"(or write .ply, which Mitsuba writes itself)") from None
    with atomic_path(path) as tmp:
        if fmt == "ply":
            mesh.write_ply(tmp)
        else:
            vertices, triangles, normals = mesh_arrays(mesh)
            shape = trimesh.Trimesh(vertices, triangles, vertex_normals=normals,
                                    process=False)
            shape.export(tmp, file_type=fmt)
