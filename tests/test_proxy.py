"""What Mitsuba's own integrators see of an ``sdf`` shape (its proxy mesh,
``plugins/shape/proxy.py``), and that this package's integrators never see it."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from mi_sdf.plugins.shape import proxy
from mi_sdf.plugins.shape.nodes import SceneError
from scenes_util import BSDFS, noise_ratio, render, studio

T = mi.ScalarTransform4f
DIFFUSE = BSDFS["diffuse"]
#: Mitsuba's shape and the SDF of the same solid.
SOLIDS = {
    "sphere": ({"type": "sphere", "radius": 0.8, "center": [0.1, 0.0, -0.2]},
               mi_sdf.sphere(radius=0.8, center=(0.1, 0.0, -0.2))),
    "cube": ({"type": "cube", "to_world": T().rotate([0, 1, 0], 30).scale(0.7)},
             mi_sdf.box(half_extents=(0.7, 0.7, 0.7)).transform(T().rotate([0, 1, 0], 30))),
}
CSG = (mi_sdf.box(half_extents=(0.75, 0.75, 0.75)) & mi_sdf.sphere(radius=1.0)) - \
    mi_sdf.infinite_cylinder(radius=0.42)
EMITTER = {"type": "area", "radiance": {"type": "rgb", "value": [6.0, 5.0, 4.0]}}


def sdf(node, resolution=None, **extra):
    d = {**node.to_dict(), **extra}
    if resolution is not None:
        d["proxy_resolution"] = resolution
    return d


@pytest.mark.parametrize("kind", sorted(SOLIDS))
def test_mitsubas_path_renders_an_sdf_sphere_and_box_as_its_own_shapes(kind):
    """Closed-form proxies: the box is exact, the sphere's faces lie within
    6e-4 of its radius (0.04 % of a pixel at 48², far below the noise): the
    same noise statistic and bound as every reference test here."""
    analytic, node = SOLIDS[kind]
    test = render(studio(sdf(node, bsdf=DIFFUSE), integrator="path"), seed=1)
    ref_a = render(studio({**analytic, "bsdf": DIFFUSE}, integrator="path"), seed=2)
    ref_b = render(studio({**analytic, "bsdf": DIFFUSE}, integrator="path"), seed=3)
    assert noise_ratio(test, ref_a, ref_b) < 1.35


def test_mitsubas_path_renders_a_csg_part_close_to_sdf_paths_exact_image():
    """A dual-contoured proxy (sharp CSG edges): Mitsuba's path on it against
    sdf_path's exact surface, the same bound, at the default 32 cells:
    coarser proxies (16 cells and fewer), with normals interpolated across
    the creases and chords, exceed it."""
    shape = sdf(CSG, bsdf=DIFFUSE)
    test = render(studio(shape, integrator="path"), seed=1)
    ref_a = render(studio(shape), seed=2)
    ref_b = render(studio(shape), seed=3)
    assert noise_ratio(test, ref_a, ref_b) < 1.35


def test_aov_depth_of_the_proxy_matches_mitsubas_sphere():
    """Mitsuba's aov integrator on the proxy: its depth is that of Mitsuba's
    sphere up to the mesh's error (its faces lie up to ``proxy.error``
    inside the sphere, so along a ray at angle θ to the normal the hit moves
    by about error / cos θ at most; 5 % for the tilt of the faces), where the sphere faces the camera (cos θ >
    0.5: the silhouette aside, where a pixel straddles the edge)."""
    def aovs(obj):
        scene = studio(obj, integrator="path", spp=1)
        aov = mi.load_dict({"type": "aov", "aovs": "dd.y:depth,nn:geo_normal,pp:position"})
        return scene, np.array(mi.render(scene, integrator=aov, seed=0), dtype=np.float64)
    analytic, node = SOLIDS["sphere"]
    scene, test = aovs(sdf(node))
    _, ref = aovs(analytic)
    _, floor = aovs(None)
    on_sphere = np.abs(ref[..., 0] - floor[..., 0]) > 0.05  # (it hides the floor there)
    origin = np.array(scene.sensors()[0].world_transform().translation()).ravel()
    to_point = ref[..., 4:7] - origin
    cos = np.abs(np.einsum("ijk,ijk->ij", ref[..., 1:4], to_point)) / \
        np.linalg.norm(to_point, axis=-1)
    facing = on_sphere & (cos > 0.5)
    assert facing.sum() > 100
    error = next(s for s in scene.shapes() if s.id() == "obj").proxy.error
    assert 0 < error < 2e-3
    assert np.all(np.abs(test[..., 0] - ref[..., 0])[facing] <= error / cos[facing] * 1.05)
    assert np.abs(test[..., 0] - ref[..., 0])[~on_sphere].max() < 1e-4


def _instanced(obj, integrator="path"):
    """Two instances of a shapegroup holding ``obj`` and a thin Mitsuba cube
    beneath it (a mesh beside the SDF in the group)."""
    return studio(None, integrator=integrator, extra={
        "group": {"type": "shapegroup", "obj": {**obj, "bsdf": DIFFUSE},
                  "plinth": {"type": "cube", "bsdf": DIFFUSE,
                             "to_world": T().translate([0, -0.85, 0]).scale([0.6, 0.05, 0.6])}},
        "left": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                 "to_world": T().translate([-0.9, 0, 0]).scale(0.6)},
        "right": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                  "to_world": T().translate([0.9, 0.2, -0.3]).rotate([0, 1, 0], 40).scale(0.7)}})


def test_instanced_sdf_shapes_are_visible_to_mitsubas_path():
    analytic, node = SOLIDS["cube"]
    test = render(_instanced(sdf(node)), seed=1)
    ref_a = render(_instanced(analytic), seed=2)
    ref_b = render(_instanced(analytic), seed=3)
    assert noise_ratio(test, ref_a, ref_b) < 1.35


def _lit(light_resolution, integrator, obj_resolution=None, **kw):
    """An SDF object lit by an emitting SDF tree (sampled through its
    bounding sphere), beside the studio's rectangle light and floor."""
    light = (mi_sdf.sphere(radius=0.4, center=(1.0, 1.6, 0.6)) &
             mi_sdf.box(half_extents=(0.6, 0.6, 0.6), center=(1.0, 1.6, 0.6)))
    return studio(sdf(CSG, obj_resolution, bsdf=BSDFS["dielectric"]), integrator=integrator,
                  extra={"glow": sdf(light, light_resolution, emitter=EMITTER)}, **kw)


