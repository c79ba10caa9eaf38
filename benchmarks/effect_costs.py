"""What each simulated effect costs: one scene family (an SDF CSG part on a
floor), effects turned on one at a time, as render-time ratios to the bare
scene, measured side by side in one run. Also sdf_path against Mitsuba's
path on the same scene without SDFs.

    .venv/bin/python benchmarks/effect_costs.py [--res 256] [--spp 64] [--repeats 5]
"""

import argparse
import os
import subprocess
import sys
import tempfile

import mitsuba as mi
import numpy as np

from common import csg_part, paired_ratios, time_render

HERE = os.path.dirname(os.path.abspath(__file__))


def envmap_file(folder):
    """A small procedural sky (gradient with a sun spot) as an EXR."""
    h, w = 64, 128
    v = np.linspace(0, 1, h)[:, None, None]
    sky = (1 - v) * np.array([0.9, 0.95, 1.0]) + v * np.array([0.2, 0.25, 0.3])
    img = np.broadcast_to(sky, (h, w, 3)).copy().astype(np.float32)
    img[10:14, 30:34] = 50.0
    path = os.path.join(folder, "sky.exr")
    mi.Bitmap(img).write(path)
    return path


def scene(res, spp, obj=None, bsdf=None, light="constant", max_depth=2, sensor="perspective",
          integrator="sdf_path", envmap=None, method="auto"):
    T = mi.ScalarTransform4f
    bsdf = bsdf or {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.3, 0.2]}}
    s = {"type": "scene", "integrator": {"type": integrator, "max_depth": max_depth},
         "sensor": {"type": sensor, "fov": 35,
                    "to_world": T().look_at(origin=[3.2, 2.4, 3.6], target=[0, -0.1, 0],
                                            up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": res, "height": res},
                    "sampler": {"type": "independent", "sample_count": spp}},
         "floor": {"type": "rectangle", "to_world": T().translate([0, -0.75, 0]).rotate(
             [1, 0, 0], -90).scale(8), "bsdf": {"type": "diffuse"}},
         "obj": {**(obj or csg_part()).to_dict(method=method), "bsdf": bsdf} if obj is not False else
         {"type": "sphere", "radius": 0.9, "bsdf": bsdf}}
    if sensor == "thinlens":
        s["sensor"].update({"aperture_radius": 0.08, "focus_distance": 5.2})
    if light == "constant":
        s["sky"] = {"type": "constant"}
    elif light == "area":
        s["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": [0.2, 0.2, 0.2]}}
        s["lamp"] = {"type": "rectangle", "to_world": T().translate([1.5, 3.5, 1.0]).rotate(
            [1, 0, 0], 90).scale(1.2), "emitter": {"type": "area", "radiance": {
                "type": "rgb", "value": [6, 6, 6]}}}
    elif light == "envmap":
        s["sky"] = {"type": "envmap", "filename": envmap}
    return mi.load_dict(s)


def spectral_ratio(res, spp, repeats):
    """The spectral variant must be set in its own process."""
    code = (f"import sys; sys.path.insert(0, {HERE!r}); import effect_costs as e, mitsuba as mi;"
            f"mi.set_variant('llvm_ad_spectral'); from common import csg_part, time_render;"
            f"print(time_render(e.scene({res}, {spp}, light='area'), {spp}, {repeats})['warm'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1]) if out.returncode == 0 else float("nan")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    mi.set_variant("llvm_ad_rgb")
    tmp = tempfile.mkdtemp()
    env = envmap_file(tmp)
    r, spp = args.res, args.spp
    cases = [
        ("bare: constant sky, diffuse, depth 2", dict(light="constant")),
        ("+ shadows (area light, NEE)", dict(light="area")),
        ("+ indirect, depth 4", dict(light="area", max_depth=4)),
        ("+ indirect, depth 8", dict(light="area", max_depth=8)),
        ("+ glossy reflection (roughconductor)",
         dict(light="area", bsdf={"type": "roughconductor", "alpha": 0.2})),
        ("+ refraction through the SDF (dielectric, depth 8)",
         dict(light="area", max_depth=8, bsdf={"type": "dielectric"})),
        ("+ depth of field (thinlens)", dict(light="area", sensor="thinlens")),
        ("+ environment map", dict(light="envmap", envmap=env)),
    ]
    rows = [(name, time_render(scene(r, spp, **kw), spp, args.repeats)["warm"])
            for name, kw in cases]
    # Same scene as "+ shadows", in the spectral variant: its ratio is to that row.
    rows.append(("+ spectral variant (the '+ shadows' scene)",
                 spectral_ratio(r, spp, args.repeats) * rows[0][1] / rows[1][1]))
    base = rows[0][1]
    print(f"{r}x{r}, {spp} spp, llvm_ad_rgb unless noted, median of {args.repeats}")
    print(f"{'effect':52s} {'render (s)':>10s} {'ratio':>6s}")
    for name, t in rows:
        print(f"{name:52s} {t:10.3f} {t / base:6.2f}")

    def warm(scene):
        return time_render(scene, spp, args.repeats)["warm"]

    def report(what, result):
        median, ratios = result
        print(f"\n{what} = {median:.3f} (median of {len(ratios)} interleaved pairs, "
              f"{[round(x, 3) for x in ratios]})")

    # A scene made only of SDFs: Embree left out, against the same scene with
    # a tiny mesh far behind the camera, which makes every ray query Embree.
    def sdf_only(speck):
        T = mi.ScalarTransform4f
        d = {"type": "scene", "integrator": {"type": "sdf_path", "max_depth": 4},
             "sensor": {"type": "perspective", "fov": 35,
                        "to_world": T().look_at(origin=[3.2, 2.4, 3.6], target=[0, 0, 0],
                                                up=[0, 1, 0]),
                        "film": {"type": "hdrfilm", "width": r, "height": r}},
             "sky": {"type": "constant"}, "obj": csg_part().to_dict()}
        if speck:
            d["speck"] = {"type": "rectangle", "to_world": T().translate([0, 0, 60]).scale(0.01)}
        return mi.load_dict(d)
    report("SDF-only scene, depth 4: Embree left out / queried",
           paired_ratios(lambda: warm(sdf_only(False)), lambda: warm(sdf_only(True)), 5))

    # Direct lighting (depth 2) unrolled, against the same integrator forced
    # into its bounce loop.
    from mi_sdf.plugins.scene import plan

    def direct(unroll):
        plan.UNROLL_MAX_DEPTH = unroll
        return warm(scene(r, spp, light="area"))
    report("direct lighting (depth 2, area light): unrolled / bounce loop",
           paired_ratios(lambda: direct(2), lambda: direct(0), 5))
    plan.UNROLL_MAX_DEPTH = 2

    # The strategy: the same scene with the CSG part marched by Hart's method
    # instead of the default (auto: ray-CSG).
    report("CSG part, depth 2, area light: ray-CSG (default) / Hart's march",
           paired_ratios(lambda: warm(scene(r, spp, light="area")),
                         lambda: warm(scene(r, spp, light="area", method="hart")), 5))

    # A scene without SDFs: sdf_path against Mitsuba's path, same spp.
    no_sdf = dict(obj=False, light="area", max_depth=6)
    report("no SDF in the scene (analytic sphere), depth 6: sdf_path / path",
           paired_ratios(lambda: warm(scene(r, spp, **no_sdf)),
                         lambda: warm(scene(r, spp, integrator="path", **no_sdf)), 3))

if __name__ == "__main__":
    main()
