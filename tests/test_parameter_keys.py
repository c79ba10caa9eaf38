"""The sdf shape's mi.traverse keys as Mitsuba names a shape's: ``<id>.to_world``
always there and moving the surface for every integrator and query (its
gradient in sdf_prb), node ids naming their nodes' keys (scene ids, dict
keys, ``Node.named``), and ``mi-sdf sweep --list``."""

import subprocess
import sys

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from mi_sdf.apps.sweep import describe, parameters
from mi_sdf.plugins.scene.queries import SceneQueries
from mi_sdf.plugins.shape.nodes import SceneError
from scenes_util import studio
from sweep_scene import write_scene
from test_differentiable import finite_difference, reverse_mode
from test_differentiable import scene as gradient_scene

T = mi.ScalarTransform4f
#: A placement that rotates, scales and moves: anything but a translation
#: would show a wrong order of composition.
PLACED = T().translate([0.15, -0.1, 0.2]).rotate([0, 1, 0], 25).scale(0.8)
#: A CSG part whose top node is a transform (the placement folds into it).
PART = (mi_sdf.box((0.6, 0.5, 0.5)) - mi_sdf.sphere(0.7, center=(0.1, 0, 0))).rotate(
    (1, 0, 0), 20)


def _traverse(node, **shape_params):
    scene = mi.load_dict({"type": "scene", "part": node.to_dict(**shape_params)})
    return scene, mi.traverse(scene)


def _sdf_keys(params):
    return [k for k in params.keys() if k.startswith("part.") and ".bsdf." not in k]


def _load_string(body):
    return mi.load_string(f'<scene version="3.0.0">{body}</scene>')


def _shape(scene, shape_id="part"):
    return [s for s in scene.shapes() if s.id() == shape_id][0]


# ------------------------------------------------------------------ to_world
def test_a_shape_without_to_world_has_the_identity_as_its_to_world():
    _, params = _traverse(mi_sdf.sphere())
    assert isinstance(params["part.to_world"], mi.Transform4f)
    np.testing.assert_array_equal(np.array(params["part.to_world"].matrix)[..., 0], np.eye(4))
    # As on Mitsuba's shapes: differentiable, and it moves silhouettes.
    assert params.flags("part.to_world") & mi.ParamFlags.Discontinuous
    assert not params.flags("part.to_world") & mi.ParamFlags.NonDifferentiable


def test_a_given_to_world_is_the_shape_key_and_the_tree_keys_gain_no_level():
    scene, placed = _traverse(PART, to_world=PLACED)
    _, plain = _traverse(PART)
    assert _sdf_keys(placed) == _sdf_keys(plain) == [
        "part.to_world", "part.root.to_world", "part.root.0.0.half_extents",
        "part.root.0.0.center", "part.root.0.1.radius", "part.root.0.1.center"]
    np.testing.assert_allclose(np.array(placed["part.to_world"].matrix)[..., 0],
                               np.array(PLACED.matrix), atol=1e-6)
    # The tree's own placement is its own key, the shape's composed on it.
    np.testing.assert_allclose(np.array(placed["part.root.to_world"].matrix)[..., 0],
                               np.array(plain["part.root.to_world"].matrix)[..., 0])
    box = _shape(scene).root.bbox()
    assert not np.allclose(list(box.min), list(PART.bbox().min), atol=1e-3)


def test_xml_to_world_of_the_shape_and_of_its_node_are_two_keys():
    scene = _load_string('''
        <shape type="sdf" id="part">
            <transform name="to_world"><translate x="2"/></transform>
            <texture type="sdf_box">
                <transform name="to_world"><rotate y="1" angle="90"/></transform>
            </texture>
        </shape>''')
    params = mi.traverse(scene)
    assert _sdf_keys(params) == ["part.to_world", "part.root.to_world",
                                 "part.root.0.half_extents", "part.root.0.center"]
    assert np.array(params["part.to_world"].matrix)[0, 3, 0] == pytest.approx(2.0)


def _moved_and_placed(node, integrator, extra):
    """The scene of ``node`` placed by PLACED once loaded (to_world written
    through mi.traverse), and as loaded with it, at 16 spp, seed 3; and
    the moved scene before the move."""
    def load(**shape_params):
        return studio({**node.to_dict(**shape_params), "bsdf": {"type": "diffuse"}},
                      integrator=integrator, size=24, max_depth=3, extra=extra)
    moved, placed = load(), load(to_world=PLACED)
    before = np.array(mi.render(moved, spp=16, seed=3))
    params = mi.traverse(moved)
    params["obj.to_world"] = PLACED
    params.update()
    return (np.array(mi.render(moved, spp=16, seed=3)),
            np.array(mi.render(placed, spp=16, seed=3)), before)