@pytest.mark.parametrize("integrator", ["sdf_path", "sdf_volpath", "sdf_prb", "sdf_aov"])
def test_this_packages_integrators_never_see_the_proxy(integrator):
    """The same seed with and without proxy meshes gives the same image, bit
    for bit: the tracer's Embree scene holds the floor and the light
    rectangle but not the proxies (a dielectric part: rays travel inside
    it too), and the SDF light is sampled exactly, not through Mitsuba's
    sampling of its (deliberately coarse) proxy mesh."""
    kw = {"max_depth": 4, "size": 24, "spp": 8}
    if integrator == "sdf_aov":  # (primary rays: depth, position, normal, ...)
        aov = mi.load_dict({"type": "sdf_aov"})

        def image(scene):
            return np.array(mi.render(scene, integrator=aov, seed=5))
        integrator = "sdf_path"
    else:
        def image(scene):
            return render(scene, seed=5)
    with_mesh = image(_lit(4, integrator, **kw))
    without = image(_lit(0, integrator, obj_resolution=0, **kw))
    assert with_mesh.mean() > 0.01
    assert np.array_equal(with_mesh, without)


def test_instanced_sdf_shapes_with_meshes_in_their_group_render_as_without_proxies():
    """The tracer's scene replaces a shapegroup holding an sdf shape and a
    mesh by one holding the mesh alone: sdf_path's image does not change
    (to the last float32 bits: its new instances invert their to_world from
    the float32 matrix Mitsuba exposes)."""
    _, node = SOLIDS["sphere"]
    with_mesh = render(_instanced(sdf(node), "sdf_path"), seed=4, spp=8)
    without = render(_instanced(sdf(node, 0), "sdf_path"), seed=4, spp=8)
    assert with_mesh.mean() > 0.01
    assert np.abs(with_mesh - without).max() < 1e-6


def test_mitsubas_path_is_lit_by_an_sdf_area_light():
    """Mitsuba samples the proxy's triangles: an emitting SDF sphere lights
    the scene as Mitsuba's emitting sphere does."""
    lit = {"type": "sphere", "radius": 0.6, "bsdf": DIFFUSE}
    light = {"type": "sphere", "radius": 0.4, "center": [1.0, 1.6, 0.6], "emitter": EMITTER}
    node = mi_sdf.sphere(radius=0.4, center=(1.0, 1.6, 0.6))
    test = render(studio(lit, integrator="path",
                         extra={"light": sdf(node, emitter=EMITTER)}), seed=1)
    ref_a = render(studio(lit, integrator="path", extra={"light": light}), seed=2)
    ref_b = render(studio(lit, integrator="path", extra={"light": light}), seed=3)
    assert noise_ratio(test, ref_a, ref_b) < 1.35


