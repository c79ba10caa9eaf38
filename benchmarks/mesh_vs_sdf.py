"""Meshing a part and rendering the mesh with Mitsuba's ``path``, against
rendering the sdf shape itself with ``sdf_path``: side by side in one run.

For each scene (the default CSG part, and the smooth blends of
scenes/smooth_blend.xml) and each mesher -- marching cubes and uniform dual
contouring at ``--resolutions`` cells, uniform dual contouring with one
normal per vertex (no crease split) at the two coarsest, and adaptive dual
contouring (``to_mesh(max_error=e)``: decimated as far as the checked bound
allows) at ``--max-errors`` beside the uniform mesh it starts from (the
coarsest that meets the bound) -- a fresh process meshes every sdf shape and
reports the meshing time, triangles, its peak memory (the process's peak
resident size above its size before meshing), and |f| at the vertices and
face centres (max and p99, as a fraction of the part's size, the
bounding-box diagonal). The mesh scene is rendered with ``path`` and its
image compared with the sdf shape's (``sdf_path``, two seeds): the
difference of the mean brightness, and the RMSE against the first sdf
render over the sdf shape's own seed-to-seed RMSE (1: as close as two sdf
renders; mesh and sdf renders use different seeds). Render times: the mesh's
over ``sdf_path``'s right after it (the machine may be shared).

    .venv/bin/python benchmarks/mesh_vs_sdf.py [--resolutions 24 32 64 128]
        [--max-errors 1e-3 2e-4] [--size 192] [--spp 64]
        [--csv benchmarks/results/mesh_vs_sdf.csv]
        [--plot benchmarks/results/mesh_vs_sdf.png]
"""

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
SCENES = {"default": os.path.join(REPO, "scenes", "default.xml"),
          "smooth_blend": os.path.join(REPO, "scenes", "smooth_blend.xml")}
METHODS = ("marching_cubes", "dual_contouring", "adaptive")
#: Seeds of the two sdf renders and of the mesh's.
SDF_SEEDS, MESH_SEED = (1, 2), 3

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
scene_path, mesher, value, folder = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
shapes = sdf_shapes(mi.load_file(scene_path))
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
out = []
for name, shape in zip(file_stems([s.id() for s in shapes]), shapes):
    node = shape.root
    start = time.perf_counter()
    if mesher in ("adaptive", "uniform"):
        vertices, triangles, _ = meshing.contour(node, max_error=value,
                                                 adaptive=mesher == "adaptive")
    else:
        method = "marching_cubes" if mesher == "marching_cubes" else "dual_contouring"
        vertices, triangles, _ = meshing.contour(node, resolution=int(value), method=method)
    seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    at = np.concatenate([vertices, vertices[triangles].mean(axis=1)])
    err = np.abs(meshing.evaluate(node, at))
    size = tracing.bbox_diagonal(node.bbox())
    mesh = meshing.make_mesh(node, vertices, triangles, name, creases=mesher != "unsplit")
    write_mesh(mesh, f"{folder}/{name}.ply")
    out.append(dict(shape=name, seconds=seconds, triangles=len(triangles),
                    peak_mb=(peak - base) / 1024, max_err=float(err.max()) / size,
                    p99_err=float(np.quantile(err, 0.99)) / size))
