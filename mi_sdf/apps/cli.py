"""The ``mi-sdf`` command.

    mi-sdf render SCENE.xml [SCENE.xml ...] [-o OUT] [-D key=value] [--spp N] [--seed S]
                  [--resolution WxH] [--variant V] [--method M] [--explain] [-q] [--debug]
    mi-sdf aov    SCENE.xml [SCENE.xml ...] [-o OUT] [same options, no --explain]
    mi-sdf sweep  SCENE.xml --set KEY=START:STOP:COUNT [--set ...] [--zip] -o DIR
                  [--workers K | --cluster ADDRESS] [--worker-timeout SECONDS]
                  [render's options but --explain]
    mi-sdf mesh   SCENE.xml [SCENE.xml ...] -o DIR [--resolution N] [--format ply|obj|stl]
                  [--method dual_contouring|marching_cubes]
    mi-sdf bake   SCENE.xml -o OUT.xml [--as mesh|sdfgrid] [--resolution N]
    mi-sdf --version

``render`` writes SCENE.exr and a tonemapped SCENE.png beside each scene
(Mitsuba's convention) unless ``-o`` names the file, or a folder.
``--resolution``, ``--spp`` and ``--seed`` apply to any scene: the film and
sampler of every sensor are set through Mitsuba's scene parser after the
file is read (no ``$resx`` needed), and the seed goes to each render pass.
``sweep`` renders one frame per value of ``mi.traverse`` parameters into
DIR (:mod:`mi_sdf.apps.sweep`). ``mesh`` writes one mesh file per ``sdf`` shape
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
"""

import argparse
import contextlib
import difflib
import math
import os
import re
import signal
import sys
import time
import traceback

import numpy as np

from mi_sdf.core.tracing import METHODS

DEFAULT_VARIANT = "auto"
DEFAULT_RGB = "llvm_ad_rgb"
#: Samples per pass: each pass is one kernel launch, and the progress line
#: advances once per pass.
PASS_SPP = 16
#: Pass k of seed S renders with Mitsuba's (32-bit) seed S * PASSES_PER_SEED + k:
#: seeds run from 0 to MAX_SEED, and a render has at most PASSES_PER_SEED
#: passes (MAX_SPP samples per pixel), so no two seeds share a pass's samples.
PASSES_PER_SEED = 2**16
MAX_SEED = 2**32 // PASSES_PER_SEED - 1
MAX_SPP = PASS_SPP * PASSES_PER_SEED
#: Samples one Mitsuba render call can hold (SamplingIntegrator.prepare).
MAX_WAVEFRONT = 2**32

DESCRIPTION = (
    "Render Mitsuba 3 scenes that hold sdf shapes (CSG signed distance functions),\n"
    "or write their sphere-tracing iteration heatmaps.")
EPILOG = """examples:
  mi-sdf render scenes/default.xml                  writes scenes/default.exr and .png
  mi-sdf render scenes/default.xml -o out/ --spp 256 --resolution 640x480
  mi-sdf render scenes/*.xml -o out/                several scenes: -o is a folder
  mi-sdf render scene.xml -D radius=0.5             sets $radius in the scene
  mi-sdf render scenes/default.xml --explain        dry run: the plan, no render
  mi-sdf aov scenes/default.xml --method hart       writes scenes/default_iterations.png
  mi-sdf sweep scenes/default.xml --set csg_part.root.0.1.radius=0.9:1.1:5 -o frames/
                                                    writes frames/default_0000.exr ... _0004
  mi-sdf mesh scenes/default.xml -o meshes/         writes meshes/csg_part.ply
  mi-sdf bake scenes/default.xml -o baked/default.xml --as sdfgrid

exit status: 0 success, 1 error while rendering or writing, 2 error in the
command line or a scene, 130 interrupted (Ctrl-C; no file is left behind)."""


class CLIError(Exception):
    """An error in the command line or a scene: reported in one line, status 2."""


