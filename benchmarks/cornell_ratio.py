"""Render-time ratio: SDF sphere with sdf_path versus Mitsuba's analytic
sphere with path, in the Cornell box (256x256, 64 spp, max_depth 6), measured
side by side in one run: with the default strategy (``auto``, which for a
sphere is its closed-form interval) and with Hart's march. Also Mitsuba's
native sdfgrid for reference.

    .venv/bin/python benchmarks/cornell_ratio.py [--repeats 5]
"""

import argparse

import mitsuba as mi
import numpy as np

import mi_sdf
from common import cornell, time_render


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--variant", default="llvm_ad_rgb")
    args = ap.parse_args()
    mi.set_variant(args.variant)

    bsdf = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.8, 0.8, 0.8]}}
    centre, radius = [0.0, -0.5, 0.0], 0.5
    grid_n = 64
    xs = (np.arange(grid_n) + 0.5) / grid_n * 2 - 1  # grid over [-1, 1]^3 local space
    X, Y, Z = np.meshgrid(xs, xs, xs, indexing="ij")
    grid = (np.sqrt(X ** 2 + Y ** 2 + Z ** 2) - 0.5).astype(np.float32)
    cases = {
        "analytic sphere, path": (
            {"type": "sphere", "center": centre, "radius": radius, "bsdf": bsdf}, "path"),
        "SDF sphere, sdf_path": (
            {**mi_sdf.sphere(radius=radius, center=centre).to_dict(), "bsdf": bsdf}, "sdf_path"),
        "SDF sphere, hart march": (
            {**mi_sdf.sphere(radius=radius, center=centre).to_dict(method="hart"), "bsdf": bsdf},
            "sdf_path"),
        "sdfgrid sphere, path": (
            {"type": "sdfgrid", "grid": mi.TensorXf(grid.transpose(2, 1, 0)[..., None]),
             "to_world": mi.ScalarTransform4f().translate(centre).scale(2 * radius)
             .translate([-0.5, -0.5, -0.5]), "bsdf": bsdf}, "path"),
    }
    rows = []
    for name, (obj, integ) in cases.items():
        scene = cornell(obj, integ, args.res, args.spp)
        rows.append((name, time_render(scene, args.spp, args.repeats)))
    base = rows[0][1]["warm"]
    print(f"Cornell box {args.res}x{args.res}, {args.spp} spp, max_depth 6, {args.variant}, "
          f"median of {args.repeats} warm renders")
    print(f"{'case':24s} {'render (s)':>10s} {'ratio':>6s} {'first call (s)':>15s} "
          f"{'LLVM compile (ms)':>18s}")
    for name, r in rows:
        print(f"{name:24s} {r['warm']:10.3f} {r['warm'] / base:6.2f} {r['first']:15.3f} "
              f"{r['backend_ms']:18.1f}")
    print("first call = tracing + code generation + compilation + one render; LLVM compile "
          "is 0 when Dr.Jit's on-disk kernel cache already holds the kernel")


if __name__ == "__main__":
    main()
