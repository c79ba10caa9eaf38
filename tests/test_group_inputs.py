"""The stacked kernel inputs of a shape group (plugins/scene/groups.py): a
member's value gathered per lane is that member's own, whether it is read
by one packet gather of its words or per component."""

import drjit as dr
import mitsuba as mi
import numpy as np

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
