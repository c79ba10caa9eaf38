"""One instance of every node type, for properties that must hold for all."""

import mi_sdf


def _base():
    return mi_sdf.box(half_extents=(0.5, 0.35, 0.25))


CATALOGUE = {
    "sphere": lambda: mi_sdf.sphere(radius=0.6, center=(0.1, 0, 0)),
    "box": _base,
    "rounded_box": lambda: mi_sdf.rounded_box(half_extents=(0.5, 0.4, 0.3), radius=0.1),
    "torus": lambda: mi_sdf.torus(major_radius=0.6, minor_radius=0.2),
    "capsule": lambda: mi_sdf.capsule(a=(-0.4, 0, 0), b=(0.4, 0.2, 0), radius=0.2),
    "capped_cylinder": lambda: mi_sdf.capped_cylinder(radius=0.4, half_height=0.5),
    "capped_cone": lambda: mi_sdf.capped_cone(half_height=0.5, bottom_radius=0.5, top_radius=0.1),
    "octahedron": lambda: mi_sdf.octahedron(size=0.7),
    "ellipsoid": lambda: mi_sdf.ellipsoid(radii=(0.8, 0.4, 0.3)),
    "plane_clip": lambda: mi_sdf.sphere(radius=0.7) & mi_sdf.plane(normal=(1, 1, 0), offset=0.2),
    "cylinder_clip": lambda: mi_sdf.infinite_cylinder(radius=0.3) & mi_sdf.box(),
    "union": lambda: mi_sdf.sphere(radius=0.5) | _base().translate((0.4, 0, 0)),
    "intersection": lambda: mi_sdf.sphere(radius=0.6) & _base(),
    "difference": lambda: _base() - mi_sdf.sphere(radius=0.4, center=(0.3, 0.2, 0)),
    "csg_part": lambda: (mi_sdf.box(half_extents=(0.75,) * 3) & mi_sdf.sphere(radius=1.0)) - mi_sdf.union(
        *[mi_sdf.infinite_cylinder(radius=0.42).rotate(axis, 90) for axis in ((0, 1, 0), (1, 0, 0), (0, 0, 1))]),
    "complement_clip": lambda: mi_sdf.box() & -mi_sdf.sphere(radius=0.5),
    "offset": lambda: _base().offset(0.1),
    "erode": lambda: _base().offset(-0.1),
    "shell": lambda: mi_sdf.sphere(radius=0.6).shell(0.05),
    "smooth_union": lambda: mi_sdf.smooth_union(mi_sdf.sphere(radius=0.4), _base().translate((0.4, 0, 0)), k=0.2),
    "smooth_intersection": lambda: mi_sdf.smooth_intersection(mi_sdf.sphere(radius=0.6), _base(), k=0.2),
    "smooth_difference": lambda: mi_sdf.smooth_difference(_base(), mi_sdf.sphere(radius=0.4, center=(0.4, 0, 0)), k=0.2),
    "rigid": lambda: _base().rotate((1, 2, 3), 50).translate((0.2, -0.1, 0.3)),
    "uniform_scale": lambda: _base().scale(1.8),
    "nonuniform_scale": lambda: mi_sdf.sphere(radius=0.5).scale((2.0, 0.5, 1.0)),
    "shear": lambda: _base().transform([[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0.3, 1, 0], [0, 0, 0, 1]]),
    "twist": lambda: mi_sdf.twist(mi_sdf.box(half_extents=(0.4, 0.8, 0.2)), rate=120),
    "bend": lambda: mi_sdf.bend(mi_sdf.box(half_extents=(0.8, 0.1, 0.2)), rate=90),
    "elongate": lambda: mi_sdf.elongate(mi_sdf.sphere(radius=0.3), (0.4, 0.0, 0.2)),
    "repeat": lambda: mi_sdf.repeat(mi_sdf.sphere(radius=0.2), spacing=(0.6, 0.6, 0.6), count=(1, 0, 1)),
}