@pytest.mark.parametrize("value", [-1, 1, 3, 5000, 2.5, True, "32"])
def test_a_bad_proxy_resolution_is_one_clear_error(value):
    """(Mitsuba's loader wraps the plugin's error in its own; the plugin's is
    one line, the last.)"""
    with pytest.raises(Exception) as e:
        mi.load_dict({"type": "scene", "part": sdf(mi_sdf.sphere(), value)})
    line = str(e.value).strip().splitlines()[-1]
    assert line.startswith(f"{SceneError.__name__}: sdf shape 'part': parameter "
                           f"'proxy_resolution' must be 0")
    assert line.endswith(f"got {value!r}")


def test_a_part_smaller_than_a_proxy_cell_is_refused_naming_the_parameter():
    """A thin wall between cell corners gives dual contouring no triangles:
    an error, not a shape that is silently invisible to path."""
    wall = mi_sdf.box(half_extents=(1.0, 1.0, 1e-3)) & mi_sdf.sphere(radius=1.2)
    with pytest.raises(Exception, match="sdf shape 'wall': parameter 'proxy_resolution' = 4"
                                        ".*no triangles"):
        mi.load_dict({"type": "scene", "wall": sdf(wall, 4)})


def _proxy_arrays(shape):
    v = np.array(shape.vertex_positions_buffer(), dtype=np.float64).reshape(-1, 3)
    f = np.array(shape.faces_buffer()).reshape(-1, 3)
    return v, f


def test_proxies_are_closed_and_face_outward():
    """Every edge (between vertex positions: the box's faces have their own
    vertices, for flat normals) is shared by two faces in opposite
    directions, and the faces' winding (the geometric normal Mitsuba's area
    emitter is one-sided by) agrees with the vertex normals."""
    for node in (SOLIDS["sphere"][1], SOLIDS["cube"][1], CSG):
        shape = mi.load_dict({"type": "scene", "s": sdf(node)}).shapes()[0]
        v, f = _proxy_arrays(shape)
        n = np.array(shape.vertex_normals_buffer()).reshape(-1, 3)
        _, same = np.unique(np.round(v, 5), axis=0, return_inverse=True)
        g = same.ravel()[f]
        edges = np.concatenate([g[:, [0, 1]], g[:, [1, 2]], g[:, [2, 0]]])
        forward = {tuple(e) for e in edges}
        assert len(forward) == len(edges)
        assert all((b, a) in forward for a, b in edges)
        ng = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        assert np.mean(np.einsum("ij,ij->i", ng, n[f].mean(axis=1)) > 0) > 0.999


def _vertex_distance(shape):
    v, _ = _proxy_arrays(shape)
    return np.abs(proxy.meshing.evaluate(shape.root, v)).max()


@pytest.fixture
def info_log():
    """Mitsuba's log at Info level within the test (the proxy's notes are Info)."""
    logger = mi.logger()
    level = logger.log_level()
    logger.set_log_level(mi.LogLevel.Info)
    yield
    logger.set_log_level(level)


