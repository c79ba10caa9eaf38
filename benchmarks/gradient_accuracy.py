"""How close sdf_prb's gradients come to finite differences of renders.

Uses the scenes and the weighted loss of tests/test_differentiable.py (24x24,
a diffuse part under a sun and a dim sky, max_depth 2): reverse-mode
gradients (mean of `--seeds` renders at 256 spp) against central
differences of primal renders with the same seeds (1024 spp). Beyond the
test's cases, it measures the cases that are known to be hard: the rims of
concave cuts under a directional light, interreflection (max_depth 4), and
how the bias shrinks with the band; an emitting SDF's own parameters on
the floor it lights (the test's cases, and a tree sampled through its
bounding sphere); and crease-heavy parts (``CREASES`` of
tests/crease_scenes.py: AD/FD with the standard error of both estimates,
from per-seed gradients).

    .venv/bin/python benchmarks/gradient_accuracy.py [--seeds 8] [--only emitting|creases]
"""

import argparse
import os
import sys

import mitsuba as mi

mi.set_variant("llvm_ad_rgb")

import mi_sdf  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
import test_differentiable as td  # noqa: E402  (the test's scenes and loss)
from crease_scenes import CREASES, per_seed, ratio  # noqa: E402  (the crease-heavy parts)

CYLINDER = mi_sdf.infinite_cylinder(0.3).rotate((1, 0, 0), 90)
FLOOR = {"type": "rectangle",
         "to_world": td.T().translate([0, -0.75, 0]).rotate([1, 0, 0], -90).scale(3),
         "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.8}}}

HARD = {
    "hole through a box, sun": (mi_sdf.box((0.6, 0.6, 0.6)) - CYLINDER, "obj.root.1.0.radius",
                                td.same, 0.3, 0.01, {}),
    "spherical dent, sun": (mi_sdf.box((0.6, 0.6, 0.6)) - mi_sdf.sphere(0.4, center=(0, 0, 0.6)),
                            "obj.root.1.radius", td.same, 0.4, 0.01, {}),
    "box minus sphere, sun": (mi_sdf.box((0.6, 0.6, 0.6)) - mi_sdf.sphere(0.8),
                              "obj.root.1.radius", td.same, 0.8, 0.01, {}),
    "sphere over a floor, max_depth 2": (mi_sdf.sphere(0.7), "obj.root.radius", td.same, 0.7,
                                         0.01, {"extra": {"floor": FLOOR}, "reflectance": 0.8}),
    "sphere over a floor, max_depth 4": (mi_sdf.sphere(0.7), "obj.root.radius", td.same, 0.7,
                                         0.01, {"extra": {"floor": FLOOR}, "reflectance": 0.8,
                                                "max_depth": 4}),
}

#: An emitting SDF on the floor it lights: the test's cases and a tree
#: (a sphere cut by a box: emitter sampling through its bounding sphere).
EMITTING = {**{f"emitting sphere, {name}": case for name, case in td.EMITTING.items()},
            "emitting sphere cut by a box, radius": (
                mi_sdf.sphere(0.5) & mi_sdf.box((0.6, 0.6, 0.6)), "obj.root.0.radius", td.same,
                0.5, None)}


def measure(part, key, make, x0, h, seeds, band=None, **scene_args):
    sc = td.scene(part, **scene_args)
    if band is not None:
        sc.integrator().band = band
        sc.integrator().paths.band_fraction = band
    fd = td.finite_difference(sc, key, make, x0, h)
    ad = td.reverse_mode(sc, key, make, x0, seeds=range(seeds))
    return fd, ad


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8, help="reverse-mode renders to average")
    parser.add_argument("--only", choices=["emitting", "creases"], help="only these cases")
    args = parser.parse_args()
    print(f"{'case':66} {'FD':>9} {'AD':>9} {'AD/FD':>6}")
    if args.only in (None, "creases"):
        for name, (part, key, x0, h, extra) in CREASES.items():
            for band in (0.005, 0.0025):
                sc = td.scene(part, **extra)
                sc.integrator().band = band
                ad, fd = per_seed(sc, key, x0, h, args.seeds)
                r, se = ratio(ad, fd)
                print(f"{name + f' (band {band})':66} {fd.mean():9.4f} {ad.mean():9.4f} "
                      f"{r:6.3f} ± {se:.3f}")
        if args.only:
            return
    for name, (part, key, make, x0, _) in EMITTING.items():
        sc = td.emitting_sphere_above_a_floor(part)
        fd = td.finite_difference(sc, key, make, x0, 0.01)
        ad = td.reverse_mode(sc, key, make, x0, seeds=range(args.seeds))
        print(f"{name:66} {fd:9.4f} {ad:9.4f} {ad / fd:6.3f}")
    if args.only:
        return
    for name, (part, key, make, x0, h, sun, *camera) in td.CASES.items():
        fd, ad = measure(part, key, make, x0, h, args.seeds, sun=sun,
                         **({"origin": camera[0]} if camera else {}))
        print(f"{name:66} {fd:9.4f} {ad:9.4f} {ad / fd:6.3f}")
    for name, (part, key, make, x0, h, extra) in HARD.items():
        for band in (0.005, 0.001):
            fd, ad = measure(part, key, make, x0, h, args.seeds, band=band, **extra)
            print(f"{name + f' (band {band})':66} {fd:9.4f} {ad:9.4f} {ad / fd:6.3f}")


if __name__ == "__main__":
    main()
