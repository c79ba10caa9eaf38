"""Shared timing helpers for the benchmarks (medians of repeats, warm JIT)."""

import os
import statistics
import subprocess
import sys
import tempfile
import time

import drjit as dr
import mitsuba as mi

import mi_sdf


def paired_ratios(time_a, time_b, rounds):
    """time_a() / time_b() over ``rounds`` interleaved rounds, so that the
    machine's noise hits both alike within a round: (median, ratios)."""
    ratios = [time_a() / time_b() for _ in range(rounds)]
    return statistics.median(ratios), ratios


def csg_part():
    """The classic CSG part of scenes/default.xml: (box ∩ sphere) minus three
    cylinders."""
    box = mi_sdf.box(half_extents=(0.75, 0.75, 0.75))
    cyl = mi_sdf.infinite_cylinder(radius=0.42)
    return (box & mi_sdf.sphere(radius=1.0)) - mi_sdf.union(
        cyl, cyl.rotate((1, 0, 0), 90), cyl.rotate((0, 0, 1), 90))


def time_render(scene, spp, repeats=5, seed=0, integrator=None):
    """Time a render: returns a dict with ``first`` (seconds of the first call:
    Python tracing + Dr.Jit code generation + LLVM compilation + run),
    ``warm`` (median seconds of ``repeats`` later calls, which reuse the
    compiled kernel), ``backend_ms`` (LLVM compile time of the first call,
    0 when Dr.Jit's on-disk kernel cache already held it) and ``image``."""
    def once(k):
        start = time.perf_counter()
        img = mi.render(scene, integrator=integrator, spp=spp, seed=seed + k)
        dr.eval(img)
        dr.sync_thread()
        return time.perf_counter() - start, img
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()  # clear
    first, img = once(0)
    history = dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    backend = sum(k.get("backend_time") or 0.0 for k in history)
    warm = [once(k + 1)[0] for k in range(repeats)]
    return {"first": first, "warm": statistics.median(warm), "backend_ms": backend,
            "image": img}


def cornell(obj, integrator, res=256, spp=64, max_depth=6):
    """Mitsuba's Cornell box (its cbox dict) with ``obj`` in place of the two
    boxes (``None``: Mitsuba's boxes stay)."""
    scene = mi.cornell_box()
    if obj is not None:
        for key in ("small-box", "large-box"):
            scene.pop(key)
        scene["obj"] = obj
    scene["integrator"] = {"type": integrator, "max_depth": max_depth}
    scene["sensor"]["film"]["width"] = res
    scene["sensor"]["film"]["height"] = res
    scene["sensor"]["sampler"]["sample_count"] = spp
    return mi.load_dict(scene)


# ------------------------------------------------------------ callgrind
# Instruction counts (valgrind's callgrind, one Dr.Jit thread) are the
# measure where wall time on the shared 2-core machine is noise: they do not
# see other jobs. They count instructions, not time (no cache misses, a
# SIMD instruction counts one), so they rank changes to one kernel well and
# compare unlike kernels only roughly.

#: Set in the environment of :func:`callgrind_counts`' child, which then runs
#: Dr.Jit on one thread from the moment it imports this module: switching to
#: one thread only when counting began (after the warm-up) had a measured
#: pass compile its kernels again, now and then (13 G instructions in it).
CALLGRIND_CHILD = "MI_SDF_CALLGRIND_CHILD"
if os.environ.get(CALLGRIND_CHILD):
    dr.set_thread_count(1)


def callgrind_counts(argv):
    """Run ``argv`` (a Python script and its arguments) under callgrind with
    counting off; the script counts what it wants with
    :func:`callgrind_count`. Returns {name: instructions}."""
    totals = {}
    with tempfile.TemporaryDirectory() as folder:
        proc = subprocess.run(["valgrind", "--tool=callgrind", "--instr-atstart=no",
                               "--dump-instr=no", f"--callgrind-out-file={folder}/cg.%p",
                               sys.executable, *argv], capture_output=True, text=True,
                              env={**os.environ, CALLGRIND_CHILD: "1"})
        if proc.returncode != 0:
            sys.stderr.write(proc.stderr)
            raise RuntimeError(f"callgrind run of {' '.join(argv)} failed")
        for name in os.listdir(folder):
            with open(os.path.join(folder, name)) as fh:
                lines = fh.read().splitlines()
            trigger = [x for x in lines if x.startswith("desc: Trigger: dump ")]
            if trigger:
                totals[trigger[0].split()[-1]] = int(
                    next(x for x in lines if x.startswith("totals:")).split()[1])
    return totals


def callgrind_count(name, fn):
    """Inside :func:`callgrind_counts`: count the instructions of ``fn()``
    under ``name`` (Dr.Jit on one thread: idle worker threads spin, and
    their count is noise; a :func:`callgrind_counts` child is so from its
    import of this module, and this call then changes nothing)."""
    dr.set_thread_count(1)
    pid = str(os.getpid())

    def control(*args):
        subprocess.run(["callgrind_control", *args, pid], capture_output=True, check=True)
    control("-z")
    control("-i", "on")
    fn()
    control("-i", "off")
    control("-d", name)
    time.sleep(1)  # (the dump is asynchronous)
