"""Meshing a part and rendering the mesh with Mitsuba's ``path``, against
rendering the sdf shape itself with ``sdf_path``: side by side in one run.

For each scene (the default CSG part, and the smooth blends of
scenes/smooth_blend.xml) and each mesher (dual contouring, marching cubes)
at 64, 128, 256 and 512 cells, a fresh process meshes every sdf shape and
reports the meshing time, triangles, its peak memory (the process's
peak resident size, and that above its size before meshing: Mitsuba, the
scene and the compiled kernels), and |f| at the face centres (max and p99, as a fraction of the
part's size, the bounding-box diagonal, and in cells); the mesh scene is then
rendered with ``path``, and the sdf scene with ``sdf_path`` right after it,
so that each ratio compares two renders made under the same load (the sdf
row's time is the median of all its renders). The sdf shape's exactness is
the largest |f| at the primary hits (``sdf_aov`` residual).

    .venv/bin/python benchmarks/mesh_vs_sdf.py [--resolutions 64 128 256 512]
        [--size 256] [--spp 64] [--csv benchmarks/results/mesh_vs_sdf.csv]
        [--plot benchmarks/results/mesh_vs_sdf.png]
"""

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
SCENES = {"default": os.path.join(REPO, "scenes", "default.xml"),
          "smooth_blend": os.path.join(REPO, "scenes", "smooth_blend.xml")}
METHODS = ("dual_contouring", "marching_cubes")

#: Runs in a fresh process: meshes every sdf shape of a scene, writes PLYs.
CHILD = r'''
import json, resource, sys, time
import numpy as np
import mitsuba as mi
mi.set_variant("llvm_ad_rgb")
import mi_sdf
from mi_sdf.core import meshing, tracing
from mi_sdf.apps.mesh_files import file_stems, write_mesh
from mi_sdf.plugins.scene.plan import sdf_shapes
scene_path, method, resolution, folder = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
shapes = sdf_shapes(mi.load_file(scene_path))
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
out = []
for name, shape in zip(file_stems([s.id() for s in shapes]), shapes):
    node = shape.root
    start = time.perf_counter()
    vertices, triangles, _ = meshing.contour(node, resolution=resolution, method=method)
    seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    err = meshing.face_error(node, vertices, triangles)
    size = tracing.bbox_diagonal(node.bbox())
    h = meshing.Grid(node.bbox(), resolution).h
    write_mesh(meshing.make_mesh(node, vertices, triangles, name), f"{folder}/{name}.ply")
    out.append(dict(shape=name, seconds=seconds, triangles=len(triangles),
                    peak_mb=(peak - base) / 1024, rss_mb=peak / 1024,
                    max_err=float(err.max()) / size, p99_err=float(np.quantile(err, 0.99)) / size,
                    max_cells=float(err.max()) / h, p999_cells=float(np.quantile(err, 0.999)) / h))
print(json.dumps(out))
'''


