"""Dual contouring places vertices a slab of cells at a time: the mesh must
not depend on where the slabs end (the suite's resolutions fit one slab, so
small slabs are forced here)."""

import numpy as np

import mi_sdf
from mi_sdf import meshing


def test_slabs_give_the_same_mesh(monkeypatch):
    node = (mi_sdf.box(half_extents=(0.75,) * 3) & mi_sdf.sphere(radius=1.0)) \
        - mi_sdf.infinite_cylinder(radius=0.42)
    one = meshing.contour(node, resolution=24)
    monkeypatch.setattr(meshing, "SLAB", 37)  # odd: slabs end inside runs of multi-patch cells too
    many = meshing.contour(node, resolution=24)
    assert np.array_equal(one[1], many[1])
    assert np.allclose(one[0], many[0], rtol=0, atol=1e-12)
