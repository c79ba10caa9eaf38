"""The Mitsuba layer: every shipped scene loads and shows its SDFs where they
are, the scene format and its errors, parameters through mi.traverse, the
sdf_aov channels against Mitsuba's aov on its analytic sphere, and several
SDF shapes traced through one dispatch as a chain of them would be."""

import glob
import os

import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from conftest import SCENES
from helpers import evaluate
from scenes_util import BSDFS, studio


def _load_string(body):
    return mi.load_string(f'<scene version="3.0.0">{body}</scene>')


@pytest.mark.parametrize("path", sorted(glob.glob(os.path.join(SCENES, "*.xml"))),
                         ids=os.path.basename)
def test_every_scene_file_loads_and_renders_small(path):
    scene = mi.load_file(path, resx=16, resy=12)
    img = np.array(mi.render(scene, spp=2, seed=0))
    assert img.shape[:2] == (12, 16)
    assert np.all(np.isfinite(img)) and img.mean() > 0.01
    _assert_sdfs_visible(scene)


def _assert_sdfs_visible(scene):
    """The camera sees every scene's SDFs where they are, through the tracer
    that the integrators use: the pixels whose centre ray meets an SDF
    before any mesh, found by tracing each shape's tree directly
    (mi_sdf.trace, outside the scene plan) against Embree's meshes, are
    SDF hits of the scene's tracer, at the same distance. (A render's
    mean brightness passes with an invisible SDF: the background shows.)"""
    from mi_sdf.plugins.scene.queries import SceneQueries
    from mi_sdf.plugins.shape.sdf_shape import SDFShape
    w, h = scene.sensors()[0].film().size()
    x, y = np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h)
    ray, _ = scene.sensors()[0].sample_ray(0.0, 0.5, mi.Point2f(x.ravel(), y.ravel()),
                                           mi.Point2f(0.5))
    ray = mi.Ray3f(ray)
    t_sdf = np.full(w * h, np.inf)
    for shape in (s for s in scene.shapes() if isinstance(s, SDFShape)):
        r = mi_sdf.trace(shape.root, ray, eps=shape.eps, method=shape.method)
        t_sdf = np.minimum(t_sdf, np.array(r.t))
    seen = t_sdf < np.array(scene.ray_intersect(ray).t)
    assert seen.mean() > 0.05  # every scene shows an SDF
    hit = SceneQueries(scene).ray_intersect(ray)
    found, t = np.array(hit.sdf_found), np.array(hit.si.t)
    assert np.mean(found[seen]) > 0.98
    np.testing.assert_allclose(t[seen & found], t_sdf[seen & found], rtol=1e-3)


AOV_SPHERE = {**mi_sdf.sphere(radius=1.0).to_dict(eps=1e-5)}


def test_aov_depth_and_normal_match_mitsubas_analytic_sphere():
    ref = studio({"type": "sphere", "radius": 1.0},
                 extra={"integrator": {"type": "aov", "aovs": "dd:depth,nn:sh_normal,pp:position"}})
    test = studio(AOV_SPHERE, extra={"integrator": {"type": "sdf_aov",
                                                    "aovs": "depth,normal"}})
    a = np.array(mi.render(ref, spp=1, seed=7))
    b = np.array(mi.render(test, spp=1, seed=7))[..., 3:]  # after the RGB channels
    da, db = a[..., 0], b[..., 0]
    na, nb, pa = a[..., 1:4], b[..., 1:4], a[..., 4:7]
    hit_a, hit_b = da > 0, db > 0
    # Identical camera rays: only rays grazing within eps may disagree.
    assert (hit_a != hit_b).sum() <= 0.005 * hit_a.sum()
    both = hit_a & hit_b
    # A hit lies where f <= eps, i.e. within eps / cos(incidence) before the
    # surface (plus float32 rounding of t).
    view = pa - np.array([0.8, 1.6, 4.2])
    view /= np.linalg.norm(view, axis=-1, keepdims=True)
    cos = np.abs((view * na).sum(-1))[both]
    err = (da - db)[both]
    eps = 1e-5
    assert np.all(err >= -1e-6 * da[both])  # never behind the surface
    steep = cos > 0.05
    assert np.all(err[steep] <= eps / cos[steep] + 1e-6 * da[both][steep])
    normal_cos = (na[both] * nb[both]).sum(-1)
    assert np.percentile(normal_cos, 1) > 0.9999 and normal_cos.min() > 0.999


@pytest.mark.parametrize("method", ["hart", "auto"])
def test_aov_iterations_and_residual_are_reported(method):
    csg = mi_sdf.box(half_extents=(0.7, 0.7, 0.7)) - mi_sdf.sphere(radius=0.85)
    test = studio(csg.to_dict(method=method),
                  extra={"integrator": {"type": "sdf_aov", "aovs": "iterations,residual"}})
    b = np.array(mi.render(test, spp=1, seed=0))
    it, res = b[..., 3], b[..., 4]
    assert it.min() == 0  # rays that miss the bounds cost nothing
    if method == "hart":
        assert it.max() >= 8  # rays near the CSG edges crawl
    else:
        # auto picks ray-CSG: two closed-form intervals, in units of the
        # whole tree's evaluation (one-sided: no start test).
        assert [s for s in test.shapes() if hasattr(s, "settings")][0].method == "csg"
        assert it.max() == 1.0
    eps = [s for s in test.shapes() if hasattr(s, "settings")][0].eps
    # The default eps follows the object's size (4e-6 of its diagonal).
    assert eps == pytest.approx(4e-6 * np.sqrt(3) * 1.4)
    assert np.all(res <= eps * (1 + 1e-6))


