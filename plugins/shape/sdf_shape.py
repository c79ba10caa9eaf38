"""The ``sdf`` shape plugin.

.. list-table::
   :widths: 20 15 65

   * - (nested node)
     - ``sdf_*``
     - Exactly one SDF node element: the root of the CSG tree.
   * - bsdf
     - BSDF
     - Any Mitsuba BSDF (default: diffuse).
   * - emitter
     - emitter
     - An ``area`` emitter: the surface emits; ``sdf_path`` and ``sdf_prb``
       sample it (:mod:`mi_sdf.plugins.scene.lights`). (Default: none)
   * - interior, exterior
     - medium
     - Participating media inside and outside the surface, as on Mitsuba's
       shapes (rendered by ``sdf_volpath``; a ``null`` BSDF makes the
       surface an index-matched boundary).
   * - to_world
     - transform
     - Places the whole tree (composed with the nodes' own ``to_world``); the
       parameter ``<id>.to_world``, as on Mitsuba's shapes. (Default: identity)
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
   * - proxy_resolution
     - integer
     - Cells, along the longest side of the bounds, of the mesh that
       Mitsuba's own integrators see (below); 0: no mesh, the shape is
       invisible to them. Spheres and boxes (placed by any affine map) get a
       closed-form mesh instead (a box's is exact). (Default: 32)

Mitsuba 3.9.1 cannot run Python intersection code inside its own ray
traversal, so the shape hands Mitsuba a *proxy* (:mod:`.proxy`): a closed
mesh of the part carrying its BSDF, area emitter, media and id. Mitsuba's
own integrators (``path``, ``volpath``, ``aov``, ``direct``, ``prb``,
``ptracer``, ...) render that mesh: the shape is approximate to them (its
faces a small fraction of a percent of the part's size off the surface at
the default resolution, shading normals interpolated across CSG creases),
and an area emitter on it lights through Mitsuba's sampling of the
triangles. A shape logs, when it is loaded, what those integrators see of
it (:func:`.proxy.log_loaded`). The integrators of this package
(``sdf_path``, ``sdf_volpath``, ``sdf_prb``, ``sdf_aov``) never see the
proxy: their tracer (:mod:`mi_sdf.plugins.scene.queries`) asks a scene of
the other shapes for mesh hits and finds SDF hits by sphere tracing;
:mod:`mi_sdf.plugins.scene.lights` samples SDF emitters exactly. Python
code of one's own gets the exact surface from ``mi_sdf.ray_intersect`` and
the other queries of :mod:`mi_sdf.apps.ray_queries`, and from the shape's
own ``ray_intersect``, ``ray_test``, ``ray_intersect_preliminary``,
``compute_surface_interaction``, ``sample_direction`` and ``pdf_direction``
(Python methods: Mitsuba's C++ calls of them,
``pi.compute_surface_interaction`` among them, reach the proxy);
``bbox``, ``surface_area`` and ``sample_position`` are the proxy's. After
``params.update()`` the proxy follows the new surface
(:meth:`SDFShape.refresh_proxy`: a sphere's or box's anew, a meshed part
moved with its placement or its vertices projected onto the surface; it
is logged when that leaves it more than twice as far off as a fresh mesh,
:meth:`SDFShape.remesh_proxy` meshes anew). While the parameters carry
gradients (an optimisation loop) it is left as it was: Mitsuba would
rebuild its BVH every step for integrators that cannot use them.

Parameters (``mi.traverse``): ``<id>.bsdf...``, ``<id>.to_world``, and every
node parameter as ``<id>.<path>.<name>``: the path is ``root`` for the top
node, ``root.0``, ``root.1``... for its children, and a node's id where the
scene gives it one (its unnamed descendants' paths continue from it).
"""

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_sdf.core import tracing, values
from mi_sdf.core.grid import Grid
from mi_sdf.core.node import TINY, normalize_or, opaque
from mi_sdf.core.transforms import Transform, transform
from mi_sdf.plugins.shape import load_nesting, proxy
from mi_sdf.plugins.shape.nodes import NodePlugin, SceneError


