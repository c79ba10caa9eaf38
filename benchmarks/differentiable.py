"""What a gradient costs with ``sdf_prb``, beside Mitsuba's ``prb`` and
``prb_projective``: render time, peak memory and compilation per frame.

    .venv/bin/python benchmarks/differentiable.py            # full run (~10 min on 2 cores)
    .venv/bin/python benchmarks/differentiable.py --quick    # 3 rounds, small images

Configurations (a scene, an integrator, the parameters differentiated):

- ``csg``: scenes/default.xml (the CSG part, (box ∩ sphere) minus three
  cylinders, on a floor under a sky and an area light), 160x120, 16 spp,
  its integrator switched to ``sdf_prb`` (max_depth 6); gradients of the
  sphere's radius, or of the sphere's radius, the box's half extents and
  the first cylinder's radius (5 scalars);
- ``sphere`` / ``sdf sphere``: Mitsuba's Cornell box with a sphere of radius
  0.5 in place of its two boxes (benchmarks/common.py), 120x120, 16 spp,
  max_depth 4: the analytic ``sphere`` with ``prb`` (gradient of its BSDF
  reflectance) and ``prb_projective`` (gradient of its ``to_world``
  translation: primary silhouettes only, ``sppi=0``, or also indirect ones
  with ``guiding=grid``: with the default octree guiding a first gradient
  pass took 296 s at 72x72, 8 spp, and a second did not end within 5
  minutes), and the ``sdf`` sphere with ``sdf_prb`` (its reflectance; its
  node radius, with the silhouette band).

(a, b) Time: the primal render (``mi.render(scene, spp=...)``, no
gradients) against a gradient pass (``mi.render(scene, params, ...)``, an
L2 loss against a target, ``dr.backward``, the gradients read back), after
two warm-up runs of each, as medians over interleaved rounds (every round
times every configuration once, primal then gradient pass): the machine is
shared and noisy, so the per-round ratio gradient / primal is what to read.
Wall times, so Python tracing of the integrator counts too; beside them the
ratio of CPU times of the process (less disturbed by other jobs on a shared
machine, blind to idle waits). The reverse-mode pass alone (``dr.backward``:
path replay's own primal pass, with ``seed_grad``, and the replay) is timed
apart from the gradient pass's forward render, which is a primal render.

(e) Frozen (``mi_sdf.apps.frozen``, as an optimisation loop runs them): the
primal render against a whole gradient step (the forward render, the loss
and ``dr.backward`` in one frozen function), so that Python tracing no
longer counts; step / primal - 1 is then the reverse-mode pass's share (the
forward render being a primal render).

(c) Peak memory, each configuration in a fresh process (one primal render,
or one primal render and one gradient pass): the process's peak resident
set (VmHWM: the interpreter, Mitsuba's libraries, LLVM) and Dr.Jit's peak of
allocated JIT memory (``dr.detail.malloc_watermark``) during the last render.

(d) Compilation per frame, in a fresh process whose on-disk kernel cache
starts empty: five frames, each writing a new value into a node parameter
(``params[key] = ...; params.update()``) and rendering; from
``dr.kernel_history()``: kernels launched, kernels compiled (not found in
Dr.Jit's caches), LLVM compile time (``backend_time``) and the time Dr.Jit
spends generating and hashing the kernels' IR (``codegen_time``, which a
cache hit needs as well).

(f) ``--callgrind`` (instead of the above): instructions per sample of the
primal render and of the reverse-mode pass, counted by valgrind's callgrind
on one thread at two image sizes (their difference, so that Python tracing,
a fixed cost, drops out; the fixed part is reported beside it). On a shared
machine these counts move far less than times do with other jobs, but they
do move: Dr.Jit's idle worker thread spins and is counted (a CSG primal
counted 3581 beside a busy job, 3386-3406 in quieter runs). Slow: about
8 minutes for the four configurations on a quiet machine, far longer beside
other jobs.

    .venv/bin/python benchmarks/differentiable.py --callgrind [--parts]

``--parts`` adds the CSG part's reverse pass with its boundary terms
switched off (the searches for silhouettes and creases still run), then with
its silhouette band searches switched off (so that only the camera's crease
terms run), by monkeypatching (:func:`switched_off`): what the terms and the
searches cost, per sample and in the fixed cost of tracing.

Writes benchmarks/results/differentiable.csv (long format: table, config,
metric, value).
"""

