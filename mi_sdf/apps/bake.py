"""Baking: a scene with ``sdf`` shapes as a plain Mitsuba scene.

The scene file is re-serialised element by element: every ``sdf`` shape
becomes a ``ply`` mesh (dual contouring, :mod:`.meshing`) or Mitsuba's own
``sdfgrid`` (the field sampled on a grid, a ``.vol`` file; a shape that is one
grid leaf keeps its own samples), keeping its BSDF
and its area emitter (meshes only: Mitsuba's sdfgrid cannot emit);
its media (``interior``/``exterior``) and any other child a Mitsuba shape
takes; mi_sdf's integrators become Mitsuba's (``sdf_path`` -> ``path``,
``sdf_volpath`` -> ``volpath``, ``sdf_prb`` -> ``prb``, ``sdf_aov`` ->
``aov``) with the same settings; top-level ``sdf_*`` nodes are dropped;
everything else (BSDFs, emitters, sensors, media, defaults, comments, those
before and after the root element too) carries over unchanged, relative file names rewritten to stay valid beside
the output. Mitsuba loads the result without mi_sdf. Every shape is checked
before anything is written, and the files appear together or not at all.
"""

from __future__ import annotations

import contextlib
import json
import os
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Mapping, Sequence

import mitsuba as mi
import numpy as np

from mi_sdf.core import meshing
from mi_sdf.core.grid import Grid
from mi_sdf.core.transforms import placed_leaf
from mi_sdf.core.node import Node
from mi_sdf.apps.mesh_files import file_stems, write_mesh
from mi_sdf.apps.output import atomic_path, atomic_paths

ROUTES = ("mesh", "sdfgrid")
INTEGRATORS = {"sdf_path": "path", "sdf_volpath": "volpath", "sdf_prb": "prb",
               "sdf_aov": "aov"}
#: Settings whose default differs between ours and Mitsuba's integrator
#: (Mitsuba's path and volpath default to max_depth -1, unbounded): written
#: out when the scene leaves them to the default.
DEFAULTS = {"sdf_path": {"max_depth": 6}, "sdf_volpath": {"max_depth": 6}}
#: Children of an sdf shape that a Mitsuba shape takes too (an inline SDF
#: node is a <texture>, the shape's own settings are properties).
SHAPE_CHILDREN = ("bsdf", "emitter", "medium", "sensor")
#: sdf_aov channel -> Mitsuba aov's "name:type" (iterations and residual have none).
AOV_TYPES = {"depth": "depth", "position": "position", "normal": "sh_normal", "uv": "uv",
             "duv_dx": "duv_dx", "duv_dy": "duv_dy"}
#: Grid samples of padding around the bounds of an sdfgrid.
GRID_PAD = 2
#: The samples sit this many sample spacings off the bounds' corner, so that
#: neither the faces of axis-aligned parts (which the bounds touch) nor the
#: planes through the bounds' centre pass through samples, at any resolution:
#: Mitsuba 3.9.1's sdfgrid loses hits where the surface goes exactly through
#: samples (a baked box renders darker than the sdf shape) and on rays
#: running along a line of samples.
SHIFT = 0.25
#: In OUT_files/: the file names the last bake wrote there, so that a re-bake
#: removes those of shapes that are gone (and nothing else).
MANIFEST = "bake-manifest.json"


def shape_ids(tree_root: ET.Element) -> tuple[list[ET.Element], list[str]]:
    """The ``sdf`` shape elements in document order, and the id of each (''
    for none: allowed when it is the only sdf shape, since the baked files
    are named by the ids; else ValueError)."""
    elements = [e for e in tree_root.iter("shape") if e.get("type") == "sdf"]
    if not elements:
        raise ValueError("the scene has no sdf shapes: nothing to bake")
    if len(elements) > 1 and any(not e.get("id") for e in elements):
        raise ValueError("with several sdf shapes, each needs an id (the baked files are "
                         "named by it)")
    return elements, [e.get("id") or "" for e in elements]


def _parse(path):
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    return ET.parse(path, parser)


