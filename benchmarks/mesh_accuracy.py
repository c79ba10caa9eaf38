"""Dual contouring's error against its accuracy targets at every resolution
from the coarsest allowed: |f| at vertices (max) and at face centres (max,
p99.9) in cells, the volume's error where the exact volume is known, and
whether the mesh is closed and consistently oriented.

    .venv/bin/python benchmarks/mesh_accuracy.py [--resolutions 4 8 12 16 24 32 48 64]

Targets: vertices <= 0.05 cells; face centres <= 0.2 cells (max) and
<= 0.05 cells (p99.9); volume within 0.5 %. A miss is marked with '!'.
"""

import argparse
import math
import os
import sys

import mitsuba as mi
import numpy as np

mi.set_variant("llvm_ad_rgb")

import mi_sdf  # noqa: E402
from mi_sdf.core import meshing  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import csg_part  # noqa: E402

#: name: (part, its exact volume or None).
PARTS = {
    "box, rotated": (lambda: mi_sdf.box(half_extents=(1.0, 0.6, 0.4)).rotate((1, 2, 3), 37), 1.92),
    "cube, rotated 45° about (1,1,0)": (lambda: mi_sdf.box().rotate((1, 1, 0), 45), 8.0),
    "cube, rotated 37° about (1,2,3)": (lambda: mi_sdf.box().rotate((1, 2, 3), 37), 8.0),
    "box with a spherical corner cut": (
        lambda: mi_sdf.box() - mi_sdf.sphere(radius=1.0, center=(1, 1, 1)), 8 - math.pi / 6),
    "default part": (csg_part, None),
    "default part, rotated": (lambda: csg_part().rotate((1, 2, 3), 37), None),
    "smooth blend (sphere, torus)": (lambda: mi_sdf.smooth_union(
        mi_sdf.sphere(radius=0.6), mi_sdf.torus().translate((0.5, 0, 0)), k=0.2), None),
}


def closed_and_oriented(triangles):
    """Every edge in exactly two triangles, run through in opposite directions."""
    directed = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    _, undirected = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    _, once = np.unique(directed, axis=0, return_counts=True)
    return bool(np.all(undirected == 2) and np.all(once == 1))


def signed_volume(vertices, triangles):
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    return np.einsum("ni,ni->n", a, np.cross(b, c)).sum() / 6


def mark(value, limit, text):
    return text + (" !" if value > limit else "")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--resolutions", type=int, nargs="+", default=[4, 8, 12, 16, 24, 32, 48, 64])
    args = p.parse_args()
    print("| part | cells | triangles | vertices max | faces max | faces p99.9 | volume | closed |")
    print("|---|---:|---:|---:|---:|---:|---:|---|")
    for name, (make, volume) in PARTS.items():
        node = make()
        for resolution in args.resolutions:
            vertices, triangles, _ = meshing.contour(node, resolution=resolution)
            h = meshing.Grid(node.bbox(), resolution).h
            at_vertices = np.abs(meshing.evaluate(node, vertices)).max() / h
            at_faces = meshing.face_error(node, vertices, triangles) / h
            p999 = float(np.quantile(at_faces, 0.999))
            if volume is None:
                vol = "–"
            else:
                error = signed_volume(vertices, triangles) / volume - 1
                vol = mark(abs(error), 0.005, f"{100 * error:+.3f} %")
            print(f"| {name} | {resolution} | {len(triangles):,} | "
                  f"{mark(at_vertices, 0.05, f'{at_vertices:.3f}')} | "
                  f"{mark(at_faces.max(), 0.2, f'{at_faces.max():.3f}')} | "
                  f"{mark(p999, 0.05, f'{p999:.3f}')} | {vol} | "
                  f"{'yes' if closed_and_oriented(triangles) else 'NO'} |", flush=True)


if __name__ == "__main__":
    main()
