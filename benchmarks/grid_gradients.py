"""``sdf_prb``'s derivatives with respect to a grid leaf's samples against
finite differences of renders: a sphere's samples (GRID^3), offset all
together or in one region at its rim (seen from afar: the scene of
tests/test_differentiable.py), or all together close up, black before a white sky
(silhouettes alone) or lit by the sun; each estimate averaged over seeds,
with its standard error.

    .venv/bin/python benchmarks/grid_gradients.py [--grid N ...] [--normals analytic]
    .venv/bin/python benchmarks/grid_gradients.py --ball [--light ...] [--view ...]
    .venv/bin/python benchmarks/grid_gradients.py --box [--lipschitz-one]

``--normals``: the leaf's normals ("smooth", the default, or "analytic").
``--light``: the cases of these lights ("silhouettes" and "shaded", the
default; "front-lit": the sun behind the far camera, no terminator in
sight); ``--view``: of these views ("far" and "close").
``--facing-viewer off``: smooth shading normals are not bent towards the
viewer (``plugins/shape/sdf_shape.py: face_the_viewer``; to see what the
bend does to the derivatives). ``--field-slope off``: their hits are
re-attached with the reported gradient along the ray, not the field's
own slope (``SDFShape._slope_along``).

``--ball``: the analytic ball the samples are taken from (radius 0.42),
its radius moved as an offset of every sample moves the grid's surface,
under ``--light`` and ``--view`` (what the integrator gives a primitive).

``--box``: a box's samples instead (half side 0.22 of the cube), every
sample offset, black before a white sky, seen as the box of
tests/test_differentiable.py is; ``--lipschitz-one`` sets the leaf's
Lipschitz bound to 1 (not a valid bound inside the solid: to see how the
silhouette band depends on it).
"""

import argparse
import os
import sys

import drjit as dr
import mitsuba as mi
import numpy as np

mi.set_variant("llvm_ad_rgb")

import mi_sdf  # noqa: E402
from mi_sdf.core.grid import Grid  # noqa: E402
from mi_sdf.plugins.shape import sdf_shape  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
import test_differentiable as td  # noqa: E402  (the test's scene and loss)
import test_grid_leaf as tg  # noqa: E402  (the estimates and the region)

