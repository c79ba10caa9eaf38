"""What sdf_path costs over Mitsuba's path on a scene without SDFs
(effect_costs.py's scene: analytic sphere on a floor, area light and sky;
or with ``--scene cornell`` Mitsuba's Cornell box, meshes; max_depth 6),
two ways:

- interleaved pairs of renders at 256² (wall and process CPU time per
  render, medians of the pairs' ratios), for 16, 64 and 256 spp;
- ``--callgrind``: instructions (valgrind's callgrind, one Dr.Jit thread:
  noise-free where wall time is not) of one warm render at two sizes, split
  into a fixed part (tracing the integrator, launching) and a part per
  sample, from their difference.

    .venv/bin/python benchmarks/no_sdf_overhead.py [--rounds 5] [--spp 16,64,256]
    .venv/bin/python benchmarks/no_sdf_overhead.py --callgrind [--scene cornell]  # minutes
"""

import argparse
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def scenes(res, spp, which="sphere"):
    import effect_costs
    from common import cornell
    if which == "cornell":
        return {name: cornell(None, name, res, spp) for name in ("sdf_path", "path")}
    kw = dict(obj=False, light="area", max_depth=6)
    return {"sdf_path": effect_costs.scene(res, spp, **kw),
            "path": effect_costs.scene(res, spp, integrator="path", **kw)}


def render(scene, spp, seed):
    import drjit as dr
    import mitsuba as mi
    cpu, wall = time.process_time(), time.perf_counter()
    dr.eval(mi.render(scene, spp=spp, seed=seed))
    dr.sync_thread()
    return time.process_time() - cpu, time.perf_counter() - wall


def pairs(res, spp_list, rounds, which):
    print(f"{which}, {res}², max_depth 6, sdf_path / path, medians of {rounds} interleaved pairs")
    for spp in spp_list:
        s = scenes(res, spp, which)
        for scene in s.values():
            render(scene, spp, 0)  # compiled
        cpu, wall = [], []
        for k in range(rounds):
            a, b = render(s["sdf_path"], spp, k + 1), render(s["path"], spp, k + 1)
            cpu.append(a[0] / b[0])
            wall.append(a[1] / b[1])
        print(f"  {spp:4d} spp: wall {statistics.median(wall):.3f} "
              f"({min(wall):.3f}-{max(wall):.3f}), CPU {statistics.median(cpu):.3f} "
              f"({min(cpu):.3f}-{max(cpu):.3f})", flush=True)


def count_instructions(res, spp, which):
    """Inside valgrind: count one warm render of each integrator."""
    from common import callgrind_count
    for name, scene in scenes(res, spp, which).items():
        render(scene, spp, 1)
        callgrind_count(name, lambda: render(scene, spp, 2))


def callgrind(sizes, spp, which):
    from common import callgrind_counts
    totals = {}
    for res in sizes:
        for name, count in callgrind_counts([__file__, "--count", str(res), str(spp),
                                             which]).items():
            totals[name, res] = count
    small, large = sizes
    samples = (large * large - small * small) * spp
    print(f"{which}: instructions (callgrind, 1 thread), {spp} spp, {small}² and {large}²:")
    per = {}
    for name in ("path", "sdf_path"):
        per[name] = (totals[name, large] - totals[name, small]) / samples
        fixed = totals[name, small] - per[name] * small * small * spp
        print(f"  {name:9s} {per[name]:8.0f} per sample, {fixed / 1e6:6.1f} M fixed")
    print(f"  sdf_path / path per sample: {per['sdf_path'] / per['path']:.3f}")


def main():
    if sys.argv[1:2] == ["--count"]:
        sys.path.insert(0, HERE)
        import mitsuba as mi
        mi.set_variant("llvm_ad_rgb")
        count_instructions(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])
        return
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--spp", default="16,64,256")
    ap.add_argument("--callgrind", action="store_true")
    ap.add_argument("--scene", choices=("sphere", "cornell"), default="sphere")
    args = ap.parse_args()
    sys.path.insert(0, HERE)
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    if args.callgrind:
        callgrind((32, 96), 4, args.scene)
    else:
        pairs(args.res, [int(x) for x in args.spp.split(",")], args.rounds, args.scene)


if __name__ == "__main__":
    main()
