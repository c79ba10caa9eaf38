"""Parameter sweeps: one frame per value of some scene parameters.

A sweep loads a scene once, sets ``mi.traverse`` keys (``ball.root.radius``)
to each frame's values and renders each frame through the CLI's render path
(:func:`mi_sdf.apps.scenes.render_passes`), into ``DIR/NAME_0000.exr`` (and its PNG),
with a manifest ``DIR/NAME_sweep.json`` that maps each frame to its values,
seed and spp. ``SceneParameters.update()`` evaluates the values it is given,
so they are kernel inputs and the kernels compiled for the first frame
serve every later one.

Where frames are rendered:

* by default sequentially, in this process;
* ``workers=K``: on a Dask ``LocalCluster`` of K worker processes;
* ``cluster=ADDRESS``: on the Dask scheduler at ADDRESS (workers started
  elsewhere, e.g. by dask-jobqueue on Slurm, sharing the output folder).

Each worker process loads the scene once (:func:`loaded`: it keeps the
latest :data:`SCENES_KEPT` scenes, and loads an edited file again) and renders one
frame at a time with a one-thread Dr.Jit pool: K workers use K cores, and a
frame does not depend on how many workers there are (Mitsuba's film splats
pixels of a filter wider than one pixel with atomic adds, whose order, and
so the last bit of a pixel, varies between runs with several threads).

Frames already written (both files; writes are atomic) are skipped, so an
interrupted sweep resumes. Dask re-runs the frame of a worker that died
(up to its ``distributed.scheduler.allowed-failures``, 3 by default). A
scheduler without workers is waited on for ``worker_timeout`` seconds (at
the start, and whenever every worker has left), then the sweep fails.
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import dataclasses
import difflib
import gc
import itertools
import json
import logging
import math
import os
import sys
import threading
import time
import uuid
from collections.abc import Sequence

import numpy as np

from mi_sdf.apps import scenes
from mi_sdf.apps.errors import (CLIError, check_integer, check_seed, check_spp, explain_error,
                                one_line_error)

#: Seconds to wait for a Dask scheduler to answer before giving up.
CONNECT_TIMEOUT_S = 5
#: Seconds to wait for a worker when the scheduler has none (default of
#: ``--worker-timeout``): long enough for ``dask worker`` processes being
#: started, short enough that a forgotten one is noticed.
WORKER_TIMEOUT_S = 60
#: How often a running sweep looks at the scheduler's workers (seconds).
WORKER_POLL_S = 1.0
MISSING_EXTRA = ("needs Dask distributed, an optional extra of mi_sdf: "
                 "pip install 'mi_sdf[cluster]'")


#: LocalCluster options for no dashboard (the scheduler's HTTP server, which
#: it starts anyway, on any free port instead of a warning about 8787).
NO_DASHBOARD = {"dashboard_address": None, "scheduler_kwargs": {"dashboard_address": ":0"}}


class SweepError(ValueError):
    """Bad input to a sweep (a key, a value, an address): one line, raised
    before anything is rendered or written."""


# --- what to render ------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Setting:
    """One swept parameter: ``count`` values from ``start`` to ``stop``
    (inclusive, evenly spaced); ``start`` and ``stop`` are tuples of one
    number, or of three for vector and colour parameters."""
    key: str
    start: tuple
    stop: tuple
    count: int

    def __post_init__(self):
        where = f"--set {self.key}"
        try:
            check_integer(self.count, f"{where}: COUNT", 1)
        except ValueError as e:
            raise SweepError(str(e)) from None
        if len(self.start) != len(self.stop):
            if 1 not in (len(self.start), len(self.stop)):
                raise SweepError(f"{where}: START has {len(self.start)} components and "
                                 f"STOP {len(self.stop)}")
            # One number for every component: 0.2:0.9,0.9,0.5:3.
            n = max(len(self.start), len(self.stop))
            for name in ("start", "stop"):
                if len(getattr(self, name)) == 1:
                    object.__setattr__(self, name, getattr(self, name) * n)
        for x in self.start + self.stop:
            if not math.isfinite(x):
                raise SweepError(f"{where}: values must be finite, got {x}")

    @classmethod
    def of(cls, key, start, stop, count):
        return cls(key, _numbers(key, start), _numbers(key, stop), count)

    @classmethod
    def parse(cls, text):
        """``KEY=START:STOP:COUNT``; START and STOP are a number or three
        separated by commas."""
        key, sep, rest = text.partition("=")
        parts = rest.split(":")
        if not sep or not key.strip() or len(parts) != 3:
            raise SweepError(f"--set {text!r}: expected KEY=START:STOP:COUNT, "
                             f"e.g. ball.root.radius=0.2:0.6:5")
        key = key.strip()
        try:
            count = int(parts[2])
        except ValueError:
            raise SweepError(f"--set {key}: COUNT must be an integer >= 1, "
                             f"got {parts[2]!r}") from None
        return cls.of(key, *(_split(key, p) for p in parts[:2]), count)

    def values(self):
        """The ``count`` values, each a tuple (float64, as asked)."""
        rows = np.linspace(self.start, self.stop, self.count)  # STOP exactly, COUNT 1: START
        return [tuple(float(x) for x in row) for row in rows]


def _settings(settings):
    """Setting objects from {key: (start, stop, count)}, or from a list of
    Settings and KEY=START:STOP:COUNT strings."""
    if isinstance(settings, dict):
        return [Setting.of(key, *value) for key, value in settings.items()]
    if isinstance(settings, str):
        settings = [settings]
    return [s if isinstance(s, Setting) else Setting.parse(s) for s in settings]


def _split(key, text):
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise SweepError(f"--set {key}: expected a number or three separated by commas, "
                         f"got {text!r}") from None


def _numbers(key, value):
    if isinstance(value, str):
        return _split(key, value)
    try:
        items = tuple(float(x) for x in (value if np.ndim(value) else [value]))
    except (TypeError, ValueError):
        raise SweepError(f"--set {key}: expected a number or three, got {value!r}") from None
    return items


def combine(settings, zipped=False):
    """Each frame's values, {key: tuple}: the grid of every combination
    (the last setting varies fastest), or with ``zipped`` the i-th value
    of every setting (all counts equal)."""
    keys = [s.key for s in settings]
    for key in keys:
        if keys.count(key) > 1:
            raise SweepError(f"--set {key}: given twice")
    if zipped:
        counts = {s.count for s in settings}
        if len(counts) > 1:
            raise SweepError("--zip needs the same COUNT for every --set, got "
                             + ", ".join(f"{s.key}: {s.count}" for s in settings))
        rows = zip(*(s.values() for s in settings))
    else:
        rows = itertools.product(*(s.values() for s in settings))
    return [dict(zip(keys, row)) for row in rows]


def describe(values):
    """'key=0.45, other=(1, 0, 0)' as the progress and errors print it."""
    def one(v):
        return f"{v[0]:g}" if len(v) == 1 else "(" + ", ".join(f"{x:g}" for x in v) + ")"
    return ", ".join(f"{k}={one(v)}" for k, v in values.items())


# --- the scene side: load once, set values, render -----------------------------------


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """Everything that loads the scene: the key of each process's cache."""
    path: str
    variant: str
    resolution: tuple = None
    spp: int = None
    method: str = None
    defines: tuple = ()
    # The file as the user named it, for messages (workers need ``path``).
    shown: str = dataclasses.field(default="", compare=False)

    @classmethod
    def of(cls, scene, variant="auto", resolution=None, spp=None, method=None, defines=()):
        """The spec of the file ``scene`` (``variant`` "auto": the variant
        ``mi-sdf render`` would pick, which every worker then loads)."""
        path = os.path.abspath(scene)
        if variant == "auto" and os.path.isfile(path):
            from mi_sdf.apps.variant import choose_variant
            try:
                variant, _ = choose_variant(path)
            except ValueError as e:
                raise SweepError(str(e)) from None
        return cls(path, variant, tuple(resolution) if resolution else None, spp, method,
                   tuple(defines), os.fspath(scene))

    def load(self):
        try:
            return scenes.load_scene(self.path, self.variant, self.resolution, quiet=True,
                                     method=self.method, spp=self.spp, params=self.defines)
        except CLIError as e:
            raise SweepError(str(e).replace(self.path, self.shown or self.path)) from None


