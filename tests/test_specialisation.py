"""Code for an effect the scene does not call for is absent from the
generated kernel (read from Dr.Jit's kernel history)."""

import drjit as dr
import pytest
import mitsuba as mi

import mi_sdf
from scenes_util import BSDFS, studio


def kernel_ir(scene, integrator=None):
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clear
        dr.eval(mi.render(scene, integrator=integrator, spp=1, seed=0))
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    return "\n".join(k["ir"].getvalue() for k in history if "ir" in k)


SPHERE = mi_sdf.sphere(radius=1.0)
#: Marched with Hart's method, so that the tracing loops show in the kernel
#: (``auto`` would intersect the sphere in closed form, without a loop).
MARCHED_SPHERE = SPHERE.to_dict(method="hart")


def test_no_sphere_tracing_without_sdf_shapes():
    ir = kernel_ir(studio({"type": "sphere", "bsdf": BSDFS["diffuse"]}, size=8))
    assert "Symbolic loop: sdf_path" in ir
    assert "Symbolic loop: sphere_trace" not in ir
    ir = kernel_ir(studio({**MARCHED_SPHERE, "bsdf": BSDFS["diffuse"]}, size=8))
    assert "Symbolic loop: sphere_trace" in ir


def test_inside_tracing_only_for_transmissive_sdfs():
    opaque = kernel_ir(studio({**MARCHED_SPHERE, "bsdf": BSDFS["roughconductor"]}, size=8))
    assert "Symbolic loop: sphere_trace_hart" in opaque
    assert "two_sided" not in opaque
    glass = kernel_ir(studio({**MARCHED_SPHERE, "bsdf": BSDFS["dielectric"]}, size=8))
    assert "Symbolic loop: sphere_trace_hart_two_sided" in glass


def _shape_and_ir(node):
    scene = studio({**node.to_dict(), "bsdf": BSDFS["diffuse"]}, size=8)
    shape = [s for s in scene.shapes() if hasattr(s, "settings")][0]
    return shape.method, kernel_ir(scene)


def test_auto_strategy_follows_the_tree():
    box = mi_sdf.box(half_extents=(0.7, 0.5, 0.6))
    # Closed-form primitives under set operations: ray-CSG, no march at all.
    method, ir = _shape_and_ir(box - mi_sdf.sphere(radius=0.8))
    assert method == "csg"
    assert "Symbolic loop: ray_csg_combine" in ir
    assert "Symbolic loop: ray_csg_leaf" not in ir and "sphere_trace" not in ir
    # An intersection of convex closed forms is one interval: no loop.
    method, ir = _shape_and_ir(mi_sdf.plane(normal=(1, 1, 0)) & box)
    assert method == "csg" and "ray_csg" not in ir and "sphere_trace" not in ir
    # A torus has no closed form: it alone is marched, inside the ray-CSG loop.
    method, ir = _shape_and_ir(mi_sdf.torus() - box)
    assert method == "csg" and "Symbolic loop: ray_csg_leaf" in ir
    # A warp: local bounds.
    method, ir = _shape_and_ir(mi_sdf.twist(box, rate=90))
    assert method == "local" and "Symbolic loop: sphere_trace_local" in ir
    method, ir = _shape_and_ir(mi_sdf.smooth_union(box, mi_sdf.torus(), k=0.2))
    assert method == "hart" and "Symbolic loop: sphere_trace_hart" in ir


def _dark_scene(obj, emitters):
    T = mi.ScalarTransform4f
    d = {"type": "scene", "integrator": {"type": "sdf_path"},
         "sensor": {"type": "perspective",
                    "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 8, "height": 8}},
         "obj": obj}
    d.update(emitters)
    return mi.load_dict(d)


def test_no_emitter_sampling_without_emitters_or_smooth_bsdfs():
    lit = kernel_ir(_dark_scene({**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]},
                                {"sky": {"type": "constant"}}))
    assert "Call: Emitter::sample_direction()" in lit
    dark = kernel_ir(_dark_scene({**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]}, {}))
    assert "Call: Emitter::sample_direction()" not in dark
    mirror = kernel_ir(_dark_scene({**SPHERE.to_dict(), "bsdf": {"type": "conductor"}},
                                   {"sky": {"type": "constant"}}))
    assert "Call: Emitter::sample_direction()" not in mirror


