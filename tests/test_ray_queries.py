"""mi_sdf.ray_intersect, ray_test, spawn_ray and spawn_ray_to: the exact
queries of meshes and sdf shapes together, for integrators of one's own.
They are the sdf_* integrators' queries, kept between calls (and not
keeping the scene alive), with the derivatives and ray flags of Mitsuba's
shapes, and they work inside symbolic loops, dr.freeze and
dr.suspend_grad."""

import gc
import weakref

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from mi_sdf.apps.frozen import freeze
from mi_sdf.plugins.scene import user_queries
from mi_sdf.plugins.scene.queries import SceneQueries

F = mi.RayFlags
T = mi.ScalarTransform4f
PART = mi_sdf.box((0.6, 0.5, 0.5)) - mi_sdf.sphere(0.7, center=(0.1, 0.0, 0.0))


def _ptr(x):
    """Registry ids of a pointer array (or of one object), as numpy."""
    if not dr.is_array_v(x):
        x = mi.ShapePtr(x)
    return np.array(dr.reinterpret_array(mi.UInt32, x))


def _rows(v):
    return np.stack([np.array(v[i]) for i in range(len(v))], axis=-1)


def _sdf(scene):
    return next(s for s in scene.shapes() if hasattr(s, "root"))


def _rays(o, d, maxt=None):
    o, d = np.asarray(o, np.float32), np.asarray(d, np.float32)
    ray = mi.Ray3f(mi.Point3f(*o.T), mi.Vector3f(*(d / np.linalg.norm(d, axis=1)[:, None]).T))
    if maxt is not None:
        ray.maxt = mi.Float(np.asarray(maxt, np.float32))
    return ray


def _grid(n=9, half=0.9, z=-5.0):
    x, y = np.meshgrid(np.linspace(-half, half, n), np.linspace(-half, half, n))
    o = np.stack([x.ravel(), y.ravel(), np.full(n * n, z)], axis=1)
    return o, np.tile([0.0, 0.0, 1.0], (n * n, 1))


def _sphere_scene(**shape):
    return mi.load_dict({"type": "scene", "s": {**mi_sdf.sphere(1.0).to_dict(), **shape}})


def _mixed_scene():
    """An sdf part, Mitsuba's sphere and a rectangle behind them."""
    return mi.load_dict({
        "type": "scene",
        "part": {**PART.to_dict(), "bsdf": {"type": "diffuse"}},
        "ball": {"type": "sphere", "radius": 0.4, "center": [1.2, 0.0, 0.0]},
        "wall": {"type": "rectangle", "to_world": T().translate([0, 0, -2]).scale(3)}})


def _random_rays(rng, n=400):
    o = rng.normal(size=(n, 3))
    o = 4.0 * o / np.linalg.norm(o, axis=1, keepdims=True)
    o[:, 2] = np.abs(o[:, 2]) + 1.0
    target = rng.uniform(-1.0, 1.0, size=(n, 3)) * [1.5, 0.8, 0.6]
    return _rays(o, target - o)


# ------------------------------------------------------------------ hits
def test_an_sdf_sphere_is_hit_on_its_surface_where_mitsuba_sees_its_proxy():
    scene = _sphere_scene()
    o, d = _grid()
    si = mi_sdf.ray_intersect(scene, _rays(o, d))
    r2 = (o[:, :2] ** 2).sum(1)
    inside = r2 < 1.0
    exact = 5.0 - np.sqrt(np.maximum(1.0 - r2, 0.0))
    t = np.array(si.t)
    assert np.array_equal(np.isfinite(t), inside)
    assert np.abs(t[inside] - exact[inside]).max() < 1e-5
    # (What the premise is: Mitsuba's own query hits the proxy mesh, off the surface.)
    proxy = np.array(scene.ray_intersect(_rays(o, d)).t)
    assert np.abs(proxy[inside] - exact[inside]).max() > 1e-4


