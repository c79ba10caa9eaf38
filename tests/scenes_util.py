"""Small comparison scenes: the same camera, lights and BSDF around either an
SDF or Mitsuba's analytic counterpart; rendering them, and reading the
kernels a render generates."""

import re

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


def kernel_ir(scene, integrator=None):
    """The IR text of the JIT kernels that one render of ``scene`` launches
    (Dr.Jit's kernel history). In the LLVM backend's IR a symbolic loop shows
    as ``Symbolic loop: <label>`` (see :func:`loops`), a virtual call as
    ``Call: <Class>::<method>()`` and an Embree ray query as ``Ray trace``."""
    was = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clear
        dr.eval(mi.render(scene, integrator=integrator, spp=1, seed=0))
        history = dr.kernel_history([dr.KernelType.JIT])
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, was)
    return "\n".join(k["ir"].getvalue() for k in history)


def loops(ir, conditionals=False):
    """The labels of the symbolic loops (and with ``conditionals``, of the
    symbolic conditionals) in kernel ``ir``: exact names, so that
    ``sphere_trace_hart`` is not mistaken for ``sphere_trace_hart_two_sided``."""
    kinds = "loop|conditional" if conditionals else "loop"
    return set(re.findall(rf"Symbolic (?:{kinds}): (.+?)\s*$", ir, flags=re.MULTILINE))
