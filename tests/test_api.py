"""The Python API as a user meets it: one source of defaults for the
factories, the scene format and trace(); docstrings; the README's catalogue
and quick start."""

import ast
import inspect
import os
import re
import typing

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from mi_sdf.core import operations, primitives, tracing, transforms
from mi_sdf.plugins.shape.nodes import NODE_TYPES

from conftest import REPO


def _child():
    return mi_sdf.box(half_extents=(0.3, 0.3, 0.3))


def _factory(cls):
    return getattr(mi_sdf, cls.TYPE)


# ------------------------------------------------------ one source of defaults
@pytest.mark.parametrize("type_name", sorted(NODE_TYPES))
def test_factory_defaults_are_the_params_defaults(type_name):
    """Every catalogue node: the factory (``mi_sdf.<TYPE>``) has a parameter
    for each entry of the node's PARAMS, with the same default."""
    cls = NODE_TYPES[type_name]
    spec = inspect.signature(_factory(cls)).parameters
    for name, (_, default) in cls.PARAMS.items():
        assert name in spec, f"{cls.TYPE}(): no parameter {name!r}"
        if default is mi_sdf.Node.REQUIRED:  # (None: the factory takes an alternative, a file)
            assert spec[name].default in (inspect.Parameter.empty, None)
        else:
            assert spec[name].default == default, name


@pytest.mark.parametrize("type_name", sorted(
    t for t, c in NODE_TYPES.items()
    if c.PARAMS and all(d is not mi_sdf.Node.REQUIRED for _, d in c.PARAMS.values())))
def test_python_and_the_scene_format_make_the_same_default_node(type_name):
    cls = NODE_TYPES[type_name]
    children = [_child() for _ in range(cls.ARITY[0])]
    scene = {"type": type_name, **{f"child_{i}": c.to_node_dict() for i, c in enumerate(children)}}
    from_xml = mi.load_dict(scene).node
    from_python = _factory(cls)(*children)
    assert from_xml.p == from_python.p


def test_a_default_changed_in_params_changes_the_factory(monkeypatch):
    """The factories are built from PARAMS (``defaults_from``), so the
    scene format and Python cannot disagree."""
    params = dict(primitives.Sphere.PARAMS, radius=(primitives.v.positive, 2.5))
    monkeypatch.setattr(primitives.Sphere, "PARAMS", params)

    @primitives.defaults_from(primitives.Sphere)
    def sphere(radius, center):
        return primitives.Sphere(radius=radius, center=center)
    assert sphere().p["radius"] == 2.5 == primitives.Sphere().p["radius"]


def test_factories_keep_their_positional_and_keyword_calls():
    assert mi_sdf.sphere(0.5, (1, 0, 0)).p == {"radius": 0.5, "center": (1.0, 0.0, 0.0)}
    assert mi_sdf.box((1, 2, 3)).p["half_extents"] == (1.0, 2.0, 3.0)
    assert mi_sdf.capsule((0, 0, 0), (1, 0, 0), 0.1).p["radius"] == 0.1
    assert mi_sdf.offset(mi_sdf.box(), 0.2).p["radius"] == 0.2
    assert mi_sdf.smooth_union(mi_sdf.box(), mi_sdf.sphere(), 0.3).p["k"] == 0.3
    assert isinstance(mi_sdf.smooth_union(mi_sdf.box(), mi_sdf.sphere(), k=0), operations.Union)
    assert mi_sdf.repeat(mi_sdf.sphere(radius=0.2), (1, 1, 1), (2, 0, 2)).p["count"] == (2, 0, 2)
    assert mi_sdf.twist(mi_sdf.box(), 30).p["rate"] == 30.0


def test_defaults_from_refuses_a_factory_that_misses_a_parameter():
    with pytest.raises(TypeError, match="center"):
        @primitives.defaults_from(primitives.Sphere)
        def sphere(radius):
            return primitives.Sphere(radius=radius)


# ------------------------------------------------------------ trace defaults
def test_trace_defaults_are_the_shape_defaults():
    spec = inspect.signature(mi_sdf.trace).parameters
    for name, default in tracing.DEFAULTS.items():
        assert spec[name].default == default, name
    node = mi_sdf.sphere(radius=2.0) - mi_sdf.box(center=(2, 0, 0))
    shape = mi.load_dict({"type": "sdf", "root": node.to_node_dict()})
    assert shape.eps == tracing.default_eps(node) == pytest.approx(4e-6 * 48 ** 0.5)
    assert shape.max_iter == tracing.DEFAULTS["max_iter"] == 1024
    assert (shape.settings["omega"], shape.settings["relative"], shape.settings["refine"]) == \
        (tracing.DEFAULTS["omega"], tracing.DEFAULTS["relative"], tracing.DEFAULTS["refine"])


