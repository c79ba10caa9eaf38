"""Mesh files, ``mi-sdf mesh`` and ``mi-sdf bake`` as a user meets them: the
files read back by Mitsuba and trimesh, the commands as processes, and the
baked scene rendered by a Python that never imports mi_sdf."""

import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from mi_sdf.apps import cli
from mi_sdf.apps.mesh_files import mesh_arrays, write_mesh
from mi_sdf.core import meshing

from conftest import SCENES
from test_meshing import carved_corner, signed_volume

MI_SDF = os.path.join(os.path.dirname(sys.executable), "mi-sdf")
TIMEOUT = 300

#: A CSG part (the default scene's) under a sky and an area light, on a floor.
SCENE = '''<scene version="3.0.0">
  <default name="spp" value="64"/>
  <integrator type="{integrator}"><integer name="max_depth" value="3"/></integrator>
  <sensor type="perspective">
    <float name="fov" value="35"/>
    <transform name="to_world"><lookat origin="2.4, 1.8, 2.7" target="0, 0, 0" up="0, 1, 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
    <film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="32"/>
      <rfilter type="box"/></film>
  </sensor>
  <bsdf type="diffuse" id="red"><rgb name="reflectance" value="0.75, 0.15, 0.1"/></bsdf>
  <shape type="sdf" id="part">
    <texture type="sdf_difference">
      <texture type="sdf_intersection">
        <texture type="sdf_box"><vector name="half_extents" value="0.75, 0.75, 0.75"/></texture>
        <texture type="sdf_sphere"><float name="radius" value="1.0"/></texture>
      </texture>
      <texture type="sdf_infinite_cylinder"><float name="radius" value="0.42"/></texture>
    </texture>
    <ref id="red"/>
  </shape>
  <shape type="rectangle" id="floor">
    <transform name="to_world"><rotate x="1" angle="-90"/><scale value="6"/><translate y="-0.75"/></transform>
    <bsdf type="diffuse"/>
  </shape>
  <shape type="rectangle">
    <transform name="to_world"><rotate x="1" angle="90"/><translate x="1" y="3" z="1"/></transform>
    <emitter type="area"><rgb name="radiance" value="5, 5, 5"/></emitter>
  </shape>
  <emitter type="constant"><rgb name="radiance" value="0.3, 0.35, 0.4"/></emitter>
</scene>'''

#: Loads and renders a scene file in a Python that never imports mi_sdf.
PLAIN_MITSUBA = '''
import sys
import mitsuba as mi
import numpy as np
mi.set_variant("llvm_ad_rgb")
scene = mi.load_file(sys.argv[1])
image = np.array(mi.render(scene, seed=int(sys.argv[2])))
assert not any(m.startswith("mi_sdf") for m in sys.modules), "mi_sdf was imported"
print(type(scene.integrator()).__name__, scene.integrator().class_name(), image.mean())
'''


def _command():
    return [MI_SDF] if os.path.exists(MI_SDF) else [sys.executable, "-m", "mi_sdf.apps.cli"]


def _run(args):
    return subprocess.run(_command() + args, capture_output=True, text=True, timeout=TIMEOUT)


def _scene(folder, integrator="sdf_path"):
    path = folder / "part.xml"
    path.write_text(SCENE.format(integrator=integrator))
    return path


def _plain_render(path, seed=3):
    out = subprocess.run([sys.executable, "-c", PLAIN_MITSUBA, str(path), str(seed)],
                         capture_output=True, text=True, timeout=TIMEOUT,
                         env={**os.environ, "PYTHONPATH": ""})
    assert out.returncode == 0, out.stderr[-2000:]
    kind, name, mean = out.stdout.split()
    return name, float(mean)


# --- writers -----------------------------------------------------------------------


def test_ply_round_trips_through_mitsuba(tmp_path):
    mesh = carved_corner().to_mesh(resolution=12)
    path = tmp_path / "new" / "part.ply"  # the folder is created
    write_mesh(mesh, str(path))
    back = mi.load_dict({"type": "ply", "filename": str(path)})
    v0, f0, n0 = mesh_arrays(mesh)
    v1, f1, n1 = mesh_arrays(back)
    assert np.array_equal(f0, f1)
    assert np.allclose(v0, v1, atol=1e-6) and np.allclose(n0, n1, atol=1e-6)
    assert os.listdir(path.parent) == ["part.ply"]  # no temporary left


