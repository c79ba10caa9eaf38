"""The hierarchy over the placed SDFs' bounds (plugins/scene/bvh.py): the same hits
as comparing every box, nearest placements first, and the scene's
placements kept between renders until the scene changes."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from scenes_util import noise_ratio, recorded, render, studio

T = mi.ScalarTransform4f
RNG = np.random.default_rng(7)


def _cluster():
    """Spheres whose boxes overlap, a small one nested in the box of a
    large shell, and a large ring whose box holds the others' centre: rays
    start inside boxes, enter several at once, and end in nested ones."""
    shapes = {}
    for k, (c, r) in enumerate(zip(RNG.uniform(-0.8, 0.8, (9, 3)), RNG.uniform(0.1, 0.4, 9))):
        shapes[f"s{k}"] = mi_sdf.sphere(radius=float(r), center=tuple(map(float, c))).to_dict()
    shapes["shell"] = mi_sdf.sphere(radius=0.5, center=(1.5, 0.0, 0.0)).shell(0.05).to_dict()
    shapes["inner"] = mi_sdf.sphere(radius=0.1, center=(1.5, 0.1, 0.0)).to_dict()
    shapes["ring"] = mi_sdf.torus(major_radius=1.6, minor_radius=0.08).to_dict()
    return shapes


def _tracer(scene, bvh_min, monkeypatch):
    from mi_sdf.plugins.scene import placements
    from mi_sdf.plugins.scene.queries import SceneQueries
    monkeypatch.setattr(placements, "BVH_MIN_PLACEMENTS", bvh_min)
    tracer = SceneQueries(scene)
    assert (tracer._bvh is not None) == (len(tracer.placements) >= bvh_min)
    return tracer


def _rays(n=4000):
    """Rays from inside and around the cluster towards it (the shell too),
    every direction octant."""
    o = RNG.uniform(-2.2, 2.2, (n, 3)).astype(np.float32)
    target = RNG.uniform(-0.8, 0.8, (n, 3))
    target[: n // 4] += [1.5, 0.0, 0.0]
    d = target - o
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    maxt = RNG.uniform(0.2, 6.0, n).astype(np.float32)
    return mi.Ray3f(mi.Point3f(*o.T), mi.Vector3f(*d.T), mi.Float(maxt)), mi.Ray3f(
        mi.Point3f(*o.T), mi.Vector3f(*d.T))


@pytest.mark.parametrize("instanced", [False, True])
@pytest.mark.slow
def test_walked_hits_are_the_scanned_hits(monkeypatch, instanced):
    """Nearest hits and shadow-ray tests through the hierarchy equal those
    of the scan over every box, for rays starting inside boxes too;
    instanced copies share the hierarchy with the top-level shapes."""
    extra = _cluster()
    if instanced:
        extra["group"] = {"type": "shapegroup", "part": extra.pop("s0")}
        for k, x in enumerate((-1.2, 0.0, 1.2)):
            extra[f"copy{k}"] = {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                                 "to_world": T().translate([x, 0.7, -0.3]).scale(0.6)}
    scene = mi.load_dict({"type": "scene", **extra})
    walked, scanned = _tracer(scene, 2, monkeypatch), _tracer(scene, 10 ** 9, monkeypatch)
    shadow, ray = _rays()
    a, b = walked.ray_intersect(ray), scanned.ray_intersect(ray)
    assert 0.2 < np.mean(b.sdf_found) < 0.95  # (hits and misses both tested)
    assert np.array_equal(a.sdf_found, b.sdf_found)
    # (Rays starting inside two overlapping solids hit both at t = 0, a tie
    # either may win.)
    ahead = np.array(b.sdf_found) & (np.array(b.si.t) > 0)
    assert np.array_equal(np.array(a.sdf_index)[ahead], np.array(b.sdf_index)[ahead])
    np.testing.assert_allclose(np.array(a.si.t)[b.sdf_found], np.array(b.si.t)[b.sdf_found],
                               rtol=1e-6, atol=1e-6)
    blocked = walked.ray_test(shadow)
    assert 0.1 < np.mean(blocked) < 0.9
    assert np.array_equal(blocked, scanned.ray_test(shadow))
    # (and the shadow rays are right, not merely consistent: blocked exactly
    # when the nearest hit lies before maxt)
    nearest = walked.ray_intersect(ray)
    assert np.array_equal(blocked, nearest.sdf_found & (nearest.si.t < shadow.maxt))


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_the_nearest_placement_is_traced_first_and_the_rest_skipped(monkeypatch, direction):
    """A ray along a row of 16 marched spheres, from either end: walked front
    to back, the sphere it meets first is traced first, and its hit ends
    the walk: the ray's evaluations are that one sphere's (a sphere behind
    it traced before it would add its own march)."""
    row = {f"s{k}": mi_sdf.sphere(radius=0.3, center=(k - 7.5, 0.0, 0.0)).to_dict(method="hart")
           for k in RNG.permutation(16)}
    tracer = _tracer(mi.load_dict({"type": "scene", **row}), 2, monkeypatch)
    one = _tracer(mi.load_dict({"type": "scene", "s": row["s0" if direction > 0 else "s15"],
                                "far": mi_sdf.sphere(radius=0.3, center=(0, 9, 0)).to_dict(
                                    method="hart")}), 2, monkeypatch)
    ray = mi.Ray3f(mi.Point3f(-12.0 * direction, 0.05, 0.02), mi.Vector3f(direction, 0, 0))
    hit, ref = tracer.ray_intersect(ray), one.ray_intersect(ray)
    assert hit.sdf_found[0] and abs(hit.si.t[0] - ref.si.t[0]) < 1e-5
    assert ref.iterations[0] >= 2 and hit.iterations[0] == ref.iterations[0]


def _recorded_loops(n):
    """The loop labels a render of a scene of ``n`` spheres records, and
    whether ``--explain`` says it walks a hierarchy."""
    from mi_sdf.plugins.scene.plan import ScenePlan
    spheres = {f"s{k}": mi_sdf.sphere(radius=0.1, center=(0.3 * k - 1.0, 0.0, 0.0)).to_dict()
               for k in range(n)}
    scene = studio(None, size=8, spp=1, max_depth=2, extra=spheres)
    explained = "walking a hierarchy over their bounds" in "\n".join(ScenePlan(scene).explain())
    return recorded(scene).loops, explained


def test_the_hierarchy_is_walked_from_bvh_min_placements_on():
    from mi_sdf.plugins.scene.placements import BVH_MIN_PLACEMENTS
    walked, explained = _recorded_loops(BVH_MIN_PLACEMENTS)
    assert "sdf_bvh" in walked and explained
    scanned, explained = _recorded_loops(BVH_MIN_PLACEMENTS - 1)
    assert "sdf_bvh" not in scanned and "sdf_dispatch" in scanned and not explained


def _grid(n_side, analytic):
    spacing = 2.4 / n_side
    shapes = {}
    for i in range(n_side):
        for j in range(n_side):
            c = [(i + 0.5) * spacing - 1.2, -0.6 + 0.1 * ((i + j) % 3), (j + 0.5) * spacing - 1.2]
            shapes[f"s{i}_{j}"] = ({"type": "sphere", "center": c, "radius": 0.4 * spacing}
                                   if analytic else
                                   mi_sdf.sphere(radius=0.4 * spacing, center=tuple(c)).to_dict())
    return shapes


def test_many_sdf_spheres_render_as_mitsubas_spheres():
    """16 SDF spheres through the hierarchy against Mitsuba's own spheres
    with its `path` integrator, within noise."""
    test = render(studio(None, size=32, spp=16, max_depth=3, extra=_grid(4, False)), seed=1)
    ref = [render(studio(None, integrator="path", size=32, spp=16, max_depth=3,
                         extra=_grid(4, True)), seed=s) for s in (2, 3)]
    assert noise_ratio(test, *ref) < 1.3


def test_placements_are_kept_between_renders_until_the_scene_changes(monkeypatch):
    """The second render finds no placements (they are kept); writing a
    radius, which moves the boxes, makes new ones, and the image is that of
    a scene loaded with the new radius."""
    from mi_sdf.plugins.scene import placements
    scene = studio(None, size=16, spp=4, max_depth=2, extra=_grid(3, False))
    render(scene, seed=0)
    found = []
    real = placements.sdf_placements
    monkeypatch.setattr(placements, "sdf_placements", lambda s: found.append(1) or real(s))
    render(scene, seed=0)
    assert found == []
    params = mi.traverse(scene)
    params["s1_1.root.radius"] = 0.55  # (well outside its old box)
    params.update()
    changed = render(scene, seed=0)
    assert found == [1]
    grid = _grid(3, False)
    grid["s1_1"] = mi_sdf.sphere(radius=0.55, center=grid["s1_1"]["root"]["center"]).to_dict()
    np.testing.assert_allclose(changed, render(studio(None, size=16, spp=4, max_depth=2,
                                                      extra=grid), seed=0), atol=1e-5)


def test_a_moved_instance_is_seen_at_its_new_place():
    part = mi_sdf.sphere(radius=0.3).to_dict()
    extra = {"group": {"type": "shapegroup", "part": part}}
    for k in range(8):
        extra[f"copy{k}"] = {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                             "to_world": T().translate([0.7 * k - 2.5, 0.0, 0.0])}
    scene = studio(None, size=16, spp=4, max_depth=2, extra=extra)
    before = render(scene, seed=0)
    params = mi.traverse(scene)
    params["copy3.to_world"] = mi.Transform4f().translate([0.0, 1.0, 0.0])
    params.update()
    after = render(scene, seed=0)
    extra["copy3"]["to_world"] = T().translate([0.0, 1.0, 0.0])
    ref = render(studio(None, size=16, spp=4, max_depth=2, extra=extra), seed=0)
    assert np.abs(after - before).max() > 0.1
    np.testing.assert_allclose(after, ref, atol=1e-5)


# ------------------------------------------- shapes sharing one tracer
def _mixed():
    """Spheres of different radii and centres (one structure), boxes (a
    second), capsules whose end points coincide or not (the same classes,
    but a host decision steers the code: they must not share), glass
    spheres (two-sided tracing: a structure of their own)."""
    shapes = _grid(3, False)
    for k in range(3):
        shapes[f"b{k}"] = mi_sdf.box(half_extents=(0.1 + 0.05 * k,) * 3,
                                     center=(-0.9 + 0.9 * k, 0.1, 1.3)).to_dict()
    shapes["c0"] = mi_sdf.capsule(a=(-1.2, 0.3, -1.4), b=(-0.4, 0.5, -1.4), radius=0.12).to_dict()
    shapes["c1"] = mi_sdf.capsule(a=(0.6, 0.3, -1.4), b=(0.6, 0.3, -1.4), radius=0.2).to_dict()
    for k in range(2):
        shapes[f"g{k}"] = mi_sdf.sphere(radius=0.2, center=(1.3, 0.0, 0.6 * k)).to_dict(
            bsdf={"type": "dielectric"})
    return shapes


def _traced(monkeypatch, scene):
    """How many tracers a render traces (calls of tracing.trace)."""
    from mi_sdf.plugins.scene import queries
    calls = []
    real = queries.trace
    monkeypatch.setattr(queries, "trace", lambda *a, **k: calls.append(1) or real(*a, **k))
    image = render(scene, seed=3)
    monkeypatch.setattr(queries, "trace", real)
    return len(calls), image


@pytest.mark.slow
def test_shapes_of_one_structure_share_a_tracer_and_render_as_their_own(monkeypatch):
    """The mixed scene's 16 shapes form 5 groups (spheres, boxes, each
    capsule alone, glass spheres): each call site traces 5 tracers instead
    of 16, and the image is the one each shape traced by its own code
    gives."""
    from mi_sdf.plugins.scene import groups
    from mi_sdf.plugins.scene.queries import SceneQueries
    scene = studio(None, size=24, spp=4, max_depth=3, extra=_mixed())
    found = SceneQueries(scene).dispatch.groups[0]
    assert sorted(len(g.members) for g in found) == [1, 1, 2, 3, 9]
    grouped_calls, grouped = _traced(monkeypatch, scene)
    monkeypatch.setattr(groups, "GROUP_MIN_SHAPES", 10 ** 9)
    scene = studio(None, size=24, spp=4, max_depth=3, extra=_mixed())
    assert SceneQueries(scene).dispatch.groups is None
    own_calls, own = _traced(monkeypatch, scene)
    assert grouped_calls * 16 == own_calls * 5
    assert grouped.max() > 0
    np.testing.assert_allclose(grouped, own, rtol=1e-4, atol=1e-5)


def test_grouped_hits_name_their_own_shape():
    """A hit on a grouped sphere carries that sphere's shape (its BSDF),
    not the representative's."""
    from mi_sdf.plugins.scene.queries import SceneQueries
    extra = _grid(3, False)
    scene = mi.load_dict({"type": "scene", **extra})
    tracer = SceneQueries(scene)
    assert len(tracer.dispatch.groups[0]) == 1
    ids = {s.id(): s for s in scene.shapes()}
    for name, d in extra.items():
        c = d["root"]["center"]
        ray = mi.Ray3f(mi.Point3f(c[0], c[1] + 3.0, c[2]), mi.Vector3f(0, -1, 0))
        hit = tracer.ray_intersect(ray)
        assert hit.si.shape == mi.ShapePtr(ids[name])
        assert abs(hit.si.t[0] - (3.0 - d["root"]["radius"])) < 1e-4
