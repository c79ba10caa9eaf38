"""The integrators record only the code a scene calls for: each check notes
what one render records (scenes_util.recording) — the labels of its tracing
and bounce loops, its calls of Embree's ray queries with their coherence
hint, of emitter sampling — or which channels its film holds, and compares
that with what the scene needs; ScenePlan's explanation says the same."""

import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from scenes_util import BSDFS, recorded, studio


SPHERE = mi_sdf.sphere(radius=1.0)
#: Marched with Hart's method, so that the tracing loops show in the kernel
#: (``auto`` would intersect the sphere in closed form, without a loop).
MARCHED_SPHERE = SPHERE.to_dict(method="hart")
#: Embree's ray queries and emitter sampling, as scenes_util.Recording names them.
EMBREE = ("Scene.ray_intersect", "Scene.ray_test")
EMITTER_SAMPLING = "Scene.sample_emitter_direction"


def tracing_loops(recording):
    """The loops of SDF tracing (mi_sdf.core.tracing, mi_sdf.core.raycsg and
    the scene tracer's dispatch over several shapes) that a render recorded."""
    return {name for name in recording.loops
            if name.startswith(("sphere_trace", "ray_csg", "sdf_dispatch", "sdf_next_placement"))
            or name in ("closest_approach", "narrow")}


def embree_queries(recording):
    """The Embree queries a render recorded, with their coherence hints."""
    return [(name, hint) for name, hint in recording.calls if name in EMBREE]


def test_sdf_tracing_only_with_sdf_shapes():
    found = recorded(studio({"type": "sphere", "bsdf": BSDFS["diffuse"]}, size=8))
    assert "sdf_path" in found.loops and tracing_loops(found) == set()
    found = recorded(studio({**MARCHED_SPHERE, "bsdf": BSDFS["diffuse"]}, size=8))
    assert tracing_loops(found) == {"sphere_trace_hart"}


def test_inside_tracing_only_for_transmissive_sdfs():
    opaque = recorded(studio({**MARCHED_SPHERE, "bsdf": BSDFS["roughconductor"]}, size=8))
    assert tracing_loops(opaque) == {"sphere_trace_hart"}
    glass = recorded(studio({**MARCHED_SPHERE, "bsdf": BSDFS["dielectric"]}, size=8))
    assert tracing_loops(glass) == {"sphere_trace_hart_two_sided"}


def _shape_and_loops(node):
    scene = studio({**node.to_dict(), "bsdf": BSDFS["diffuse"]}, size=8)
    shape = [s for s in scene.shapes() if hasattr(s, "settings")][0]
    return shape.method, tracing_loops(recorded(scene))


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

    def samples_emitters(*args, **kwargs):
        return EMITTER_SAMPLING in [name for name, _ in recorded(
            _dark_scene(*args, **kwargs)).calls]
    assert samples_emitters(diffuse, sky)
    assert not samples_emitters(diffuse, {})
    mirror = {**SPHERE.to_dict(), "bsdf": {"type": "conductor"}}
    assert not samples_emitters(mirror, sky)
    # max_depth 1: the camera sees emitters directly, no bounce to light
    # (sdf_volpath: its bounce loop would sample them otherwise).
    assert not samples_emitters(diffuse, sky, max_depth=1, integrator="sdf_volpath")


def test_only_requested_aov_channels_reach_the_film():
    """The film holds the colour and each requested channel component,
    nothing else, and the colour is the same whatever is asked."""
    from mi_sdf.plugins.integrators.sdf_aov import CHANNELS
    scene = studio(SPHERE.to_dict(), size=8)
    colours = []
    for aovs in ("depth", "depth,normal", ",".join(CHANNELS)):
        image = np.array(mi.render(scene, integrator=mi.load_dict(
            {"type": "sdf_aov", "aovs": aovs}), spp=1, seed=0))
        assert image.shape[-1] == 3 + sum(len(CHANNELS[c][0]) for c in aovs.split(",")), aovs
        colours.append(image[..., :3])
    assert colours[0].max() > 0
    np.testing.assert_array_equal(colours[1], colours[0])
    np.testing.assert_array_equal(colours[2], colours[0])


