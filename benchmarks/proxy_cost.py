"""What the proxy mesh of an ``sdf`` shape costs (plugins/shape/proxy.py): the mesh
Mitsuba's own integrators see of it.

    .venv/bin/python benchmarks/proxy_cost.py [--repeats 5] [--quick] [--parts abcd]

(a) Load time and error per ``proxy_resolution`` for scenes/default.xml's CSG
    part (dual contouring): median load time of the scene, triangles, the
    largest |f| at a face centroid over the bounding-box diagonal.
(b) Load time of 256 separate sdf spheres (benchmarks/many_sdfs.py's grid;
    closed-form proxies) and of 64 separate CSG parts, with the default
    resolution against 0 (no proxy mesh).
    Then the same 64 parts with four kinds of proxy, interleaved rounds
    (each load with an empty proxy cache, ``mi.load_dict``'s parallel
    load): the default (decimated, split along creases, cached by tree),
    the same uncached (what parts of distinct trees cost), split but
    neither decimated nor cached, neither decimated nor split (one normal
    per vertex), and none; triangles and face error (over the bounding-box
    diagonal) per part.

    .venv/bin/python benchmarks/proxy_cost.py --parts b --repeats 5
(c) sdf_path's render time with proxy meshes against without (0: the
    tracer then asks the user's scene itself; with meshes it builds a
    scene of the other shapes per render): scenes/default.xml (320x240, 16
    spp) and a scene with 4 Mitsuba meshes (cubes) and 3 sdf shapes
    (256², 16 spp); interleaved rounds, the median of the per-round ratios.
(d) ``params.update()`` after a node parameter change: a sphere's radius
    (closed form, made anew), the CSG part's sphere radius (refit: vertices
    projected onto the new surface), against a fresh dual contouring.
"""

import argparse
import contextlib
import os
import statistics
import sys
import time

import drjit as dr
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")

import mi_sdf  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from common import csg_part, paired_ratios  # noqa: E402

DEFAULT_XML = os.path.join(os.path.dirname(HERE), "scenes", "default.xml")
T = mi.ScalarTransform4f


def median_time(f, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def default_scene(resolution, **kw):
    """scenes/default.xml with the part's proxy_resolution set."""
    with open(DEFAULT_XML) as f:
        text = f.read().replace('<shape type="sdf" id="csg_part">',
                                f'<shape type="sdf" id="csg_part"><integer '
                                f'name="proxy_resolution" value="{resolution}"/>')
    path = os.path.join(HERE, "results", f"proxy_default_{resolution}.xml")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        f.write(text)
    try:
        return mi.load_file(path, **kw)
    finally:
        os.remove(path)


def meshes_and_sdfs(resolution, res=256, spp=16):
    d = {"type": "scene", "integrator": {"type": "sdf_path", "max_depth": 6},
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0, 3, 6], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": res, "height": res},
                    "sampler": {"type": "independent", "sample_count": spp}},
         "sky": {"type": "constant"},
         "light": {"type": "rectangle", "emitter": {"type": "area", "radiance": 8.0},
                   "to_world": T().translate([1, 4, 1]).rotate([1, 0, 0], 90)},
         "floor": {"type": "cube", "to_world": T().translate([0, -0.6, 0]).scale([4, 0.1, 4])}}
    for k, x in enumerate((-2.2, -0.7, 0.7, 2.2)):
        d[f"cube{k}"] = {"type": "cube", "to_world": T().translate([x, 0.0, -1.5]).scale(0.4)}
    parts = [csg_part().scale(0.5), mi_sdf.sphere(radius=0.5),
             mi_sdf.torus(major_radius=0.4, minor_radius=0.15)]
    for k, (node, x) in enumerate(zip(parts, (-1.4, 0.0, 1.4))):
        d[f"sdf{k}"] = {**node.translate((x, 0.0, 0.5)).to_dict(),
                        "proxy_resolution": resolution}
    return mi.load_dict(d)


