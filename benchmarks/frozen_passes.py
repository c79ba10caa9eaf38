"""Per-pass overhead of the CLI's render passes (16 spp each), plain
``mi.render`` against the frozen render (:class:`mi_sdf.apps.frozen.FrozenRender`),
on scenes/default.xml and on 64 SDF spheres (benchmarks/many_sdfs.py's
scene), interleaved pass by pass in one run.

Overhead is a pass's wall time minus the execution time of its kernels
(Dr.Jit's kernel history): Python tracing, code generation, cache lookup
and launch. Medians over ``--passes`` passes after warm-up (the frozen
render records twice first, see mi_sdf/apps/frozen.py).

    .venv/bin/python benchmarks/frozen_passes.py [--passes 9] [--spp 16]
"""

import argparse
import os
import statistics
import time

import drjit as dr
import mitsuba as mi

HERE = os.path.dirname(os.path.abspath(__file__))


def timed(render):
    """(wall seconds, kernel seconds) of one pass."""
    dr.kernel_history()  # clear
    start = time.perf_counter()
    dr.eval(render())
    dr.sync_thread()
    wall = time.perf_counter() - start
    kernels = sum(k.get("execution_time", 0.0) for k in dr.kernel_history()) / 1000.0
    return wall, kernels


def compare(name, scene, spp, passes):
    from mi_sdf.apps.frozen import FrozenRender
    frozen = FrozenRender(scene)
    seeds = iter(range(10 ** 6))

    def plain():
        return mi.render(scene, spp=spp, seed=next(seeds))

    def replay():
        return frozen(spp, next(seeds))
    for _ in range(2):  # kernels compiled, frozen render recorded
        timed(plain), timed(replay)
    rows = {"plain": [], "frozen": []}
    for _ in range(passes):
        rows["plain"].append(timed(plain))
        rows["frozen"].append(timed(replay))
    out = {}
    for kind, samples in rows.items():
        out[kind] = (statistics.median(w for w, _ in samples),
                     statistics.median(w - k for w, k in samples))
    print(f"{name:34s} {out['plain'][0]:8.3f} {out['frozen'][0]:8.3f}   "
          f"{out['plain'][1]:8.3f} {out['frozen'][1]:8.3f}   "
          f"{out['plain'][1] / max(out['frozen'][1], 1e-9):6.1f}x   "
          f"(recordings: {frozen.recordings})")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--passes", type=int, default=9)
    ap.add_argument("--spp", type=int, default=16)
    args = ap.parse_args()
    mi.set_variant("llvm_ad_rgb")
    import sys
    sys.path.insert(0, HERE)
    from mi_sdf.apps.scenes import load_scene
    from many_sdfs import scene as many
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    print(f"{args.spp} spp per pass, median of {args.passes} interleaved passes "
          f"(seconds)")
    print(f"{'scene':34s} {'pass: plain':>8s} {'frozen':>8s}   {'overhead: plain':>8s} "
          f"{'frozen':>8s}   {'ratio':>6s}")
    default = load_scene(os.path.join(HERE, "..", "scenes", "default.xml"), "llvm_ad_rgb",
                         quiet=True)
    compare("default.xml, 320x240", default, args.spp, args.passes)
    compare("64 SDF spheres, 192x192, depth 4", many("separate", 8, 192, args.spp),
            args.spp, args.passes)
    compare("64 SDF spheres, 32x32 (preview)", many("separate", 8, 32, args.spp),
            args.spp, args.passes)


if __name__ == "__main__":
    main()