def test_meshes_and_sdfs_meet_in_one_query_as_the_integrators_see_them(rng):
    scene = _mixed_scene()
    ray = _random_rays(rng)
    si = mi_sdf.ray_intersect(scene, ray)
    ref = SceneQueries(scene).ray_intersect(ray).si
    for field in ("t", "p", "n", "uv", "dp_du", "dp_dv", "wi"):
        assert np.array_equal(np.array(getattr(si, field)), np.array(getattr(ref, field)),
                              equal_nan=True), field
    assert np.array_equal(np.array(si.sh_frame.s), np.array(ref.sh_frame.s))
    assert np.array_equal(_ptr(si.shape), _ptr(ref.shape))
    # Each kind is hit by some ray: the sdf part, Mitsuba's sphere, the wall.
    hit = set(_ptr(si.shape)[np.isfinite(np.array(si.t))])
    assert {_ptr(s)[0] for s in scene.shapes()} <= hit


def test_an_sdf_hit_names_its_shape_its_bsdf_its_emitter_and_its_media():
    scene = mi.load_dict({"type": "scene", "s": {
        **mi_sdf.sphere(1.0).to_dict(), "bsdf": {"type": "roughplastic"},
        "emitter": {"type": "area"}, "interior": {"type": "homogeneous"}}})
    shape = _sdf(scene)
    ray = _rays([[0.2, 0.1, -5.0]], [[0.0, 0.0, 1.0]])
    si = mi_sdf.ray_intersect(scene, ray)
    assert _ptr(si.shape) == _ptr(shape)
    assert np.array_equal(np.array(dr.reinterpret_array(mi.UInt32, si.bsdf())),
                          np.array(dr.reinterpret_array(mi.UInt32, mi.BSDFPtr(shape.bsdf()))))
    assert np.array_equal(np.array(dr.reinterpret_array(mi.UInt32, si.emitter(scene))),
                          np.array(dr.reinterpret_array(
                              mi.UInt32, mi.EmitterPtr(shape.emitter()))))
    entering = si.target_medium(ray.d)
    assert np.array_equal(np.array(dr.reinterpret_array(mi.UInt32, entering)),
                          np.array(dr.reinterpret_array(
                              mi.UInt32, mi.MediumPtr(shape.interior_medium()))))
    assert np.array(dr.reinterpret_array(mi.UInt32, si.target_medium(-ray.d)))[0] == 0


def test_instanced_copies_are_hit_exactly_and_left_by_their_own_eps():
    """SDFs only in a shapegroup, placed by instances (one scaled by 3):
    each hit names its instance and lies on its copy's sphere, and a ray
    leaves each copy by the eps of its own scale."""
    scene = mi.load_dict({
        "type": "scene", "group": {"type": "shapegroup", "s": mi_sdf.sphere(0.5).to_dict()},
        **{f"copy{k}": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                        "to_world": T().translate([3.0 * k, 0, 0]).scale(1 + 2 * k)}
           for k in range(2)}})
    ray = _rays([[0.0, 0.0, -5.0], [3.0, 0.0, -5.0]], [[0, 0, 1], [0, 0, 1]])
    si = mi_sdf.ray_intersect(scene, ray)
    assert np.allclose(np.array(si.t), [4.5, 3.5], atol=1e-5)
    copies = [s for s in scene.shapes() if s.class_name() == "Instance"]
    assert np.array_equal(_ptr(si.instance), [_ptr(c)[0] for c in copies])
    offset = np.array(mi_sdf.spawn_ray(scene, si, -ray.d).o.z) - np.array(si.p.z)
    shape = user_queries.first_sdf_shape(scene)
    mitsuba = (1.0 + np.abs(_rows(si.p)).max(axis=1)) * mi.math.RayEpsilon
    assert np.allclose(-offset, 4 * shape.eps * np.array([1.0, 3.0]) + mitsuba, rtol=1e-3)


def test_ray_test_agrees_with_ray_intersect_before_maxt(rng):
    scene = _mixed_scene()
    ray = _random_rays(rng)
    t = np.array(mi_sdf.ray_intersect(scene, ray).t)
    maxt = np.where(np.isfinite(t), t * rng.uniform(0.5, 1.5, size=t.shape), 10.0)
    short = _rays(np.array(_rows(ray.o)), np.array(_rows(ray.d)), maxt)
    blocked = np.array(mi_sdf.ray_test(scene, short))
    assert np.array_equal(blocked, t < maxt)
    assert blocked.any() and not blocked.all()


