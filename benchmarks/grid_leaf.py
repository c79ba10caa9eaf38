"""A grid leaf under ``sdf_path`` against Mitsuba's ``sdfgrid`` under
``path``: the same .vol file, the same scene, render time at two sample
counts, interleaved rounds (medians of the per-round ratios), and how far
the two images are apart.

    .venv/bin/python benchmarks/grid_leaf.py [--resolution N] [--rounds R] [--spp A B]
"""

import argparse
import os
import statistics
import tempfile
import time

import mitsuba as mi
import numpy as np

import mi_sdf
from mi_sdf.core import grid_file

mi.set_variant("llvm_ad_rgb")
T = mi.ScalarTransform4f


def torus(n):
    axis = np.linspace(0.0, 1.0, n)
    z, y, x = np.meshgrid(axis, axis, axis, indexing="ij")
    ring = np.sqrt((x - 0.5) ** 2 + (z - 0.5) ** 2) - 0.27
    return (np.sqrt(ring ** 2 + (y - 0.5) ** 2) - 0.131).astype(np.float32)


def scene(shape, integrator, size):
    return mi.load_dict({
        "type": "scene", "integrator": {"type": integrator, "max_depth": 3},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at([0.5, 2.2, 3.5], [0, 0, 0], [0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": size, "height": size,
                            "rfilter": {"type": "box"}}},
        "sun": {"type": "directional", "direction": [-1, -2, -1],
                "irradiance": {"type": "rgb", "value": 3.0}},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 0.2}},
        "part": {**shape, "bsdf": {"type": "diffuse",
                                   "reflectance": {"type": "rgb", "value": 0.6}}}})


def seconds(sc, spp, seed):
    start = time.perf_counter()
    image = np.array(mi.render(sc, spp=spp, seed=seed))
    return time.perf_counter() - start, image


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=64, help="samples per side (64)")
    parser.add_argument("--size", type=int, default=128, help="image side in pixels (128)")
    parser.add_argument("--rounds", type=int, default=7, help="interleaved rounds (7)")
    parser.add_argument("--spp", type=int, nargs=2, default=[4, 64], help="two counts (4 64)")
    args = parser.parse_args()
    to_world = T().translate([-1, -1, -1]).scale(2)
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "torus.vol")
        grid_file.write(torus(args.resolution), path)
        ours = scene(mi_sdf.grid(filename=path).to_dict(to_world=to_world), "sdf_path", args.size)
        theirs = scene({"type": "sdfgrid", "filename": path, "normals": "analytic",
                        "to_world": to_world}, "path", args.size)
        print(f"grid {args.resolution}^3, {args.size}x{args.size} px, {args.rounds} rounds "
              f"(medians), variant llvm_ad_rgb")
        print(f"{'spp':>5} {'grid leaf s':>12} {'sdfgrid s':>10} {'ratio':>6} {'mean diff':>10}")
        for spp in args.spp:
            for sc in (ours, theirs):
                seconds(sc, spp, 0)  # (compiles)
            a, b, ratios = [], [], []
            for r in range(args.rounds):
                ta, image_a = seconds(ours, spp, r + 1)
                tb, image_b = seconds(theirs, spp, r + 1)
                a.append(ta)
                b.append(tb)
                ratios.append(ta / tb)
            diff = abs(image_a.mean() - image_b.mean()) / image_b.mean()
            print(f"{spp:>5} {statistics.median(a):>12.4f} {statistics.median(b):>10.4f} "
                  f"{statistics.median(ratios):>6.2f} {100 * diff:>9.2f}%")


if __name__ == "__main__":
    main()