import argparse
import contextlib
import csv
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import drjit as dr
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")

import mi_sdf  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from common import callgrind_count, callgrind_counts, cornell  # noqa: E402

REPO = os.path.dirname(HERE)
DEFAULT_XML = os.path.join(REPO, "scenes", "default.xml")
CSV = os.path.join(HERE, "results", "differentiable.csv")

#: name -> (scene, integrator, max_depth, the parameters the gradient is taken
#: with respect to). "csg": the CSG part of scenes/default.xml; "sphere" /
#: "sdf_sphere": the analytic / SDF sphere in the Cornell box.
CONFIGS = {
    "csg sdf_prb, 1 param": ("csg", "sdf_prb", 6, "radius"),
    "csg sdf_prb, 3 params": ("csg", "sdf_prb", 6, "radius, half_extents, cylinder radius"),
    "csg sdf_prb, 1 param, no bounce-ray terms": ("csg", "sdf_prb indirect_boundary=false", 6,
                                                  "radius"),
    "sphere prb": ("sphere", "prb", 4, "reflectance"),
    "sphere prb_projective, primary": ("sphere", "prb_projective sppi=0", 4, "translation"),
    "sphere prb_projective, grid": ("sphere", "prb_projective guiding=grid", 4, "translation"),
    "sdf sphere sdf_prb, reflectance": ("sdf_sphere", "sdf_prb", 4, "reflectance"),
    "sdf sphere sdf_prb, radius": ("sdf_sphere", "sdf_prb", 4, "radius"),
}
#: only for the compilation per frame
EXTRA = {
    "csg sdf_path": ("csg", "sdf_path", 6, ""),
    "csg sdf_prb depth 2, 1 param": ("csg", "sdf_prb", 2, "radius"),
}
#: configurations whose compilation per frame is measured: (config, mode)
COMPILE = [("csg sdf_path", "primal"), ("csg sdf_prb, 1 param", "primal"),
           ("csg sdf_prb, 1 param", "grad"), ("csg sdf_prb depth 2, 1 param", "grad"),
           ("sdf sphere sdf_prb, radius", "grad")]
#: mi.traverse keys (after the shape id) of the parameters named above
KEYS = {"csg": {"radius": ["sphere.radius"],
                "radius, half_extents, cylinder radius": [
                    "sphere.radius", "box.half_extents", "bore_y.radius"]},
        "sdf_sphere": {"radius": ["root.radius"], "reflectance": ["bsdf.reflectance.value"]},
        "sphere": {"reflectance": ["bsdf.reflectance.value"], "translation": ["to_world"]}}