#: Re-attached hits: |∇f·d| is floored at this fraction of |∇f| (a grazing
#: angle of 0.6°), bounding the 1/cos growth of dt/dθ at silhouettes.
COS_FLOOR = 1e-2

#: Step of :meth:`SDFShape._slope_along`, in units of the part's size: far
#: below a grid's cells, far above float32's resolution of the field.
SLOPE_STEP = 1e-3

#: Shading normals that are not the surface's own (a grid leaf's smooth
#: normals) are bent towards the viewer where their cosine with it falls
#: below this (:func:`face_the_viewer`).
FACING_BLEND = 0.05

#: The exact ray queries of a shape on its own, for its Shape API from
#: Python (:meth:`SDFShape.ray_intersect`...): set by the scene layer
#: (:class:`mi_sdf.plugins.scene.user_queries.ShapeQueries`), where every SDF
#: hit is found and which this layer, below it, cannot import.
SHAPE_QUERIES = None

#: The shape's own keys (``<id>.to_world``, ``<id>.bsdf``...) and parameters,
#: which no node id may take.
RESERVED_IDS = frozenset({"to_world", "bsdf", "emitter", "interior", "exterior",
                          "proxy_resolution", *tracing.DEFAULTS})


class SDFShape(mi.Mesh):
    """The ``sdf`` shape (parameters: the module's docstring): its
    ``placement`` (a transform node holding ``to_world`` over the scene's
    ``tree``), the tree placed by it, ``root`` (what is traced), the tracer
    ``settings`` that :func:`mi_sdf.trace` takes, and, as the ``mi.Mesh``
    Mitsuba sees, its ``proxy``."""

    def __init__(self, props):
        where = f"sdf shape '{props.id()}'" if props.id() else "sdf shape"
        roots, mesh_props = [], mi.Properties()
        settings = dict(tracing.DEFAULTS)  # the defaults trace() has
        to_world, resolution = None, proxy.DEFAULT_RESOLUTION
        for key in props.keys():
            value = props[key]
            if isinstance(value, NodePlugin):
                roots.append(value.node)
            elif isinstance(value, (mi.BSDF, mi.Emitter)):
                # (An area emitter attaches to the proxy as to any shape: hits
                # read it through si.emitter(); plugins/scene/lights.py samples it.)
                mesh_props[key] = value
            elif isinstance(value, mi.Medium) and key in ("interior", "exterior"):
                # The proxy holds them as Mitsuba's shapes do, so that an
                # SDF hit's si.target_medium() reports them (its normal
                # points outward).
                mesh_props[key] = value
            elif isinstance(value, mi.Object):
                raise SceneError(f"{where}: unexpected child '{key}' "
                                 f"({value.class_name()}); expected SDF nodes (sdf_*), "
                                 f"a BSDF, an area emitter and 'interior'/'exterior' media")
            elif key == "to_world":
                to_world = value
            elif key == "proxy_resolution":
                resolution = value
            elif key in settings:
                settings[key] = value
            else:
                raise SceneError(f"{where}: unknown parameter '{key}'; expected "
                                 f"{sorted(settings) + ['to_world', 'proxy_resolution', 'bsdf']}")
        if len(roots) != 1:
            raise SceneError(f"{where}: expects exactly one SDF node child (sdf_*), "
                             f"got {len(roots)}")
        try:
            self.placement = Transform(roots[0], **({} if to_world is None
                                                    else {"to_world": to_world}))
            self._check_ids()
            self.root = self._placed()
            self.bends_shading = _normals_not_the_surfaces(self.tree)
            bounds = tracing.bounded_box(self.root, "sdf")
            #: Size of the part (the bounding-box diagonal): the unit of the
            #: default eps and of the silhouette band of sdf_prb. Both follow a
            #: scale written into to_world later (:meth:`_follow_scale`).
            self.diagonal = tracing.bbox_diagonal(bounds)
            default_eps = settings["eps"] is None
            if default_eps:
                settings["eps"] = tracing.default_eps(self.root, "sdf")
            self.eps, self.max_iter, method = tracing.check_settings(
                "sdf", settings["eps"], settings["max_iter"], settings["method"],
                settings["omega"])
            for flag in ("relative", "refine"):
                if not isinstance(settings[flag], bool):
                    raise TypeError(f"sdf(): parameter '{flag}' must be a boolean, "
                                    f"got {settings[flag]!r}")
            self._sized = (self.diagonal, self.eps if default_eps else None,
                           _linear_scale(self._placement_matrix()))
            self.settings = {"eps": self.eps, "max_iter": self.max_iter,
                             "omega": float(settings["omega"]),
                             "relative": settings["relative"], "refine": settings["refine"]}
            self.set_method(method, "set in the scene")
        except (TypeError, ValueError) as e:
            raise SceneError(f"{where}: {e}") from None
        try:
            #: Cells of the proxy mesh along the longest side (0: no mesh).
            self.proxy_resolution = proxy.check_resolution(resolution)
            self.proxy = proxy.build(self.root, self.proxy_resolution)
            self._proxy_stale = False
        except ValueError as e:
            raise SceneError(f"{where}: {e}") from None

        super().__init__(props.id() or "sdf", dr.width(self.proxy.points),
                         self.proxy.triangle_count, mesh_props, has_vertex_normals=True)
        self.set_id(props.id())
        # Mitsuba's scene loader merges plain meshes that share a BSDF into one
        # mesh, which would replace the proxies by a single C++ Mesh. Meshes
        # with attributes are never merged: mark the proxy with one.
        self.add_attribute("face_sdf_proxy", 1, [1.0] * self.proxy.triangle_count)
        self._update_proxy()
        proxy.log_loaded(self)

    # ------------------------------------------------------------ placement
    @property
    def tree(self):
        """The node tree as the scene gives it, below the placement."""
        return self.placement.children[0]

    def _placed(self):
        """The tree placed by ``to_world``: the tree itself under the
        identity (nothing added to what is traced), else with the placement
        folded into its top transform (:func:`mi_sdf.core.transforms.transform`),
        carrying the gradient of either."""
        m = self.placement.v["to_world"]
        with dr.resume_grad():
            moving = dr.grad_enabled(m)
        if not moving and np.array_equal(self.placement.matrix(), np.eye(4)):
            return self.tree
        return transform(self.tree, m if moving else self.placement.matrix())

    def _placement_matrix(self):
        """The host 4x4 map that moves the whole part: ``to_world`` and the
        tree's top transform, which :meth:`_placed` folds together."""
        m = self.placement.matrix()
        return m @ self.tree.matrix() if isinstance(self.tree, Transform) else m

    def _check_ids(self):
        """Node ids name keys: unique within the shape, none of its own."""
        seen = {}
        for _, node in self.tree.walk():
            if node.name is None:
                continue
            if node.name in RESERVED_IDS:
                raise ValueError(f"node id '{node.name}' is a name of the shape's own "
                                 f"(its parameters or keys); give the node another id")
            if seen.get(node.name) is node:
                raise ValueError(f"node id '{node.name}' names one node at two places of "
                                 f"the tree: reuse by <ref> inside one shape is not "
                                 f"supported (write the node out at each place); and "
                                 f"Mitsuba's loader merges identical node elements, ids "
                                 f"aside: make them differ, or load the scene with "
                                 f"optimize=False")
            if node.name in seen:
                raise ValueError(f"node id '{node.name}' is given twice; node ids name "
                                 f"parameter keys and are unique within a shape (in a "
                                 f"dict a child's key is its id: rename one, or key the "
                                 f"children child_0, child_1, ...)")
            seen[node.name] = node

    def _parameter_nodes(self):
        """(path, node) of the nodes whose parameters are keys: the
        placement (path '', key ``to_world``), then the tree (``root``, or
        the top node's id) with its descendants, parents first."""
        return [("", self.placement), *self.tree.walk(self.tree.name or "root")]

    def _key(self, path, name):
        """The ``mi.traverse`` key of parameter ``name`` of the node at ``path``."""
        return f"{self.id()}.{_local_key(path, name)}"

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
        """Write ``self.proxy`` (:mod:`.proxy`) into the mesh Mitsuba sees."""
        self._own_traversal = False
        params = mi.traverse(self)
        params["vertex_positions"] = dr.ravel(self.proxy.points)
        params["vertex_normals"] = dr.ravel(self.proxy.normals)
        params["faces"] = dr.ravel(self.proxy.faces)
        params["face_sdf_proxy"] = dr.full(mi.Float, 1.0, self.proxy.triangle_count)
        params.update()
        self._own_traversal = True

    def proxy_has_area(self):
        """Do Mitsuba's own integrators see this shape (a proxy mesh)?"""
        return self.proxy.has_area

    # ----------------------------------------------------- scene parameters
    def traverse(self, callback):
        if not self._own_traversal:
            return super().traverse(callback)
        callback.put("bsdf", self.bsdf(), mi.ParamFlags.Differentiable)
        # Every node parameter, as the kernel value its node reads: a value
        # written here is what the next render uses, gradients included.
        # (to_world moves silhouettes: discontinuous, as on Mitsuba's shapes.)
        for path, node in self._parameter_nodes():
            for name, value in node.v.items():
                differentiable = values.kind_of(node.PARAMS[name][0]).differentiable
                flags = mi.ParamFlags.Differentiable if differentiable \
                    else mi.ParamFlags.NonDifferentiable
                if node is self.placement:
                    flags |= mi.ParamFlags.Discontinuous
                callback.put(_local_key(path, name), value, flags)

    def parameters_changed(self, keys=()):
        if not self._own_traversal:
            return super().parameters_changed(keys)
        # Mitsuba passes only the last component of each key ('radius'),
        # which is ambiguous in a tree, and has already written the new
        # values into the nodes' kernel values. Re-validate every node,
        # children before parents (parents derive bounds from children);
        # on an error restore every node as it was, so nothing is applied.
        tree = self._parameter_nodes()
        saved = [(node, dict(node.p)) for _, node in tree]
        moved_from = self._placement_matrix()
        try:
            for path, node in reversed(tree):
                self._refuse_gradients(path, node)
                try:
                    node.set_params(dict(node.v))
                except (TypeError, ValueError) as e:
                    raise SceneError(f"sdf shape '{self.id()}': "
                                     f"{self._changed_keys(path, node)}{e}") from None
            changed = [node for node, host in saved if not _same(host, node.p)]
            # (A folded placement copies the gradient graph of the values it
            # is made from: a new value with a gradient, equal or not, needs
            # a new copy.)
            placed = self._placed() if changed or self.placement.requires_grad() \
                or self.root.requires_grad() else self.root
            tracing.bounded_box(placed, f"sdf shape '{self.id()}'")
        except ValueError:
            for node, host in reversed(saved):
                for name, value in node.v.items():
                    kind = values.kind_of(node.PARAMS[name][0])
                    mi.set_property(value, kind.kernel(host[name]))
                node.set_params(dict(node.v))
            raise
        self.root = placed
        if not changed:
            return  # (a BSDF parameter, or the same values: the surface did not move)
        self._follow_scale()
        # Only the placement of the whole part changed: its proxy moves with it.
        placing = {id(self.placement)} | ({id(self.tree)} if isinstance(self.tree, Transform)
                                          else set())
        self._proxy_moved = (self._placement_matrix() @ np.linalg.inv(moved_from)) \
            if {id(node) for node in changed} <= placing else None
        if self.root.requires_grad():
            # An optimisation loop (params.update(opt)): refreshing the proxy
            # would cost Mitsuba a BVH rebuild per step, for integrators that
            # cannot use the gradients.
            if not self._proxy_stale:
                mi.Log(mi.LogLevel.Info, f"sdf shape '{self.id()}': its parameters carry "
                       f"gradients: its proxy mesh (what Mitsuba's own integrators see) "
                       f"follows at the next update without them, or shape.refresh_proxy()")
            self._proxy_stale, self._proxy_moved = True, None
        else:
            self.refresh_proxy()

    def _follow_scale(self):
        """Scale the size and, unless the scene set it, the eps (``_sized``:
        diagonal, default eps or None, scale as loaded) by how much
        the placement has scaled the part since loading: a part scaled up
        tenfold is traced and differentiated as one loaded ten times larger.
        (Rotations and translations leave both as they are.)"""
        diagonal, eps, scale = self._sized
        ratio = _linear_scale(self._placement_matrix()) / scale
        self.diagonal = diagonal * ratio
        if eps is not None:
            self.eps = self.settings["eps"] = eps * ratio

    def refresh_proxy(self):
        """Make the proxy follow the parameters (:func:`.proxy.refit`: a
        sphere's or box's anew, a meshed part's vertices projected onto the
        new surface); ``params.update()`` calls it unless the parameters
        carry gradients."""
        was_drifted = proxy.drifted(self.proxy)
        self.proxy = proxy.refit(self.proxy, self.root, self.proxy_resolution,
                                 getattr(self, "_proxy_moved", None))
        self._proxy_moved = None
        self._update_proxy()
        self._proxy_stale = False
        if proxy.drifted(self.proxy) and not was_drifted:
            proxy.log_drifted(self)

    def remesh_proxy(self):
        """Mesh the proxy anew at ``proxy_resolution`` (parameter changes
        only refit it: see :func:`.proxy.refit`)."""
        self.proxy = proxy.build(self.root, self.proxy_resolution)
        self._update_proxy()
        self._proxy_stale = False

    def _refuse_gradients(self, path, node):
        """A gradient enabled on a parameter that cannot have one (integer
        counts) is an error naming its key, not a silent zero."""
        with dr.resume_grad():
            for name, value in node.v.items():
                kind = values.kind_of(node.PARAMS[name][0])
                if not kind.differentiable and dr.grad_enabled(value):
                    raise SceneError(f"sdf shape '{self.id()}': parameter "
                                     f"'{self._key(path, name)}' cannot have a gradient "
                                     f"(it holds {kind.name}, integers)")

    def _changed_keys(self, path, node):
        """'key = value: ' for the parameters of the node at ``path`` whose
        written value differs from the one it holds (what the error is about)."""
        changed = []
        for name, value in node.v.items():
            kind = values.kind_of(node.PARAMS[name][0])
            host = kind.host(value)
            if not np.array_equal(np.ravel(np.asarray(host, dtype=float)),
                                  np.ravel(np.asarray(node.p[name], dtype=float))):
                shown = host.tolist() if isinstance(host, np.ndarray) else host  # (one line)
                if isinstance(host, np.ndarray) and host.size > 16:  # (a grid's samples)
                    shown = f"<array of shape {host.shape}>"
                changed.append(f"parameter '{self._key(path, name)}' = {shown}")
        return ", ".join(changed) + ": " if changed else ""

    def requires_grad(self):
        """Does a node parameter of this shape carry a gradient?"""
        return self.root.requires_grad()

    # ------------------------------------------------- surface interaction
    def kernel_bounds(self):
        """The tree's bounding box as kernel inputs (``mi.BoundingBox3f``)."""
        def make():
            b = self.root.bbox()
            return mi.BoundingBox3f(opaque(list(b.min), mi.Point3f),
                                    opaque(list(b.max), mi.Point3f))
        return self.root.derived("shape_bounds", make)

    def prepare(self):
        """Kernel constants of tracing and shading this shape, made before
        any kernel is traced (see :meth:`mi_sdf.core.node.Node.prepare`)."""
        tracing.prepare(self.root)
        self.kernel_bounds()

    def interaction(self, ray, t, active=True, shading=True, follow=False):
        """Complete ``SurfaceInteraction3f`` of a hit at ``t`` along ``ray``,
        so that every Mitsuba BSDF, texture and emitter query works unchanged;
        ``shading=False``: only its distance, point and normal (no texture
        coordinates, tangents, shading frame or ``wi``), for the derivative
        passes' queries that move a point or find a distance, where tracing
        the rest cost Python time even though its kernel code is dropped.

        The point and the normal are evaluated in the frame the march runs
        in, centred on the bounds (:func:`mi_sdf.core.tracing.prepare`): far from
        the origin, world float32 coordinates cannot resolve the surface,
        the centred ones can.

        When the node parameters or the ray carry gradients (under
        ``dr.resume_grad``), the hit is re-attached to them by the implicit
        function theorem:
        the march is detached, and t = t* - f_θ(x*)/(∇f·d) moves with the
        surface along the ray (only the derivative of f_θ(x*) enters; its
        value is the march's residual). The denominator is kept at least
        COS_FLOOR·|∇f| away from zero: at grazing hits the derivative of t
        grows as 1/cos, which the floor bounds (the silhouette itself is the
        boundary term's job). The normal then carries the derivative of the
        gradient at the moving point, curvature terms included. (Derivatives
        come from the tree in world coordinates, which carries every
        parameter, the shape's placement too; values from the centred frame.)

        ``follow`` (Mitsuba's ``RayFlags.FollowShape``): the point moves
        with the shape instead of along the ray (:meth:`_followed`), and
        ``t`` stays the march's, as on Mitsuba's sphere.

        A shape whose normals are not its surface's (``bends_shading``: a
        grid leaf's smooth normals) gets a shading frame that faces the
        viewer (:func:`face_the_viewer`; ``si.n`` stays the normal) on
        the side of the surface the ray arrives from (:meth:`_arrival_side`:
        from inside, the normal's flip), lit from the viewer's side as its
        surface is. Such a shape's hits
        are re-attached with the field's own slope along the ray
        (:meth:`_slope_along`) in the denominator, not ∇f·d: its
        reported gradient points along the shading normal."""
        frame = tracing.prepare(self.root)
        q = (ray.o - frame.centre) + ray.d * t
        g = frame.local.grad(q)
        p = frame.centre + q
        if self.root.requires_grad() or dr.grad_enabled(ray.o, ray.d):
            f_world = self.root.eval(ray(t))
            if dr.grad_enabled(f_world) and follow:
                p = self._followed(dr.detach(p))
                g = dr.replace_grad(dr.detach(g), self.root.grad(p))
            elif dr.grad_enabled(f_world):
                g0 = dr.detach(g)
                cos = self._slope_along(frame, q, ray.d) if self.bends_shading \
                    else dr.dot(g0, ray.d)
                floor = dr.maximum(COS_FLOOR * dr.norm(g0), TINY)
                den = dr.select(cos < 0, dr.minimum(cos, -floor), dr.maximum(cos, floor))
                t = t - (f_world - dr.detach(f_world)) / den
                p = dr.replace_grad(dr.detach(p), ray(t))
                g = dr.replace_grad(dr.detach(g), self.root.grad(p))
        n = normalize_or(g, -ray.d)
        si = dr.zeros(mi.SurfaceInteraction3f, dr.width(t))
        si.t = t
        si.p = p
        si.n = n
        si.time = ray.time
        si.wavelengths = ray.wavelengths
        si.shape = mi.ShapePtr(self)
        if not shading:
            return si
        # The primitive the hit lies on textures it, and its tangents orient
        # the shading frame, as Mitsuba's shapes do (initialize_sh_frame).
        si.uv, si.dp_du, si.dp_dv = frame.local.tex_frame(dr.detach(q))
        if self.bends_shading:
            side = self._arrival_side(frame, q, ray.d)
            si.sh_frame = mi.Frame3f(side * face_the_viewer(side * n, -ray.d))
        else:
            si.sh_frame = mi.Frame3f(n)
        si.initialize_sh_frame()
        si.wi = si.to_local(-ray.d)
        return si

    def _slope_along(self, frame, q, d):
        """df/dt along the ray at the centred point ``q`` (detached), by a
        central difference over SLOPE_STEP of the part's size: the field's
        own slope, where the gradient reported points along a shading
        normal instead (a grid leaf's smooth normals, which beside a
        silhouette can face away from the ray whose hit they shade)."""
        h = SLOPE_STEP * self.diagonal
        ahead, behind = (dr.detach(frame.local.eval(q + d * s)) for s in (h, -h))
        return (ahead - behind) / (2.0 * h)

    def _arrival_side(self, frame, q, d):
        """1 where the ray along ``d`` reaches the centred point ``q`` from
        outside the solid, -1 from inside: the sign of the field
        SLOPE_STEP of the part's size before ``q``, the side of the
        surface the ray has just crossed (unlike the slope's sign, which a
        ray grazing the surface from outside can make either)."""
        behind = dr.detach(frame.local.eval(dr.detach(q) - d * (SLOPE_STEP * self.diagonal)))
        return dr.select(behind < 0.0, -1.0, 1.0)

    def _followed(self, p):
        """The surface point ``p`` (detached) as it moves with the shape:
        carried rigidly by its placement (the tree's top transform, with
        ``to_world`` folded into it: a translation moves it as far), and
        along the normal by every parameter below (the nearest point of the
        moved surface: an inflating sphere's points move outward)."""
        root = self.root
        if not isinstance(root, Transform):
            return dr.replace_grad(p, _normal_motion(root, p))
        m = root.v["to_world"]
        local = _normal_motion(root.children[0], dr.detach(m).inverse() @ p)
        return dr.replace_grad(p, m @ local)

    # ------------------------------------------- Mitsuba's Shape API, exact
    # (Python callers see these; Mitsuba's C++ -- its scenes' ray queries,
    # pi.compute_surface_interaction(), its integrators -- sees the proxy
    # mesh: Mitsuba 3.9.1 cannot call Python intersection code.)
    def ray_intersect(self, ray, ray_flags=mi.RayFlags.All, active=True):
        """The hit of ``ray`` on the exact surface: what
        ``mi_sdf.ray_intersect`` gives on a scene holding only this shape
        (t = inf on a miss); ``ray_flags`` and ``active`` as Mitsuba's
        ``Shape.ray_intersect`` takes them."""
        return SHAPE_QUERIES.ray_intersect(self, ray, ray_flags, active)

    def ray_test(self, ray, active=True):
        """Does ``ray`` (where ``active``) hit the exact surface before ``ray.maxt``?"""
        return SHAPE_QUERIES.ray_test(self, ray, active)

    def ray_intersect_preliminary(self, ray, prim_index=0, active=True):
        """The exact surface's hit distance along ``ray`` (where ``active``)
        as a ``mi.PreliminaryIntersection3f``; ``prim_index`` is ignored
        (one primitive). Its interaction: :meth:`compute_surface_interaction`
        (``pi.compute_surface_interaction(ray)`` asks the proxy)."""
        return SHAPE_QUERIES.preliminary(self, ray, active)

    def compute_surface_interaction(self, ray, pi, ray_flags=mi.RayFlags.All, active=True):
        """The surface interaction of the preliminary intersection ``pi`` of
        ``ray`` (from :meth:`ray_intersect_preliminary`), complete as
        :meth:`ray_intersect`'s, for ``ray_flags`` where ``active``."""
        return SHAPE_QUERIES.interaction(self, ray, pi, ray_flags, active)

    def sample_direction(self, it, sample, active=True):
        """A point of the exact surface seen from ``it.p`` for the uniform
        ``sample``, as a ``mi.DirectionSample3f`` (``p`` on the surface, its
        normal ``n``, ``d``, ``dist``, no emitter), sampled as the shape's
        area emitter is (:mod:`mi_sdf.plugins.scene.lights`: a sphere's
        visible cone uniformly, as Mitsuba's sphere; a box's facing faces by
        area; other trees the cone of their bounding sphere): its ``pdf`` in
        solid angle, 0 where the sampled direction misses the shape (a
        wasted sample, never bias) or, seen from inside a box, nothing is."""
        return SHAPE_QUERIES.sample_direction(self, it, sample, active)

    def pdf_direction(self, it, ds, active=True):
        """The solid-angle pdf with which :meth:`sample_direction` from
        ``it`` samples the surface point ``ds`` (a hit's)."""
        return SHAPE_QUERIES.pdf_direction(self, it, ds, active)

    def to_string(self):
        return f"SDFShape[id={self.id()!r}, {self.settings}, root={self.root!r}]"


