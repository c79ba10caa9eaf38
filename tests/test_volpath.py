"""sdf_volpath: media inside and around SDF shapes, against Mitsuba's own
``volpath`` rendering Mitsuba's analytic ``sphere``, within Monte Carlo
noise measured from the renders themselves."""

import functools

import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from scenes_util import blocks, recorded, studio


T = mi.ScalarTransform4f
SIZE, SEEDS, SPP = 24, 16, 32

#: Absorbing and scattering, different in each channel (coloured).
HAZE = {"type": "homogeneous", "sigma_t": {"type": "rgb", "value": [0.3, 0.6, 1.0]},
        "scale": 2.0, "albedo": {"type": "rgb", "value": [0.9, 0.7, 0.5]}}
GLASS = {"type": "dielectric", "int_ior": 1.5}
NULL = {"type": "null"}
BSDFS = {"glass": GLASS, "null": NULL,
         "rough_glass": {"type": "roughdielectric", "int_ior": 1.5, "alpha": 0.5}}


def smoke(scale=4.0):
    """A heterogeneous medium: a density blob on a 16³ grid filling [-1, 1]³
    (not zero at the unit sphere that holds it: what lies outside the
    sphere must not count)."""
    x = np.linspace(-1.0, 1.0, 16)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    density = (0.3 + np.clip(1.0 - np.sqrt(X * X + Y * Y + Z * Z), 0.0, None)) * \
        (1.2 + np.sin(4.0 * X) * np.cos(3.0 * Y))
    grid = mi.VolumeGrid(density[..., None].astype(np.float32))
    return {"type": "heterogeneous", "scale": scale,
            "sigma_t": {"type": "gridvolume", "grid": grid,
                        "to_world": T().translate([-1, -1, -1]).scale(2)},
            "albedo": {"type": "rgb", "value": [0.9, 0.7, 0.5]}}


#: A thin fog around the sphere: filling a null sphere of radius 2.5 that
#: holds the sphere, the floor beneath it and not the camera nor the light.
THIN_FOG = {"type": "homogeneous", "sigma_t": 0.15, "albedo": 0.8}


def sphere_scene(sdf, integrator, bsdf, interior, radius=1.0, in_fog=False, spp=SPP,
                 method="auto"):
    """An SDF sphere (traced by ``method``) or Mitsuba's ``sphere`` with
    ``bsdf`` around the medium ``interior``; ``in_fog``: itself inside
    THIN_FOG (its exterior)."""
    shape = mi_sdf.sphere(radius=radius).to_dict(method=method) if sdf else \
        {"type": "sphere", "radius": radius}
    shape.update(bsdf=bsdf, interior=interior)
    extra = {}
    if in_fog:
        extra = {"thin_fog": THIN_FOG,
                 "fog_volume": {"type": "sphere", "radius": 2.5, "bsdf": NULL,
                                "interior": {"type": "ref", "id": "thin_fog"}}}
        shape["exterior"] = {"type": "ref", "id": "thin_fog"}
    return studio(shape, integrator=integrator, size=SIZE, spp=spp, max_depth=8, extra=extra)


def renders(scene, first_seed):
    return np.stack([blocks(np.array(mi.render(scene, seed=first_seed + k), dtype=np.float64))
                     for k in range(SEEDS)])


def z_scores(test, ref):
    """Per 4x4 block and channel: (mean of the test renders - mean of the
    reference renders) over the standard error of that difference, both
    estimated from the independent renders (seeds) themselves. About N(0, 1)
    where the two agree in expectation."""
    diff = test.mean(axis=0) - ref.mean(axis=0)
    se2 = test.var(axis=0, ddof=1) / len(test) + ref.var(axis=0, ddof=1) / len(ref)
    return diff / np.sqrt(se2 + 1e-12)


#: Bound on mean(z²) over the 108 block-channel values. Measured on the fog
#: scene (seeds 1000-1400 against the reference seeds 1-16): a second set of
#: reference renders scores 0.71-1.14, the SDF sphere 0.79-1.08, a fog 10 %
#: denser 3.5-4.0, a sphere 2 % larger 5.5-6.1. (Below 1 rather than at the
#: Student-t's 1.07: fireflies inflate the variance estimates.)
MAX_MEAN_Z2 = 2.0