class _Interrupt:
    """SIGINT handler: remembers that Ctrl-C was pressed, then raises
    KeyboardInterrupt once (later presses only count, so that clean-up runs).

    Dr.Jit can turn the KeyboardInterrupt into another exception (a
    RuntimeError when it arrives inside a ``drjit.custom`` operation), or it
    can be lost inside a render (Mitsuba's own SIGINT handler cancels the
    render and passes the signal on while the kernels are being traced), so
    the flag, not the exception, says whether the user interrupted: render
    loops check it between passes (:func:`stop_if_interrupted`)."""

    #: The handler :meth:`installed` put in place, if any.
    active = None

    def __init__(self):
        self.hit = False

    def __call__(self, signum, frame):
        first = not self.hit
        self.hit = True
        if first:
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def installed(self):
        try:
            previous = signal.signal(signal.SIGINT, self)
        except ValueError:  # not the main thread: leave signals alone
            previous = None
        _Interrupt.active = self
        try:
            yield self
        finally:
            _Interrupt.active = None
            if previous is not None:
                signal.signal(signal.SIGINT, previous)


def stop_if_interrupted():
    """Raise KeyboardInterrupt if Ctrl-C was pressed since the CLI started,
    even when the exception it raised then was lost."""
    if _Interrupt.active is not None and _Interrupt.active.hit:
        raise KeyboardInterrupt


# --- argument types ------------------------------------------------------------------


def _resolution(text):
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--resolution must look like 256x256, got {text!r}")
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"--resolution must be positive, got {text!r}")
    return w, h


def check_integer(value, name, low, high=None):
    """``value`` as an int in [low, high], or ValueError naming ``name``."""
    span = f"from {low} to {high}" if high is not None else f">= {low}"
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or \
            value < low or (high is not None and value > high):
        raise ValueError(f"{name} must be an integer {span}, got {value!r}")
    return int(value)


def check_seed(seed, name="--seed"):
    return check_integer(seed, name, 0, MAX_SEED)


def check_spp(spp, name="--spp"):
    return check_integer(spp, name, 1, MAX_SPP)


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
                raise CLIError(f"-o must name an .exr file (the PNG is written beside it), "
                               f"got {output!r}")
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


# --- loading -------------------------------------------------------------------------

_TRACEBACK = "Traceback (most recent call last):"
_CPP_TAG = re.compile(r"\[(?:[\w.+-]+:\d+|PluginManager)\]\s*")
_LOCATION = re.compile(r"(?:At|[Ee]rror while loading|While loading|while loading) "
                       r"(.+?) \(line (\d+), col (\d+)\):?\s*")
_PLUGIN = re.compile(r'failed to instantiate (\w+) plugin of type "([^"]+)":\s*')
_NOT_FOUND = re.compile(r'Plugin "([^"]+)" not found')
_UNUSED = re.compile(r"\$(\w+)=")
_PY_ERROR = re.compile(r"^(?:[\w.]+\.)?(?:SceneError|ValueError|TypeError|"
                       r"LLVMNotFoundError|RuntimeError): ")


def _known_plugins():
    """Mitsuba's plugin names (its plugin folder) and the ones mi_sdf registers."""
    import mitsuba
    from mi_sdf.plugins.shape.nodes import NODE_TYPES
    names = set(NODE_TYPES) | {"sdf", "sdf_path", "sdf_volpath", "sdf_aov"}
    folder = os.path.join(os.path.dirname(mitsuba.__file__), "plugins")
    with contextlib.suppress(OSError):
        names |= {os.path.splitext(f)[0] for f in os.listdir(folder) if f.endswith(".so")}
    return names


def _is_node_type(name):
    from mi_sdf.plugins.shape.nodes import NODE_TYPES
    return name in NODE_TYPES


def _unknown_plugin(kind, name):
    from mi_sdf.plugins.shape.nodes import NODE_TYPES
    node_types = sorted(NODE_TYPES)
    close = None
    if kind == "texture":  # where SDF nodes are written
        if "sdf_" + name in NODE_TYPES:
            close = ["sdf_" + name]
        else:
            close = difflib.get_close_matches(name, node_types, n=1, cutoff=0.6)
        if close or name.startswith("sdf"):
            hint = f" (did you mean {close[0]}?)" if close else ""
            return (f"unknown node type '{name}'{hint}; valid SDF node types: "
                    f"{', '.join(node_types)}")
    close = difflib.get_close_matches(name, sorted(_known_plugins()), n=1, cutoff=0.6)
    hint = f" (did you mean {close[0]}?)" if close else ""
    return f"unknown {kind + ' ' if kind else ''}plugin '{name}'{hint}"


