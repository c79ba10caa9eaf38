"""Differentiable rendering with ``sdf_prb``: gradients of rendered images
against finite differences of renders (same seeds), silhouettes, forward
against reverse mode, zero gradients where nothing depends on a parameter,
NaN-freedom, and bad input."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_sdf

T = mi.ScalarTransform4f
SIZE = 24


def scene(node, integrator="sdf_prb", max_depth=2, sun=True, sky=0.1, reflectance=0.6,
          extra=None, origin=(0.5, 1.0, 4)):
    d = {
        "type": "scene",
        "integrator": {"type": integrator, "max_depth": max_depth},
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": T().look_at(origin=list(origin), target=[0, 0, 0],
                                           up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": SIZE, "height": SIZE,
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent"}},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": sky}},
        "obj": {**node.to_dict(), "bsdf": {"type": "diffuse",
                                           "reflectance": {"type": "rgb",
                                                           "value": reflectance}}},
    }
    if sun:
        d["sun"] = {"type": "directional", "direction": [-1, -2, -1],
                    "irradiance": {"type": "rgb", "value": 3.0}}
    d.update(extra or {})
    return mi.load_dict(d)


def weights():
    """A fixed weighting of the image (a ramp), so that moving a part
    sideways changes the loss."""
    y, x = (np.mgrid[0:SIZE, 0:SIZE] + 0.5) / SIZE
    w = (x - 0.5) + 0.3 * (y - 0.5) + 0.5
    return mi.TensorXf(np.repeat(w[..., None], 3, axis=2).astype(np.float32))


def loss(img):
    return dr.mean(img * weights(), axis=None)


def finite_difference(sc, key, make, x0, h, spp=1024, seeds=2):
    """dLoss/dx by central differences, the same seeds on both sides
    (``seeds``: how many from 0, or the seeds)."""
    params = mi.traverse(sc)
    values = []
    for x in (x0 - h, x0 + h):
        params[key] = make(x)
        params.update()
        values.append(np.mean([loss(mi.render(sc, spp=spp, seed=s)).array[0]
                               for s in (range(seeds) if isinstance(seeds, int) else seeds)]))
    params[key] = make(x0)
    params.update()
    return (values[1] - values[0]) / (2 * h)


def reverse_mode(sc, key, make, x0, spp=256, seeds=range(4)):
    """dLoss/dx by dr.backward through mi.render, averaged over seeds."""
    params = mi.traverse(sc)
    grads = []
    for s in seeds:
        x = mi.Float(x0)
        dr.enable_grad(x)
        params[key] = make(x)
        params.update()
        dr.backward(loss(mi.render(sc, params, spp=spp, seed=s, seed_grad=s + 100)))
        grads.append(dr.grad(x)[0])
    params[key] = make(x0)
    params.update()
    return float(np.mean(grads))


def same(x):
    return x


CASES = {
    # name: (part, key, parameter -> scene value, value, FD step, sun[, camera])
    "sphere radius": (mi_sdf.sphere(0.7), "obj.root.radius", same, 0.7, 0.01, True),
    "sphere centre": (mi_sdf.sphere(0.7), "obj.root.center",
                      lambda x: mi.Point3f(x, 0.0, 0.0), 0.0, 0.01, True),
    "radius subtracted in a difference": (
        mi_sdf.box((0.6, 0.6, 0.6)) - mi_sdf.sphere(0.8), "obj.root.1.radius", same, 0.8,
        0.01, False),
    "smooth-union k": (
        mi_sdf.smooth_union(mi_sdf.sphere(0.5, center=(-0.3, 0, 0)),
                            mi_sdf.sphere(0.5, center=(0.3, 0, 0)), k=0.3),
        "obj.root.k", same, 0.3, 0.02, True),
    "plane offset of a chamfer (a crease between two visible faces)": (
        mi_sdf.box((0.6, 0.6, 0.6)) & mi_sdf.plane(normal=(1, 0.3, 1), offset=0.6),
        "obj.root.1.offset", same, 0.6, 0.01, True),
    # (Seen from where three faces show squarely: a face seen nearly
    # edge-on, thinner on screen than the band, is biased.)
    "box centre (edges between visible faces)": (
        mi_sdf.box((0.5, 0.5, 0.5)), "obj.root.center",
        lambda x: mi.Point3f(x, 0.0, 0.0), 0.0, 0.01, True, (2.2, 1.8, 3.0)),
    # (The dent's rim hides the wall below it: just across the rim the
    # camera sees the face, just inside it the wall a few band widths
    # further along the ray, nearly edge-on.)
    "radius of a spherical dent (its rim hides the wall behind)": (
        mi_sdf.box((0.6, 0.6, 0.6)) - mi_sdf.sphere(0.4, center=(0, 0, 0.6)),
        "obj.root.1.radius", same, 0.4, 0.01, True),
    "transform translation": (
        mi_sdf.box((0.5, 0.5, 0.5)).translate((0.1, 0, 0)), "obj.root.to_world",
        lambda x: mi.Transform4f().translate(mi.Vector3f(x, 0.0, 0.0)), 0.1, 0.01, True),
}


#: Seeds of the AD estimate (256 spp each). The boundary terms are noisy: one
#: seed scatters by up to 16 % (the translation), so that a few seeds would
#: pass or fail the 10 % tolerance by the luck of the random numbers; the
#: mean of 16 scatters by 4 % at most. Crease terms are biased by about 5 %
#: (the band lies on one side of the crease: the chamfer and the box centre).
SEEDS = 16

#: Bands other than the default 0.005 (a fraction of the part's size). The
#: band's bias is O(band); at the dent's rim, where the wall just inside is
#: seen nearly edge-on, it is the largest of these cases (AD/FD 0.90 at the
#: default band), so that case runs at half of it.
BANDS = {"radius of a spherical dent (its rim hides the wall behind)": 0.0025}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.slow
def test_gradients_match_finite_differences(case):
    part, key, make, x0, h, sun, *camera = CASES[case]
    sc = scene(part, sun=sun, **({"origin": camera[0]} if camera else {}))
    sc.integrator().band = BANDS.get(case, sc.integrator().band)
    fd = finite_difference(sc, key, make, x0, h)
    ad = reverse_mode(sc, key, make, x0, seeds=range(SEEDS))
    assert abs(fd) > 1e-3  # the case has a gradient to get right
    assert ad == pytest.approx(fd, rel=0.1), (ad, fd)


@pytest.mark.slow
def test_silhouette_only_gradient_comes_from_the_boundary_term():
    """A black sphere on a constant sky, max_depth 1: the image changes only
    through the silhouette. Mitsuba's prb (no visibility terms) gets 0 on
    its analytic sphere; sdf_prb gets the finite difference."""
    sc = scene(mi_sdf.sphere(0.7), max_depth=1, sun=False, sky=1.0, reflectance=0.0)
    fd = finite_difference(sc, "obj.root.radius", same, 0.7, 0.01)
    ad = reverse_mode(sc, "obj.root.radius", same, 0.7)
    assert fd < -0.1
    assert ad == pytest.approx(fd, rel=0.08)

    analytic = mi.load_dict({
        "type": "scene", "integrator": {"type": "prb", "max_depth": 1},
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": T().look_at(origin=[0.5, 1.0, 4], target=[0, 0, 0],
                                           up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": SIZE, "height": SIZE}},
        "sky": {"type": "constant"},
        "obj": {"type": "sphere", "radius": 0.7, "bsdf": {"type": "diffuse",
                                                          "reflectance": {"type": "rgb",
                                                                          "value": 0.0}}}})
    params = mi.traverse(analytic)
    key = "obj.to_world"
    dr.enable_grad(params[key])
    params.update()
    dr.backward(loss(mi.render(analytic, params, spp=16)))
    assert dr.all(dr.grad(params[key]).matrix == 0, axis=None)


def reverse_and_forward(sc, key, make, x0, spp=64):
    """dLoss/dx by dr.backward and by dr.forward, the same seeds."""
    params = mi.traverse(sc)
    out = []
    for mode in ("reverse", "forward"):
        x = mi.Float(x0)
        dr.enable_grad(x)
        params[key] = make(x)
        params.update()
        img = mi.render(sc, params, spp=spp, seed=3, seed_grad=4)
        if mode == "reverse":
            dr.backward(loss(img))
            out.append(dr.grad(x)[0])
        else:
            dr.forward(x)
            out.append(dr.sum(dr.grad(img) * weights(), axis=None).array[0] /
                       dr.prod(img.shape))
    params[key] = make(x0)
    params.update()
    return out


def test_forward_and_reverse_mode_agree():
    part, key, make, x0, _, sun = CASES["radius subtracted in a difference"][:6]
    reverse, forward = reverse_and_forward(scene(part, sun=sun), key, make, x0)
    assert abs(reverse) > 1e-3
    assert forward == pytest.approx(reverse, rel=1e-3)


@pytest.mark.slow
def test_forward_and_reverse_mode_agree_with_two_sdf_shapes():
    """Two sdf shapes, the second's radius: forward mode runs the queries
    over the shapes as a loop, not a dr.switch, through which Dr.Jit could
    not forward-propagate the radius inside the replay's loop (it raised
    "... outside of the current dr.isolate_grad() scope")."""
    part = mi_sdf.box((0.5, 0.5, 0.5)) - mi_sdf.sphere(0.65)
    ball = {**mi_sdf.sphere(0.3, center=(0.9, 0.0, 0.3)).to_dict(),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.7}}}
    sc = scene(part, max_depth=3, extra={"ball": ball, "floor": FLOOR})
    reverse, forward = reverse_and_forward(sc, "ball.root.radius", same, 0.3)
    assert abs(reverse) > 1e-3
    assert forward == pytest.approx(reverse, rel=1e-3)


def test_a_parameter_nothing_sees_has_zero_gradient():
    """The sphere sits behind a wall that fills the view and shadows
    nothing that is seen: its radius changes nothing in the image."""
    wall = {"type": "rectangle", "to_world": T().translate([0.2, 0.4, 2.0]).scale(3.0),
            "bsdf": {"type": "diffuse"}}
    sc = scene(mi_sdf.sphere(0.7), extra={"wall": wall})
    grad = reverse_mode(sc, "obj.root.radius", same, 0.7, spp=64, seeds=(1,))
    assert grad == 0.0


@pytest.mark.slow
def test_bsdf_and_emitter_gradients_on_an_sdf():
    """Gradients reach the SDF's BSDF and the emitters (interior terms)."""
    sc = scene(mi_sdf.box((0.5, 0.5, 0.5)) - mi_sdf.sphere(0.65))
    for key in ("obj.bsdf.reflectance.value", "sky.radiance.value"):
        ad = reverse_mode(sc, key, lambda x: mi.Color3f(x), 0.5 if "bsdf" in key else 0.1)
        fd = finite_difference(sc, key, lambda x: mi.Color3f(x), 0.5 if "bsdf" in key else 0.1,
                               0.05)
        assert abs(fd) > 1e-3
        assert ad == pytest.approx(fd, rel=0.05), key