@pytest.mark.parametrize("integrator", ["sdf_path", "sdf_prb", "sdf_volpath", "sdf_aov",
                                        "path"])
def test_writing_to_world_moves_the_surface_for_every_integrator(integrator):
    """Rendered as the scene loaded with that placement renders; Mitsuba's
    own path sees the proxy, a box's made anew in closed form."""
    node = mi_sdf.box((0.5, 0.4, 0.3)) if integrator == "path" else PART
    extra = {"integrator": {"type": "sdf_aov", "aovs": "depth,normal"}} \
        if integrator == "sdf_aov" else {}
    moved, placed, before = _moved_and_placed(node, integrator, extra)
    assert np.abs(before - placed).max() > 0.1  # the placement shows
    np.testing.assert_allclose(moved, placed, rtol=1e-5, atol=1e-5)


def test_a_scale_written_into_to_world_sizes_eps_and_band_as_loading_scaled_does():
    """The default eps and sdf_prb's band are fractions of the part's size:
    scaled after loading, the part is traced as one loaded at that scale
    (a hart-traced part's hits depend on eps); an eps the scene sets stays."""
    scaled = T().translate([0.1, 0, 0]).scale(2.5)
    node = mi_sdf.capsule()
    (moved, params), (placed, _) = _traverse(node, method="hart"), \
        _traverse(node, method="hart", to_world=scaled)
    params["part.to_world"] = scaled
    params.update()
    a, b = _shape(moved), _shape(placed)
    assert a.eps == pytest.approx(b.eps, rel=1e-6) and a.eps > 2 * _shape(_traverse(node)[0]).eps
    assert a.diagonal == pytest.approx(b.diagonal, rel=1e-6)
    ray = mi.Ray3f(mi.Point3f(np.linspace(-0.3, 0.3, 64), 0.2, -6), mi.Vector3f(0, 0, 1))
    np.testing.assert_allclose(mi_sdf.ray_intersect(moved, ray).t,
                               mi_sdf.ray_intersect(placed, ray).t, rtol=1e-7)
    given, params = _traverse(node, eps=1e-4)
    params["part.to_world"] = scaled
    params.update()
    assert _shape(given).eps == 1e-4


def test_writing_to_world_moves_the_meshed_proxy_with_the_part():
    scene, params = _traverse(PART)
    shape = _shape(scene)
    before = np.array(shape.proxy.points).T
    params["part.to_world"] = PLACED
    params.update()
    m = np.array(PLACED.matrix)
    np.testing.assert_allclose(np.array(shape.proxy.points).T, before @ m[:3, :3].T + m[:3, 3],
                               atol=1e-5)


def test_writing_to_world_moves_the_hits_of_the_scene_queries():
    scene, params = _traverse(PART)
    placed, _ = _traverse(PART, to_world=PLACED)
    rng = np.random.default_rng(1)
    o = rng.normal(size=(256, 3)) * 0.1 + [0, 0, 4]
    d = [0, 0, -1] + rng.normal(size=(256, 3)) * 0.04
    ray = mi.Ray3f(mi.Point3f(*o.T), dr.normalize(mi.Vector3f(*d.T)))
    before = np.array(SceneQueries(scene).ray_intersect(ray).si.t)
    params["part.to_world"] = PLACED
    params.update()
    want = np.array(SceneQueries(placed).ray_intersect(ray).si.t)
    got = np.array(SceneQueries(scene).ray_intersect(ray).si.t)
    assert np.isfinite(want).mean() > 0.5
    assert np.any(np.isfinite(before) != np.isfinite(want))  # the placement shows
    np.testing.assert_allclose(got, want, rtol=1e-6)


