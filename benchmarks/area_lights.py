"""Variance of SDF area lights against Mitsuba's emitting sphere (``path``):
the same ball lit by, and lighting, the same scene (tests/scenes_util.py's
studio), as Mitsuba's ``sphere``, as an SDF sphere (sampled through itself)
and as a general tree (the ball intersected with a box around it: sampled
through its bounding sphere), and a CSG part as the light. Mitsuba's rectangle against a thin
SDF box in its place. Per-pixel variance over independent renders, its mean
over the image as a ratio to the Mitsuba shape's above it, and the warm
render time.

    .venv/bin/python benchmarks/area_lights.py [--size 64] [--spp 16] [--renders 8]
"""

import argparse
import os
import statistics
import sys
import time

import drjit as dr
import mitsuba as mi
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--renders", type=int, default=8)
    args = ap.parse_args()
    mi.set_variant("llvm_ad_rgb")
    import mi_sdf
    from common import csg_part
    from scenes_util import studio
    T = mi.ScalarTransform4f
    emitter = {"type": "area", "radiance": {"type": "rgb", "value": [6.0, 5.0, 4.0]}}
    centre, radius = (1.0, 1.6, 0.6), 0.4
    ball = mi_sdf.sphere(radius=radius, center=centre)
    lights = {
        "Mitsuba sphere, path": ("path", {"type": "sphere", "radius": radius,
                                          "center": list(centre), "emitter": emitter}),
        "SDF sphere, sdf_path": ("sdf_path", {**ball.to_dict(), "emitter": emitter}),
        "SDF ball in a box (a tree), sdf_path": (
            "sdf_path", {**(ball & mi_sdf.box(half_extents=(0.6,) * 3, center=centre)).to_dict(),
                         "emitter": emitter}),
        "CSG part (r 0.4), sdf_path": (
            "sdf_path", {**csg_part().scale(0.4).translate(centre).to_dict(),
                         "emitter": emitter}),
        "Mitsuba rectangle, path": ("path", {
            "type": "rectangle", "emitter": emitter,
            "to_world": T().translate([1.0, 3.0, 1.0]).rotate([1, 0, 0], 90).scale(0.8)}),
        "SDF thin box (the rectangle), sdf_path": ("sdf_path", {
            **mi_sdf.box(half_extents=(0.8, 1e-4, 0.8), center=(1.0, 3.0, 1.0)).to_dict(),
            "emitter": emitter}),
    }
    lit = {"type": "sphere", "radius": 0.6, "bsdf": {"type": "diffuse"}}
    print(f"{args.size}², {args.spp} spp, {args.renders} renders each; variance: mean over "
          f"pixels of the per-pixel variance across renders")
    print(f"{'light':40s} {'mean':>8s} {'variance':>10s} {'ratio':>6s} {'warm (s)':>9s}")
    base = None
    for name, (integrator, light) in lights.items():
        scene = studio(lit, integrator=integrator, size=args.size, spp=args.spp,
                       extra={"light": light})
        images, times = [], []
        for seed in range(args.renders + 1):
            start = time.perf_counter()
            img = mi.render(scene, seed=seed)
            dr.eval(img)
            dr.sync_thread()
            times.append(time.perf_counter() - start)
            images.append(np.array(img, dtype=np.float64))
        images = np.array(images[1:])  # (the first render compiles)
        var = float(images.var(axis=0, ddof=1).mean())
        base = var if name.startswith("Mitsuba") else base
        print(f"{name:40s} {images.mean():8.4f} {var:10.3e} {var / base:6.2f} "
              f"{statistics.median(times[1:]):9.3f}", flush=True)


if __name__ == "__main__":
    main()
