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
    arrays = mesh_distance.MeshArrays(mesh.vertices, mesh.faces, "torus")
    _, side = mesh_distance.enclosing_cube(arrays, resolution)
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


def test_vertices_that_no_face_uses_are_left_out(torus_file):
    mesh = _torus()
    spare = np.array([[np.nan, 0, 0], [50.0, 50.0, 50.0]])
    arrays = mesh_distance.MeshArrays(np.vstack([mesh.vertices, spare]), mesh.faces, "torus")
    mesh_distance.check(arrays, "from_mesh")
    values, origin, side = mesh_distance.sampled_grid(arrays, 12)
    reference = mesh_distance.sampled_grid(
        mesh_distance.MeshArrays(mesh.vertices, mesh.faces, "torus"), 12)
    np.testing.assert_array_equal(values, reference[0])
    assert side == reference[2]


BAD_MESHES = {
    "open.ply": (_open_torus, "mesh 'open.ply' is not closed: 3 boundary edges"),
    "flipped.ply": (_flipped_face, "mesh 'flipped.ply' is not consistently oriented: 3 edges"),
    "inside_out.obj": (_inside_out, "mesh 'inside_out.obj' is inside out"),
    "nan.ply": (_not_finite, "mesh 'nan.ply' has 1 vertex that is not finite"),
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


def test_an_inside_out_mesh_taken_as_open_is_refused_as_enclosing_nothing(tmp_path):
    """allow_open skips the volume test; an inside-out mesh's winding number
    is -1 inside, so no sample would lie inside: refused, not an empty leaf."""
    path = tmp_path / "inside_out.ply"
    _inside_out().export(str(path))
    with pytest.raises(ValueError) as error:
        from_mesh(str(path), resolution=16, allow_open=True)
    assert "from_mesh(): mesh 'inside_out.ply' encloses nothing at resolution 16: " \
        in _one_line(error)


def test_a_mesh_thinner_than_a_sample_spacing_is_refused_as_enclosing_nothing():
    """A closed, outward sliver between samples: no sample inside, one line."""
    sliver = trimesh.creation.box(extents=(1.0, 1.0, 1e-3))
    mesh = mi.Mesh("sliver", vertex_count=len(sliver.vertices), face_count=len(sliver.faces))
    params = mi.traverse(mesh)
    params["vertex_positions"] = np.ravel(sliver.vertices).astype(np.float32)
    params["faces"] = np.ravel(sliver.faces).astype(np.uint32)
    params.update()
    with pytest.raises(ValueError) as error:
        from_mesh(mesh, resolution=8)
    assert "mesh 'sliver' encloses nothing at resolution 8" in _one_line(error)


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


# --- in a scene --------------------------------------------------------------------

#: A mesh leaf drilled by a cylinder, under a constant sky, seen from above.
SCENE = '''<scene version="3.0.0">
  <integrator type="sdf_path"><integer name="max_depth" value="2"/></integrator>
  <sensor type="perspective">
    <transform name="to_world"><lookat origin="0, 0.5, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>
  </sensor>
  <shape type="sdf" id="part">
    <texture type="sdf_difference">
      <texture type="sdf_mesh" id="scan">{mesh}</texture>
      <texture type="sdf_infinite_cylinder"><float name="radius" value="0.2"/>
        <transform name="to_world"><translate x="1"/></transform></texture>
    </texture>
  </shape>
  <emitter type="constant"/>
</scene>'''


def _mesh_properties(filename, resolution=16, extra=""):
    return (f'<string name="filename" value="{filename}"/>'
            f'<integer name="resolution" value="{resolution}"/>{extra}')


def test_sdf_mesh_is_from_mesh_and_finds_its_file_beside_the_scene(tmp_path, monkeypatch):
    _torus().export(str(tmp_path / "torus.ply"))
    (tmp_path / "scene.xml").write_text(SCENE.format(mesh=_mesh_properties(
        "torus.ply", extra='<transform name="to_world"><rotate x="1" angle="90"/></transform>')))
    monkeypatch.chdir(os.path.dirname(tmp_path))  # (not the scene's folder)
    scene = mi.load_file(str(tmp_path / "scene.xml"))
    root = scene.shapes()[0].root
    expected = from_mesh(str(tmp_path / "torus.ply"), resolution=16).rotate((1, 0, 0), 90) \
        - mi_sdf.infinite_cylinder(0.2).translate((1, 0, 0))
    points = np.array([[R, 0, 0], [0, 0, R], [-R, 0, 0], [0, 0.3, 0], [1.0, 0, 0.1]])
    np.testing.assert_allclose(meshing.evaluate(root, points),
                               meshing.evaluate(expected, points), atol=1e-6)
    assert "part.scan.values" in mi.traverse(scene).keys()


def test_a_dict_scene_and_to_dict_carry_the_mesh_leaf(torus_file):
    shape = mi.load_dict({"type": "sdf", "root": {"type": "sdf_mesh", "filename": torus_file,
                                                  "resolution": 12, "allow_open": False}})
    again = mi.load_dict(shape.root.to_dict())  # (the samples travel as a tensor)
    points = np.array([[R, 0, 0], [0, 0, 0], [0.5, 0.5, 0.2]])
    np.testing.assert_allclose(meshing.evaluate(shape.root, points),
                               meshing.evaluate(again.root, points), atol=1e-6)


@pytest.mark.parametrize("properties, words", [
    (_mesh_properties("missing.ply"), "from_mesh(): mesh file 'missing.ply' not found"),
    (_mesh_properties("torus.ply", 4), "parameter 'resolution' must be between 8 and 512"),
    ('<integer name="resolution" value="16"/>', "missing required parameter 'filename'"),
    (_mesh_properties("torus.ply", extra='<float name="radius" value="1"/>'),
     "unknown parameter 'radius'; expected filename, resolution, allow_open"),
    (_mesh_properties("torus.ply", extra='<texture type="sdf_sphere"/>'),
     "takes no child nodes"),
])
def test_a_bad_sdf_mesh_element_is_named_with_its_problem(tmp_path, properties, words):
    _torus().export(str(tmp_path / "torus.ply"))
    (tmp_path / "scene.xml").write_text(SCENE.format(mesh=properties))
    with pytest.raises(RuntimeError) as error:
        mi.load_file(str(tmp_path / "scene.xml"))
    assert "SceneError: sdf_mesh 'scan': " in str(error.value) and words in str(error.value)


@pytest.mark.parametrize("leaf, words", [
    ({"type": "sdf_grid", "filename": "x.vol", "normal": "smooth"},
     "sdf_grid 'root': unknown parameter 'normal'; expected values, filename, normals, "
     "to_world"),
    ({"type": "sdf_mesh", "filename": "x.ply", "radius": 1.0},
     "sdf_mesh 'root': unknown parameter 'radius'; expected filename, resolution, "
     "allow_open, to_world"),
])
def test_a_leaf_from_data_with_an_unknown_parameter_names_the_valid_ones(leaf, words):
    with pytest.raises(RuntimeError) as error:
        mi.load_dict({"type": "sdf", "root": leaf})
    assert f"SceneError: {words}" in str(error.value)


@pytest.mark.parametrize("module", ["trimesh", "igl"])
def test_an_sdf_mesh_without_the_mesh_extra_names_what_to_install(tmp_path, monkeypatch,
                                                                  module):
    import builtins
    real_import = builtins.__import__

    def failing_import(name, *args, **kwargs):
        if name == module:
            raise ImportError(f"No module named '{module}'")
        return real_import(name, *args, **kwargs)
    _torus().export(str(tmp_path / "torus.ply"))
    (tmp_path / "scene.xml").write_text(SCENE.format(mesh=_mesh_properties("torus.ply")))
    monkeypatch.setattr(builtins, "__import__", failing_import)
    with pytest.raises(RuntimeError) as error:
        mi.load_file(str(tmp_path / "scene.xml"))
    assert "SceneError: sdf_mesh 'scan': " in str(error.value)
    assert "pip install 'mi_sdf[mesh]'" in str(error.value)


def _cli(args, cwd):
    command = [MI_SDF] if os.path.exists(MI_SDF) else [sys.executable, "-m", "mi_sdf.apps.cli"]
    return subprocess.run(command + args, capture_output=True, text=True, timeout=300, cwd=cwd)


@pytest.mark.parametrize("name", ["missing.ply", "garbage.ply", "open.ply", "points.obj"])
@pytest.mark.slow
def test_the_command_line_reports_a_bad_mesh_in_one_line_and_writes_nothing(tmp_path, name):
    path, words = _bad_file(tmp_path, name)
    (tmp_path / "scene.xml").write_text(SCENE.format(mesh=_mesh_properties(path.name)))
    result = _cli(["render", "scene.xml", "-o", "out.exr"], cwd=tmp_path)
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert "scene.xml" in lines[0] and words.replace(str(path), path.name) in lines[0]
    assert not (tmp_path / "out.exr").exists()


# --- in trees, traced, meshed and baked --------------------------------------------


def _rays(rng, n=300):
    origins = np.column_stack([rng.uniform(-1.4, 1.4, n), rng.uniform(-1.4, 1.4, n),
                               np.full(n, 4.0)])
    return mi.Ray3f(mi.Point3f(*origins.T.astype(np.float32)), mi.Vector3f(0.05, -0.2, -1))


def test_traced_the_leaf_is_hit_where_the_mesh_is(torus_file, rng):
    mesh = mi.load_dict({"type": "ply", "filename": torus_file})
    resolution = 48
    leaf, h = from_mesh(mesh, resolution=resolution), _spacing(_torus(), resolution)
    ray = _rays(rng)
    ours = mi_sdf.trace(leaf, ray)
    theirs = mi.load_dict({"type": "scene", "m": mesh}).ray_intersect(ray)
    hit, valid = np.array(ours.hit, dtype=bool), np.array(theirs.is_valid(), dtype=bool)
    assert valid.sum() > 100
    # Rays grazing the surface may pass on one side and hit on the other.
    grazing = np.abs(np.array(theirs.wi.z)) < 0.2
    assert np.array_equal(hit[~grazing], valid[~grazing])
    both = hit & valid & ~grazing
    # (The field is within h/4 of the distance near the surface: the hit
    # moves by that over the cosine of the ray and the normal.)
    assert np.abs(np.array(ours.t)[both] - np.array(theirs.t)[both]).max() < 0.25 * h


@pytest.mark.parametrize("combine", ["difference", "smooth union", "intersection",
                                     "twist", "offset", "shell", "transform"])
def test_the_leaf_combines_with_every_kind_of_node(torus_file, combine, rng):
    leaf = from_mesh(torus_file, resolution=32)
    tree = {"difference": lambda: leaf - mi_sdf.sphere(0.4, center=(R, 0, 0)),
            "smooth union": lambda: mi_sdf.smooth_union(leaf, mi_sdf.box((0.2, 0.2, 0.8)), 0.1),
            "intersection": lambda: leaf & mi_sdf.plane((0, 1, 0), 0.2),
            "twist": lambda: mi_sdf.twist(leaf, 30),
            "offset": lambda: leaf.offset(0.05),
            "shell": lambda: leaf.shell(0.03),
            "transform": lambda: leaf.rotate((1, 0, 0), 90).scale(0.7)}[combine]()
    ray = _rays(rng)
    result = mi_sdf.trace(tree, ray)
    hit = np.array(result.hit, dtype=bool)
    assert hit.sum() > 30
    f = np.array(tree.eval(ray(result.t)))[hit]
    assert np.abs(f).max() < 5e-3, combine


def test_to_mesh_of_a_tree_with_a_mesh_leaf_is_closed_and_keeps_its_volume(torus_file):
    leaf = from_mesh(torus_file, resolution=48)
    mesh = trimesh.Trimesh(*_arrays(leaf.to_mesh(resolution=48)), process=True)
    assert mesh.is_watertight and mesh.volume == pytest.approx(_torus().volume, rel=0.02)
    drilled = leaf - mi_sdf.infinite_cylinder(0.2).translate((R, 0, 0))
    cut = trimesh.Trimesh(*_arrays(drilled.to_mesh(resolution=48)), process=True)
    assert cut.is_watertight and cut.volume < mesh.volume - 0.05


def _arrays(mesh):
    params = mi.traverse(mesh)
    return (np.array(params["vertex_positions"]).reshape(-1, 3),
            np.array(params["faces"]).reshape(-1, 3))


#: Loads and renders a scene file in a Python that never imports mi_sdf.
PLAIN_MITSUBA = '''
import sys
import mitsuba as mi
import numpy as np
mi.set_variant("llvm_ad_rgb")
image = np.array(mi.render(mi.load_file(sys.argv[1]), seed=3))
assert not any(m.startswith("mi_sdf") for m in sys.modules), "mi_sdf was imported"
print(image.mean())
'''


@pytest.mark.parametrize("route", ["mesh", "sdfgrid"])
@pytest.mark.slow
def test_baking_and_meshing_a_scene_with_a_mesh_leaf(tmp_path, route):
    _torus().export(str(tmp_path / "torus.ply"))
    scene = tmp_path / "scene.xml"
    scene.write_text(SCENE.format(mesh=_mesh_properties("torus.ply", 32)).replace(
        'value="8"', 'value="24"'))
    out = tmp_path / "baked" / "scene.xml"
    result = _cli(["bake", "scene.xml", "-o", str(out), "--as", route, "--resolution", "96"],
                  cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    plain = subprocess.run([sys.executable, "-c", PLAIN_MITSUBA, str(out)], capture_output=True,
                           text=True, timeout=300, env={**os.environ, "PYTHONPATH": ""})
    assert plain.returncode == 0, plain.stderr[-2000:]
    reference = np.array(mi.render(mi.load_file(str(scene)), seed=3)).mean()
    assert float(plain.stdout) == pytest.approx(reference, rel=0.02)
    if route == "mesh":
        result = _cli(["mesh", "scene.xml", "-o", "meshes", "--resolution", "32"], cwd=tmp_path)
        assert result.returncode == 0, result.stderr
        meshed = tmp_path / "meshes" / "part.ply"
        v, f = _arrays(mi.load_dict({"type": "ply", "filename": str(meshed)}))
        assert trimesh.Trimesh(v, f).is_watertight


# --- rendered against the mesh itself ----------------------------------------------


def _render_pair(obj, integrator, coverage=False):
    """(mean brightness image, coverage image) of ``obj`` tilted towards the
    camera: lit by a sky and a sun (3 bounces), and black under a white sky
    seen directly (one minus the image: the share of each pixel it covers)."""
    T = mi.ScalarTransform4f
    colour = [0.0] * 3 if coverage else [0.7, 0.5, 0.3]
    scene = {"type": "scene",
             "integrator": {"type": integrator, "max_depth": 1 if coverage else 3},
             "sensor": {"type": "perspective", "fov": 35,
                        "to_world": T().look_at(origin=[0, 0.5, 5], target=[0, 0, 0], up=[0, 1, 0]),
                        "film": {"type": "hdrfilm", "width": 48, "height": 48,
                                 "rfilter": {"type": "box"}},
                        "sampler": {"type": "independent", "sample_count": 64}},
             "sky": {"type": "constant",
                     "radiance": {"type": "rgb", "value": [1.0 if coverage else 0.4] * 3}},
             "obj": {**obj, "bsdf": {"type": "diffuse",
                                     "reflectance": {"type": "rgb", "value": colour}}}}
    if not coverage:
        scene["sun"] = {"type": "directional", "direction": [-0.4, -1, -0.5],
                        "irradiance": {"type": "rgb", "value": [3.0] * 3}}
    image = np.array(mi.render(mi.load_dict(scene), seed=1), dtype=np.float64)
    return 1.0 - image[..., 0] if coverage else image


@pytest.mark.parametrize("scale, agrees", [(1.0, True), (1.02, False)])
@pytest.mark.slow
def test_the_leaf_renders_within_one_percent_of_the_mesh_under_path(tmp_path, scale, agrees):
    """Same seeds, so that sdf_path and path draw the same camera rays: what
    differs is the surface. A leaf of the mesh scaled by 2 % must fail."""
    tilt = mi.ScalarTransform4f().rotate([1, 0, 0], -60)
    mesh = {"type": "ply", "filename": str(tmp_path / "torus.ply"), "to_world": tilt}
    _torus().export(mesh["filename"])
    scaled = _torus().apply_scale(scale)
    scaled.export(str(tmp_path / "scaled.ply"))
    leaf = from_mesh(str(tmp_path / "scaled.ply"), resolution=64).transform(tilt).to_dict()
    image, reference = _render_pair(leaf, "sdf_path"), _render_pair(mesh, "path")
    cover, reference_cover = (_render_pair(leaf, "sdf_path", True),
                              _render_pair(mesh, "path", True))
    brightness = abs(image.mean() / reference.mean() - 1)
    silhouette = np.abs(cover - reference_cover).sum() / reference_cover.sum()
    assert (brightness < 0.01 and silhouette < 0.01) == agrees, (brightness, silhouette)


def test_a_misspelt_sdf_mesh_is_pointed_to_it(tmp_path, capsys):
    from mi_sdf.apps import cli
    (tmp_path / "scene.xml").write_text(SCENE.format(mesh="").replace(
        'type="sdf_mesh"', 'type="sdf_mesj"'))
    assert cli.main(["render", str(tmp_path / "scene.xml"), "-o", str(tmp_path / "x.exr")]) != 0
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "did you mean sdf_mesh?" in lines[0]
    assert "sdf_mesh," in lines[0]  # among the valid node types


@pytest.mark.slow
def test_max_error_holds_at_the_vertices_of_a_mesh_leaf_tree():
    """Dual contouring can place a vertex off a sampled field's surface
    (at a feature of its interpolant) while every face centre is within the
    bound: ``max_error`` is met at the vertices too."""
    part = (mi_sdf.box(half_extents=(0.75, 0.75, 0.75)) & mi_sdf.sphere(radius=1.0)) - \
        mi_sdf.union(*[mi_sdf.infinite_cylinder(radius=0.42).rotate(axis, 90)
                       for axis in ((0, 1, 0), (1, 0, 0), (0, 0, 1))])
    leaf = mi_sdf.from_mesh(part.to_mesh(max_error=0.002), resolution=64).rotate((1, 0, 0), 90) \
        - mi_sdf.sphere(0.3, center=(0.7, 0.7, 0.7))
    vertices, triangles, _ = meshing.contour(leaf, max_error=0.003, adaptive=False)
    assert np.abs(meshing.evaluate(leaf, vertices)).max() <= 0.003
    assert meshing.face_error(leaf, vertices, triangles).max() <= 0.003
