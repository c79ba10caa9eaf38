"""Reconstructing a shape as a signed distance grid from images, with a CSG
constraint kept exact.

The target is a dome: a ball and a short post blended by a smooth union,
cut flat at y = BASE by a half-space. It is rendered from VIEWS cameras.
The model is a grid leaf (``mi_sdf.grid``: GRID^3 samples over the cube
[-0.8, 0.8]^3) intersected with the same half-space::

    model = grid(values).named("shape").transform(cube) & plane((0, -1, 0), -BASE)

and starts as the samples of a ball. ``mi.ad.Adam`` optimises the samples
(the ``mi.traverse`` tensor ``part.shape.values``) with ``sdf_prb``'s
gradients of an L2 image loss summed over the views, plus a roughness
term (the samples' squared Laplacian) where the images say little. Whatever the samples
become, the base stays exactly flat at y = BASE: the half-space, not the
grid, makes it. Printed per iteration: the loss and the intersection over
union of the model's and the target's solids (on a 32^3 lattice).

    .venv/bin/python examples/grid_reconstruction.py            # writes out/grid_reconstruction.png
    .venv/bin/python examples/grid_reconstruction.py --quick    # 3 small iterations, the plot too
"""

import argparse
import os
import time

import drjit as dr
import mitsuba as mi
import numpy as np

mi.set_variant("llvm_ad_rgb")

import mi_sdf  # noqa: E402  (after the variant: registers the sdf plugins)

HERE = os.path.dirname(os.path.abspath(__file__))
PLOT = os.path.normpath(os.path.join(HERE, "..", "out", "grid_reconstruction.png"))
#: The flat base's height, the grid's samples per side, its cube's half side.
BASE, GRID, HALF = -0.35, 24, 0.8
#: Camera positions (all looking at the origin).
VIEWS = ([2.6, 1.2, 1.6], [-1.8, 0.9, 2.4], [0.3, 2.8, -1.7])
KEY = "part.shape.values"
#: Weight of the samples' roughness (their squared Laplacian) in the loss.
SMOOTH = 20.0


def base_cut():
    """The half-space y >= BASE: the constraint both shapes share."""
    return mi_sdf.plane(normal=(0, -1, 0), offset=-BASE)


def target_shape():
    dome = mi_sdf.smooth_union(mi_sdf.sphere(0.5, center=(0.0, 0.05, 0.0)),
                               mi_sdf.capped_cylinder(0.22, 0.3, center=(0.25, 0.35, 0.0)),
                               k=0.15)
    return dome & base_cut()


def cube():
    """The map from the grid's unit cube onto [-HALF, HALF]^3."""
    return mi.ScalarTransform4f().translate([-HALF] * 3).scale(2 * HALF)


def ball_samples(radius=0.45):
    """A ball's distance on the grid's lattice, in its unit-cube units."""
    axis = np.linspace(-HALF, HALF, GRID)
    z, y, x = np.meshgrid(axis, axis, axis, indexing="ij")
    return ((np.sqrt(x * x + y * y + z * z) - radius) / (2 * HALF)).astype(np.float32)


def model_shape(values):
    return mi_sdf.grid(values=values).named("shape").transform(cube()) & base_cut()


def scene_dict(node, res, spp):
    sensors = {f"view{i}": {
        "type": "perspective", "fov": 35,
        "to_world": mi.ScalarTransform4f().look_at(origin=origin, target=[0, 0, 0],
                                                   up=[0, 1, 0]),
        "film": {"type": "hdrfilm", "width": res, "height": res,
                 "rfilter": {"type": "box"}, "pixel_format": "rgb"},
        "sampler": {"type": "independent", "sample_count": spp}}
        for i, origin in enumerate(VIEWS)}
    return {"type": "scene", "integrator": {"type": "sdf_prb", "max_depth": 2}, **sensors,
            "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 0.4}},
            "sun": {"type": "directional", "direction": [-0.4, -1.0, -0.6],
                    "irradiance": {"type": "rgb", "value": 2.5}},
            "part": {**node.to_dict(), "bsdf": {"type": "diffuse", "reflectance": {
                "type": "rgb", "value": [0.7, 0.5, 0.3]}}}}


