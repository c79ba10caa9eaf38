"""The next-box walk alone, hierarchy (plugins/scene/bvh.py) against the Embree
prototype of benchmarks/many_sdfs.py: kernel time of SceneQueries.ray_intersect
for camera rays onto N spheres and for rays leaving their surfaces (which
start inside a box), medians of --repeats, both walks side by side per N.

    .venv/bin/python benchmarks/sdf_boxes_walk.py [--n 64 256 1024] [--rays 200000]
"""

import argparse
import statistics

import drjit as dr
import mitsuba as mi
import numpy as np

import many_sdfs


def kernel_ms(fn):
    """Milliseconds the kernels of ``fn()`` ran (not its Python tracing)."""
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()
    dr.eval(fn())
    dr.sync_thread()
    history = dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    return sum(k.get("execution_time", 0.0) for k in history)


def rays(n, rng):
    o = np.tile([0.0, 4.0, 6.0], (n, 1))
    target = rng.uniform(-1.5, 1.5, (n, 3))
    target[:, 1] = rng.uniform(-0.5, 0.3, n)
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return mi.Ray3f(mi.Point3f(*o.astype(np.float32).T), mi.Vector3f(*d.astype(np.float32).T))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="+", default=[64, 256, 1024])
    ap.add_argument("--rays", type=int, default=200000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    mi.set_variant("llvm_ad_rgb")
    from mi_sdf.plugins.scene.queries import SceneQueries
    rng = np.random.default_rng(0)
    print(f"kernel ms for {args.rays} rays (median of {args.repeats}): hierarchy, Embree, ratio")
    for n in args.n:
        scene = many_sdfs.scene("bvh", n, 16, 1, 3)
        camera = rays(args.rays, rng)
        out = {}
        for walk in ("hierarchy", "embree"):
            restore = many_sdfs.use_embree_candidates() if walk == "embree" else None
            tracer = SceneQueries(scene)
            hit = tracer.ray_intersect(camera)
            # Rays leaving the hits into the upper hemisphere of their normals.
            d = mi.warp.square_to_uniform_hemisphere(mi.Point2f(
                mi.Float(rng.random(args.rays)), mi.Float(rng.random(args.rays))))
            bounce = tracer.spawn_ray(hit, hit.si.to_world(d))
            bounce.maxt = dr.select(hit.sdf_found, dr.inf, 0.0)
            dr.eval(bounce)
            for name, ray in (("camera", camera), ("bounce", bounce)):
                out[walk, name] = statistics.median(
                    kernel_ms(lambda: tracer.ray_intersect(ray).si.t)
                    for _ in range(args.repeats))
            if restore:
                restore()
        for name in ("camera", "bounce"):
            a, b = out["hierarchy", name], out["embree", name]
            print(f"N={n:5d} {name:6s} {a:8.1f} {b:8.1f} {b / a:6.2f}", flush=True)
        del scene


if __name__ == "__main__":
    main()