def test_a_frozen_render_replays_with_a_new_to_world():
    """As after a node's to_world, the first moves record anew; a later
    one along the same axis replays, and gives the plain render."""
    from mi_sdf.apps.frozen import FrozenRender
    from test_frozen import settle
    scene = studio({**PART.to_dict(to_world=PLACED), "bsdf": {"type": "diffuse"}}, size=16)
    render = FrozenRender(scene)
    params = mi.traverse(scene)
    settle(render)
    for x in (0.1, 0.2, 0.3):
        params["obj.to_world"] = T().translate([x, 0, 0]) @ PLACED
        params.update()
        before = np.array(render(2, 2))
    settled = render.recordings
    params["obj.to_world"] = T().translate([-0.2, 0, 0]) @ PLACED
    params.update()
    after = np.array(render(2, 2))
    assert render.recordings == settled  # replayed, not re-traced
    np.testing.assert_allclose(after, np.array(mi.render(scene, spp=2, seed=2)),
                               rtol=1e-5, atol=1e-6)
    assert np.abs(after - before).max() > 0.1


def test_a_bad_to_world_names_the_key_and_applies_nothing():
    scene, params = _traverse(PART)
    params["part.to_world"] = T().scale([1, 0, 1])
    with pytest.raises(SceneError, match=r"^sdf shape 'part': parameter 'part\.to_world' = "
                                         r"\[\[1\.0, 0\.0, 0\.0, 0\.0\], \[0\.0, 0\.0, .*: "
                                         r"transform\(\): .*singular[^\n]*$"):
        params.update()
    assert _shape(scene).root.bbox().max[1] == pytest.approx(PART.bbox().max[1])


#: Seeds of the finite difference (1024 spp each) and of the AD estimate (256 spp each).
FD_SEEDS, AD_SEEDS = range(8), range(32)


def _mean_and_error(samples):
    return np.mean(samples), np.std(samples, ddof=1) / np.sqrt(len(samples))


@pytest.mark.parametrize("start", [None, T().rotate([0, 1, 0], 30).scale(0.9)],
                         ids=["identity", "rotated and scaled"])
def test_the_gradient_of_to_world_matches_finite_differences(start):
    """d loss / d x of to_world = translate(x, 0, 0) · start, by sdf_prb's
    reverse mode and by finite differences (each averaged over seeds), for
    a torus (no creases: their band terms are biased): equal within three
    standard errors of their difference."""
    sc = gradient_scene(mi_sdf.torus(0.5, 0.2).rotate((1, 0, 0), 60))
    start = mi.Transform4f(np.eye(4) if start is None else np.array(start.matrix))

    def make(x):
        return mi.Transform4f().translate(mi.Vector3f(x, 0.0, 0.0)) @ start
    fd = [finite_difference(sc, "obj.to_world", make, 0.02, 0.01, seeds=[s]) for s in FD_SEEDS]
    ad = [reverse_mode(sc, "obj.to_world", make, 0.02, seeds=[s]) for s in AD_SEEDS]
    (fd, fd_error), (ad, ad_error) = _mean_and_error(fd), _mean_and_error(ad)
    assert abs(fd) > 10 * fd_error  # a gradient to get right
    assert abs(ad - fd) < 3 * np.hypot(fd_error, ad_error), (ad, ad_error, fd, fd_error)


# ---------------------------------------------------------------------- ids
NAMED_XML = '''
    <shape type="sdf" id="part">
        <texture type="sdf_difference">
            <texture type="sdf_sphere" id="core">
                <float name="radius" value="0.8"/>
                <transform name="to_world"><translate y="0.1"/></transform>
            </texture>
            <texture type="sdf_union" id="bores">
                <texture type="sdf_infinite_cylinder"><float name="radius" value="0.3"/></texture>
                <texture type="sdf_infinite_cylinder">
                    <float name="radius" value="0.2"/>
                    <transform name="to_world"><rotate x="1" angle="90"/></transform>
                </texture>
            </texture>
        </texture>
    </shape>'''


def test_a_node_id_names_its_keys_and_its_unnamed_descendants_continue_from_it():
    scene = _load_string(NAMED_XML)
    params = mi.traverse(scene)
    assert _sdf_keys(params) == [
        "part.to_world", "part.core.to_world", "part.core.radius", "part.core.center",
        "part.bores.0.radius", "part.bores.0.center", "part.bores.1.to_world",
        "part.bores.1.0.radius", "part.bores.1.0.center"]
    assert params["part.core.radius"][0] == pytest.approx(0.8)
    params["part.core.radius"] = 0.6
    params["part.core.to_world"] = T().translate([0, 0.3, 0])
    params.update()
    box = _shape(scene).root.bbox()
    assert (box.min[1], box.max[1]) == pytest.approx((-0.3, 0.9), abs=1e-5)


