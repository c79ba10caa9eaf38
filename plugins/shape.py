"""The ``sdf`` shape plugin.

.. list-table::
   :widths: 20 15 65

   * - (nested node)
     - ``sdf_*``
     - Exactly one SDF node element: the root of the CSG tree.
   * - bsdf
     - BSDF
     - Any Mitsuba BSDF (default: diffuse).
   * - to_world
     - transform
     - Places the whole tree (composed with the nodes' own ``to_world``).
   * - eps
     - float
     - Convergence threshold of sphere tracing, in world units. (Default:
       4e-6 x the diagonal of the tree's bounding box, so that hits are
       rendering-grade, below 1e-4 of the object's size, at any scale)
   * - max_iter
     - integer
     - Distance evaluations per ray before giving up; only rays crawling
       along a surface (grazing, or inside near-tangent chords) come near it.
       (Default: 1024)
   * - method
     - string
     - Tracing strategy: ``hart`` (the paper's Figure 1), ``relaxed``
       (over-relaxation with a safe fallback), ``local`` (steps by local
       distance bounds: longer where a warp's global bound is loose), ``csg``
       (set operations decided on the ray, closed-form convex primitives,
       other subtrees traced on their own bound) or ``auto``: ``csg`` for
       trees with set operations or closed-form primitives on top, ``local``
       for warps, else ``hart`` (``mi-sdf render --explain`` says which and
       why). (Default: ``auto``)
   * - omega
     - float
     - Over-relaxation factor of ``relaxed``, in [1, 2). (Default: 1.6)
   * - relative
     - boolean
     - Threshold eps·t instead of eps (a cone of half-angle eps). (Default: false)
   * - refine
     - boolean
     - Refine hits by bracketing and regula falsi, below eps. (Default: false)

Mitsuba 3.9.1 cannot run Python intersection code inside its own ray
traversal, so the shape hands Mitsuba a *proxy*: a zero-area triangle whose
bounds are the SDF's bounding box. It is never hit by Embree, but it carries
the BSDF, the id and the bounds (scene bounding sphere) of the SDF. The
integrators of this package (``sdf_path``, ``sdf_aov``) find SDF hits by
sphere tracing (:mod:`.resolve`). Mitsuba's own C++ integrators (``path``,
``direct``, ...) never see the SDF: it is invisible to them, and the
``mi-sdf`` command refuses such scenes.
"""

import mitsuba as mi
import numpy as np

from mi_sdf import tracing, values
from .nodes import NodePlugin, SceneError


#: Default eps as a fraction of the bounding-box diagonal. The accuracy-
#: versus-time benchmark finds Hart at eps ~ 4e-6 of the scene size the
#: cheapest setting whose 99th-percentile hit error stays below 1e-4 of the
#: size on every scene (grazing hits, error eps/cos, set the 99th percentile).
DEFAULT_RELATIVE_EPS = 4e-6


def _diagonal(b):
    return float(np.linalg.norm(np.array(b.max) - np.array(b.min)))


