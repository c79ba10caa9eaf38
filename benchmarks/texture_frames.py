"""Textured SDFs against Mitsuba's own shapes: relative rmse of an sdf_path
render to a path render of the analytic shape, next to the noise (a second
seed of the analytic render), for the scenes of tests/test_texcoords.py at a
larger sample count.

    .venv/bin/python benchmarks/texture_frames.py [--spp 64]
"""

import argparse
import os
import sys

import mitsuba as mi
import numpy as np

import mi_sdf  # noqa: F401  (libLLVM before the variant)

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--spp", type=int, default=64)
    args = parser.parse_args()
    mi.set_variant("llvm_ad_rgb")
    from scenes_util import render, studio
    from test_texcoords import RENDERS
    print("scene,relative_rmse,noise")
    for name, (ref_shape, sdf_shape, bsdf) in RENDERS.items():
        ref = studio({**ref_shape, "bsdf": bsdf()}, integrator="path", spp=args.spp)
        test = studio({**sdf_shape, "bsdf": bsdf()}, spp=args.spp)
        a, b, t = render(ref, seed=1), render(ref, seed=2), render(test, seed=3)

        def relative_rmse(x):
            return np.sqrt(np.mean((x - a) ** 2) / np.mean(a ** 2))
        print(f"{name},{relative_rmse(t):.3f},{relative_rmse(b):.3f}", flush=True)


if __name__ == "__main__":
    main()
