"""Scenes for the command line and the sweeps: set the variant, load a
file with its parameters and the sensors' overrides, check what its
integrator sees, and render it in passes."""

import contextlib
import math
import os
import sys
import time

import numpy as np

from mi_sdf.apps.errors import (CLIError, PASS_SPP, PASSES_PER_SEED, SceneTree, check_seed,
                                check_spp, explain_error, stop_if_interrupted)

#: Samples one Mitsuba render call can hold (SamplingIntegrator.prepare).
MAX_WAVEFRONT = 2**32


def set_variant(variant):
    """Set Mitsuba's ``variant``, or CLIError saying why it cannot be used."""
    import mitsuba as mi
    from mi_sdf import llvm
    jit = [v for v in mi.variants() if not v.startswith("scalar_")]
    if variant not in jit:
        why = ("mi_sdf's plugins build Dr.Jit kernels, so it needs a JIT variant"
               if variant in mi.variants() else "unknown variant")
        raise CLIError(f"--variant {variant}: {why}; available: {', '.join(jit)}")
    if variant.startswith("cuda_"):
        import drjit as dr
        if not dr.has_backend(dr.JitBackend.CUDA):  # (else Dr.Jit's own words, not the user's)
            raise CLIError(f"--variant {variant}: no CUDA device is present (Dr.Jit finds no "
                           f"NVIDIA GPU or driver); the llvm_* variants render on the CPU, "
                           f"e.g. --variant {variant.replace('cuda_', 'llvm_', 1)}")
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
    set_variant(variant)
    config = mi.parser.ParserConfig(variant)
    tree = None
    try:
        state = mi.parser.parse_file(config, path, **dict(params))
        mi.parser.transform_all(config, state)
        override_sensors(state, resolution, spp)
        tree = SceneTree(state)
        from mi_sdf.plugins.shape import proxy
        with proxy.quiet(), _resolving_beside(path):  # (check_integrator says what applies)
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


@contextlib.contextmanager
def _resolving_beside(path):
    """File names in the scene resolved against its folder first, as
    ``mi.load_file`` resolves them (plugins written in Python, the grid
    leaf's, ask the thread's file resolver)."""
    import mitsuba as mi
    thread, saved = mi.Thread.thread(), mi.file_resolver()
    resolver = mi.FileResolver(saved)
    resolver.prepend(os.path.dirname(os.path.abspath(path)))
    thread.set_file_resolver(resolver)
    try:
        yield
    finally:
        thread.set_file_resolver(saved)


def warn(message):
    """A warning as one plain line on stderr (Mitsuba's logger colours its
    WARN lines with escape codes, into pipes and log files too)."""
    sys.stdout.flush()
    sys.stderr.write(f"mi-sdf: warning: {message}\n")
    sys.stderr.flush()


def integrator_name(integrator):
    """The class of ``integrator``: its Python class for a plugin written in
    Python (whose ``class_name()`` is the C++ base it derives from, e.g.
    SamplingIntegrator), else Mitsuba's name for its C++ class."""
    cls = type(integrator)
    return integrator.class_name() if cls.__module__ == "mitsuba" else cls.__name__


def mitsubas_own(integrator):
    """Whether ``integrator`` is one of Mitsuba's own: a C++ plugin or a
    Python one of Mitsuba's package. Those ask the scene's ray queries,
    which see sdf shapes' proxy meshes; mi_sdf's and a user's integrator
    may ask ``mi_sdf.ray_intersect``, which sees the exact surfaces."""
    module = type(integrator).__module__
    return module == "mitsuba" or module.startswith("mitsuba.")


def check_integrator(scene, integrator=None):
    """Whether ``integrator`` (default: the scene's) renders the scene's sdf
    shapes approximately: one of Mitsuba's own integrators sees each shape
    through its proxy mesh (``plugins/shape/proxy.py``), so the render is
    approximate (a warning on stderr, naming sdf_path); a shape without one
    (``proxy_resolution`` 0) would be invisible: refused (CLIError). The
    shapes cannot say this themselves when they are loaded, not knowing the
    integrator, so the command line and the sweeps say it here."""
    from mi_sdf.plugins.shape import proxy
    from mi_sdf.plugins.scene.plan import sdf_shapes
    integrator = integrator or scene.integrator()
    shapes = sdf_shapes(scene)
    if not shapes or not mitsubas_own(integrator):
        return False
    name = integrator_name(integrator)
    invisible = [s.id() or "sdf" for s in shapes if not s.proxy_has_area()]
    if invisible:
        raise CLIError(
            f"the sdf shape(s) {', '.join(repr(i) for i in invisible)} have "
            f"proxy_resolution 0, so the scene's integrator ({name}) cannot see them; "
            f"use <integrator type=\"sdf_path\"> (or sdf_volpath, sdf_aov)")
    meshes = "; ".join(f"'{s.id() or 'sdf'}': {proxy.describe(s.proxy)}" for s in shapes)
    warn(f"the scene's integrator ({name}) renders its sdf shapes approximately, as proxy "
         f"meshes ({meshes}); <integrator type=\"sdf_path\"> traces the exact surfaces")
    return True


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