def test_only_requested_aov_channels_are_computed():
    scene = studio(SPHERE.to_dict(), size=8)
    depth = kernel_ir(scene, mi.load_dict({"type": "sdf_aov", "aovs": "depth"}))
    full = kernel_ir(scene, mi.load_dict({"type": "sdf_aov"}))
    count = lambda ir: ir.count("\n")  # noqa: E731
    assert count(depth) < count(full)


def test_scene_plan_explains_what_is_simulated():
    from mi_sdf.plugins.plan import ScenePlan
    scene = _dark_scene({**SPHERE.to_dict(), "bsdf": BSDFS["dielectric"], "id": "glass"}, {})
    text = "\n".join(ScenePlan(scene, 6).explain())
    assert "sdf 'glass'" in text and "two-sided" in text
    assert "emitter sampling: left out (no emitters)" in text
    assert "Embree ray queries: left out" in text
    assert "bounce loop: simulated (max_depth 6)" in text
    assert "bounce loop: left out (max_depth 2" in "\n".join(ScenePlan(scene, 2).explain())
    assert "sdf 'glass': csg tracing (auto:" in text
    extra = {"b": {**mi_sdf.box().translate((2, 0, 0)).to_dict(), "bsdf": BSDFS["diffuse"]}}
    two = studio({**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]}, size=8, extra=extra)
    assert "2 SDF shapes: traced front to back through one dispatch" in "\n".join(
        ScenePlan(two, 6).explain())


def test_sdf_only_scenes_skip_embree_and_render_the_same():
    """Without Mitsuba shapes the Embree queries are left out; adding a tiny
    mesh far behind the camera (so Embree runs) changes no pixel."""
    import numpy as np
    from mi_sdf.plugins.plan import ScenePlan
    far_mesh = {"speck": {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate(
        [0, 0, 50]).scale(0.01)}}
    images = []
    for extra in ({}, far_mesh):
        scene = _dark_scene({**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]},
                            {"sky": {"type": "constant"}, **extra})
        assert ScenePlan(scene).embree == bool(extra)
        images.append(np.array(mi.render(scene, spp=16, seed=0)))
    assert 0.05 < images[0].mean() < 1.0
    np.testing.assert_allclose(images[0], images[1], rtol=1e-5, atol=1e-6)


def test_several_sdfs_share_one_dispatch_and_one_sdf_has_none():
    one = kernel_ir(studio({**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]}, size=8))
    assert "Symbolic loop: sdf_dispatch" not in one
    extra = {"b": {**mi_sdf.box().translate((2, 0, 0)).to_dict(), "bsdf": BSDFS["diffuse"]}}
    two = kernel_ir(studio({**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]}, size=8, extra=extra))
    assert "Symbolic loop: sdf_dispatch" in two


def test_direct_lighting_has_no_bounce_loop():
    for depth, looped in ((1, False), (2, False), (3, True)):
        ir = kernel_ir(studio({**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]}, size=8,
                              max_depth=depth))
        assert ("Symbolic loop: sdf_path" in ir) == looped, depth


@pytest.mark.parametrize("max_depth", [1, 2, 3])
def test_sdf_path_is_mitsubas_path_on_meshes_at_every_depth(max_depth):
    """Same seed, same scene without SDFs: the unrolled direct-lighting
    integrator (depth <= 2) and the bounce loop give Mitsuba's image."""
    import numpy as np
    extra = {"ball": {"type": "sphere", "radius": 0.8, "bsdf": BSDFS["roughconductor"]}}
    images = [np.array(mi.render(studio(None, integrator=name, max_depth=max_depth, extra=extra),
                                 spp=4, seed=7)) for name in ("path", "sdf_path")]
    assert images[0].max() > 0
    np.testing.assert_allclose(images[1], images[0], rtol=1e-4, atol=1e-5)