def _one_line(text):
    """Join a multi-line Mitsuba message ("...:\\n  - float "x": 1") into one line."""
    parts = [line.strip().lstrip("- ").strip() for line in text.splitlines()]
    return " ".join(p for p in parts if p)


class _Tree:
    """Who contains whom in a parsed scene, to name the node an error is in."""

    def __init__(self, state):
        import mitsuba as mi
        self.state, self.parent, self.at = state, {}, {}
        ref = mi.Properties.Type.ResolvedReference
        nodes = state.nodes
        for i in range(len(nodes)):
            props = nodes[i].props
            for key in props.keys():
                if props.type(key) == ref:
                    self.parent.setdefault(props[key].index(), i)
            with contextlib.suppress(Exception):
                self.at.setdefault(mi.parser.file_location(state, nodes[i]), i)

    def _label(self, index):
        node = self.state.nodes[index]
        kind = str(node.type).split(".")[-1].lower()
        return f"{kind} '{node.props.id()}'"

    def describe(self, file, line, col):
        """(the node itself, e.g. "shape 'ball'", if it has an id, else None;
        the nearest named node that holds it, or None)."""
        import mitsuba as mi
        for location, index in self.at.items():
            m = re.match(r"(.+?) \(line (\d+), col (\d+)\)", location)
            if m and m.group(2, 3) == (line, col) and os.path.abspath(
                    m.group(1)) == os.path.abspath(file):
                break
        else:
            return None, None
        own = self._label(index) if self.state.nodes[index].props.id() else None
        outer = index
        while outer in self.parent:
            outer = self.parent[outer]
            node = self.state.nodes[outer]
            if node.props.id() and node.type != mi.ObjectType.Scene:
                return own, self._label(outer)
        return own, None


def explain_error(error, path, tree=None):
    """Mitsuba's message for a failed load as one line naming file, node and
    parameter: its internal source locations and Python tracebacks removed."""
    text = str(error)
    if _TRACEBACK in text:  # a plugin's Python exception: its message is the last line
        head, tail = text.rsplit(_TRACEBACK, 1)
        lines = [line for line in tail.splitlines() if line.strip() and not line[0].isspace()]
        message = _PY_ERROR.sub("", lines[-1].strip()) if lines else ""
    else:
        head, message = text, None
    head = _CPP_TAG.sub("", head)
    locations = list(_LOCATION.finditer(head))
    where, rest = path, head
    own = outer = None
    if locations:
        loc = locations[-1]
        where = f"{loc.group(1)} (line {loc.group(2)}, col {loc.group(3)})"
        rest = head[loc.end():]
        if tree is not None:
            own, outer = tree.describe(*loc.group(1, 2, 3))
    plugin = _PLUGIN.search(rest)
    if message is None:
        body = rest[plugin.end():] if plugin else rest
        missing = _NOT_FOUND.search(body)
        unused = _UNUSED.findall(body) if "unused parameters" in body else []
        if missing:
            message = _unknown_plugin(plugin.group(1) if plugin else "", missing.group(1))
        elif unused:
            message = (f"-D {', '.join(unused)}: not a parameter of this scene (it uses no "
                       f"{', '.join('$' + u for u in unused)})")
        else:
            message = _one_line(body)
            if plugin:
                kind, name = plugin.groups()
                message = f"{kind} '{name}': {message}"
                if kind == "texture" and _is_node_type("sdf_" + name):
                    message += f" (did you mean sdf_{name}?)"
    context = ""
    if own and own.split(" ", 1)[1] not in message:
        context = f"{own}: "
    elif not own and outer and outer.split(" ", 1)[1] not in message:
        context = f"in {outer}: "
    return f"{where}: {context}{message}"


