"""How the cost grows with the number of SDF shapes: N = 1 ... 4096 spheres
in a grid (each its own radius), against N analytic spheres rendered by
Mitsuba's `path`, at a full setting and a low-spp preview.

Cases:
- ``analytic``: N Mitsuba ``sphere`` shapes, Mitsuba's ``path``;
- ``bvh``: N ``sdf`` shapes with ``sdf_path``, the default: the dispatch
  walks the hierarchy over their boxes (plugins/scene/bvh.py) from 8 on, and the
  spheres share one traced tracer (plugins/scene/groups.py);
- ``clipped``: the same, with each closed-form primitive's ray moved to the
  centre of its bounds and clipped to them before its interval is solved,
  as the tracer does for other trees (what the direct path saves);
- ``ungrouped``: the same with one traced tracer per shape (groups off);
- ``scan``: the same as ``bvh``, comparing every box at each step (the
  hierarchy off);
- ``embree``: the same, the next box found by Embree instead, in a scene of
  box meshes only the tracer queries (the prototype below, which the
  hierarchy was chosen over);
- ``instances``: one ``sdf`` sphere placed N times by ``instance`` shapes
  (scaled: each its own radius): one traced tracer instead of N;
- ``ideal``: the spheres' nearest hit found by Embree on the same spheres
  as Mitsuba ``sphere`` shapes (a scene of its own), then ``sdf_path`` as
  usual: what ``sdf_path`` would cost with a walk and a trace as cheap as
  Embree's (a bound for any walk; ``--part sphere`` only);
- ``ideal_walk``: Embree finds the sphere the ray hits in the same way, and
  only that placement is traced: the cost with a walk as cheap as Embree's;
``ungrouped``, ``scan``, ``embree`` and ``instances`` up to N = SCAN_MAX
(Mitsuba's own instances, past that, take minutes a render).

``--part csg`` places the CSG part of ``scenes/default.xml`` (scaled to each
sphere's radius) instead of the SDF spheres; ``analytic`` stays N spheres.
``--clock cpu`` times by the process's CPU time instead of the wall clock:
on a machine shared with other jobs the wall clock counts their time too
(with ``--threads 1``, no idle worker counts either).

Each scene is loaded, rendered once (compiling), timed over --repeats
renders and released before the next is loaded (a scene alive beside
another makes every virtual call of its renders dispatch over both
scenes' shapes). The sequence of cases runs --rounds times; a case's time is
the median over rounds of its medians, the ratio to ``analytic`` the
median of the rounds' ratios (a frozen render's to the frozen analytic
one's). ``analytic`` and ``bvh`` are also timed
through a frozen render (``mi_sdf.apps.frozen.FrozenRender``, what the CLI's
passes use: no Python re-tracing per render), on the same loaded scene,
and every case's load time (``mi.load_dict``) is reported. With two spp
counts a "/spp" row gives each case's cost per sample, from the
difference of its renders at the largest and smallest count (fixed costs
cancel), and its ratio to ``analytic``'s.

    .venv/bin/python benchmarks/many_sdfs.py [--n 1 16 64 256 1024 4096] [--res 128]
        [--spp 8 1] [--depth 3] [--rounds 2] [--repeats 3] [--cases ...] [--csv FILE]
        [--part sphere|csg] [--clock wall|cpu] [--threads N]
"""

import argparse
import functools
import gc
import statistics
import time

import drjit as dr
import mitsuba as mi

import mi_sdf
from common import csg_part

CASES = ("analytic", "bvh", "clipped", "ungrouped", "scan", "embree", "instances", "ideal",
         "ideal_walk")
#: The scan compares every box, unrolled: past this its kernel is too large
#: to compile; the Embree prototype is timed up to here too.
SCAN_MAX = 256