def sweepable(params):
    """{key: components} of the parameters a sweep can set: Dr.Jit floats
    and 3-vectors (positions, sizes, colours) of objects with an id. (An
    object without one has a key made of its address, different in every
    process.)"""
    import drjit as dr
    keys = {}
    for key in params.keys():
        if key.startswith("object_"):
            continue
        tp = type(params[key])
        if not (dr.is_jit_v(tp) and dr.type_v(tp) == dr.VarType.Float32) or \
                dr.width(params[key]) != 1:
            continue
        if dr.depth_v(tp) == 1:
            keys[key] = 1
        elif dr.depth_v(tp) == 2 and dr.size_v(tp) == 3:
            keys[key] = 3
    return keys


#: Values that Mitsuba's own plugins check when a scene is loaded but not
#: when ``params.update()`` sets them (Mitsuba 3.9.1: a perspective camera's
#: x_fov of 200 renders, mirrored): {(class, parameter): the plugin's
#: ``load_dict`` with the value}, made to check a frame's value the loader's
#: way. (A reflectance outside [0, 1] is refused by the loader too, but its
#: spectrum is the class of an emitter's unbounded radiance as well.)
LOADER_CHECKS = {
    ("PerspectiveCamera", "x_fov"): lambda v: {"type": "perspective", "fov": v[0]},
    ("ThinLensCamera", "x_fov"): lambda v: {"type": "thinlens", "fov": v[0],
                                            "aperture_radius": 0.1, "focus_distance": 1},
}