def face_the_viewer(n, wi):
    """The shading normal ``n`` bent towards the viewer ``wi`` (both unit,
    world space) so that it faces it: unchanged where n·wi >= FACING_BLEND
    (a), else normalize(n + k wi) with n·wi + k = smax(n·wi, a/2), a
    smooth maximum that is a/2 for n·wi <= 0 and meets n·wi at a with
    the same slope. Continuous with its first derivative in n and wi,
    so the shading stays a smooth function of a moving hit, and the same
    function in every pass. (A hit seen from outside has a surface normal
    facing the viewer; a shading normal that faces away would make every
    BSDF black there, a strip beside each silhouette whose edge moves
    with the surface: a step of the image that derivatives do not see.)"""
    a = FACING_BLEND
    c = dr.dot(n, wi)
    raised = dr.select(c <= 0.0, 0.5 * a, 0.5 * a + dr.square(c) / (2.0 * a))
    return dr.select(c >= a, n, dr.normalize(n + (raised - c) * wi))


def _normals_not_the_surfaces(tree):
    """Are the normals of ``tree`` other than its surface's (a grid leaf
    with smooth normals)? Then its shape's shading frames face the viewer
    (:meth:`SDFShape.interaction`)."""
    return any(isinstance(node, Grid) and node.normals == "smooth" for _, node in tree.walk())