def grid(n):
    """Centre and radius of each of the (about) n spheres of the grid."""
    side = int(round(n ** 0.5))
    spacing = 3.0 / side
    return [([(k % side + 0.5) * spacing - 1.5, 0.0, (k // side + 0.5) * spacing - 1.5],
             (0.25 + 0.1 * (k % 3)) * spacing) for k in range(side * side)]


def scene(case, n, res, spp, depth, part="sphere"):
    T = mi.ScalarTransform4f
    d = {"type": "scene", "integrator": {"type": "path" if case == "analytic" else "sdf_path",
                                         "max_depth": depth},
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0, 4, 6], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": res, "height": res},
                    "sampler": {"type": "independent", "sample_count": spp}},
         "sky": {"type": "constant"},
         "floor": {"type": "rectangle", "to_world": T().translate([0, -0.5, 0]).rotate(
             [1, 0, 0], -90).scale(6)}}
    for k, (c, r) in enumerate(grid(n)):
        if case == "analytic":
            d[f"s{k}"] = {"type": "sphere", "center": c, "radius": r}
        elif case == "instances":
            d[f"s{k}"] = {"type": "instance", "shapegroup": {"type": "ref", "id": "ball"},
                          "to_world": T().translate(c).scale(r)}
        elif part == "csg":
            d[f"s{k}"] = {**csg_part().to_dict(), "to_world": T().translate(c).scale(r)}
        else:
            d[f"s{k}"] = mi_sdf.sphere(radius=r, center=tuple(c)).to_dict()
    if case == "instances":
        d["ball"] = {"type": "shapegroup", "s": mi_sdf.sphere(radius=1.0).to_dict()}
    return mi.load_dict(d)


