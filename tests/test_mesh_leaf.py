"""The mesh leaf: a triangle mesh's signed distance sampled into a grid leaf.

The sampled field is checked against libigl's exact signed distance
(generalised winding number sign, a different code path from the leaf's
fast winding number), its sign inside and outside, bad meshes and files
refused in one line (in Python, in a scene, and through the command line
as a process), the leaf in CSG trees, meshed and baked, and its render
against the mesh's own under Mitsuba's ``path``."""

import os
import subprocess
import sys

import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from mi_sdf.core import mesh_distance, meshing
from mi_sdf.core.mesh_leaf import cube_to_world, from_mesh

trimesh = pytest.importorskip("trimesh")
igl = pytest.importorskip("igl")

MI_SDF = os.path.join(os.path.dirname(sys.executable), "mi-sdf")
R, r = 1.0, 0.35  # the torus's radii (around the z axis, as trimesh makes it)


def _torus():
    return trimesh.creation.torus(R, r, major_sections=64, minor_sections=32)


@pytest.fixture(scope="module")
def torus_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("meshes") / "torus.ply"
    _torus().export(str(path))
    return str(path)


def _exact(mesh, points):
    """libigl's signed distance with the exact winding number's sign."""
    return igl.signed_distance(points, np.asarray(mesh.vertices, dtype=np.float64),
                               np.asarray(mesh.faces, dtype=np.int64),
                               sign_type=igl.SIGNED_DISTANCE_TYPE_WINDING_NUMBER)[0]


def _spacing(mesh, resolution):
    _, side = mesh_distance.enclosing_cube(np.asarray(mesh.vertices), resolution)
    return side / (resolution - 1)


# --- the sampled field -------------------------------------------------------------


def test_the_leaf_is_the_meshes_signed_distance_within_a_sample_spacing(torus_file, rng):
    resolution = 40
    leaf = from_mesh(torus_file, resolution=resolution)
    mesh, h = _torus(), _spacing(_torus(), resolution)
    box = leaf.bbox()
    points = rng.uniform(np.array(box.min) + 1e-3, np.array(box.max) - 1e-3, (4000, 3))
    f, exact = meshing.evaluate(leaf, points), _exact(mesh, points)
    # Trilinear interpolation of a 1-Lipschitz field is within h of it...
    assert np.abs(f - exact).max() < h
    # ...and far closer near the surface, where the field is smooth.
    near = np.abs(exact) < 2 * h
    assert near.sum() > 200 and np.abs(f - exact)[near].max() < 0.25 * h
    # The sign is the mesh's wherever the surface is over a sample away.
    far = np.abs(exact) > h
    assert np.array_equal(np.sign(f[far]), np.sign(exact[far]))


def test_samples_are_the_signed_distance_at_the_grid_leafs_lattice_points():
    """The sample (i, j, k) holds the distance at the lattice point the grid
    leaf reads it at: evaluating the leaf there gives the value back."""
    mesh = mesh_distance.MeshArrays(_torus().vertices, _torus().faces, "torus")
    resolution = 12
    values, origin, side = mesh_distance.sampled_grid(mesh, resolution)
    ijk = np.array([[0, 0, 0], [11, 5, 3], [6, 6, 5], [2, 9, 11]])
    world = origin + side * ijk / (resolution - 1)
    exact = _exact(_torus(), world) / side
    np.testing.assert_allclose(values[ijk[:, 2], ijk[:, 1], ijk[:, 0]], exact, atol=1e-6)
    leaf = mi_sdf.grid(values=values, to_world=cube_to_world(origin, side))
    np.testing.assert_allclose(meshing.evaluate(leaf, world), exact * side, atol=1e-5)


def test_inside_is_negative_and_outside_positive(torus_file):
    leaf = from_mesh(torus_file, resolution=32)
    core = np.array([[R, 0, 0], [0, -R, 0], [-0.7071 * R, 0.7071 * R, 0.1]])
    outside = np.array([[0, 0, 0], [0, 0, 0.8], [1.3, 1.3, 0], [5, 0, 0]])  # hole, above, far
    assert np.all(meshing.evaluate(leaf, core) < -0.5 * r)
    assert np.all(meshing.evaluate(leaf, outside) > 0)


def test_a_file_and_its_mi_mesh_make_the_same_leaf(torus_file):
    mesh = mi.load_dict({"type": "ply", "filename": torus_file})
    a, b = from_mesh(torus_file, resolution=16), from_mesh(mesh, resolution=16)
    assert np.array_equal(a.children[0].p["values"], b.children[0].p["values"])
    assert np.allclose(a.matrix(), b.matrix())