class LoadedScene:
    """A scene loaded in this process, and the parameter values it was
    loaded with (restored for keys a later sweep does not set)."""

    def __init__(self, spec):
        import mitsuba as mi
        self.scene = spec.load()
        self.params = mi.traverse(self.scene)
        self.keys = sweepable(self.params)
        self.original = {}

    def check_keys(self, keys, where):
        for key in keys:
            if key in self.keys:
                continue
            close = difflib.get_close_matches(key, list(self.keys), n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]}?)" if close else ""
            if key in self.params.keys():
                why = (f"'{key}' is not a number or a 3-vector a sweep can set "
                       f"({type(self.params[key]).__name__})")
            elif key.startswith("object_"):
                why = f"'{key}' names an object without an id: give it id=\"...\""
            else:
                why = f"no parameter '{key}'{hint}"
            raise SweepError(f"{where}: --set {key}: {why}; parameters that can be swept: "
                             f"{', '.join(self.keys) or 'none'} (objects without an id "
                             f"are left out)")

    def value(self, key):
        """The current value of a sweepable ``key``, as a tuple of floats."""
        return tuple(np.ravel(self.params[key]).tolist())

    def _kernel_value(self, key, value):
        tp = type(self.params[key])
        if self.keys[key] == 1:
            if len(value) != 1:
                raise SweepError(f"--set {key}: the parameter is one number, got {len(value)}")
            return tp(value[0])
        if len(value) == 1:
            value = value * 3
        elif len(value) != 3:
            raise SweepError(f"--set {key}: the parameter has 3 components, got {len(value)}")
        return tp(*value)

    def check_as_loaded(self, values):
        """ValueError for a value the scene's loader would refuse
        (:data:`LOADER_CHECKS`), in the words the CLI gives loader errors."""
        import mitsuba as mi
        for key, value in values.items():
            node = self.params.properties[key][2]
            make = LOADER_CHECKS.get((node.class_name(), key.rsplit(".", 1)[-1]))
            if make is None:
                continue
            try:
                mi.load_dict(make(value))
            except RuntimeError as e:
                shown = ", ".join(f"{x:g}" for x in value)
                raise ValueError(explain_error(e, f"parameter '{key}' = {shown}")) from None

    def apply(self, values):
        """Set ``values`` ({key: tuple}) and every other key a sweep changed
        back to its loaded value; update the scene (which validates).
        (``update()`` evaluates every parameter: each value reaches the
        kernels as an input, never as a literal, so nothing recompiles.)"""
        for key in values:
            self.original.setdefault(key, self.value(key))
        for key, value in {**self.original, **values}.items():
            self.params[key] = self._kernel_value(key, value)
        self.params.update()