# ------------------------------------------------ the Embree prototype
class EmbreeCandidates:
    """The placements' boxes as one triangle mesh (12 triangles a box) in a
    scene of its own, which only the tracer queries: the next box along a
    ray is the next face Embree hits. A face hit is taken once per box: at
    its entry face, or at its exit face for a box the ray starts in. Boxes
    the ray starts in are found only by their exit faces, which may lie
    beyond the nearest hit, so the walk goes on past ``t_best`` until it
    is farther than the largest box diagonal (no box holding the origin
    can end beyond that)."""

    def __init__(self, table):
        import numpy as np
        lo, hi = np.array(table.box_min), np.array(table.box_max)  # 3 x N
        n = lo.shape[1]
        corners = np.array([[(lo, hi)[(i >> a) & 1][a] for a in range(3)] for i in range(8)])
        vertices = corners.transpose(2, 0, 1).reshape(-1, 3)  # 8 per box
        quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2),
                 (1, 3, 7, 5)]
        tris = np.array([t for a, b, c, e in quads for t in ((a, b, c), (a, c, e))])
        faces = (tris[None] + 8 * np.arange(n)[:, None, None]).reshape(-1, 3)
        mesh = mi.Mesh("sdf_boxes", len(vertices), len(faces))
        params = mi.traverse(mesh)
        params["vertex_positions"] = mi.Float(vertices.astype(np.float32).ravel())
        params["faces"] = mi.UInt32(faces.astype(np.uint32).ravel())
        params.update()
        self.scene = mi.load_dict({"type": "scene", "boxes": mesh})
        self.reach = float(np.max(np.linalg.norm(hi - lo, axis=0)))

    def walk(self, tracer, ray, active):
        reach = self.reach

        def advance(k, t_k, t_face, t_best, live):
            def cond(t_face, k, t_k, found):
                return live & ~found & (t_face < dr.inf) & ((t_face < t_best) | (t_face < reach))

            def body(t_face, k, t_k, found):
                go = live & ~found & (t_face < dr.inf)
                start = t_face + 1e-4 * (1.0 + t_face)  # (past the face just taken)
                probe = mi.Ray3f(ray(start), ray.d)
                pi = self.scene.ray_intersect_preliminary(probe, active=go)
                valid = go & pi.is_valid()
                t_hit = dr.select(valid, start + pi.t, dr.inf)
                box = dr.select(valid, pi.prim_index // 12, 0)
                t0 = tracer._entry(ray, box, valid)  # (0 when the ray starts inside)
                entering = (t0 > 0) & (dr.abs(t_hit - t0) <= 2e-4 * (1.0 + t_hit))
                take = valid & ((entering & (t0 < t_best)) | (t0 == 0))
                return t_hit, dr.select(take, box, k), dr.select(take, t0, t_k), found | take

            state = (mi.Float(t_face), mi.UInt32(0), mi.Float(dr.inf), mi.Bool(False))
            t_face, k, t_k, _ = dr.while_loop(state, cond, body, label="sdf_embree_boxes")
            return k, t_k, t_face

        # (The first probe starts at -1e-4: rays starting on a face see it.)
        return advance(mi.UInt32(0), mi.Float(0.0), mi.Float(-1e-4), ray.maxt, active), advance


def use_embree_candidates():
    """Make every SceneQueries find the next box with :class:`EmbreeCandidates`."""
    from mi_sdf.plugins.scene import queries
    tracer_init = queries.SceneQueries.__init__

    def init(self, scene, plan=None):
        tracer_init(self, scene, plan)
        if len(self.placements) >= 2:
            table = self.plan.table  # (kept between renders, as the hierarchy is)
            if not hasattr(table, "embree"):
                table.embree = EmbreeCandidates(table)
            self._placement_walk = functools.partial(table.embree.walk, self)
    queries.SceneQueries.__init__ = init
    return lambda: setattr(queries.SceneQueries, "__init__", tracer_init)


# ------------------------------------------------ the Embree bound
def use_embree_spheres(n, trace=False):
    """Make every SceneQueries find the nearest SDF sphere (of the grid of
    n) with Embree, on the same spheres as Mitsuba ``sphere`` shapes in a
    scene of their own (shape k is placement k); with ``trace``, that
    sphere is then traced, its hit the one kept."""
    from mi_sdf.plugins.scene import queries
    spheres = mi.load_dict({"type": "scene", **{
        f"s{k:05d}": {"type": "sphere", "center": c, "radius": r}
        for k, (c, r) in enumerate(grid(n))}})
    nearest = queries.SceneQueries._nearest_by_dispatch

    def by_embree(self, ray, t_best, active, any_hit=False):
        pi = spheres.ray_intersect_preliminary(self.clipped(ray, t_best), active=active)
        found = active & pi.is_valid() & (pi.t < t_best)
        index, t, zero = mi.UInt32(pi.shape_index), pi.t, mi.Float(0.0)
        if trace:
            t, hit, _, _ = self.trace_placement(self.clipped(ray, t_best), index, found)
            found &= hit
        return dr.select(found, t, t_best), found, index, zero, zero
    queries.SceneQueries._nearest_by_dispatch = by_embree
    return lambda: setattr(queries.SceneQueries, "_nearest_by_dispatch", nearest)


# ------------------------------------------------ the bounds clip kept
def use_clipped_primitives():
    """Make the tracer treat closed-form primitives as other trees: their
    rays moved to the centre of their bounds and clipped to them."""
    from mi_sdf.core import tracing
    closed = tracing.closed_form_primitive
    tracing.closed_form_primitive = lambda node: False
    return lambda: setattr(tracing, "closed_form_primitive", closed)


# ---------------------------------------------------------- timing
#: Cases also timed through a frozen render (mi_sdf.apps.frozen.FrozenRender, as
#: the CLI's passes render): the same scene, no Python re-tracing.
FROZEN_CASES = ("analytic", "bvh", "clipped")


def clock(kind):
    """The clock renders are timed by: ``wall`` or ``cpu`` (process time)."""
    return time.perf_counter if kind == "wall" else time.process_time


def time_case(case, n, res, spps, depth, repeats, part="sphere", timer=time.perf_counter):
    """{"load": seconds to load the scene, ("plain", spp) / ("frozen", spp):
    median seconds of ``repeats`` warm renders} of one case, one scene
    loaded for all ``spps`` (None: skipped)."""
    from mi_sdf.apps.frozen import FrozenRender
    from mi_sdf.plugins.scene import groups, placements
    if case in ("scan", "embree", "ungrouped", "instances") and n > SCAN_MAX:
        return None
    if case.startswith("ideal") and part != "sphere":
        return None
    saved = placements.BVH_MIN_PLACEMENTS, groups.GROUP_MIN_SHAPES
    restore = (use_embree_candidates() if case == "embree" else
               use_embree_spheres(n, case == "ideal_walk") if case.startswith("ideal")
               else use_clipped_primitives() if case == "clipped" else None)
    placements.BVH_MIN_PLACEMENTS = 10 ** 9 if case == "scan" else saved[0]
    groups.GROUP_MIN_SHAPES = 10 ** 9 if case == "ungrouped" else saved[1]
    try:
        start = time.perf_counter()
        sc = scene(case, n, res, spps[0], depth, part)
        result = {"load": time.perf_counter() - start}
        frozen = FrozenRender(sc) if case in FROZEN_CASES else None
        seeds = iter(range(10 ** 6))

        def once(kind, spp):
            start = timer()
            seed = next(seeds)
            dr.eval(mi.render(sc, spp=spp, seed=seed) if kind == "plain" else frozen(spp, seed))
            dr.sync_thread()
            return timer() - start
        for spp in spps:
            for kind in ("plain", "frozen") if frozen else ("plain",):
                for _ in range(1 if kind == "plain" else 3):  # (compiled; recorded)
                    once(kind, spp)
                result[kind, spp] = statistics.median(once(kind, spp) for _ in range(repeats))
        del sc, frozen
        gc.collect()
        return result
    finally:
        placements.BVH_MIN_PLACEMENTS, groups.GROUP_MIN_SHAPES = saved
        if restore:
            restore()


def columns(cases):
    """The table's columns: (case, kind) for every case's plain renders and
    the frozen ones of FROZEN_CASES."""
    return [(c, "plain") for c in cases] + [(c, "frozen") for c in cases if c in FROZEN_CASES]


def write_csv(path, rows, cases, spps):
    """One line per (N, spp, case, kind): median seconds, ratio to the
    analytic render of the same kind (plain or frozen), load seconds;
    written to a temporary file, then renamed."""
    import csv
    import os
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["n", "spp", "case", "kind", "median_s", "ratio_to_analytic",
                      "load_s", "rounds"])
        for n, rounds in rows.items():
            for spp in spps:
                for c, kind in columns(cases):
                    if rounds[0][c] is None:
                        continue
                    t = statistics.median(r[c][kind, spp] for r in rounds)
                    ratio = statistics.median(r[c][kind, spp] / r["analytic"][kind, spp]
                                              for r in rounds)
                    load = statistics.median(r[c]["load"] for r in rounds)
                    out.writerow([n, spp, c, kind, f"{t:.4f}", f"{ratio:.3f}", f"{load:.2f}",
                                  len(rounds)])
    os.replace(tmp, path)


