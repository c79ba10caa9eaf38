"""Frozen re-renders (mi_sdf.apps.frozen): the same images as plain renders, no
Python tracing on later calls, a re-trace on structural changes, and
parameter updates seen by the replay."""

import gc

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from mi_sdf.apps.frozen import FrozenRender, freeze
from scenes_util import BSDFS, studio

@pytest.fixture(autouse=True)
def collected():
    """Earlier tests' scenes collected first: ``dr.freeze`` traverses every
    live Mitsuba object (the pointer registry), so one collected between
    two calls would change the layout and record once more."""
    gc.collect()


PART = mi_sdf.box((0.6, 0.5, 0.5)) - mi_sdf.sphere(0.7, center=(0.1, 0.0, 0.0))


def part_scene(**extra):
    # (studio's film has a box filter: plain renders of one seed are then
    # equal bit for bit, see mi_sdf.apps.frozen.)
    return studio({**PART.to_dict(), "bsdf": BSDFS["diffuse"]}, size=12, spp=2,
                  max_depth=3, extra=extra)


def balls_scene():
    """Two SDF spheres (one dispatch over their bounds), one of them an
    emitter (sampled by its bounding cone)."""
    return studio(None, size=12, spp=2, max_depth=3, extra={
        "a": {**mi_sdf.sphere(0.4, center=(-0.5, 0, 0)).to_dict(), "bsdf": BSDFS["diffuse"]},
        "b": {**mi_sdf.sphere(0.3, center=(0.5, 0, 0)).to_dict(),
              "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [4, 4, 4]}}}})


def plain(scene, spp, seed):
    # (An opaque seed, as the frozen render passes it: a literal one
    # generates other, equivalent code.)
    return np.array(mi.render(scene, spp=spp, seed=dr.opaque(mi.UInt32, seed)))


def traced_paths(monkeypatch):
    """A list that grows by one each time Python traces a path."""
    from mi_sdf.plugins.integrators import paths
    calls, trace = [], paths.Paths.trace

    def counting(self, *args, **kwargs):
        calls.append(1)
        return trace(self, *args, **kwargs)
    monkeypatch.setattr(paths.Paths, "trace", counting)
    return calls


def settle(render):
    """Calls ``render`` until two calls in a row record nothing new, and
    returns the recordings: the first calls change the inputs' layout
    (Mitsuba's film and sampler make their state; with a proxy mesh, one
    more recording, at the fourth call)."""
    quiet = 0
    for seed in range(8):
        before = render.recordings
        render(2, seed)
        quiet = quiet + 1 if render.recordings == before else 0
        if quiet == 2:
            return before
    raise AssertionError(f"still recording after 8 calls ({render.recordings})")


@pytest.mark.parametrize("make", [part_scene, balls_scene])
@pytest.mark.slow
def test_frozen_renders_equal_plain_renders_bit_for_bit(make):
    scene = make()
    render = FrozenRender(scene)
    for seed in range(6):  # two or three recordings, then replays
        assert np.array_equal(np.array(render(2, seed)), plain(scene, 2, seed)), seed
    assert render.recordings <= 3


def test_later_calls_trace_no_python(monkeypatch):
    scene = part_scene()
    render = FrozenRender(scene)
    settled = settle(render)
    traced = traced_paths(monkeypatch)
    images = [np.array(render(2, seed)) for seed in (2, 3, 4)]
    assert traced == [] and render.recordings == settled
    assert not np.array_equal(images[0], images[1])  # new seeds: new samples
    assert np.array_equal(images[2], plain(scene, 2, 4))


@pytest.mark.slow
def test_structural_changes_retrace_and_stay_correct(monkeypatch):
    scene = part_scene()
    render = FrozenRender(scene)
    settled = settle(render)
    traced = traced_paths(monkeypatch)
    # Another spp: another kernel size.
    assert np.array_equal(np.array(render(3, 0)), plain(scene, 3, 0))
    assert render.recordings == settled + 1 and traced
    # Another tracing strategy: other code.
    del traced[:]
    shape = [s for s in scene.shapes() if hasattr(s, "root")][0]
    shape.set_method("hart", "test")
    assert np.array_equal(np.array(render(2, 0)), plain(scene, 2, 0))
    assert render.recordings == settled + 2 and traced
    # Another scene (same description): its own objects.
    other = part_scene(extra_light={"type": "point", "position": [0, 3, 2]})
    frozen = freeze(lambda scene, spp, seed: mi.render(scene, spp=spp, seed=seed))
    seed = dr.opaque(mi.UInt32, 5)
    for s in (scene, other, other, other, other):
        assert np.array_equal(np.array(frozen(s, 2, seed)), plain(s, 2, 5))
    # scene once (its state made by the renders above); other two or three
    # times (its film, sampler and proxy scene state), then replays.
    assert frozen.recordings <= 4


@pytest.mark.slow
def test_a_parameter_that_picks_other_code_retraces():
    """A capsule whose ends meet is a ball (its code has no side): an update
    that joins them changes the tree's structure, and so re-traces."""
    scene = studio({**mi_sdf.capsule(a=(0, 0, 0), b=(0, 0.6, 0), radius=0.5).to_dict(),
                    "bsdf": BSDFS["diffuse"]}, size=12, spp=2, max_depth=2)
    render = FrozenRender(scene)
    settled = settle(render)
    shape = [s for s in scene.shapes() if hasattr(s, "root")][0]
    before = shape.root.structure()
    params = mi.traverse(scene)
    params["obj.root.b"] = mi.Point3f(0, 0, 0)
    params.update()
    assert shape.root.structure() != before  # (part of the recordings' key)
    assert np.array_equal(np.array(render(2, 2)), plain(scene, 2, 2))
    assert render.recordings == settled + 1


@pytest.mark.parametrize("make, key, value", [
    (part_scene, "obj.root.1.radius", 0.55),  # the bounds stay the box's
    (balls_scene, "a.root.radius", 0.55),     # the dispatch's bounds grow
    (balls_scene, "b.root.radius", 0.2),      # the emitter's bounding cone shrinks
])
@pytest.mark.slow
def test_a_parameter_update_reaches_the_replay(monkeypatch, make, key, value):
    scene = make()
    render = FrozenRender(scene)
    params = mi.traverse(scene)
    # (A proxy mesh's first refit changes its arrays' layout once: it
    # re-records once, later updates replay.)
    params[key] = params[key] * 1.01
    params.update()
    settled = settle(render)
    before = np.array(render(2, 2))
    traced = traced_paths(monkeypatch)
    params[key] = value
    params.update()
    after = np.array(render(2, 2))
    assert traced == [] and render.recordings == settled  # replayed, not re-traced
    assert np.array_equal(after, plain(scene, 2, 2))
    assert not np.array_equal(after, before)


@pytest.mark.slow
def test_a_frozen_optimisation_step_has_the_plain_gradients():
    """sdf_prb under freeze: the gradient of a loss reaches the parameter
    as it does without freezing, on every step of an Adam loop."""
    scene = studio({**PART.to_dict(), "bsdf": BSDFS["diffuse"]}, integrator="sdf_prb",
                   size=10, spp=2, max_depth=2)
    key = "obj.root.1.radius"
    params = mi.traverse(scene)
    target = mi.render(scene, spp=4, seed=9)

    def step(scene, params, target, seed):
        img = mi.render(scene, params, spp=2, seed=seed)
        loss = dr.mean(dr.square(img - target), axis=None)
        dr.backward(loss)
        return loss

    frozen = freeze(step)

    def run(step_fn):
        params[key] = 0.6
        params.update()
        opt = mi.ad.Adam(lr=0.02)
        opt[key] = params[key]
        params.update(opt)
        grads = []
        for k in range(4):
            step_fn(scene, params, target, dr.opaque(mi.UInt32, k))
            grads.append(float(dr.grad(opt[key])[0]))
            opt.step()
            params.update(opt)
        return grads, float(params[key][0])

    plain_grads, plain_radius = run(step)
    frozen_grads, frozen_radius = run(frozen)
    # One recording (the plain loop made the film's and sampler's state),
    # and one more for the proxy mesh's arrays, refit by the reset to 0.6.
    assert frozen.recordings <= 2
    assert all(g != 0 for g in plain_grads)
    # (Gradients reach the parameter by atomic adds: equal up to their order.)
    np.testing.assert_allclose(frozen_grads, plain_grads, rtol=1e-4)
    assert frozen_radius == pytest.approx(plain_radius, rel=1e-5)


def test_what_the_function_raises_reaches_the_caller():
    scene = part_scene()

    def refuse(scene):
        raise ValueError("sdf shape 'obj': parameter 'radius' must be > 0")
    with pytest.raises(ValueError, match="'radius' must be > 0"):
        freeze(refuse)(scene)


@pytest.mark.slow
def test_a_shapegroup_of_sdf_and_mesh_shapes_replays():
    """A shapegroup holding an sdf shape (its proxy mesh has area) and one
    of Mitsuba's: the tracer's own scene of the meshes rebuilds the group
    without the proxy. Made anew each render, it made every frozen render
    record again; kept per scene, the renders settle and replay."""
    group = {"type": "shapegroup",
             "part": {**mi_sdf.sphere(0.3).to_dict(), "bsdf": BSDFS["diffuse"]},
             "ball": {"type": "sphere", "radius": 0.2, "center": [0.5, 0, 0],
                      "bsdf": BSDFS["diffuse"]}}
    scene = studio(None, size=12, spp=2, max_depth=2, extra={
        "group": group,
        "copy": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"}}})
    render = FrozenRender(scene)
    settled = settle(render)
    assert np.array_equal(np.array(render(2, 7)), plain(scene, 2, 7))
    assert render.recordings == settled


def row_scene(n):
    """``n`` diffuse SDF spheres of one structure: one group, traced through
    one member's code (plugins/scene/groups.py)."""
    return studio(None, size=12, spp=2, max_depth=3, extra={
        f"s{k}": {**mi_sdf.sphere(0.25, center=(0.6 * k - 0.3 * n, 0.05, 0)).to_dict(),
                  "bsdf": BSDFS["diffuse"]} for k in range(n)})


@pytest.mark.slow
def test_grouped_shapes_are_inputs_through_their_group_only():
    """The kernel inputs of a frozen render do not grow with the members of a
    group: only the representative's own values are passed, the others
    reach the kernels through the group's stacked arrays."""
    from mi_sdf.plugins.scene import prepared as p
    counts = []
    for n in (3, 6):  # (both below BVH_MIN_PLACEMENTS: no hierarchy arrays)
        scene = row_scene(n)
        ready = p.PreparedScene(scene, scene.integrator())
        assert ready.queries.dispatch.groups is not None and len(ready.queries.shapes_read()) == 1
        counts.append(len(p.kernel_inputs(ready)))
        del scene, ready
        gc.collect()
    assert counts[0] == counts[1]


@pytest.mark.slow
def test_a_grouped_members_update_reaches_the_replay(monkeypatch):
    """A member that is not its group's representative (its own values are
    no input of the frozen render) changes radius: the replay renders the
    new radius, as a plain render does."""
    from mi_sdf.plugins.scene.queries import SceneQueries
    scene = row_scene(3)
    representative = SceneQueries(scene).dispatch.groups[0][0].representative.id()
    member = next(s.id() for s in scene.shapes()
                  if hasattr(s, "root") and s.id() != representative)
    render = FrozenRender(scene)
    params = mi.traverse(scene)
    params[f"{member}.root.radius"] = params[f"{member}.root.radius"] * 1.01
    params.update()
    settled = settle(render)
    before = np.array(render(2, 2))
    params[f"{member}.root.radius"] = 0.1
    params.update()
    after = np.array(render(2, 2))
    assert render.recordings == settled  # replayed, not re-traced
    assert np.array_equal(after, plain(scene, 2, 2))
    assert not np.array_equal(after, before)