#: How many scenes a process keeps loaded (the latest used): a worker loads
#: a scene once and renders many frames of it, and a process that runs one
#: sweep after another (or serves two at once) does not keep every scene.
SCENES_KEPT = 2
#: {(SceneSpec, the file's modification time and size): LoadedScene}, the
#: most recently used last.
_LOADED = collections.OrderedDict()
#: One frame at a time per process (a Dask worker with several threads
#: would otherwise render two frames into one scene at once).
_LOCK = threading.Lock()


def loaded(spec):
    """The scene ``spec`` loaded in this process: loaded once, and again when
    the file was edited since (the edited file is what a new sweep means)."""
    try:
        stat = os.stat(spec.path)
        key = (spec, stat.st_mtime_ns, stat.st_size)
    except OSError:
        key = (spec, None, None)  # (the load says the file is missing)
    if key in _LOADED:
        _LOADED.move_to_end(key)
        return _LOADED[key]
    scene = LoadedScene(spec)
    for old in [k for k in _LOADED if k[0] == spec]:  # an earlier version of the file
        del _LOADED[old]
    _LOADED[key] = scene
    while len(_LOADED) > SCENES_KEPT:
        _LOADED.popitem(last=False)
    return scene


@dataclasses.dataclass(frozen=True)
class Frame:
    index: int
    values: dict
    exr: str
    png: str

    def done(self):
        """Both files are there (each complete: they are renamed into place)."""
        return os.path.isfile(self.exr) and os.path.isfile(self.png)


@contextlib.contextmanager
def _jit_threads(count):
    """Dr.Jit's thread pool at ``count`` threads inside (None: as it is).
    Only the render: Mitsuba 3.9.1's Bitmap.write of an EXR never returns
    while the pool has fewer than 2 threads (measured), so files are
    written with the process's own pool."""
    import drjit as dr
    before = dr.thread_count()
    if count is None or count == before:
        yield
        return
    dr.set_thread_count(count)
    try:
        yield
    finally:
        dr.set_thread_count(before)


def render_frame(spec, frame, spp, seed, threads=None):
    """Render ``frame`` of the scene ``spec`` in this process and write its
    EXR and PNG; return (the EXR's path, seconds). ``threads``: the size of
    Dr.Jit's thread pool (a worker's one thread)."""
    from mi_sdf.apps import output
    with _LOCK, _frame_errors(frame):
        start = time.perf_counter()
        scene = loaded(spec)
        scene.apply(frame.values)  # (checked before the sweep: this fails for an edited file)
        with _jit_threads(threads):
            image = scenes.render_passes(scene.scene, spp, seed, progress=False)
        if not np.all(np.isfinite(image)):
            raise RuntimeError("the render produced non-finite pixels; nothing was written "
                               "for it")
        output.write_render(image, frame.exr, frame.png)
        return frame.exr, time.perf_counter() - start


@contextlib.contextmanager
def _frame_errors(frame):
    """An error while rendering ``frame`` as one line that names the frame
    (its values, and the Dask worker it failed on), worded as the CLI words
    errors (Mitsuba's and Dr.Jit's messages span several lines): a
    SweepError for bad input (a ValueError: a scene edited since it was
    checked), a RuntimeError for anything else."""
    try:
        yield
    except Exception as e:
        what = f"frame {frame.index} ({describe(frame.values)}){_on_worker()}"
        kind = SweepError if isinstance(e, ValueError) else RuntimeError
        raise kind(f"{what}: {one_line_error(e)}") from None


def _on_worker():
    """' on ADDRESS' inside a Dask worker, else ''."""
    distributed = sys.modules.get("distributed")
    if distributed is not None:
        with contextlib.suppress(ValueError):
            return f" on {distributed.get_worker().address}"
    return ""


# --- a sweep: plan, manifest, run ----------------------------------------------------


