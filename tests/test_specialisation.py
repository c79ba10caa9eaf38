"""Code for an effect the scene does not call for is absent from the
generated kernel, and code for an effect it calls for is there: each check
looks for the marker that only that effect's code leaves in the kernel IR
(read from Dr.Jit's kernel history): a loop label, a virtual call, an
Embree ray query, a film accumulation."""

import re

import mitsuba as mi
import pytest

import mi_sdf
from scenes_util import BSDFS, kernel_ir, loops, studio


SPHERE = mi_sdf.sphere(radius=1.0)
#: Marched with Hart's method, so that the tracing loops show in the kernel
#: (``auto`` would intersect the sphere in closed form, without a loop).
MARCHED_SPHERE = SPHERE.to_dict(method="hart")
#: Mitsuba's Embree query (``scene.ray_intersect``/``ray_test``) in LLVM IR.
EMBREE = "-------- Ray trace -------"
EMITTER_SAMPLING = "Call: Emitter::sample_direction()"


def tracing_loops(ir):
    """The loops of SDF tracing (mi_sdf/core/tracing.py, raycsg.py, resolve.py)."""
    return {name for name in loops(ir)
            if name.startswith(("sphere_trace", "ray_csg", "sdf_dispatch", "sdf_next_placement"))
            or name in ("closest_approach", "narrow")}


def test_sdf_tracing_only_with_sdf_shapes():
    ir = kernel_ir(studio({"type": "sphere", "bsdf": BSDFS["diffuse"]}, size=8))
    assert "sdf_path" in loops(ir) and tracing_loops(ir) == set()
    ir = kernel_ir(studio({**MARCHED_SPHERE, "bsdf": BSDFS["diffuse"]}, size=8))
    assert tracing_loops(ir) == {"sphere_trace_hart"}


def test_inside_tracing_only_for_transmissive_sdfs():
    opaque = kernel_ir(studio({**MARCHED_SPHERE, "bsdf": BSDFS["roughconductor"]}, size=8))
    assert tracing_loops(opaque) == {"sphere_trace_hart"}
    glass = kernel_ir(studio({**MARCHED_SPHERE, "bsdf": BSDFS["dielectric"]}, size=8))
    assert tracing_loops(glass) == {"sphere_trace_hart_two_sided"}


def _shape_and_loops(node):
    scene = studio({**node.to_dict(), "bsdf": BSDFS["diffuse"]}, size=8)
    shape = [s for s in scene.shapes() if hasattr(s, "settings")][0]
    return shape.method, tracing_loops(kernel_ir(scene))


def test_auto_strategy_follows_the_tree():
    box = mi_sdf.box(half_extents=(0.7, 0.5, 0.6))
    # Closed-form primitives under set operations: ray-CSG, no march at all.
    assert _shape_and_loops(box - mi_sdf.sphere(radius=0.8)) == ("csg", {"ray_csg_combine"})
    # An intersection of convex closed forms is one interval: no loop.
    assert _shape_and_loops(mi_sdf.plane(normal=(1, 1, 0)) & box) == ("csg", set())
    # A torus has no closed form: it alone is marched, inside the ray-CSG loop.
    method, found = _shape_and_loops(mi_sdf.torus() - box)
    assert method == "csg" and {"ray_csg_combine", "ray_csg_leaf"} <= found
    assert not any(name.startswith("sphere_trace") for name in found)
    # A warp: local bounds.
    method, found = _shape_and_loops(mi_sdf.twist(box, rate=90))
    assert method == "local" and "sphere_trace_local" in found
    method, found = _shape_and_loops(mi_sdf.smooth_union(box, mi_sdf.torus(), k=0.2))
    assert method == "hart" and "sphere_trace_hart" in found


def _dark_scene(obj, emitters, max_depth=6, integrator="sdf_path"):
    T = mi.ScalarTransform4f
    d = {"type": "scene", "integrator": {"type": integrator, "max_depth": max_depth},
         "sensor": {"type": "perspective",
                    "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 8, "height": 8}},
         "obj": obj}
    d.update(emitters)
    return mi.load_dict(d)


def test_emitter_sampling_only_with_emitters_smooth_bsdfs_and_a_bounce():
    diffuse = {**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]}
    sky = {"sky": {"type": "constant"}}
    assert EMITTER_SAMPLING in kernel_ir(_dark_scene(diffuse, sky))
    assert EMITTER_SAMPLING not in kernel_ir(_dark_scene(diffuse, {}))
    mirror = {**SPHERE.to_dict(), "bsdf": {"type": "conductor"}}
    assert EMITTER_SAMPLING not in kernel_ir(_dark_scene(mirror, sky))
    # max_depth 1: the camera sees emitters directly, no bounce to light.
    # (sdf_volpath: its bounce loop would keep the code; sdf_path's unrolled
    # vertex masks it with a literal False, which Dr.Jit leaves out anyway.)
    assert EMITTER_SAMPLING not in kernel_ir(_dark_scene(diffuse, sky, max_depth=1,
                                                         integrator="sdf_volpath"))


def film_values(ir):
    """How many floats each sample accumulates into the film: Mitsuba's
    ImageBlock scatters one channel per ``reduce_add`` call, or N at once
    through a ``scatter_add_Nx`` packet."""
    singles = len(re.findall(r"call \S+ void @reduce_add_f32\w*\(", ir))
    packets = re.findall(r"call \S+ void @scatter_add_(\d+)xf32\(", ir)
    return singles + sum(int(n) for n in packets)