@pytest.mark.parametrize("fmt", ["obj", "stl"])
def test_obj_and_stl_round_trip_through_trimesh(tmp_path, fmt):
    trimesh = pytest.importorskip("trimesh")
    mesh = carved_corner().to_mesh(resolution=12)
    path = tmp_path / f"part.{fmt}"
    write_mesh(mesh, str(path))
    back = trimesh.load(str(path), force="mesh")
    v, f, n = mesh_arrays(mesh)
    assert len(back.faces) == len(f)
    # Split along its creases, the mesh is closed by position.
    back.merge_vertices(merge_tex=True, merge_norm=True)
    assert back.is_watertight and back.is_winding_consistent
    assert back.volume == pytest.approx(signed_volume(v, f), rel=1e-5)
    if fmt == "obj":  # (OBJ keeps the vertex normals, a crease's copies each their own)
        lines = path.read_text().splitlines()
        vn = np.array([line.split()[1:] for line in lines if line.startswith("vn ")], float)
        assert np.allclose(vn, n, atol=1e-5)


def test_unknown_extension_is_refused_and_writes_nothing(tmp_path):
    with pytest.raises(ValueError, match=r"\.ply"):
        write_mesh(mi_sdf.sphere().to_mesh(resolution=8), str(tmp_path / "part.xyz"))
    assert os.listdir(tmp_path) == []


# --- mi-sdf mesh -------------------------------------------------------------------


@pytest.mark.slow
def test_mesh_command_writes_one_file_per_sdf_shape(tmp_path):
    out = tmp_path / "meshes" / "deep"
    result = _run(["mesh", os.path.join(SCENES, "smooth_blend.xml"), "-o", str(out),
                   "--resolution", "24"])
    assert result.returncode == 0, result.stderr
    assert sorted(os.listdir(out)) == ["blend.ply", "carved.ply"]
    mesh = mi.load_dict({"type": "ply", "filename": str(out / "carved.ply")})
    v, f, _ = mesh_arrays(mesh)
    assert signed_volume(v, f) > 0
    assert "wrote" in result.stdout and result.stderr == ""


@pytest.mark.parametrize("args, words, status", [
    (["--resolution", "3"], "between 4 and 4096", 2),
    (["--resolution", "1.5"], "integer", 2),
    (["--format", "step"], "invalid choice", 2),
    (["--resolution", "16", "--max-error", "0.01"], "not allowed with argument", 2),
    (["--max-error", "-0.01"], "positive distance", 2),
])
@pytest.mark.slow
def test_mesh_command_refuses_bad_options(tmp_path, args, words, status):
    result = _run(["mesh", os.path.join(SCENES, "default.xml"), "-o", str(tmp_path / "m")]
                  + args)
    assert result.returncode == status
    assert words in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "m").exists()


#: The CSG part of SCENE, as a tree.
PART = (mi_sdf.box(half_extents=(0.75, 0.75, 0.75)) & mi_sdf.sphere(radius=1.0)) - \
    mi_sdf.infinite_cylinder(radius=0.42)


@pytest.mark.slow
def test_mesh_and_bake_take_a_max_error(tmp_path):
    """--max-error E: an adaptive mesh, every vertex and face centre within
    E of the surface, in fewer triangles than the uniform mesh it comes
    from (the coarsest that meets E); bake's meshes too, and an sdfgrid
    refuses it in one line."""
    scene, error = _scene(tmp_path), 0.004
    result = _run(["mesh", str(scene), "-o", str(tmp_path / "m"), "--max-error", str(error)])
    assert result.returncode == 0, result.stderr
    baked = tmp_path / "baked" / "part.xml"
    result = _run(["bake", str(scene), "-o", str(baked), "--max-error", str(error)])
    assert result.returncode == 0, result.stderr
    _, uniform, _ = meshing.contour(PART, max_error=error, adaptive=False)
    for path in (tmp_path / "m" / "part.ply", baked.parent / "part_files" / "part.ply"):
        v, f, _ = mesh_arrays(mi.load_dict({"type": "ply", "filename": str(path)}))
        centres = v[f].mean(axis=1)
        assert np.abs(meshing.evaluate(PART, np.concatenate([v, centres]))).max() <= error
        assert len(f) < 0.8 * len(uniform) and signed_volume(v, f) > 0
    result = _run(["bake", str(scene), "-o", str(tmp_path / "g.xml"), "--as", "sdfgrid",
                   "--max-error", str(error)])
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "--max-error" in result.stderr and not (tmp_path / "g.xml").exists()