def reverse_pass(sc, key, make, x0, monkeypatch):
    """One reverse-mode pass (``dr.backward``) of a render of ``sc`` with a
    gradient on ``key``: (what it records, a scenes_util.Recording; how
    often it traced a silhouette band)."""
    from mi_sdf.plugins.scene import boundary
    from scenes_util import recording
    traced = []

    def counted(*args, **kwargs):
        traced.append(1)
        return closest_approach(*args, **kwargs)
    closest_approach = boundary.closest_approach
    params = mi.traverse(sc)
    x = mi.Float(x0)
    dr.enable_grad(x)
    params[key] = make(x)
    params.update()
    try:
        img = mi.render(sc, params, spp=1, seed=0)
        dr.eval(img)
        monkeypatch.setattr(boundary, "closest_approach", counted)
        with recording() as found:
            dr.backward(loss(img))
            dr.eval(dr.grad(x))
    finally:
        monkeypatch.undo()
        params[key] = make(x0)
        params.update()
    return found, len(traced)


def test_boundary_terms_are_traced_only_where_an_sdf_moves(monkeypatch):
    """A gradient of a BSDF alone moves no SDF surface: its reverse pass
    traces no silhouette band, nor records their code. (Dr.Jit would drop
    the kernel code of those all-zero terms, but tracing them costs CPU
    time.) A node parameter brings the bands of the camera, shadow and
    bounce rays back."""
    sc = scene(mi_sdf.box((0.5, 0.5, 0.5)) - mi_sdf.sphere(0.65), max_depth=3)
    found, bands = reverse_pass(sc, "obj.bsdf.reflectance.value",
                                lambda x: mi.Color3f(x), 0.5, monkeypatch)
    assert "sdf_prb (Backward)" in found.loops  # (the replay was read)
    assert bands == 0
    band_code = {"closest_approach", "sdf_prb_incoming_boundary", "sdf_prb_crease_band",
                 "sdf_prb_shadow_boundary"}
    assert not band_code & (found.loops | found.conditionals)
    found, bands = reverse_pass(sc, "obj.root.1.radius", same, 0.65, monkeypatch)
    labels = found.loops | found.conditionals
    assert bands > 0
    assert band_code <= labels, band_code - labels


