"""The mesh leaf's build: ``mi_sdf.from_mesh`` at each resolution, its time
and memory, each measurement in a fresh process; and the ways libigl can
give the signed distance at the samples of one grid, side by side.

    .venv/bin/python benchmarks/mesh_leaf.py [--resolutions 64 128 256]
        [--mesh torus|icosphere|FILE.ply] [--repeats 1] [--methods 64]

The mesh is made by trimesh (nothing is stored): a torus of 128 x 64
sections (16,384 triangles) or an icosphere of 5 subdivisions (20,480).
Seconds are wall-clock, split into sampling (libigl's queries) and the
rest (reading and checking the mesh, the grid leaf's Lipschitz bound and
kernel copy); CPU seconds are the process's over the whole build. Peak
memory: the process's peak resident size (VmHWM) above its size before the
build, beside the samples' own size (resolution³ float32) and the peak of
the arrays numpy allocated (tracemalloc) while sampling, and then while
the grid leaf is made of the samples (its Lipschitz bound, its checks).

``--methods N`` times, on the N³ samples of one grid (in one process,
interleaved): the leaf's own query (``igl.AABB`` nearest points and
``igl.fast_winding_number``), and ``igl.signed_distance`` with the fast and
with the exact winding number, with how often each sign differs from the
exact one.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)

CHILD = r'''
import json, sys, time, tracemalloc
import mitsuba as mi
mi.set_variant("llvm_ad_rgb")
import mi_sdf
from mi_sdf.core import mesh_distance

def hwm_mb():
    with open("/proc/self/status") as f:
        return next(int(l.split()[1]) for l in f if l.startswith("VmHWM")) / 1024

path, resolution = sys.argv[1], int(sys.argv[2])
mi_sdf.from_mesh(path, resolution=8).eval(mi.Point3f(0, 0, 0))  # (imports, kernels)
sampled = mesh_distance.sampled_grid
spent, peaks = [], []
def timed(*args):
    tracemalloc.reset_peak()
    start = time.perf_counter()
    out = sampled(*args)
    spent.append(time.perf_counter() - start)
    peaks.append(tracemalloc.get_traced_memory()[1] / 2**20)
    tracemalloc.reset_peak()  # (what follows: the grid leaf made of the samples)
    return out
mesh_distance.sampled_grid = timed
base = hwm_mb()
tracemalloc.start()
start, cpu = time.perf_counter(), time.process_time()
leaf = mi_sdf.from_mesh(path, resolution=resolution)
leaf.eval(mi.Point3f(0, 0, 0))  # (the kernel copy of the samples made)
seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
leaf_peak = tracemalloc.get_traced_memory()[1] / 2**20
print(json.dumps(dict(seconds=seconds, sampling=spent[-1], cpu=cpu, above_mb=hwm_mb() - base,
                      sampling_mb=peaks[-1], leaf_mb=leaf_peak,
                      samples_mb=resolution ** 3 * 4 / 2**20)))
'''


def make_mesh(kind, folder):
    """The file of the mesh to measure: ``kind`` made by trimesh into
    ``folder``, or a file's own name. (path, triangles)."""
    import trimesh
    if os.path.isfile(kind):
        return kind, len(trimesh.load(kind, force="mesh").faces)
    mesh = {"torus": lambda: trimesh.creation.torus(1.0, 0.35, major_sections=128,
                                                     minor_sections=64),
            "icosphere": lambda: trimesh.creation.icosphere(subdivisions=5)}[kind]()
    path = os.path.join(folder, f"{kind}.ply")
    mesh.export(path)
    return path, len(mesh.faces)


def measure(path, resolution):
    out = subprocess.run([sys.executable, "-c", CHILD, path, str(resolution)],
                         capture_output=True, text=True, cwd=REPO)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    last = out.stdout.strip().splitlines()[-1]  # (Mitsuba's log shares stdout)
    return json.loads(last[last.index("{"):])


def build_table(path, triangles, resolutions, repeats):
    print(f"\nfrom_mesh({os.path.basename(path)!r}): {triangles:,} triangles, "
          f"median of {repeats}\n")
    print("| resolution | samples | seconds | of which sampling | CPU seconds | "
          "peak RSS above start MB | numpy peak MB: sampling | : grid leaf | samples MB |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for n in resolutions:
        runs = [measure(path, n) for _ in range(repeats)]
        med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        print(f"| {n}³ | {n ** 3:,} | {med['seconds']:.2f} | {med['sampling']:.2f} | "
              f"{med['cpu']:.2f} | {med['above_mb']:.0f} | {med['sampling_mb']:.0f} | "
              f"{med['leaf_mb']:.0f} | {med['samples_mb']:.0f} |", flush=True)


def methods_table(path, n, repeats):
    """The leaf's query against igl.signed_distance's, on one grid's samples."""
    import time
    import igl
    import numpy as np
    from mi_sdf.core import mesh_distance
    mesh = mesh_distance.read(path, "benchmark")
    origin, side = mesh_distance.enclosing_cube(mesh, n)
    points = origin + side * mesh_distance.sample_points(n, 0, n ** 3)
    v, f = mesh.vertices, mesh.faces
    ways = {
        "AABB + fast_winding_number (the leaf's)":
            lambda: mesh_distance.SignedDistance(mesh)(points),
        "signed_distance, FAST_WINDING_NUMBER":
            lambda: igl.signed_distance(points, v, f, igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER)[0],
        "signed_distance, WINDING_NUMBER (exact)":
            lambda: igl.signed_distance(points, v, f, igl.SIGNED_DISTANCE_TYPE_WINDING_NUMBER)[0],
    }
    times, values = {k: [] for k in ways}, {}
    for _ in range(repeats):  # (interleaved: the machine's load hits each alike)
        for name, way in ways.items():
            start = time.perf_counter()
            values[name] = way()
            times[name].append(time.perf_counter() - start)
    exact = values["signed_distance, WINDING_NUMBER (exact)"]
    print(f"\nlibigl's signed distance at the {n}³ samples of one grid, median of {repeats}\n")
    print("| query | seconds | signs differing from the exact winding number's | "
          "max \\|distance\\| difference |")
    print("|---|---:|---:|---:|")
    for name in ways:
        differ = int((np.sign(values[name]) != np.sign(exact)).sum())
        gap = float(np.abs(np.abs(values[name]) - np.abs(exact)).max())
        print(f"| {name} | {statistics.median(times[name]):.2f} | {differ} | {gap:.1e} |",
              flush=True)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--resolutions", type=int, nargs="+", default=[64, 128, 256])
    p.add_argument("--mesh", default="torus", help="torus, icosphere or a mesh file")
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--methods", type=int, default=64, metavar="N",
                   help="samples per side of the grid of the libigl comparison (0: none)")
    args = p.parse_args()
    folder = os.path.join(REPO, "out", "benchmarks")
    os.makedirs(folder, exist_ok=True)
    path, triangles = make_mesh(args.mesh, folder)
    build_table(path, triangles, args.resolutions, args.repeats)
    if args.methods:
        methods_table(path, args.methods, max(args.repeats, 3))


if __name__ == "__main__":
    main()