def _set_variant(variant):
    import mitsuba as mi
    from mi_sdf import llvm
    jit = [v for v in mi.variants() if not v.startswith("scalar_")]
    if variant not in jit:
        why = ("mi_sdf's plugins build Dr.Jit kernels, so it needs a JIT variant"
               if variant in mi.variants() else "unknown variant")
        raise CLIError(f"--variant {variant}: {why}; available: {', '.join(jit)}")
    try:
        llvm.check(variant)
        mi.set_variant(variant)
    except (llvm.LLVMNotFoundError, ImportError) as e:
        raise CLIError(f"variant {variant}: {e}") from None


def _children(state, node):
    """{ObjectType: node index} of a parsed node's direct children."""
    import mitsuba as mi
    ref = mi.Properties.Type.ResolvedReference
    props = node.props
    return {state.nodes[props[k].index()].type: props[k].index()
            for k in props.keys() if props.type(k) == ref}


def _child(state, sensor_index, kind, plugin, key):
    """The sensor's child of ``kind``, added (a default ``plugin``) if it has none.

    Appending to ``state.nodes`` moves the nodes in memory: every node is
    looked up again by index after it, never held across it."""
    import mitsuba as mi
    index = _children(state, state.nodes[sensor_index]).get(kind)
    if index is None:
        node = mi.parser.SceneNode()
        node.type = kind
        node.props = mi.Properties(plugin)
        state.nodes.append(node)
        index = len(state.nodes) - 1
        state.nodes[sensor_index].props[key] = mi.Properties.ResolvedReference(index)
    return state.nodes[index]


def override_sensors(state, resolution=None, spp=None):
    """Set the film size and sample count of every sensor of a parsed scene."""
    import mitsuba as mi
    sensors = [i for i in range(len(state.nodes)) if state.nodes[i].type == mi.ObjectType.Sensor]
    for i in sensors:
        if resolution:
            props = _child(state, i, mi.ObjectType.Film, "hdrfilm", "film").props
            props["width"], props["height"] = resolution
            for key in ("crop_width", "crop_height", "crop_offset_x", "crop_offset_y"):
                if key in props:
                    del props[key]
        if spp:
            _child(state, i, mi.ObjectType.Sampler, "independent",
                   "sampler").props["sample_count"] = spp


def load_scene(path, variant, resolution=None, quiet=False, method=None, spp=None,
               params=()):
    """Set the variant and load ``path`` with scene parameters ``params``
    (key, value) and the film and sampler overrides; return the scene."""
    import mitsuba as mi
    import mi_sdf  # noqa: F401  (registers the plugins for the variant)
    if not os.path.isfile(path):
        raise CLIError(f"{path}: scene file not found")
    if variant == "auto":
        from mi_sdf.apps.variant import choose_variant
        try:
            variant, reason = choose_variant(path)
        except ValueError as e:
            raise CLIError(str(e)) from None  # names the file
        if not quiet:
            print(f"variant: {variant} ({reason})")
    _set_variant(variant)
    config = mi.parser.ParserConfig(variant)
    tree = None
    try:
        state = mi.parser.parse_file(config, path, **dict(params))
        mi.parser.transform_all(config, state)
        override_sensors(state, resolution, spp)
        tree = _Tree(state)
        from mi_sdf.plugins.shape import proxy
        with proxy.quiet():  # (check_integrator says what applies, knowing the integrator)
            scene = mi.parser.instantiate(config, state)
    except RuntimeError as e:  # Mitsuba's parser: its message, with the plugin's inside
        message = explain_error(e, path, tree)
        from_d = [f"-D {k}={v}" for k, v in params if v and f'"{v}"' in message]
        raise CLIError(message + (f" (from {', '.join(from_d)})" if from_d else "")) from e
    if not isinstance(scene, mi.Scene):
        raise CLIError(f"{path}: the file describes a {type(scene).__name__}, not a <scene>")
    if resolution and scene.sensors():
        size = tuple(scene.sensors()[0].film().size())
        if size != tuple(resolution):
            raise CLIError(f"{path}: the film is {size[0]}x{size[1]} after --resolution "
                           f"{resolution[0]}x{resolution[1]}; its film type ignores width "
                           f"and height")
    if method:
        from mi_sdf.plugins.scene.plan import sdf_shapes
        for shape in sdf_shapes(scene):
            shape.set_method(method, "set on the command line")
    return scene


