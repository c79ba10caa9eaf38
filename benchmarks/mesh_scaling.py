"""Dual contouring's time and peak memory on the default CSG part, each
measurement in a fresh process; optionally against another version of
``mi_sdf/core/meshing.py`` (e.g. main's) side by side in the same run.

    .venv/bin/python benchmarks/mesh_scaling.py [--resolutions 32 64 128 256 512]
        [--repeats 3] [--before OLD_MESHING.py]
    .venv/bin/python benchmarks/mesh_scaling.py --resolutions 2048 4096 --repeats 1

A resolution whose mesh would not fit in the memory available is refused
by the mesher (one line, before the memory is taken): its row says so.

    git show main:mi_sdf/core/meshing.py > /tmp/meshing_main.py
    .venv/bin/python benchmarks/mesh_scaling.py --before /tmp/meshing_main.py

Seconds are wall-clock; CPU seconds are the process's CPU time (all its
threads) over the same call, which a machine shared with other jobs
inflates less. Peak memory is the process's peak resident size (VmHWM), and that above its
size just before meshing (Mitsuba, the scene and warm kernels loaded).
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
import importlib.util, json, sys, time
import mitsuba as mi
mi.set_variant("llvm_ad_rgb")
import mi_sdf
from mi_sdf.core import meshing
from mi_sdf.plugins.scene.plan import sdf_shapes
scene, resolution, module = sys.argv[1], int(sys.argv[2]), sys.argv[3]
if module:  # another version of the mesher, as a module of the package
    spec = importlib.util.spec_from_file_location("mi_sdf._meshing_other", module)
    meshing = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(meshing)

def hwm_mb():
    with open("/proc/self/status") as f:
        return next(int(l.split()[1]) for l in f if l.startswith("VmHWM")) / 1024

node = sdf_shapes(mi.load_file(scene))[0].root
meshing.contour(node, resolution=16)  # compile the kernels
base = hwm_mb()
start, cpu = time.perf_counter(), time.process_time()
try:
    vertices, triangles, _ = meshing.contour(node, resolution=resolution)
except ValueError as e:  # (too large for the memory available: refused)
    print(json.dumps(dict(refused=str(e), seconds=time.perf_counter() - start,
                          above_mb=hwm_mb() - base)))
    sys.exit()
seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
peak = hwm_mb()
err = meshing.face_error(node, vertices, triangles) / meshing.Grid(node.bbox(), resolution).h
print(json.dumps(dict(seconds=seconds, cpu=cpu, peak_mb=peak, above_mb=peak - base,
                      triangles=len(triangles), vertices=len(vertices),
                      max_cells=float(err.max()))))
'''


def measure(scene, resolution, module):
    out = subprocess.run([sys.executable, "-c", CHILD, scene, str(resolution), module or ""],
                         capture_output=True, text=True, cwd=REPO)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    # (Mitsuba's log shares stdout, and its colour code may end on the
    # result's line: the result is the last line's text from its brace.)
    last = out.stdout.strip().splitlines()[-1]
    return json.loads(last[last.index("{"):])


def _seconds(s):
    """Seconds, as ms below one second (the small grids of scene-load proxies)."""
    return f"{s * 1000:.0f} ms" if s < 1 else f"{s:.2f}"


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--resolutions", type=int, nargs="+", default=[32, 64, 128, 256, 512])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--scene", default=os.path.join(REPO, "scenes", "default.xml"))
    p.add_argument("--before", help="another meshing.py to measure alongside this one")
    args = p.parse_args()
    versions = [("before", args.before)] if args.before else []
    versions.append(("this", None))
    print("| version | cells | triangles | seconds (median) | CPU seconds (median) | peak RSS MB "
          "| above start MB | max \\|f\\| cells |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for resolution in args.resolutions:
        for label, module in versions:
            runs = [measure(args.scene, resolution, module) for _ in range(args.repeats)]
            r = runs[0]
            if "refused" in r:
                print(f"| {label} | {resolution} | refused after {_seconds(r['seconds'])}, "
                      f"{r['above_mb']:.0f} MB above start: {r['refused']} |", flush=True)
                continue
            print(f"| {label} | {resolution} | {r['triangles']:,} | "
                  f"{_seconds(statistics.median(x['seconds'] for x in runs))} | "
                  f"{_seconds(statistics.median(x['cpu'] for x in runs))} | "
                  f"{statistics.median(x['peak_mb'] for x in runs):.0f} | "
                  f"{statistics.median(x['above_mb'] for x in runs):.0f} | "
                  f"{r['max_cells']:.3f} |", flush=True)


if __name__ == "__main__":
    main()