def render_time(scene, spp):
    def run():
        dr.eval(mi.render(scene, spp=spp, seed=1))
        dr.sync_thread()
    return median_time(run, 1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--parts", default="abcd", help="which parts to run (default abcd)")
    args = ap.parse_args()
    from mi_sdf.core import meshing
    from mi_sdf.plugins.shape import proxy  # (after the variant)
    from mi_sdf.plugins.scene.plan import sdf_shapes
    default = proxy.DEFAULT_RESOLUTION

    print("(a) scenes/default.xml: load time and proxy error per proxy_resolution")
    for resolution in ((0, 8, 16, 32, 64) if not args.quick else (0, default)) \
            if "a" in args.parts else ():
        t = median_time(lambda: default_scene(resolution), args.repeats)
        shape = sdf_shapes(default_scene(resolution))[0]
        print(f"  {resolution:3d} cells: load {t * 1e3:7.1f} ms, {shape.face_count():6d} "
              f"triangles, error {shape.proxy.error / shape.diagonal:.2e} of the diagonal")

    print("(b) load time of many separate sdf shapes")
    grids = {"256 spheres": lambda r: _many(16, r, "sphere"),
             "64 CSG parts": lambda r: _many(8, r, "csg")} if "b" in args.parts else {}
    for name, load in grids.items():
        t0 = median_time(lambda: load(0), max(1, args.repeats // 2))
        t1 = median_time(lambda: load(default), max(1, args.repeats // 2))
        print(f"  {name}: {t1:.2f} s with {default}-cell proxies, {t0:.2f} s with none "
              f"({t1 / t0:.2f}x)")

    if "b" in args.parts:
        proxy_kinds(args.repeats)

    print("(c) sdf_path render time, proxy meshes / none (median of per-round ratios)")
    cases = {"scenes/default.xml 320x240 16 spp": (
                 lambda r: default_scene(r, spp=16), 16),
             "4 meshes + 3 sdf shapes 256² 16 spp": (meshes_and_sdfs, 16)} \
        if "c" in args.parts else {}
    for name, (make, spp) in cases.items():
        with_mesh, without = make(default), make(0)
        for s in (with_mesh, without):  # (compile)
            render_time(s, spp)
        ratio, ratios = paired_ratios(lambda: render_time(with_mesh, spp),
                                      lambda: render_time(without, spp), args.repeats)
        t = render_time(without, spp)
        print(f"  {name}: {ratio:.3f} (rounds {', '.join(f'{x:.3f}' for x in ratios)}; "
              f"{t:.2f} s without)")

    if "d" not in args.parts:
        return
    print("(d) params.update() after a node parameter change")
    scene = mi.load_dict({"type": "scene", "ball": mi_sdf.sphere(radius=0.5).to_dict(),
                          "part": csg_part().to_dict()})
    params = mi.traverse(scene)
    part = sdf_shapes(scene)[1]
    values = iter(0.5 + 0.001 * k for k in range(1000))

    def update(key):
        params[key] = next(values) if key.startswith("ball") else 0.5 + next(values)
        params.update()
    for key, what in (("ball.root.radius", "sphere radius (closed form)"),
                      ("part.root.0.1.radius", "CSG sphere radius (refit)")):
        update(key)
        t = median_time(lambda: update(key), args.repeats)
        print(f"  {what}: {t * 1e3:.1f} ms per update")
    t = median_time(lambda: meshing.contour(part.root, default), args.repeats)
    print(f"  CSG part meshed anew at {default} cells: {t * 1e3:.1f} ms")


@contextlib.contextmanager
def _proxy_kind(decimated, split, cached):
    """Within: proxies made so (the module's settings patched)."""
    import numpy as np
    from mi_sdf.plugins.shape import proxy
    saved = (proxy.DECIMATION_KEPT, proxy.CACHE_BYTES, proxy.meshing_creases.split_creases)
    if not decimated:
        proxy.DECIMATION_KEPT = None
    if not cached:
        proxy.CACHE_BYTES = 0
    if not split:
        proxy.meshing_creases.split_creases = lambda g, v, f: (v, f, np.zeros_like(v))
    proxy._cache.clear()
    try:
        yield
    finally:
        proxy.DECIMATION_KEPT, proxy.CACHE_BYTES, proxy.meshing_creases.split_creases = saved
        proxy._cache.clear()


def proxy_kinds(rounds):
    """The 64 CSG parts of (b) loaded with each kind of proxy, interleaved."""
    from mi_sdf.plugins.scene.plan import sdf_shapes
    kinds = {"decimated, split, cached (default)": (True, True, True, 32),
             "decimated, split, not cached": (True, True, False, 32),
             "split, not decimated": (False, True, False, 32),
             "one normal per vertex, not decimated": (False, False, False, 32),
             "none (proxy_resolution 0)": (False, True, False, 0)}
    times = {name: [] for name in kinds}
    shape_of = {}
    for _ in range(rounds):
        for name, (decimated, split, cached, resolution) in kinds.items():
            with _proxy_kind(decimated, split, cached):
                start = time.perf_counter()
                scene = _many(8, resolution, "csg")
                times[name].append(time.perf_counter() - start)
            shape_of[name] = sdf_shapes(scene)[0]
    base = statistics.median(times["one normal per vertex, not decimated"])
    print(f"  64 CSG parts, {rounds} interleaved rounds:")
    for name, t in times.items():
        shape = shape_of[name]
        mesh = (f"{shape.face_count():6d} triangles, error {shape.proxy.error / shape.diagonal:.2e}"
                if shape.proxy.has_area else "     0 triangles")
        print(f"    {name:38s}: load {statistics.median(t):.2f} s "
              f"({', '.join(f'{x:.2f}' for x in t)}; {statistics.median(t) / base:.2f}x "
              f"one normal per vertex), {mesh} per part")


def _many(n_side, resolution, kind):
    d = {"type": "scene"}
    spacing = 3.0 / n_side
    for i in range(n_side):
        for j in range(n_side):
            c = ((i + 0.5) * spacing - 1.5, 0.0, (j + 0.5) * spacing - 1.5)
            node = (mi_sdf.sphere(radius=0.35 * spacing, center=c) if kind == "sphere" else
                    csg_part().scale(0.35 * spacing).translate(c))
            d[f"s{i}_{j}"] = {**node.to_dict(), "proxy_resolution": resolution}
    return mi.load_dict(d)


if __name__ == "__main__":
    main()
