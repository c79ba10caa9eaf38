"""How the cost grows with the number of SDF shapes: N spheres in a grid as
N separate `sdf` shapes (sdf_path traces them one after another, each
clipped by the nearest hit so far), as one `sdf` shape holding their union,
and as N analytic spheres rendered by Mitsuba's path. Side by side, one run.

    .venv/bin/python benchmarks/many_sdfs.py [--res 192] [--spp 32]
"""

import argparse

import mitsuba as mi

import mi_sdf
from common import time_render


def scene(kind, n_side, res, spp):
    T = mi.ScalarTransform4f
    d = {"type": "scene", "integrator": {"type": "path" if kind == "analytic" else "sdf_path",
                                         "max_depth": 4},
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0, 4, 6], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": res, "height": res},
                    "sampler": {"type": "independent", "sample_count": spp}},
         "sky": {"type": "constant"},
         "floor": {"type": "rectangle", "to_world": T().translate([0, -0.5, 0]).rotate(
             [1, 0, 0], -90).scale(6)}}
    spacing = 3.0 / n_side
    centres = [((i + 0.5) * spacing - 1.5, 0.0, (j + 0.5) * spacing - 1.5)
               for i in range(n_side) for j in range(n_side)]
    r = 0.35 * spacing
    if kind == "analytic":
        for k, c in enumerate(centres):
            d[f"s{k}"] = {"type": "sphere", "center": list(c), "radius": r}
    elif kind == "separate":
        for k, c in enumerate(centres):
            d[f"s{k}"] = mi_sdf.sphere(radius=r, center=c).to_dict()
    else:
        spheres = [mi_sdf.sphere(radius=r, center=c) for c in centres]
        d["u"] = (mi_sdf.union(*spheres) if len(spheres) > 1 else spheres[0]).to_dict()
    return mi.load_dict(d)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--res", type=int, default=192)
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    mi.set_variant("llvm_ad_rgb")
    print(f"{args.res}², {args.spp} spp, depth 4, median of {args.repeats}; ratios to analytic")
    print(f"{'N':>3s} {'analytic path (s)':>18s} {'N sdf shapes':>14s} {'one union shape':>16s}")
    for n_side in (1, 2, 4):
        t = {k: time_render(scene(k, n_side, args.res, args.spp), args.spp, args.repeats)["warm"]
             for k in ("analytic", "separate", "union")}
        a = t["analytic"]
        print(f"{n_side ** 2:3d} {a:18.3f} {t['separate']:8.3f} ({t['separate'] / a:4.2f}) "
              f"{t['union']:9.3f} ({t['union'] / a:4.2f})")


if __name__ == "__main__":
    main()