@pytest.mark.parametrize("record_hits", [True, False])
def test_the_paths_just_inside_silhouettes_are_traced_apart_from_the_replay(
        record_hits, monkeypatch):
    """With the hit record, the primal pass of a derivative pass writes down
    where camera and bounce rays pass a silhouette or a crease, and the
    paths traced just inside them run in a kernel of their own, every lane
    busy, between the primal pass and the replay (traced in the replay's
    loop, each held the other lanes of its SIMD packet). Without the record
    the replay traces them."""
    sc = scene(mi_sdf.box((0.5, 0.5, 0.5)) - mi_sdf.sphere(0.65), max_depth=3)
    sc.integrator().record_hits = record_hits
    found, bands = reverse_pass(sc, "obj.root.1.radius", same, 0.65, monkeypatch)
    assert bands > 0
    replay = found.inside["sdf_prb (Backward)"]
    own = found.inside.get("sdf_prb_band_entries", set())
    assert "sdf_prb_incoming_boundary" in replay and "sdf_prb_inside_ray" in found.loops
    assert ("sdf_prb_inside_ray" in own) == record_hits, found.inside
    assert ("sdf_prb_inside_ray" in replay) != record_hits, found.inside


#: The replays ``gradients_with_and_without_the_hit_record`` compares: the
#: record with its band entries (the paths just inside silhouettes traced in
#: a kernel of their own), the record of hits only (a render with more
#: vertices than it has room for entries), no record.
REPLAYS = ("bands", "hits", False)