def _rays(o, d):
    return mi.Ray3f(mi.Point3f(*np.float32(o).T), mi.Vector3f(*np.float32(d).T))


def _camera(rng, n, distance, target):
    o = rng.normal(size=(n, 3))
    o *= distance / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-target, target, size=(n, 3)) - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def _shape_of(node):
    return mi.load_dict({"type": "sdf", "root": node.to_node_dict()})


def _as_the_shape_traces(node, ray):
    shape = _shape_of(node)
    return shape, mi_sdf.trace(node, ray, **shape.settings)


def test_trace_defaults_on_a_tiny_sphere(rng):
    """Radius 1e-3: an absolute eps of 1e-4 would put hits 10 % of the
    radius off the surface and get rays' hit/miss wrong."""
    radius = 1e-3
    node = mi_sdf.sphere(radius=radius)
    o, d = _camera(rng, 500, 3 * radius, radius)
    r = mi_sdf.trace(node, _rays(o, d))
    b = (o * d).sum(1)
    disc = b * b - ((o * o).sum(1) - radius ** 2)
    hit = np.array(r.hit)
    np.testing.assert_array_equal(hit, disc > 0)
    p = o + d * np.where(hit, np.array(r.t), 0)[:, None]
    off = np.abs(np.linalg.norm(p, axis=1) - radius)[hit]
    assert off.max() < 1e-4 * radius
    shape, as_shape = _as_the_shape_traces(node, _rays(o, d))
    assert r.method == shape.method and r.eps == shape.eps
    np.testing.assert_array_equal(np.array(r.t), np.array(as_shape.t))


def test_trace_defaults_on_the_csg_part(rng):
    from catalogue import CATALOGUE
    node = CATALOGUE["csg_part"]()
    size = tracing.bbox_diagonal(node.bbox())
    o, d = _camera(rng, 2000, 3.0, 0.9)
    r = mi_sdf.trace(node, _rays(o, d))
    ref = mi_sdf.trace(node, _rays(o, d), eps=1e-7, max_iter=8192, method="hart", refine=True)
    both = np.array(r.hit) & np.array(ref.hit)
    assert np.mean(np.array(r.hit) != np.array(ref.hit)) < 1e-3
    err = np.abs(np.array(r.t)[both] - np.array(ref.t)[both]) / size
    assert np.percentile(err, 99) < 1e-5  # (the default tracing tolerances)
    shape, as_shape = _as_the_shape_traces(node, _rays(o, d))
    assert r.method == shape.method == "csg"
    np.testing.assert_array_equal(np.array(r.iterations), np.array(as_shape.iterations))


def test_trace_reports_the_method_auto_chose():
    ray = _rays([[0, 0, -3]], [[0, 0, 1]])
    assert mi_sdf.trace(mi_sdf.sphere(), ray).method == "csg"
    assert mi_sdf.trace(mi_sdf.twist(mi_sdf.box(), 90), ray).method == "local"
    assert mi_sdf.trace(mi_sdf.torus(), ray).method == "hart"
    assert mi_sdf.trace(mi_sdf.sphere(), ray, method="relaxed").method == "relaxed"


# ---------------------------------------------------------------- docstrings
def _public_callables():
    """(name, callable) for every public function and class of mi_sdf, and
    every public method of Node (the tree-building operators included)."""
    out = []
    for name in mi_sdf.__all__:
        obj = getattr(mi_sdf, name)
        out.append((name, obj))
        if inspect.isclass(obj):
            for attr, member in vars(obj).items():
                if attr.startswith("_") and attr not in ("__or__", "__and__", "__sub__", "__neg__"):
                    continue
                if isinstance(member, property):
                    member = member.fget
                if callable(member):
                    out.append((f"{name}.{attr}", member))
    return out


def _parameters(obj):
    target = obj.__init__ if inspect.isclass(obj) else obj
    return [p for p in inspect.signature(target).parameters if p != "self"]


@pytest.mark.parametrize("name,obj", _public_callables(), ids=lambda x: x if isinstance(x, str) else "")
def test_every_public_callable_has_a_docstring_naming_its_parameters(name, obj):
    doc = inspect.getdoc(obj)
    assert doc, f"{name} has no docstring"
    for param in _parameters(obj):
        assert re.search(rf"\b{param}\b", doc), f"{name}: docstring does not mention {param!r}"


