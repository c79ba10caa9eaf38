"""Bad input raises a clear error naming the function and the parameter."""

import math

import pytest

import mi_sdf
from mi_sdf.core import validate
from mi_sdf.plugins.shape.nodes import NODE_TYPES

BAD = [
    (lambda: mi_sdf.sphere(radius=-1), ValueError, r"sphere\(\).*'radius'.*> 0"),
    (lambda: mi_sdf.sphere(radius=0), ValueError, r"sphere\(\).*'radius'"),
    (lambda: mi_sdf.sphere(radius=math.nan), ValueError, r"sphere\(\).*'radius'.*finite"),
    (lambda: mi_sdf.sphere(radius=math.inf), ValueError, r"sphere\(\).*'radius'.*finite"),
    (lambda: mi_sdf.sphere(radius="big"), TypeError, r"sphere\(\).*'radius'.*number"),
    (lambda: mi_sdf.sphere(center=(0, 0)), ValueError, r"sphere\(\).*'center'.*3 components"),
    (lambda: mi_sdf.sphere(center=(0, math.nan, 0)), ValueError, r"sphere\(\).*'center\[1\]'"),
    (lambda: mi_sdf.sphere(center=1.0), TypeError, r"sphere\(\).*'center'"),
    (lambda: mi_sdf.box(half_extents=(1, -1, 1)), ValueError, r"box\(\).*'half_extents\[1\]'"),
    (lambda: mi_sdf.rounded_box(half_extents=(1, 0.2, 1), radius=0.5), ValueError,
     r"rounded_box\(\).*'radius'"),
    (lambda: mi_sdf.torus(minor_radius=-0.1), ValueError, r"torus\(\).*'minor_radius'"),
    (lambda: mi_sdf.capped_cone(bottom_radius=0, top_radius=0), ValueError, r"capped_cone\(\)"),
    (lambda: mi_sdf.plane(normal=(0, 0, 0)), ValueError, r"plane\(\).*'normal'.*zero"),
    (lambda: mi_sdf.smooth_union(mi_sdf.sphere(), mi_sdf.box(), k=-0.1), ValueError,
     r"smooth_union.*'k'.*>= 0"),
    (lambda: mi_sdf.smooth_union(mi_sdf.sphere(), mi_sdf.box(), k=math.nan), ValueError,
     r"smooth_union.*'k'.*finite"),
    (lambda: mi_sdf.shell(mi_sdf.sphere(), 0), ValueError, r"shell\(\).*'thickness'"),
    (lambda: mi_sdf.sphere().scale(0), ValueError, r"scale\(\).*'factor'"),
    (lambda: mi_sdf.sphere().scale((1, 0, 1)), ValueError, r"scale\(\).*'factor\[1\]'"),
    (lambda: mi_sdf.sphere().rotate((0, 0, 0), 30), ValueError, r"rotate\(\).*'axis'"),
    (lambda: mi_sdf.sphere().rotate((0, 1, 0), math.inf), ValueError, r"rotate\(\).*'angle'"),
    (lambda: mi_sdf.sphere().translate((1, 2)), ValueError, r"translate\(\).*'offset'"),
    (lambda: mi_sdf.sphere().transform([[1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
     ValueError, r"transform\(\).*'to_world'.*singular"),
    (lambda: mi_sdf.sphere().transform([[1, 0, 0], [0, 1, 0], [0, 0, 1]]), ValueError,
     r"transform\(\).*'to_world'.*4x4"),
    (lambda: mi_sdf.repeat(mi_sdf.sphere(radius=1), spacing=(1, 1, 1)), ValueError,
     r"repeat\(\).*'spacing\[0\]'.*overlap"),
    (lambda: mi_sdf.repeat(mi_sdf.sphere(radius=0.1), spacing=(1, 1, 1), count=(1.5, 1, 1)),
     ValueError, r"repeat\(\).*'count\[0\]'.*integer"),
    (lambda: mi_sdf.twist(mi_sdf.sphere(), rate=math.nan), ValueError, r"twist\(\).*'rate'"),
    (lambda: mi_sdf.bend(mi_sdf.infinite_cylinder(), rate=10), ValueError, r"bend\(\).*bounded"),
    (lambda: mi_sdf.union(mi_sdf.sphere()), ValueError, r"union\(\).*at least 2"),
    (lambda: mi_sdf.union(mi_sdf.sphere(), 3.0), TypeError, r"union\(\).*SDF node"),
    (lambda: mi_sdf.sphere(radius=1, colour=2), TypeError, r"sphere\(\).*'colour'"),
    (lambda: mi_sdf.sphere().set_params({"radus": 2}), TypeError,
     r"sphere\(\).*'radus'.*parameters: radius, center"),
    (lambda: mi_sdf.trace(mi_sdf.sphere(), None, eps=0), ValueError, r"trace\(\).*'eps'"),
    (lambda: mi_sdf.trace(mi_sdf.sphere(), None, max_iter=0), ValueError, r"trace\(\).*'max_iter'"),
    (lambda: mi_sdf.trace(mi_sdf.sphere(), None, method="magic"), ValueError, r"trace\(\).*'method'"),
]


@pytest.mark.parametrize("make,exc,pattern", BAD, ids=[p for _, _, p in BAD])
def test_bad_input_raises_naming_function_and_parameter(make, exc, pattern):
    with pytest.raises(exc, match=pattern):
        make()


def test_valid_values_are_kept_exactly():
    s = mi_sdf.sphere(radius=0.25, center=[1, 2, 3])
    assert s.p == {"radius": 0.25, "center": (1.0, 2.0, 3.0)}
    assert mi_sdf.offset(s, -0.1).p["radius"] == -0.1  # erosion is legal, not clamped


@pytest.mark.parametrize("type_name", sorted(NODE_TYPES))
def test_every_node_parameter_is_checked_in_core_validate(type_name):
    """One place checks node parameters: every validator in a node's PARAMS
    is a function of :mod:`mi_sdf.core.validate` (the scene format and the
    factories go through the same ones)."""
    for name, (check, _) in NODE_TYPES[type_name].PARAMS.items():
        assert getattr(validate, check.__name__, None) is check, \
            f"{type_name}: parameter {name!r} is checked by {check.__module__}.{check.__name__}"


@pytest.mark.parametrize("key, value, message", [
    ("max_depth", True, r"sdf_path: parameter 'max_depth' must be an integer >= -1, got True"),
    ("rr_depth", False, r"sdf_path: parameter 'rr_depth' must be an integer >= 1, got False"),
    ("hide_emitters", 1, r"sdf_path: parameter 'hide_emitters' must be true or false, got 1"),
])
def test_path_settings_are_checked(key, value, message):
    import mitsuba as mi
    with pytest.raises(Exception, match=message):
        mi.load_dict({"type": "sdf_path", key: value})
