"""Gradient efficiency of sdf_prb against Mitsuba's prb_projective: the
variance of a sphere's translation gradient times the time of one gradient
pass, on the same scene with the same loss.

The scene: a sphere of radius 0.5 lit by an area light to its side and a
dim sky, whose silhouette (against the sky) and shading move with it; the
loss is the mean of the image weighted by a ramp across it. (No floor: of
the sphere's shadow on a floor, prb_projective's indirect term brought
nothing at max_depth 2, and its gradient came out about twice the finite
difference.) Three renderers of the same sphere, moved along x:

- ``sdf_prb`` on an SDF sphere (``mi_sdf.sphere(0.5).translate(...)``),
- ``prb_projective`` on Mitsuba's ``sphere`` (its ``to_world``),
- ``prb_projective`` on a mesh sphere (an icosphere, its vertex positions).

Each is run for ``--seeds`` gradient passes (forward render with the
parameter attached, loss, ``dr.backward``); a pass's time is the median of
them after a warm-up pass, wall and CPU time. Printed per renderer: the mean gradient, its
standard error, a central finite difference of its own primal renders (same
seeds on both sides), the median time per pass, and variance x time; then
sdf_prb's variance x time over each of the others' (below 1: sdf_prb is
more efficient).

    .venv/bin/python benchmarks/gradient_efficiency.py [--seeds 16] [--spp 16] [--size 32]
    PYTHONPATH=<checkout> .venv/bin/python benchmarks/gradient_efficiency.py --cases
"""

import argparse
import os
import statistics
import sys
import time

import drjit as dr
import mitsuba as mi
import numpy as np

mi.set_variant("llvm_ad_rgb")

import mi_sdf  # noqa: E402

T = mi.ScalarTransform4f
RADIUS = 0.5
BSDF = {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.6}}
#: The renderers compared (sdf_prb's variance x time over each other's).
KINDS = ("sdf_prb", "prb_projective, sphere", "prb_projective, mesh")


def icosphere():
    """A mesh sphere of RADIUS about the origin (trimesh's icosphere, 2562
    vertices), as a PLY file in a temporary folder."""
    import tempfile

    import trimesh
    path = os.path.join(tempfile.mkdtemp(), "icosphere.ply")
    trimesh.creation.icosphere(subdivisions=4, radius=RADIUS).export(path)
    return {"type": "ply", "filename": path, "bsdf": BSDF, "face_normals": False}


def scene(kind, size):
    """(scene, parameter key, x -> the key's value with the sphere moved by
    x along the x axis) of renderer ``kind`` (one of ``KINDS``)."""
    if kind == "sdf_prb":
        integrator = {"type": "sdf_prb", "max_depth": 2}
        ball = {**mi_sdf.sphere(RADIUS).translate((0, 0, 0)).to_dict(), "bsdf": BSDF}
    else:
        integrator = {"type": "prb_projective", "max_depth": 2, "guiding": "grid"}
        ball = {"type": "sphere", "radius": RADIUS, "bsdf": BSDF} \
            if kind == "prb_projective, sphere" else icosphere()
    sc = mi.load_dict({
        "type": "scene", "integrator": integrator,
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": T().look_at(origin=[0.3, 1.6, 3.5], target=[0, -0.2, 0],
                                           up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": size, "height": size,
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent"}},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 0.1}},
        "light": {"type": "rectangle",
                  "to_world": T().translate([1.0, 1.2, 0.6]).rotate([1, 0, 0], 90).scale(0.4),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 30.0}}},
        "ball": ball,
    })
    if kind == "sdf_prb":
        return sc, "ball.root.to_world", \
            lambda x: mi.Transform4f().translate(mi.Vector3f(x, 0.0, 0.0))
    if kind == "prb_projective, sphere":  # (its to_world carries the radius)
        return sc, "ball.to_world", lambda x: mi.Transform4f().translate(
            mi.Vector3f(x, 0.0, 0.0)) @ mi.Transform4f().scale(RADIUS)
    rest = dr.unravel(mi.Point3f, mi.Float(mi.traverse(sc)["ball.vertex_positions"]))
    return sc, "ball.vertex_positions", \
        lambda x: dr.ravel(rest + mi.Vector3f(x, 0.0, 0.0))


def loss(img, size):
    """The mean of the image weighted by a ramp across it (0.5 to 1.5), so
    that the sphere moving sideways changes it."""
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / size
    w = 0.5 + x + 0.0 * y
    return dr.mean(img * mi.TensorXf(np.repeat(w[..., None], 3, axis=2).astype(np.float32)),
                   axis=None)


