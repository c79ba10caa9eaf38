"""What accuracy costs in time: tracing strategies (hart, relaxed, local,
ray-CSG, with refinement or a relative threshold) x eps on exact, CSG, wedge,
smooth, twisted and thin-feature scenes.

    .venv/bin/python benchmarks/accuracy_vs_time.py [--quick] [--out FOLDER]

Writes, into benchmarks/results (a ``--quick`` run: out/accuracy_vs_time),
``accuracy_vs_time.csv`` and the plots ``pareto.png``,
``wedge_iterations.png``, ``bound_ratio.png`` and ``heatmaps.png``; prints a
summary table. Time per ray is the median of warm repeats (compiled kernel
reused); the compile is timed apart (first call).
"""

import argparse
import csv
import math
import os
import statistics
import sys
import time

import drjit as dr
import mitsuba as mi
import numpy as np

import mi_sdf
from common import csg_part, paired_ratios

STRATEGIES = {
    "hart": {"method": "hart"},
    "relaxed": {"method": "relaxed"},
    "hart+refine": {"method": "hart", "refine": True},
    "relaxed+refine": {"method": "relaxed", "refine": True},
    "relaxed+relative": {"method": "relaxed", "relative": True},
    "local": {"method": "local"},
    "csg": {"method": "csg"},
}
EPS = [1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7]
WEDGE_ANGLES = [5, 20, 45, 90, 135, 175]


# ----------------------------------------------------------------- scenes
def wedge(angle_deg):
    """Intersection of two half-spaces meeting at ``angle_deg`` along the z
    axis (interior angle), clipped by a box; returns (node, planes) with the
    planes (n, offset) of the convex result for the analytic ground truth."""
    a = math.radians(angle_deg) / 2
    # Face normals point outward, at ±(90° - a) from +y.
    n1 = (math.cos(a), math.sin(a), 0.0)
    n2 = (-math.cos(a), math.sin(a), 0.0)
    node = mi_sdf.intersection(mi_sdf.plane(normal=n1, offset=0.0),
                               mi_sdf.plane(normal=n2, offset=0.0),
                               mi_sdf.box(half_extents=(1.0, 1.0, 1.0)))
    planes = [(n1, 0.0), (n2, 0.0)] + [
        (tuple(float(s) if j == i else 0.0 for j in range(3)), 1.0)
        for i in range(3) for s in (1, -1)]
    return node, planes


def convex_t(o, d, planes):
    """Ray against an intersection of half-spaces n·p <= c (numpy, float64)."""
    t_in = np.zeros(len(o))
    t_out = np.full(len(o), np.inf)
    for n, c in planes:
        n = np.array(n) / np.linalg.norm(n)
        dn = d @ n
        dist = c - o @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = dist / dn
        entering = dn < 0
        t_in = np.where(entering, np.maximum(t_in, t), t_in)
        t_out = np.where(dn > 0, np.minimum(t_out, t), t_out)
        t_out = np.where((dn == 0) & (dist < 0), -np.inf, t_out)
    return np.where(t_in <= t_out, t_in, np.inf)


def box_distance(p, h):
    q = np.abs(p) - h
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)


def plates_distance(p, plate_nodes):
    d = np.full(len(p), np.inf)
    for node in plate_nodes:
        m = node.matrix()
        local = (p - m[:3, 3]) @ np.linalg.inv(m[:3, :3]).T
        d = np.minimum(d, box_distance(local, np.array(node.children[0].p["half_extents"])))
    return d


def thin_plates():
    """Plates of thickness 1e-3 (scene size ~2) at several orientations."""
    plates, boxes = [], []
    for k, angle in enumerate((0, 30, 60, 90)):
        b = mi_sdf.box(half_extents=(0.6, 0.5e-3, 0.6)).rotate((1, 0, 0), angle).translate(
            (0.0, 0.0, -0.6 + 0.4 * k))
        plates.append(b)
        boxes.append(b)
    return mi_sdf.union(*plates), boxes


