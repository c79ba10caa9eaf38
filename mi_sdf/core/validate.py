"""Parameter checks shared by every node constructor.

Each check raises ``ValueError`` (or ``TypeError`` for a value of the wrong
kind) whose message names the function and the parameter, so that a bad
scene or script fails where the mistake was made, never inside a kernel.
Nothing is clamped or repaired.
"""

import math
import numbers
import re

import numpy as np


def _is_number(x):
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def real(func, name, value):
    """A finite real number."""
    if not _is_number(value):
        try:  # Dr.Jit / numpy scalars
            value = float(value)
        except (TypeError, ValueError):
            raise TypeError(f"{func}(): parameter '{name}' must be a number, "
                            f"got {type(value).__name__} {value!r}") from None
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{func}(): parameter '{name}' must be finite, got {value}")
    return value


def positive(func, name, value):
    """A finite number > 0."""
    value = real(func, name, value)
    if value <= 0:
        raise ValueError(f"{func}(): parameter '{name}' must be > 0, got {value}")
    return value


def non_negative(func, name, value):
    """A finite number >= 0."""
    value = real(func, name, value)
    if value < 0:
        raise ValueError(f"{func}(): parameter '{name}' must be >= 0, got {value}")
    return value


def vector3(func, name, value):
    """Three finite numbers (tuple, list, numpy or Dr.Jit array)."""
    if _is_number(value) or isinstance(value, str):
        raise TypeError(f"{func}(): parameter '{name}' must be a vector of 3 numbers, "
                        f"got {value!r}")
    try:
        items = list(value)
    except TypeError:
        raise TypeError(f"{func}(): parameter '{name}' must be a vector of 3 numbers, "
                        f"got {type(value).__name__}") from None
    if len(items) != 3:
        raise ValueError(f"{func}(): parameter '{name}' must have 3 components, "
                         f"got {len(items)}")
    return tuple(real(func, f"{name}[{i}]", x) for i, x in enumerate(items))


def positive_vector3(func, name, value):
    """Three finite numbers, each > 0."""
    v = vector3(func, name, value)
    for i, x in enumerate(v):
        if x <= 0:
            raise ValueError(f"{func}(): parameter '{name}[{i}]' must be > 0, got {x}")
    return v


def non_negative_vector3(func, name, value):
    """Three finite numbers, each >= 0."""
    v = vector3(func, name, value)
    for i, x in enumerate(v):
        if x < 0:
            raise ValueError(f"{func}(): parameter '{name}[{i}]' must be >= 0, got {x}")
    return v


def nonzero_vector3(func, name, value):
    """Three finite numbers, not all zero."""
    v = vector3(func, name, value)
    if math.hypot(*v) == 0:
        raise ValueError(f"{func}(): parameter '{name}' must not be the zero vector")
    return v


def integer_in_range(func, label, value, low, high, unit, not_integer=ValueError):
    """``value`` as an int in [low, high] (a number of ``unit``: cells,
    samples), else one line naming ``func`` and ``label`` (``"--resolution"``,
    ``"parameter 'resolution'"``); a value that is no integer raises
    ``not_integer``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise not_integer(f"{func}(): {label} must be an integer number of {unit}, "
                          f"got {value!r}")
    if not low <= value <= high:
        raise ValueError(f"{func}(): {label} must be between {low} and {high} {unit}, "
                         f"got {value}")
    return int(value)


def count3(func, name, value):
    """Three integers >= 0 (repetition counts)."""
    v = vector3(func, name, value)
    for i, x in enumerate(v):
        if x < 0 or x != int(x):
            raise ValueError(f"{func}(): parameter '{name}[{i}]' must be an integer >= 0, "
                             f"got {x}")
    return tuple(int(x) for x in v)


def matrix4(func, name, value):
    """A finite, affine, invertible 4x4 matrix (``mi.ScalarTransform4f``,
    ``ScalarAffineTransform4d``, nested lists or numpy) -> tuple of 16 floats."""
    from mi_sdf.core.values import is_transform
    m = value.matrix if is_transform(value) else value
    try:
        m = np.array(m, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{func}(): parameter '{name}' must be a 4x4 transform, "
                        f"got {type(value).__name__}") from None
    if m.shape == (16,):  # a host value, as matrix4 returns it
        m = m.reshape(4, 4)
    if m.shape != (4, 4):
        raise ValueError(f"{func}(): parameter '{name}' must be 4x4, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{func}(): parameter '{name}' has non-finite entries")
    if not np.allclose(m[3], (0, 0, 0, 1)):
        raise ValueError(f"{func}(): parameter '{name}' must be affine "
                         f"(last row 0 0 0 1), got {m[3].tolist()}")
    sv = np.linalg.svd(m[:3, :3], compute_uv=False)
    if sv[-1] <= 1e-9 * max(sv[0], 1e-300):
        raise ValueError(f"{func}(): parameter '{name}' is singular (not invertible): "
                         f"singular values {sv.tolist()}")
    return tuple(float(x) for x in m.ravel())


def grid_values(func, name, value):
    """A grid of signed distances: a 3D array (nz, ny, nx), x fastest as in
    Mitsuba's ``VolumeGrid`` (a trailing channel axis of 1 is dropped), at
    least 2 samples along each axis, every value finite -> a read-only
    float32 numpy array."""
    try:
        array = np.array(value, dtype=np.float32)
    except (TypeError, ValueError):
        raise TypeError(f"{func}(): parameter '{name}' must be an array of numbers, "
                        f"got {type(value).__name__}") from None
    if array.ndim == 4 and array.shape[3] == 1:
        array = array[..., 0]
    if array.ndim != 3:
        raise ValueError(f"{func}(): parameter '{name}' must be a 3D grid (nz, ny, nx), "
                         f"got shape {array.shape}")
    if min(array.shape) < 2:
        raise ValueError(f"{func}(): parameter '{name}' needs at least 2 samples along "
                         f"each axis, got shape {array.shape}")
    bad = np.count_nonzero(~np.isfinite(array))
    if bad:
        raise ValueError(f"{func}(): parameter '{name}' has {bad} non-finite value(s) "
                         f"(NaN or infinity)")
    array = np.ascontiguousarray(array)
    array.flags.writeable = False
    return array


def node(func, name, value):
    """A child node of the SDF tree."""
    from mi_sdf.core.node import Node
    if not isinstance(value, Node):
        raise TypeError(f"{func}(): parameter '{name}' must be an SDF node, "
                        f"got {type(value).__name__}")
    return value


#: Keys of unnamed nodes in Mitsuba's dict format (``Node.to_dict`` writes
#: them): positions, never ids.
POSITIONAL_KEY = re.compile(r"root|child_\d+")


def node_id(func, value):
    """A node's id: a non-empty string without '.' (it is one level of an
    ``mi.traverse`` key), not a positional key (``root``, ``child_N``) nor
    ``type`` or ``id`` (keys of Mitsuba's dicts)."""
    if not isinstance(value, str) or not value:
        raise TypeError(f"{func}(): a node's id must be a non-empty string, got {value!r}")
    if "." in value:
        raise ValueError(f"{func}(): node id {value!r} contains '.': an id is one level "
                         f"of a parameter key")
    if POSITIONAL_KEY.fullmatch(value):
        raise ValueError(f"{func}(): node id {value!r} is the key of an unnamed node's "
                         f"position (root, child_N)")
    if value in ("type", "id"):
        raise ValueError(f"{func}(): node id {value!r} is a key of Mitsuba's dict format")
    return value