class Sweep:
    """A planned sweep: the scene loaded and every frame's values checked
    (in this process) before anything is rendered or written."""

    def __init__(self, scene, settings, output, *, spp=None, seed=0, zipped=False,
                 resolution=None, variant="auto", method=None, defines=()):
        try:
            seed = check_seed(seed, "seed")
            spp = spp if spp is None else check_spp(spp, "spp")
        except ValueError as e:
            raise SweepError(str(e)) from None
        settings = _settings(settings)
        if not settings:
            raise SweepError("nothing to sweep: give at least one --set KEY=START:STOP:COUNT")
        self.spec = SceneSpec.of(scene, variant, resolution, spp, method, defines)
        path = self.spec.shown
        self.settings, self.zipped, self.seed = settings, zipped, seed
        self.name = os.path.splitext(os.path.basename(path))[0]
        self.folder = output
        rows = combine(settings, zipped)
        digits = max(4, len(str(len(rows) - 1)))
        self.frames = [Frame(i, values,
                             os.path.join(output, f"{self.name}_{i:0{digits}d}.exr"),
                             os.path.join(output, f"{self.name}_{i:0{digits}d}.png"))
                       for i, values in enumerate(rows)]
        self.manifest_path = os.path.join(output, f"{self.name}_sweep.json")
        scene_here = loaded(self.spec)
        if not scene_here.scene.sensors():
            raise SweepError(f"{path}: the scene has no <sensor> to render from")
        try:
            approximate = scenes.check_integrator(scene_here.scene)
        except CLIError as e:
            raise SweepError(f"{path}: {e}") from None
        self.spp = spp or scene_here.scene.sensors()[0].sampler().sample_count()
        try:
            scenes.pass_spp(scene_here.scene)  # (a film too large for a render pass)
        except CLIError as e:
            raise SweepError(f"{path}: {e}") from None
        scene_here.check_keys([s.key for s in settings], path)
        self._check_values(scene_here, approximate)
        self.check_manifest()

    def _check_values(self, scene, approximate=False):
        """Every frame's values through the scene's own checks, then the
        scene as it was loaded. ``approximate``: the scene's integrator sees
        the sdf shapes' proxy meshes, so a frame whose values leave one far
        off its surface (refit, :func:`~mi_sdf.plugins.shape.proxy.drifted`)
        is warned of, once per shape."""
        from mi_sdf.plugins.shape import proxy
        from mi_sdf.plugins.scene.plan import sdf_shapes
        unwarned = sdf_shapes(scene.scene) if approximate else []
        try:
            for frame in self.frames:
                try:
                    scene.check_as_loaded(frame.values)
                    scene.apply(frame.values)
                except SweepError:
                    raise
                except ValueError as e:
                    raise SweepError(f"frame {frame.index} ({describe(frame.values)}): "
                                     f"{e}") from None
                for shape in [s for s in unwarned if proxy.drifted(s.proxy)]:
                    unwarned.remove(shape)
                    scenes.warn(f"from frame {frame.index} ({describe(frame.values)}) on: "
                                f"{proxy.drift_note(shape)}, and the scene's integrator "
                                f"renders that mesh")
        finally:
            with contextlib.suppress(ValueError):
                scene.apply({})

    def manifest(self):
        return {
            "scene": self.spec.path, "variant": self.spec.variant,
            "resolution": list(self.spec.resolution) if self.spec.resolution else None,
            "method": self.spec.method, "defines": dict(self.spec.defines),
            "mode": "zip" if self.zipped else "grid",
            "settings": [{"key": s.key, "start": list(s.start), "stop": list(s.stop),
                          "count": s.count} for s in self.settings],
            "frames": [{"index": f.index, "exr": os.path.basename(f.exr),
                        "png": os.path.basename(f.png),
                        "values": {k: (v[0] if len(v) == 1 else list(v))
                                   for k, v in f.values.items()},
                        "seed": self.seed, "spp": self.spp} for f in self.frames],
        }

    def check_manifest(self):
        """A manifest already there (a sweep being resumed) must describe
        this sweep: its frames would be taken for this one's."""
        if not os.path.lexists(self.manifest_path):
            return
        mine = self.manifest()
        try:
            with open(self.manifest_path, encoding="utf-8") as f:
                theirs = json.load(f)
            if not isinstance(theirs, dict):
                raise ValueError(f"a JSON {type(theirs).__name__}, not an object")
        except (OSError, ValueError) as e:  # (a manifest is written whole: damaged since)
            why = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
            raise SweepError(
                f"{self.manifest_path}: the sweep manifest is unreadable ({why}), so the "
                f"frames beside it cannot be told to be this sweep's; remove it (and "
                f"those frames, unless they are this sweep's: they would be kept), or "
                f"write to another -o folder") from None
        differ = [k for k in mine if theirs.get(k) != mine[k]]
        if differ:
            raise SweepError(f"{self.manifest_path} describes another sweep (its "
                             f"{', '.join(differ)} differ); write to another -o folder, "
                             f"or remove the old frames")

    def write_manifest(self):
        from mi_sdf.apps import output
        self.check_manifest()
        if os.path.isfile(self.manifest_path):
            return
        mine = self.manifest()
        with output.atomic_path(self.manifest_path) as tmp:
            with open(tmp, "w", encoding="utf-8") as f:
                json.dump(mine, f, indent=1)
                f.write("\n")

    def remove_stale_partials(self):
        """Temporary files of killed writers (the atomic writes' only leftovers)."""
        from mi_sdf.apps import output
        for frame in self.frames:
            for path in (frame.exr, frame.png):
                for stale in output.stale_partials(path):
                    with contextlib.suppress(FileNotFoundError):
                        os.remove(stale)

    def run(self, workers=None, cluster=None, progress=True, worker_timeout=WORKER_TIMEOUT_S):
        """Render the frames not yet written; return every frame's EXR path."""
        check_engine(workers, cluster, worker_timeout)
        log = FrameLog(len(self.frames), progress)
        engine = None
        if workers is not None or cluster is not None:
            engine = _connect(workers, cluster, worker_timeout, log)
        with engine or contextlib.nullcontext():
            if engine is not None:
                engine.need_a_worker()  # fails before anything is written
            os.makedirs(self.folder, exist_ok=True)
            self.write_manifest()
            self.remove_stale_partials()
            todo = []
            for frame in self.frames:
                if frame.done():
                    log.skipped(frame)
                else:
                    todo.append(frame)
            try:
                if engine is None:
                    for frame in todo:
                        log.rendered(frame, *render_frame(self.spec, frame, self.spp,
                                                          self.seed)[1:], where=None)
                else:
                    _run_on_dask(engine, self, todo, log)
            finally:
                self.remove_stale_partials()
        log.finish()
        return [f.exr for f in self.frames]