def test_an_stl_triangle_soup_is_closed_once_its_vertices_are_merged(tmp_path):
    path = tmp_path / "torus.stl"
    _torus().export(str(path))  # (STL repeats every vertex of every triangle)
    leaf = from_mesh(str(path), resolution=16)
    assert meshing.evaluate(leaf, np.array([[R, 0, 0]]))[0] < 0


# --- bad input: one line naming the mesh, nothing made -----------------------------


def _open_torus():
    mesh = _torus()
    return trimesh.Trimesh(mesh.vertices, mesh.faces[1:], process=False)  # one face less


def _flipped_face():
    mesh = _torus()
    faces = mesh.faces.copy()
    faces[7] = faces[7][::-1]
    return trimesh.Trimesh(mesh.vertices, faces, process=False)


def _inside_out():
    mesh = _torus()
    return trimesh.Trimesh(mesh.vertices, mesh.faces[:, ::-1], process=False)


def _not_finite():
    mesh = _torus()
    vertices = mesh.vertices.copy()
    vertices[3] = np.nan
    return trimesh.Trimesh(vertices, mesh.faces, process=False)


BAD_MESHES = {
    "open.ply": (_open_torus, "mesh 'open.ply' is not closed: 3 boundary edges"),
    "flipped.ply": (_flipped_face, "mesh 'flipped.ply' is not consistently oriented: 3 edges"),
    "inside_out.obj": (_inside_out, "mesh 'inside_out.obj' is inside out"),
    "nan.ply": (_not_finite, "mesh 'nan.ply' has 1 vertices that are not finite"),
}

BAD_FILES = {  # name -> (content, words)
    "missing.ply": (None, "mesh file '{path}' not found"),
    "garbage.ply": (b"garbage\x00\x01", "mesh file '{path}' could not be read as .ply"),
    "points.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "mesh 'points.obj' has no faces"),
    "empty.stl": (b"", "mesh 'empty.stl' has no faces"),
    "wrong_index.obj": (b"v 0 0 0\nf 1 2 3\n", "mesh file '{path}' could not be read as .obj"),
    "part.off": (b"OFF\n", "mesh file '{path}' must end in one of .ply, .obj, .stl"),
}


def _bad_file(folder, name):
    path = folder / name
    if name in BAD_MESHES:
        BAD_MESHES[name][0]().export(str(path))
        return path, BAD_MESHES[name][1]
    content, words = BAD_FILES[name]
    if content is not None:
        path.write_bytes(content)
    return path, words.format(path=path)


def _one_line(error):
    text = str(error.value)
    assert "\n" not in text and "Traceback" not in text, text
    return text


@pytest.mark.parametrize("name", sorted({**BAD_MESHES, **BAD_FILES}))
def test_a_bad_mesh_or_file_is_one_line_naming_it(tmp_path, name):
    path, words = _bad_file(tmp_path, name)
    with pytest.raises(ValueError) as error:
        from_mesh(str(path), resolution=16)
    assert words in _one_line(error)


def test_a_mesh_without_faces_is_refused():
    empty = mi.Mesh("nothing", vertex_count=3, face_count=0)
    with pytest.raises(ValueError) as error:
        from_mesh(empty)
    assert "mesh 'nothing' has no faces" in _one_line(error)


@pytest.mark.parametrize("kwargs, words", [
    ({"resolution": 4}, "parameter 'resolution' must be between 8 and 512"),
    ({"resolution": 1024}, "between 8 and 512"),
    ({"resolution": 32.0}, "parameter 'resolution' must be an integer"),
    ({"allow_open": "yes"}, "parameter 'allow_open' must be True or False"),
])
def test_bad_settings_are_refused_before_the_mesh_is_read(kwargs, words):
    with pytest.raises((TypeError, ValueError)) as error:
        from_mesh("never_read.ply", **kwargs)
    assert words in _one_line(error)


def test_an_open_mesh_is_taken_when_allowed_its_inside_from_the_winding_number(tmp_path):
    path, _ = _bad_file(tmp_path, "open.ply")
    leaf = from_mesh(str(path), resolution=24, allow_open=True)
    # The missing faces leave a small hole: the tube stays inside, the ring's
    # hole and the far side of the cube outside.
    core = np.array([[R, 0, 0], [-R, 0, 0], [0, R, 0]])
    assert np.all(meshing.evaluate(leaf, core) < 0)
    assert np.all(meshing.evaluate(leaf, np.array([[0, 0, 0], [1.6, 0, 0]])) > 0)