def test_a_scene_without_sdfs_gets_mitsubas_own_queries(rng):
    scene = mi.load_dict({"type": "scene", "ball": {"type": "sphere"},
                          "wall": {"type": "rectangle", "to_world": T().translate([0, 0, -2])}})
    ray = _random_rays(rng)
    si, ref = mi_sdf.ray_intersect(scene, ray), scene.ray_intersect(ray)
    for field in ("t", "p", "n", "uv"):
        assert np.array_equal(np.array(getattr(si, field)), np.array(getattr(ref, field)))
    assert np.array_equal(np.array(mi_sdf.ray_test(scene, ray)), np.array(scene.ray_test(ray)))


# ------------------------------------------------------------ what is kept
def _kernels_of(call):
    """The hashes of the kernels that ``call()`` launches."""
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        dr.eval(call())
        return [k["hash"] for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


def test_repeated_calls_keep_the_table_and_compile_nothing_new(rng):
    """From the second call on (the first one evaluates the node tree's
    constants, as a first render does), a call launches the kernel the one
    before it compiled, and the arrays kept are the same."""
    scene = _mixed_scene()
    ray = _random_rays(rng)
    dr.eval(mi_sdf.ray_intersect(scene, ray))
    kept = vars(_sdf(scene))[user_queries.KEPT]
    table, inputs = kept.tables.kept, [x.index for x in kept.inputs if dr.is_array_v(x)]
    first = _kernels_of(lambda: mi_sdf.ray_intersect(scene, ray))
    assert first and _kernels_of(lambda: mi_sdf.ray_intersect(scene, ray)) == first
    assert vars(_sdf(scene))[user_queries.KEPT] is kept and kept.tables.kept is table
    assert [x.index for x in kept.inputs if dr.is_array_v(x)] == inputs
    # A new parameter value: a new table, and the hit moves.
    before = np.array(mi_sdf.ray_intersect(scene, ray).t)
    params = mi.traverse(scene)
    params["part.root.0.half_extents"] = mi.Vector3f(0.7, 0.5, 0.5)
    params.update()
    after = np.array(mi_sdf.ray_intersect(scene, ray).t)
    assert kept.tables.kept is not table and not np.array_equal(before, after)


def test_what_is_kept_does_not_keep_the_scene_alive():
    scene = _sphere_scene()
    mi_sdf.ray_intersect(scene, _rays([[0, 0, -5]], [[0, 0, 1]]))
    _sdf(scene).ray_intersect(_rays([[0, 0, -5]], [[0, 0, 1]]))
    alive = weakref.ref(_sdf(scene))
    del scene
    gc.collect()
    assert alive() is None


# ------------------------------------------------------------ derivatives
def _with_gradient(scene, key, make=None):
    params = mi.traverse(scene)
    value = mi.Float(0.0) if make else mi.Float(params[key])
    dr.enable_grad(value)
    params[key] = make(value) if make else value
    params.update()
    return value


POLE = ([[0.0, 0.0, -5.0]], [[0.0, 0.0, 1.0]])


@pytest.mark.parametrize("method", ["csg", "hart"])
def test_an_inflating_sphere_pole_hit_moves_back_forward_and_backward(method):
    """Solved on the ray (csg) or marched (hart: reverse mode cannot cross
    the march's loop, which is detached)."""
    scene = _sphere_scene(method=method)
    r = _with_gradient(scene, "s.root.radius")
    si = mi_sdf.ray_intersect(scene, _rays(*POLE))
    dr.forward(r)
    assert np.allclose(dr.grad(si.t), -1.0, atol=1e-5)
    assert np.allclose(_rows(dr.grad(si.p)), [[0, 0, -1]], atol=1e-5)
    dr.set_grad(r, 0.0)
    si = mi_sdf.ray_intersect(scene, _rays(*POLE))
    dr.backward(si.t)
    assert np.allclose(dr.grad(r), -1.0, atol=1e-5)


def _translated(v):
    return mi.Transform4f().translate(mi.Vector3f(v, 0.0, 0.0))


@pytest.mark.parametrize("flags", [F.All, F.All | F.FollowShape, F.All | F.DetachShape],
                         ids=["default", "follow", "detach"])
def test_a_translated_sphere_moves_its_hit_as_mitsubas_sphere(flags):
    """Forward derivatives of t, p and n for a translation along x, off
    the pole: Mitsuba's sphere with the same to_world gives the same."""
    ray = _rays([[0.3, 0.2, -5.0]], [[0.0, 0.0, 1.0]])
    out = {}
    for kind, shape in (("sdf", mi_sdf.sphere(1.0).to_dict()), ("mitsuba", {"type": "sphere"})):
        scene = mi.load_dict({"type": "scene", "s": shape})
        v = _with_gradient(scene, "s.to_world", _translated)
        si = (mi_sdf.ray_intersect(scene, ray, ray_flags=flags) if kind == "sdf" else
              scene.ray_intersect(ray, flags, False))
        dr.forward(v, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
        out[kind] = [np.ravel(_rows(dr.grad(x))) for x in (si.p, si.n)] + \
            [np.array(dr.grad(si.t))]
    for sdf, ref in zip(out["sdf"], out["mitsuba"]):
        assert np.allclose(sdf, ref, atol=1e-5), (sdf, ref)
    if flags & F.FollowShape:
        assert np.allclose(out["sdf"][0], [1, 0, 0])


def test_follow_shape_moves_an_inflating_spheres_point_outward():
    scene = _sphere_scene()
    r = _with_gradient(scene, "s.root.radius")
    ray = _rays([[0.3, 0.2, -5.0]], [[0.0, 0.0, 1.0]])
    si = mi_sdf.ray_intersect(scene, ray, ray_flags=F.All | F.FollowShape)
    dr.forward(r)
    n = np.ravel(_rows(si.n))
    assert np.allclose(np.ravel(_rows(dr.grad(si.p))), n, atol=1e-5)
    assert np.allclose(dr.grad(si.t), 0.0)


def test_detach_shape_drops_the_shapes_derivatives_and_keeps_the_rays():
    scene = _sphere_scene()
    r = _with_gradient(scene, "s.root.radius")
    ray = _rays(*POLE)
    dr.enable_grad(ray.o)
    si = mi_sdf.ray_intersect(scene, ray, ray_flags=F.All | F.DetachShape)
    dr.backward(si.t)
    assert dr.grad(r)[0] == 0.0
    assert np.allclose(_rows(dr.grad(ray.o)), [[0, 0, -1]], atol=1e-5)


def test_suspended_gradients_give_a_detached_interaction():
    scene = _sphere_scene()
    _with_gradient(scene, "s.root.radius")
    with dr.suspend_grad():
        si = mi_sdf.ray_intersect(scene, _rays(*POLE))
    assert not dr.grad_enabled(si.t) and not dr.grad_enabled(si.p)
    assert np.allclose(si.t, 4.0, atol=1e-5)


# ------------------------------------------------------------ loops, freeze
def _bounces(scene, ray, steps, body_of):
    """Mirror bounces of ``ray``: (depth reached, last origin)."""
    def body(ray, depth, active):
        si = mi_sdf.ray_intersect(scene, ray, active)
        active &= si.is_valid() & (depth < steps)
        new = mi_sdf.spawn_ray(scene, si, mi.reflect(-ray.d, si.n))
        ray = dr.select(active, new, ray)
        return ray, dr.select(active, depth + 1, depth), active
    return body_of(body, (ray, mi.UInt32(0), mi.Bool(True)))


def test_a_bounce_loop_in_dr_while_loop_equals_the_same_loop_unrolled(rng):
    scene = _mixed_scene()
    ray = _random_rays(rng)

    def symbolic(body, state):
        return dr.while_loop(state, lambda ray, depth, active: active, body)

    def unrolled(body, state):
        for _ in range(4):
            state = body(*state)
        return state
    a, b = _bounces(scene, ray, 3, symbolic), _bounces(scene, ray, 3, unrolled)
    assert np.array_equal(np.array(a[1]), np.array(b[1])) and np.array(a[1]).max() >= 2
    assert np.allclose(_rows(a[0].o), _rows(b[0].o), atol=1e-5)


def _shots(scene, o):
    ray = mi.Ray3f(o, mi.Vector3f(0.0, 0.0, 1.0))
    si = mi_sdf.ray_intersect(scene, ray)
    return si.t, mi_sdf.ray_test(scene, mi_sdf.spawn_ray(scene, si, -ray.d))


def _origins(shift):
    o = mi.Point3f(mi.Float([0.0, 0.5, 3.0, 1.2]) + shift, 0.1, -5.0)
    dr.make_opaque(o)
    return o


def _settled(frozen, scene, calls=6):
    for k in range(calls):
        frozen(scene, _origins(0.01 * k))
    return frozen.n_recordings


def test_a_frozen_function_taking_the_scene_replays_the_exact_queries():
    """Two sdf spheres (traced through the dispatch over their bounds) and
    a wall; the first sphere grows past its bounds as they were."""
    gc.collect()  # (earlier tests' scenes: dr.freeze traverses every live object)
    scene = mi.load_dict({"type": "scene", "s": mi_sdf.sphere(1.0).to_dict(),
                          "b": mi_sdf.sphere(0.3, center=(3.0, 0.0, 0.0)).to_dict(),
                          "wall": {"type": "rectangle", "to_world": T().translate([0, 0, 3])}})
    frozen = dr.freeze(_shots)
    with pytest.raises(RuntimeError) as refused:  # (dr.freeze's, the cause ours)
        frozen(scene, _origins(0.0))
    assert isinstance(refused.value.__cause__, ValueError)
    assert "once outside" in str(refused.value.__cause__)
    _shots(scene, _origins(0.0))  # (the queries prepared outside)
    recordings = _settled(frozen, scene)
    for shift in (0.02, 0.03):
        got, want = frozen(scene, _origins(shift)), _shots(scene, _origins(shift))
        assert np.array_equal(np.array(got[0]), np.array(want[0]))
        assert np.array_equal(np.array(got[1]), np.array(want[1]))
    assert frozen.n_recordings == recordings
    # New radii: the calls trace the new surface; once the values' layout
    # has settled (the first update turns the loaded values into written
    # ones), a new value replays.
    params = mi.traverse(scene)
    for radius in (1.3, 1.6):
        params["s.root.radius"] = radius
        params.update()
        recordings = frozen.n_recordings
        got, want = frozen(scene, _origins(0.0)), _shots(scene, _origins(0.0))
        assert np.array_equal(np.array(got[0]), np.array(want[0]))
        t = np.array(got[0])
        assert abs(t[0] - (5.0 - np.sqrt(radius ** 2 - 0.01))) < 1e-5
        assert abs(t[3] - (5.0 - np.sqrt(radius ** 2 - 1.45))) < 1e-5
        _settled(frozen, scene, calls=3)
    assert frozen.n_recordings == recordings


def test_mi_sdfs_freeze_needs_no_call_outside():
    gc.collect()
    scene = mi.load_dict({"type": "scene", "s": mi_sdf.sphere(1.0).to_dict()})
    frozen = freeze(_shots)
    t, _ = frozen(scene, _origins(0.0))  # (the first ray: at y = 0.1)
    assert abs(np.array(t)[0] - (5.0 - np.sqrt(0.99))) < 1e-5


# -------------------------------------------------------- secondary rays
def _capsule_scene(method):
    return mi.load_dict({"type": "scene", "s": {
        **mi_sdf.capsule((-30, 0, 0), (30, 0, 0), 0.2).to_dict(), "method": method,
        "proxy_resolution": 0}})


def test_spawned_rays_leave_the_eps_shell_where_mitsubas_offset_does_not():
    """A capsule 60 long, marched: its eps (4e-6 x its diagonal) exceeds
    Mitsuba's offset near its middle, where |p| is small."""
    scene = _capsule_scene("hart")
    o = np.stack([np.linspace(-0.1, 0.1, 32), np.full(32, 3.0), np.full(32, 0.01)], axis=1)
    ray = _rays(o, np.tile([0.0, -1.0, 0.0], (32, 1)))
    si = mi_sdf.ray_intersect(scene, ray)
    assert np.array(si.is_valid()).all()
    d = mi.reflect(-ray.d, si.n)
    natural = mi_sdf.ray_intersect(scene, si.spawn_ray(d))
    helped = mi_sdf.ray_intersect(scene, mi_sdf.spawn_ray(scene, si, d))
    assert np.array(natural.is_valid()).mean() > 0.5
    assert not np.array(helped.is_valid()).any()


def test_spawned_rays_off_meshes_are_mitsubas(rng):
    scene = _mixed_scene()
    si = mi_sdf.ray_intersect(scene, _random_rays(rng))
    mesh = np.isfinite(np.array(si.t)) & (_ptr(si.shape) != _ptr(_sdf(scene))[0])
    d = mi.Vector3f(0.0, 0.0, 1.0)
    ours, theirs = mi_sdf.spawn_ray(scene, si, d), si.spawn_ray(d)
    assert mesh.any()
    assert np.array_equal(_rows(ours.o)[mesh], _rows(theirs.o)[mesh])
    assert not np.array_equal(_rows(ours.o)[~mesh & np.isfinite(np.array(si.t))],
                              _rows(theirs.o)[~mesh & np.isfinite(np.array(si.t))])


def test_shadow_rays_to_points_see_what_lies_between():
    scene = _sphere_scene()
    si = mi_sdf.ray_intersect(scene, _rays([[0.0, 5.0, 0.0]] * 2, [[0.0, -1.0, 0.0]] * 2))
    target = mi.Point3f([0.0, 0.0], [3.0, -3.0], [0.0, 0.0])
    shadow = mi_sdf.spawn_ray_to(scene, si, target)
    assert np.array_equal(np.array(mi_sdf.ray_test(scene, shadow)), [False, True])
    # It ends just before the target: Mitsuba's ShadowEpsilon short of it.
    dist = np.linalg.norm(np.array([0.0, 3.0, 0.0]) - _rows(shadow.o)[0])
    assert np.isclose(np.array(shadow.maxt)[0], dist * (1 - mi.math.ShadowEpsilon), rtol=1e-6)


def test_spawned_rays_leave_an_instanced_sdf_by_its_own_eps():
    """A marched capsule sharing a shapegroup with a sphere of a tiny eps:
    rays leave the capsule by the capsule's eps (the instance names both)."""
    capsule = {**mi_sdf.capsule((-30, 0, 0), (30, 0, 0), 0.2).to_dict(), "method": "hart",
               "proxy_resolution": 0}
    ball = {**mi_sdf.sphere(0.5, center=(0.0, 0.0, 10.0)).to_dict(), "eps": 1e-7}
    scene = mi.load_dict({
        "type": "scene", "group": {"type": "shapegroup", "a": capsule, "b": ball},
        "copy": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"}}})
    o = np.stack([np.linspace(-0.1, 0.1, 32), np.full(32, 3.0), np.full(32, 0.01)], axis=1)
    ray = _rays(o, np.tile([0.0, -1.0, 0.0], (32, 1)))
    si = mi_sdf.ray_intersect(scene, ray)
    assert np.array(si.is_valid()).all()
    d = mi.reflect(-ray.d, si.n)
    assert np.array(mi_sdf.ray_intersect(scene, si.spawn_ray(d)).is_valid()).mean() > 0.5
    assert not np.array(mi_sdf.ray_intersect(scene, mi_sdf.spawn_ray(scene, si, d)).is_valid()).any()
    # (Mitsuba 3.9.1: while a shapegroup of two shapes lives, a lone shape's
    # own ray_intersect fails: the scene goes with the test, what is kept
    # first, which holds the instance that holds the shape holding it.)
    delattr(user_queries.first_sdf_shape(scene), user_queries.KEPT)
    del scene, si
    gc.collect()


@pytest.mark.parametrize("flags", [F.All, int(F.All)], ids=["flags", "int"])
def test_ray_flags_in_mitsubas_place_are_refused_with_the_order(flags):
    """Mitsuba's order, ``(ray, ray_flags, coherent, active)``, would pass
    the flags as ``active``."""
    scene = _sphere_scene()
    with pytest.raises(TypeError, match="active=.*not a mask.*ray_flags="):
        mi_sdf.ray_intersect(scene, _rays(*POLE), flags)
    with pytest.raises(TypeError):
        mi_sdf.ray_intersect(scene, _rays(*POLE), True, False, F.All)
    assert np.allclose(mi_sdf.ray_intersect(scene, _rays(*POLE), True, False,
                                            ray_flags=F.All).t, 4.0, atol=1e-5)


def test_the_shapes_interaction_of_a_preliminary_hit_honours_the_shading_flags():
    """Without UV, dPdUV and ShadingFrame an SDF hit gets t, p and n only,
    from ``shape.compute_surface_interaction`` as from ``shape.ray_intersect``."""
    shape = _sdf(_sphere_scene())
    ray = _rays(*_grid(half=0.5))
    pi = shape.ray_intersect_preliminary(ray)
    full = shape.compute_surface_interaction(ray, pi, F.All)
    bare = shape.compute_surface_interaction(ray, pi, F.Minimal)
    want = shape.ray_intersect(ray, F.Minimal)
    assert np.abs(_rows(full.dp_du)).max() > 0.1
    for field in ("t", "p", "n", "uv", "dp_du", "dp_dv"):
        assert np.array_equal(np.array(getattr(bare, field)), np.array(getattr(want, field))), field


def test_follow_shape_moves_an_instanced_copys_point_with_its_placement():
    """An inflating sphere placed by an instance scaled by 2: its followed
    point moves outward twice as fast in the world, and t stays."""
    scene = mi.load_dict({
        "type": "scene", "group": {"type": "shapegroup", "s": mi_sdf.sphere(0.5).to_dict()},
        "copy": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                 "to_world": T().translate([1.0, 0.0, 0.0]).scale(2.0)}})
    r = _with_gradient(scene, "group.s.root.radius")
    ray = _rays([[1.3, 0.2, -5.0]], [[0.0, 0.0, 1.0]])
    si = mi_sdf.ray_intersect(scene, ray, ray_flags=F.All | F.FollowShape)
    assert np.array(si.is_valid()).all()
    dr.forward(r)
    n = np.ravel(_rows(si.n))
    assert np.allclose(np.ravel(_rows(dr.grad(si.p))), 2.0 * n, atol=1e-5)
    assert np.allclose(dr.grad(si.t), 0.0)


def _assert_refused_until_queried_outside(frozen, scene):
    with pytest.raises(RuntimeError) as refused:  # (dr.freeze's, our ValueError a cause)
        frozen(scene, _origins(0.0))
    causes, cause = [], refused.value
    while cause is not None:
        causes.append(cause)
        cause = cause.__cause__
    assert any(isinstance(c, ValueError) and "once outside" in str(c) for c in causes)


def test_a_frozen_function_refuses_a_moved_mesh_until_queried_outside():
    """A mesh's vertices written after the queries were prepared: a replay
    would trace the old Embree scene, so the frozen call says to query the
    scene outside once; after that it replays the moved mesh."""
    gc.collect()
    scene = mi.load_dict({"type": "scene", "s": mi_sdf.sphere(0.3, center=(3.0, 5.0, 0.0)).to_dict(),
                          "cube": {"type": "cube", "to_world": T().translate([0.0, 0.0, -2.0])}})
    frozen = dr.freeze(_shots)
    params = mi.traverse(scene)
    v = np.array(params["cube.vertex_positions"]).reshape(-1, 3)

    def move(dz):
        params["cube.vertex_positions"] = mi.Float((v + [0.0, 0.0, dz]).ravel().astype(np.float32))
        params.update()
    move(0.0)  # (the loaded values made written ones: the layout a replay keeps)
    _shots(scene, _origins(0.0))
    _settled(frozen, scene)
    move(1.0)
    _assert_refused_until_queried_outside(frozen, scene)
    want = _shots(scene, _origins(0.0))
    assert abs(np.array(want[0])[0] - 3.0) < 1e-5  # (2 before the move)
    got = frozen(scene, _origins(0.0))
    assert np.array_equal(np.array(got[0]), np.array(want[0]))


def test_a_frozen_function_refuses_a_moved_instance_until_queried_outside():
    gc.collect()
    scene = mi.load_dict({
        "type": "scene", "group": {"type": "shapegroup", "s": mi_sdf.sphere(0.5).to_dict()},
        "copy": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"}}})
    frozen = dr.freeze(_shots)
    params = mi.traverse(scene)

    def move(dz):
        params["copy.to_world"] = mi.Transform4f().translate([0.0, 0.0, dz])
        params.update()
    move(0.0)
    _shots(scene, _origins(0.0))
    _settled(frozen, scene)
    move(1.0)
    _assert_refused_until_queried_outside(frozen, scene)
    want = _shots(scene, _origins(0.0))
    assert abs(np.array(want[0])[0] - (6.0 - np.sqrt(0.24))) < 1e-5
    assert np.array_equal(np.array(frozen(scene, _origins(0.0))[0]), np.array(want[0]))
