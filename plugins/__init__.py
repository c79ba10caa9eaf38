"""Mitsuba-facing layer of mi_sdf: the ``sdf`` shape, its node plugins
(``sdf_*``) and the SDF-aware integrators ``sdf_path``, ``sdf_volpath``, ``sdf_aov`` and ``sdf_prb``.

Mitsuba keeps a plugin registry per variant, so registration runs for the
current variant and again whenever a JIT variant is set later.
"""

import mitsuba as mi


def _register_for_current_variant():
    variant = mi.variant()
    if variant is None or variant.startswith("scalar"):
        return  # the plugins build Dr.Jit kernels: JIT variants only
    # Imported here: these modules bind variant-specific Mitsuba classes.
    import importlib
    for name in ("nodes", "shape", "instances", "plan", "resolve", "prepared", "paths", "sdf_path",
                 "sdf_aov", "sdf_prb", "sdf_volpath"):
        module = importlib.import_module(f"{__name__}.{name}")
        importlib.reload(module)
    from . import nodes, sdf_aov, sdf_path, sdf_prb, sdf_volpath, shape
    nodes.register()
    shape.register()
    sdf_path.register()
    sdf_aov.register()
    sdf_prb.register()
    sdf_volpath.register()


def _on_variant_change(old, new):
    _register_for_current_variant()


def install():
    mi.detail.add_variant_callback(_on_variant_change)
    _register_for_current_variant()