class Setup:
    """One configuration, loaded: ``primal()`` and ``grad()`` each render
    once and wait for the result; ``frame(i)`` writes the i-th new value of
    a node parameter."""

    def __init__(self, name, size):
        scene_kind, integrator, depth, self.wrt = {**CONFIGS, **EXTRA}[name]
        self.name = name
        # "type key=value ...": the integrator and its options
        integrator, *options = integrator.split()
        spec = {"type": integrator, "max_depth": depth}
        for option in options:
            key, value = option.split("=")
            spec[key] = int(value) if value.isdigit() else \
                {"true": True, "false": False}.get(value, value)
        res, spp = size
        self.spp = spp
        if scene_kind == "csg":
            self.scene = mi.load_file(DEFAULT_XML, resx=res * 4 // 3, resy=res, spp=spp)
            self.shape = "csg_part"
        else:
            if scene_kind == "sphere":
                obj = {"type": "sphere", "radius": 0.5, "center": [0, 0, 0]}
            else:
                obj = mi_sdf.sphere(radius=0.5).to_dict()
            obj["bsdf"] = {"type": "diffuse",
                           "reflectance": {"type": "rgb", "value": [0.7, 0.7, 0.7]}}
            self.scene = cornell(obj, integrator, res=res, spp=spp, max_depth=depth)
            self.shape = "obj"
        self.integrator = mi.load_dict(spec)
        self.params = mi.traverse(self.scene)
        with dr.suspend_grad():
            self.target = mi.render(self.scene, integrator=self.integrator, spp=4 * spp,
                                    seed=12345)
        dr.eval(self.target)
        self.keys = [f"{self.shape}.{k}" for k in KEYS.get(scene_kind, {}).get(self.wrt, [])]
        self.seed = 0

    def enable(self):
        """Gradients on (untimed: what an optimisation step does before
        rendering). A translation is rebuilt each time, so that its
        gradient reaches the vector (dr.backward frees the graph)."""
        p = self.params
        if self.wrt == "translation":
            self.t = mi.Vector3f(0.0)
            dr.enable_grad(self.t)
            p[self.keys[0]] = mi.Transform4f().translate(self.t).scale(0.5)
        else:
            for k in self.keys:
                dr.enable_grad(p[k])
        p.update()

    def _render(self, params):
        self.seed += 1
        kwargs = {"params": params} if params is not None else {}
        return mi.render(self.scene, integrator=self.integrator, spp=self.spp,
                         seed=self.seed, **kwargs)

    def primal(self):
        with dr.suspend_grad():
            img = self._render(None)
        dr.eval(img)
        dr.sync_thread()
        return img

    def grad(self, measure=None):
        """A gradient pass; ``self.reverse`` gets what ``measure`` (default
        :func:`timed`: wall and CPU seconds) says of its reverse-mode part
        alone (``dr.backward``: the primal pass that path replay re-runs
        with ``seed_grad``, and the replay)."""
        img = self._render(self.params)
        loss = dr.mean(dr.square(img - self.target), axis=None)
        dr.eval(loss)
        dr.sync_thread()

        def backward():
            dr.backward(loss)
            grads = [dr.grad(self.t)] if self.wrt == "translation" else \
                [dr.grad(self.params[k]) for k in self.keys]
            dr.eval(grads)
            dr.sync_thread()
        self.reverse = (measure or timed)(backward)

    # ------------------------------------------- frozen (mi_sdf.apps.frozen)
    def freeze(self):
        """Frozen versions of the primal render and of the gradient step
        (forward render, loss, ``dr.backward``), as an optimisation loop
        would run them: no Python tracing once recorded."""
        from mi_sdf.apps.frozen import FrozenRender, freeze
        self.frozen_render = FrozenRender(self.scene, integrator=self.integrator)

        def step(scene, params, target, seed):
            # (seed_grad: Mitsuba's default, derived from the opaque seed;
            # comparing an opaque value in Python cannot be recorded.)
            img = mi.render(scene, params, integrator=self.integrator, spp=self.spp,
                            seed=seed)
            dr.backward(dr.mean(dr.square(img - target), axis=None))
        self.frozen_step = freeze(step, integrator=self.integrator)

    def frozen_primal(self):
        self.seed += 1
        img = self.frozen_render(spp=self.spp, seed=self.seed)
        dr.eval(img)
        dr.sync_thread()

    def frozen_grad(self):
        self.seed += 1
        self.frozen_step(self.scene, self.params, self.target,
                         dr.opaque(mi.UInt32, self.seed))
        grads = [dr.grad(self.params[k]) for k in self.keys]
        dr.eval(grads)
        dr.sync_thread()

    def frame(self, i, gradients):
        """Frame ``i``: a new value of one node parameter of the SDF shape
        (the CSG part's sphere radius, or the SDF sphere's radius)."""
        key = f"{self.shape}.sphere.radius" if self.shape == "csg_part" \
            else f"{self.shape}.root.radius"
        base = 1.0 if self.shape == "csg_part" else 0.5
        self.params[key] = mi.Float(base * (1.0 + 0.01 * i))
        self.params.update()
        if gradients:
            self.enable()


def timed(fn):
    """(wall seconds, CPU seconds of this process): on a shared machine the
    CPU time of Dr.Jit's worker threads is what other jobs disturb least."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


# ----------------------------------------------------------------- (a, b)
def measure_times(names, size, rounds):
    setups = [Setup(n, size) for n in names]
    for s in setups:  # warm-up: tracing, compilation (or the disk cache), first runs
        for _ in range(2):
            s.primal()
            s.enable()
            s.grad()
    samples = {s.name: {k: [] for k in ("primal", "grad", "ratio", "cpu_ratio",
                                        "reverse_ratio", "reverse_cpu_ratio")}
               for s in setups}
    for r in range(rounds):
        for s in setups:
            (tp, cp) = timed(s.primal)
            s.enable()
            (tg, cg) = timed(s.grad)
            d = samples[s.name]
            d["primal"].append(tp)
            d["grad"].append(tg)
            d["ratio"].append(tg / tp)
            d["cpu_ratio"].append(cg / cp)
            d["reverse_ratio"].append(s.reverse[0] / tp)
            d["reverse_cpu_ratio"].append(s.reverse[1] / cp)
        print(f"  round {r + 1}/{rounds}: " + ", ".join(
            f"{n} {samples[n]['ratio'][-1]:.2f} (CPU {samples[n]['cpu_ratio'][-1]:.2f})"
            for n in samples), flush=True)
    return samples


def measure_frozen(names, size, rounds):
    """(e) The same, frozen (mi_sdf.apps.frozen): the primal render against a
    whole gradient step (forward render and reverse pass), interleaved."""
    setups = [Setup(n, size) for n in names]
    for s in setups:
        s.freeze()
        for _ in range(3):  # (two recordings, then a replay)
            s.frozen_primal()
            s.enable()
            s.frozen_grad()
    samples = {s.name: {k: [] for k in ("primal", "step", "ratio", "cpu_ratio")}
               for s in setups}
    for r in range(rounds):
        for s in setups:
            tp, cp = timed(s.frozen_primal)
            s.enable()
            tg, cg = timed(s.frozen_grad)
            d = samples[s.name]
            d["primal"].append(tp)
            d["step"].append(tg)
            d["ratio"].append(tg / tp)
            d["cpu_ratio"].append(cg / cp)
        print(f"  frozen round {r + 1}/{rounds}: " + ", ".join(
            f"{n} {samples[n]['ratio'][-1]:.2f}" for n in samples), flush=True)
    for s in setups:  # (a replay records nothing: these stay as the warm-up left them)
        samples[s.name]["recordings"] = (s.frozen_render.recordings, s.frozen_step.recordings)
    return samples


# --------------------------------------------------------------- (c), (d)
def child_memory(name, mode, size):
    s = Setup(name, size)
    s.primal()
    if mode == "grad":
        s.enable()
        s.grad()  # (compiles; the measured pass below reuses the kernels)
        s.enable()
    dr.flush_malloc_cache()
    dr.detail.malloc_clear_statistics()
    s.primal() if mode == "primal" else s.grad()
    watermark = dr.detail.malloc_watermark(dr.JitBackend.LLVM)
    return {"rss_mib": peak_rss_kib() / 1024, "jit_peak_mib": watermark / 2 ** 20}


def peak_rss_kib():
    """This process's peak resident set: VmHWM (getrusage's ru_maxrss is no
    use here: Linux carries it over from the parent across fork and exec)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def child_compile(name, mode, size, frames=5):
    s = Setup(name, size)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()  # (clears it)
    out = []
    for i in range(frames):
        s.frame(i, gradients=mode == "grad")
        start = time.perf_counter()
        s.primal() if mode == "primal" else s.grad()
        wall = time.perf_counter() - start
        history = [k for k in dr.kernel_history() if "cache_hit" in k]
        compiled = [k for k in history if not k["cache_hit"]]
        out.append({
            "kernels": len(history),
            "compiled": len(compiled),
            "from_disk": sum(1 for k in history if k["cache_hit"] and k.get("cache_disk")),
            "backend_ms": sum(k["backend_time"] for k in history),
            "codegen_ms": sum(k["codegen_time"] for k in history),
            "wall_s": wall,
        })
    return out