@pytest.mark.parametrize("name,obj", _public_callables(), ids=lambda x: x if isinstance(x, str) else "")
def test_every_public_callable_annotates_its_parameters_and_return_type(name, obj):
    """Annotated parameters and return type, and annotations that name real
    types (``typing.get_type_hints`` evaluates them in their module)."""
    target = obj.__init__ if inspect.isclass(obj) else obj
    signature = inspect.signature(target)
    bare = [p.name for p in signature.parameters.values()
            if p.name != "self" and p.annotation is inspect.Parameter.empty]
    assert not bare, f"{name}: parameter(s) without an annotation: {bare}"
    assert signature.return_annotation is not inspect.Signature.empty, \
        f"{name}: no return annotation"
    typing.get_type_hints(target)


def _catalogue_factories():
    return [(name, getattr(mi_sdf, name)) for name in mi_sdf.__all__
            if getattr(mi_sdf, name).__module__ in (primitives.__name__, operations.__name__,
                                                    transforms.__name__)]


@pytest.mark.parametrize("name,factory", _catalogue_factories(), ids=lambda x: x if isinstance(x, str) else "")
def test_factory_docstrings_give_defaults_exactness_lipschitz_and_an_example(name, factory):
    doc = " ".join(inspect.getdoc(factory).split())
    assert "Lipschitz" in doc and "Example: ``" in doc
    assert ("exact" in doc.lower()) or ("bound" in doc)
    cls = getattr(factory, "node_class", None)
    for param, (_, default) in (cls.PARAMS.items() if cls else ()):
        if param != "to_world":
            assert f"default {default}" in doc, f"{name}: default of {param!r} not stated"
    if factory.__module__ == primitives.__name__:
        node = factory()
        assert ("Exact SDF" in doc) == node.exact
        assert f"Lipschitz bound {node.lipschitz:g}" in doc


def _examples():
    """(name, example, the result its docstring states after ``is``, or None)."""
    for name, obj in _public_callables():
        doc = " ".join((inspect.getdoc(obj) or "").split())
        for example, result in re.findall(r"Example: ``(.+?)``(?: is (\S+?)\.?(?= |$))?", doc):
            yield name, example, ast.literal_eval(result) if result else None


def _run(example):
    """The value of the example's last expression (its namespace where it
    ends with an assignment), and its namespace."""
    namespace = {"mi": mi, "mi_sdf": mi_sdf, "dr": dr}
    tree = ast.parse(example)
    last = tree.body.pop() if isinstance(tree.body[-1], ast.Expr) else None
    exec(compile(tree, "<example>", "exec"), namespace)
    value = eval(compile(ast.Expression(last.value), "<example>", "eval"), namespace) \
        if last else namespace
    return value, namespace


def _near(value, expected):
    return np.allclose(np.array(value, dtype=np.float64).ravel(), np.ravel(expected), atol=1e-5)


def _classes(node):
    return {type(n) for _, n in node.walk()}


#: What the examples that state no result give, as their docstrings' text
#: has it (mi_sdf.sphere() is the unit ball, mi_sdf.box() the cube of half
#: extent 1): a check of (value, namespace).
CLAIMS = {
    # A difference: a bound, Lipschitz bound the larger of its operands'.
    "Node": lambda v, ns: v == (False, 1.0),
    "Node.set_params": lambda v, ns: _near(ns["s"].eval(mi.Point3f(0, 0, 2)), 0.0),
    "Node.prepare": lambda v, ns: v is None,
    "Node.inv_lipschitz": lambda v, ns: _near(v, 1.0),
    "Node.v": lambda v, ns: _near(v, 1.0),
    "Node.stamp": lambda v, ns: v is True,
    "Node.eval_grad": lambda v, ns: _near(v["d"], 1.0) and _near(v["g"], (0, 0, 1)),
    # |step| <= distance (1, to the face z = 1, which the twist leaves in place at y = 0).
    "Node.step": lambda v, ns: 0 < v[0] <= 1.0,
    "Node.ray_interval": lambda v, ns: _near(v, (2.0, 4.0)),
    # The competing operand -sphere(1.2) at p: its margin |p| - 1.2, its gradient -p / |p|.
    "Node.crease": lambda v, ns: _near(v[0], np.sqrt(1.72) - 1.2)
    and _near(v[1], -np.array([1, 0.6, 0.6]) / np.sqrt(1.72)),
    "Node.grad": lambda v, ns: _near(v, (0, 0, 1)),
    "Node.normal": lambda v, ns: _near(v, (1, 0, 0)),
    # Tangents of the surface point (1, 0, 0): both orthogonal to its normal, neither zero.
    "Node.tex_frame": lambda v, ns: all(_near(np.array(d)[0], 0) and np.linalg.norm(d) > 0
                                        for d in (v["dp_du"], v["dp_dv"])),
    "Node.bbox": lambda v, ns: np.all(np.array(v.min) <= -1) and np.all(np.array(v.max) >= 1),
    "Node.to_mesh": lambda v, ns: isinstance(v, mi.Mesh) and v.face_count() > 0,
    "Node.__or__": lambda v, ns: isinstance(v, operations.Union) and v.lipschitz == 1,
    "Node.__and__": lambda v, ns: isinstance(v, operations.Intersection) and v.lipschitz == 1,
    "Node.__sub__": lambda v, ns: isinstance(v, operations.Difference) and not v.exact,
    "Node.__neg__": lambda v, ns: operations.Complement in _classes(v),
    # Rigid motions and a uniform scale of an exact node: exact, same Lipschitz bound.
    "Node.translate": lambda v, ns: v.exact and v.lipschitz == 1,
    "Node.rotate": lambda v, ns: v.exact and v.lipschitz == 1,
    "Node.scale": lambda v, ns: v.exact and v.lipschitz == 1,
    "Node.transform": lambda v, ns: v.exact and v.lipschitz == 1,
    "Node.offset": lambda v, ns: not v.exact and v.lipschitz == 1,
    "Node.shell": lambda v, ns: not v.exact and v.lipschitz == 1,
    "Node.walk": lambda v, ns: v == ["root", "root.0", "root.1"],
    "Node.to_node_dict": lambda v, ns: v["type"] == "sdf_sphere" and v["radius"] == 0.5,
    "Node.to_dict": lambda v, ns: isinstance(v, mi.Shape),
    "TraceResult": lambda v, ns: _near(v[0], 2.0) and v[1][0] and v[3] == "csg",
}