class SDFShape(mi.Mesh):
    def __init__(self, props):
        where = f"sdf shape '{props.id()}'" if props.id() else "sdf shape"
        roots, mesh_props = [], mi.Properties()
        settings = {"eps": None, "max_iter": 1024, "method": "auto",
                    "omega": tracing.DEFAULT_OMEGA, "relative": False, "refine": False}
        to_world = None
        for key in props.keys():
            value = props[key]
            if isinstance(value, NodePlugin):
                roots.append(value.node)
            elif isinstance(value, mi.BSDF):
                mesh_props[key] = value
            elif isinstance(value, mi.Emitter):
                raise SceneError(f"{where}: area emitters on SDF shapes are not supported; "
                                 f"put the emitter on a mesh")
            elif isinstance(value, mi.Object):
                raise SceneError(f"{where}: unexpected child '{key}' "
                                 f"({value.class_name()}); expected SDF nodes (sdf_*) "
                                 f"and a BSDF")
            elif key == "to_world":
                to_world = value
            elif key in settings:
                settings[key] = value
            else:
                raise SceneError(f"{where}: unknown parameter '{key}'; expected "
                                 f"{sorted(settings) + ['to_world', 'bsdf']}")
        if len(roots) != 1:
            raise SceneError(f"{where}: expects exactly one SDF node child (sdf_*), "
                             f"got {len(roots)}")
        try:
            self.root = roots[0] if to_world is None else roots[0].transform(to_world)
            bounds = tracing.bounded_box(self.root, "sdf")
            if settings["eps"] is None:
                settings["eps"] = DEFAULT_RELATIVE_EPS * _diagonal(bounds)
            self.eps, self.max_iter, method = tracing.check_settings(
                "sdf", settings["eps"], settings["max_iter"], settings["method"],
                settings["omega"])
            for flag in ("relative", "refine"):
                if not isinstance(settings[flag], bool):
                    raise TypeError(f"sdf(): parameter '{flag}' must be a boolean, "
                                    f"got {settings[flag]!r}")
            self.settings = {"eps": self.eps, "max_iter": self.max_iter,
                             "omega": float(settings["omega"]),
                             "relative": settings["relative"], "refine": settings["refine"]}
            self.set_method(method, "set in the scene")
        except (TypeError, ValueError) as e:
            raise SceneError(f"{where}: {e}") from None

        super().__init__(props.id() or "sdf", 3, 1, mesh_props)
        self.set_id(props.id())
        # Mitsuba's scene loader merges plain meshes that share a BSDF into one
        # mesh, which would replace the proxies by a single C++ Mesh. Meshes
        # with attributes are never merged: mark the proxy with one.
        self.add_attribute("face_sdf_proxy", 1, [1.0])
        self._update_proxy()

    def set_method(self, method, reason):
        """Use tracing strategy ``method`` (``auto``: the one the tree calls
        for); ``reason`` is what ``--explain`` reports for an explicit one."""
        tracing.check_settings("sdf", self.eps, self.max_iter, method)
        if method == "auto":
            method, reason = tracing.choose_method(self.root)
            reason = "auto: " + reason
        self.method, self.method_reason = method, reason
        self.settings["method"] = method

    # ---------------------------------------------------------------- proxy
    def _update_proxy(self):
        """Fill the zero-area proxy triangle spanning the SDF's bounds."""
        b = self.root.bbox()
        lo, hi = list(b.min), list(b.max)
        self._own_traversal = False
        params = mi.traverse(self)
        params["vertex_positions"] = mi.Float(lo + hi + lo)
        params["faces"] = mi.UInt32([0, 1, 2])
        params.update()
        self._own_traversal = True

    # ----------------------------------------------------- scene parameters
    def traverse(self, callback):
        if not self._own_traversal:
            return super().traverse(callback)
        callback.put("bsdf", self.bsdf(), mi.ParamFlags.Differentiable)
        # Every node parameter, as the kernel value its node reads: a value
        # written here is what the next render uses, gradients included.
        for path, node in self.root.walk("root"):
            for name, value in node.v.items():
                differentiable = values.kind_of(node.PARAMS[name][0]).differentiable
                callback.put(f"{path}.{name}", value, mi.ParamFlags.Differentiable
                             if differentiable else mi.ParamFlags.NonDifferentiable)

    def parameters_changed(self, keys=()):
        if not self._own_traversal:
            return super().parameters_changed(keys)
        # Mitsuba passes only the last component of each key ('radius'),
        # which is ambiguous in a tree, and has already written the new
        # values into the nodes' kernel values. Re-validate every node,
        # children before parents (parents derive bounds from children);
        # on an error restore every node as it was, so nothing is applied.
        tree = list(self.root.walk("root"))
        saved = [(node, dict(node.p)) for _, node in tree]
        try:
            for path, node in reversed(tree):
                try:
                    node.set_params(dict(node.v))
                except (TypeError, ValueError) as e:
                    raise SceneError(f"sdf shape '{self.id()}': {self._changed_keys(f'{self.id()}.{path}', node)}"
                                     f"{e}") from None
            tracing.bounded_box(self.root, f"sdf shape '{self.id()}'")
        except ValueError:
            for node, host in reversed(saved):
                for name, value in node.v.items():
                    kind = values.kind_of(node.PARAMS[name][0])
                    mi.set_property(value, kind.kernel(host[name]))
                node.set_params(dict(node.v))
            raise
        self._update_proxy()

    @staticmethod
    def _changed_keys(prefix, node):
        """'key = value: ' for the parameters of ``node`` whose written value
        differs from the one it holds (what the error is about)."""
        changed = []
        for name, value in node.v.items():
            kind = values.kind_of(node.PARAMS[name][0])
            host = kind.host(value)
            if not np.array_equal(np.ravel(np.asarray(host, dtype=float)),
                                  np.ravel(np.asarray(node.p[name], dtype=float))):
                changed.append(f"parameter '{prefix}.{name}' = {host}")
        return ", ".join(changed) + ": " if changed else ""

    def requires_grad(self):
        """Does a node parameter of this shape carry a gradient?"""
        return self.root.requires_grad()

    def to_string(self):
        return f"SDFShape[id={self.id()!r}, {self.settings}, root={self.root!r}]"


def register():
    mi.register_shape("sdf", lambda props: SDFShape(props))