def _outer_comments(path):
    """The comments before and after the root element, each list as XML
    text: ElementTree keeps only those inside the root (a scene file's
    description usually comes before ``<scene>``)."""
    before, after, depth, seen_root = [], [], 0, False
    for event, element in ET.iterparse(path, events=("start", "end", "comment")):
        if event == "start":
            depth += 1
            seen_root = True
        elif event == "end":
            depth -= 1
        elif depth == 0:
            (after if seen_root else before).append(ET.tostring(element, encoding="unicode"))
    return before, after


def _write_scene(tree, path, comments):
    """Write ``tree`` to ``path`` with the comments (before, after) around its root."""
    before, after = comments
    with open(path, "w", encoding="utf-8") as f:
        f.writelines(f"{comment}\n" for comment in before)
        tree.write(f, encoding="unicode", xml_declaration=False)
        f.writelines(f"\n{comment}" for comment in after)


def _relocate_filenames(tree_root, scene_dir, out_dir):
    """Relative file names are relative to the scene's folder: rewrite them
    relative to the output's folder."""
    for e in tree_root.iter():
        if e.tag == "string" and e.get("name") == "filename":
            value = e.get("value", "")
            if value and not os.path.isabs(value) and "$" not in value:
                e.set("value", os.path.relpath(os.path.join(scene_dir, value), out_dir))
    for e in tree_root.iter("include"):
        value = e.get("filename", "")
        if value and not os.path.isabs(value) and "$" not in value:
            e.set("filename", os.path.relpath(os.path.join(scene_dir, value), out_dir))


def _map_integrators(tree_root, notes):
    for e in tree_root.iter("integrator"):
        kind = e.get("type")
        if kind not in INTEGRATORS:
            continue
        e.set("type", INTEGRATORS[kind])
        given = {child.get("name") for child in e}
        for name, value in DEFAULTS.get(kind, {}).items():
            if name not in given:
                ET.SubElement(e, "integer", name=name, value=str(value))
        if kind == "sdf_aov":
            channels = None
            for child in list(e):
                if child.get("name") == "aovs":
                    channels = [c.strip() for c in child.get("value", "").split(",") if c.strip()]
                    e.remove(child)
            channels = channels or ["depth", "position", "normal", "iterations", "residual"]
            kept = [c for c in channels if c in AOV_TYPES]
            dropped = [c for c in channels if c not in AOV_TYPES]
            if dropped:
                notes.append(f"aov has no {', '.join(dropped)} channel (mi_sdf's own): "
                             f"left out")
            ET.SubElement(e, "string", name="aovs",
                          value=",".join(f"{c}:{AOV_TYPES[c]}" for c in kept) or "depth:depth")


def _kept_children(element, sdf_ids):
    """Children of an sdf shape that a plain shape keeps: its BSDF, area
    emitter and media, inline or by reference, and comments; nothing of the
    SDF itself (its node, its to_world and tracing settings)."""
    return [child for child in element if child.tag in SHAPE_CHILDREN
            or child.tag is ET.Comment
            or (child.tag == "ref" and child.get("id") not in sdf_ids)]


@contextlib.contextmanager
def all_or_none(paths: Sequence[str]) -> Iterator[list[str]]:
    """Yield a temporary path for each of ``paths``, all renamed into place
    when the block succeeds; on any error or interrupt none is left, nor any
    folder made for them."""
    made = set()
    for path in paths:
        folder = os.path.dirname(os.path.abspath(path))
        while not os.path.isdir(folder):
            made.add(folder)
            folder = os.path.dirname(folder)
    try:
        with atomic_paths(*paths) as temps:
            yield [temps] if len(paths) == 1 else temps
    except BaseException:
        for folder in sorted(made, key=len, reverse=True):  # innermost first
            with contextlib.suppress(OSError):
                os.rmdir(folder)
        raise


