"""What mi_sdf's integrators (``sdf_path``, ``sdf_volpath``, ``sdf_aov`` and
``sdf_prb``) share before any tracing: their parameters, read and checked;
the scene's placements, kept between renders; the prepared scene of each
render; and the refusal to render parameters with gradients that an
integrator does not compute.

``max_depth`` follows Mitsuba's ``path`` and ``prb``: -1 means unbounded
(:data:`UNBOUNDED_DEPTH`), 1 shows only directly visible emitters, 2 direct
illumination.

One base class, made for each Mitsuba base (:func:`_sdf_integrator`): a
class bound by nanobind takes one base only, so that a mixin beside
``mi.SamplingIntegrator`` or Mitsuba's ``RBIntegrator`` is not possible.
"""

import mitsuba as mi
# (Mitsuba reloads mitsuba.python.ad for each variant it sets; the alias
# mitsuba.ad.integrators keeps the classes of the variant first imported.)
from mitsuba.python.ad.integrators.common import RBIntegrator

from mi_sdf.plugins.scene.placements import TableCache
from mi_sdf.plugins.scene.plan import UNBOUNDED_DEPTH
from mi_sdf.plugins.scene.prepared import for_render


def _sdf_integrator(mitsuba_base):
    """The base class of the ``sdf_*`` integrators deriving from
    ``mitsuba_base``. Subclasses set ``NAME`` (the plugin's, which its
    messages start with), ``PATH_SETTINGS`` (whether it reads
    ``max_depth``, ``rr_depth`` and ``hide_emitters``),
    ``REFUSES_GRADIENTS`` (whether an SDF whose parameters carry gradients
    is an error, not a silent zero) and ``DESCRIBED`` (the attributes its
    ``to_string`` names)."""

    class SDFIntegrator(mitsuba_base):
        NAME = None
        PATH_SETTINGS = True
        REFUSES_GRADIENTS = True
        DESCRIBED = ("max_depth", "rr_depth", "hide_emitters")

        def __init__(self, props):
            # (Checked before Mitsuba's base reads them: one line naming the
            # parameter, whichever base it is.)
            settings = path_settings(self.NAME, props) if self.PATH_SETTINGS else None
            super().__init__(props)
            if settings is not None:
                self.max_depth, self.rr_depth, self.hide_emitters = settings
            #: The scene's placements, kept between renders.
            self.tables = TableCache()

        def prepared(self, scene):
            """The :class:`~mi_sdf.plugins.scene.prepared.PreparedScene` of
            this render (decided per scene before tracing: only the effects
            it calls for), an SDF with gradients refused where
            ``REFUSES_GRADIENTS``."""
            prepared = for_render(scene, self)
            if self.REFUSES_GRADIENTS:
                refuse_gradients(prepared.plan, self.NAME)
            return prepared

        def aov_names(self):
            return []

        def to_string(self):
            described = ", ".join(f"{key}={getattr(self, key)}" for key in self.DESCRIBED)
            return f"{type(self).__name__}[{described}]"

    SDFIntegrator.__name__ = SDFIntegrator.__qualname__ = f"SDF{mitsuba_base.__name__}"
    return SDFIntegrator


#: The base of ``sdf_path``, ``sdf_volpath`` and ``sdf_aov``.
SDFSamplingIntegrator = _sdf_integrator(mi.SamplingIntegrator)
#: The base of ``sdf_prb``: Mitsuba's base of path replay backpropagation.
SDFRBIntegrator = _sdf_integrator(RBIntegrator)


def path_settings(name, props):
    """(max_depth, rr_depth, hide_emitters) of path tracer ``name``, checked;
    max_depth -1 (unbounded) becomes :data:`UNBOUNDED_DEPTH`."""
    max_depth, rr_depth = props.get("max_depth", 6), props.get("rr_depth", 5)
    for key, value, low in (("max_depth", max_depth, -1), ("rr_depth", rr_depth, 1)):
        # (bool is an int subclass: true is not a depth)
        if not isinstance(value, int) or isinstance(value, bool) or value < low:
            raise ValueError(f"{name}: parameter '{key}' must be an integer >= {low}, "
                             f"got {value!r}")
    return (UNBOUNDED_DEPTH if max_depth == -1 else max_depth), rr_depth, \
        checked_flag(name, "hide_emitters", props.get("hide_emitters", False))


def checked_flag(name, key, value):
    """``value`` of integrator ``name``'s boolean parameter ``key``, checked."""
    if not isinstance(value, bool):
        raise ValueError(f"{name}: parameter '{key}' must be true or false, got {value!r}")
    return value


def refuse_gradients(plan, name):
    """Integrator ``name`` computes no derivatives: an SDF whose parameters
    carry gradients is an error, not a silent zero."""
    for shape in plan.sdfs:
        if shape.requires_grad():
            raise ValueError(f"{name}: the parameters of sdf shape '{shape.id()}' have "
                             f"gradients enabled, which {name} does not compute; "
                             f"render with the differentiable 'sdf_prb' integrator")
