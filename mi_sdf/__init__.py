"""mi_sdf: sphere-traced CSG signed distance functions for Mitsuba 3.

Importing this package points Dr.Jit at a working libLLVM (before any
variant is set) and registers the ``sdf`` shape, its node plugins and the
SDF-aware integrators with Mitsuba for every JIT variant that is set.
"""

from . import llvm as _llvm

LIBLLVM_PATH = _llvm.configure()

from .node import Node  # noqa: E402
from .primitives import (box, capped_cone, capped_cylinder, capsule, ellipsoid,  # noqa: E402
                         infinite_cylinder, octahedron, plane, rounded_box, sphere, torus)
from .operations import (complement, difference, intersection, offset, shell,  # noqa: E402
                         smooth_difference, smooth_intersection, smooth_union, union)
from .transforms import bend, elongate, repeat, rotate, scale, transform, translate, twist  # noqa: E402
from .tracing import TraceResult, trace  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "Node", "TraceResult", "trace",
    "box", "capped_cone", "capped_cylinder", "capsule", "ellipsoid", "infinite_cylinder",
    "octahedron", "plane", "rounded_box", "sphere", "torus",
    "complement", "difference", "intersection", "offset", "shell", "smooth_difference",
    "smooth_intersection", "smooth_union", "union",
    "bend", "elongate", "repeat", "rotate", "scale", "transform", "translate", "twist",
]

from . import plugins as _plugins  # noqa: E402  (the Mitsuba layer, shipped alongside)

_plugins.install()
