"""Crease-heavy parts whose gradients the tests check against finite
differences and benchmarks/gradient_accuracy.py measures at two bands:
the scenes, the per-seed estimates and their ratio."""

import drjit as dr
import mitsuba as mi
import numpy as np

import mi_sdf
import test_differentiable as td


#: An area light to the side of the bore, above the part.
BORE_LIGHT = {"type": "rectangle",
              "to_world": td.T().translate([-1.2, 2.0, 0.8]).rotate([1, 0, 0], 90),
              "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 3.0}}}

#: Crease-heavy parts (name: part, key, value, FD step, scene arguments):
#: a box turned 30° about (1, 1, 1) minus a sphere that leaves only the
#: box's frame, under the sun (rays pass the silhouettes of two bars
#: within the band; the frame thins as the radius grows, so the central
#: difference takes a small step); a blind bore (a capped cylinder cut from
#: the top of a rounded box) seen from above under an area light (the
#: bore's bottom rim is the capped cylinder's own crease).
CREASES = {
    "frame left of a box by a sphere, sun": (
        mi_sdf.box((0.6, 0.6, 0.6)).rotate((1, 1, 1), 30) - mi_sdf.sphere(0.8),
        "obj.root.1.radius", 0.8, 0.005, {}),
    "radius of a blind bore seen from above, area light": (
        mi_sdf.rounded_box((0.6, 0.3, 0.6), 0.1) - mi_sdf.capped_cylinder(0.25, 0.3,
                                                                          center=(0, 0.3, 0)),
        "obj.root.1.radius", 0.25, 0.01,
        {"sun": False, "extra": {"light": BORE_LIGHT}, "origin": (0.05, 4.0, 0.1)}),
}


def per_seed(sc, key, x0, h, seeds, fd_seeds=4):
    """(reverse-mode gradients, one per seed; central differences, one
    per seed of 1024 spp, the same seed on both sides)."""
    params = mi.traverse(sc)
    ad = []
    for s in range(seeds):
        x = mi.Float(x0)
        dr.enable_grad(x)
        params[key] = x
        params.update()
        dr.backward(td.loss(mi.render(sc, params, spp=256, seed=s, seed_grad=s + 100)))
        ad.append(dr.grad(x)[0])
    sides = []
    for x in (x0 - h, x0 + h):
        params[key] = x
        params.update()
        sides.append(np.array([td.loss(mi.render(sc, spp=1024, seed=s)).array[0]
                               for s in range(fd_seeds)]))
    params[key] = x0
    params.update()
    return np.array(ad), (sides[1] - sides[0]) / (2 * h)


def ratio(ad, fd):
    """AD / FD of the means, and its standard error (the two estimates'
    standard errors combined)."""
    r = ad.mean() / fd.mean()
    rel = [x.std(ddof=1) / np.sqrt(len(x)) / abs(x.mean()) for x in (ad, fd)]
    return r, abs(r) * float(np.hypot(*rel))