class FrameLog:
    """One line per frame on stderr: rendered (in how long, where) or skipped."""

    def __init__(self, total, enabled=True, stream=None):
        self.total, self.enabled = total, enabled
        self.stream = stream or sys.stderr
        self.count = self.skips = 0
        self.start = time.perf_counter()

    def _line(self, text):
        self.count += 1
        if self.enabled:
            self.stream.write(f"sweep: {self.count}/{self.total} {text}\n")
            self.stream.flush()

    def note(self, text):
        if self.enabled:
            self.stream.write(f"sweep: {text}\n")
            self.stream.flush()

    def skipped(self, frame):
        self.skips += 1
        self._line(f"{os.path.basename(frame.exr)} already written, skipped")

    def rendered(self, frame, seconds, where):
        on = f" on {where}" if where else ""
        self._line(f"{os.path.basename(frame.exr)} ({describe(frame.values)}) "
                   f"{seconds:.2f} s{on}")

    def finish(self):
        if self.enabled:
            self.stream.write(f"sweep: {self.total} frames ({self.skips} already written) "
                              f"in {time.perf_counter() - self.start:.1f} s\n")
            self.stream.flush()


# --- Dask ----------------------------------------------------------------------------


def check_engine(workers, cluster, worker_timeout=WORKER_TIMEOUT_S):
    if workers is not None and cluster is not None:
        raise SweepError("give --workers or --cluster, not both")
    try:
        if workers is not None:
            check_integer(workers, "--workers", 1)
    except ValueError as e:
        raise SweepError(str(e)) from None
    if isinstance(worker_timeout, bool) or not isinstance(worker_timeout, (int, float)) or \
            not 0 < worker_timeout < math.inf:
        raise SweepError(f"--worker-timeout must be a finite number of seconds > 0, got "
                         f"{worker_timeout!r}")