def run_child(args, cold_cache=False):
    """Run one measurement in a fresh interpreter; returns its JSON. With
    ``cold_cache``, Dr.Jit's on-disk kernel cache (~/.drjit) starts empty
    (HOME points at a new folder), so that every kernel not yet in memory
    is really compiled."""
    cmd = [sys.executable, os.path.abspath(__file__), "--child", *args]
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as home:
        if cold_cache:
            env["HOME"] = home
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr)
        raise RuntimeError(f"child {' '.join(args)} failed")
    return json.loads(proc.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------- (f)
#: The configurations counted by callgrind, and its two image sizes
#: (height; 4 spp).
CALLGRIND = ["csg sdf_prb, 1 param", "csg sdf_prb, 1 param, no bounce-ray terms",
             "sphere prb", "sdf sphere sdf_prb, radius"]
CALLGRIND_SIZES = (12, 36)
#: ``--parts``: the CSG part's reverse pass with parts of its boundary terms
#: switched off (so that what each costs can be counted again): (name,
#: configuration, what is switched off).
PARTS = [("csg sdf_prb, 1 param, boundary terms off", "csg sdf_prb, 1 param", "terms"),
         ("csg sdf_prb, 1 param, silhouette searches off", "csg sdf_prb, 1 param",
          "searches")]
#: The symbolic conditionals that propagate the boundary terms (plugins/integrators/paths.py).
BOUNDARY_LABELS = ("sdf_prb_incoming_boundary", "sdf_prb_shadow_boundary")


@contextlib.contextmanager
def switched_off(part):
    """A measurement only, by monkeypatching: ``"terms"``, no boundary term
    is propagated, silhouettes' or creases' (the searches for both still
    run: what they find reaches the adjoint as a negligible 1e-30, so that
    they are not dead code); ``"searches"``, no silhouette band search finds
    anything (so of the terms only the camera's crease terms run, which
    share the silhouettes' conditional); None, nothing. The two differ by
    the silhouette searches and by the crease terms."""
    from mi_sdf.plugins.integrators import paths
    from mi_sdf.plugins.scene import boundary
    saved = (paths.Paths._propagate_where, paths.Paths.trace_band_entries,
             boundary.closest_approach)

    def no_terms(self, mode, s, where, term, label):
        if label not in BOUNDARY_LABELS:
            return saved[0](self, mode, s, where, term, label)
        s.δL = s.δL + dr.select(where, 1e-30, 0.0)

    def no_search(node, ray, band, active=True, max_iter=256):
        return mi.Bool(False) & mi.Bool(active), mi.Float(0.0)
    if part == "terms":
        paths.Paths._propagate_where = no_terms
        # (The paths just inside the silhouettes, traced apart from the replay.)
        paths.Paths.trace_band_entries = lambda *args: None
    elif part == "searches":
        boundary.closest_approach = no_search
    try:
        yield
    finally:
        (paths.Paths._propagate_where, paths.Paths.trace_band_entries,
         boundary.closest_approach) = saved


def callgrind_configs(parts):
    """[(name, configuration, part switched off or None)] to count."""
    return [(n, n, None) for n in CALLGRIND] + (PARTS if parts else [])


def callgrind_child(size, parts):
    """Inside valgrind: count one warm primal render and one warm
    reverse-mode pass of every configuration (the primal once per
    configuration: parts switched off change only the reverse pass)."""
    counted = set()
    for i, (_name, config, off) in enumerate(callgrind_configs(parts)):
        with switched_off(off):
            s = Setup(config, (size, 4))
            s.primal()
            s.enable()
            s.grad()
            if config not in counted:
                counted.add(config)
                callgrind_count(f"primal{i}", s.primal)
            s.enable()
            s.grad(measure=lambda backward: callgrind_count(f"reverse{i}", backward))


def measure_callgrind(parts):
    counts = {size: callgrind_counts([os.path.abspath(__file__), "--callgrind-child",
                                      str(size)] + (["--parts"] if parts else []))
              for size in CALLGRIND_SIZES}
    rows = []
    print("| configuration | primal: instructions per sample (fixed, M) | reverse-mode pass: "
          "per sample (fixed, M) | reverse / primal per sample |")
    print("|---|---|---|---|")
    first = {}
    for i, (name, config, _off) in enumerate(callgrind_configs(parts)):
        def samples(h):
            return (h * 4 // 3 * h if CONFIGS[config][0] == "csg" else h * h) * 4
        per, fixed = {}, {}
        for part in ("primal", "reverse"):
            k = first.setdefault(config, i) if part == "primal" else i
            a, b = (counts[h][f"{part}{k}"] for h in CALLGRIND_SIZES)
            per[part] = (b - a) / (samples(CALLGRIND_SIZES[1]) - samples(CALLGRIND_SIZES[0]))
            fixed[part] = a - per[part] * samples(CALLGRIND_SIZES[0])
            rows += [("callgrind", name, f"{part}_per_sample", per[part]),
                     ("callgrind", name, f"{part}_fixed", fixed[part])]
        ratio = per["reverse"] / per["primal"]
        rows.append(("callgrind", name, "reverse_ratio_per_sample", ratio))
        print(f"| {name} | {per['primal']:.0f} ({fixed['primal'] / 1e6:.0f}) | "
              f"{per['reverse']:.0f} ({fixed['reverse'] / 1e6:.0f}) | {ratio:.2f} |", flush=True)
    return rows


# ------------------------------------------------------------------ report
def parse_args():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 rounds, smaller images")
    ap.add_argument("--rounds", type=int, default=None, help="interleaved rounds (default 7)")
    ap.add_argument("--csv", default=CSV, help="where to write the results ('' for nowhere)")
    ap.add_argument("--child", nargs=4, metavar=("KIND", "CONFIG", "MODE", "SIZE"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--callgrind", action="store_true",
                    help="(f) only: instructions per sample, counted by callgrind")
    ap.add_argument("--parts", action="store_true",
                    help="with --callgrind: also the CSG part's reverse pass with its "
                         "boundary terms, then its silhouette searches, switched off")
    ap.add_argument("--callgrind-child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.parts and not (args.callgrind or args.callgrind_child):
        ap.error("--parts counts instructions: it goes with --callgrind")
    return args


def write_csv(path, rows):
    """The long-format table (table, config, metric, value)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(("table", "config", "metric", "value"))
        w.writerows(rows)
    print(f"wrote {os.path.relpath(path)}")


def child_main(child):
    """Inside a fresh process (``--child``): one measurement, as JSON."""
    kind, name, mode, size = child
    size = tuple(int(x) for x in size.split(","))
    result = (child_memory if kind == "memory" else child_compile)(name, mode, size)
    print(json.dumps(result))


def measure_all(size, rounds):
    """(a, b), (e), (c) and (d): (samples, frozen, memory, compile_)."""
    size_arg = f"{size[0]},{size[1]}"
    print("\n(a, b) primal render against a gradient pass, interleaved rounds:", flush=True)
    samples = measure_times(list(CONFIGS), size, rounds)

    print("\n(e) frozen (mi_sdf.apps.frozen): primal render against a whole gradient step ...",
          flush=True)
    frozen_names = [n for n in CONFIGS if "sdf_prb" in n]
    frozen = measure_frozen(frozen_names, size, rounds)

    print("\n(c) peak memory (fresh process per configuration and mode) ...", flush=True)
    memory = {(n, m): run_child(["memory", n, m, size_arg]) for n in CONFIGS
              for m in ("primal", "grad")}

    print("(d) compilation per frame (fresh process; 5 frames, a node parameter changed "
          "before each) ...", flush=True)
    compile_ = {(n, m): run_child(["compile", n, m, size_arg], cold_cache=True)
                for n, m in COMPILE}
    return samples, frozen, memory, compile_


def report_times(samples, memory):
    """The table of (a, b) and (c); returns its CSV rows."""
    rows = []
    print("\n| configuration | gradient w.r.t. | primal (s) | gradient pass (s) | "
          "ratio (median, range) | CPU-time ratio | reverse-mode pass: ratio, CPU-time ratio | "
          "peak RSS primal / gradient (MiB) | Dr.Jit peak primal / gradient (MiB) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n, d in samples.items():
        mp, mg = memory[(n, "primal")], memory[(n, "grad")]
        ratio = statistics.median(d["ratio"])
        print(f"| {n} | {CONFIGS[n][3]} | {statistics.median(d['primal']):.3f} | "
              f"{statistics.median(d['grad']):.3f} | **{ratio:.2f}** "
              f"({min(d['ratio']):.2f}–{max(d['ratio']):.2f}) | "
              f"{statistics.median(d['cpu_ratio']):.2f} | "
              f"{statistics.median(d['reverse_ratio']):.2f}, "
              f"{statistics.median(d['reverse_cpu_ratio']):.2f} | "
              f"{mp['rss_mib']:.0f} / {mg['rss_mib']:.0f} | "
              f"{mp['jit_peak_mib']:.1f} / {mg['jit_peak_mib']:.1f} |")
        for metric, value in (("primal_s", statistics.median(d["primal"])),
                              ("grad_s", statistics.median(d["grad"])),
                              ("ratio_median", ratio), ("ratio_min", min(d["ratio"])),
                              ("ratio_max", max(d["ratio"])),
                              ("cpu_ratio_median", statistics.median(d["cpu_ratio"])),
                              ("reverse_ratio_median", statistics.median(d["reverse_ratio"])),
                              ("reverse_cpu_ratio_median",
                               statistics.median(d["reverse_cpu_ratio"])),
                              ("rss_primal_mib", mp["rss_mib"]),
                              ("rss_grad_mib", mg["rss_mib"]),
                              ("jit_peak_primal_mib", mp["jit_peak_mib"]),
                              ("jit_peak_grad_mib", mg["jit_peak_mib"])):
            rows.append(("time_memory", n, metric, f"{value:.4g}"))
    return rows


def report_frozen(frozen):
    """The table of (e); returns its CSV rows."""
    rows = []
    print("\n| configuration (frozen) | primal (s) | gradient step (s) | step / primal "
          "(median, range) | CPU-time ratio | step / primal - 1 (the reverse pass) |")
    print("|---|---|---|---|---|---|")
    for n, d in frozen.items():
        ratio = statistics.median(d["ratio"])
        print(f"| {n} (recordings {d['recordings']}) | {statistics.median(d['primal']):.3f} | "
              f"{statistics.median(d['step']):.3f} | **{ratio:.2f}** "
              f"({min(d['ratio']):.2f}–{max(d['ratio']):.2f}) | "
              f"{statistics.median(d['cpu_ratio']):.2f} | {ratio - 1:.2f} |")
        for metric, value in (("primal_s", statistics.median(d["primal"])),
                              ("step_s", statistics.median(d["step"])),
                              ("ratio_median", ratio),
                              ("cpu_ratio_median", statistics.median(d["cpu_ratio"]))):
            rows.append(("frozen", n, metric, f"{value:.4g}"))
    return rows


def report_compile(compile_):
    """The table of (d); returns its CSV rows."""
    rows = []
    print("\n| configuration | pass | frame | kernels | compiled | from disk | "
          "LLVM compile (ms) | IR codegen (ms) | wall (s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (n, m), frames in compile_.items():
        for i, f in enumerate(frames):
            print(f"| {n} | {m} | {i + 1} | {f['kernels']} | {f['compiled']} | "
                  f"{f['from_disk']} | {f['backend_ms']:.0f} | {f['codegen_ms']:.0f} | "
                  f"{f['wall_s']:.2f} |")
            for metric in ("kernels", "compiled", "from_disk", "backend_ms", "codegen_ms",
                           "wall_s"):
                rows.append(("compile", f"{n} {m}", f"frame{i + 1}_{metric}",
                             f"{f[metric]:.4g}"))
    return rows


def report_targets(samples, compile_):
    """Whether sdf_prb's targets are met: the reverse-mode pass within 3x the
    primal, and no LLVM compilation after the first frame."""
    worst = max(statistics.median(samples[n]["reverse_ratio"]) for n in samples
                if "sdf" in n)
    later = [f for (n, _m), frames in compile_.items() if "sdf_prb" in n for f in frames[1:]]
    print(f"\ntargets: reverse-mode pass <= 3x primal for sdf_prb: worst median {worst:.2f} "
          f"({'met' if worst <= 3 else 'MISSED'}); 0 ms LLVM compilation per frame after the "
          f"first: max {max(f['backend_ms'] for f in later):.0f} ms, "
          f"{max(f['compiled'] for f in later)} kernels compiled "
          f"({'met' if max(f['backend_ms'] for f in later) == 0 else 'MISSED'})")


def main():
    args = parse_args()
    mi.set_log_level(mi.LogLevel.Error)  # (prb_projective's sample_border advice)

    if args.callgrind_child:
        callgrind_child(args.callgrind_child, args.parts)
        return
    if args.callgrind:
        rows = measure_callgrind(args.parts)
        if args.csv:
            write_csv(args.csv.replace(".csv", "_callgrind.csv"), rows)
        return
    if args.child:
        child_main(args.child)
        return

    rounds = args.rounds or (3 if args.quick else 7)
    # (height of the CSG image or side of the Cornell box, spp)
    size = (64, 4) if args.quick else (120, 16)
    print(f"{mi.variant()}, Dr.Jit {dr.__version__}, Mitsuba {mi.__version__}, "
          f"{os.cpu_count()} CPUs; CSG part {size[0] * 4 // 3}x{size[0]}, Cornell box "
          f"{size[0]}x{size[0]}, {size[1]} spp; {rounds} rounds", flush=True)
    samples, frozen, memory, compile_ = measure_all(size, rounds)
    rows = report_times(samples, memory) + report_frozen(frozen) + report_compile(compile_)
    report_targets(samples, compile_)
    if args.csv:
        write_csv(args.csv, rows)


if __name__ == "__main__":
    main()
