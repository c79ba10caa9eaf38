"""Writing meshes: PLY through Mitsuba, OBJ and STL through trimesh.

Mitsuba writes PLY itself (``mi.Mesh.write_ply``: binary, with the vertex
normals). The vertices of a mesh's creases come as one copy per side
(:mod:`mi_sdf.core.meshing_creases`), so PLY and OBJ (``vn``) keep sharp
shading there; STL has facet normals only. For OBJ and STL the optional
extra ``mi_sdf[mesh]`` brings trimesh,
a well-kept library whose writers (binary STL, OBJ with normals) and readers
are widely used; tests read the files back with it. Every file is written
to a temporary name and renamed into place (:func:`mi_sdf.apps.output.atomic_path`).
"""

import os
import re

import mitsuba as mi
import numpy as np

from mi_sdf.apps.output import atomic_path

FORMATS = ("ply", "obj", "stl")
SAFE_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]*")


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


def file_stems(ids):
    """Unique file names (without extension) for shapes with these ids, in
    order, decided by the ids alone. An id that is a safe file name (letters,
    digits, ``-``, ``_``, ``.``; not starting with a dot) keeps it; other
    characters become ``_`` (an id cannot name a folder, a hidden file or
    ``..``); a shape without id is ``sdf_<k>``, k its position. Names are
    compared ignoring case (as macOS and Windows file systems do): ids that
    are safe names are served first, then a name already taken gets ``_2``,
    ``_3``, ..."""
    taken, stems, later = set(), [None] * len(ids), []
    for k, shape_id in enumerate(ids):
        if shape_id and SAFE_NAME.fullmatch(shape_id) and shape_id.casefold() not in taken:
            taken.add(shape_id.casefold())
            stems[k] = shape_id
        else:
            later.append(k)
    for k in later:
        stem = re.sub(r"[^A-Za-z0-9_.-]", "_", ids[k] or "").lstrip(".") or f"sdf_{k}"
        unique, n = stem, 1
        while unique.casefold() in taken:
            n += 1
            unique = f"{stem}_{n}"
        taken.add(unique.casefold())
        stems[k] = unique
    return stems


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