VIEWS = {"far": (0.5, 1.0, 4), "close": (0, 0.3, 1.1)}
#: "front-lit": the sun shining along the far camera's view (no terminator in sight).
LIGHTS = {"silhouettes": dict(sun=False, sky=1.0, reflectance=0.0), "shaded": {},
          "front-lit": dict(extra={"sun": {"type": "directional", "direction": [-0.5, -1, -4],
                                           "irradiance": {"type": "rgb", "value": 3.0}}})}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", type=int, nargs="+", default=[16, 32],
                        help="samples per side (16 32)")
    parser.add_argument("--normals", choices=("smooth", "analytic"), default="smooth",
                        help="the grid leaf's normals (smooth)")
    parser.add_argument("--light", choices=tuple(LIGHTS), nargs="+",
                        default=["silhouettes", "shaded"], help="the lights (silhouettes shaded)")
    parser.add_argument("--view", choices=tuple(VIEWS), nargs="+", default=list(VIEWS),
                        help="the views (far close)")
    parser.add_argument("--facing-viewer", choices=("on", "off"), default="on",
                        help="bend smooth shading normals towards the viewer (on)")
    parser.add_argument("--field-slope", choices=("on", "off"), default="on",
                        help="re-attach smooth-normal hits with the field's slope (on)")
    parser.add_argument("--ball", action="store_true", help="the analytic ball (see above)")
    parser.add_argument("--box", action="store_true", help="a box's samples (see above)")
    parser.add_argument("--lipschitz-one", action="store_true",
                        help="with --box: the leaf's Lipschitz bound set to 1")
    args = parser.parse_args()
    if args.box:
        return box_case(args.grid[0], args.lipschitz_one)
    if args.ball:
        return ball_case(args.light, args.view)
    if args.facing_viewer == "off":
        sdf_shape.face_the_viewer = lambda n, wi: n
    if args.field_slope == "off":
        sdf_shape.SDFShape._slope_along = \
            lambda shape, frame, q, d: dr.dot(dr.detach(frame.local.grad(q)), d)
    print(f"normals: {args.normals}, facing the viewer: {args.facing_viewer}, "
          f"field slope: {args.field_slope}")
    print(f"{'grid':>4} {'view':>5} {'light':>11} {'offset':>12} {'FD':>9} {'±':>7} "
          f"{'AD':>9} {'±':>7} {'AD/FD':>6} {'|AD-FD|/σ':>9}")
    for n in args.grid:
        base = tg.sphere_values(n, 0.3)
        scale = n / 16  # (the region of tests/test_grid_leaf.py, at this resolution)
        region = tuple(slice(int(s.start * scale), int(s.stop * scale)) for s in tg.REGION)
        # (The region lies on the rim the far camera sees; close up it is out of sight.)
        for view, light, offset in [(v, li, o) for v in args.view for li in args.light
                                    for o in ("every sample", "one region")
                                    if v == "far" or o == "every sample"]:
            mask = np.zeros_like(base)
            mask[region if offset == "one region" else ...] = 1.0
            node = mi_sdf.grid(values=base, normals=args.normals,
                               to_world=tg.T().translate([-0.7] * 3).scale(1.4))
            sc = td.scene(node, origin=VIEWS[view], **LIGHTS[light])
            start, step = mi.TensorXf(base), mi.TensorXf(mask)
            fd, fd_e, ad, ad_e = tg._gradient_estimates(sc, lambda x: start + step * x)
            sigma = np.hypot(fd_e, ad_e)
            print(f"{n:>4} {view:>5} {light:>11} {offset:>12} {fd:>9.4f} {fd_e:>7.4f} "
                  f"{ad:>9.4f} {ad_e:>7.4f} {ad / fd:>6.2f} {abs(ad - fd) / sigma:>9.1f}",
                  flush=True)


def ball_case(lights, views):
    # (The samples' ball: radius 0.3 of the cube, placed at 1.4 times its size;
    # an offset x of every sample moves its surface in by 1.4 x.)
    for view, light in [(v, li) for v in views for li in lights]:
        sc = td.scene(mi_sdf.sphere(0.42), origin=VIEWS[view], **LIGHTS[light])
        fd, fd_e, ad, ad_e = tg._gradient_estimates(sc, lambda x: 0.42 - 1.4 * x,
                                                    key="obj.root.radius")
        print(f"ball, {view}, {light}: FD {fd:.4f} ± {fd_e:.4f}, AD {ad:.4f} ± {ad_e:.4f}, "
              f"AD/FD {ad / fd:.2f}", flush=True)


def box_case(n, lipschitz_one):
    x, y, z = tg.lattice(n)
    d = np.abs(np.stack([x, y, z]) - 0.5) - 0.22
    box = (np.linalg.norm(np.maximum(d, 0), axis=0) + np.minimum(d.max(axis=0), 0))
    box = box.astype(np.float32)
    if lipschitz_one:
        Grid._properties = lambda self: (False, 1.0)
    node = mi_sdf.grid(values=box, to_world=tg.T().translate([-0.7] * 3).scale(1.4))
    sc = td.scene(node, origin=(2.2, 1.8, 3.0), **LIGHTS["silhouettes"])
    start = mi.TensorXf(box)
    fd, fd_e, ad, ad_e = tg._gradient_estimates(sc, lambda x: start + x)
    print(f"box {n}^3, L = {node.children[0].lipschitz:.3f}: FD {fd:.4f} ± {fd_e:.4f}, "
          f"AD {ad:.4f} ± {ad_e:.4f}, AD/FD {ad / fd:.2f}")


if __name__ == "__main__":
    main()