def grid_samples(node: Node, resolution: int) -> tuple[np.ndarray, mi.ScalarTransform4f]:
    """(values, to_world) of an sdfgrid of ``resolution`` samples along each
    side of a cube around the bounds (GRID_PAD samples of margin). Mitsuba's
    convention: the grid spans [0,1]^3, mapped by to_world (a uniform scale
    and a translation), sample i at i / (resolution - 1); values (z, y, x, 1)
    float32, distances in those [0,1]^3 units."""
    resolution = meshing.check_resolution(resolution)
    b = meshing.bounded_box(node, "bake")
    lo, hi = np.array(b.min, dtype=np.float64), np.array(b.max, dtype=np.float64)
    cells = resolution - 1 - 2 * GRID_PAD  # the bounds' share of the grid
    if cells < 1:
        raise ValueError(f"bake: resolution must exceed {2 * GRID_PAD + 1}, got {resolution}")
    h = float((hi - lo).max()) / cells
    side = h * (resolution - 1)
    origin = (lo + hi) / 2 - side / 2 + SHIFT * h
    axis = np.arange(resolution) * h
    z, y, x = np.meshgrid(axis, axis, axis, indexing="ij")
    points = origin + np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    values = meshing.evaluate(node, points) / side
    to_world = mi.ScalarTransform4f().translate(origin.tolist()).scale(side)
    return values.astype(np.float32).reshape(resolution, resolution, resolution, 1), to_world


def grid_leaf_samples(node: Node) -> tuple[np.ndarray, mi.ScalarTransform4f] | None:
    """(values, to_world) of a tree that is one grid leaf, placed or not:
    its own samples and placement, as they are (a grid leaf has sdfgrid's
    meaning, so nothing is resampled); None for any other tree."""
    leaf, matrix, _ = placed_leaf(node)
    if not isinstance(leaf, Grid):
        return None
    return leaf.p["values"][..., None], mi.ScalarTransform4f(matrix)


def sdfgrid_normals(node: Node) -> str:
    """The ``normals`` of the sdfgrid baked from ``node``: a grid leaf's
    own, sdfgrid's default ("smooth") for any other tree."""
    leaf = placed_leaf(node)[0]
    return leaf.normals if isinstance(leaf, Grid) else "smooth"


def _write_sdfgrid(new, node, label, resolution, path, notes):
    """Write the samples of ``node``'s sdfgrid at ``path`` and its settings
    into the element ``new``; a tree that is one grid leaf keeps its own
    samples, which ``notes`` tells (``label`` names the shape)."""
    own = grid_leaf_samples(node)
    if own is not None:
        nz, ny, nx = own[0].shape[:3]
        size = f"{nx}³" if nx == ny == nz else f"{nx}×{ny}×{nz}"
        notes.append(f"shape '{label}' keeps its {size} samples (--resolution is not used "
                     f"for it)")
    values, to_world = own or grid_samples(node, resolution)
    write_grid(values, path)
    if sdfgrid_normals(node) != "smooth":
        ET.SubElement(new, "string", name="normals", value=sdfgrid_normals(node))
    ET.SubElement(ET.SubElement(new, "transform", name="to_world"), "matrix",
                  value=_matrix_text(to_world))


def write_grid(values: np.ndarray, path: str) -> None:
    """Write a (z, y, x, 1) grid as a Mitsuba .vol file, atomically."""
    with atomic_path(path) as tmp:
        mi.VolumeGrid(np.ascontiguousarray(values)).write(tmp)


def _matrix_text(transform):
    m = np.array(transform.matrix, dtype=np.float64)
    return " ".join(repr(float(v)) for v in m.ravel())


def _checked_size(route, resolution, max_error):
    """(resolution, to_mesh's size argument) of bake's arguments, checked."""
    if route not in ROUTES:
        raise ValueError(f"bake: route must be one of {ROUTES}, got {route!r}")
    resolution = meshing.check_resolution(resolution, "resolution")
    if max_error is not None and route != "mesh":
        raise ValueError("bake: max_error makes meshes only (an sdfgrid takes resolution)")
    return resolution, {"resolution": resolution} if max_error is None else \
        {"max_error": max_error}


