"""Inverse rendering of a CSG part with the differentiable ``sdf_prb`` integrator.

The part is a sphere bored through along x (the bore's rim blended by a
smooth difference), with a smaller sphere blended on top by a smooth union,
placed by the shape's ``to_world``, a translation by t::

    part = smooth_union(smooth_difference(sphere(0.55), cylinder(hole).named("bore")),
                        sphere(radius).named("top"), k).named("blend")

A target image is rendered with known parameters. The optimisation then
starts with the top sphere's radius, the hole radius and the blend k 33 %
off and the translation 0.14 (a quarter of the body radius) away, and
recovers them from the image alone with ``mi.ad.Adam`` on
``mi.traverse(scene)`` keys: an L2 image loss, gradients from
``mi.render(scene, params, ...)`` and ``dr.backward`` (silhouette and
shadow terms included). After each step the values are projected into
their valid range (radii and k positive) before ``params.update()``, which
would reject an invalid value.

Every blend is smooth on purpose: ``sdf_prb`` has boundary terms for
silhouettes and shadows, none for the creases of hard set operations
(where the surface seen jumps from one primitive to another and the
shading with it), so the gradient of a hard hole's radius misses its
largest term.

    .venv/bin/python examples/inverse_csg.py            # full run, writes out/inverse_csg.png
    .venv/bin/python examples/inverse_csg.py --quick    # a few iterations (a smoke test), no plot
    .venv/bin/python examples/inverse_csg.py --plot docs/img/inverse_csg.png   # the README's figure

Prints the loss and parameter errors per iteration, then the iterations,
the wall time and the final errors.
"""

import argparse
import math
import os
import time

import drjit as dr
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")

import mi_sdf  # noqa: E402  (after the variant: registers the sdf plugins)

HERE = os.path.dirname(os.path.abspath(__file__))
#: The plot's default place: out/ of the checkout, as ``./run.sh render``'s
#: (docs/img holds the README's figure, written only when asked by --plot).
PLOT = os.path.normpath(os.path.join(HERE, "..", "out", "inverse_csg.png"))

# mi.traverse keys of the part's parameters: its nodes' ids (the tree
# below) and the shape's placement.
RADIUS, HOLE, K, TO_WORLD = ("part.top.radius", "part.bore.radius", "part.blend.k",
                             "part.to_world")
BODY = 0.55  # radius of the body: the unit of the translation error
TRUE = {"radius": 0.30, "hole": 0.22, "k": 0.15, "translation": (0.10, -0.10, 0.05)}
START = {"radius": 0.40, "hole": 0.15, "k": 0.10, "translation": (0.02, -0.02, 0.13)}
#: Valid ranges the values are projected into after each step.
LIMITS = {"radius": (0.05, 0.6), "hole": (0.02, 0.45), "k": (1e-3, 0.4)}
NAMES = ("radius", "hole", "k", "translation")
#: The learning rate decays (cosine) to this fraction of the initial one.
FINAL_LR = 0.02


def part(radius, hole, k):
    """A sphere bored through along x (the bore's rim blended, k = 0.08),
    with a sphere on top blended in by k; its nodes named by the keys above."""
    body = mi_sdf.sphere(radius=BODY)
    bore = mi_sdf.infinite_cylinder(radius=hole).named("bore").rotate((0, 0, 1), 90)
    top = mi_sdf.sphere(radius=radius, center=(0.0, 0.6, 0.0)).named("top")
    bored = mi_sdf.smooth_difference(body, bore, k=0.08)
    return mi_sdf.smooth_union(bored, top, k=k).named("blend")


def scene_dict(node, translation, res, spp):
    return {
        "type": "scene",
        "integrator": {"type": "sdf_prb", "max_depth": 2},
        "sensor": {
            "type": "perspective", "fov": 32,
            "to_world": mi.ScalarTransform4f().look_at(origin=[3.0, 1.3, 1.9],
                                                       target=[0.05, 0.1, 0.0],
                                                       up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": res, "height": res,
                     "rfilter": {"type": "box"}, "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": spp},
        },
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 0.35}},
        "sun": {"type": "directional", "direction": [-0.4, -1.0, -0.6],
                "irradiance": {"type": "rgb", "value": 2.5}},
        "part": {**node.to_dict(to_world=mi.ScalarTransform4f().translate(list(translation))),
                 "bsdf": {"type": "diffuse",
                          "reflectance": {"type": "rgb", "value": [0.75, 0.45, 0.2]}}},
    }


def values(opt):
    """The current parameter values, as Python numbers."""
    out = {name: float(dr.detach(opt[key])[0])
           for name, key in (("radius", RADIUS), ("hole", HOLE), ("k", K))}
    out["translation"] = tuple(float(x[0]) for x in dr.detach(opt["translation"]))
    return out


def errors(opt):
    """Relative error of each parameter; for the translation, its distance
    from the true one in units of the body radius."""
    v = values(opt)
    err = {name: abs(v[name] / TRUE[name] - 1) for name in ("radius", "hole", "k")}
    err["translation"] = math.dist(v["translation"], TRUE["translation"]) / BODY
    return err