def gradients_with_and_without_the_hit_record(sc, keys, mode, monkeypatch, **options):
    """{replay (``REPLAYS``): the gradients of ``keys`` (reverse mode: one
    pass for all) or the gradient image's weighted sum (forward mode, from
    the first key)}."""
    from mi_sdf.plugins.integrators import hit_record
    params = mi.traverse(sc)
    out = {}
    for replay in REPLAYS:
        with monkeypatch.context() as patch:
            if replay == "hits":
                patch.setattr(hit_record, "MAX_BAND_SLOTS", 8)
            elif replay == "bands":  # (the dense kernel in blocks of 64 lanes: entries over several)
                patch.setattr(hit_record, "LLVM_BLOCK", 64)
            integrator = mi.load_dict({"type": "sdf_prb",
                                       "max_depth": sc.integrator().max_depth,
                                       "record_hits": bool(replay), **options})
            for key in keys if mode == "reverse" else keys[:1]:
                dr.enable_grad(params[key])
            params.update()
            img = mi.render(sc, params, integrator=integrator, spp=4, seed=5, seed_grad=6)
            if mode == "reverse":
                dr.backward(loss(img))
                out[replay] = np.concatenate([dr.grad(params[k]).numpy().ravel()
                                              for k in keys])
            else:
                dr.forward(params[keys[0]])
                out[replay] = np.array([dr.sum(dr.grad(img) * weights(), axis=None).array[0]])
            for key in keys:
                dr.disable_grad(params[key])
            params.update()
    return out


def assert_replays_agree(out):
    assert np.all(np.abs(out[False]) > 1e-4), out
    for replay in REPLAYS[:-1]:
        np.testing.assert_allclose(out[replay], out[False], rtol=1e-4, atol=1e-7,
                                   err_msg=f"replay {replay!r}")