def test_params_update_keeps_the_proxy_on_the_surface(capfd, info_log):
    """A new radius and a new placement (the shape's to_world parameter)
    move the proxy with the surface: a sphere's anew in closed
    form, the CSG part's refit (its vertices projected onto the new
    surface). A small change keeps the fresh mesh's error; a large one
    (10 %) is said in a note, and remesh_proxy() meshes anew."""
    scene = mi.load_dict({"type": "scene", "ball": sdf(mi_sdf.sphere(radius=0.5)),
                          "part": sdf(CSG)})
    ball, part = scene.shapes()
    fresh_error = part.proxy.error
    params = mi.traverse(scene)
    params["ball.root.radius"] = 0.8
    params["part.root.0.1.radius"] = 0.999
    params.update()
    v, _ = _proxy_arrays(ball)
    assert np.allclose(np.linalg.norm(v, axis=1), 0.8, atol=1e-6)
    v, f = _proxy_arrays(part)
    assert _vertex_distance(part) < 1e-5
    assert proxy.meshing.face_error(part.root, v, f).max() <= 2.0 * fresh_error
    assert "remesh_proxy" not in capfd.readouterr().out

    params["part.root.0.1.radius"] = 0.9
    params.update()
    assert _vertex_distance(part) < 1e-5
    v, f = _proxy_arrays(part)
    error = proxy.meshing.face_error(part.root, v, f).max()
    assert error == pytest.approx(part.proxy.error, rel=1e-3) and error > 2.0 * fresh_error
    assert "sdf shape 'part'" in capfd.readouterr().out  # (the note names remesh_proxy)
    part.remesh_proxy()
    v, f = _proxy_arrays(part)
    assert proxy.meshing.face_error(part.root, v, f).max() <= 2.0 * fresh_error

    # The whole part moved: the proxy follows.
    moved = mi.load_dict({"type": "scene", "part": sdf(CSG, to_world=T().translate([0, 2, 0]))})
    params = mi.traverse(moved)
    params["part.to_world"] = T().translate([1, 0, 0]).matrix
    params.update()
    v, f = _proxy_arrays(moved.shapes()[0])
    assert np.allclose((v.min(axis=0) + v.max(axis=0)) / 2, [1, 0, 0], atol=1e-3)
    assert _vertex_distance(moved.shapes()[0]) < 1e-5
    # Scaled 3x as it moves: its error and its fresh mesh's scale together,
    # so a move is never taken for drift (no warning).
    capfd.readouterr()
    params["part.to_world"] = T().scale(3.0).matrix
    params.update()
    scaled = moved.shapes()[0].proxy
    assert scaled.fresh_error == pytest.approx(3.0 * fresh_error, rel=1e-3)
    assert not proxy.drifted(scaled)
    assert "remesh_proxy" not in capfd.readouterr().out


def test_parameters_with_gradients_leave_the_proxy_until_refreshed():
    """In an optimisation loop (values with gradients) the proxy is left as
    it was, so that Mitsuba does not rebuild its BVH every step;
    refresh_proxy() or an update without gradients makes it follow."""
    scene = mi.load_dict({"type": "scene", "part": sdf(CSG)})
    part = scene.shapes()[0]
    params = mi.traverse(scene)
    before, _ = _proxy_arrays(part)
    radius = mi.Float(0.98)
    dr.enable_grad(radius)
    params["part.root.0.1.radius"] = radius
    params.update()
    assert np.array_equal(_proxy_arrays(part)[0], before)
    part.refresh_proxy()
    assert _vertex_distance(part) < 1e-5
    params["part.root.0.1.radius"] = mi.Float(0.97)
    params.update()
    assert _vertex_distance(part) < 1e-5


def test_the_load_time_line_names_the_exact_integrators(capfd):
    """Logged as information (a shape cannot know the scene's integrator);
    with proxy_resolution 0 it says the shape is invisible to Mitsuba's."""
    logger = mi.logger()
    level = logger.log_level()
    try:
        logger.set_log_level(mi.LogLevel.Info)
        mi.load_dict({"type": "scene", "part": sdf(CSG)})
        mi.load_dict({"type": "scene", "ball": sdf(mi_sdf.sphere(), 0)})
    finally:
        logger.set_log_level(level)
    lines = [line for line in capfd.readouterr().out.splitlines() if "sdf shape" in line]
    assert len(lines) == 2
    assert "INFO" in lines[0] and "sdf shape 'part'" in lines[0]
    assert "approximate mesh" in lines[0] and "dual contouring" in lines[0]
    assert "INFO" in lines[1] and "sdf shape 'ball'" in lines[1] and "invisible" in lines[1]
    for line in lines:
        assert "path, volpath, aov" in line and "sdf_path, sdf_volpath, sdf_prb" in line


def test_the_plan_explains_the_tracers_scene():
    scene = studio(sdf(CSG), spp=1)
    from mi_sdf.plugins.scene.plan import ScenePlan
    lines = ScenePlan(scene).explain()
    assert any("without the sdf shapes' proxy meshes" in line for line in lines)
    assert ScenePlan(studio(sdf(CSG, 0), spp=1)).tracer_shapes is None