def _made_by(name):
    """The node class that the catalogue factory ``name`` makes."""
    factory = getattr(mi_sdf, name)
    return getattr(factory, "node_class", None) or getattr(operations, name.capitalize(),
                                                           transforms.Transform)


@pytest.mark.parametrize("name,example,result", list(_examples()),
                         ids=lambda x: x if isinstance(x, str) else "")
def test_docstring_examples_give_what_their_docstrings_say(name, example, result):
    """An example that states its result (``...`` is [1]) gives it; the
    others give what their docstring's text says (CLAIMS), or, for a
    catalogue factory, a tree holding the node it makes."""
    value, namespace = _run(example)
    if result is not None:
        assert (value is result) if isinstance(result, bool) else _near(value, result), value
    elif name in CLAIMS:
        assert CLAIMS[name](value, namespace), value
    else:
        assert _made_by(name) in _classes(value), (name, value)


def test_every_claim_is_of_an_example_that_states_no_result():
    stated = {name: result for name, _, result in _examples()}
    assert all(name in stated and stated[name] is None for name in CLAIMS), \
        [name for name in CLAIMS if stated.get(name, 0) is not None]


def test_help_lists_the_catalogue():
    doc = mi_sdf.__doc__
    for name in mi_sdf.__all__:
        assert re.search(rf"\b{name}\b", doc), name


# -------------------------------------------------------------------- README
def _readme():
    return open(os.path.join(REPO, "README.md"), encoding="utf-8").read()


def test_readme_node_reference_gives_the_python_names():
    text = _readme()
    reference = text[text.index("### Node reference"):text.index("## Integrators")]
    rows = [line for line in reference.splitlines() if line.startswith("| `sdf_")]
    for type_name in NODE_TYPES:
        row = [r for r in rows if f"`{type_name}`" in r]
        assert row, f"{type_name} missing from the node reference"
        python = type_name[len("sdf_"):]
        assert f"mi_sdf.{python}" in row[0], f"{type_name}: no Python name"
        assert callable(getattr(mi_sdf, python))


def test_readme_python_api_lists_the_catalogue():
    text = _readme()
    section = text[text.index("## Python API"):]
    section = section[:section.index("\n## ", 1)]
    for name in mi_sdf.__all__:
        assert f"`{name}" in section or f"{name}(" in section, name


def test_readme_quick_start_renders(tmp_path, monkeypatch):
    text = _readme()
    code = re.search(r"### Quick start\n.*?```python\n(.*?)```", text, re.S).group(1)
    assert len(code.strip().splitlines()) <= 14
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md (quick start)", "exec"), {})
    png = tmp_path / "part.png"
    assert png.stat().st_size > 1000
    bitmap = np.array(mi.Bitmap(str(png)))
    assert bitmap.shape[:2] == (64, 64) and bitmap.std() > 5  # an object, not a blank frame
