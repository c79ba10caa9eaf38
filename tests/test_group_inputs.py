"""The stacked kernel inputs of a shape group (plugins/scene/groups.py): a
member's value gathered per lane is that member's own, whether it is read
by one packet gather of its words or per component."""

import drjit as dr
import mitsuba as mi
import numpy as np

import mi_sdf

from mi_sdf.plugins.scene.groups import _Stacked

MEMBERS = 5


def _values(kind, rng):
    """MEMBERS width-1 values of ``kind``, each different in every component."""
    def one():
        n = dr.size_v(kind) if dr.depth_v(kind) > 1 else 1
        if dr.depth_v(kind) == 3:
            return kind(rng.normal(size=(4, 4)).tolist())
        if dr.type_v(kind) == dr.VarType.Bool:
            return kind(bool(rng.integers(2)))
        if dr.type_v(kind) in (dr.VarType.UInt32, dr.VarType.Int32):
            v = rng.integers(-2 ** 31 if dr.type_v(kind) == dr.VarType.Int32 else 0,
                             2 ** 31, size=n).tolist()
        else:
            v = rng.normal(size=n).tolist()
        return kind(*v) if n > 1 else kind(v[0])
    return [one() for _ in range(MEMBERS)]


def test_each_lane_reads_its_members_value(rng):
    kinds = (mi.Float, mi.Point3f, mi.Vector2f, mi.Matrix4f, mi.UInt32, mi.Int32, mi.Bool,
             mi.Point3u, mi.Point3i)
    member = mi.UInt32([3, 0, 4, 4, 1, 2, 0])
    active = mi.Bool([True, True, True, False, True, True, True])
    packed = 0
    for kind in kinds:
        values = _values(kind, rng)
        stacked = _Stacked(values)
        packed += stacked.packed
        got = stacked.gather(member, active)
        assert type(got) is kind
        for lane, (m, on) in enumerate(zip(np.array(member), np.array(active))):
            want = values[m] if on else dr.zeros(kind, 1)
            assert np.array_equal(np.ravel(np.array(dr.detach(got)))[lane::dr.width(member)]
                                  if dr.depth_v(kind) > 1 else np.array(got)[lane:lane + 1],
                                  np.ravel(np.array(dr.detach(want)))), (kind, lane)
    assert packed == 5  # (the multi-component 32-bit kinds: one packet gather each)


def _ball_and_box(n):
    """Samples of a ball and of a box over the unit cube, ``n`` per side."""
    z, y, x = np.meshgrid(*[np.linspace(0.0, 1.0, n)] * 3, indexing="ij")
    ball = np.sqrt((x - 0.5) ** 2 + (y - 0.5) ** 2 + (z - 0.5) ** 2) - 0.35
    box = np.maximum.reduce([abs(x - 0.5), abs(y - 0.5), abs(z - 0.5)]) - 0.3
    return ball.astype(np.float32), box.astype(np.float32)


def _scene(nodes):
    """The nodes as shapes of one scene under sdf_path, a 1-spp camera on them."""
    look = mi.ScalarTransform4f().look_at(origin=[0.5, 0.5, 5], target=[0.5, 0.5, 0],
                                          up=[0, 1, 0])
    scene = {"type": "scene", "integrator": {"type": "sdf_path", "max_depth": 2},
             "sensor": {"type": "perspective", "fov": 45, "to_world": look,
                        "film": {"type": "hdrfilm", "width": 24, "height": 16,
                                 "rfilter": {"type": "box"}},
                        "sampler": {"type": "independent", "sample_count": 1}},
             "light": {"type": "constant"}}
    scene.update({f"s{k}": node.to_dict() for k, node in enumerate(nodes)})
    return mi.load_dict(scene)


def _assert_each_renders_as_its_own(nodes, monkeypatch):
    """Shapes holding sample tensors (of one size) render, each traced with
    its own samples: every shape is its own group, the image is the one
    traced without groups, and a ray down onto each finds its own surface."""
    from mi_sdf.plugins.scene import groups
    from mi_sdf.plugins.scene.queries import SceneQueries
    scene = _scene(nodes)
    found = SceneQueries(scene).dispatch.groups
    assert found is None or all(len(g.members) == 1 for g in found[0])
    image = np.array(mi.render(scene, seed=1))
    for node in nodes:
        c = node.bbox().center()
        ray = mi.Ray3f(mi.Point3f(c[0], c[1] + 3.0, c[2]), mi.Vector3f(0, -1, 0))
        together = mi_sdf.ray_intersect(scene, ray)
        alone = mi_sdf.ray_intersect(_scene([node]), ray)
        assert together.is_valid()[0] and alone.is_valid()[0]
        assert abs(together.t[0] - alone.t[0]) < 1e-6
    monkeypatch.setattr(groups, "GROUP_MIN_SHAPES", 10 ** 9)
    own = np.array(mi.render(_scene(nodes), seed=1))
    assert image.max() > 0
    np.testing.assert_array_equal(image, own)


def test_grids_of_one_resolution_are_never_grouped_and_render(monkeypatch):
    ball, box = _ball_and_box(12)
    nodes = [mi_sdf.grid(values=ball).translate((-0.7, 0, 0)),
             mi_sdf.grid(values=box).translate((0.7, 0, 0)),
             mi_sdf.grid(values=ball).translate((0, 0.8, 0))]
    _assert_each_renders_as_its_own(nodes, monkeypatch)


def test_mesh_leaves_of_one_resolution_render(monkeypatch):
    cube = mi.load_dict({"type": "cube"})
    nodes = [mi_sdf.from_mesh(cube, resolution=10).scale(0.4).translate(offset)
             for offset in ((-0.6, 0.5, 0), (0.6, 0.5, 0))]
    _assert_each_renders_as_its_own(nodes, monkeypatch)
