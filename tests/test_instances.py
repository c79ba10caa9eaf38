"""``sdf`` shapes inside a ``shapegroup``, placed by Mitsuba's ``instance``:
the copies render as the same shapes placed by hand (through the dispatch or
alone, scanned or through the hierarchy), each hit names its instance and
lies on the placed surface, far from the origin too, and instances whose
shapegroups cannot be told apart are refused in one line."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from scenes_util import noise_ratio, render, studio

T = mi.ScalarTransform4f
PART = (mi_sdf.box(half_extents=(0.5, 0.5, 0.5)) - mi_sdf.sphere(radius=0.62)).to_dict(
    bsdf={"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.4, 0.2]}})
#: A rotation, a uniform scale and a non-uniform one (its normals need the
#: inverse transpose).
PLACES = [T().translate([-0.95, 0.0, 0.0]).rotate([0, 1, 0], 30),
          T().translate([0.9, 0.2, 0.0]).rotate([1, 1, 0], 40).scale(0.7),
          T().translate([0.0, 0.3, -1.2]).scale([1.4, 0.6, 0.9])]


def _instanced(places=PLACES, part=PART):
    shapes = {"group": {"type": "shapegroup", "part": part}}
    for k, to_world in enumerate(places):
        shapes[f"copy{k}"] = {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                              "to_world": to_world}
    return shapes


def _placed(places=PLACES, part=PART):
    return {f"part{k}": {**part, "to_world": to_world} for k, to_world in enumerate(places)}


def test_instances_render_as_placed_copies_within_noise():
    instanced = render(studio(None, extra=_instanced()), seed=1)
    ref_a = render(studio(None, extra=_placed()), seed=2)
    ref_b = render(studio(None, extra=_placed()), seed=3)
    empty = render(studio(None), seed=1)
    # The copies are there (not silently invisible), and look like the placed ones.
    assert np.abs(instanced - empty).mean() > 10 * np.abs(ref_b - ref_a).mean() / 8
    assert noise_ratio(instanced, ref_a, ref_b) < 1.3


def test_one_instance_is_traced_without_the_dispatch():
    """A single instance (chain path, no dispatch) is placed too."""
    places = PLACES[2:]
    instanced = render(studio(None, extra=_instanced(places)), seed=1)
    ref_a = render(studio(None, extra=_placed(places)), seed=2)
    ref_b = render(studio(None, extra=_placed(places)), seed=3)
    assert noise_ratio(instanced, ref_a, ref_b) < 1.3


def test_each_hit_knows_its_instance_and_lies_on_the_placed_surface():
    from mi_sdf.plugins.scene.queries import SceneQueries
    scene = studio(None, extra=_instanced())
    tracer = SceneQueries(scene)
    assert len(tracer.placements) == 3 and len(tracer.sdfs) == 1
    instances = {s.id(): s for s in scene.shapes() if s.class_name() == "Instance"}
    for k, to_world in enumerate(PLACES):
        # Rays down the copy's own y axis onto its top face, outside the
        # hole the sphere bores into it (radius 0.37 there).
        origin = [to_world @ mi.ScalarPoint3f(x, 3.0, z) for x in (-0.42, 0.44)
                  for z in (-0.43, 0.41)]
        down = dr.normalize(to_world @ mi.ScalarVector3f(0.0, -1.0, 0.0))
        ray = mi.Ray3f(mi.Point3f(*np.array(origin, dtype=np.float32).T), mi.Vector3f(down))
        hit = tracer.ray_intersect(ray)
        assert np.all(hit.si.is_valid())
        assert np.all(hit.si.instance == mi.ShapePtr(instances[f"copy{k}"]))
        # Position and normal are the placed part's (the tree with to_world applied).
        placed = (mi_sdf.box(half_extents=(0.5, 0.5, 0.5)) -
                  mi_sdf.sphere(radius=0.62)).transform(to_world)
        assert np.max(np.abs(placed.eval(hit.si.p))) < 1e-4
        n = np.array(placed.normal(hit.si.p))
        assert np.min(np.sum(n * np.array(hit.si.n), axis=0)) > 1 - 1e-4
        assert np.min(np.sum(n * np.array(hit.si.sh_frame.n), axis=0)) > 1 - 1e-4


@pytest.mark.parametrize("distance", [1e3, 1e4, 1e5])
def test_an_instance_far_from_the_origin_is_placed(distance):
    """Mitsuba places an instance's bounds in float32: 1e4 away their
    rounding exceeds any fraction of the part's size, and a copy matched by
    bounds alone would be dropped (invisible)."""
    from mi_sdf.plugins.scene.queries import SceneQueries
    to_world = T().translate([distance, 0.0, 0.0]).rotate([0, 1, 0], 30)
    scene = mi.load_dict({"type": "scene", **_instanced([to_world])})
    tracer = SceneQueries(scene)
    assert len(tracer.placements) == 1
    o = to_world @ mi.ScalarPoint3f(0.44, 3.0, 0.41)
    ray = mi.Ray3f(mi.Point3f(*o), mi.Vector3f(to_world @ mi.ScalarVector3f(0, -1, 0)))
    hit = tracer.ray_intersect(ray)
    assert hit.si.is_valid()[0] and abs(hit.si.t[0] - 2.5) < 1e-2 * max(1.0, distance / 1e3)


def test_instances_of_shapegroups_that_cannot_be_told_apart_are_refused():
    other = {**PART, "bsdf": {"type": "diffuse"}}
    extra = {"a": {"type": "shapegroup", "part": PART},
             "b": {"type": "shapegroup", "part": other},
             "copy": {"type": "instance", "shapegroup": {"type": "ref", "id": "a"}}}
    from mi_sdf.plugins.scene.plan import ScenePlan
    with pytest.raises(ValueError, match=r"instance 'copy': cannot tell which of the "
                                         r"shapegroups \['a', 'b'\]"):
        ScenePlan(studio(None, extra=extra))


def test_the_hierarchy_renders_as_the_scan_over_the_placements(monkeypatch):
    """From BVH_MIN_PLACEMENTS placements on, the dispatch walks a hierarchy
    over their bounds instead of comparing every box entry: the same image
    for instanced copies (each box placed by its instance)."""
    from mi_sdf.plugins.scene import placements
    scene = studio(None, extra=_instanced())
    with monkeypatch.context() as m:
        m.setattr(placements, "BVH_MIN_PLACEMENTS", 10 ** 9)
        scanned = render(scene, seed=4)
    with monkeypatch.context() as m:
        m.setattr(placements, "BVH_MIN_PLACEMENTS", 2)
        walked = render(scene, seed=4)
    assert scanned.max() > 0
    np.testing.assert_allclose(walked, scanned, rtol=1e-4, atol=1e-5)