def case_scene(case, sdf, integrator, spp=SPP, method="auto"):
    bsdf, interior, in_fog = CASES[case]
    medium = HAZE if interior == "haze" else smoke()
    return sphere_scene(sdf, integrator, BSDFS[bsdf], medium, in_fog=in_fog, spp=spp,
                        method=method)


@functools.lru_cache(maxsize=None)
def reference(case):
    """volpath renders of Mitsuba's sphere (cached: shared by several tests)."""
    return renders(case_scene(case, False, "volpath"), 1)


def mean_z2(test_scene, case):
    return float(np.mean(z_scores(renders(test_scene, 100), reference(case)) ** 2))


#: (bsdf, interior, inside the thin fog) of each comparison: coloured glass
#: (a dielectric around an absorbing, scattering medium); rough coloured
#: glass (emitter sampling from its surface, out of the medium); fog in a
#: null BSDF (an index-matched boundary); a heterogeneous grid medium in a
#: null BSDF inside the thin fog (the sphere's exterior medium).
CASES = {"coloured_glass": ("glass", "haze", False), "rough_glass": ("rough_glass", "haze", False),
         "fog_in_null": ("null", "haze", False), "smoke_in_fog": ("null", "smoke", True)}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.slow
def test_sdf_media_match_volpath_on_mitsubas_sphere(case):
    assert mean_z2(case_scene(case, True, "sdf_volpath"), case) < MAX_MEAN_Z2


@pytest.mark.parametrize("case,method", [(c, "auto") for c in sorted(CASES)] +
                         [pytest.param("coloured_glass", "hart", marks=pytest.mark.slow),
                          pytest.param("fog_in_null", "hart", marks=pytest.mark.slow)])
def test_sdf_sphere_takes_the_paths_of_mitsubas_sphere(case, method):
    """With the same seed, sdf_volpath draws the same paths through the SDF
    sphere (in closed form, or marched: ``hart``) as through Mitsuba's
    sphere: media entered and left at the same points, the same events.
    Only rays grazing the silhouette (where the two surfaces differ by float
    rounding, or by the tracing eps) may part: a few pixels."""
    a = np.array(mi.render(case_scene(case, False, "sdf_volpath", spp=4), seed=7))
    b = np.array(mi.render(case_scene(case, True, "sdf_volpath", spp=4, method=method),
                           seed=7))
    parted = np.abs(b - a).max(axis=2) > 1e-3
    assert a.mean() > 0.05 and np.mean(parted) < 0.02


@pytest.mark.slow
def test_sdf_area_light_seen_through_fog_matches_volpath():
    """An emitting SDF sphere beside the fog (sampled by plugins/scene/lights.py:
    from surfaces and from scattering events in the fog), against Mitsuba's
    emitting sphere with volpath."""
    def scene(sdf, integrator):
        lamp = mi_sdf.sphere(radius=0.3, center=(1.4, 0.4, 0.6)).to_dict() if sdf else \
            {"type": "sphere", "radius": 0.3, "center": [1.4, 0.4, 0.6]}
        lamp["emitter"] = {"type": "area", "radiance": {"type": "rgb", "value": [6, 5, 4]}}
        fog = {"type": "sphere", "radius": 1.0, "bsdf": NULL, "interior": HAZE}
        return studio(fog, integrator=integrator, size=SIZE, spp=SPP, max_depth=8,
                      extra={"lamp": lamp})
    ref = renders(scene(False, "volpath"), 1)
    test = renders(scene(True, "sdf_volpath"), 100)
    assert np.mean(z_scores(test, ref) ** 2) < MAX_MEAN_Z2