@pytest.mark.parametrize("mode, max_depth", [("reverse", 2), ("forward", 4)])
@pytest.mark.slow
def test_a_replay_that_reads_the_recorded_hits_gets_the_gradients_of_one_that_traces(
        max_depth, mode, monkeypatch):
    """The replay rebuilds each vertex from its primal pass's record
    (plugins/integrators/hit_record.py) instead of tracing it again, and reads the
    light of the paths traced just inside silhouettes and across creases
    apart from it: the gradients of a node parameter (interior and boundary
    terms, the emitting part's own light just inside its silhouettes) and
    of a BSDF are those of a replay that traces everything again. (max_depth
    2: the primal pass is unrolled, without a loop; 4: a loop.)"""
    part = mi_sdf.box((0.5, 0.5, 0.5)) - mi_sdf.sphere(0.65)
    # (Emitting, over a floor: the last vertex's hit moves the MIS weight of
    # the light it meets.)
    lamp = {"obj": {**part.to_dict(), "emitter": EMITTER}, "floor": FLOOR}
    sc = scene(part, max_depth=max_depth, extra=lamp)
    out = gradients_with_and_without_the_hit_record(
        sc, ["obj.root.1.radius", "sky.radiance.value"], mode, monkeypatch)
    assert_replays_agree(out)


@pytest.mark.slow
def test_the_hit_record_of_two_sdf_shapes_under_russian_roulette(monkeypatch):
    """Vertices on either of two SDF shapes (the record's placement index
    above 0), paths that Russian roulette ends from their second vertex:
    the replay reading the record gets both shapes' gradients as one that
    traces again."""
    part = mi_sdf.box((0.5, 0.5, 0.5)) - mi_sdf.sphere(0.65)
    ball = {**mi_sdf.sphere(0.3, center=(0.9, 0.0, 0.3)).to_dict(),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.7}}}
    sc = scene(part, max_depth=4, extra={"ball": ball, "floor": FLOOR})
    out = gradients_with_and_without_the_hit_record(
        sc, ["obj.root.1.radius", "ball.root.radius"], "reverse", monkeypatch, rr_depth=1)
    assert_replays_agree(out)


@pytest.mark.slow
def test_the_band_entries_of_an_emitting_dent_that_sees_its_own_rim(monkeypatch):
    """Bounce rays from inside an emitting part's dent pass its rim and,
    just inside, meet its own light, whose share of the boundary term is
    weighted by MIS at the vertex they leave, on the moving dent: the band
    entries keep that vertex's MIS state for the paths traced apart from
    the replay, which get the gradient of a replay that traces them."""
    part = mi_sdf.box((0.6, 0.6, 0.6)) - mi_sdf.sphere(0.4, center=(0, 0, 0.6))
    lamp = {"obj": {**part.to_dict(), "emitter": EMITTER,
                    "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.8}}}}
    sc = scene(part, max_depth=3, sun=False, sky=0.02, extra=lamp)
    out = gradients_with_and_without_the_hit_record(sc, ["obj.root.1.radius"], "reverse",
                                                    monkeypatch)
    assert_replays_agree(out)


@pytest.mark.parametrize("mode, max_depth", [("reverse", 2), ("forward", 4)])
@pytest.mark.slow
def test_the_hit_record_of_a_scene_without_sdfs(mode, max_depth, monkeypatch):
    """No SDF anywhere: the record holds meshes and shadow rays only, and
    the gradients are those of a replay that traces."""
    sc = mi.load_dict({
        "type": "scene", "integrator": {"type": "sdf_prb", "max_depth": max_depth},
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": T().look_at(origin=[0.5, 1.0, 4], target=[0, 0, 0],
                                           up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": SIZE, "height": SIZE,
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent"}},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 0.5}},
        "ball": {"type": "sphere", "radius": 0.7,
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.6}}},
        "floor": FLOOR})
    out = gradients_with_and_without_the_hit_record(
        sc, ["ball.bsdf.reflectance.value", "sky.radiance.value"], mode, monkeypatch)
    assert_replays_agree(out)