def test_mesh_command_on_a_scene_without_sdf_shapes(tmp_path, capsys):
    path = tmp_path / "plain.xml"
    path.write_text('<scene version="3.0.0"><shape type="sphere"/></scene>')
    rc = cli.main(["mesh", str(path), "-o", str(tmp_path / "m")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "no sdf shapes" in err[0] and str(path) in err[0]
    assert not (tmp_path / "m").exists()


# --- mi-sdf bake -------------------------------------------------------------------


@pytest.mark.parametrize("route, resolution, shape_type", [
    ("mesh", 48, "ply"), ("sdfgrid", 128, "sdfgrid"),
])
@pytest.mark.slow
def test_baked_scene_renders_in_plain_mitsuba_like_the_sdf(tmp_path, route, resolution,
                                                           shape_type):
    scene = _scene(tmp_path)
    out = tmp_path / "baked" / "part.xml"
    result = _run(["bake", str(scene), "-o", str(out), "--as", route,
                   "--resolution", str(resolution)])
    assert result.returncode == 0, result.stderr
    root = ET.parse(out).getroot()
    shapes = {e.get("id"): e for e in root.iter("shape")}
    assert shapes["part"].get("type") == shape_type
    assert shapes["part"].find("ref").get("id") == "red"  # the BSDF carries over
    assert root.find("integrator").get("type") == "path"
    assert root.find("integrator/integer").get("value") == "3"  # same settings
    ours = {"sdf", "sdf_path", "sdf_aov", "sdf_prb"}
    assert not [e for e in root.iter() if e.get("type") in ours
                or (e.get("type") or "").startswith("sdf_")]

    name, baked = _plain_render(out)
    assert name == "PathIntegrator"
    reference = np.array(mi.render(mi.load_file(str(scene)), seed=3)).mean()
    assert baked == pytest.approx(reference, rel=0.01)


@pytest.mark.slow
def test_bake_maps_sdf_aov_to_mitsubas_aov(tmp_path):
    scene = tmp_path / "aov.xml"
    scene.write_text(SCENE.format(integrator="sdf_aov").replace(
        '<integer name="max_depth" value="3"/>', '<string name="aovs" value="depth,iterations"/>'))
    out = tmp_path / "aov_baked.xml"
    result = _run(["bake", str(scene), "-o", str(out), "--resolution", "16"])
    assert result.returncode == 0, result.stderr
    assert "iterations" in result.stdout  # said what it leaves out
    integrator = ET.parse(out).getroot().find("integrator")
    assert integrator.get("type") == "aov"
    assert integrator.find("string").get("value") == "depth:depth"
    name, _ = _plain_render(out)
    assert name == "AOVIntegrator"


@pytest.mark.slow
def test_bake_refuses_bad_input(tmp_path):
    scene = _scene(tmp_path)
    result = _run(["bake", str(scene), "-o", str(tmp_path / "out.txt")])
    assert result.returncode == 2 and ".xml" in result.stderr
    plain = tmp_path / "plain.xml"
    plain.write_text('<scene version="3.0.0"><shape type="sphere"/></scene>')
    result = _run(["bake", str(plain), "-o", str(tmp_path / "out.xml")])
    assert result.returncode == 2 and "no sdf shapes" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert sorted(os.listdir(tmp_path)) == ["part.xml", "plain.xml"]


def test_sdfgrid_follows_mitsubas_grid_convention(tmp_path):
    """Two off-centre balls (no symmetry swaps x and z) baked to a .vol file
    and loaded by Mitsuba's sdfgrid are hit where they are (the [z, y, x]
    order, the [0,1]^3 cube mapped by to_world)."""
    from mi_sdf.apps.bake import grid_samples, write_grid
    node = (mi_sdf.sphere(radius=0.4, center=(0.5, 0.2, -0.3))
            | mi_sdf.sphere(radius=0.2, center=(1.2, 0.2, -0.3)))
    values, to_world = grid_samples(node, 48)
    path = tmp_path / "ball.vol"
    write_grid(values, str(path))
    scene = mi.load_dict({"type": "scene", "ball": {
        "type": "sdfgrid", "filename": str(path), "to_world": to_world}})
    for origin, direction, t in [((0.5, 0.2, 3.0), (0, 0, -1), 3.3 - 0.4),
                                 ((-3.0, 0.2, -0.3), (1, 0, 0), 3.5 - 0.4),
                                 ((0.5, 3.0, -0.3), (0, -1, 0), 2.8 - 0.4),
                                 ((1.2, 0.2, 3.0), (0, 0, -1), 3.3 - 0.2)]:
        hit = scene.ray_intersect(mi.Ray3f(mi.Point3f(origin), mi.Vector3f(direction)))
        assert bool(hit.is_valid()[0])
        assert float(hit.t[0]) == pytest.approx(t, abs=0.01)


def test_mesh_command_refuses_two_scenes_writing_one_file(tmp_path, capsys):
    a, b = tmp_path / "a.xml", tmp_path / "b.xml"
    for path in (a, b):
        path.write_text(SCENE.format(integrator="sdf_path"))
    rc = cli.main(["mesh", str(a), str(b), "-o", str(tmp_path / "m"), "--resolution", "8"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "both have an sdf shape 'part'" in err[0]
    assert os.listdir(tmp_path / "m") == ["part.ply"]  # the first scene's, not overwritten


@pytest.mark.slow
def test_bake_keeps_an_sdf_area_light(tmp_path):
    """An emitting sdf ball over a floor: the baked mesh keeps the emitter
    and lights the floor as the sdf shape does; sdfgrid (which Mitsuba does
    not let emit) is refused with the reason."""
    scene = tmp_path / "lamp.xml"
    scene.write_text(SCENE.format(integrator="sdf_path").replace(
        '<ref id="red"/>', '<ref id="red"/><emitter type="area">'
        '<rgb name="radiance" value="4, 4, 4"/></emitter>'))
    out = tmp_path / "lamp_baked.xml"
    result = _run(["bake", str(scene), "-o", str(out), "--resolution", "48"])
    assert result.returncode == 0, result.stderr
    part = {e.get("id"): e for e in ET.parse(out).getroot().iter("shape")}["part"]
    assert part.find("emitter").get("type") == "area"
    _, baked = _plain_render(out)
    reference = np.array(mi.render(mi.load_file(str(scene)), seed=3)).mean()
    assert baked == pytest.approx(reference, rel=0.01)
    result = _run(["bake", str(scene), "-o", str(tmp_path / "g.xml"), "--as", "sdfgrid"])
    assert result.returncode == 2 and "cannot be an area emitter" in result.stderr


#: A ball of fog (a null BSDF around a homogeneous medium) under a sky, for
#: sdf_volpath; max_depth is left to the default.
FOG = '''<scene version="3.0.0">
  <integrator type="sdf_volpath"/>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 0.5, 3.5" target="0, 0, 0" up="0, 1, 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="64"/></sampler>
    <film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="32"/>
      <rfilter type="box"/></film>
  </sensor>
  <shape type="sdf" id="{first}">
    <texture type="sdf_sphere"><float name="radius" value="1.0"/></texture>
    <bsdf type="null"/>
    <medium type="homogeneous" name="interior">
      <float name="sigma_t" value="3"/><rgb name="albedo" value="0.9, 0.6, 0.3"/>
    </medium>
  </shape>
  {second}
  <shape type="rectangle">
    <transform name="to_world"><rotate x="1" angle="90"/><translate y="2.5"/></transform>
    <emitter type="area"><rgb name="radiance" value="4, 4, 4"/></emitter>
  </shape>
  <emitter type="constant"><rgb name="radiance" value="0.3, 0.35, 0.4"/></emitter>
</scene>'''


@pytest.mark.slow
def test_bake_keeps_the_medium_of_an_sdf_fog_ball(tmp_path):
    """A fog ball baked as a mesh keeps its interior medium, and sdf_volpath
    becomes volpath with the same (default) depth: plain Mitsuba renders it
    as sdf_volpath renders the sdf shape."""
    scene = tmp_path / "fog.xml"
    scene.write_text(FOG.format(first="fog", second=""))
    out = tmp_path / "fog_baked.xml"
    result = _run(["bake", str(scene), "-o", str(out), "--resolution", "48"])
    assert result.returncode == 0, result.stderr
    root = ET.parse(out).getroot()
    fog = {e.get("id"): e for e in root.iter("shape")}["fog"]
    assert fog.find("medium").get("name") == "interior"
    assert root.find("integrator").get("type") == "volpath"
    assert root.find("integrator/integer[@name='max_depth']").get("value") == "6"
    name, baked = _plain_render(out)
    assert name == "VolumetricPathIntegrator"
    reference = np.array(mi.render(mi.load_file(str(scene)), seed=3)).mean()
    assert baked == pytest.approx(reference, rel=0.01)


LAMP = '''<shape type="sdf" id="b">
    <texture type="sdf_sphere"><float name="radius" value="0.3"/><point name="center" value="0, 1.5, 0"/></texture>
    <emitter type="area"><rgb name="radiance" value="2, 2, 2"/></emitter>
  </shape>'''


def _refuse_b(monkeypatch):
    """Meshing shape 'b' fails (as it would on running out of memory)."""
    to_mesh = mi_sdf.core.node.Node.to_mesh

    def failing(self, *args, name="sdf", **kwargs):
        if name == "b":
            raise MemoryError("cannot mesh b")
        return to_mesh(self, *args, name=name, **kwargs)
    monkeypatch.setattr(mi_sdf.core.node.Node, "to_mesh", failing)


@pytest.mark.parametrize("command, options, fails", [
    ("bake", ["--as", "sdfgrid"], None),  # b emits: refused
    ("bake", [], _refuse_b),
    ("mesh", [], _refuse_b),
])
def test_a_refused_shape_leaves_no_file_and_no_folder(tmp_path, monkeypatch, capsys,
                                                      command, options, fails):
    """Shapes a and b, b refused after a was done: nothing is written, not
    even the output folder."""
    scene = tmp_path / "two.xml"
    scene.write_text(FOG.format(first="a", second=LAMP).replace(
        'type="sdf_volpath"', 'type="sdf_path"'))
    if fails:
        fails(monkeypatch)
    out = tmp_path / "out" / ("two.xml" if command == "bake" else "meshes")
    rc = cli.main([command, str(scene), "-o", str(out), "--resolution", "16"] + options)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == (2 if command == "bake" and not fails else 1) and len(err) == 1
    assert ("cannot mesh b" if fails else "sdf shape 'b' emits light") in err[0]
    assert sorted(os.listdir(tmp_path)) == ["two.xml"]


# --- file names and re-bakes -------------------------------------------------------

#: sdf shapes whose ids would collide as file names: none (sdf_<k>), an
#: explicit 'sdf_0', 'a/b' (not a file name) and 'a_b'; 'Part' and 'part',
#: 'widget' and 'Widget' differ only in case. The boxes are the shapes whose
#: own id is a file name ('sdf_0', 'Widget' is not: 'widget' came first).
NAMES = '''<scene version="3.0.0">
  <shape type="sdf"><texture type="sdf_sphere" name="sdf"/></shape>
  <shape type="sdf" id="a/b"><texture type="sdf_sphere" name="sdf"/></shape>
  <shape type="sdf" id="sdf_0"><texture type="sdf_box" name="sdf"/></shape>
  <shape type="sdf" id="a_b"><texture type="sdf_box" name="sdf"/></shape>
  <shape type="sdf" id="Part"><texture type="sdf_box" name="sdf"/></shape>
  <shape type="sdf" id="part"><texture type="sdf_sphere" name="sdf"/></shape>
  <shape type="sdf" id="widget"><texture type="sdf_box" name="sdf"/></shape>
  <shape type="sdf" id="Widget"><texture type="sdf_sphere" name="sdf"/></shape>
  <shape type="sdf" id="../up"><texture type="sdf_sphere" name="sdf"/></shape>
</scene>'''


def test_file_stems_are_unique_safe_and_keep_valid_ids():
    from mi_sdf.apps.mesh_files import file_stems
    ids = ["", "a/b", "sdf_0", "a_b", "Part", "part", "../up", ".hidden", "a_b_2",
           "widget", "Widget", "A/B"]
    stems = file_stems(ids)
    # Valid ids keep their name, whatever comes before them; the others are
    # made safe and numbered after them; case does not tell names apart.
    assert stems == ["sdf_0_2", "a_b_3", "sdf_0", "a_b", "Part", "part_2", "_up", "hidden",
                     "a_b_2", "widget", "Widget_2", "A_B_4"]
    assert len({s.casefold() for s in stems}) == len(stems)
    assert file_stems(ids) == stems  # decided by the ids alone


def test_mesh_command_gives_colliding_ids_distinct_files(tmp_path, capsys):
    scene = tmp_path / "names.xml"
    scene.write_text(NAMES)
    out = tmp_path / "m"
    assert cli.main(["mesh", str(scene), "-o", str(out), "--resolution", "8"]) == 0
    files = {"sdf_0_2": False, "a_b_2": False, "sdf_0": True, "a_b": True, "Part": True,
             "part_2": False, "widget": True, "Widget_2": False, "_up": False}
    assert sorted(os.listdir(out)) == sorted(f"{stem}.ply" for stem in files)
    assert sorted(os.listdir(tmp_path)) == ["m", "names.xml"]  # nothing outside -o
    for stem, box in files.items():  # each file holds its own shape
        v, _, _ = mesh_arrays(mi.load_dict({"type": "ply", "filename": str(out / f"{stem}.ply")}))
        # On a cube every vertex has a coordinate of +-1; on a sphere not.
        assert (np.abs(v).max(axis=1).min() > 0.99) == box, stem


#: Two sdf shapes, then one of them removed.
TWO = '''<scene version="3.0.0">
  <shape type="sdf" id="ball"><texture type="sdf_sphere" name="sdf"/></shape>
  {second}
</scene>'''


def test_rebake_removes_the_files_of_shapes_that_are_gone(tmp_path, capsys):
    scene, out = tmp_path / "two.xml", tmp_path / "baked" / "two.xml"
    files = tmp_path / "baked" / "two_files"
    scene.write_text(TWO.format(second='<shape type="sdf" id="cube">'
                                       '<texture type="sdf_box" name="sdf"/></shape>'))
    assert cli.main(["bake", str(scene), "-o", str(out), "--resolution", "8"]) == 0
    assert sorted(os.listdir(files)) == sorted(["ball.ply", "bake-manifest.json", "cube.ply"])
    (files / "notes.txt").write_text("the user's own file")
    scene.write_text(TWO.format(second=""))
    assert cli.main(["bake", str(scene), "-o", str(out), "--resolution", "8"]) == 0
    # cube.ply was this bake's own output: gone; the user's file stays.
    assert sorted(os.listdir(files)) == sorted(["ball.ply", "bake-manifest.json", "notes.txt"])
    root = ET.parse(out).getroot()
    assert [e.get("value") for e in root.iter("string")] == ["two_files/ball.ply"]


@pytest.mark.slow
def test_bake_carries_the_comments_over_those_around_the_root_too(tmp_path):
    """Comments carry over: the description before ``<scene>`` (as the shipped
    scenes have it), those inside, and one after; the result still loads."""
    scene = tmp_path / "part.xml"
    scene.write_text('<?xml version="1.0"?>\n<!-- what the scene shows -->\n<!-- second -->\n'
                     + SCENE.format(integrator="sdf_path").replace(
                         '<bsdf type="diffuse" id="red">',
                         '<!-- the red one --><bsdf type="diffuse" id="red">')
                     + "\n<!-- after the scene -->\n")
    out = tmp_path / "baked" / "part.xml"
    result = _run(["bake", str(scene), "-o", str(out), "--resolution", "16"])
    assert result.returncode == 0, result.stderr
    text = out.read_text(encoding="utf-8")
    assert text.startswith("<!-- what the scene shows -->\n<!-- second -->\n<scene ")
    assert "<!-- the red one -->" in text and text.endswith("</scene>\n<!-- after the scene -->")
    assert mi.load_file(str(out)).shapes()  # (plain shapes: no sdf shape left)
    shipped = os.path.join(SCENES, "default.xml")
    result = _run(["bake", shipped, "-o", str(tmp_path / "default.xml"), "--resolution", "16"])
    assert result.returncode == 0, result.stderr
    head = open(shipped, encoding="utf-8").read().split("<scene ", 1)[0]
    assert (tmp_path / "default.xml").read_text(encoding="utf-8").startswith(head)


# --- meshes rendered beside the sdf shape ------------------------------------------------


@pytest.mark.slow
def test_meshes_render_like_the_sdf_shape_in_mitsubas_path(tmp_path):
    """scenes/default.xml (area light and sky) at 96², 64 spp: Mitsuba's
    path on the mesh against sdf_path on the sdf shape, by the difference of
    the mean brightness and the RMSE over the sdf shape's own seed-to-seed
    RMSE. Split along the creases, 24 and 32 cells are within 1.3x the noise
    and 0.15 % of the mean, and the adaptive mesh of max_error 1e-3 too; one
    normal per vertex (the same triangles) darkens every rim of the bores."""
    from mi_sdf.apps.bake import bake
    from mi_sdf.core import meshing
    from mi_sdf.plugins.scene.plan import sdf_shapes
    path = os.path.join(SCENES, "default.xml")
    view = dict(resx=96, resy=96, spp=64)
    scene = mi.load_file(path, **view)
    shapes = {s.id(): s for s in sdf_shapes(scene)}
    reference, other = (np.array(mi.render(scene, seed=seed), dtype=np.float64)
                        for seed in (1, 2))
    noise = np.sqrt(np.mean((other - reference) ** 2))
    template = tmp_path / "mesh.xml"
    bake(path, shapes, str(template), "mesh", 8)
    node = shapes["csg_part"].root

    def error(mesh):
        write_mesh(mesh, str(tmp_path / "mesh_files" / "csg_part.ply"))
        image = np.array(mi.render(mi.load_file(str(template), **view), seed=3),
                         dtype=np.float64)
        return (abs(image.mean() / reference.mean() - 1),
                np.sqrt(np.mean((image - reference) ** 2)) / noise)
    for mesh in (node.to_mesh(resolution=24, name="csg_part"),
                 node.to_mesh(resolution=32, name="csg_part"),
                 node.to_mesh(max_error=1e-3, name="csg_part")):
        mean, rmse = error(mesh)
        assert mean <= 0.0015 and rmse <= 1.3, (mesh.face_count(), mean, rmse)
    unsplit = meshing.make_mesh(node, *meshing.contour(node, resolution=24)[:2], "csg_part",
                                creases=False)
    assert error(unsplit)[0] > 0.0015


@pytest.mark.slow
def test_baking_a_grid_leaf_as_sdfgrid_notes_that_it_keeps_its_samples(tmp_path):
    """A shape that is one grid leaf keeps its own samples in an sdfgrid:
    bake says so in one note line naming the shape (--resolution is not
    used for it); a shape of any other tree is resampled, without a note."""
    from mi_sdf.core import grid_file
    x = np.linspace(-1.0, 1.0, 12)
    z, y, x = np.meshgrid(x, x, x, indexing="ij")
    grid_file.write(np.sqrt(x * x + y * y + z * z) - 0.6, str(tmp_path / "ball.vol"))
    scene = tmp_path / "grids.xml"
    scene.write_text('''<scene version="3.0.0">
      <shape type="sdf" id="ball"><texture type="sdf_grid">
        <string name="filename" value="ball.vol"/></texture></shape>
      <shape type="sdf" id="cube"><texture type="sdf_box"/></shape>
    </scene>''')
    result = _run(["bake", str(scene), "-o", str(tmp_path / "g.xml"), "--as", "sdfgrid",
                   "--resolution", "16"])
    assert result.returncode == 0, result.stderr
    notes = [line for line in result.stdout.splitlines() if line.startswith("note: ")]
    assert notes == ["note: shape 'ball' keeps its 12³ samples (--resolution is not used "
                     "for it)"]