def test_only_requested_aov_channels_reach_the_film():
    """Each requested channel component adds one accumulation to the film's,
    an unrequested one adds none (the kernel computes only what it stores)."""
    from mi_sdf.plugins.integrators.sdf_aov import CHANNELS
    scene = studio(SPHERE.to_dict(), size=8)

    def extra(aovs):
        ir = kernel_ir(scene, mi.load_dict({"type": "sdf_aov", "aovs": aovs}))
        return film_values(ir) - sum(len(CHANNELS[c][0]) for c in aovs.split(","))
    # The same (the colour's and the weight's) whatever is asked, through
    # single scatters (5 or 13 values) and an 8-wide packet alike.
    assert extra("depth") == extra("depth,normal") == extra(",".join(CHANNELS)) > 0


def test_scene_plan_explains_what_is_simulated():
    from mi_sdf.plugins.scene.plan import ScenePlan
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


#: A tiny mesh far behind the camera: Embree runs, and hits nothing.
FAR_MESH = {"speck": {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate(
    [0, 0, 50]).scale(0.01)}}


def test_embree_only_with_mitsuba_shapes():
    diffuse = {**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]}
    sky = {"sky": {"type": "constant"}}
    assert EMBREE not in kernel_ir(_dark_scene(diffuse, sky))
    assert EMBREE in kernel_ir(_dark_scene(diffuse, {**sky, **FAR_MESH}))


def embree_queries(ir):
    """(Embree queries in ``ir``, those of them with Embree's coherent-ray
    hint, those whose hint is decided per SIMD packet: set where all its
    lanes' ``coherent`` mask is). Each query stores its context flags:
    the hint is their first, a literal 1 or a packet's."""
    queries = len(re.findall(r"store <6 x i32> .*_in_ctx_1, align 4", ir))
    coherent = ir.count("store <6 x i32> <i32 1, i32 0, i32 0, i32 0, i32 -1, i32 0>")
    per_packet = len(re.findall(r"_coherent_0 = call i1 @llvm\.vector\.reduce\.and", ir))
    return queries, coherent, per_packet


@pytest.mark.parametrize("max_depth", [1, 6])
def test_camera_rays_are_traced_coherently(max_depth):
    """Embree traces a packet of camera rays together, as Mitsuba's path
    asks it to (without it, sdf_path cost 4 % more instructions per sample
    than path on a scene without SDFs: benchmarks/no_sdf_overhead.py); the
    unrolled vertex (max_depth 1) asks with a literal, the bounce loop for
    the packets at depth 0: shadow rays and bounce rays are incoherent."""
    def scene(integrator):
        return studio({"type": "sphere", "bsdf": BSDFS["diffuse"]}, integrator=integrator,
                      size=8, max_depth=max_depth)
    assert sum(embree_queries(kernel_ir(scene("path")))[1:]) == 1  # (Mitsuba's marker)
    expected = (1, 1, 0) if max_depth == 1 else (2, 0, 1)
    assert embree_queries(kernel_ir(scene("sdf_path"))) == expected


def test_aov_camera_rays_are_traced_coherently():
    scene = studio({"type": "sphere", "bsdf": BSDFS["diffuse"]}, size=8)
    for aov in ({"type": "aov", "aovs": "dd.y:depth"}, {"type": "sdf_aov", "aovs": "depth"}):
        assert embree_queries(kernel_ir(scene, mi.load_dict(aov))) == (1, 1, 0), aov["type"]


def test_sdf_only_scenes_skip_embree_and_render_the_same():
    """Without Mitsuba shapes the Embree queries are left out; adding a tiny
    mesh far behind the camera (so Embree runs) changes no pixel."""
    import numpy as np
    images = [np.array(mi.render(_dark_scene({**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]},
                                             {"sky": {"type": "constant"}, **extra}),
                                 spp=16, seed=0))
              for extra in ({}, FAR_MESH)]
    assert 0.05 < images[0].mean() < 1.0
    np.testing.assert_allclose(images[0], images[1], rtol=1e-5, atol=1e-6)


def test_several_sdfs_share_one_dispatch_and_one_sdf_has_none():
    one = kernel_ir(studio({**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]}, size=8))
    assert "sdf_dispatch" not in loops(one)
    extra = {"b": {**mi_sdf.box().translate((2, 0, 0)).to_dict(), "bsdf": BSDFS["diffuse"]}}
    two = kernel_ir(studio({**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]}, size=8, extra=extra))
    assert "sdf_dispatch" in loops(two)


def test_direct_lighting_has_no_bounce_loop():
    for depth, looped in ((1, False), (2, False), (3, True)):
        ir = kernel_ir(studio({**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]}, size=8,
                              max_depth=depth))
        assert ("sdf_path" in loops(ir)) == looped, depth


@pytest.mark.parametrize("max_depth", [1, 2, 3, 6])
def test_sdf_path_is_mitsubas_path_on_meshes_at_every_depth(max_depth):
    """Same seed, same scene without SDFs: the unrolled direct-lighting
    integrator (depth <= 2) and the bounce loop give Mitsuba's image
    (at depth 6 through glass, with Russian roulette from depth 2)."""
    import numpy as np
    extra = {"ball": {"type": "sphere", "radius": 0.8, "bsdf": BSDFS["roughconductor"]},
             # (Refraction: delta vertices, and η in Russian roulette.)
             "glass": {"type": "sphere", "center": [1.1, -0.5, 0.9], "radius": 0.45,
                       "bsdf": BSDFS["dielectric"]}}
    images = [np.array(mi.render(studio(None, integrator=name, max_depth=max_depth, extra=extra,
                                        rr_depth=2), spp=4, seed=7))
              for name in ("path", "sdf_path")]
    assert images[0].max() > 0
    np.testing.assert_allclose(images[1], images[0], rtol=1e-4, atol=1e-5)
