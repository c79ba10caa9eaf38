"""What sdf_volpath costs against Mitsuba's volpath: a unit sphere holding a
medium (coloured glass, fog in a null BSDF, a grid medium in a null BSDF)
on a floor under an area light and a sky, rendered by

- volpath with Mitsuba's analytic ``sphere`` (the baseline),
- sdf_volpath with the same analytic sphere (the integrator's own cost),
- sdf_volpath with an SDF sphere (default ``auto``: its closed-form interval),
- sdf_volpath with the SDF sphere marched (``method="hart"``),

timed in interleaved rounds in one run (ratios to the baseline of the same
round, medians over the rounds). Also the noise of the fog image: the
per-pixel variance over independent renders, sdf_volpath (closed-form
transmittance of shadow rays in homogeneous media) over volpath (sampled).

    .venv/bin/python benchmarks/volpath_cost.py [--res 128] [--spp 64] [--rounds 5]
"""

import argparse
import os
import statistics
import sys
import time

import drjit as dr
import mitsuba as mi
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))


def timed(scene, spp, seed):
    start = time.perf_counter()
    dr.eval(mi.render(scene, spp=spp, seed=seed))
    dr.sync_thread()
    return time.perf_counter() - start


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--variant", default="llvm_ad_rgb")
    args = ap.parse_args()
    mi.set_variant(args.variant)
    import mi_sdf  # noqa: F401  (registers the plugins)
    import test_volpath as tv
    tv.SIZE = args.res

    cases = {"coloured glass": ("glass", tv.HAZE), "fog in null": ("null", tv.HAZE),
             "grid medium in null": ("null", tv.smoke())}
    variants = [("volpath, analytic sphere", False, "volpath", "auto"),
                ("sdf_volpath, analytic sphere", False, "sdf_volpath", "auto"),
                ("sdf_volpath, SDF sphere", True, "sdf_volpath", "auto"),
                ("sdf_volpath, SDF sphere, hart", True, "sdf_volpath", "hart")]
    print(f"{args.res}x{args.res}, {args.spp} spp, max_depth 8, {args.variant}; ratios to "
          f"volpath on the analytic sphere in the same round, median of {args.rounds} rounds")
    print(f"{'scene':22s} {'case':32s} {'render (s)':>10s} {'ratio':>6s} {'ratios':s}")
    for name, (bsdf, medium) in cases.items():
        scenes = [tv.sphere_scene(sdf, integ, tv.BSDFS[bsdf], medium, spp=args.spp,
                                  method=method) for _, sdf, integ, method in variants]
        for scene in scenes:
            timed(scene, args.spp, 0)  # compile
        times = [[timed(scene, args.spp, r + 1) for scene in scenes]
                 for r in range(args.rounds)]
        for k, (label, *_) in enumerate(variants):
            ratios = [row[k] / row[0] for row in times]
            print(f"{name:22s} {label:32s} {statistics.median(row[k] for row in times):10.3f} "
                  f"{statistics.median(ratios):6.2f} "
                  f"({min(ratios):.2f}-{max(ratios):.2f})")

    seeds, spp = 8, 16
    var = {}
    for integ in ("volpath", "sdf_volpath"):
        scene = tv.sphere_scene(False, integ, tv.NULL, tv.HAZE, spp=spp)
        imgs = np.stack([np.array(mi.render(scene, seed=s)) for s in range(seeds)])
        var[integ] = float(imgs.var(axis=0, ddof=1).mean())
    print(f"fog in null, per-pixel variance over {seeds} renders of {spp} spp: "
          f"sdf_volpath / volpath = {var['sdf_volpath'] / var['volpath']:.3f}")


if __name__ == "__main__":
    main()