def bake(scene_path: str, shapes: Mapping[str, mi.Mesh], out_xml: str, route: str = "mesh",
         resolution: int = 256,
         max_error: float | None = None) -> tuple[list[str], list[str]]:
    """Write ``out_xml``, a plain Mitsuba scene of ``scene_path`` whose sdf
    shapes (``shapes``: id -> loaded SDFShape) are baked to meshes or
    sdfgrids in the folder ``<OUT>_files`` beside it, named by the shapes'
    ids (:func:`.mesh_files.file_stems`). Files that an earlier bake listed
    in that folder's MANIFEST and this one does not write are removed once
    the new files are in place. Returns the notes (what the plain scene
    leaves out) and the files written.

    Every shape is checked before anything is written (ValueError naming
    the shape: one in a shapegroup, one that emits light baked as an
    sdfgrid), and the meshes or grids, the manifest and the scene file
    appear together or not at all (:func:`all_or_none`), so a failed bake
    never leaves a scene that names missing files. ``max_error``: meshes within it, adaptive."""
    resolution, size = _checked_size(route, resolution, max_error)
    tree = _parse(scene_path)
    comments = _outer_comments(scene_path)
    root = tree.getroot()
    elements, ids = shape_ids(root)
    out_dir = os.path.dirname(os.path.abspath(out_xml))
    stem = os.path.splitext(os.path.basename(out_xml))[0]
    files_dir = f"{stem}_files"
    notes = []
    sdf_ids = {e.get("id") for e in root if e.tag == "texture"
               and (e.get("type") or "").startswith("sdf_")}
    _relocate_filenames(root, os.path.dirname(os.path.abspath(scene_path)), out_dir)
    parents = {child: parent for parent in root.iter() for child in parent}
    baked = []  # (element, id, node, kept children), all checked before any is written
    stems = file_stems(ids)
    for element, shape_id, stem in zip(elements, ids, stems):
        label = shape_id or stem
        if parents[element].tag == "shapegroup":
            raise ValueError(f"sdf shape '{label}' sits in a shapegroup: baking instanced "
                             f"sdf shapes is not supported yet")
        if shape_id not in shapes:
            raise ValueError(f"sdf shape '{label}' is in the file but not in the loaded "
                             f"scene")
        kept = _kept_children(element, sdf_ids)
        if route == "sdfgrid" and any(c.tag == "emitter" for c in kept):
            raise ValueError(f"sdf shape '{label}' emits light, and Mitsuba's sdfgrid "
                             f"cannot be an area emitter: bake it --as mesh")
        baked.append((element, stem, shapes[shape_id].root, kept))
    ext = "ply" if route == "mesh" else "vol"
    names = [f"{stem}.{ext}" for stem in stems]
    rels = [f"{files_dir}/{name}" for name in names]
    written = [os.path.join(out_dir, rel) for rel in rels]
    manifest = os.path.join(out_dir, files_dir, MANIFEST)
    earlier = _listed(manifest)
    with all_or_none(written + [manifest, out_xml]) as temps:
        with open(temps[-2], "w", encoding="utf-8") as f:
            json.dump({"scene": os.path.basename(out_xml), "files": names}, f, indent=1)
        for (element, shape_id, node, kept), rel, tmp in zip(baked, rels, temps):
            new = ET.Element("shape", type="ply" if route == "mesh" else "sdfgrid")
            if element.get("id"):
                new.set("id", element.get("id"))
            ET.SubElement(new, "string", name="filename", value=rel)
            if route == "mesh":
                write_mesh(node.to_mesh(**size, name=shape_id), tmp)
            else:
                _write_sdfgrid(new, node, element.get("id") or shape_id, resolution, tmp,
                               notes)
            new.extend(kept)
            new.tail = element.tail
            parent = parents[element]
            parent.insert(list(parent).index(element), new)
            parent.remove(element)
        for e in [e for e in root if e.tag == "texture" and e.get("id") in sdf_ids]:
            root.remove(e)
        _map_integrators(root, notes)
        _write_scene(tree, temps[-1], comments)
    for name in set(earlier) - set(names):
        with contextlib.suppress(FileNotFoundError):
            os.remove(os.path.join(out_dir, files_dir, name))
    return notes, written


def _listed(manifest):
    """The file names a bake's MANIFEST lists (plain names in its folder
    only; none if it is missing or unreadable)."""
    try:
        with open(manifest, encoding="utf-8") as f:
            names = json.load(f)["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return []
    return [n for n in names if isinstance(n, str) and n not in (MANIFEST, "", ".", "..")
            and os.path.basename(n) == n]