def gradients(sc, key, make, x0, seeds, spp, loss_of):
    """(gradient per seed; median seconds per pass, wall and CPU (all of
    Dr.Jit's threads: steadier on a shared machine), after a warm-up pass)."""
    params = mi.traverse(sc)
    grads, wall, cpu = [], [], []
    for s in [-1] + list(range(seeds)):
        x = mi.Float(x0)
        dr.enable_grad(x)
        params[key] = make(x)
        params.update()
        start, start_cpu = time.perf_counter(), time.process_time()
        dr.backward(loss_of(mi.render(sc, params, spp=spp, seed=s + 1, seed_grad=s + 1001)))
        g = dr.grad(x)[0]
        if s >= 0:
            wall.append(time.perf_counter() - start)
            cpu.append(time.process_time() - start_cpu)
            grads.append(g)
    params[key] = make(mi.Float(x0))
    params.update()
    return np.array(grads), statistics.median(wall), statistics.median(cpu)


def finite_difference(sc, key, make, spp, size, h=0.01, seeds=2):
    params = mi.traverse(sc)
    sides = []
    for x in (-h, h):
        params[key] = make(mi.Float(x))
        params.update()
        sides.append(np.mean([loss(mi.render(sc, spp=spp, seed=s), size).array[0]
                              for s in range(seeds)]))
    params[key] = make(mi.Float(0.0))
    params.update()
    return (sides[1] - sides[0]) / (2 * h)


def cases(seeds, spp):
    """``--cases``: sdf_prb's variance x time on the cases of
    tests/test_differentiable.py and the crease-heavy parts of
    tests/crease_scenes.py (their 24x24 scenes and loss), to compare checkouts:
    run it in each (``PYTHONPATH=<checkout>``), in turn."""
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
    import crease_scenes as tc
    import test_differentiable as td
    runs = {name: (td.scene(part, sun=sun, **({"origin": camera[0]} if camera else {})),
                   key, make, x0)
            for name, (part, key, make, x0, _h, sun, *camera) in td.CASES.items()}
    runs.update({name: (td.scene(part, **extra), key, lambda x: x, x0)
                 for name, (part, key, x0, _h, extra) in tc.CREASES.items()})
    print(f"{'case':66} {'gradient':>9} {'variance':>10} {'s/pass':>7} {'CPU s':>7} "
          f"{'var x CPU s':>11}")
    for name, (sc, key, make, x0) in runs.items():
        g, wall, cpu = gradients(sc, key, make, x0, seeds, spp, td.loss)
        print(f"{name:66} {g.mean():9.4f} {g.var(ddof=1):10.3e} {wall:7.3f} {cpu:7.3f} "
              f"{g.var(ddof=1) * cpu:11.3e}", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=16)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--size", type=int, default=32)
    ap.add_argument("--cases", action="store_true",
                    help="sdf_prb alone, on the gradient tests' cases (see cases())")
    args = ap.parse_args()
    if args.cases:
        return cases(args.seeds, args.spp)
    mi.set_log_level(mi.LogLevel.Error)  # (prb_projective's sample_border advice)
    rows = {}
    print(f"{'renderer':24} {'gradient':>9} {'± s.e.':>8} {'FD':>9} {'s/pass':>7} {'CPU s':>7} "
          f"{'var x CPU s':>11}")
    for kind in KINDS:
        sc, key, make = scene(kind, args.size)
        g, wall, cpu = gradients(sc, key, make, 0.0, args.seeds, args.spp,
                                 lambda img: loss(img, args.size))
        fd = finite_difference(sc, key, make, 1024, args.size)
        rows[kind] = (g.var(ddof=1) * wall, g.var(ddof=1) * cpu)
        print(f"{kind:24} {g.mean():9.4f} {g.std(ddof=1) / np.sqrt(len(g)):8.4f} {fd:9.4f} "
              f"{wall:7.3f} {cpu:7.3f} {rows[kind][1]:11.3e}", flush=True)
    for kind in KINDS[1:]:
        print(f"sdf_prb / {kind}: variance x time {rows['sdf_prb'][0] / rows[kind][0]:.3f} "
              f"(CPU time {rows['sdf_prb'][1] / rows[kind][1]:.3f})")


if __name__ == "__main__":
    main()