def mesh_in_child(scene, method, resolution, folder):
    result = subprocess.run([sys.executable, "-c", CHILD, scene, method, str(resolution), folder],
                            capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(result.stderr[-2000:])
    return json.loads(result.stdout.strip().splitlines()[-1])


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--resolutions", type=int, nargs="+", default=[64, 128, 256, 512])
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--spp", type=int, default=64)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--csv", default=os.path.join(HERE, "results", "mesh_vs_sdf.csv"))
    p.add_argument("--plot", default=os.path.join(HERE, "results", "mesh_vs_sdf.png"))
    args = p.parse_args()

    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mi_sdf  # noqa: F401  (the sdf plugins)
    from mi_sdf.apps.bake import bake
    from mi_sdf.plugins.scene.plan import sdf_shapes
    from mi_sdf.core.tracing import bbox_diagonal
    sys.path.insert(0, HERE)
    from common import time_render

    view = dict(resx=args.size, resy=args.size, spp=args.spp)
    rows = []
    work = tempfile.mkdtemp(prefix="mesh_vs_sdf-")
    for label, scene_path in SCENES.items():
        scene = mi.load_file(scene_path, **view)
        shapes = {s.id(): s for s in sdf_shapes(scene)}
        sdf = time_render(scene, args.spp, args.repeats)
        aov = mi.load_dict({"type": "sdf_aov", "aovs": "residual"})
        residual = mi.render(scene, integrator=aov, spp=1).numpy()[..., -1]
        size = max(bbox_diagonal(s.root.bbox()) for s in shapes.values())
        rows.append(dict(scene=label, method="sdf (sdf_path)", resolution="", triangles="",
                         mesh_s="", peak_mb="", rss_mb="", max_err=float(residual.max()) / size,
                         p99_err=float(sorted(residual.ravel())[int(0.99 * residual.size)]) / size,
                         max_cells="", p999_cells="", render_s=sdf["warm"], sdf_s=sdf["warm"],
                         ratio=1.0))
        sdf_row, besides = rows[-1], [sdf["warm"]]
        print(f"{label}: sdf_path {sdf['warm']:.2f} s, max residual {rows[-1]['max_err']:.1e} "
              f"of the size", flush=True)
        # A plain-Mitsuba template of the scene: its ply paths are filled per run.
        template = os.path.join(work, f"{label}.xml")
        bake(scene_path, shapes, template, "mesh", 8)
        for method in METHODS:
            for resolution in args.resolutions:
                parts = mesh_in_child(scene_path, method, resolution,
                                      os.path.join(work, f"{label}_files"))
                mesh_scene = mi.load_file(template, **view)
                render = time_render(mesh_scene, args.spp, args.repeats)
                # sdf_path again, right after: the ratio compares renders made
                # under the same load (the machine may be shared).
                beside = time_render(scene, args.spp, args.repeats)["warm"]
                besides.append(beside)
                row = dict(scene=label, method=method, resolution=resolution,
                           triangles=sum(x["triangles"] for x in parts),
                           mesh_s=sum(x["seconds"] for x in parts),
                           peak_mb=max(x["peak_mb"] for x in parts),
                           rss_mb=max(x["rss_mb"] for x in parts),
                           max_err=max(x["max_err"] for x in parts),
                           p99_err=max(x["p99_err"] for x in parts),
                           max_cells=max(x["max_cells"] for x in parts),
                           p999_cells=max(x["p999_cells"] for x in parts),
                           render_s=render["warm"], sdf_s=beside, ratio=render["warm"] / beside)
                rows.append(row)
                print(f"{label} {method} {resolution}: mesh {row['mesh_s']:.2f} s, "
                      f"{row['triangles']} triangles, +{row['peak_mb']:.0f} MB, error max "
                      f"{row['max_err']:.1e} p99 {row['p99_err']:.1e} of the size "
                      f"({row['max_cells']:.3f} / p99.9 {row['p999_cells']:.3f} cells), "
                      f"path {row['render_s']:.2f} s ({row['ratio']:.2f}x sdf_path's "
                      f"{beside:.2f} s beside it)", flush=True)
                del mesh_scene
        # The sdf shape's render time: the median of all its renders in the run.
        sdf_row["render_s"] = sdf_row["sdf_s"] = statistics.median(besides)
    os.makedirs(os.path.dirname(args.csv), exist_ok=True)
    with open(args.csv, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {args.csv}")
    plot(rows, args.plot)
    print(f"wrote {args.plot}")


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), dpi=90)
    for ax, scene in zip(axes, SCENES):
        for method, style in zip(METHODS, ("o-", "s--")):
            mine = [r for r in rows if r["scene"] == scene and r["method"] == method]
            ax.loglog([r["triangles"] for r in mine], [r["max_err"] for r in mine], style,
                      label=f"{method.replace('_', ' ')}: max")
            ax.loglog([r["triangles"] for r in mine], [r["p99_err"] for r in mine], style,
                      alpha=0.45, label=f"{method.replace('_', ' ')}: p99")
            for r in mine:
                ax.annotate(str(r["resolution"]), (r["triangles"], r["max_err"]), fontsize=7)
        sdf = next(r for r in rows if r["scene"] == scene and r["method"].startswith("sdf"))
        ax.axhline(sdf["max_err"], color="k", lw=0.8, ls=":", label="sdf shape (max residual)")
        ax.set_title(scene, fontsize=9)
        ax.set_xlabel("triangles")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("|f| at face centres / part size")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    from mi_sdf.apps.output import atomic_path
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


if __name__ == "__main__":
    main()