def test_parameters_appear_in_traverse_and_update_the_shape():
    scene = studio({**mi_sdf.sphere(radius=1.0).to_dict(), "id": "ball"},
                   extra={"integrator": {"type": "sdf_aov", "aovs": "depth"}})
    params = mi.traverse(scene)
    assert "ball.root.radius" in params and "ball.root.center" in params
    camera = np.linalg.norm([0.8, 1.6, 4.2])

    def centre_depth():
        img = np.array(mi.render(scene, spp=1, seed=0))
        return img[24, 24, 3]

    assert abs(centre_depth() - (camera - 1.0)) < 0.02
    params["ball.root.radius"] = 0.5
    params.update()
    assert abs(centre_depth() - (camera - 0.5)) < 0.02
    params["ball.root.radius"] = -1.0
    with pytest.raises(ValueError, match="'radius'"):
        params.update()


def test_to_dict_round_trips_through_the_scene_format(rng):
    tree = mi_sdf.smooth_union(
        mi_sdf.box(half_extents=(0.5, 0.3, 0.4)).rotate((0, 1, 0), 30),
        mi_sdf.twist(mi_sdf.torus(center=(0, 0.2, 0)), rate=20) - mi_sdf.sphere(radius=0.3),
        k=0.1)
    scene = mi.load_dict({"type": "scene", "s": tree.to_dict()})
    shape = [s for s in scene.shapes() if s.id() == "s"][0]
    q = rng.uniform(-1.5, 1.5, size=(500, 3))
    np.testing.assert_allclose(evaluate(shape.root, q), evaluate(tree, q), atol=1e-6)


def test_xml_nodes_with_to_world_and_shape_to_world():
    scene = _load_string('''
        <shape type="sdf" id="s">
            <transform name="to_world"><translate x="2"/></transform>
            <texture type="sdf_box">
                <vector name="half_extents" value="1, 0.5, 0.25"/>
                <transform name="to_world"><rotate y="1" angle="90"/></transform>
            </texture>
        </shape>''')
    shape = [s for s in scene.shapes() if s.id() == "s"][0]
    b = shape.root.bbox()
    np.testing.assert_allclose(list(b.min), [1.75, -0.5, -1], atol=1e-6)
    np.testing.assert_allclose(list(b.max), [2.25, 0.5, 1], atol=1e-6)


BAD_SCENES = [
    ('<shape type="sdf"><texture type="sdf_spheer"/></shape>', "sdf_spheer"),
    ('<shape type="sdf"><texture type="sdf_union"><texture type="sdf_sphere"/></texture></shape>',
     r"sdf_union.*at least 2 child"),
    ('<shape type="sdf"><texture type="sdf_complement"/></shape>', r"sdf_complement.*1 child"),
    ('<shape type="sdf"><texture type="sdf_sphere"><string name="radius" value="big"/>'
     '</texture></shape>', r"sdf_sphere.*'radius' must be a number"),
    ('<shape type="sdf"><texture type="sdf_sphere" id="ball"><float name="radius" value="-1"/>'
     '</texture></shape>', r"sdf_sphere 'ball'.*'radius' must be > 0"),
    ('<shape type="sdf"><texture type="sdf_sphere"><float name="radiuss" value="1"/>'
     '</texture></shape>', r"sdf_sphere.*unknown parameter.*radiuss"),
    ('<shape type="sdf" id="s"/>', r"sdf shape 's'.*exactly one SDF node"),
    ('<shape type="sdf"><texture type="sdf_plane"/></shape>', r"sdf shape.*unbounded"),
    ('<shape type="sdf"><texture type="sdf_sphere"/><float name="eps" value="-1"/></shape>',
     r"sdf shape.*'eps'"),
    ('<shape type="sdf"><texture type="sdf_sphere"/><sensor type="perspective"/></shape>',
     r"sdf shape: unexpected child.*expected SDF nodes \(sdf_\*\), a BSDF, an area emitter and .interior./.exterior. media"),
    ('<shape type="sdf"><texture type="sdf_union"><texture type="sdf_sphere"/>'
     '<bsdf type="diffuse"/></texture></shape>', r"sdf_union.*not an SDF node"),
    ('<shape type="sdf"><texture type="sdf_sphere"><transform name="to_world">'
     '<scale x="0"/></transform></texture></shape>', r"sdf_sphere.*singular"),
]


@pytest.mark.parametrize("body,pattern", BAD_SCENES, ids=[p for _, p in BAD_SCENES])
def test_malformed_scenes_fail_at_load_naming_node_and_parameter(body, pattern):
    with pytest.raises(Exception, match=pattern):
        _load_string(body)