def test_a_loaded_tree_written_as_a_dict_loads_back_with_the_same_keys():
    shape = _shape(_load_string(NAMED_XML))
    again = mi.load_dict({"type": "scene", "part": shape.tree.to_dict()})
    assert _sdf_keys(mi.traverse(again)) == _sdf_keys(mi.traverse(_load_string(NAMED_XML)))


def test_in_a_dict_a_childs_key_is_its_id_but_root_and_child_n():
    scene = mi.load_dict({"type": "scene", "part": {"type": "sdf", "root": {
        "type": "sdf_union", "child_0": {"type": "sdf_sphere"}, "lid": {"type": "sdf_box"}}}})
    assert _sdf_keys(mi.traverse(scene)) == [
        "part.to_world", "part.root.0.radius", "part.root.0.center",
        "part.lid.half_extents", "part.lid.center"]


def test_named_nodes_write_their_id_as_their_dict_key():
    tree = mi_sdf.union(mi_sdf.sphere(0.5).named("core"),
                        mi_sdf.box().translate((1, 0, 0)).named("lid")).named("body")
    d = tree.to_dict()
    assert d["body"]["core"]["radius"] == 0.5 and "child_1" not in d["body"]
    _, params = _traverse(tree)
    assert _sdf_keys(params) == [
        "part.to_world", "part.core.radius", "part.core.center", "part.lid.to_world",
        "part.lid.0.half_extents", "part.lid.0.center"]
    # A named transform folded into another keeps its id.
    assert mi_sdf.sphere().translate((1, 0, 0)).named("t").translate((0, 1, 0)).name == "t"


def test_the_same_id_in_two_shapes_names_each_shapes_own_keys():
    scene = mi.load_dict({"type": "scene",
                          "a": mi_sdf.sphere(0.3).named("core").to_dict(),
                          "b": mi_sdf.sphere(0.4).named("core").translate((1, 0, 0)).to_dict()})
    params = mi.traverse(scene)
    assert (params["a.core.radius"][0], params["b.core.radius"][0]) == pytest.approx((0.3, 0.4))


@pytest.mark.parametrize("name", ["to_world", "bsdf", "eps", "proxy_resolution"])
def test_an_id_the_shape_uses_itself_is_refused(name):
    with pytest.raises(Exception, match=rf"SceneError: sdf shape 'part': node id '{name}' is "
                                        rf"a name of the shape's own"):
        _traverse(mi_sdf.sphere() | mi_sdf.box().named(name))


def test_an_id_given_twice_in_a_shape_is_refused():
    with pytest.raises(Exception, match=r"SceneError: sdf shape 'part': node id 'core' is "
                                        r"given twice;"):
        _traverse(mi_sdf.sphere().named("core") | mi_sdf.box().named("core").translate((1, 0, 0)))
    # (Siblings: their dict would hold one of them.)
    with pytest.raises(ValueError, match=r"union\(\): the id 'core' of child 1 is a key"):
        (mi_sdf.sphere().named("core") | mi_sdf.box().named("core")).to_dict()
    with pytest.raises(ValueError, match=r"smooth_union\(\): the id 'k' of child 1 is a key"):
        mi_sdf.smooth_union(mi_sdf.sphere(), mi_sdf.box().named("k")).to_dict()
    # (Two dicts' keys: Mitsuba's loader sees no clash.)
    with pytest.raises(Exception, match=r"SceneError: sdf shape 'part': node id 'core' is "
                                        r"given twice"):
        mi.load_dict({"type": "scene", "part": {"type": "sdf", "root": {
            "type": "sdf_union", "child_0": {"type": "sdf_union", "core": {"type": "sdf_sphere"},
                                             "child_1": {"type": "sdf_box"}},
            "core": {"type": "sdf_box", "center": [1, 0, 0]}}}})
    # (Two differences keyed alike: the message says what to do.)
    difference = {"type": "sdf_difference", "a": {"type": "sdf_box"},
                  "b": {"type": "sdf_sphere", "radius": 0.5}}
    # (The two differ: Mitsuba's loader would merge identical ones.)
    with pytest.raises(Exception, match=r"node id 'a' is given twice; .*in a dict a child's "
                                        r"key is its id: rename one, or key the children "
                                        r"child_0"):
        mi.load_dict({"type": "scene", "part": {"type": "sdf", "root": {
            "type": "sdf_union", "child_0": difference,
            "child_1": {"type": "sdf_difference", "a": {"type": "sdf_box", "center": [2, 0, 0]},
                        "b": {"type": "sdf_sphere", "center": [2, 0, 0]}}}}})


