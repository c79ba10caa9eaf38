"""Small comparison scenes: the same camera, lights and BSDF around either an
SDF or Mitsuba's analytic counterpart; rendering them, and noting which
loops, conditionals and Mitsuba queries a render records."""

import contextlib
import dataclasses

import drjit as dr
import mitsuba as mi
import numpy as np

BSDFS = {
    "diffuse": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.4, 0.2]}},
    "roughconductor": {"type": "roughconductor", "material": "Au", "alpha": 0.2},
    "dielectric": {"type": "dielectric", "int_ior": 1.5},
}


def studio(obj, integrator="sdf_path", size=48, spp=32, max_depth=6, extra=None, rr_depth=None):
    T = mi.ScalarTransform4f
    scene = {
        "type": "scene",
        "integrator": {"type": integrator, "max_depth": max_depth,
                       **({} if rr_depth is None else {"rr_depth": rr_depth})},
        "sensor": {
            "type": "perspective", "fov": 35,
            "to_world": T().look_at(origin=[0.8, 1.6, 4.2], target=[0, 0, 0], up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": size, "height": size,
                     "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": spp},
        },
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.3, 0.35, 0.4]}},
        "light": {"type": "rectangle",
                  "to_world": T().translate([1.0, 3.0, 1.0]).rotate([1, 0, 0], 90).scale(0.8),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [8, 8, 8]}}},
        "floor": {"type": "rectangle",
                  "to_world": T().translate([0, -1.0, 0]).rotate([1, 0, 0], -90).scale(6),
                  "bsdf": {"type": "diffuse"}},
    }
    if obj is not None:
        scene["obj"] = obj
    scene.update(extra or {})
    return mi.load_dict(scene)


def render(scene, seed, spp=None):
    return np.array(mi.render(scene, seed=seed, spp=spp or 0), dtype=np.float64)


def blocks(img, k=4):
    h, w, c = img.shape
    return img[:h // k * k, :w // k * k].reshape(h // k, k, w // k, k, c).mean(axis=(1, 3))


def noise_ratio(test, ref_a, ref_b, cap=0.99):
    """Mean |test - ref_a| over 4x4 blocks, in units of the Monte Carlo noise
    |ref_b - ref_a| of two independent reference renders: about 1 when test
    and reference agree in expectation, larger when they differ. Every block
    counts, silhouettes included (where geometric error shows); each block's
    difference is capped at the ``cap`` quantile of the reference's own
    block noise, so that a few fireflies (rough metal reflecting a small
    light) do not decide it, while a systematic error over many blocks
    still does."""
    noise = np.abs(blocks(ref_b) - blocks(ref_a))
    limit = np.quantile(noise, cap)
    return (np.minimum(np.abs(blocks(test) - blocks(ref_a)), limit).mean()
            / np.minimum(noise, limit).mean())


#: Mitsuba's methods whose calls :func:`recording` notes: Embree's ray
#: queries, emitter sampling, and the media's and phase functions' virtual calls.
RECORDED_CALLS = (("Scene", "ray_intersect"), ("Scene", "ray_intersect_preliminary"),
                  ("Scene", "ray_test"), ("Scene", "sample_emitter_direction"),
                  ("MediumPtr", "sample_interaction"), ("PhaseFunctionPtr", "sample"))


@dataclasses.dataclass
class Recording:
    """What the code run under :func:`recording` put into its kernels:
    the labels of its symbolic loops and conditionals (``dr.while_loop``,
    ``dr.if_stmt``: a ``while``/``if`` under ``@dr.syntax`` too), those
    recorded inside each loop's body (``inside[label]``: what runs in that
    loop's kernel), and its calls of :data:`RECORDED_CALLS` as
    (``"Class.method"``, Embree's coherence hint: True or False as a
    literal, ``"by lane"`` for a mask)."""
    loops: set = dataclasses.field(default_factory=set)
    conditionals: set = dataclasses.field(default_factory=set)
    inside: dict = dataclasses.field(default_factory=dict)
    calls: list = dataclasses.field(default_factory=list)

    def called(self, name):
        return [hint for method, hint in self.calls if method == name]


def _coherence(method, args, kwargs):
    """The ``coherent`` argument of a ray query: ``ray_intersect(ray,
    flags, coherent, active)``, ``ray_test(ray, coherent, active)``; the
    overloads without it (``(ray, active)``) are incoherent."""
    position = {"ray_intersect": 2, "ray_intersect_preliminary": 2, "ray_test": 1}.get(method)
    if position is None:
        return None
    coherent = kwargs.get("coherent", args[position] if len(args) >= 3 else False)
    if isinstance(coherent, bool):
        return coherent
    return bool(coherent[0]) if coherent.state == dr.VarState.Literal else "by lane"


@contextlib.contextmanager
def recording():
    """Note what the code in the ``with`` block records (a :class:`Recording`):
    Dr.Jit's loop and conditional constructs and Mitsuba's methods are
    wrapped for the block's duration, and called through unchanged."""
    found, saved, enclosing = Recording(), [], []

    def wrap(owner, name, note, nests=False):
        real = getattr(owner, name)
        saved.append((owner, name, real))

        def noted(*args, **kwargs):
            note(args, kwargs)
            if not nests:
                return real(*args, **kwargs)
            enclosing.append(kwargs.get("label"))
            try:
                return real(*args, **kwargs)  # (which traces the body)
            finally:
                enclosing.pop()
        setattr(owner, name, noted)

    def construct(labels):
        def note(args, kwargs):
            labels.add(kwargs.get("label"))
            for outer in enclosing:
                found.inside.setdefault(outer, set()).add(kwargs.get("label"))
        return note
    wrap(dr, "while_loop", construct(found.loops), nests=True)
    wrap(dr, "if_stmt", construct(found.conditionals))
    for cls, name in RECORDED_CALLS:
        wrap(getattr(mi, cls), name, lambda a, k, name=f"{cls}.{name}": found.calls.append(
            (name, _coherence(name.split(".")[1], a[1:], k))))
    try:
        yield found
    finally:
        for owner, name, real in reversed(saved):
            setattr(owner, name, real)


def recorded(scene, integrator=None):
    """The :class:`Recording` of one render of ``scene`` (one sample per
    pixel), its kernels evaluated."""
    with recording() as found:
        dr.eval(mi.render(scene, integrator=integrator, spp=1, seed=0))
    return found
