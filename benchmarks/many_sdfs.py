"""How the cost grows with the number of SDF shapes: N = 1, 4, 16, 64 spheres in a grid as
N separate `sdf` shapes (sdf_path traces them one after another, each
clipped by the nearest hit so far, then builds one surface interaction for
the winner through a single dispatch), the same shapes marched by Hart's
method instead of the default closed form, one `sdf` shape holding their
union, and N analytic spheres rendered by Mitsuba's path. Side by side, one
run.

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
    elif kind in ("separate", "marched", "chain", "marched chain"):
        method = "hart" if kind.startswith("marched") else "auto"
        for k, c in enumerate(centres):
            d[f"s{k}"] = mi_sdf.sphere(radius=r, center=c).to_dict(method=method)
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
    from mi_sdf.plugins import plan  # (after the variant: the plugins load per variant)
    print(f"{args.res}², {args.spp} spp, depth 4, median of {args.repeats}; ratios to analytic")
    kinds = ("analytic", "separate", "chain", "marched", "marched chain", "union")
    print("N sdf shapes: traced front to back through one dispatch (the default); chain: "
          "one after another; marched: Hart's march instead of the closed form")
    print(f"{'N':>3s} {'analytic (s)':>12s}" + "".join(f" {k:>16s}" for k in kinds[1:]))
    for n_side in (1, 2, 4, 8):
        t = {}
        for k in kinds:
            plan.DISPATCH_MIN_SHAPES = 10 ** 9 if k.endswith("chain") else 2
            t[k] = time_render(scene(k, n_side, args.res, args.spp), args.spp,
                               args.repeats)["warm"]
        a = t["analytic"]
        print(f"{n_side ** 2:3d} {a:12.3f}" + "".join(
            f" {t[k]:9.3f} ({t[k] / a:4.2f})" for k in kinds[1:]))


if __name__ == "__main__":
    main()