def test_scene_plan_explains_what_is_simulated():
    from mi_sdf.plugins.scene.plan import ScenePlan
    scene = _dark_scene({**SPHERE.to_dict(), "bsdf": BSDFS["dielectric"], "id": "glass"}, {})
    text = "\n".join(ScenePlan(scene, 6).explain())
    assert "sdf 'glass'" in text and "two-sided" in text
    assert "emitter sampling: left out (no emitters)" in text
    assert "Embree ray queries: left out" in text
    assert "bounce loop: simulated (max_depth 6)" in text
    assert "bounce loop: left out (max_depth 2" in "\n".join(ScenePlan(scene, 2).explain())
    unbounded = "\n".join(ScenePlan(scene, mi.load_dict(
        {"type": "sdf_path", "max_depth": -1}).max_depth).explain())
    assert "bounce loop: simulated (max_depth unbounded)" in unbounded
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
    assert embree_queries(recorded(_dark_scene(diffuse, sky))) == []
    assert embree_queries(recorded(_dark_scene(diffuse, {**sky, **FAR_MESH}))) != []


@pytest.mark.parametrize("max_depth", [1, 6])
def test_camera_rays_are_traced_coherently(max_depth):
    """Embree traces a packet of camera rays together, as Mitsuba's path
    asks it to (the hint saves instructions per sample on scenes without
    SDFs); the unrolled vertex (max_depth 1) asks with a literal, the
    bounce loop with a mask set at depth 0: shadow rays and bounce rays
    are incoherent."""
    scene = studio({"type": "sphere", "bsdf": BSDFS["diffuse"]}, size=8, max_depth=max_depth)
    expected = [("Scene.ray_intersect", True)] if max_depth == 1 else \
        [("Scene.ray_intersect", "by lane"), ("Scene.ray_test", False)]
    assert embree_queries(recorded(scene)) == expected


def test_aov_camera_rays_are_traced_coherently():
    scene = studio({"type": "sphere", "bsdf": BSDFS["diffuse"]}, size=8)
    aov = mi.load_dict({"type": "sdf_aov", "aovs": "depth"})
    assert embree_queries(recorded(scene, aov)) == [("Scene.ray_intersect", True)]


def test_sdf_only_scenes_skip_embree_and_render_the_same():
    """Without Mitsuba shapes the Embree queries are left out; adding a tiny
    mesh far behind the camera (so Embree runs) changes no pixel."""
    images = [np.array(mi.render(_dark_scene({**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]},
                                             {"sky": {"type": "constant"}, **extra}),
                                 spp=16, seed=0))
              for extra in ({}, FAR_MESH)]
    assert 0.05 < images[0].mean() < 1.0
    np.testing.assert_allclose(images[0], images[1], rtol=1e-5, atol=1e-6)


def test_several_sdfs_share_one_dispatch_and_one_sdf_has_none():
    one = recorded(studio({**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]}, size=8))
    assert "sdf_dispatch" not in one.loops
    extra = {"b": {**mi_sdf.box().translate((2, 0, 0)).to_dict(), "bsdf": BSDFS["diffuse"]}}
    two = recorded(studio({**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]}, size=8, extra=extra))
    assert "sdf_dispatch" in two.loops


def test_direct_lighting_has_no_bounce_loop():
    for depth, looped in ((1, False), (2, False), (3, True)):
        found = recorded(studio({**SPHERE.to_dict(), "bsdf": BSDFS["diffuse"]}, size=8,
                                max_depth=depth))
        assert ("sdf_path" in found.loops) == looped, depth


@pytest.mark.parametrize("max_depth", [1, 2, 3, 6])
def test_sdf_path_is_mitsubas_path_on_meshes_at_every_depth(max_depth):
    """Same seed, same scene without SDFs: the unrolled direct-lighting
    integrator (depth <= 2) and the bounce loop give Mitsuba's image
    (at depth 6 through glass, with Russian roulette from depth 2)."""
    extra = {"ball": {"type": "sphere", "radius": 0.8, "bsdf": BSDFS["roughconductor"]},
             # (Refraction: delta vertices, and η in Russian roulette.)
             "glass": {"type": "sphere", "center": [1.1, -0.5, 0.9], "radius": 0.45,
                       "bsdf": BSDFS["dielectric"]}}
    images = [np.array(mi.render(studio(None, integrator=name, max_depth=max_depth, extra=extra,
                                        rr_depth=2), spp=4, seed=7))
              for name in ("path", "sdf_path")]
    assert images[0].max() > 0
    np.testing.assert_allclose(images[1], images[0], rtol=1e-4, atol=1e-5)