def test_a_replay_with_recorded_hits_traces_no_ray(monkeypatch):
    """A reverse pass (BSDF gradient: no boundary terms, whose paths are
    traced) asks the tracer for hits and shadow rays once, in its primal
    pass; without the record its replay asks again."""
    from mi_sdf.plugins.scene import queries
    sc = scene(mi_sdf.box((0.5, 0.5, 0.5)) - mi_sdf.sphere(0.65), max_depth=3)
    params = mi.traverse(sc)
    key = "obj.bsdf.reflectance.value"
    calls = []
    for name in ("ray_intersect", "ray_test"):
        original = getattr(queries.SceneQueries, name)

        def counted(self, *args, _original=original, _name=name, **kwargs):
            calls.append(_name)
            return _original(self, *args, **kwargs)
        monkeypatch.setattr(queries.SceneQueries, name, counted)
    traced = {}
    for record in (True, False, "over its limit"):
        if record == "over its limit":  # (a render too large to record is traced again)
            from mi_sdf.plugins.integrators import hit_record
            monkeypatch.setattr(hit_record, "MAX_RECORDED_SLOTS", 8)
        integrator = mi.load_dict({"type": "sdf_prb", "max_depth": 3,
                                   "record_hits": bool(record)})
        dr.enable_grad(params[key])
        params.update()
        img = mi.render(sc, params, integrator=integrator, spp=1, seed=0)
        dr.eval(img)
        calls.clear()
        dr.backward(loss(img))
        traced[record] = sorted(calls)
        dr.disable_grad(params[key])
        params.update()
    assert traced[True] == ["ray_intersect", "ray_test"]
    assert traced[False] == ["ray_intersect", "ray_intersect", "ray_test", "ray_test"]
    assert traced["over its limit"] == traced[False]


def test_record_hits_must_be_a_boolean():
    with pytest.raises(Exception, match="sdf_prb: parameter .record_hits. must be true or false"):
        mi.load_dict({"type": "sdf_prb", "record_hits": 2})


#: The grazing test's parameters: (key, parameter -> scene value, value,
#: the sign of the loss's derivative: the sphere growing into the box takes
#: lit faces away, the box growing adds them).
GRAZING = (("obj.root.1.radius", same, 0.8, -1.0),
           ("obj.root.0.half_extents", lambda x: mi.Vector3f(x, x, x), 0.6, 1.0))


@pytest.mark.parametrize("emitting", [False, True])
@pytest.mark.parametrize("origin", [[3, 0.05, 0.1], [0.6, 0.61, 4]])
@pytest.mark.slow
def test_gradients_at_grazing_silhouettes_and_csg_edges(origin, emitting):
    """Rays grazing faces and edges (∇f·d -> 0) and CSG creases: a box minus
    a sphere seen edge-on, also emitting over a floor (the bounce rays'
    terms weigh its own emission apart). The gradient image is finite in
    every pixel; the loss's derivative has the finite difference's sign and
    is within a factor 2 of it (a face seen edge-on, thinner on screen than
    the band, biases it by up to a third: see CASES), forward mode's the
    same as reverse mode's."""
    part = mi_sdf.box((0.6, 0.6, 0.6)) - mi_sdf.sphere(0.8)
    lamp = {"obj": {**part.to_dict(), "emitter": EMITTER}, "floor": FLOOR} if emitting else {}
    sc = scene(part, extra={**lamp, "sensor": {
        "type": "perspective", "fov": 35,
        "to_world": T().look_at(origin=origin, target=[0, 0, 0], up=[0, 1, 0]),
        "film": {"type": "hdrfilm", "width": SIZE, "height": SIZE}}})
    params = mi.traverse(sc)
    for key, make, x0, sign in GRAZING:
        value = params[key]
        dr.enable_grad(value)
        params.update()
        img = mi.render(sc, params, spp=8, seed=1)
        dr.forward(value)
        assert np.all(np.isfinite(np.array(dr.grad(img)))), key
        dr.disable_grad(value)
        params.update()
        fd = finite_difference(sc, key, make, x0, 0.01)
        reverse, forward = reverse_and_forward(sc, key, make, x0)
        assert np.sign(fd) == sign and 0.5 < reverse / fd < 2, (key, reverse, fd)
        assert forward == pytest.approx(reverse, rel=1e-3), key


def test_sdf_path_refuses_parameters_with_gradients():
    sc = scene(mi_sdf.sphere(0.7), integrator="sdf_path")
    params = mi.traverse(sc)
    dr.enable_grad(params["obj.root.radius"])
    params.update()
    with pytest.raises(Exception) as error:
        mi.render(sc, params, spp=1)
    chain, e = [], error.value
    while e is not None:
        chain.append(str(e))
        e = e.__cause__
    assert any("sdf_prb" in m and "'obj'" in m for m in chain), chain