def plate_t(o, d, plate_nodes):
    t = np.full(len(o), np.inf)
    for node in plate_nodes:
        m = node.matrix()
        inv = np.linalg.inv(m[:3, :3])
        ol = (o - m[:3, 3]) @ inv.T
        dl = d @ inv.T  # rigid: |dl| = 1
        h = np.array(node.children[0].p["half_extents"])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-h - ol) / dl, (h - ol) / dl
        tn = np.nanmax(np.minimum(t1, t2), axis=1)
        tf = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (tn <= tf) & (tf >= 0)
        t = np.minimum(t, np.where(hit, np.maximum(tn, 0), np.inf))
    return t


def scenes():
    holes = [mi_sdf.capped_cylinder(radius=0.12, half_height=1.2).rotate(
        (math.cos(k), 0.0, math.sin(k)), 90).translate((0.0, -0.6 + 0.12 * k, 0.0))
        for k in range(10)]
    deep = (mi_sdf.box(half_extents=(0.8, 0.8, 0.8)) & mi_sdf.sphere(radius=1.05)) - \
        mi_sdf.union(*holes)
    plates, plate_nodes = thin_plates()
    h = np.array([0.6, 0.5, 0.7])
    # name -> (node, analytic ray distance or None, analytic surface distance or None)
    out = {
        "sphere": (mi_sdf.sphere(radius=0.8), lambda o, d: _sphere_t(o, d, 0.8),
                   lambda p: np.abs(np.linalg.norm(p, axis=1) - 0.8)),
        "box": (mi_sdf.box(half_extents=tuple(h)),
                lambda o, d: convex_t(o, d, [(tuple(float(s) if j == i else 0.0
                                                    for j in range(3)), h[i])
                                             for i in range(3) for s in (1, -1)]),
                lambda p: np.abs(box_distance(p, h))),
        "csg_part": (csg_part(), None, None),
        "deep_csg": (deep, None, None),
        "smooth": (mi_sdf.smooth_union(mi_sdf.sphere(radius=0.5, center=(-0.4, 0, 0)),
                                       mi_sdf.capsule(a=(0, -0.5, 0), b=(0.5, 0.5, 0),
                                                      radius=0.25), k=0.3), None, None),
        "twist": (mi_sdf.twist(mi_sdf.box(half_extents=(0.4, 0.8, 0.25)), rate=120),
                  None, None),
        "thin_plates": (plates, lambda o, d: plate_t(o, d, plate_nodes),
                        lambda p: np.abs(plates_distance(p, plate_nodes))),
    }
    for a in WEDGE_ANGLES:
        node, planes = wedge(a)
        out[f"wedge_{a}"] = (node, lambda o, d, planes=planes: convex_t(o, d, planes), None)
    return out


def _sphere_t(o, d, r):
    b = (o * d).sum(1)
    disc = b * b - ((o * o).sum(1) - r * r)
    return np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)