def test_identical_node_elements_merged_by_the_loader_cannot_hold_an_id():
    """Mitsuba's loader makes one object of identical elements (ids aside),
    so one id would name two places: refused, saying how to load them."""
    body = ('<shape type="sdf" id="part"><texture type="sdf_union"><texture type="sdf_box" '
            'id="lid"/><texture type="sdf_box" id="cap"/></texture></shape>')
    with pytest.raises(Exception, match=r"SceneError: sdf shape 'part': node id 'lid' names "
                                        r"one node at two places .*optimize=False"):
        _load_string(body)
    scene = mi.load_string(f'<scene version="3.0.0">{body}</scene>', optimize=False)
    assert _sdf_keys(mi.traverse(scene))[1:] == [
        "part.lid.half_extents", "part.lid.center", "part.cap.half_extents", "part.cap.center"]


def test_a_node_reused_by_ref_inside_one_shape_is_refused_naming_ref():
    body = ('<texture type="sdf_sphere" id="bead"/><shape type="sdf" id="part">'
            '<texture type="sdf_union"><ref id="bead"/><texture type="sdf_union">'
            '<ref id="bead"/><texture type="sdf_box"/></texture></texture></shape>')
    with pytest.raises(Exception, match=r"node id 'bead' names one node at two places of the "
                                        r"tree: reuse by <ref> inside one shape is not "
                                        r"supported"):
        mi.load_string(f'<scene version="3.0.0">{body}</scene>', optimize=False)


@pytest.mark.parametrize("name,error", [("a.b", ValueError), ("root", ValueError),
                                        ("child_2", ValueError), ("type", ValueError),
                                        ("", TypeError), (3, TypeError)])
def test_an_id_that_cannot_name_a_key_is_refused(name, error):
    with pytest.raises(error, match="sphere\\(\\): .*id"):
        mi_sdf.sphere().named(name)


def test_an_xml_id_with_a_dot_is_refused_naming_the_node():
    with pytest.raises(Exception, match=r"SceneError: sdf_sphere 'a\.b': sphere\(\): node id "
                                        r"'a\.b' contains '\.'"):
        _load_string('<shape type="sdf"><texture type="sdf_sphere" id="a.b"/></shape>')


# ------------------------------------------------------------ sweep --list
def test_sweep_list_prints_every_settable_key_with_its_value(tmp_path):
    scene = write_scene(tmp_path)
    run = subprocess.run([sys.executable, "-m", "mi_sdf.apps.cli", "sweep", str(scene),
                          "--list"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    lines = run.stdout.splitlines()
    assert lines == [describe({k: v}) for k, v in parameters(scene).items()]
    assert "ball.root.radius=0.6" in lines and "ball.bsdf.reflectance.value=(0.7, 0.4, 0.2)" \
        in lines and "camera.x_fov=40" in lines
    assert not any("to_world" in line for line in lines)  # (not a number a sweep sets)


def test_sweep_list_takes_no_set_and_a_sweep_needs_one(tmp_path, capsys):
    from mi_sdf.apps import cli
    scene = str(write_scene(tmp_path))
    with pytest.raises(SystemExit) as exited:
        cli.main(["sweep", scene, "--list", "--set", "ball.root.radius=0.1:0.2:2"])
    assert exited.value.code == 2
    assert "argument --list: not allowed with argument --set" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["sweep", scene])
    assert "the following arguments are required: -o/--output, --set" in capsys.readouterr().err


def test_an_unknown_key_suggests_the_named_one(tmp_path):
    from mi_sdf.apps.sweep import Sweep, SweepError
    scene = tmp_path / "named.xml"
    scene.write_text(write_scene(tmp_path).read_text().replace(
        '<texture type="sdf_sphere">', '<texture type="sdf_sphere" id="core">'))
    with pytest.raises(SweepError, match=r"no parameter 'ball\.core\.radios' \(did you mean "
                                         r"ball\.core\.radius\?\)"):
        Sweep(scene, ["ball.core.radios=0.4:0.8:2"], str(tmp_path / "out"))