def test_a_gradient_on_an_integer_parameter_is_refused_by_key():
    sc = scene(mi_sdf.repeat(mi_sdf.sphere(0.2), spacing=(0.6, 0.6, 0.6)))
    params = mi.traverse(sc)
    dr.enable_grad(params["obj.root.count"])
    with pytest.raises(ValueError, match="'obj.root.count' cannot have a gradient"):
        params.update()


FLOOR = {"type": "rectangle",
         "to_world": T().translate([0, -0.75, 0]).rotate([1, 0, 0], -90).scale(3),
         "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.8}}}


@pytest.mark.parametrize("indirect_boundary", [True, False])
@pytest.mark.slow
def test_gradient_through_interreflection(indirect_boundary):
    """A white sphere just above a white floor, max_depth 4: most of the
    radius's gradient comes from light between the two (the floor seeing
    the sphere's silhouette along bounce rays). Without the bounce rays'
    boundary terms (indirect_boundary=false) AD misses most of it."""
    sc = scene(mi_sdf.sphere(0.7), max_depth=4, reflectance=0.8, extra={"floor": FLOOR})
    sc.integrator().indirect_boundary = indirect_boundary
    fd = finite_difference(sc, "obj.root.radius", same, 0.7, 0.01)
    ad = reverse_mode(sc, "obj.root.radius", same, 0.7)
    assert fd > 0.05  # the interreflection dominates the gradient
    if indirect_boundary:
        assert ad == pytest.approx(fd, rel=0.1), (ad, fd)
    else:
        assert ad < 0.6 * fd, (ad, fd)  # what the bounce rays' terms bring


#: A large rectangular light to the side, close enough that BSDF sampling
#: at the floor takes a good share of it from emitter sampling (MIS).
SIDE_LIGHT = {"type": "rectangle",
              "to_world": T().translate([1.2, 1.2, 0.3]).rotate([1, 0, 0], 90).scale(1.5),
              "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 1.0}}}


@pytest.mark.parametrize("indirect_boundary", [True, False])
@pytest.mark.slow
def test_the_shadow_of_an_area_light_with_and_without_bounce_ray_terms(indirect_boundary):
    """A black sphere's shadow on a floor from an area light (not a delta
    light: both of MIS's strategies reach it). Shadow rays carry their
    boundary term with its MIS weight where bounce rays carry theirs
    (``indirect_boundary``), else whole: either way the gradient matches
    finite differences. (The MIS weight applied without bounce-ray terms
    loses a quarter of it; weight 1 with them counts a quarter twice.)"""
    sc = scene(mi_sdf.sphere(0.4), sun=False, sky=0.02, reflectance=0.0,
               extra={"floor": FLOOR, "light": SIDE_LIGHT})
    sc.integrator().indirect_boundary = indirect_boundary
    fd = finite_difference(sc, "obj.root.radius", same, 0.4, 0.01)
    ad = reverse_mode(sc, "obj.root.radius", same, 0.4, seeds=range(8))
    assert fd < -0.03
    assert ad == pytest.approx(fd, rel=0.1), (ad, fd)


EMITTER = {"type": "area", "radiance": {"type": "rgb", "value": 2.0}}


def emitting_sphere_above_a_floor(node):
    """A black SDF ``node`` with an area emitter, above a floor it lights
    (max_depth 2), under a faint sky."""
    return scene(node, sun=False, sky=0.02, extra={"floor": FLOOR, "obj": {
        **node.to_dict(),
        "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.0}},
        "emitter": EMITTER}})


EMITTING = {
    # name: (part, key, parameter -> scene value, value, seeds of the AD estimate)
    "radius": (mi_sdf.sphere(0.5), "obj.root.radius", same, 0.5, 4),
    # (A gradient 5x smaller, as noisy: 8 seeds, AD/FD 1.013 ± 0.037.)
    "translation": (mi_sdf.sphere(0.5).translate((0, 0, 0)), "obj.root.to_world",
                    lambda x: mi.Transform4f().translate(mi.Vector3f(x, 0.0, 0.0)), 0.0, 8),
}


@pytest.mark.parametrize("case", EMITTING)
@pytest.mark.slow
def test_gradient_of_an_emitting_sdf_on_the_floor_it_lights(case):
    """As the light grows or moves, the floor's light changes mostly
    through the light's silhouette as the floor sees it. Emitter sampling
    never sees its light move, so the bounce rays' boundary terms carry
    that change whole, not by their MIS weight: with it, AD would fall
    short of FD, by about a quarter for the radius."""
    part, key, make, x0, seeds = EMITTING[case]
    sc = emitting_sphere_above_a_floor(part)
    fd = finite_difference(sc, key, make, x0, 0.01)
    ad = reverse_mode(sc, key, make, x0, seeds=range(seeds))
    assert fd > 0.1
    assert ad == pytest.approx(fd, rel=0.1), (ad, fd)


@pytest.mark.slow
def test_forward_and_reverse_mode_agree_on_an_emitting_sdf():
    sc = emitting_sphere_above_a_floor(mi_sdf.sphere(0.5))
    reverse, forward = reverse_and_forward(sc, "obj.root.radius", same, 0.5, spp=32)
    assert reverse > 0.1
    assert forward == pytest.approx(reverse, rel=1e-3)


def test_indirect_boundary_must_be_a_boolean():
    with pytest.raises(Exception, match="sdf_prb: parameter .indirect_boundary. must be true "
                                        "or false"):
        mi.load_dict({"type": "sdf_prb", "indirect_boundary": 1})


def test_band_must_be_a_fraction():
    with pytest.raises(Exception, match="sdf_prb: parameter .band. must be a number in"):
        mi.load_dict({"type": "sdf_prb", "band": 0.0})


def test_boundary_settings_set_after_loading_are_checked_and_used():
    """``integrator.band = ...`` and ``integrator.indirect_boundary = ...``
    on a loaded integrator: checked as the scene's values are, nothing
    applied from a bad one, and a good one reaches the paths it traces
    (the interreflection test's indirect_boundary=False case sets it so),
    as do max_depth, rr_depth and hide_emitters."""
    integrator = mi.load_dict({"type": "sdf_prb", "band": 0.01})
    for name, bad in (("band", 1.5), ("band", True), ("indirect_boundary", "no")):
        with pytest.raises(ValueError, match=f"sdf_prb: parameter '{name}' must be"):
            setattr(integrator, name, bad)
    assert (integrator.band, integrator.indirect_boundary) == (0.01, True)
    integrator.band, integrator.indirect_boundary = 0.002, False
    integrator.max_depth, integrator.rr_depth, integrator.hide_emitters = 1, 2, True
    sc = scene(mi_sdf.sphere(0.7))
    img = mi.render(sc, integrator=integrator, spp=1, seed=0)
    paths = integrator.paths
    assert (paths.band_fraction, paths.indirect_boundary) == (0.002, False)
    assert (paths.max_depth, paths.rr_depth, paths.hide_emitters) == (1, 2, True)
    # (As loaded with them: max_depth 1 with hidden emitters sees nothing.)
    loaded = mi.load_dict({"type": "sdf_prb", "max_depth": 1, "hide_emitters": True})
    same_as_loaded = mi.render(sc, integrator=loaded, spp=1, seed=0)
    assert np.array_equal(np.array(img), np.array(same_as_loaded))
    assert not np.any(np.array(img))


def test_gradients_with_instanced_sdf_shapes_are_refused():
    """The boundary terms trace each shape in the world frame, and an
    instance's to_world with a gradient moves SDF surfaces that the
    integrator would not follow: refused, naming what to do instead."""
    sc = mi.load_dict({
        "type": "scene", "integrator": {"type": "sdf_prb", "max_depth": 2},
        "sensor": {"type": "perspective",
                   "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8}},
        "sky": {"type": "constant"},
        "group": {"type": "shapegroup", "part": {**mi_sdf.sphere(0.5).to_dict(),
                                                 "bsdf": {"type": "diffuse"}}},
        "copy": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                 "to_world": T().translate([0.2, 0, 0])}})
    params = mi.traverse(sc)
    t = mi.Vector3f(0.2, 0, 0)
    dr.enable_grad(t)
    params["copy.to_world"] = mi.Transform4f().translate(t)
    params.update()
    with pytest.raises(Exception) as raised:
        dr.backward(dr.mean(mi.render(sc, params, spp=1), axis=None))
    # (Raised inside Mitsuba's reverse pass, which Dr.Jit wraps: the
    # ValueError is the cause.)
    error = raised.value
    while not isinstance(error, ValueError) and error.__cause__ is not None:
        error = error.__cause__
    assert isinstance(error, ValueError) and "instanced sdf shapes" in str(error)
