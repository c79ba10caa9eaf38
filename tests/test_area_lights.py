"""Area emitters on ``sdf`` shapes against Mitsuba's emitting shapes (``path``):
the same images and gradients, instanced emitters refused as Mitsuba refuses
them, and the plan naming how each SDF light is sampled."""

import mitsuba as mi
import pytest

import mi_sdf
from scenes_util import noise_ratio, render, studio

T = mi.ScalarTransform4f
EMITTER = {"type": "area", "radiance": {"type": "rgb", "value": [6.0, 5.0, 4.0]}}
CENTRE, RADIUS = (1.0, 1.6, 0.6), 0.4
CUBE = T().translate([1.2, 1.4, -0.4]).rotate([0.6, 0.8, 0.0], 35).scale(0.4)  # (a unit axis)
LARGE_CUBE = T().translate([1.4, -0.1, -0.9]).rotate([0, 1, 0], 25).scale(0.7)
#: Samples per pixel of the SDF renders, against 32 of the references: a
#: general tree's light samples that miss it (about 2 in 3 for the ball in
#: a box) raise its variance about 3x, which 4x the samples more than
#: makes up for (the comparison is in units of the references' noise).
SPP = 128
#: The lit object, seen in front of the light, and a floor it shadows.
LIT = {"type": "sphere", "radius": 0.6, "bsdf": {"type": "diffuse"}}

LIGHTS = {
    # Mitsuba's emitting sphere: a closed-form SDF sphere (sampled through
    # itself) and the same ball as a general tree (the intersection with a
    # box around it: sampled through its bounding sphere, with misses).
    "sphere": ({"type": "sphere", "radius": RADIUS, "center": list(CENTRE), "emitter": EMITTER},
               mi_sdf.sphere(radius=RADIUS, center=CENTRE)),
    "sphere as a tree": (
        {"type": "sphere", "radius": RADIUS, "center": list(CENTRE), "emitter": EMITTER},
        mi_sdf.sphere(radius=RADIUS, center=CENTRE) &
        mi_sdf.box(half_extents=(0.6, 0.6, 0.6), center=CENTRE)),
    # A large light next to the lit surfaces: its light-sampling pdf is
    # close to the BSDF's, so that wrong MIS weights show.
    "large sphere": ({"type": "sphere", "radius": 1.0, "center": [1.3, 0.4, -0.6],
                      "emitter": EMITTER},
                     mi_sdf.sphere(radius=1.0, center=(1.3, 0.4, -0.6))),
    # Mitsuba's cube, turned: up to three faces face a point.
    "cube": ({"type": "cube", "emitter": EMITTER, "to_world": CUBE},
             mi_sdf.box(half_extents=(1.0, 1.0, 1.0)).transform(CUBE)),
    "large cube": ({"type": "cube", "emitter": EMITTER, "to_world": LARGE_CUBE},
                   mi_sdf.box(half_extents=(1.0, 1.0, 1.0)).transform(LARGE_CUBE)),
    # Mitsuba's rectangle facing down: a thin box (its top and sides, up and
    # sideways, add 0.05 % of the light).
    "rectangle": ({"type": "rectangle", "emitter": EMITTER,
                   "to_world": T().translate([1.0, 3.0, 1.0]).rotate([1, 0, 0], 90).scale(0.8)},
                  mi_sdf.box(half_extents=(0.8, 1e-4, 0.8), center=(1.0, 3.0, 1.0))),
}


@pytest.mark.parametrize("integrator", ["sdf_path", "sdf_prb"])
@pytest.mark.parametrize("kind", sorted(LIGHTS))
def test_sdf_area_light_matches_mitsubas_emitting_shape(kind, integrator):
    """Emission seen directly and through a reflection, and next-event
    estimation with MIS (the scene also has a constant sky: the choice
    between the two emitters enters every pdf)."""
    analytic, node = LIGHTS[kind]
    test = render(studio(LIT, integrator=integrator,
                         extra={"light": {**node.to_dict(), "emitter": EMITTER}}), seed=1,
                  spp=SPP)
    ref_a = render(studio(LIT, integrator="path", extra={"light": analytic}), seed=2)
    ref_b = render(studio(LIT, integrator="path", extra={"light": analytic}), seed=3)
    assert noise_ratio(test, ref_a, ref_b) < 1.35


def test_direct_lighting_alone_matches_too():
    """max_depth 2, unrolled: emitter sampling carries all of the light on
    the floor (no bounce to find the emitter by BSDF sampling later)."""
    analytic, node = LIGHTS["sphere as a tree"]
    extra = {"light": {**node.to_dict(), "emitter": EMITTER}}
    test = render(studio(LIT, max_depth=2, extra=extra), seed=1, spp=SPP)
    ref_a = render(studio(LIT, integrator="path", max_depth=2, extra={"light": analytic}), seed=2)
    ref_b = render(studio(LIT, integrator="path", max_depth=2, extra={"light": analytic}), seed=3)
    assert noise_ratio(test, ref_a, ref_b) < 1.35


def test_instanced_sdf_emitters_are_refused_at_load_as_mitsubas_are():
    part = {**mi_sdf.sphere(radius=0.3).to_dict(), "emitter": EMITTER}
    extra = {"group": {"type": "shapegroup", "part": part},
             "copy": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"}}}
    with pytest.raises(Exception, match="Instancing of emitters is not supported"):
        studio(None, extra=extra)


def _radius_gradient(light, seed):
    import drjit as dr
    obj = {**mi_sdf.sphere(radius=0.6).to_dict(), "id": "ball"}
    scene = studio(obj, integrator="sdf_prb", size=24, spp=32, extra={"light": light})
    params = mi.traverse(scene)
    dr.enable_grad(params["ball.root.radius"])
    params.update()
    dr.backward(dr.mean(mi.render(scene, params, spp=32, seed=seed)))
    return float(dr.grad(params["ball.root.radius"])[0])


def test_sdf_prb_gradients_under_an_sdf_light_match_those_under_mitsubas():
    """The lit ball's radius gradient (silhouette, shadow and shading
    terms) is the same under an SDF sphere light as under Mitsuba's: the
    derivative passes run with two SDFs and sample the SDF light."""
    analytic, node = LIGHTS["sphere"]
    sdf_light = {**node.to_dict(), "emitter": EMITTER}
    ours = sum(_radius_gradient(sdf_light, seed) for seed in (1, 2)) / 2
    ref = sum(_radius_gradient(analytic, seed) for seed in (1, 2)) / 2
    assert ref < 0 and abs(ours - ref) < 0.3 * abs(ref)


def test_the_plan_says_how_each_sdf_light_is_sampled():
    from mi_sdf.plugins.scene.plan import ScenePlan
    lights = {name: {**node.to_dict(), "emitter": EMITTER, "id": name.replace(" ", "_")}
              for name, (_, node) in LIGHTS.items() if name in ("sphere", "sphere as a tree",
                                                                "cube")}
    text = "\n".join(ScenePlan(studio(None, extra=lights), 6).explain())
    assert "'sphere': sampled by the solid angle of its own sphere" in text
    assert "'sphere_as_a_tree': sampled by the solid angle of its bounding sphere" in text
    assert "'cube': sampled uniformly by area over its box's faces" in text