def test_a_moved_mesh_is_seen_by_the_sdf_integrators():
    """Our integrators query their own scene of the meshes (kept between
    renders): a mesh moved through params.update() must move there too."""
    T = mi.ScalarTransform4f

    def make(x):
        return studio({**mi_sdf.sphere(0.4).to_dict(), "bsdf": BSDFS["diffuse"]}, size=16,
                      spp=4, max_depth=2, extra={
                          "box": {"type": "cube", "to_world": T().translate([x, 0.2, 0.6])
                                  .scale(0.25), "bsdf": BSDFS["diffuse"]}})
    scene = make(-0.6)
    mi.render(scene, spp=4, seed=0)  # (the tracer's scene is made and kept)
    params = mi.traverse(scene)
    positions = dr.unravel(mi.Point3f, params["box.vertex_positions"])
    params["box.vertex_positions"] = dr.ravel(positions + mi.Vector3f(1.2, 0, 0))
    params.update()
    moved = np.array(mi.render(scene, spp=4, seed=1))
    fresh = np.array(mi.render(make(0.6), spp=4, seed=1))
    assert np.allclose(moved, fresh, atol=1e-5)


@pytest.mark.parametrize("resolution", [8, 16, 32, 64])
def test_a_spheres_geodesic_mesh_is_close_in_few_triangles(resolution):
    """The unit sphere's proxy at ``resolution`` cells: vertices on it, its
    faces' largest depth inside it (what ``error`` states, scaled by the
    radius) within 2.5 / resolution² (the latitude-longitude mesh it
    replaced reached 2.4e-3 at 32 cells), in at most 3 resolution²
    triangles (that mesh used about 4 resolution²; below 8 cells the
    icosahedron cut twice, 80, is the coarsest)."""
    v, n, f, depth = proxy._sphere(resolution)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(v, n)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    normal = np.cross(b - a, c - a)
    plane = np.einsum("ij,ij->i", normal, a) / np.linalg.norm(normal, axis=1)
    assert plane.min() > 0  # (outward, and no face through the centre)
    assert depth == pytest.approx(1.0 - plane.min(), abs=1e-12)
    assert depth <= 2.5 / resolution ** 2
    assert len(f) <= 3 * resolution ** 2
    shape = mi.load_dict(sdf(mi_sdf.sphere(radius=0.5), resolution))
    assert shape.proxy.error == pytest.approx(0.5 * depth, rel=1e-6)


def _flat_corner_normals(shape):
    """The vertex normals at the corners of the proxy's faces that lie in a
    face of the part's box (their geometric normal that of the field at
    their centroid), against those faces' normals: the smallest cosine."""
    v, f = _proxy_arrays(shape)
    normals = np.array(shape.vertex_normals_buffer()).reshape(-1, 3)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    _, g = proxy.meshing.evaluate_grad(shape.root, v[f].mean(axis=1))
    flat = np.einsum("ij,ij->i", n, g / np.linalg.norm(g, axis=1, keepdims=True)) > 0.99999
    axis = np.abs(n).max(axis=1) > 0.99999  # (the box's faces, not the sphere's)
    return np.einsum("fkj,fj->fk", normals[f[flat & axis]], n[flat & axis]).min()


def test_the_proxy_keeps_its_creases_sharp_through_a_refit():
    """The proxy's vertices on the box's edges are split, each copy with its
    side's normal, and stay so when params.update() refits it (each copy
    reads its normal a step into its own side), the vertices where the box
    meets the moved sphere too."""
    part = mi_sdf.box(half_extents=(0.7, 0.5, 0.4)) - mi_sdf.sphere(radius=0.3,
                                                                     center=(0.7, 0.5, 0.4))
    scene = mi.load_dict({"type": "scene", "part": sdf(part)})
    shape = scene.shapes()[0]
    assert _flat_corner_normals(shape) > 0.9999
    params = mi.traverse(scene)
    params["part.root.1.radius"] = 0.31  # (the box's edges stay; the sphere's move)
    params.update()
    assert _vertex_distance(shape) < 1e-5
    assert _flat_corner_normals(shape) > 0.9999


def test_a_decimated_proxy_refits_within_its_error_and_keeps_its_creases():
    """The proxy of a part with flat faces keeps fewer triangles than its
    dual contouring at about its face error; a refit after params.update()
    puts it on the new surface within REFIT_TOLERANCE of that error, its
    copies on the box's edges still each with their side's normal."""
    part = mi_sdf.box(half_extents=(0.7, 0.5, 0.4)) - mi_sdf.sphere(radius=0.3,
                                                                     center=(0.7, 0.5, 0.4))
    proxy._cache.clear()
    scene = mi.load_dict({"type": "scene", "part": sdf(part)})
    shape = scene.shapes()[0]
    v, f, _ = proxy.meshing.contour(part, proxy.DEFAULT_RESOLUTION)
    uniform_error = proxy.meshing.face_error(part, v, f).max()
    assert shape.face_count() < 0.5 * len(f)
    assert shape.proxy.error <= proxy.DECIMATION_GROWTH * uniform_error
    assert _flat_corner_normals(shape) > 0.9999
    params = mi.traverse(scene)
    params["part.root.1.radius"] = 0.31
    params.update()
    assert _vertex_distance(shape) < 1e-5
    v, f = _proxy_arrays(shape)
    assert proxy.meshing.face_error(shape.root, v, f).max() <= \
        proxy.REFIT_TOLERANCE * shape.proxy.fresh_error
    assert not proxy.drifted(shape.proxy)
    assert _flat_corner_normals(shape) > 0.9999