@pytest.mark.parametrize("change", ["denser", "larger"])
@pytest.mark.slow
def test_comparison_detects_a_small_change(change):
    """The statistic fails a fog 10 % denser, or a sphere 2 % larger."""
    if change == "denser":
        test = sphere_scene(True, "sdf_volpath", NULL, {**HAZE, "scale": 2.2})
    else:
        test = sphere_scene(True, "sdf_volpath", NULL, HAZE, radius=1.02)
    assert mean_z2(test, "fog_in_null") > MAX_MEAN_Z2


@pytest.mark.parametrize("case,max_depth,hide", [pytest.param("glass_with_haze", 8, False,
                                                               marks=pytest.mark.slow),
                                                  ("glass_with_haze", 2, True),
                                                  ("no_media", 8, False)])
def test_same_seed_same_image_as_volpath_without_sdfs(case, max_depth, hide):
    """On Mitsuba's own shapes sdf_volpath draws volpath's random numbers in
    volpath's order: the same seed gives the same image, to float rounding.
    (Shadow rays through a homogeneous medium differ by design: sdf_volpath
    evaluates their transmittance in closed form where volpath samples it,
    so those scenes are compared within noise above.)"""
    bsdf, interior = (GLASS, HAZE) if case == "glass_with_haze" else \
        ({"type": "roughplastic", "alpha": 0.2}, None)
    args = ({"bsdf": bsdf, "interior": interior} if interior else {"bsdf": bsdf})
    scene = studio({"type": "sphere", **args}, integrator="volpath", size=SIZE, spp=8)
    a, b = (np.array(mi.render(scene, seed=5, integrator=mi.load_dict(
        {"type": name, "max_depth": max_depth, "hide_emitters": hide})))
        for name in ("volpath", "sdf_volpath"))
    assert a.mean() > 0.05
    np.testing.assert_allclose(b, a, rtol=1e-3, atol=1e-4)


def test_medium_code_only_for_scenes_with_media():
    """A render samples media and phase functions only in a scene with a
    medium."""
    sphere = {**mi_sdf.sphere(radius=1.0).to_dict(), "bsdf": NULL}
    media_calls = ("MediumPtr.sample_interaction", "PhaseFunctionPtr.sample")
    plain = recorded(studio(sphere, integrator="sdf_volpath", size=8))
    assert "sdf_volpath" in plain.loops
    assert not any(plain.called(name) for name in media_calls)
    hazy = recorded(studio({**sphere, "interior": HAZE}, integrator="sdf_volpath", size=8))
    assert all(hazy.called(name) for name in media_calls)


def test_plan_reports_the_media():
    from mi_sdf.plugins.scene.plan import ScenePlan
    sphere = {**mi_sdf.sphere(radius=1.0).to_dict(), "bsdf": NULL}
    plan = ScenePlan(studio({**sphere, "interior": HAZE}, integrator="sdf_volpath", size=8), 8)
    assert len(plan.media) == 1 and plan.homogeneous and not plan.heterogeneous
    assert any("participating media: 1 medium(s) (homogeneous): simulated by sdf_volpath"
               in line for line in plan.explain())
    plan = ScenePlan(studio({**sphere, "interior": smoke()}, integrator="sdf_volpath", size=8), 8)
    assert plan.heterogeneous and not plan.homogeneous
    plan = ScenePlan(studio(sphere, integrator="sdf_volpath", size=8), 8)
    assert plan.media == [] and not plan.medium_emitter_sampling


def test_sdf_shape_carries_its_media():
    scene = studio({**mi_sdf.sphere(radius=1.0).to_dict(), "bsdf": NULL, "interior": HAZE},
                   integrator="sdf_volpath", size=8)
    shape = [s for s in scene.shapes() if hasattr(s, "settings")][0]
    assert shape.is_medium_transition() and shape.interior_medium() is not None
    assert shape.exterior_medium() is None


def test_a_medium_under_another_name_is_refused():
    with pytest.raises(Exception, match="sdf shape 'obj'.*'fog'.*'interior'/'exterior'"):
        studio({**mi_sdf.sphere(radius=1.0).to_dict(), "bsdf": NULL, "fog": HAZE},
               integrator="sdf_volpath", size=8)
