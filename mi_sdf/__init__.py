"""mi_sdf: sphere-traced CSG signed distance functions for Mitsuba 3.

Build a tree of nodes in Python (or in a scene file: ``sdf_<name>``
elements), render it as a ``type: sdf`` shape (``node.to_dict()``) with the
``sdf_path`` integrator, or trace rays through it with :func:`trace`. The
defaults of every factory are its node's ``PARAMS``, the ones the scene
format uses. ``help(mi_sdf.<name>)`` gives the parameters, defaults,
exactness, Lipschitz bound and an example of each.

Primitives (exact SDFs, Lipschitz bound 1, unless noted)::

    sphere(radius, center)                       ball
    box(half_extents, center)                    axis-aligned box
    rounded_box(half_extents, radius, center)    box with rounded edges
    torus(major_radius, minor_radius, center)    ring in the xz-plane, around y
    capsule(a, b, radius)                        segment a-b dilated by radius
    capped_cylinder(radius, half_height, center) cylinder along y
    infinite_cylinder(radius, center)            along y; unbounded
    capped_cone(half_height, bottom_radius, top_radius, center)  frustum along y
    plane(normal, offset)                        half-space n.p <= offset; unbounded
    octahedron(size, center)                     regular octahedron
    ellipsoid(radii, center)                     a bound, not exact
    grid(values | filename, to_world)            sampled distances (a .vol file or
                                                 an array) over the unit cube; a bound
    from_mesh(mesh, resolution, allow_open)      a closed triangle mesh (file or
                                                 mi.Mesh) as a grid leaf; a bound

Set operations (bounds; Lipschitz bound the largest of the operands')::

    union(*nodes)              a | b   exact outside for exact operands
    intersection(*nodes)       a & b
    difference(a, *subtract)   a - b
    complement(a)              -a      exact where a is; unbounded

Blends and offsets (bounds; the operands' Lipschitz bound)::

    smooth_union(a, b, k)  smooth_intersection(a, b, k)  smooth_difference(a, b, k)
    offset(a, radius)          a.offset(radius)    dilate (r > 0) or erode (r < 0)
    shell(a, thickness)        a.shell(thickness)  hollow layer |f| - thickness

Transforms and warps (the child's Lipschitz bound; repeat: at least 1)::

    translate(node, offset)    rotate(node, axis, angle)    also node.translate(...), ...
    scale(node, factor)        transform(node, to_world)
                               exact for similarities of exact nodes, else bounds
    twist(node, rate)          bend(node, rate)             bounds
    elongate(node, amount)     repeat(node, spacing, count) bounds

Tracing, sweeps and the node interface::

    trace(node, ray, ...) -> TraceResult   defaults: those of the sdf shape
    sweep(scene_file, {key: (start, stop, count)}, folder, ...) -> frame paths

Exact ray queries for integrators of one's own (meshes and SDFs together;
Mitsuba's ``scene.ray_intersect`` sees the sdf shapes' proxy meshes)::

    ray_intersect(scene, ray, active, coherent, *, ray_flags) -> mi.SurfaceInteraction3f
    ray_test(scene, ray, active) -> mi.Bool
    spawn_ray(scene, si, d), spawn_ray_to(scene, si, target) -> mi.Ray3f  off SDF surfaces
    Node: eval, grad, normal, bbox, exact, lipschitz, to_dict, ...
    node.named(id)             its parameters' keys <shape id>.<id>.<param> in a shape

Importing this package points Dr.Jit at a libLLVM it can use, where one is
installed (a missing one is reported when an ``llvm_*`` variant is
selected), and registers the ``sdf`` shape, its node plugins and the
SDF-aware integrators with Mitsuba for every JIT variant that is set.
"""

from mi_sdf import llvm as _llvm

LIBLLVM_PATH = _llvm.configure()

from mi_sdf.core.node import Node  # noqa: E402
from mi_sdf.core.primitives import (box, capped_cone, capped_cylinder, capsule, ellipsoid,  # noqa: E402
                         infinite_cylinder, octahedron, plane, rounded_box, sphere, torus)
from mi_sdf.core.operations import (complement, difference, intersection, offset, shell,  # noqa: E402
                         smooth_difference, smooth_intersection, smooth_union, union)
from mi_sdf.core.grid import grid  # noqa: E402
from mi_sdf.core.mesh_leaf import from_mesh  # noqa: E402
from mi_sdf.core.transforms import bend, elongate, repeat, rotate, scale, transform, translate, twist  # noqa: E402
from mi_sdf.core.tracing import TraceResult, trace  # noqa: E402
from mi_sdf.apps.sweep import sweep  # noqa: E402  (the function; the module stays mi_sdf.apps.sweep in imports)
from mi_sdf.apps.ray_queries import ray_intersect, ray_test, spawn_ray, spawn_ray_to  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "Node", "TraceResult", "trace", "sweep",
    "ray_intersect", "ray_test", "spawn_ray", "spawn_ray_to",
    "box", "capped_cone", "capped_cylinder", "capsule", "ellipsoid", "infinite_cylinder",
    "octahedron", "plane", "rounded_box", "sphere", "torus", "grid", "from_mesh",
    "complement", "difference", "intersection", "offset", "shell", "smooth_difference",
    "smooth_intersection", "smooth_union", "union",
    "bend", "elongate", "repeat", "rotate", "scale", "transform", "translate", "twist",
]

from mi_sdf import plugins as _plugins  # noqa: E402  (the Mitsuba layer, shipped alongside)

_plugins.install()