def test_copies_of_one_part_mesh_once_and_others_anew(monkeypatch):
    """Parts of one tree placed by translations and uniform scales share one
    mesh, moved (each on its own surface); a part with another parameter is
    meshed for itself."""
    calls = []
    contour = proxy.meshing.contour
    monkeypatch.setattr(proxy.meshing, "contour", lambda *a: calls.append(1) or contour(*a))
    proxy._cache.clear()
    scene = mi.load_dict({"type": "scene",
                          "a": sdf(CSG.translate((2, 0, 0))),
                          "b": sdf(CSG.scale(0.5).translate((-2, 1, 0))),
                          "c": sdf((CSG | mi_sdf.sphere(radius=0.2, center=(0, 0, 1.2))))},
                         parallel=False)  # (at once, both copies might mesh)
    a, b, c = scene.shapes()
    assert len(calls) == 2
    va, fa = _proxy_arrays(a)
    vb, fb = _proxy_arrays(b)
    assert np.array_equal(fa, fb)
    assert np.allclose((va - [2, 0, 0]) * 0.5 + [-2, 1, 0], vb, atol=1e-5)
    for shape in (a, b, c):
        assert _vertex_distance(shape) < 1e-5
    assert b.proxy.error == pytest.approx(0.5 * a.proxy.error, rel=0.05)


def _count_meshing(monkeypatch):
    calls = []
    contour = proxy.meshing.contour
    monkeypatch.setattr(proxy.meshing, "contour", lambda *a: calls.append(1) or contour(*a))
    proxy._cache.clear()
    return calls


@pytest.mark.parametrize("setting", ["DECIMATION_GROWTH", "CREASE_ANGLE", "NUDGE"])
def test_a_changed_mesh_setting_meshes_a_cached_part_anew(monkeypatch, setting):
    """Every setting that changes a meshed part is part of its cache key:
    after a change the part is meshed anew, not taken from the cache."""
    calls = _count_meshing(monkeypatch)
    owner = proxy if hasattr(proxy, setting) else proxy.meshing_creases
    mi.load_dict({"type": "scene", "part": sdf(CSG)})
    monkeypatch.setattr(owner, setting, getattr(owner, setting) * 1.1)
    mi.load_dict({"type": "scene", "part": sdf(CSG)})
    assert len(calls) == 2


def test_the_mesh_cache_keeps_proxy_precision_within_its_byte_budget(monkeypatch):
    """Cached meshes hold uint32 faces (the proxy's own), and the least
    recently used are dropped once they exceed CACHE_BYTES."""
    calls = _count_meshing(monkeypatch)
    mi.load_dict({"type": "scene", "part": sdf(CSG)})
    (v, f, offsets), = proxy._cache.values()
    assert f.dtype == np.uint32
    monkeypatch.setattr(proxy, "CACHE_BYTES", v.nbytes + f.nbytes + offsets.nbytes)
    other = CSG | mi_sdf.sphere(radius=0.2, center=(0, 0, 1.2))
    mi.load_dict({"type": "scene", "part": sdf(other)})
    assert len(proxy._cache) <= 1
    mi.load_dict({"type": "scene", "part": sdf(CSG)})
    assert len(calls) == 3


def test_a_parallel_load_of_copies_meshes_few_times(monkeypatch):
    """Best effort: in a parallel load (Mitsuba's default) copies of one part
    mostly find one mesh (:func:`proxy._cached` waits on the thread pool so
    that the queued constructors mesh first); at most each pool thread and
    the loading thread mesh once. Guards that this still holds with the
    installed Dr.Jit."""
    calls = _count_meshing(monkeypatch)
    copies = {f"copy{i}": sdf(CSG.translate((2.0 * i, 0, 0))) for i in range(8)}
    mi.load_dict({"type": "scene", **copies})
    assert len(calls) <= dr.thread_count() + 1
