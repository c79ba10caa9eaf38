"""The ``mi-sdf`` command.

    mi-sdf render SCENE.xml -o OUT.exr [--spp N] [--seed S] [--variant V] [--resolution WxH]
                  [--method M] [--explain]
    mi-sdf aov    SCENE.xml -o HEAT.png [--spp N] [--variant V] [--resolution WxH] [--method M]

``--variant auto`` (the default) picks the cheapest variant that represents
the scene faithfully and says why; ``--explain`` prints what the render will
simulate and what it leaves out.

Scenes may declare ``<default name="resx" .../>`` and ``resy`` for their
film size; ``--resolution`` overrides them.
"""

import argparse
import math
import os
import sys
import time

import numpy as np

from .tracing import METHODS

DEFAULT_VARIANT = "auto"
DEFAULT_RGB = "llvm_ad_rgb"
#: Samples per pass: each pass is one kernel launch, and the progress line
#: advances once per pass.
PASS_SPP = 16


class CLIError(Exception):
    pass


def _resolution(text):
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--resolution must look like 256x256, got {text!r}")
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"--resolution must be positive, got {text!r}")
    return w, h


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}")
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def load_scene(path, variant, resolution, quiet=False, method=None):
    import mitsuba as mi
    import mi_sdf  # noqa: F401  (registers the plugins for the variant)
    if not os.path.isfile(path):
        raise CLIError(f"scene file not found: {path}")
    if variant == "auto":
        from .variant import choose_variant
        try:
            variant, reason = choose_variant(path)
        except ValueError as e:
            raise CLIError(str(e)) from None
        if not quiet:
            print(f"variant: {variant} ({reason})")
    if variant not in mi.variants():
        raise CLIError(f"unknown variant {variant!r}; available: {', '.join(mi.variants())}")
    mi.set_variant(variant)
    params = {}
    if resolution:
        params = {"resx": resolution[0], "resy": resolution[1]}
    try:
        scene = mi.load_file(path, **params)
    except Exception as e:  # Mitsuba raises RuntimeError with the parser's message
        raise CLIError(f"could not load {path}: {e}") from None
    if resolution:
        size = tuple(scene.sensors()[0].film().size())
        if size != tuple(resolution):
            raise CLIError(f"{path} does not take its film size from $resx/$resy "
                           f"(declare <default name=\"resx\" .../>), so --resolution cannot apply")
    if method:
        from mi_sdf.plugins.plan import sdf_shapes
        for shape in sdf_shapes(scene):
            shape.set_method(method, "set on the command line")
    return scene


def check_integrator(scene, integrator=None):
    """Refuse to render SDF shapes with an integrator that cannot see them."""
    from mi_sdf.plugins import resolve, sdf_aov, sdf_path
    integrator = integrator or scene.integrator()
    if resolve.sdf_shapes(scene) and not isinstance(
            integrator, (sdf_path.SDFPathIntegrator, sdf_aov.SDFAOVIntegrator)):
        raise CLIError(
            f"the scene holds 'sdf' shapes, but its integrator ({integrator.class_name()}) "
            f"cannot see them; use <integrator type=\"sdf_path\"> (or sdf_aov)")


def render_passes(scene, spp, seed, integrator=None, progress=True):
    """Render ``spp`` samples in passes of at most PASS_SPP, averaging them."""
    import mitsuba as mi
    n = math.ceil(spp / PASS_SPP)
    total, start = None, time.time()
    done = 0
    for k in range(n):
        spp_k = min(PASS_SPP, spp - done)
        img = np.array(mi.render(scene, integrator=integrator, spp=spp_k,
                                 seed=seed * 65536 + k))
        total = img * spp_k if total is None else total + img * spp_k
        done += spp_k
        if progress:
            sys.stderr.write(f"\rrendering: pass {k + 1}/{n}, {done}/{spp} spp, "
                             f"{time.time() - start:.1f} s")
            sys.stderr.flush()
    if progress:
        sys.stderr.write("\n")
    return total / spp


def _spp(scene, args):
    return args.spp or scene.sensors()[0].sampler().sample_count()


def cmd_render(args):
    from . import output
    if not args.output.lower().endswith(".exr"):
        raise CLIError(f"-o must name an .exr file, got {args.output!r}")
    scene = load_scene(args.scene, args.variant, args.resolution, args.quiet, args.method)
    check_integrator(scene)
    if args.explain:
        explain(scene)
    image = render_passes(scene, _spp(scene, args), args.seed, progress=not args.quiet)
    if not np.all(np.isfinite(image)):
        raise CLIError("the render produced non-finite pixels; nothing was written")
    png = os.path.splitext(args.output)[0] + ".png"
    output.write_exr(image, args.output)
    output.write_png(image, png)
    print(f"wrote {args.output} and {png}")


def explain(scene):
    from mi_sdf.plugins.plan import ScenePlan
    integrator = scene.integrator()
    plan = ScenePlan(scene, getattr(integrator, "max_depth", None))
    print(f"integrator: {type(integrator).__name__} ({integrator.to_string().split(chr(91))[0]})")
    for line in plan.explain():
        print(f"  {line}")


def cmd_aov(args):
    import mitsuba as mi
    from . import output
    # Iteration counts do not depend on colour: auto means RGB here.
    variant = DEFAULT_RGB if args.variant == "auto" else args.variant
    scene = load_scene(args.scene, variant, args.resolution, args.quiet, args.method)
    integrator = mi.load_dict({"type": "sdf_aov", "aovs": "iterations"})
    image = render_passes(scene, args.spp or 1, 0, integrator=integrator,
                          progress=not args.quiet)
    output.write_heatmap(image[..., -1], args.output)
    print(f"wrote {args.output} (mean {image[..., -1].mean():.2f}, "
          f"max {image[..., -1].max():.0f} evaluations per ray)")


def build_parser():
    p = argparse.ArgumentParser(prog="mi-sdf", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp):
        sp.add_argument("scene", help="Mitsuba XML scene file")
        sp.add_argument("-o", "--output", required=True)
        sp.add_argument("--variant", default=DEFAULT_VARIANT,
                        help="Mitsuba variant, or 'auto' (default): the cheapest that "
                             "represents the scene")
        sp.add_argument("--resolution", type=_resolution, help="film size WxH")
        sp.add_argument("--spp", type=_positive_int, help="samples per pixel")
        sp.add_argument("-q", "--quiet", action="store_true", help="no progress line")
        sp.add_argument("--method", choices=METHODS + ("auto",),
                        help="tracing strategy of every sdf shape (default: each shape's own)")

    r = sub.add_parser("render", help="render to EXR and a tonemapped PNG")
    common(r)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--explain", action="store_true",
                   help="print what will be simulated, what is left out and why")
    r.set_defaults(func=cmd_render)
    a = sub.add_parser("aov", help="write the sphere-tracing iteration heatmap")
    common(a)
    a.set_defaults(func=cmd_aov)
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except CLIError as e:
        sys.stderr.write(f"mi-sdf: error: {e}\n")
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
