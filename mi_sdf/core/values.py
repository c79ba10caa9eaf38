"""The one value model of node parameters: numbers, points, vectors, counts
and transforms, as the host sees them and as kernels see them.

Every parameter has two faces:

- the *host* value: plain Python (a float, a 3-tuple, a 16-tuple for a
  4x4 matrix), detached from any gradient. Validation, bounding boxes,
  Lipschitz bounds and exactness are computed from it;
- the *kernel* value: a Dr.Jit array of the parameter's natural type
  (``mi.Float``, ``mi.Point3f``, ``mi.Vector3f``, ``mi.Transform4f``),
  made opaque so that kernels take it as an input: a changed value reuses
  the compiled kernel. It is what ``mi.traverse`` exposes, what scene
  updates write into, and what carries gradients into ``eval``.

A :class:`Kind` converts between the faces and to the scene format; the
validators of :mod:`mi_sdf.core.validate` each have one (:func:`kind_of`).
A grid's samples are one parameter of the :class:`TensorKind`: a read-only
float32 numpy array on the host, an ``mi.TensorXf`` in kernels.
"""

import numbers

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_sdf.core import validate


def is_transform(value):
    """A Mitsuba transform (``Transform4f``, ``ScalarTransform4d``...)? (Not
    ``hasattr(value, "matrix")``: Dr.Jit vectors read that as a swizzle.)"""
    return "Transform" in type(value).__name__


def is_jit(value):
    """A Dr.Jit array or a Mitsuba JIT transform?"""
    if is_transform(value):
        return dr.is_jit_v(value.matrix)
    return dr.is_jit_v(value)


def _numbers(value):
    """Detached host copy of a Dr.Jit value as a numpy array."""
    if is_transform(value):
        value = value.matrix
    array = np.array(dr.detach(value), dtype=np.float64)
    if array.ndim and array.shape[-1] == 1:
        array = array[..., 0]  # a JIT array of width 1
    return array


class Kind:
    """How a parameter of one kind is held on the host, in kernels and in
    scene files. ``differentiable``: whether a gradient may be enabled on
    it (integer counts may not)."""

    def __init__(self, name, jit_type, differentiable=True):
        self.name, self.jit_type, self.differentiable = name, jit_type, differentiable

    def host(self, value):
        """A plain Python value the validator takes (Dr.Jit values are read
        back, detached; everything else is passed through to be checked)."""
        if not is_jit(value):
            return value
        if dr.width(value) != 1:
            raise ValueError(f"a parameter holds one value, not {dr.width(value)} "
                             f"(a Dr.Jit array of width {dr.width(value)})")
        array = _numbers(value)
        if self.name == "matrix":
            return array.reshape(4, 4)
        return float(array.reshape(-1)[0]) if self.name == "scalar" else \
            tuple(float(x) for x in array.reshape(-1))

    def kernel(self, host, opaque=True):
        """A new kernel value of the natural type for a host value, opaque
        (a kernel input) unless told otherwise."""
        cls = getattr(mi, self.jit_type)
        if self.name == "matrix":
            value = cls(np.array(host, dtype=np.float64).reshape(4, 4))
        elif self.name == "scalar":
            value = cls(host)
        else:
            value = cls(*host)
        if opaque:
            dr.make_opaque(value)
        return value

    def adopt(self, value):
        """A kernel value the user gave (possibly with gradients), as the
        natural type, made opaque (its gradient graph is kept)."""
        cls = getattr(mi, self.jit_type)
        if not isinstance(value, cls):
            value = cls(value.matrix if is_transform(value) else value)
        dr.make_opaque(value)
        return value

    def scene(self, host):
        """The value ``mi.load_dict`` takes."""
        if self.name == "matrix":
            return mi.ScalarTransform4f(np.array(host).reshape(4, 4))
        if self.name == "scalar":
            return host
        return mi.ScalarVector3f(*host)

    def from_properties(self, value):
        """A value read from Mitsuba ``Properties`` -> a value for the validator."""
        if self.name == "matrix" or isinstance(value, (numbers.Number, str)):
            return value
        try:
            return tuple(float(x) for x in value)
        except TypeError:
            return value


class TensorKind(Kind):
    """An array of values (a grid's samples): a read-only float32 numpy
    array on the host (what the validator returns), ``mi.TensorXf`` of the
    same shape in kernels and in ``mi.traverse``, where a gradient on it is
    a gradient per sample."""

    def host(self, value):
        if is_jit(value):
            return np.array(dr.detach(value), dtype=np.float32)
        return value

    def kernel(self, host, opaque=True):
        value = mi.TensorXf(np.asarray(host, dtype=np.float32))
        if opaque:
            dr.make_opaque(value)
        return value

    def adopt(self, value):
        if not isinstance(value, mi.TensorXf):
            value = mi.TensorXf(value)
        dr.make_opaque(value)
        return value

    def scene(self, host):
        return mi.TensorXf(np.asarray(host, dtype=np.float32))

    def from_properties(self, value):
        return value


SCALAR = Kind("scalar", "Float")
POINT = Kind("point", "Point3f")
VECTOR = Kind("vector", "Vector3f")
COUNTS = Kind("counts", "Vector3f", differentiable=False)
MATRIX = Kind("matrix", "Transform4f")
TENSOR = TensorKind("tensor", "TensorXf")

_KINDS = {
    validate.real: SCALAR, validate.positive: SCALAR, validate.non_negative: SCALAR,
    validate.vector3: POINT,
    validate.positive_vector3: VECTOR, validate.non_negative_vector3: VECTOR,
    validate.nonzero_vector3: VECTOR,
    validate.count3: COUNTS,
    validate.matrix4: MATRIX,
    validate.grid_values: TENSOR,
}


def kind_of(check):
    """The kind of the parameters a validator checks."""
    return _KINDS[check]


def attach(host_kernel, source):
    """``host_kernel`` (a value computed on the host, e.g. in double
    precision) carrying the gradient of ``source`` (the same quantity
    computed in Dr.Jit): equal in value to the first, differentiable like
    the second. Without gradients it is the host value alone."""
    if not dr.grad_enabled(source):
        return host_kernel
    return host_kernel + (source - dr.detach(source))