def test_sdf_aov_rejects_unknown_channels():
    with pytest.raises(Exception, match="sdf_aov.*'aovs'.*colour"):
        mi.load_dict({"type": "sdf_aov", "aovs": "depth,colour"})


def test_sdf_shapes_sharing_a_bsdf_are_not_merged_by_the_loader():
    """Mitsuba merges meshes with the same BSDF at load time; the SDF proxies
    must survive it (each keeps its own tree)."""
    bsdf = {"type": "roughplastic"}
    scene = mi.load_dict({"type": "scene",
                          "a": {**mi_sdf.sphere().to_dict(), "bsdf": bsdf},
                          "b": {**mi_sdf.box().translate((3, 0, 0)).to_dict(), "bsdf": bsdf},
                          "c": {**mi_sdf.torus().translate((-3, 0, 0)).to_dict(), "bsdf": bsdf}})
    from mi_sdf.plugins.scene.plan import sdf_shapes
    assert sorted(s.id() for s in sdf_shapes(scene)) == ["a", "b", "c"]


def test_transform_parameters_update_through_traverse():
    scene = mi.load_dict({"type": "scene", "s": mi_sdf.sphere(radius=0.5).translate(
        (1, 0, 0)).to_dict()})
    params = mi.traverse(scene)
    key = "s.root.to_world"
    assert key in params
    params[key] = mi.Transform4f().translate([0, 2, 0])
    params.update()
    shape = [s for s in scene.shapes() if s.id() == "s"][0]
    b = shape.root.bbox()
    np.testing.assert_allclose([b.min[1], b.max[1]], [1.5, 2.5], atol=1e-6)


def _several_sdfs():
    """Overlapping shapes of different materials and strategies (their boxes
    overlap, so the nearest hit must win whatever the order), plus glass."""
    return {
        "a": {**mi_sdf.sphere(radius=0.6, center=(-0.3, 0, 0)).to_dict(), "bsdf": BSDFS["diffuse"]},
        "b": {**(mi_sdf.box(half_extents=(0.5, 0.4, 0.5), center=(0.3, 0.1, 0.2))
                 - mi_sdf.sphere(radius=0.3, center=(0.3, 0.4, 0.6))).to_dict(),
              "bsdf": BSDFS["roughconductor"]},
        "c": {**mi_sdf.torus(major_radius=0.5, minor_radius=0.15).translate((0, -0.6, 0.3)).to_dict(),
              "bsdf": BSDFS["dielectric"]},
    }


def _plan_module():
    """The plan module the loaded plugins use (the plugins reload per variant)."""
    import sys
    from mi_sdf.plugins.scene.plan import ScenePlan
    return sys.modules[ScenePlan.__module__]


def _dispatch_and_chain(monkeypatch, integrator):
    scene = studio(None, extra={**_several_sdfs(), "integrator": integrator})
    dispatched = np.array(mi.render(scene, spp=8, seed=3))
    with monkeypatch.context() as m:
        m.setattr(_plan_module(), "DISPATCH_MIN_SHAPES", 10 ** 9)
        chained = np.array(mi.render(scene, spp=8, seed=3))
    return dispatched, chained


@pytest.mark.parametrize("integrator", [{"type": "sdf_path"},
                                        {"type": "sdf_aov", "aovs": "depth,position,normal"}])
def test_several_sdf_shapes_through_one_dispatch_render_as_a_chain_does(monkeypatch, integrator):
    """Front-to-back dispatch over the shapes and one surface interaction for
    the winner give the same image as tracing the shapes one after another."""
    dispatched, chained = _dispatch_and_chain(monkeypatch, integrator)
    assert np.all(np.isfinite(dispatched)) and dispatched.max() > 0
    np.testing.assert_allclose(dispatched, chained, rtol=1e-4, atol=1e-5)


def test_dispatch_skips_shapes_behind_the_nearest_hit(monkeypatch):
    """Marched spheres one behind another on the view axis, listed far to
    near: the chain traces the far ones first (clipped only by the floor),
    the dispatch traces the near one first and skips boxes behind its hit."""
    from mi_sdf.plugins.scene.queries import SceneQueries
    camera = np.array([0.8, 1.6, 4.2])
    spheres = {f"s{k}": mi_sdf.sphere(radius=0.3, center=tuple(s * camera)).to_dict(method="hart")
               for k, s in enumerate((-0.3, 0.0, 0.3))}
    scene = studio(None, extra={**spheres, "integrator": {"type": "sdf_aov", "aovs": "iterations"}})
    assert [s.id() for s in SceneQueries(scene).sdfs] == ["s0", "s1", "s2"]
    dispatched = np.array(mi.render(scene, spp=1, seed=0))[..., -1]
    with monkeypatch.context() as m:
        m.setattr(_plan_module(), "DISPATCH_MIN_SHAPES", 10 ** 9)
        chained = np.array(mi.render(scene, spp=1, seed=0))[..., -1]
    assert np.all(dispatched <= chained + 1e-6)
    assert dispatched.sum() < 0.7 * chained.sum()