def _normal_motion(node, x):
    """The point ``x`` (detached, on the surface of ``node``) moved along
    the normal as ``node``'s parameters move its surface: x - ∇f·f_θ/|∇f|²
    (the derivative of f alone enters; its value there is about 0)."""
    f = node.eval(x)
    g = dr.detach(node.grad(x))
    # (A point: Mitsuba's transforms apply a translation to points only.)
    return mi.Point3f(x - g * ((f - dr.detach(f)) / dr.maximum(dr.squared_norm(g), TINY)))


def _local_key(path, name):
    """A parameter's key below the shape's id (``to_world``, ``root.0.radius``)."""
    return f"{path}.{name}" if path else name


def _linear_scale(matrix):
    """The mean scale factor of a 4x4 map: the cube root of its linear
    part's |determinant| (the factor itself for a similarity)."""
    return float(abs(np.linalg.det(np.asarray(matrix)[:3, :3]))) ** (1.0 / 3.0)


def _same(a, b):
    """Do two nodes' host parameters hold the same values, as the kernels
    read them? (The first update rounds the host values to float32.)"""
    return all(np.array_equal(np.asarray(a[k], dtype=np.float32),
                              np.asarray(b[k], dtype=np.float32)) for k in a)


def register():
    # (bounded: Mitsuba's parallel loader would nest the constructors, see
    # .load_nesting)
    mi.register_shape("sdf", load_nesting.bounded(SDFShape))