def roughness(v):
    """The mean squared Laplacian of the samples (their second differences):
    a regulariser that keeps the grid smooth where the images say little."""
    inner = v[1:-1, 1:-1, 1:-1]
    laplacian = (v[2:, 1:-1, 1:-1] + v[:-2, 1:-1, 1:-1] + v[1:-1, 2:, 1:-1]
                 + v[1:-1, :-2, 1:-1] + v[1:-1, 1:-1, 2:] + v[1:-1, 1:-1, :-2] - 6.0 * inner)
    return dr.mean(dr.square(laplacian), axis=None)


def occupancy_iou(a, b, n=32):
    """Intersection over union of the solids of two nodes on an n^3 lattice."""
    axis = np.linspace(-HALF, HALF, n, dtype=np.float32)
    z, y, x = (v.ravel() for v in np.meshgrid(axis, axis, axis, indexing="ij"))
    p = mi.Point3f(x, y, z)
    inside_a, inside_b = (np.array(node.eval(p)) <= 0 for node in (a, b))
    return float((inside_a & inside_b).sum() / max((inside_a | inside_b).sum(), 1))


def plot(losses, ious, target, final, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 4, figsize=(11, 2.8), dpi=90)
    axes[0].semilogy(losses, color="k", lw=1)
    axes[0].set_title("image loss (L2, log)", fontsize=10)
    axes[1].plot(ious, color="k", lw=1)
    axes[1].set_title("IoU with the target", fontsize=10)
    for ax in axes[:2]:
        ax.set_xlabel("iteration")
    for ax, img, title in ((axes[2], target, "target (view 0)"),
                           (axes[3], final, "reconstruction")):
        ax.imshow(np.clip(np.array(img) ** (1 / 2.2), 0, 1))
        ax.set_title(title, fontsize=10)
        ax.axis("off")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 iterations at 16x16, 2 spp")
    ap.add_argument("--iterations", type=int, default=None, help="default: 60 (3 with --quick)")
    ap.add_argument("--res", type=int, default=None, help="image side (48; 16 with --quick)")
    ap.add_argument("--spp", type=int, default=None, help="samples per pixel (8; 2 with --quick)")
    ap.add_argument("--lr", type=float, default=0.004, help="Adam learning rate (0.004)")
    ap.add_argument("--smooth", type=float, default=SMOOTH,
                    help=f"weight of the roughness term ({SMOOTH})")
    ap.add_argument("--plot", default=PLOT, help=f"the plot (default {os.path.relpath(PLOT)})")
    args = ap.parse_args(argv)
    iterations = args.iterations or (3 if args.quick else 60)
    res = args.res or (16 if args.quick else 48)
    spp = args.spp or (2 if args.quick else 8)
    start = time.perf_counter()

    target_scene = mi.load_dict(scene_dict(target_shape(), res, spp))
    targets = [mi.render(target_scene, sensor=i, spp=128, seed=7) for i in range(len(VIEWS))]
    model = model_shape(ball_samples())
    scene = mi.load_dict(scene_dict(model, res, spp))
    params = mi.traverse(scene)
    opt = mi.ad.Adam(lr=args.lr)
    opt[KEY] = params[KEY]
    params.update(opt)
    shape = next(s for s in scene.shapes() if s.id() == "part")

    losses, ious = [], [occupancy_iou(shape.root, target_shape())]
    for it in range(iterations):
        total = 0.0
        for i, target in enumerate(targets):  # (one backward pass per view)
            img = mi.render(scene, params, sensor=i, spp=spp, seed=it * len(VIEWS) + i)
            loss = dr.mean(dr.square(img - target), axis=None)
            dr.backward(loss)
            total += float(loss.array[0])
        dr.backward(args.smooth * roughness(opt[KEY]))
        opt.step()
        params.update(opt)
        losses.append(total)
        ious.append(occupancy_iou(shape.root, target_shape()))
        print(f"it {it:3d}  loss {total:.3e}  IoU {ious[-1]:.3f}", flush=True)
    with dr.suspend_grad():
        final = mi.render(scene, sensor=0, spp=128, seed=7)
    base = float(np.array(shape.root.eval(mi.Point3f(0.0, BASE - 0.01, 0.0)))[0])
    print(f"\n{iterations} iterations in {time.perf_counter() - start:.1f} s "
          f"({len(VIEWS)} views, {res}x{res}, {spp} spp); IoU {ious[0]:.3f} -> {ious[-1]:.3f}; "
          f"just below the base the field is {base:.4f} (the half-space's 0.01)")
    plot(losses, ious, targets[0], final, args.plot)
    print(f"wrote {os.path.relpath(args.plot)}")
    return ious


if __name__ == "__main__":
    main()
