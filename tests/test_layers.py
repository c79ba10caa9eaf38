"""The package's folders are layers: each imports only the layers below it.

    mi_sdf.core                 node algebra, tracing, meshing
    mi_sdf.plugins.shape        the sdf shape, its node plugins, its proxy
    mi_sdf.plugins.scene        the scene plan, placements, lights, ray queries
    mi_sdf.plugins.integrators  the sdf_* integrators
    mi_sdf.apps                 command line, sweeps, baking, frozen renders

Read from the source (every ``import`` and ``from ... import``, at any
depth, relative ones resolved), so that a lazy import inside a function
counts as much as one at the top of a module.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ["mi_sdf.core", "mi_sdf.plugins.shape", "mi_sdf.plugins.scene",
          "mi_sdf.plugins.integrators", "mi_sdf.apps"]


def _module_name(path):
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[0] == "plugins":
        parts = ["mi_sdf"] + parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path):
    """The dotted names of the mi_sdf modules that ``path`` imports."""
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            yield base
            yield from (f"{base}.{alias.name}" for alias in node.names)


def _layer(name):
    found = [k for k, layer in enumerate(LAYERS) if name == layer or name.startswith(layer + ".")]
    return found[0] if found else None


def _sources():
    for folder in ("mi_sdf", "plugins"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path.name != "__init__.py" or _layer(_module_name(path)) is not None:
                yield path


@pytest.mark.parametrize("path", list(_sources()), ids=lambda p: str(p.relative_to(ROOT)))
def test_a_module_imports_only_its_own_layer_and_those_below(path):
    own = _layer(_module_name(path))
    if own is None:
        pytest.skip("the package's top: it imports every layer to register and export")
    upward = sorted({name for name in _imports(path)
                     if (_layer(name) or -1) > own})
    assert not upward, f"{path.relative_to(ROOT)} ({LAYERS[own]}) imports {upward}"


def test_every_module_lies_in_a_layer():
    stray = [str(p.relative_to(ROOT)) for p in _sources() if _layer(_module_name(p)) is None
             and p.name != "__init__.py" and p.name != "llvm.py"]
    assert not stray, f"modules outside the layers: {stray}"


def test_variant_registration_reloads_every_plugin_module():
    """Each module of the Mitsuba layer binds the variant's classes when it
    is loaded: one left out of the reload keeps the first variant's."""
    from mi_sdf import plugins
    on_disk = {str(p.relative_to(ROOT / "plugins").with_suffix("")).replace("/", ".")
               for p in (ROOT / "plugins").rglob("*.py") if p.name != "__init__.py"}
    assert set(plugins.MODULES) == on_disk
