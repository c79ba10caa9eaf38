"""Node parameters as Dr.Jit values: what mi.traverse exposes, validated
updates, kernels reused across parameter changes, and gradients of eval and
normal for nodes built from Dr.Jit values."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_sdf

T = mi.ScalarTransform4f


def scene(node, integrator="sdf_path", size=16, max_depth=2, parallel=True):
    return mi.load_dict({
        "type": "scene", "integrator": {"type": integrator, "max_depth": max_depth},
        "sensor": {"type": "perspective",
                   "to_world": T().look_at(origin=[2, 1.5, 3], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": size, "height": size}},
        "sky": {"type": "constant"},
        "part": {**node.to_dict(), "bsdf": {"type": "diffuse"}},
    }, parallel=parallel)


PART = (mi_sdf.box((0.6, 0.5, 0.5)) - mi_sdf.sphere(0.7, center=(0.1, 0, 0))).translate(
    (0.1, 0, 0))


def test_traverse_exposes_every_parameter_with_its_natural_type():
    params = mi.traverse(scene(PART | mi_sdf.repeat(mi_sdf.sphere(0.1), spacing=(0.3, 0.3, 0.3))))
    expected = {"part.root.0.to_world": mi.Transform4f,
                "part.root.0.0.0.half_extents": mi.Vector3f,
                "part.root.0.0.0.center": mi.Point3f,
                "part.root.0.0.1.radius": mi.Float, "part.root.0.0.1.center": mi.Point3f,
                "part.root.1.spacing": mi.Vector3f, "part.root.1.count": mi.Vector3f}
    for key, cls in expected.items():
        assert isinstance(params[key], cls), key
        differentiable = params.flags(key) & mi.ParamFlags.NonDifferentiable == 0
        assert differentiable == (not key.endswith("count")), key


def test_a_bad_update_names_the_key_and_applies_nothing():
    sc = scene(PART)
    params = mi.traverse(sc)
    before = np.array(mi.render(sc, spp=4, seed=1))
    params["part.root.0.1.radius"] = -0.5
    with pytest.raises(ValueError, match=r"'part\.root\.0\.1\.radius' = -0\.5.*must be > 0"):
        params.update()
    assert params["part.root.0.1.radius"][0] == pytest.approx(0.7)
    # (Not bit for bit: two threads splat into one pixel in either order.
    # The radius applied would change pixels by far more.)
    np.testing.assert_allclose(np.array(mi.render(sc, spp=4, seed=1)), before,
                               rtol=1e-5, atol=1e-6)
    # A value valid on its own but not in its tree: the rounded box's radius
    # must not exceed its half extents.
    sc = scene(mi_sdf.rounded_box((0.5, 0.5, 0.5), radius=0.1))
    params = mi.traverse(sc)
    params["part.root.half_extents"] = mi.Vector3f(0.05, 0.5, 0.5)
    with pytest.raises(ValueError, match="half_extents"):
        params.update()
    assert params["part.root.half_extents"][0][0] == pytest.approx(0.5)


def test_an_update_changes_the_render():
    sc = scene(PART)
    params = mi.traverse(sc)
    before = np.array(mi.render(sc, spp=4, seed=1))
    params["part.root.0.1.radius"] = 0.5
    params.update()
    assert not np.allclose(np.array(mi.render(sc, spp=4, seed=1)), before)


def kernel_hashes(work):
    """Hashes of the kernels that ``work`` launches."""
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        work()
        return {k["hash"] for k in dr.kernel_history([dr.KernelType.JIT])}
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


@pytest.mark.parametrize("integrator, max_depth", [("sdf_path", 2), ("sdf_path", 4),
                                                  pytest.param("sdf_prb", 2, marks=pytest.mark.slow),
                                                  pytest.param("sdf_prb", 4, marks=pytest.mark.slow)])
def test_changing_a_parameter_four_times_compiles_nothing_new(integrator, max_depth):
    """Every frame after the first launches the first frame's kernels: the
    changed size (and the bounds, centre and constants derived from it)
    are kernel inputs. (Compared by hash: a kernel with a value baked in has
    a new hash for each value, whether or not Dr.Jit's disk cache has it.)"""
    sc = scene(PART, integrator, max_depth=max_depth)
    params = mi.traverse(sc)
    # The box's size: the tree's bounds change with it.
    key = "part.root.0.0.half_extents"

    def frame(size):
        # (An opaque component: Mitsuba copies a literal vector into the
        # traversed one with a small kernel of its own that bakes it in.)
        value = mi.Vector3f(dr.opaque(mi.Float, size), 0.5, 0.5)
        if integrator == "sdf_prb":
            dr.enable_grad(value)
        params[key] = value
        params.update()
        if integrator == "sdf_prb":
            dr.backward(dr.mean(mi.render(sc, params, spp=2, seed=0), axis=None))
        else:
            dr.eval(mi.render(sc, spp=2, seed=0))

    frame(0.59)
    first = kernel_hashes(lambda: frame(0.6))
    for size in (0.62, 0.58, 0.65, 0.55):
        assert kernel_hashes(lambda: frame(size)) <= first, size


def test_loading_compiles_the_kernels_of_a_refit_of_the_proxy(monkeypatch):
    """Loading makes the dual-contoured proxy with the projection and
    normals that a refit computes (plugins/shape/proxy.py), in the same kernels:
    the refit that the first ``params.update()`` runs launches only kernels
    that loading launched (it compiles nothing)."""
    from mi_sdf.plugins.shape import proxy
    loaded, refits = {}, []

    def load():  # (on this thread, whose kernels the history lists)
        loaded["scene"] = scene(PART, parallel=False)
    at_load = kernel_hashes(load)
    shape = next(s for s in loaded["scene"].shapes() if s.id() == "part")
    assert shape.proxy.kind == "dual contouring"
    before = shape.proxy.points
    original = proxy.refit

    def measured(*args, **kwargs):
        out = {}
        refits.append(kernel_hashes(lambda: out.setdefault("proxy", original(*args, **kwargs))))
        return out["proxy"]
    monkeypatch.setattr(proxy, "refit", measured)
    params = mi.traverse(loaded["scene"])
    params["part.root.0.1.radius"] = dr.opaque(mi.Float, 0.72)
    params.update()
    assert len(refits) == 1 and refits[0]  # (it ran, and launched kernels)
    assert refits[0] <= at_load
    assert dr.max(dr.norm(shape.proxy.points - before))[0] > 1e-3  # (the mesh moved)


def test_eval_and_normal_differentiate_with_respect_to_dr_jit_parameters():
    radius, centre = mi.Float(0.5), mi.Point3f(0.1, 0.0, 0.0)
    dr.enable_grad(radius, centre)
    node = mi_sdf.sphere(radius=radius, center=centre)
    p = mi.Point3f(1.0, 0.5, 0.0)
    dr.backward(node.eval(p))
    q = np.array([0.9, 0.5, 0.0])
    assert dr.grad(radius)[0] == pytest.approx(-1.0)
    assert np.allclose(np.ravel(dr.grad(centre)), -q / np.linalg.norm(q), atol=1e-6)
    # d normal_x / d centre_x of a sphere: -(1 - n_x^2) / |q|.
    centre = mi.Point3f(0.1, 0.0, 0.0)
    dr.enable_grad(centre)
    n = mi_sdf.sphere(radius=0.5, center=centre).normal(p)
    dr.backward(n.x)
    nx = q[0] / np.linalg.norm(q)
    assert dr.grad(centre).x[0] == pytest.approx(-(1 - nx * nx) / np.linalg.norm(q), rel=1e-5)


def test_a_translation_with_a_gradient_carries_it_through_folded_transforms():
    offset = mi.Vector3f(0.2, 0.0, 0.0)
    dr.enable_grad(offset)
    node = mi_sdf.box((0.5, 0.5, 0.5)).translate(offset).rotate((0, 1, 0), 90)
    dr.backward(node.eval(mi.Point3f(0.0, 0.0, -1.0)))
    # The box's +x face, rotated to face -z, is at z = -(0.5 + 0.2).
    assert np.allclose(np.ravel(dr.grad(offset)), [-1.0, 0.0, 0.0], atol=1e-5)


def test_values_round_trip_through_the_scene_format():
    node = mi_sdf.capsule(a=(0, -0.3, 0), b=(0.1, 0.3, 0), radius=0.2).scale((1, 2, 1))
    sc = mi.load_dict({"type": "scene", "part": node.to_dict()})
    shape = sc.shapes()[0]
    # (Scene files hold float32 values.)
    assert np.allclose(shape.root.p["to_world"], node.p["to_world"], atol=1e-7)
    for name, value in node.children[0].p.items():
        assert np.allclose(shape.root.children[0].p[name], value, atol=1e-7), name


def test_a_childs_change_reaches_its_ancestors_constants():
    """trace() keeps the root's bounds and frame as kernel constants: a
    child's set_params must make them stale."""
    child = mi_sdf.sphere(1.0)
    tree = child | mi_sdf.box((0.2, 0.2, 0.2))
    ray = mi.Ray3f(mi.Point3f(0, 0, -5), mi.Vector3f(0, 0, 1))
    assert mi_sdf.trace(tree, ray).t[0] == pytest.approx(4.0, abs=1e-4)
    child.set_params({"radius": 3.0})
    assert mi_sdf.trace(tree, ray).t[0] == pytest.approx(2.0, abs=1e-4)


@pytest.mark.slow
def test_prepare_makes_the_constants_again_after_a_variant_round_trip():
    """A node used in another variant drops its kernel values and constants;
    back in the first, prepare() must make them again (kernel inputs), not
    take them for made: made later inside a kernel they would be literals,
    dropped after it. (In a subprocess: the suite keeps one variant.)"""
    import subprocess
    import sys
    script = (
        "import mitsuba as mi, drjit as dr\n"
        "mi.set_variant('llvm_ad_rgb')\n"
        "import mi_sdf\n"
        "s = mi_sdf.sphere(0.7)\n"
        "s.prepare()\n"
        "mi.set_variant('llvm_ad_mono')\n"
        "s.eval(mi.Point3f(0, 0, 2))\n"
        "mi.set_variant('llvm_ad_rgb')\n"
        "s.prepare()\n"
        "print(sorted(k for k in s._derived if k))\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert "'inv_lipschitz'" in out.stdout, out.stdout


def test_a_warp_of_rate_zero_still_carries_its_rate_gradient():
    rate = mi.Float(0.0)
    dr.enable_grad(rate)
    p = mi.Point3f(0.2, 0.4, 0.25)
    dr.backward(mi_sdf.twist(mi_sdf.box((0.3, 0.5, 0.2)), rate=rate).eval(p))

    def f(k):
        return mi_sdf.twist(mi_sdf.box((0.3, 0.5, 0.2)), rate=k).eval(p)[0]
    assert dr.grad(rate)[0] == pytest.approx((f(1e-2) - f(-1e-2)) / 2e-2, rel=1e-3)


def test_integer_parameters_refuse_gradients_even_where_tracking_is_suspended():
    count = mi.Vector3f(1, 1, 1)
    dr.enable_grad(count)
    with dr.suspend_grad():
        with pytest.raises(ValueError, match="'count' cannot have a gradient"):
            mi_sdf.repeat(mi_sdf.sphere(0.2), spacing=(0.6, 0.6, 0.6), count=count)