def check_integrator(scene, integrator=None):
    """SDF shapes with one of Mitsuba's own integrators: they see each shape
    through its proxy mesh (``plugins/shape/proxy.py``), so the render is
    approximate (a warning on stderr, naming sdf_path); a shape without one
    (``proxy_resolution`` 0) would be invisible: refused."""
    from mi_sdf.plugins.shape import proxy
    from mi_sdf.plugins.scene import resolve
    from mi_sdf.plugins.integrators import sdf_aov, sdf_path, sdf_prb, sdf_volpath
    integrator = integrator or scene.integrator()
    shapes = resolve.sdf_shapes(scene)
    if not shapes or isinstance(integrator, (
            sdf_path.SDFPathIntegrator, sdf_volpath.SDFVolpathIntegrator,
            sdf_aov.SDFAOVIntegrator, sdf_prb.SDFPRBIntegrator)):
        return
    name = integrator.class_name()
    invisible = [s.id() or "sdf" for s in shapes if not s.proxy_has_area()]
    if invisible:
        raise CLIError(
            f"the sdf shape(s) {', '.join(repr(i) for i in invisible)} have "
            f"proxy_resolution 0, so the scene's integrator ({name}) cannot see them; "
            f"use <integrator type=\"sdf_path\"> (or sdf_volpath, sdf_aov)")
    meshes = "; ".join(f"'{s.id() or 'sdf'}': {proxy.describe(s.proxy)}" for s in shapes)
    sys.stderr.write(f"mi-sdf: warning: the scene's integrator ({name}) renders its sdf "
                     f"shapes approximately, as proxy meshes ({meshes}); "
                     f"<integrator type=\"sdf_path\"> traces the exact surfaces\n")


# --- rendering -----------------------------------------------------------------------


def _duration(seconds):
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, seconds = divmod(int(round(seconds)), 60)
    return f"{minutes} min {seconds:02d} s"