def camera_rays(n, node):
    """n x n pinhole rays from distance 3 towards the node's bounding box."""
    b = node.bbox()
    c = (np.array(b.min) + np.array(b.max)) / 2
    eye = c + np.array([1.7, 1.3, 2.2])
    fwd = (c - eye) / np.linalg.norm(c - eye)
    right = np.cross(fwd, [0, 1, 0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    s = np.linspace(-0.42, 0.42, n)
    u, v = np.meshgrid(s, s)
    d = fwd[None] + u.ravel()[:, None] * right[None] + v.ravel()[:, None] * up[None]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.repeat(eye[None], len(d), axis=0)
    return o, d


def to_ray(o, d):
    return mi.Ray3f(mi.Point3f(*(np.ascontiguousarray(o[:, i], np.float32) for i in range(3))),
                    mi.Vector3f(*(np.ascontiguousarray(d[:, i], np.float32) for i in range(3))))


# ---------------------------------------------------------------- measuring
def run_trace(node, ray, repeats, **opts):
    def once():
        start = time.perf_counter()
        r = mi_sdf.trace(node, ray, **opts)
        dr.eval(r.t, r.hit, r.iterations, r.exhausted)
        dr.sync_thread()
        return time.perf_counter() - start, r
    first, r = once()
    warm = [once()[0] for _ in range(repeats)]
    return r, first, statistics.median(warm)


def reference(node, ray, truth, o, d):
    if truth is not None:
        return truth(o, d)
    r = mi_sdf.trace(node, ray, eps=1e-7, max_iter=8192, method="hart", refine=True)
    t = np.array(r.t, dtype=np.float64)
    return np.where(np.array(r.hit), t, np.inf)


def measure(args):
    rows = []
    for name, (node, truth, surface_distance) in scenes().items():
        o, d = camera_rays(args.res, node)
        ray = to_ray(o, d)
        t_ref = reference(node, ray, truth, o, d)
        b = node.bbox()
        size = float(np.linalg.norm(np.array(b.max) - np.array(b.min)))
        for sname, opts in STRATEGIES.items():
            for eps in EPS:
                # relative eps is an angle: match it to the absolute one at t ~ 3
                e = eps / 3.0 if opts.get("relative") else eps
                r, first, warm = run_trace(node, ray, args.repeats, eps=e, max_iter=1024, **opts)
                t = np.array(r.t, dtype=np.float64)
                hit, it = np.array(r.hit), np.array(r.iterations)
                ref_hit = np.isfinite(t_ref)
                both = hit & ref_hit
                err = np.abs(t[both] - t_ref[both]) / size
                # A false hit is a reported hit farther from the true surface
                # than the threshold allows (measured where the distance is
                # known analytically). A hit where the reference misses but
                # within eps of the surface (a silhouette graze) is a hit by
                # the definition of eps: counted apart as eps_grazes.
                if surface_distance is not None and hit.any():
                    p = o[hit] + d[hit] * t[hit][:, None]
                    tol = np.maximum(e * t[hit] if opts.get("relative") else e,
                                     8 * 2.0 ** -24 * (np.abs(o[hit]).max(1) + t[hit]))
                    false_hit = float((surface_distance(p) > 1.01 * tol + 1e-6).sum() / len(o))
                else:
                    false_hit = float("nan")
                rows.append({
                    "scene": name, "strategy": sname, "eps": eps, "eps_over_size": eps / size,
                    "mean_iter": float(it.mean()), "p95_iter": float(np.percentile(it, 95)),
                    "ns_per_ray": warm / len(o) * 1e9, "first_call_s": first,
                    "median_err": float(np.median(err)) if len(err) else 0.0,
                    "p99_err": float(np.percentile(err, 99)) if len(err) else 0.0,
                    "false_hit": false_hit,
                    "eps_grazes": float((hit & ~ref_hit).mean()),
                    "false_miss": float((~hit & ref_hit).mean()),
                    "exhausted": float(np.array(r.exhausted).mean()),
                })
            print(f"  {name:12s} {sname:18s} done", file=sys.stderr)
    return rows


# ------------------------------------------------------------------ figures
def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _finish_line_plot(fig, ax, path, xlabel, ylabel, title):
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7, title=title)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    _pyplot().close(fig)


def plot_pareto(rows, path):
    plt = _pyplot()
    names = ["sphere", "box", "csg_part", "deep_csg", "smooth", "twist", "thin_plates",
             "wedge_20"]
    fig, axes = plt.subplots(2, 4, figsize=(16, 7.5))
    for ax, name in zip(axes.ravel(), names):
        for sname in STRATEGIES:
            pts = [(r["ns_per_ray"], max(r["p99_err"], 1e-9)) for r in rows
                   if r["scene"] == name and r["strategy"] == sname]
            if pts:
                x, y = zip(*pts)
                ax.loglog(x, y, "o-", label=sname, ms=3)
        ax.set_title(name)
        ax.set_xlabel("time per ray (ns)")
        ax.set_ylabel("99th pct hit error / scene size")
        ax.axhline(1e-4, color="grey", lw=0.8, ls="--")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def wedge_iterations(path, deltas=np.logspace(-4, -0.5, 24)):
    """Iterations of rays that pass the wedge's edge at distance delta, for
    each wedge angle: the slowdown the paper attributes to max-based bounds
    (hart, solid lines), and ray-CSG, which has no such bound (dashed)."""
    fig, ax = _pyplot().subplots(figsize=(6, 4))
    out = {}
    for a in WEDGE_ANGLES:
        node, _ = wedge(a)
        # Rays along -y, parallel to the wedge's bisector at distance delta
        # from it: they pass the apex at distance delta, then enter the wedge.
        o = np.stack([deltas, np.full_like(deltas, 0.99), np.zeros_like(deltas)], axis=1)
        d = np.tile([0.0, -1.0, 0.0], (len(deltas), 1))
        for method in ("hart", "csg"):
            r = mi_sdf.trace(node, to_ray(o, d), eps=1e-4, max_iter=4096, method=method)
            out[a, method] = np.array(r.iterations)
        hart, = ax.semilogx(deltas, out[a, "hart"], "-", label=f"{a}°")
        ax.semilogx(deltas, out[a, "csg"], "--", color=hart.get_color())
    _finish_line_plot(fig, ax, path, "distance of the ray from the edge",
                      "evaluations (eps=1e-4; hart solid, csg dashed)", "wedge angle")
    return out


def bound_ratio(path):
    """q = f(p) / true distance around the edge of each wedge (2D cross-section)."""
    fig, ax = _pyplot().subplots(figsize=(6, 4))
    phis = np.linspace(0, 2 * np.pi, 721)[:-1]
    result = {}
    for a in WEDGE_ANGLES:
        node, _ = wedge(a)
        p = np.stack([0.3 * np.sin(phis), 0.3 * np.cos(phis), np.zeros_like(phis)], axis=1)
        f = np.array(node.eval(mi.Point3f(*(p[:, i].astype(np.float32) for i in range(3)))),
                     dtype=np.float64)
        # Exact distance to the 2D wedge boundary (two rays from the apex).
        half = math.radians(a) / 2
        s = np.linspace(0, 1.0, 20001)
        dirs = [(math.sin(half), -math.cos(half)), (-math.sin(half), -math.cos(half))]
        bound = np.concatenate([np.outer(s, dd) for dd in dirs])
        dist = np.sqrt(((p[:, None, :2] - bound[None]) ** 2).sum(-1)).min(1)
        q = np.where(f > 0, f / np.maximum(dist, 1e-12), np.nan)
        result[a] = float(np.nanmin(q))
        ax.plot(np.degrees(phis), q, label=f"{a}°")
    _finish_line_plot(fig, ax, path, "direction around the edge (degrees, 0 = away from the wedge)",
                      "q = f / true distance (outside)", "wedge angle")
    return result


def heatmaps(path, res):
    """Iteration counts of the CSG scenes' camera rays, one column per strategy."""
    plt = _pyplot()
    sc = scenes()
    names = ["csg_part", "deep_csg"]
    fig, axes = plt.subplots(len(names), len(STRATEGIES), figsize=(3 * len(STRATEGIES), 6))
    for row, name in enumerate(names):
        node = sc[name][0]
        o, d = camera_rays(res, node)
        ray = to_ray(o, d)
        for col, (sname, opts) in enumerate(STRATEGIES.items()):
            r = mi_sdf.trace(node, ray, eps=1e-4 / 3 if opts.get("relative") else 1e-4,
                             max_iter=1024, **opts)
            img = np.array(r.iterations).reshape(res, res)[::-1]
            ax = axes[row, col]
            im = ax.imshow(img, cmap="inferno", vmin=0, vmax=64)
            ax.set_title(f"{name}: {sname}\nmean {img.mean():.1f}", fontsize=8)
            ax.set_axis_off()
    fig.colorbar(im, ax=axes, fraction=0.02)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _trace_opts(strategy, eps):
    opts = dict(STRATEGIES[strategy])
    # relative eps is an angle: matched to the absolute one at t ~ 3 (as in measure)
    return {**opts, "eps": eps / 3.0 if opts.get("relative") else eps, "max_iter": 1024}


def paired_time_ratio(node, ray, a, b, rounds=7, repeats=3):
    """Median (and range) over interleaved rounds of time(a) / time(b): the
    machine's noise hits both alike within a round."""
    median, ratios = paired_ratios(lambda: run_trace(node, ray, repeats, **a)[2],
                                   lambda: run_trace(node, ray, repeats, **b)[2], rounds)
    return median, min(ratios), max(ratios)


def summary(rows, res):
    """Per scene and strategy: the largest (cheapest) eps whose 99th-percentile
    hit error is below 1e-4 of the scene size, with no false hit and at most
    0.1 % false misses."""
    print(f"\n{'scene':12s} {'strategy':18s} {'eps':>7s} {'eps/size':>8s} {'mean it':>8s} {'p95 it':>7s} "
          f"{'ns/ray':>8s} {'p99 err':>9s} {'f.miss':>6s}")
    best = {}
    for r in rows:
        ok = r["p99_err"] < 1e-4 and r["false_miss"] <= 1e-3 and not r["false_hit"] > 0
        key = (r["scene"], r["strategy"])
        if ok and (key not in best or r["eps"] > best[key]["eps"]):
            best[key] = r
    for (scene, strategy), r in sorted(best.items()):
        print(f"{scene:12s} {strategy:18s} {r['eps']:7.0e} {r['eps_over_size']:8.1e} {r['mean_iter']:8.1f} "
              f"{r['p95_iter']:7.0f} {r['ns_per_ray']:8.1f} {r['p99_err']:9.1e} "
              f"{r['false_miss']:6.3f}")
    print("\ntargets, at the cheapest eps each strategy needs for that error (iterations in "
          "whole-tree evaluations; time: median ratio of 7 interleaved rounds):")
    sc = scenes()
    for scene in ("csg_part", "deep_csg", "wedge_5", "wedge_20", "sphere", "box", "thin_plates"):
        hart = best.get((scene, "hart"))
        if hart is None:
            continue
        others = [(r["mean_iter"], s, r) for (sc_, s), r in best.items()
                  if sc_ == scene and s != "hart"]
        it, name, r = min(others)
        node = sc[scene][0]
        ray = to_ray(*camera_rays(res, node))
        ratio, lo, hi = paired_time_ratio(node, ray, _trace_opts(name, r["eps"]),
                                          _trace_opts("hart", hart["eps"]))
        print(f"  {scene:11s} best {name:16s}: {hart['mean_iter'] / max(it, 1e-9):5.2f}x fewer "
              f"iterations than hart, time per ray {ratio:.2f} of hart's ({lo:.2f}-{hi:.2f})")
    thin = [r for r in rows if r["scene"] == "thin_plates"]
    print(f"\nthin plates, over all strategies and eps: max false-hit rate "
          f"{max(r['false_hit'] for r in thin):.4f}, max false-miss (tunnelling) rate "
          f"{max(r['false_miss'] for r in thin):.4f}, max eps-graze rate "
          f"{max(r['eps_grazes'] for r in thin):.4f}")
    return best


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--res", type=int, default=256, help="rays per scene: res x res")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true",
                    help="128x128 rays, 3 repeats, into out/accuracy_vs_time/ unless --out says")
    ap.add_argument("--out", default=None,
                    help="folder of the table and plots (default: benchmarks/results, the "
                         "committed ones; a quick run leaves them alone)")
    ap.add_argument("--variant", default="llvm_ad_rgb")
    args = ap.parse_args()
    if args.quick:
        args.res, args.repeats = 128, 3
    if args.out is None:
        here = os.path.dirname(os.path.abspath(__file__))
        args.out = (os.path.join(here, "..", "out", "accuracy_vs_time") if args.quick
                    else os.path.join(here, "results"))
    mi.set_variant(args.variant)
    os.makedirs(args.out, exist_ok=True)
    rows = measure(args)
    with open(os.path.join(args.out, "accuracy_vs_time.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    summary(rows, args.res)
    plot_pareto(rows, os.path.join(args.out, "pareto.png"))
    it = wedge_iterations(os.path.join(args.out, "wedge_iterations.png"))
    for method in ("hart", "csg"):
        print(f"\nwedge, {method}: evaluations of a ray passing 1e-4 from the edge:",
              {a: round(float(v[0]), 2) for (a, m), v in it.items() if m == method})
    q = bound_ratio(os.path.join(args.out, "bound_ratio.png"))
    print("wedge: smallest q = f / distance outside, by angle:",
          {a: round(v, 3) for a, v in q.items()})
    heatmaps(os.path.join(args.out, "heatmaps.png"), 160)
    print(f"\nwrote {args.out}/accuracy_vs_time.csv, pareto.png, wedge_iterations.png, "
          f"bound_ratio.png, heatmaps.png")


if __name__ == "__main__":
    main()