def project(opt):
    """Keep every value in its valid range (params.update() would raise)."""
    for name, key in (("radius", RADIUS), ("hole", HOLE), ("k", K)):
        lo, hi = LIMITS[name]
        opt[key] = dr.clip(opt[key], lo, hi)


def image_loss(img, target):
    return dr.mean(dr.square(img - target), axis=None)


def plot(losses, errs, floor, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(8, 3), dpi=90)
    ax0.semilogy(range(len(losses)), losses, color="k", lw=1, label="loss")
    ax0.axhline(floor, color="0.5", ls="--", lw=1, label="at the true parameters")
    ax0.set_xlabel("iteration")
    ax0.set_title("image loss (L2, log scale)", fontsize=10)
    ax0.legend(fontsize=8, frameon=False)
    for name in NAMES:
        label = "translation (/ body radius)" if name == "translation" else name
        ax1.semilogy(range(len(errs)), [max(100 * e[name], 1e-3) for e in errs], lw=1,
                     label=label)
    ax1.set_xlabel("iteration")
    ax1.set_title("parameter error (%)", fontsize=10)
    ax1.legend(fontsize=7, frameon=False, loc="lower left", ncol=2)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="6 iterations, no plot (a smoke test)")
    ap.add_argument("--iterations", type=int, default=None, help="default: 100 (6 with --quick)")
    ap.add_argument("--res", type=int, default=64, help="image width and height (64)")
    ap.add_argument("--spp", type=int, default=8, help="samples per pixel per iteration (8)")
    ap.add_argument("--lr", type=float, default=0.02,
                    help="Adam learning rate (0.02), decayed to a fiftieth of it (cosine)")
    ap.add_argument("--plot", default=None,
                    help=f"convergence plot (default: {os.path.relpath(PLOT)}, none with --quick)")
    args = ap.parse_args(argv)
    iterations = args.iterations or (6 if args.quick else 100)
    plot_path = args.plot or (None if args.quick else PLOT)

    start_time = time.perf_counter()
    true = {name: TRUE[name] for name in ("radius", "hole", "k")}
    scene = mi.load_dict(scene_dict(part(**true), TRUE["translation"], args.res, args.spp))
    target = mi.render(scene, spp=512, seed=12345)
    # The loss's noise floor: an image at the true parameters, spp as below.
    floor = float(image_loss(mi.render(scene, spp=args.spp, seed=999), target).array[0])

    params = mi.traverse(scene)
    opt = mi.ad.Adam(lr=args.lr)
    opt[RADIUS] = mi.Float(START["radius"])
    opt[HOLE] = mi.Float(START["hole"])
    opt[K] = mi.Float(START["k"])
    opt["translation"] = mi.Vector3f(*START["translation"])

    def apply():
        # (The transform is rebuilt from the optimised vector every step, so
        # that its gradient reaches the vector.)
        params.update(opt)
        params[TO_WORLD] = mi.Transform4f().translate(opt["translation"])
        params.update()

    apply()
    losses, errs = [], [errors(opt)]
    for it in range(iterations):
        decay = 0.5 * (1 + math.cos(math.pi * it / max(iterations - 1, 1)))  # 1 -> 0
        opt.set_learning_rate(args.lr * (FINAL_LR + (1 - FINAL_LR) * decay))
        img = mi.render(scene, params, spp=args.spp, seed=it)
        loss = image_loss(img, target)
        dr.backward(loss)
        opt.step()
        project(opt)
        apply()
        losses.append(float(loss.array[0]))
        errs.append(errors(opt))
        e = errs[it]  # the errors of the parameters this image was rendered with
        print(f"it {it:3d}  loss {losses[-1]:.3e}  error: radius {100 * e['radius']:5.1f}%  "
              f"hole {100 * e['hole']:5.1f}%  k {100 * e['k']:5.1f}%  "
              f"translation {100 * e['translation']:5.1f}%", flush=True)
    wall = time.perf_counter() - start_time

    final, v = errs[-1], values(opt)
    print(f"\n{iterations} iterations in {wall:.1f} s wall time "
          f"({args.res}x{args.res}, {args.spp} spp, max_depth 2; loss at the true "
          f"parameters {floor:.3e})")
    print("final errors: " + ", ".join(f"{n} {100 * final[n]:.2f}%" for n in NAMES) +
          " (translation: distance / body radius)")
    print(f"recovered: radius {v['radius']:.4f} (true {TRUE['radius']}), "
          f"hole {v['hole']:.4f} ({TRUE['hole']}), k {v['k']:.4f} ({TRUE['k']}), "
          f"translation ({', '.join(f'{x:.4f}' for x in v['translation'])}) "
          f"({', '.join(str(x) for x in TRUE['translation'])})")
    if plot_path:
        plot(losses, errs, floor, plot_path)
        print(f"wrote {os.path.relpath(plot_path)}")
    return final


if __name__ == "__main__":
    main()