class Progress:
    """One line that updates in place on a terminal; one line per pass otherwise."""

    def __init__(self, enabled=True, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and _isatty(self.stream)
        self.width = 0

    def update(self, k, n, done, spp, elapsed):
        if not self.enabled:
            return
        text = f"rendering: pass {k}/{n}, {done}/{spp} spp, {_duration(elapsed)}"
        if done < spp:
            text += f", ETA {_duration(elapsed / done * (spp - done))}"
        if self.tty:
            self.stream.write("\r" + text.ljust(self.width))
            self.width = len(text)
            if done >= spp:
                self.stream.write("\n")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def abort(self):
        """End an unfinished in-place line before another message is printed."""
        if self.tty and self.width:
            self.stream.write("\n")
            self.stream.flush()
            self.width = 0


def _isatty(stream):
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


@contextlib.contextmanager
def _errors_only():
    """Mitsuba logs only errors inside: its own Ctrl-C handler, active while
    ``mi.render`` runs, would print a "winding down" warning on stdout."""
    import mitsuba as mi
    logger = mi.logger() if hasattr(mi, "logger") else mi.Thread.thread().logger()
    level = logger.log_level()
    logger.set_log_level(mi.LogLevel.Error)
    try:
        yield
    finally:
        logger.set_log_level(level)


def render_passes(scene, spp, seed, integrator=None, progress=True):
    """Render ``spp`` samples in passes of at most PASS_SPP, averaging them.
    The passes are frozen (:class:`mi_sdf.apps.frozen.FrozenRender`): from the
    third on, each replays the recorded kernels without tracing Python."""
    from mi_sdf.apps.frozen import FrozenRender
    check_seed(seed, "seed")
    check_spp(spp, "spp")
    bar = progress if isinstance(progress, Progress) else Progress(bool(progress))
    per_pass = pass_spp(scene)
    n = math.ceil(spp / per_pass)
    if n > PASSES_PER_SEED:  # (a film so large that a pass holds less than PASS_SPP)
        raise CLIError(f"{spp} spp at {per_pass} spp per pass is {n} passes, more than a "
                       f"seed's {PASSES_PER_SEED}; give fewer --spp")
    total, start = None, time.time()
    done = 0
    render = FrozenRender(scene, integrator=integrator)
    try:
        for k in range(n):
            spp_k = min(per_pass, spp - done)
            with _errors_only():
                img = np.array(render(spp_k, seed * PASSES_PER_SEED + k))
            stop_if_interrupted()
            total = img * spp_k if total is None else total + img * spp_k
            done += spp_k
            bar.update(k + 1, n, done, spp, time.time() - start)
    except BaseException:
        bar.abort()
        raise
    return total / spp


def pass_spp(scene):
    """Samples per pixel of each render pass: PASS_SPP, or fewer where the
    film (of the first sensor, which render_passes renders) has more pixels
    than one Mitsuba render call holds at PASS_SPP (2^32 samples)."""
    film = scene.sensors()[0].film()
    size = film.crop_size()
    if film.sample_border():
        size += 2 * film.rfilter().border_size()
    pixels = int(size[0]) * int(size[1])
    if pixels > MAX_WAVEFRONT:
        raise CLIError(f"the film is {film.crop_size()[0]}x{film.crop_size()[1]} pixels, "
                       f"more samples at 1 spp ({pixels}) than one Mitsuba render holds "
                       f"(2^32); give a smaller --resolution")
    return min(PASS_SPP, MAX_WAVEFRONT // pixels)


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


def explain(scene):
    from mi_sdf.plugins.scene.plan import ScenePlan
    integrator = scene.integrator()
    plan = ScenePlan(scene, getattr(integrator, "max_depth", None))
    print(f"integrator: {type(integrator).__name__} ({integrator.to_string().split(chr(91))[0]})")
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
            mesh = shape.root.to_mesh(resolution=args.resolution, method=args.method,
                                      name=stem)
            write_mesh(mesh, tmp)
            lines.append(f"wrote {path} ({mesh.face_count()} triangles, "
                         f"{mesh.vertex_count()} vertices)")
    written.update(dict.fromkeys(map(os.path.abspath, paths), scene_path))
    print("\n".join(lines))


def bake_one(args, scene_path, files):
    from mi_sdf.apps.bake import bake
    if not args.output.lower().endswith(".xml"):
        raise CLIError(f"-o must name the .xml scene to write, got {args.output!r}")
    shapes = dict(_sdf_shapes(args, scene_path, "bake"))
    try:
        notes, written = bake(scene_path, shapes, args.output, args.route, args.resolution)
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


def build_parser():
    p = argparse.ArgumentParser(prog="mi-sdf", description=DESCRIPTION, epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=_version(),
                   help="print the versions of mi-sdf, Mitsuba and Dr.Jit, and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND",
                         help="render, aov, sweep, mesh or bake; mi-sdf COMMAND -h lists its "
                              "options")

    def common(sp, output_help, spp_default, scenes="+", output="OUT", required=False):
        sp.add_argument("scenes", nargs=scenes, metavar="SCENE",
                        help="Mitsuba XML scene file(s)")
        sp.add_argument("-o", "--output", metavar=output, help=output_help,
                        required=required)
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

    r = sub.add_parser("render", help="render to EXR and a tonemapped PNG",
                       description="Render each scene to an EXR and a tonemapped sRGB PNG.")
    common(r, "the .exr to write (the PNG goes beside it), or a folder; "
              "default: SCENE.exr beside the scene; with several scenes, a folder",
           "the scene's sampler")
    r.add_argument("--explain", action="store_true",
                   help="dry run: load the scene, print what the render would simulate and "
                        "what it leaves out, write nothing")
    r.set_defaults(func=render_one)
    a = sub.add_parser("aov", help="write the sphere-tracing iteration heatmap",
                       description="Write each scene's sphere-tracing iteration heatmap "
                                   "(evaluations per ray, with a colour bar).")
    common(a, "the image to write (.png, .pdf, .svg, ...), or a folder; default: "
              "SCENE_iterations.png beside the scene; with several scenes, a folder", "1")
    a.set_defaults(func=aov_one, explain=False)

    w = sub.add_parser("sweep", help="render one frame per value of scene parameters",
                       description="Render one frame per value of mi.traverse parameters "
                                   "(DIR/SCENE_0000.exr and .png, ...) and a manifest "
                                   "DIR/SCENE_sweep.json of each frame's values, seed and "
                                   "spp. Frames already written are skipped (resume). "
                                   "Several --set form a grid (the last varies fastest), "
                                   "or with --zip one frame per index.")
    common(w, "folder for the frames and the manifest (created if missing)",
           "the scene's sampler", scenes=1, output="DIR", required=True)
    w.add_argument("--set", dest="settings", action="append", required=True,
                   metavar="KEY=START:STOP:COUNT",
                   help="sweep the scene parameter KEY (an mi.traverse key such as "
                        "ball.root.radius) over COUNT values from START to STOP; vectors "
                        "and colours take three numbers: 0,0,0:1,0,0:5 (repeatable)")
    w.add_argument("--zip", dest="zipped", action="store_true",
                   help="several --set with one COUNT: frame i takes the i-th value of each "
                        "(default: every combination)")
    from mi_sdf.apps.sweep import WORKER_TIMEOUT_S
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
    w.set_defaults(func=sweep_one)

    def shared(sp):
        sp.add_argument("-D", dest="define", action="append", type=_define, default=[],
                        metavar="KEY=VALUE", help="set the scene parameter $KEY (repeatable)")
        sp.add_argument("--variant", default=DEFAULT_VARIANT, metavar="V",
                        help=f"Mitsuba variant to load the scene in (default: {DEFAULT_RGB})")
        sp.add_argument("--debug", action="store_true",
                        help="show the Python traceback of an error")

    from mi_sdf.core.meshing import METHODS as MESH_METHODS
    from mi_sdf.apps.mesh_files import FORMATS
    m = sub.add_parser("mesh", help="write a mesh file per sdf shape",
                       description="Write one closed, outward-oriented mesh per sdf shape, "
                                   "named by the shape's id, into a folder (created if "
                                   "missing). Dual contouring keeps CSG edges sharp.")
    m.add_argument("scenes", nargs="+", metavar="SCENE", help="Mitsuba XML scene file(s)")
    m.add_argument("-o", "--output", required=True, metavar="DIR", help="folder to write to")
    m.add_argument("--resolution", type=_cells, default=256, metavar="N",
                   help="cells along the longest side of each shape's bounds, 4 to 4096 "
                        "(default 256)")
    m.add_argument("--format", choices=FORMATS, default="ply",
                   help="file format (default ply; obj and stl need trimesh)")
    m.add_argument("--method", choices=MESH_METHODS, default=MESH_METHODS[0],
                   help="meshing method (default dual_contouring)")
    shared(m)
    m.set_defaults(func=mesh_one, quiet=True)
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
    b.add_argument("--resolution", type=_cells, default=256, metavar="N",
                   help="mesh cells, or sdfgrid samples, along the longest side "
                        "(default 256)")
    shared(b)
    b.set_defaults(func=bake_one, quiet=True)
    return p


def one_line_error(error):
    """Any exception as one line: a nested Python traceback's last message,
    Mitsuba's source tags removed, its lines joined (how the CLI reports an
    error it did not word itself; the sweep words its wrapped errors so)."""
    text = str(error).strip()
    if _TRACEBACK in text:
        lines = [line for line in text.rsplit(_TRACEBACK, 1)[1].splitlines()
                 if line.strip() and not line[0].isspace()]
        text = lines[-1] if lines else ""
    text = _one_line(_CPP_TAG.sub("", text))
    return text or type(error).__name__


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


def main(argv=None):
    args = build_parser().parse_args(argv)
    interrupt = _Interrupt()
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
