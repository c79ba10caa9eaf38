"""The ``mi-sdf`` command.

    mi-sdf render SCENE.xml [SCENE.xml ...] [-o OUT] [-D key=value] [--spp N] [--seed S]
                  [--resolution WxH] [--variant V] [--method M] [--explain] [-q] [--debug]
    mi-sdf aov    SCENE.xml [SCENE.xml ...] [-o OUT] [same options, no --explain]
    mi-sdf sweep  SCENE.xml --set KEY=START:STOP:COUNT [--set ...] [--zip] -o DIR
                  [--workers K | --cluster ADDRESS] [--worker-timeout SECONDS]
                  [render's options but --explain]
    mi-sdf sweep  SCENE.xml --list
    mi-sdf mesh   SCENE.xml [SCENE.xml ...] -o DIR [--resolution N | --max-error E]
                  [--format ply|obj|stl]
                  [--method dual_contouring|marching_cubes]
    mi-sdf bake   SCENE.xml -o OUT.xml [--as mesh|sdfgrid] [--resolution N | --max-error E]
    mi-sdf --version

``render`` writes SCENE.exr and a tonemapped SCENE.png beside each scene
(Mitsuba's convention) unless ``-o`` names the file, or a folder.
``--resolution``, ``--spp`` and ``--seed`` apply to any scene: the film and
sampler of every sensor are set through Mitsuba's scene parser after the
file is read (no ``$resx`` needed), and the seed goes to each render pass.
``sweep`` renders one frame per value of ``mi.traverse`` parameters into
DIR (:mod:`mi_sdf.apps.sweep`); ``--list`` prints the keys it can set. ``mesh`` writes one mesh file per ``sdf`` shape
into DIR, named by the shape's id; ``bake`` writes a plain Mitsuba scene (no mi_sdf needed to load
it) with the sdf shapes as meshes or sdfgrids in OUT_files/ beside it.
``--variant auto`` (the default) picks the cheapest variant that represents
the scene faithfully and says why; ``--explain`` is a dry run: it
loads the scene, prints what the render would simulate and what it leaves
out, and writes nothing.

Errors are one line naming the file, the node and the parameter (``--debug``
adds the traceback); Ctrl-C stops with exit status 130 and leaves no file.
Exit status: 0 success, 1 an error while rendering or writing, 2 an error in
the command line or a scene, 130 interrupted.

This module is the parser and the sub-commands; the checks and the wording
of errors are :mod:`mi_sdf.apps.errors`, loading and rendering a scene
:mod:`mi_sdf.apps.scenes`, which the sweeps share.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import sys
import traceback
from collections.abc import Sequence

import numpy as np

from mi_sdf.core.tracing import METHODS
from mi_sdf.apps.errors import (MAX_SEED, CLIError, Interrupt, check_seed, check_spp,
                                one_line_error)
from mi_sdf.apps.scenes import check_integrator, integrator_name, load_scene, render_passes

DEFAULT_VARIANT = "auto"
DEFAULT_RGB = "llvm_ad_rgb"

DESCRIPTION = (
    "Render Mitsuba 3 scenes that hold sdf shapes (CSG signed distance functions),\n"
    "or write their sphere-tracing iteration heatmaps.")
EPILOG = """examples:
  mi-sdf render scenes/default.xml                  writes scenes/default.exr and .png
  mi-sdf render scenes/default.xml -o out/ --spp 256 --resolution 640x480
  mi-sdf render scenes/*.xml -o out/                several scenes: -o is a folder
  mi-sdf render scenes/default.xml -D spp=16        sets the scene's $spp
  mi-sdf render scenes/default.xml --explain        dry run: the plan, no render
  mi-sdf aov scenes/default.xml --method hart       writes scenes/default_iterations.png
  mi-sdf sweep scenes/default.xml --list            the keys a sweep can set
  mi-sdf sweep scenes/default.xml --set csg_part.sphere.radius=0.9:1.1:5 -o frames/
                                                    writes frames/default_0000.exr ... _0004
  mi-sdf mesh scenes/default.xml -o meshes/         writes meshes/csg_part.ply
  mi-sdf bake scenes/default.xml -o baked/default.xml --as sdfgrid

exit status: 0 success, 1 error while rendering or writing, 2 error in the
command line or a scene, 130 interrupted (Ctrl-C; no file is left behind)."""


# --- argument types ------------------------------------------------------------------


def _resolution(text):
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--resolution must look like 256x256, got {text!r}")
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"--resolution must be positive, got {text!r}")
    return w, h


def _integer_option(check):
    """An argparse type: an integer through ``check`` (its message, minus the
    option's name, which argparse puts in front)."""
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            value = text
        try:
            return check(value, "it")
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e).replace("it must be", "expected")) from None
    return parse


def _cells(text):
    from mi_sdf.core.meshing import check_resolution
    try:
        return check_resolution(int(text), "--resolution")
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).replace("to_mesh(): ", "")
                                         if text.strip().lstrip("-").isdigit()
                                         else f"expected an integer number of cells, "
                                              f"got {text!r}")


def _define(text):
    key, sep, value = text.partition("=")
    key = key.strip().lstrip("$")
    if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key):
        raise argparse.ArgumentTypeError(f"-D expects key=value (a scene's $key), got {text!r}")
    return key, value


# --- outputs -------------------------------------------------------------------------


def _is_folder(path):
    return path.endswith(("/", os.sep)) or os.path.isdir(path)


def output_paths(command, scenes, output):
    """The file(s) each scene writes: {scene: (main, companion or None)}."""
    if output is not None and len(scenes) > 1 and not _is_folder(output):
        if os.path.splitext(output)[1]:
            raise CLIError(f"with several scenes, -o must name a folder, not a file "
                           f"({output!r}); each scene is written there under its own name")
    paths, seen = {}, {}
    for scene in scenes:
        stem = os.path.splitext(os.path.basename(scene))[0]
        name = f"{stem}.exr" if command == "render" else f"{stem}_iterations.png"
        if output is None:
            main = os.path.join(os.path.dirname(scene), name)
        elif len(scenes) > 1 or _is_folder(output):
            main = os.path.join(output, name)
        else:
            main = output
        if command == "render":
            if not main.lower().endswith(".exr"):
                raise CLIError(f"-o must name an .exr file (the PNG is written beside it) or a "
                               f"folder, written with a trailing '/' if it does not exist yet "
                               f"(created), got {output!r}")
            files = (main, os.path.splitext(main)[0] + ".png")
        else:
            files = (main, None)
        key = os.path.abspath(main)
        if key in seen:
            raise CLIError(f"{seen[key]} and {scene} would both write {main}; "
                           f"render them with separate -o")
        seen[key] = scene
        paths[scene] = files
    return paths


# --- the sub-commands, one scene at a time ---------------------------------------------


def _spp(scene, args):
    return args.spp or scene.sensors()[0].sampler().sample_count()


def _check_sensor(scene, path):
    if not scene.sensors():
        raise CLIError(f"{path}: the scene has no <sensor> to render from")


def _load(args, scene_path, variant):
    return load_scene(scene_path, variant, args.resolution, args.quiet, args.method,
                      spp=args.spp, params=args.define)


def render_one(args, scene_path, files):
    from mi_sdf.apps import output
    if args.explain:  # (a header per scene: several are explained one after another)
        if vars(args).setdefault("explained", 0):
            print()
        args.explained += 1
        print(f"{scene_path}:")
    scene = _load(args, scene_path, args.variant)
    check_integrator(scene)
    if args.explain:
        explain(scene)
        return
    _check_sensor(scene, scene_path)
    image = render_passes(scene, _spp(scene, args), args.seed, progress=not args.quiet)
    if not np.all(np.isfinite(image)):
        raise RuntimeError("the render produced non-finite pixels; nothing was written")
    exr, png = files
    output.write_render(image, exr, png)
    print(f"wrote {exr} and {png}")


def sweep_one(args, scene_path, files):
    from mi_sdf.apps.sweep import Sweep, SweepError, check_engine
    if args.list:
        return list_one(args, scene_path)
    try:
        # (as given where they are no numbers: refused below, in the sweep's words)
        workers, timeout = args.workers, args.worker_timeout
        with contextlib.suppress(ValueError, TypeError):
            workers = int(workers)
        with contextlib.suppress(ValueError):
            timeout = float(timeout) if 0 < float(timeout) < math.inf else timeout
        check_engine(workers, args.cluster, timeout)
        plan = Sweep(scene_path, args.settings, args.output, spp=args.spp, seed=args.seed,
                     zipped=args.zipped, resolution=args.resolution, variant=args.variant,
                     method=args.method, defines=args.define)
        before = sum(frame.done() for frame in plan.frames)
        plan.run(workers=workers, cluster=args.cluster, progress=not args.quiet,
                 worker_timeout=timeout)
    except SweepError as e:
        raise CLIError(str(e)) from None
    print(f"wrote {len(plan.frames) - before} frames to {args.output} ({before} already "
          f"there) and {plan.manifest_path}")


def list_one(args, scene_path):
    """Print every key a sweep of the scene can set, with its current value."""
    from mi_sdf.apps.sweep import SweepError, describe, parameters
    try:
        found = parameters(scene_path, variant=args.variant, resolution=args.resolution,
                           method=args.method, defines=args.define)
    except SweepError as e:
        raise CLIError(str(e)) from None
    for key, value in found.items():
        print(describe({key: value}))


def explain(scene):
    """Print what a render of ``scene`` would simulate and leave out (its
    :class:`~mi_sdf.plugins.scene.plan.ScenePlan`), under the integrator's name."""
    from mi_sdf.plugins.scene.plan import ScenePlan
    integrator = scene.integrator()
    plan = ScenePlan(scene, getattr(integrator, "max_depth", None))
    print(f"integrator: {integrator_name(integrator)}")
    for line in plan.explain():
        print(f"  {line}")


def aov_one(args, scene_path, files):
    import mitsuba as mi
    from mi_sdf.apps import output
    # Iteration counts do not depend on colour: auto means RGB here.
    variant = DEFAULT_RGB if args.variant == "auto" else args.variant
    scene = _load(args, scene_path, variant)
    _check_sensor(scene, scene_path)
    integrator = mi.load_dict({"type": "sdf_aov", "aovs": "iterations"})
    image = render_passes(scene, args.spp or 1, args.seed, integrator=integrator,
                          progress=not args.quiet)
    path = files[0]
    output.write_heatmap(image[..., -1], path)
    print(f"wrote {path} (mean {image[..., -1].mean():.2f}, "
          f"max {image[..., -1].max():.0f} evaluations per ray)")


def _sdf_shapes(args, scene_path, verb):
    """The scene's sdf shapes as (id, shape) in scene order ('' for no id)."""
    variant = DEFAULT_RGB if args.variant == "auto" else args.variant
    scene = load_scene(scene_path, variant, quiet=True, params=args.define)
    from mi_sdf.plugins.scene.plan import sdf_shapes  # (after the variant is set)
    shapes = sdf_shapes(scene)
    if not shapes:
        raise CLIError(f"{scene_path}: the scene has no sdf shapes: nothing to {verb}")
    return [(shape.id(), shape) for shape in shapes]


def mesh_one(args, scene_path, files):
    from mi_sdf.apps.bake import all_or_none
    from mi_sdf.apps.mesh_files import file_stems, write_mesh
    written = vars(args).setdefault("written", {})  # path -> scene, over all scenes
    shapes = _sdf_shapes(args, scene_path, "mesh")
    stems = file_stems([shape_id for shape_id, _ in shapes])
    paths = [os.path.join(args.output, f"{stem}.{args.format}") for stem in stems]
    for stem, path in zip(stems, paths):
        if os.path.abspath(path) in written:
            raise CLIError(f"{written[os.path.abspath(path)]} and {scene_path} both have an "
                           f"sdf shape '{stem}': mesh them with separate -o")
    lines = []
    with all_or_none(paths) as temps:  # every file of the scene, or none
        for (_, shape), stem, path, tmp in zip(shapes, stems, paths, temps):
            try:
                mesh = shape.root.to_mesh(**_mesh_size(args), method=args.method, name=stem)
            except ValueError as e:
                raise CLIError(f"{scene_path}: sdf shape '{stem}': {e}") from None
            write_mesh(mesh, tmp)
            lines.append(f"wrote {path} ({mesh.face_count()} triangles, "
                         f"{mesh.vertex_count()} vertices)")
    written.update(dict.fromkeys(map(os.path.abspath, paths), scene_path))
    print("\n".join(lines))


def _mesh_size(args):
    """to_mesh's resolution or max_error, from --resolution or --max-error."""
    if args.max_error is not None:
        return {"max_error": args.max_error}
    return {"resolution": 256 if args.resolution is None else args.resolution}


def bake_one(args, scene_path, files):
    from mi_sdf.apps.bake import bake
    if not args.output.lower().endswith(".xml"):
        raise CLIError(f"-o must name the .xml scene to write, got {args.output!r}")
    shapes = dict(_sdf_shapes(args, scene_path, "bake"))
    try:
        notes, written = bake(scene_path, shapes, args.output, args.route,
                              **_mesh_size(args))
    except ValueError as e:
        raise CLIError(f"{scene_path}: {e}") from None
    for note in notes:
        print(f"note: {note}")
    print(f"wrote {args.output} ({len(written)} {args.route} file(s) in "
          f"{os.path.dirname(written[0]) or '.'})")


# --- command line --------------------------------------------------------------------


def _version():
    from importlib import metadata
    versions = []
    for package in ("mi_sdf", "mitsuba", "drjit"):
        try:
            versions.append(metadata.version(package))
        except metadata.PackageNotFoundError:
            versions.append("?")
    return f"mi-sdf {versions[0]} (mitsuba {versions[1]}, drjit {versions[2]})"


def _render_options(sp, output_help, spp_default, scenes="+", output="OUT"):
    """The options that render, aov and sweep share."""
    sp.add_argument("scenes", nargs=scenes, metavar="SCENE",
                    help="Mitsuba XML scene file" + ("s" if scenes == "+" else ""))
    sp.add_argument("-o", "--output", metavar=output, help=output_help)
    sp.add_argument("-D", dest="define", action="append", type=_define, default=[],
                    metavar="KEY=VALUE",
                    help="set the scene parameter $KEY (repeatable), as Mitsuba's own "
                         "command does")
    sp.add_argument("--resolution", type=_resolution, metavar="WxH",
                    help="film size of every sensor (default: the scene's)")
    sp.add_argument("--spp", type=_integer_option(check_spp), metavar="N",
                    help=f"samples per pixel (default: {spp_default})")
    sp.add_argument("--seed", type=_integer_option(check_seed), default=0, metavar="S",
                    help=f"seed of the sample sequence, 0 to {MAX_SEED} (default 0)")
    sp.add_argument("--variant", default=DEFAULT_VARIANT, metavar="V",
                    help="Mitsuba variant, or 'auto' (default): the cheapest that "
                         "represents the scene")
    sp.add_argument("--method", choices=METHODS + ("auto",),
                    help="tracing strategy of every sdf shape (default: each shape's own)")
    sp.add_argument("-q", "--quiet", action="store_true",
                    help="no progress line and no variant line")
    sp.add_argument("--debug", action="store_true",
                    help="show the Python traceback of an error")


def _export_options(sp):
    """The options that mesh and bake share (they load the scene, render nothing)."""
    sp.add_argument("-D", dest="define", action="append", type=_define, default=[],
                    metavar="KEY=VALUE", help="set the scene parameter $KEY (repeatable)")
    sp.add_argument("--variant", default=DEFAULT_VARIANT, metavar="V",
                    help=f"Mitsuba variant to load the scene in (default: {DEFAULT_RGB})")
    sp.add_argument("--debug", action="store_true",
                    help="show the Python traceback of an error")


def _add_render(sub):
    r = sub.add_parser("render", help="render to EXR and a tonemapped PNG",
                       description="Render each scene to an EXR and a tonemapped sRGB PNG.")
    _render_options(r, "the .exr to write (the PNG goes beside it), or a folder; "
                       "default: SCENE.exr beside the scene; with several scenes, a folder",
                    "the scene's sampler")
    r.add_argument("--explain", action="store_true",
                   help="dry run: load the scene, print what the render would simulate and "
                        "what it leaves out, write nothing")
    r.set_defaults(func=render_one)


def _add_aov(sub):
    a = sub.add_parser("aov", help="write the sphere-tracing iteration heatmap",
                       description="Write each scene's sphere-tracing iteration heatmap "
                                   "(evaluations per ray, with a colour bar).")
    _render_options(a, "the image to write (.png, .pdf, .svg, ...), or a folder; default: "
                       "SCENE_iterations.png beside the scene; with several scenes, a folder",
                    "1")
    a.set_defaults(func=aov_one, explain=False)


def _add_sweep(sub):
    from mi_sdf.apps.sweep import WORKER_TIMEOUT_S
    w = sub.add_parser("sweep", help="render one frame per value of scene parameters",
                       description="Render one frame per value of mi.traverse parameters "
                                   "(DIR/SCENE_0000.exr and .png, ...) and a manifest "
                                   "DIR/SCENE_sweep.json of each frame's values, seed and "
                                   "spp. Frames already written are skipped (resume). "
                                   "Several --set form a grid (the last varies fastest), "
                                   "or with --zip one frame per index.")
    _render_options(w, "folder for the frames and the manifest (created if missing; "
                       "required but with --list)", "the scene's sampler", scenes=1,
                    output="DIR")
    w.add_argument("--list", action="store_true",
                   help="print every key a sweep can set, with its current value, one per "
                        "line; render nothing")
    w.add_argument("--set", dest="settings", action="append",
                   metavar="KEY=START:STOP:COUNT",
                   help="sweep the scene parameter KEY (an mi.traverse key such as "
                        "ball.root.radius) over COUNT values from START to STOP; vectors "
                        "and colours take three numbers: 0,0,0:1,0,0:5 (repeatable)")
    w.add_argument("--zip", dest="zipped", action="store_true",
                   help="several --set with one COUNT: frame i takes the i-th value of each "
                        "(default: every combination)")
    where = w.add_mutually_exclusive_group()
    where.add_argument("--workers", metavar="K",
                       help="render on K local worker processes (Dask; mi_sdf[cluster])")
    where.add_argument("--cluster", metavar="ADDRESS",
                       help="render on the Dask scheduler at ADDRESS, e.g. tcp://head:8786; "
                            "-o must be a folder every worker shares")
    w.add_argument("--worker-timeout", metavar="SECONDS", default=str(WORKER_TIMEOUT_S),
                   help="while the scheduler has no workers (at the start, or after all "
                        "left), wait this long for one, then fail (default "
                        f"{WORKER_TIMEOUT_S})")
    w.set_defaults(func=sweep_one, check_arguments=_sweep_arguments(w))


def _sweep_arguments(parser):
    """What argparse cannot say of sweep: --set and -o are required, but
    with --list, which takes neither (argparse's own wording)."""
    def check(args):
        given = [name for name, value in (("-o/--output", args.output),
                                          ("--set", args.settings)) if value]
        if args.list and given:
            parser.error(f"argument --list: not allowed with argument {given[0]}")
        missing = [name for name in ("-o/--output", "--set") if name not in given]
        if not args.list and missing:
            parser.error(f"the following arguments are required: {', '.join(missing)}")
    return check


def _add_mesh(sub):
    from mi_sdf.core.meshing import METHODS as MESH_METHODS
    from mi_sdf.apps.mesh_files import FORMATS
    m = sub.add_parser("mesh", help="write a mesh file per sdf shape",
                       description="Write one closed, outward-oriented mesh per sdf shape, "
                                   "named by the shape's id, into a folder (created if "
                                   "missing). Dual contouring keeps CSG edges sharp.")
    m.add_argument("scenes", nargs="+", metavar="SCENE", help="Mitsuba XML scene file(s)")
    m.add_argument("-o", "--output", required=True, metavar="DIR", help="folder to write to")
    _mesh_size_options(m.add_mutually_exclusive_group(),
                       "cells along the longest side of each shape's bounds, 4 to 4096 "
                       "(default 256)")
    m.add_argument("--format", choices=FORMATS, default="ply",
                   help="file format (default ply; obj and stl need trimesh)")
    m.add_argument("--method", choices=MESH_METHODS, default=MESH_METHODS[0],
                   help="meshing method (default dual_contouring)")
    _export_options(m)
    m.set_defaults(func=mesh_one, quiet=True)


def _add_bake(sub):
    b = sub.add_parser("bake", help="write a plain Mitsuba scene (meshes or sdfgrids)",
                       description="Write a scene that Mitsuba loads and renders without "
                                   "mi_sdf: sdf shapes become meshes or sdfgrid volumes in "
                                   "OUT_files/ beside OUT.xml, sdf_path becomes path, "
                                   "sdf_prb prb, sdf_volpath volpath, sdf_aov aov; everything "
                                   "else carries over.")
    b.add_argument("scenes", nargs=1, metavar="SCENE", help="Mitsuba XML scene file")
    b.add_argument("-o", "--output", required=True, metavar="OUT.xml",
                   help="the scene file to write")
    b.add_argument("--as", dest="route", choices=("mesh", "sdfgrid"), default="mesh",
                   help="mesh (dual contouring, PLY) or Mitsuba's sdfgrid (default mesh)")
    _mesh_size_options(b.add_mutually_exclusive_group(),
                       "mesh cells, or sdfgrid samples, along the longest side (default 256)")
    _export_options(b)
    b.set_defaults(func=bake_one, quiet=True, check_arguments=_bake_arguments(b))


def _mesh_size_options(group, resolution_help):
    group.add_argument("--resolution", type=_cells, default=None, metavar="N",
                       help=resolution_help)
    group.add_argument("--max-error", type=_distance, default=None, metavar="E",
                       help="instead of --resolution: an adaptive mesh whose vertices and "
                            "face centres lie within E of the surface, in scene units "
                            "(few triangles where the surface is flat)")


def _distance(text):
    try:
        value = float(text)
    except ValueError:
        value = None
    if value is None or not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive distance, got {text!r}")
    return value


def _bake_arguments(parser):
    """What argparse cannot say of bake: --max-error makes meshes only."""
    def check(args):
        if args.max_error is not None and args.route != "mesh":
            parser.error("argument --max-error: not allowed with argument --as sdfgrid "
                         "(an sdfgrid takes --resolution)")
    return check


class _Parser(argparse.ArgumentParser):
    """argparse, but a command-line error is one line (with where to read
    the options) instead of the usage block and the error."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} ('{self.prog} -h' lists the options)\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``mi-sdf`` parser: one sub-command per job, each sub-parser's
    ``func`` the function that runs it for one scene."""
    p = _Parser(prog="mi-sdf", description=DESCRIPTION, epilog=EPILOG,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=_version(),
                   help="print the versions of mi-sdf, Mitsuba and Dr.Jit, and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND",
                           help="render, aov, sweep, mesh or bake; mi-sdf COMMAND -h lists "
                                "its options")
    for add in (_add_render, _add_aov, _add_sweep, _add_mesh, _add_bake):
        add(sub)
    return p




def _report(message):
    sys.stdout.flush()
    sys.stderr.write(f"mi-sdf: error: {message}\n")
    sys.stderr.flush()


def _run(args, interrupt):
    status = 0
    files = (output_paths(args.command, args.scenes, args.output)
             if args.command in ("render", "aov") else dict.fromkeys(args.scenes))
    for scene in args.scenes:
        try:
            args.func(args, scene, files[scene])
        except CLIError as e:
            if interrupt.hit:
                raise KeyboardInterrupt from None
            if args.debug:
                traceback.print_exc()
            message = str(e)
            _report(message if scene in message else f"{scene}: {message}")
            status = max(status, 2)
        except Exception as e:
            if interrupt.hit:
                raise KeyboardInterrupt from None
            if args.debug:
                traceback.print_exc()
            _report(f"{scene}: {one_line_error(e)}"
                    + ("" if args.debug else " (--debug shows the traceback)"))
            status = max(status, 1)
    return status


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``mi-sdf`` with the arguments ``argv`` (default: the process's);
    return the exit status (0 success, 1 an error while rendering or
    writing, 2 an error in the command line or a scene, 130 interrupted).
    Each scene runs on its own: one that fails is reported in one line on
    stderr and the others still run. A bad command line exits through
    argparse (SystemExit 2), as any command's does."""
    args = build_parser().parse_args(argv)
    if hasattr(args, "check_arguments"):
        args.check_arguments(args)
    interrupt = Interrupt()
    with interrupt.installed():
        try:
            return _run(args, interrupt)
        except CLIError as e:
            _report(e)
            return 2
        except BaseException as e:
            if not (interrupt.hit or isinstance(e, KeyboardInterrupt)):
                raise
            if args.debug:
                traceback.print_exc()
            sys.stdout.flush()
            sys.stderr.write("mi-sdf: interrupted\n")
            sys.stderr.flush()
            return 130


if __name__ == "__main__":
    sys.exit(main())
