"""Mitsuba-facing layer of mi_sdf, in three folders, each importing only
those before it:

- :mod:`.shape`: the ``sdf`` shape (:mod:`.shape.sdf_shape`), its node
  plugins ``sdf_<node>`` and its proxy mesh;
- :mod:`.scene`: what a scene holds for the SDF-aware integrators (the
  plan, the placement tables and hierarchy, the lights), its exact ray
  queries and the boundary geometry of gradients;
- :mod:`.integrators`: ``sdf_path``, ``sdf_volpath``, ``sdf_aov`` and
  ``sdf_prb`` over one path sampler.

Mitsuba keeps a plugin registry per variant, so registration runs for the
current variant and again whenever a JIT variant is set later: every module
that binds Mitsuba classes is reloaded first, so that its classes derive
from the new variant's. A plugin that cannot be registered is reported on
stderr in one line, naming it and the variant.
"""

import importlib
import sys

import mitsuba as mi

# Every module of this layer, in import order: each binds the current
# variant's Mitsuba classes (base classes, Dr.Jit structs) when it is
# (re)loaded, and must find the classes of the modules it imports reloaded.
MODULES = (
    "shape.nodes", "shape.load_nesting", "shape.proxy", "shape.sdf_shape",
    "scene.instances", "scene.groups", "scene.bvh", "scene.placements", "scene.mesh_scene",
    "scene.lights", "scene.plan", "scene.dispatch", "scene.queries", "scene.boundary",
    "scene.prepared", "scene.user_queries",
    "integrators.base", "integrators.hit_record", "integrators.paths",
    "integrators.sdf_path", "integrators.sdf_aov", "integrators.sdf_prb",
    "integrators.sdf_volpath",
)
#: The modules that register plugins: (module, its plugin class, the Mitsuba base it must
#: derive from in the current variant, the plugin names it registers).
_PLUGINS = (
    ("shape.nodes", "NodePlugin", "Texture", "the sdf_* node plugins"),
    ("shape.sdf_shape", "SDFShape", "Shape", "sdf"),
    ("integrators.sdf_path", "SDFPathIntegrator", "Integrator", "sdf_path"),
    ("integrators.sdf_aov", "SDFAOVIntegrator", "Integrator", "sdf_aov"),
    ("integrators.sdf_prb", "SDFPRBIntegrator", "Integrator", "sdf_prb"),
    ("integrators.sdf_volpath", "SDFVolpathIntegrator", "Integrator", "sdf_volpath"),
)


def _register_for_current_variant():
    variant = mi.variant()
    if variant is None or variant.startswith("scalar"):
        return  # the plugins build Dr.Jit kernels: JIT variants only
    for name in MODULES:
        try:
            importlib.reload(importlib.import_module(f"{__name__}.{name}"))
        except Exception as e:  # (one line: the modules after it would build on it)
            print(f"mi_sdf: could not load plugins.{name} for variant {variant}: {e}; "
                  f"the mi_sdf plugins are not registered", file=sys.stderr)
            return
    for name, cls, base, plugin in _PLUGINS:
        module = importlib.import_module(f"{__name__}.{name}")
        try:
            if not issubclass(getattr(module, cls), getattr(mi, base)):
                raise TypeError(f"{cls} derives from another variant's mitsuba.{base}")
            module.register()
        except Exception as e:  # (one line, and the other plugins still register)
            print(f"mi_sdf: could not register {plugin} for variant {variant}: {e}",
                  file=sys.stderr)


def _on_variant_change(old, new):
    _register_for_current_variant()


def install():
    mi.detail.add_variant_callback(_on_variant_change)
    _register_for_current_variant()
