"""What N copies of one CSG part cost: N `sdf` shapes against one shapegroup
placed by N `instance` shapes (a grid of copies, each turned differently),
and for reference Mitsuba's own `cube` instanced N times (`path`). Each case
runs in its own process, so that its peak memory is its own: load time
(loading, the scene plan and the tracer's records), the process's peak
resident memory after loading and after rendering, above the same process
with an empty scene, and the first render (Python tracing, code generation,
compilation, run) and a warm one, for N up to --render-max.

    .venv/bin/python benchmarks/instancing.py [--n 10 100 1000] [--res 64] [--spp 4]
"""

import argparse
import json
import resource
import subprocess
import sys
import time


def scene_dict(kind, n, res, spp):
    import mitsuba as mi
    from common import csg_part
    T = mi.ScalarTransform4f
    d = {"type": "scene", "integrator": {"type": "sdf_path", "max_depth": 3},
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0, 12, 16], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": res, "height": res},
                    "sampler": {"type": "independent", "sample_count": spp}},
         "sky": {"type": "constant"}}
    side = max(int(round(n ** 0.5)), 1)
    places = [T().translate([(k % side - side / 2) * 12.0 / side, 0.0,
                             (k // side - side / 2) * 12.0 / side]).rotate([0, 1, 0], 7.0 * k)
              .scale(4.0 / side) for k in range(n)]
    part = csg_part().to_dict() if kind != "empty" else None
    if kind == "mitsuba":
        d["integrator"]["type"] = "path"
        part = {"type": "cube", "to_world": T().scale(0.8)}
    if kind == "shapes":
        for k, to_world in enumerate(places):
            d[f"part{k}"] = {**part, "to_world": to_world}
    elif kind in ("instances", "mitsuba"):
        d["group"] = {"type": "shapegroup", "part": part}
        for k, to_world in enumerate(places):
            d[f"copy{k}"] = {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                             "to_world": to_world}
    return d


def _peak_mib():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure(kind, n, res, spp, render):
    """One case, in this process: a dict of seconds and peak memory (MiB)."""
    import drjit as dr
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mi_sdf  # noqa: F401  (registers the plugins)
    from mi_sdf.plugins.scene.queries import SceneQueries
    start = time.perf_counter()
    scene = mi.load_dict(scene_dict(kind, n, res, spp))
    SceneQueries(scene)  # (the plan and the placement records, made per render)
    r = {"load_s": time.perf_counter() - start, "loaded_mib": _peak_mib()}
    if render:
        times = []
        for seed in range(2):
            start = time.perf_counter()
            dr.eval(mi.render(scene, spp=spp, seed=seed))
            dr.sync_thread()
            times.append(time.perf_counter() - start)
        r.update(first_s=times[0], warm_s=times[1], peak_mib=_peak_mib())
    return r


def run_case(kind, n, res, spp, timeout, render=True):
    cmd = [sys.executable, __file__, "--case", kind, str(n), "--res", str(res), "--spp", str(spp),
           "--render-max", str(n if render else -1)]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=True)
    except subprocess.TimeoutExpired:
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="+", default=[10, 100, 1000])
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--timeout", type=float, default=600.0,
                    help="seconds per case before it is reported as not finished")
    ap.add_argument("--render-max", type=int, default=100,
                    help="render only scenes of at most this many copies (memory and load "
                         "time for all)")
    ap.add_argument("--case", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        n = int(args.case[1])
        print(json.dumps(measure(args.case[0], n, args.res, args.spp, n <= args.render_max)))
        return
    base = run_case("empty", 0, args.res, args.spp, args.timeout)
    print(f"{args.res}², {args.spp} spp, depth 3; memory: peak RSS above an empty scene's "
          f"({base['loaded_mib']:.0f} MiB loaded, {base['peak_mib']:.0f} MiB rendered)")
    print(f"{'N':>5s} {'kind':>10s} {'load (s)':>9s} {'loaded (MiB)':>13s} "
          f"{'1st render (s)':>15s} {'warm (s)':>9s} {'rendered (MiB)':>15s}")
    for n in args.n:
        for kind in ("instances", "shapes", "mitsuba"):
            r = run_case(kind, n, args.res, args.spp, args.timeout, n <= args.render_max)
            if r is None:
                print(f"{n:5d} {kind:>10s}  not finished within {args.timeout:.0f} s")
                continue
            line = (f"{n:5d} {kind:>10s} {r['load_s']:9.2f} "
                    f"{r['loaded_mib'] - base['loaded_mib']:13.1f}")
            if "first_s" in r:
                line += (f" {r['first_s']:15.2f} {r['warm_s']:9.2f} "
                         f"{r['peak_mib'] - base['peak_mib']:15.1f}")
            print(line, flush=True)


if __name__ == "__main__":
    main()