def load_times(args):
    """Median seconds of ``mi.load_dict`` per N and case (each scene
    released before the next is loaded)."""
    for n in args.n:
        cells = []
        for c in args.cases:
            times = []
            for _ in range(args.rounds):
                start = time.perf_counter()
                sc = scene(c, n, args.res, args.spp[0], args.depth, args.part)
                times.append(time.perf_counter() - start)
                del sc
                gc.collect()
            cells.append(f"{c} {statistics.median(times):.2f}")
        print(f"N={n:5d} load (s): " + ", ".join(cells), flush=True)


def per_sample_cells(rounds, cols, lo, hi):
    """Seconds per sample from the difference of the ``hi`` and ``lo`` spp
    renders (fixed costs cancel) and its ratio to the analytic render's of the
    same kind, plain or frozen (both medians over rounds), one cell per column."""
    def per_sample(r, c, kind):
        return (r[c][kind, hi] - r[c][kind, lo]) / (hi - lo)
    cells = []
    for c, kind in cols:
        if rounds[0][c] is None:
            cells.append(f" {'-':>18s}")
            continue
        t = statistics.median(per_sample(r, c, kind) for r in rounds)
        ratio = statistics.median(per_sample(r, c, kind) / per_sample(r, "analytic", kind)
                                  for r in rounds)
        cells.append(f" {t * 1e3:7.2f}ms ({ratio:5.2f})")
    return "".join(cells)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="+", default=[1, 16, 64, 256, 1024, 4096])
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--spp", type=int, nargs="+", default=[8, 1])
    ap.add_argument("--depth", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    ap.add_argument("--csv", default=None, help="also write the table here (CSV)")
    ap.add_argument("--part", default="sphere", choices=("sphere", "csg"),
                    help="the SDF shape of the grid (analytic stays spheres)")
    ap.add_argument("--clock", default="wall", choices=("wall", "cpu"),
                    help="time renders by the wall clock or by the process's CPU time")
    ap.add_argument("--threads", type=int, default=None, help="Dr.Jit's thread count")
    ap.add_argument("--load-only", action="store_true",
                    help="only load each case's scene --rounds times (median seconds)")
    args = ap.parse_args()
    mi.set_variant("llvm_ad_rgb")
    mi.set_log_level(mi.LogLevel.Error)  # (not 4096 lines about proxies)
    if args.threads:
        dr.set_thread_count(args.threads)
    if args.load_only:
        return load_times(args)
    cases = ["analytic"] + [c for c in args.cases if c != "analytic"]
    cols = columns(cases)
    print(f"{args.res}², depth {args.depth}, SDF {args.part}s; {args.clock} seconds (median of "
          f"{args.rounds} rounds of medians of {args.repeats}) and ratio to analytic "
          f"(median over rounds); load: seconds to load the scene", flush=True)
    print(f"{'N':>5s} {'spp':>4s}" + "".join(f" {c + ('*' if k == 'frozen' else ''):>18s}"
                                            for c, k in cols), flush=True)
    rows = {}
    for n in args.n:
        rows[n] = [{c: time_case(c, n, args.res, args.spp, args.depth, args.repeats, args.part,
                                 clock(args.clock)) for c in cases} for _ in range(args.rounds)]
        for spp in args.spp:
            cells = []
            for c, kind in cols:
                if rows[n][0][c] is None:
                    cells.append(f" {'-':>18s}")
                    continue
                t = statistics.median(r[c][kind, spp] for r in rows[n])
                ratio = statistics.median(r[c][kind, spp] / r["analytic"][kind, spp]
                                          for r in rows[n])
                cells.append(f" {t:9.3f} ({ratio:5.2f})")
            print(f"{n:5d} {spp:4d}" + "".join(cells), flush=True)
        if len(set(args.spp)) > 1:
            print(f"{n:5d} {'/spp':>4s}" + per_sample_cells(rows[n], cols, min(args.spp),
                                                          max(args.spp)), flush=True)
        loads = [f"{c} {statistics.median(r[c]['load'] for r in rows[n]):.2f}"
                 for c in cases if rows[n][0][c] is not None]
        print(f"{n:5d} load (s): " + ", ".join(loads), flush=True)
        if args.csv:
            write_csv(args.csv, rows, cases, args.spp)
    print("(* frozen: mi_sdf.apps.frozen.FrozenRender; ratios against the analytic render of the "
          "same kind, plain or frozen;"
          " /spp: time per sample from the largest and smallest spp, its ratio per sample)")


if __name__ == "__main__":
    main()
