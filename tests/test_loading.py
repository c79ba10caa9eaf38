"""Loading many sdf shapes: Mitsuba's parallel loader nests constructors that
wait for kernels (plugins/shape/load_nesting.py); the nesting stays bounded, and
every shape loads as given."""

import threading

import drjit as dr
import mitsuba as mi
import pytest

import mi_sdf
from mi_sdf.plugins.shape import load_nesting, sdf_shape


def _spheres(n, **params):
    # (A proxy of a few hundred triangles: its update waits for kernels. A
    # 3-vertex one, proxy_resolution 0, is reduced without queueing any.)
    return {f"s{k}": mi_sdf.sphere(radius=0.1 + 0.001 * k, center=(0.3 * k, 0.0, 0.0))
            .to_dict(proxy_resolution=8, **params) for k in range(n)}


@pytest.fixture
def nesting(monkeypatch):
    """The deepest nesting of sdf shape constructors on one thread while
    loading, and the threads they ran on."""
    seen = {"deepest": 0, "threads": set()}
    depth = threading.local()
    init = sdf_shape.SDFShape.__init__

    def counted(self, props):
        d = getattr(depth, "value", 0) + 1
        depth.value = d
        seen["deepest"] = max(seen["deepest"], d)
        seen["threads"].add(threading.get_ident())
        try:
            init(self, props)
        finally:
            depth.value = d - 1
    monkeypatch.setattr(sdf_shape.SDFShape, "__init__", counted)
    # (Two pool threads, as on CI: constructors nest about N / threads deep,
    # so on a machine with many cores the unbounded load would not nest.)
    threads = dr.thread_count()
    dr.set_thread_count(2)
    yield seen
    dr.set_thread_count(threads)


def test_constructors_nest_at_most_nesting_limit_deep(monkeypatch, nesting):
    monkeypatch.setattr(load_nesting, "NESTING_LIMIT", 3)
    scene = mi.load_dict({"type": "scene", **_spheres(96)})
    assert nesting["deepest"] <= 3
    radii = sorted(round(float(s.root.p["radius"]), 4) for s in scene.shapes()
                   if isinstance(s, sdf_shape.SDFShape))
    assert radii == [round(0.1 + 0.001 * k, 4) for k in range(96)]


def test_unbounded_the_loader_nests_them_deeper(monkeypatch, nesting):
    # (What the limit is for: without it, the same load nests deeper than
    # the limit above. If this stops holding, the loader no longer nests.)
    monkeypatch.setattr(load_nesting, "NESTING_LIMIT", 10 ** 6)
    mi.load_dict({"type": "scene", **_spheres(96)})
    assert nesting["deepest"] > 3, nesting


def test_an_error_on_a_constructors_own_thread_reaches_the_caller(monkeypatch, nesting):
    monkeypatch.setattr(load_nesting, "NESTING_LIMIT", 1)
    shapes = _spheres(24)
    shapes["bad"] = mi_sdf.sphere().to_dict(proxy_resolution=8, max_iter=0)
    with pytest.raises(Exception, match="max_iter"):
        mi.load_dict({"type": "scene", **shapes})