class _Engine:
    """A Dask client, and the LocalCluster it started (if any), closed
    together; ``where`` (the option) and ``what`` name the scheduler in
    messages."""

    def __init__(self, client, where, what, worker_timeout, log, cluster=None):
        self.client, self.where, self.what, self.cluster = client, where, what, cluster
        self.worker_timeout, self.log = worker_timeout, log

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def need_a_worker(self, written=None):
        """Return once the scheduler has a worker; wait ``worker_timeout``
        seconds for one if it has none (Dask itself would wait forever),
        then fail. ``written``: frames written so far, for the message of a
        sweep whose workers all left."""
        if self.client.nthreads():
            return
        timeout = self.worker_timeout
        self.log.note(f"{self.where}: {self.what} has no workers; waiting up to {timeout:g} s "
                      f"for one (--worker-timeout)")
        import distributed
        try:
            self.client.wait_for_workers(1, timeout=timeout)
        except (TimeoutError, distributed.TimeoutError):  # (one class from Python 3.11)
            if written is None:
                then = (f"has no workers, and none joined within {timeout:g} s; start "
                        f"some (dask worker {self.client.scheduler.address} --nthreads 1), "
                        f"or wait longer with --worker-timeout")
            else:
                then = (f"lost every worker, and none joined within {timeout:g} s; the "
                        f"{written} frames this run wrote are kept: run the sweep again to "
                        f"resume")
            raise SweepError(f"{self.where}: {self.what} {then}") from None


def _connect(workers, address, worker_timeout, log):
    try:
        import distributed
    except ImportError:
        flag = "--workers" if workers is not None else "--cluster"
        raise SweepError(f"{flag} {MISSING_EXTRA}") from None
    if address is not None:
        failed = None
        try:
            client = distributed.Client(address, timeout=CONNECT_TIMEOUT_S)
        except (ValueError, TypeError) as e:  # (Dask's words for a malformed address)
            failed = SweepError(f"--cluster {address!r}: not a Dask scheduler address "
                                f"({one_line_error(e)}); e.g. tcp://head-node:8786")
        except (OSError, TimeoutError) as e:
            failed = SweepError(f"--cluster {address}: no Dask scheduler answered within "
                                f"{CONNECT_TIMEOUT_S} s ({one_line_error(e)})")
        if failed is not None:
            # The Client that failed to start is garbage in a reference
            # cycle: collected here, now that the exception that held it is
            # gone. Left to a later collection, it could be closed from inside
            # the next Client's start, which holds the lock its closing waits
            # for: a deadlock.
            gc.collect()
            raise failed from None
        return _Engine(client, f"--cluster {address}", "the scheduler", worker_timeout, log)
    # Processes, not threads: each worker its own Mitsuba variant, scenes and
    # Dr.Jit state; one task thread each (frames render one at a time).
    cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1,
                                       processes=True, silence_logs=logging.ERROR,
                                       **NO_DASHBOARD)
    return _Engine(distributed.Client(cluster), f"--workers {workers}", "the local cluster",
                   worker_timeout, log, cluster)


def _run_on_dask(engine, sweep, frames, log):
    """Render ``frames`` on the engine's workers, a line per frame as each
    one is written; looks at the workers every WORKER_POLL_S while none is."""
    import distributed
    client = engine.client
    token = uuid.uuid4().hex[:8]
    futures = {client.submit(render_frame, sweep.spec, frame, sweep.spp, sweep.seed, 1,
                             key=f"mi-sdf-{sweep.name}-{frame.index}-{token}", pure=False):
               frame for frame in frames}
    pending = distributed.as_completed(futures)
    written, last_look = 0, time.monotonic()
    try:
        while not pending.is_empty():
            batch = pending.next_batch(block=False)
            if not batch:
                if time.monotonic() - last_look > WORKER_POLL_S:
                    engine.need_a_worker(written)
                    last_look = time.monotonic()
                time.sleep(0.05)
                continue
            for future in batch:
                frame = futures[future]
                try:
                    _, seconds = _result(engine, future, written)
                except distributed.KilledWorker as e:
                    raise RuntimeError(f"frame {frame.index} ({describe(frame.values)}): the "
                                       f"workers rendering it died too often "
                                       f"({one_line_error(e)})") from None
                where = client.who_has(future).get(future.key)
                log.rendered(frame, seconds, where[0] if where else None)
                written += 1
            last_look = time.monotonic()
    except (OSError, concurrent.futures.CancelledError) as e:  # (the scheduler is gone)
        raise RuntimeError(f"{engine.where}: lost the scheduler ({one_line_error(e)}); the "
                           f"{written} frames this run wrote are kept: run the sweep again "
                           f"to resume") from None
    finally:
        with contextlib.suppress(OSError):
            client.cancel(list(futures))


