"""Run by tests/test_variants.py in a fresh process: set the variants named on
the command line in turn (importing mi_sdf after the first), then render a
small CSG scene with every sdf_* integrator and take one sdf_prb gradient;
print the results as JSON after "RESULT" (Mitsuba logs to stdout too)."""

import json
import sys

import drjit as dr
import mitsuba as mi

variants = sys.argv[1:]
mi.set_variant(variants[0])
import mi_sdf  # noqa: E402

for variant in variants[1:]:
    mi.set_variant(variant)


def scene_dict(integrator):
    part = mi_sdf.box(half_extents=(0.6, 0.6, 0.6)) - mi_sdf.sphere(radius=0.75)
    return {
        "type": "scene", "integrator": integrator,
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[2.5, 2, 3], target=[0, 0, 0],
                                                              up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 12, "height": 12, "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": 4}},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 0.8}},
        "part": {**part.to_dict(), "bsdf": {"type": "diffuse"}},
    }


results = {"variant": mi.variant()}
for name, integrator in (("sdf_path", {"type": "sdf_path", "max_depth": 3}),
                         ("sdf_volpath", {"type": "sdf_volpath", "max_depth": 3}),
                         ("sdf_aov", {"type": "sdf_aov", "aovs": "depth,normal"}),
                         ("sdf_prb", {"type": "sdf_prb", "max_depth": 3})):
    scene = mi.load_dict(scene_dict(integrator))
    if scene.integrator() is None:
        results[name] = None
        continue
    results[name] = float(dr.mean(mi.render(scene, seed=1), axis=None).array[0])

scene = mi.load_dict(scene_dict({"type": "sdf_prb", "max_depth": 3}))
params = mi.traverse(scene)
key = next(k for k in params.keys() if k.endswith("radius"))
dr.enable_grad(params[key])
params.update()
dr.backward(dr.mean(mi.render(scene, params, seed=2), axis=None))
results["sdf_prb_gradient"] = float(dr.grad(params[key])[0])
print("RESULT", json.dumps(results))
