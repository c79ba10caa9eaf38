"""Mitsuba-facing layer of mi_sdf, in three folders, each importing only
those before it:

- :mod:`.shape`: the ``sdf`` shape (:mod:`.shape.sdf_shape`), its node
  plugins ``sdf_<node>`` and its proxy mesh;
- :mod:`.scene`: what a scene holds for the SDF-aware integrators (the
  plan, the placement tables and hierarchy, the lights) and its ray queries;
- :mod:`.integrators`: ``sdf_path``, ``sdf_volpath``, ``sdf_aov`` and
  ``sdf_prb`` over one path sampler.

Mitsuba keeps a plugin registry per variant, so registration runs for the
current variant and again whenever a JIT variant is set later.
"""

import importlib

import mitsuba as mi

# In import order: each module binds the current variant's Mitsuba classes
# when it is (re)loaded.
_MODULES = (
    "shape.nodes", "shape.proxy", "shape.sdf_shape",
    "scene.instances", "scene.mesh_scene", "scene.lights", "scene.plan", "scene.resolve", "scene.prepared",
    "integrators.paths", "integrators.sdf_path", "integrators.sdf_aov",
    "integrators.sdf_prb", "integrators.sdf_volpath",
)
_REGISTERING = ("shape.nodes", "shape.sdf_shape", "integrators.sdf_path", "integrators.sdf_aov",
                "integrators.sdf_prb", "integrators.sdf_volpath")


def _register_for_current_variant():
    variant = mi.variant()
    if variant is None or variant.startswith("scalar"):
        return  # the plugins build Dr.Jit kernels: JIT variants only
    for name in _MODULES:
        importlib.reload(importlib.import_module(f"{__name__}.{name}"))
    for name in _REGISTERING:
        importlib.import_module(f"{__name__}.{name}").register()


def _on_variant_change(old, new):
    _register_for_current_variant()


def install():
    mi.detail.add_variant_callback(_on_variant_change)
    _register_for_current_variant()