def _result(engine, future, written):
    """A finished future's result. It lives in its worker's memory: if that
    worker left, Dask renders the frame again, which needs a worker."""
    import distributed
    while True:
        try:
            # (wait first, not result(timeout=...) alone: each result call
            # that times out leaves a gather task behind, which fails noisily
            # when the client closes: "Task exception was never retrieved ...
            # AllExit")
            distributed.wait(future, timeout=WORKER_POLL_S)
            # The worker holding the result may leave between the wait and
            # the gather; a gather without a timeout would then wait forever
            # for a worker to render the frame again.
            return future.result(timeout=WORKER_POLL_S)
        except (TimeoutError, distributed.TimeoutError):
            engine.need_a_worker(written)


def parameters(scene: str | os.PathLike, *, variant: str = "auto",
               resolution: Sequence[int] | None = None, method: str | None = None,
               defines: Sequence[tuple[str, str]] = ()) -> dict[str, tuple]:
    """{key: current value} of every parameter a sweep of ``scene`` can set
    (numbers and 3-vectors of objects with an id, in ``mi.traverse``'s
    order; each value a tuple of floats), with the scene loaded as
    :func:`sweep` loads it (the keyword arguments are its own). What
    ``mi-sdf sweep SCENE --list`` prints. Raises :class:`SweepError`."""
    here = loaded(SceneSpec.of(scene, variant, resolution, None, method, defines))
    return {key: here.value(key) for key in here.keys}


def sweep(scene: str | os.PathLike, settings: dict[str, Sequence] | str | Sequence[str],
          output: str | os.PathLike, *, spp: int | None = None, seed: int = 0,
          zipped: bool = False, workers: int | None = None, cluster: str | None = None,
          worker_timeout: float = WORKER_TIMEOUT_S, resolution: Sequence[int] | None = None,
          variant: str = "auto", method: str | None = None,
          defines: Sequence[tuple[str, str]] = (), progress: bool = False) -> list[str]:
    """Render one frame per value of scene parameters; return the EXR paths
    in frame order (each with its PNG beside it).

    ``settings``: {key: (start, stop, count)} of ``mi.traverse`` keys
    (``"ball.root.radius": (0.2, 0.6, 5)``; start and stop are numbers, or
    three for vectors and colours; :func:`parameters` lists the keys), or
    ``KEY=START:STOP:COUNT`` strings.
    Several settings form a grid (the last varies fastest), or with
    ``zipped`` one frame per index. Frames are ``output/NAME_0000.exr``
    (NAME: the scene file's), listed in ``output/NAME_sweep.json`` with
    their values, seed and spp; frames already there are skipped.
    ``workers``: render on a local Dask cluster of that many processes;
    ``cluster``: on the Dask scheduler at that address (mi_sdf[cluster]);
    ``worker_timeout``: seconds to wait for a worker while the scheduler has
    none (at the start, or after every worker left) before failing.
    ``spp`` (default: the scene's sampler), ``seed`` (every frame's),
    ``resolution`` (width, height), ``variant`` ("auto": as ``mi-sdf
    render`` picks it), ``method`` (tracing strategy) and ``defines``
    ((key, value) pairs for the file's ``$key``) are ``mi-sdf sweep``'s
    options. ``progress``: one line per frame on stderr. Bad input raises
    :class:`SweepError` (a ValueError) before anything is written."""
    check_engine(workers, cluster, worker_timeout)
    plan = Sweep(scene, settings, output, spp=spp, seed=seed, zipped=zipped,
                 resolution=resolution, variant=variant, method=method, defines=defines)
    return plan.run(workers=workers, cluster=cluster, progress=progress,
                    worker_timeout=worker_timeout)