print(json.dumps(out))
'''


def mesh_in_child(scene, mesher, value, folder):
    result = subprocess.run([sys.executable, "-c", CHILD, scene, mesher, str(value), folder],
                            capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(result.stderr[-2000:])
    return json.loads(result.stdout.strip().splitlines()[-1])


def render(scene, seed, integrator=None):
    """(image as numpy, seconds) of one render."""
    import time
    import drjit as dr
    import mitsuba as mi
    start = time.perf_counter()
    image = mi.render(scene, seed=seed, integrator=integrator)
    dr.eval(image)
    dr.sync_thread()
    return np.array(image, dtype=np.float64), time.perf_counter() - start


def image_error(image, reference, other):
    """(difference of the mean brightness from ``reference``'s in %, RMSE
    against ``reference`` over the RMSE of ``other``, a render of the same
    sdf scene with another seed)."""
    def rmse(a, b):
        return float(np.sqrt(np.mean((a - b) ** 2)))
    return (100 * (image.mean() / reference.mean() - 1),
            rmse(image, reference) / rmse(other, reference))


def cases(args):
    """(mesher, value) pairs in the order measured."""
    yield from (("marching_cubes", r) for r in args.resolutions)
    yield from (("dual_contouring", r) for r in args.resolutions)
    yield from (("unsplit", r) for r in sorted(args.resolutions)[:2])
    for e in args.max_errors:
        yield from (("uniform", e), ("adaptive", e))


def measure_scene(label, scene_path, args, work):
    """The rows of one scene: the sdf shape's, then one per mesher case."""
    import mitsuba as mi
    from mi_sdf.apps.bake import bake
    from mi_sdf.plugins.scene.plan import sdf_shapes
    view = dict(resx=args.size, resy=args.size, spp=args.spp)
    scene = mi.load_file(scene_path, **view)
    shapes = {s.id(): s for s in sdf_shapes(scene)}
    render(scene, 0)  # (compiles)
    (reference, sdf_s), (other, _) = (render(scene, seed) for seed in SDF_SEEDS)
    rows = [dict(scene=label, mesher="sdf (sdf_path)", value="", triangles="", mesh_s="",
                 peak_mb="", max_err="", p99_err="", mean_pct=image_error(other, reference,
                                                                          other)[0],
                 rmse_noise=1.0, render_s=sdf_s, ratio=1.0)]
    # A plain-Mitsuba template of the scene: its ply paths are filled per run.
    template = os.path.join(work, f"{label}.xml")
    bake(scene_path, shapes, template, "mesh", 8)
    for mesher, value in cases(args):
        parts = mesh_in_child(scene_path, mesher, value, os.path.join(work, f"{label}_files"))
        mesh_scene = mi.load_file(template, **view)
        render(mesh_scene, 0)  # (compiles)
        image, seconds = render(mesh_scene, MESH_SEED)
        beside = render(scene, SDF_SEEDS[0])[1]
        mean_pct, rmse_noise = image_error(image, reference, other)
        rows.append(dict(scene=label, mesher=mesher, value=value,
                         triangles=sum(x["triangles"] for x in parts),
                         mesh_s=sum(x["seconds"] for x in parts),
                         peak_mb=max(x["peak_mb"] for x in parts),
                         max_err=max(x["max_err"] for x in parts),
                         p99_err=max(x["p99_err"] for x in parts),
                         mean_pct=mean_pct, rmse_noise=rmse_noise,
                         render_s=seconds, ratio=seconds / beside))
        r = rows[-1]
        print(f"{label} {mesher} {value}: {r['triangles']} triangles, mesh {r['mesh_s']:.2f} s, "
              f"error max {r['max_err']:.1e} p99 {r['p99_err']:.1e} of the size; image mean "
              f"{mean_pct:+.3f} %, RMSE {rmse_noise:.2f}x the sdf's noise; path "
              f"{seconds:.2f} s ({r['ratio']:.2f}x sdf_path)", flush=True)
        del mesh_scene
    return rows


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--resolutions", type=int, nargs="+", default=[24, 32, 64, 128])
    p.add_argument("--max-errors", type=float, nargs="+", default=[1e-3, 2e-4])
    p.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    p.add_argument("--size", type=int, default=192)
    p.add_argument("--spp", type=int, default=64)
    p.add_argument("--csv", default=os.path.join(HERE, "results", "mesh_vs_sdf.csv"))
    p.add_argument("--plot", default=os.path.join(HERE, "results", "mesh_vs_sdf.png"))
    args = p.parse_args()

    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mi_sdf  # noqa: F401  (the sdf plugins)
    work = tempfile.mkdtemp(prefix="mesh_vs_sdf-")
    rows = [row for label in args.scenes
            for row in measure_scene(label, SCENES[label], args, work)]
    os.makedirs(os.path.dirname(args.csv), exist_ok=True)
    with open(args.csv, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {args.csv}")
    plot(rows, args.plot)
    print(f"wrote {args.plot}")


def plot(rows, path):
    """Geometric error (left) and the image's RMSE over the sdf's noise
    (right) against triangles, per scene and mesher."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    scenes = sorted({r["scene"] for r in rows}, key=list(SCENES).index)
    fig, axes = plt.subplots(2, len(scenes), figsize=(4.5 * len(scenes), 6.4), dpi=90,
                             squeeze=False)
    for col, scene in enumerate(scenes):
        for mesher, style in zip(("marching_cubes", "dual_contouring", "unsplit", "uniform",
                                  "adaptive"), ("s--", "o-", "x:", "v:", "D-")):
            mine = [r for r in rows if r["scene"] == scene and r["mesher"] == mesher]
            if not mine:
                continue
            label = mesher.replace("_", " ")
            axes[0][col].loglog([r["triangles"] for r in mine], [r["max_err"] for r in mine],
                                style, label=label)
            axes[1][col].semilogx([r["triangles"] for r in mine],
                                  [r["rmse_noise"] for r in mine], style, label=label)
        axes[1][col].axhline(1.0, color="k", lw=0.8, ls=":", label="sdf shape (its noise)")
        axes[0][col].set_title(scene, fontsize=9)
        axes[1][col].set_xlabel("triangles")
        for ax in axes[:, col]:
            ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("max |f| / part size")
    axes[1][0].set_ylabel("image RMSE / sdf noise")
    axes[1][0].legend(fontsize=7)
    fig.tight_layout()
    from mi_sdf.apps.output import atomic_path
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


if __name__ == "__main__":
    main()
