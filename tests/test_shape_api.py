"""The sdf shape through Mitsuba's Shape API from Python, checked as
Mitsuba's own tests check its ``sphere`` and ``cube``: creation and the
order of transforms, bounding boxes, hits under transforms and over many
rays against Mitsuba's shapes with the same to_world, uv derivatives along
dp_du and dp_dv, the proxy's position sampling and area, differentiable
interactions forward and backward (ray and shape parameters, FollowShape,
DetachShape) and the pole singularities. ``shape.ray_intersect`` and the
others are Python methods: Python callers get the exact surface, Mitsuba's
C++ (its scenes, ``pi.compute_surface_interaction``) the proxy mesh."""

import operator

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_sdf

F = mi.RayFlags
T = mi.ScalarTransform4f
EPS = 1e-5  # (closed-form hits: float32 rounding at these sizes)


def _rows(v):
    return np.stack([np.array(v[i]) for i in range(len(v))], axis=-1)


def _same_hits(a, b, ray, fields=("t", "p", "n"), atol=EPS):
    """``a`` hits where ``b`` does, with ``b``'s ``fields``, but on rays
    that graze the surface (|cos| < 0.1), where float32 decides neither
    hit nor place: one of them may miss a ray that the other hits there."""
    hit_a, hit_b = np.isfinite(np.array(a.t)), np.isfinite(np.array(b.t))
    cos_a, cos_b = (np.abs(np.array(dr.dot(x.n, ray.d))) for x in (a, b))
    differ = hit_a != hit_b
    assert np.all(np.where(hit_a, cos_a, cos_b)[differ] < 0.1)
    steep = hit_a & hit_b & (cos_b >= 0.1)
    assert steep.sum() > 0.5 * hit_b.sum()
    for field in fields:
        x, y = (np.array(operator.attrgetter(field)(si)) for si in (a, b))
        assert np.allclose(x[..., steep], y[..., steep], atol=atol), field


def _grid_rays(half, n=21, z=-8.0, shift=(0.0, 0.0)):
    c = np.linspace(-half, half, n)
    x, y = np.meshgrid(c, c)
    o = mi.Point3f(mi.Float(x.ravel() + shift[0]), mi.Float(y.ravel() + shift[1]), z)
    return mi.Ray3f(o, mi.Vector3f(0.0, 0.0, 1.0))


def _sdf_sphere(**shape):
    return mi.load_dict({**mi_sdf.sphere(1.0).to_dict(), **shape})


# --------------------------------------------------------- creation, bounds
def test_the_placement_composes_with_the_nodes_transforms_in_mitsubas_order():
    """A sphere of radius 2 at (1, 0, 0) rotated by to_world is the unit
    sphere placed by rotation · translation · scale, and Mitsuba's sphere
    either way."""
    rot = T().rotate([1.0, 0.0, 0.0], 35)
    placed = mi.load_dict({**mi_sdf.sphere(2.0, center=(1, 0, 0)).to_dict(), "to_world": rot})
    composed = _sdf_sphere(to_world=rot @ T().translate([1, 0, 0]) @ T().scale(2))
    ref = mi.load_dict({"type": "sphere", "radius": 2.0, "center": [1, 0, 0], "to_world": rot})
    ray = _grid_rays(3.0, shift=(1.0, 0.0))
    hits = [s.ray_intersect(ray) for s in (placed, composed, ref)]
    assert np.array(hits[2].is_valid()).sum() > 100
    _same_hits(hits[0], hits[2], ray, ("t", "p", "n", "uv"))
    _same_hits(hits[1], hits[2], ray, ("t", "p", "n", "uv"))


@pytest.mark.parametrize("radius", [1.0, 2.0, 4.0])
def test_a_spheres_proxy_bounds_are_its_exact_bounds(radius):
    shape = mi.load_dict(mi_sdf.sphere(radius).to_dict())
    box = shape.bbox()  # (the proxy's: Mitsuba's Mesh computes it)
    assert np.array_equal(np.array(box.min), [-radius] * 3)
    assert np.array_equal(np.array(box.max), [radius] * 3)


@pytest.mark.parametrize("node, exact", [
    (mi_sdf.torus(1.0, 0.3), ([-1.3, -0.3, -1.3], [1.3, 0.3, 1.3])),
    (mi_sdf.box((0.6, 0.5, 0.5)) - mi_sdf.sphere(0.7, center=(0.1, 0.0, 0.0)),
     ([-0.6, -0.5, -0.5], [0.6, 0.5, 0.5]))], ids=["torus", "box-sphere"])
def test_a_meshed_proxys_bounds_lie_within_its_error_inside_the_exact_bounds(node, exact):
    """Dual contouring's mesh: its bounds lie inside the exact ones, no
    farther than the proxy's stated error; the tree's own bounds hold them."""
    shape = mi.load_dict(node.to_dict())
    lo, hi = np.array(shape.bbox().min), np.array(shape.bbox().max)
    error = shape.proxy.error
    exact_lo, exact_hi = np.float32(exact[0]), np.float32(exact[1])  # (as float32 holds them)
    assert np.all(lo >= exact_lo) and np.all(hi <= exact_hi)
    assert np.all(lo <= exact_lo + error) and np.all(hi >= exact_hi - error)
    bounds = shape.root.bbox()
    assert np.all(np.array(bounds.min) <= exact_lo) and np.all(np.array(bounds.max) >= exact_hi)


# ------------------------------------------------------------------ hits
@pytest.mark.parametrize("radius", [1.0, 3.0])
def test_hits_under_a_transform_are_mitsubas_spheres_and_uv_follows_the_tangents(radius):
    """Mitsuba's test of its sphere: hits in a grid under a translation and
    a rotation, ray_test agreeing with the disc, and uv moving by (1, 0)
    and (0, 1) along dp_du and dp_dv (finite differences)."""
    to_world = T().translate([0, 1, 0]) @ T().rotate([0, 1, 0], 30.0)
    sdf = _sdf_sphere(to_world=to_world @ T().scale(radius))
    ref = mi.load_dict({"type": "sphere", "radius": radius, "to_world": to_world})
    ray = _grid_rays(radius, shift=(0.0, 1.0))
    si, want = sdf.ray_intersect(ray), ref.ray_intersect(ray)
    _same_hits(si, want, ray, ("t", "p", "n", "uv", "dp_du", "dp_dv", "sh_frame.s",
                               "sh_frame.t", "wi"), atol=EPS * radius * 10)
    # ray_test is the disc the sphere covers, but on its rim (grazing rays).
    x, y = np.array(ray.o.x), np.array(ray.o.y) - 1.0
    rim = np.abs(x ** 2 + y ** 2 - radius ** 2) < 1e-3 * radius ** 2
    disc = x ** 2 + y ** 2 <= radius ** 2
    assert np.array_equal(np.array(sdf.ray_test(ray))[~rim], disc[~rim])
    _uv_follows_the_tangents(sdf, ray, si)


def _uv_follows_the_tangents(shape, ray, si, eps=1e-4):
    """Origins moved by eps along dp_du (dp_dv) move uv by eps along u (v),
    on rays that meet the surface steeply (|cos| >= 0.1: a grazing hit
    slides along the ray) away from the poles (dp_du = 0 there) and from
    the seam u = 0 = 1 (where u jumps by 1)."""
    steep = np.array(np.abs(dr.dot(si.n, ray.d)) >= 0.1) & \
        np.array(dr.norm(si.dp_du) > 1e-3 * dr.norm(si.dp_dv))
    for tangent, step in ((si.dp_du, [1.0, 0.0]), (si.dp_dv, [0.0, 1.0])):
        sj = shape.ray_intersect(mi.Ray3f(ray.o + tangent * eps, ray.d))
        duv = _rows((sj.uv - si.uv) / eps)
        use = steep & np.array(si.is_valid() & sj.is_valid()) & (np.abs(duv[:, 0]) < 10)
        assert use.sum() > 100
        assert np.allclose(duv[use], step, atol=2e-2)


@pytest.mark.parametrize("scale", [(1, 1, 1), (2, 1, 1), (1, 2, 1)])
def test_a_box_is_hit_as_mitsubas_cube_with_its_uv(scale):
    """Mitsuba's test of its cube: rays along z at a grid of points, under
    non-uniform scales (the box is then traced through a bound: the same
    surface): hit or not, t, p, the face's normal (0, 0, -1) and uv."""
    to_world = T().scale(scale)
    sdf = mi.load_dict({**mi_sdf.box().to_dict(), "to_world": to_world})
    ref = mi.load_dict({"type": "cube", "to_world": to_world})
    c = np.array([-1.5, -0.9, -0.5, 0, 0.5, 0.9, 1.5])
    x, y = np.meshgrid(c, c)
    ray = mi.Ray3f(mi.Point3f(mi.Float(x.ravel()), mi.Float(y.ravel()), -8.0),
                   mi.Vector3f(0.0, 0.0, 1.0))
    si = sdf.ray_intersect(ray)
    want = mi.load_dict({"type": "scene", "cube": ref}).ray_intersect(ray)
    _same_hits(si, want, ray, ("t", "p", "uv", "dp_du", "dp_dv"))
    valid = np.array(si.is_valid())
    assert np.array_equal(valid, (np.abs(x.ravel()) <= scale[0]) & (np.abs(y.ravel()) <= scale[1]))
    assert np.array_equal(_rows(si.n)[valid], np.tile([0.0, 0.0, -1.0], (valid.sum(), 1)))


def test_each_face_of_a_box_has_mitsubas_cube_normal():
    sdf = mi.load_dict(mi_sdf.box().to_dict())
    axes = np.eye(3)
    o = np.concatenate([-8 * axes, 8 * axes]).astype(np.float32)
    ray = mi.Ray3f(mi.Point3f(*o.T), mi.Vector3f(*(-np.sign(o)).T))
    assert np.array_equal(_rows(sdf.ray_intersect(ray).n), np.sign(o))


def test_many_rays_at_once_hit_as_mitsubas_sphere(rng):
    """Mitsuba's vectorisation test: a wavefront of 10000 rays against a
    half-size sphere, t as Mitsuba's sphere gives it ray by ray."""
    to_world = T().scale(0.5)
    sdf, ref = _sdf_sphere(to_world=to_world), mi.load_dict({"type": "sphere",
                                                           "to_world": to_world})
    o = (2.0 * rng.uniform(size=(10000, 2)) - 1.0).astype(np.float32)
    ray = mi.Ray3f(mi.Point3f(mi.Float(o[:, 0]), mi.Float(o[:, 1]), 5.0),
                   mi.Vector3f(0.0, 0.0, -1.0))
    _same_hits(sdf.ray_intersect(ray), ref.ray_intersect(ray), ray, ("t", "p", "n", "uv"))


def test_the_shape_api_gives_the_scenes_exact_queries(rng):
    """shape.ray_intersect is mi_sdf.ray_intersect on a scene of the shape
    alone; preliminary intersection and interaction make the same; Mitsuba's
    scene query sees the proxy."""
    scene = mi.load_dict({"type": "scene", "s": mi_sdf.torus(1.0, 0.3).to_dict()})
    shape = scene.shapes()[0]
    o = rng.normal(size=(500, 3)) * 0.3 + [0, 3, 0]
    d = rng.normal(size=(500, 3)) * 0.3 + [0, -1, 0]
    ray = mi.Ray3f(mi.Point3f(*o.astype(np.float32).T),
                   dr.normalize(mi.Vector3f(*d.astype(np.float32).T)))
    si, want = shape.ray_intersect(ray), mi_sdf.ray_intersect(scene, ray)
    pi = shape.ray_intersect_preliminary(ray)
    again = shape.compute_surface_interaction(ray, pi)
    for field in ("t", "p", "n", "uv", "dp_du", "dp_dv", "wi"):
        assert np.array_equal(np.array(getattr(si, field)), np.array(getattr(want, field))), field
        assert np.array_equal(np.array(getattr(again, field)), np.array(getattr(si, field))), field
    assert np.array_equal(np.array(pi.t), np.array(si.t))
    assert np.array_equal(np.array(pi.is_valid()), np.array(si.is_valid()))
    assert np.array_equal(np.array(shape.ray_test(ray)), np.array(si.is_valid()))
    hit = np.array(si.is_valid())
    proxy = np.array(scene.ray_intersect(ray).t)
    assert hit.sum() > 50 and np.abs(proxy[hit] - np.array(si.t)[hit]).max() > 1e-4


def test_the_pole_and_the_centre_give_mitsubas_finite_frames():
    """Rays onto the pole, from outside and (through a dielectric, which
    the sdf shape traces inside) from the centre: dp_du = 0, dp_dv = (π, 0,
    0) and the frame Mitsuba's sphere gives there, all finite."""
    for o, bsdf in (([0, 0, -1], "diffuse"), ([0, 0, -3], "diffuse"), ([0, 0, 0], "dielectric")):
        ray = mi.Ray3f(o, [0, 0, 1])
        si = _sdf_sphere(bsdf={"type": bsdf}).ray_intersect(ray)
        want = mi.load_dict({"type": "sphere", "bsdf": {"type": bsdf}}).ray_intersect(ray)
        for field in (si.dp_du, si.dp_dv, si.sh_frame.s, si.sh_frame.t, si.sh_frame.n):
            assert np.isfinite(np.array(field)).all()
        assert np.allclose(np.array(si.dp_dv), np.array(want.dp_dv), atol=EPS)
        assert np.allclose(np.array(si.dp_du), 0.0)
        for a, b in ((si.sh_frame.s, want.sh_frame.s), (si.sh_frame.t, want.sh_frame.t),
                     (si.sh_frame.n, want.sh_frame.n), (si.t, want.t)):
            assert np.allclose(np.array(a), np.array(b), atol=EPS)


# ------------------------------------------------ sampling, surface area
def test_position_samples_are_the_proxys_within_its_error_of_the_surface():
    """``sample_position`` is the proxy mesh's (Mitsuba's Mesh sampler,
    uniform by area: pdf 1/area); a sphere's proxy has its vertices on the
    sphere and lies inside it, by at most its stated error; a box's is
    exact. (The sdf_* integrators sample emitters on the exact surface.)"""
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, 20000)
    for node in (mi_sdf.sphere(1.5), mi_sdf.box((1, 2, 3))):
        shape = mi.load_dict(node.to_dict())
        ps = shape.sample_position(0.0, sampler.next_2d())
        f = np.array(shape.root.eval(ps.p))
        assert np.all(f <= 1e-6) and np.all(-f <= shape.proxy.error + 1e-6)
        assert np.allclose(np.array(ps.pdf), 1.0 / shape.surface_area()[0])
    assert shape.surface_area()[0] == pytest.approx(88.0)


def test_a_spheres_proxy_area_is_that_of_a_sphere_its_error_smaller():
    """The proxy lies between the sphere and the sphere shrunk by its
    error, and so does its area."""
    radius = 1.5
    shape = mi.load_dict(mi_sdf.sphere(radius).to_dict())
    area = shape.surface_area()[0]
    assert 4 * np.pi * (radius - shape.proxy.error) ** 2 <= area <= 4 * np.pi * radius ** 2


# ------------------------------------------------------------ derivatives
def _both(make):
    """(sdf, Mitsuba) of the unit sphere with ``to_world`` = make(θ), θ = 0
    with a gradient; and θ."""
    theta = mi.Float(0.0)
    dr.enable_grad(theta)
    shapes = []
    for shape in (mi_sdf.sphere(1.0).to_dict(), {"type": "sphere"}):
        shape = mi.load_dict(shape)
        params = mi.traverse(shape)
        params["to_world"] = make(theta)
        params.update()
        shapes.append(shape)
    return shapes, theta


def _forward(shape, ray, flags, theta):
    si = shape.ray_intersect(ray, flags)
    dr.forward(theta, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
    return [np.ravel(_rows(dr.grad(x))) if dr.size_v(x) == 3 else np.array(dr.grad(x))
            for x in (si.t, si.p, si.n)]


POLE = mi.Ray3f(mi.Vector3f(0.0, 0.0, -2.0), mi.Vector3f(0.0, 0.0, 1.0))
CASES = {
    # Mitsuba's test of its sphere's shape derivatives: (to_world of θ,
    # ray flags, the ray, its (dt, dp, dn) at θ = 0).
    "inflating": (lambda th: mi.Transform4f().scale(1 + th), F.All, POLE,
                  (-1.0, [0, 0, -1], [0, 0, 0])),
    "inflating, detached": (lambda th: mi.Transform4f().scale(1 + th), F.All | F.DetachShape,
                            POLE, (0.0, [0, 0, 0], [0, 0, 0])),
    "translating, followed": (lambda th: mi.Transform4f().translate(mi.Vector3f(th, 0, 0)),
                              F.All | F.FollowShape, POLE, (0.0, [1, 0, 0], [0, 0, 0])),
    "rotating, followed": (lambda th: mi.Transform4f().rotate([0, 1, 0], 90 * th),
                           F.All | F.FollowShape, POLE,
                           (0.0, [-np.pi / 2, 0, 0], [-np.pi / 2, 0, 0])),
    "rotating": (lambda th: mi.Transform4f().rotate([1, 0, 0], 90 * th), F.All,
                 mi.Ray3f(mi.Vector3f(0.0, -2.0, 0.0), mi.Vector3f(0.0, 1.0, 0.0)),
                 (0.0, [0, 0, 0], [0, 0, 0])),
}


@pytest.mark.parametrize("case", list(CASES))
def test_shape_derivatives_are_mitsubas_spheres(case):
    """t, p and n of a sphere moved by its to_world: Mitsuba's values, and
    Mitsuba's sphere's. (uv carries no derivative on an sdf shape: the
    sdf_* integrators' textures do not follow a moving surface.)"""
    make, flags, ray, (dt, dp, dn) = CASES[case]
    (sdf, ref), theta = _both(make)
    got = _forward(sdf, ray, flags, theta)
    (_, ref), theta = _both(make)
    want = _forward(ref, ray, flags, theta)
    for g, w, stated in zip(got, want, (dt, dp, dn)):
        assert np.allclose(g, stated, atol=EPS), (g, stated)
        assert np.allclose(g, w, atol=EPS), (g, w)


def test_an_inflating_radius_moves_the_pole_hit_back_in_both_modes():
    shape = _sdf_sphere()
    params = mi.traverse(shape)
    r = mi.Float(1.0)
    dr.enable_grad(r)
    params["root.radius"] = r
    params.update()
    si = shape.ray_intersect(POLE)
    dr.forward(r)
    assert np.allclose(dr.grad(si.t), -1.0, atol=EPS)
    dr.set_grad(r, 0.0)
    dr.backward(shape.ray_intersect(POLE).t)
    assert np.allclose(dr.grad(r), -1.0, atol=EPS)


def _ray_derivatives(shape, interaction):
    """Mitsuba's test of its sphere's ray derivatives: (input, output, its
    derivative) for a ray along +y at the sphere's pole (0, -1, 0)."""
    ray = mi.Ray3f(mi.Vector3f(0.0, -10.0, 0.0), mi.Vector3f(0.0, 1.0, 0.0))
    dr.enable_grad(ray.o, ray.d)
    out = []
    for source, field in (("o.x", "p"), ("o.z", "p"), ("o.y", "t"), ("d.x", "p"),
                          ("o.x", "n"), ("o.z", "n")):
        si = interaction(shape, ray)
        value = getattr(si, field) * 1.0
        dr.forward(getattr(getattr(ray, source[0]), source[2]))
        out.append(np.ravel(_rows(dr.grad(value))) if field != "t" else np.array(dr.grad(value)))
    return out


def test_ray_derivatives_are_mitsubas_spheres_in_both_modes():
    def sdf_call(shape, ray):
        return shape.compute_surface_interaction(ray, shape.ray_intersect_preliminary(ray))

    def ref_call(shape, ray):
        return shape.ray_intersect_preliminary(ray).compute_surface_interaction(ray)
    got = _ray_derivatives(_sdf_sphere(), sdf_call)
    want = _ray_derivatives(mi.load_dict({"type": "sphere"}), ref_call)
    stated = ([1, 0, 0], [0, 0, 1], [-1], [9, 0, 0], [1, 0, 0], [0, 0, 1])
    for g, w, s in zip(got, want, stated):
        assert np.allclose(g, s, atol=EPS) and np.allclose(g, w, atol=EPS), (g, w, s)
    # Reverse mode: p.x comes from o.x, t from -o.z.
    shape = _sdf_sphere()
    ray = mi.Ray3f(mi.Vector3f(0.0, 0.0, -10.0), mi.Vector3f(0.0, 0.0, 1.0))
    dr.enable_grad(ray.o)
    dr.backward(shape.ray_intersect(ray).p.x)
    assert np.allclose(_rows(dr.grad(ray.o)), [[1, 0, 0]], atol=EPS)
    dr.set_grad(ray.o, 0.0)
    dr.backward(shape.ray_intersect(ray).t)
    assert np.allclose(_rows(dr.grad(ray.o)), [[0, 0, -1]], atol=EPS)


def test_the_shapes_media_and_bsdf_are_mitsubas_accessors():
    shape = mi.load_dict({**mi_sdf.box().to_dict(), "bsdf": {"type": "diffuse"},
                          "interior": {"type": "homogeneous"},
                          "exterior": {"type": "homogeneous"}})
    ptr = mi.ShapePtr(shape)
    assert type(shape.interior_medium()) is mi.Medium and type(ptr.interior_medium()) is mi.MediumPtr
    assert type(shape.exterior_medium()) is mi.Medium and type(ptr.exterior_medium()) is mi.MediumPtr
    assert type(shape.bsdf()) is mi.BSDF and type(ptr.bsdf()) is mi.BSDFPtr


# ------------------------------------------------------- direction sampling
def _references(points, per_point):
    """An ``mi.Interaction3f`` at each of ``points``, ``per_point`` lanes each."""
    p = np.repeat(np.array(points, dtype=float), per_point, axis=0)
    it = dr.zeros(mi.Interaction3f, len(p))
    it.p = mi.Point3f(*(mi.Float(p[:, i]) for i in range(3)))
    it.time = mi.Float(0.25)
    return it


def _uniform(rng, n):
    return mi.Point2f(mi.Float(rng.random(n)), mi.Float(rng.random(n)))


def _on_surface_as_seen(shape, it, ds, valid):
    """Valid samples lie on the surface (|f| ≤ eps) with its normal, are
    the first hit along ``ds.d`` from ``it.p`` at ``ds.dist``, and carry
    the pdf that pdf_direction gives them."""
    f = np.array(shape.root.eval(ds.p))[valid]
    assert np.all(np.abs(f) <= shape.eps)
    assert np.allclose(_rows(ds.n)[valid], _rows(shape.root.grad(ds.p))[valid] /
                       np.linalg.norm(_rows(shape.root.grad(ds.p))[valid], axis=1)[:, None],
                       atol=1e-4)
    assert np.allclose(_rows(ds.d)[valid], (_rows(ds.p) - _rows(it.p))[valid] /
                       np.array(ds.dist)[valid, None], atol=1e-5)
    si = shape.ray_intersect(mi.Ray3f(it.p, ds.d))
    assert np.allclose(np.array(si.t)[valid], np.array(ds.dist)[valid], rtol=1e-4, atol=1e-4)
    assert np.allclose(np.array(shape.pdf_direction(it, ds))[valid],
                       np.array(ds.pdf)[valid], rtol=1e-5)
    assert not np.any(np.array(ds.delta)) and np.all(np.array(ds.time) == 0.25)
    assert np.all(np.array(dr.reinterpret_array(mi.UInt32, ds.emitter)) == 0)


def test_direction_samples_of_a_sphere_lie_on_it_with_mitsubas_pdf(rng):
    """From points outside it, the sdf sphere's direction samples are
    points of the sphere visible from them, with the pdf of Mitsuba's
    sphere (both sample the visible cone uniformly) for the same
    directions: every sample hits."""
    to_world = T().translate([0.3, -0.2, 0.5]) @ T().scale(1.5)
    sdf = _sdf_sphere(to_world=to_world)
    ref = mi.load_dict({"type": "sphere", "to_world": to_world})
    it = _references([(0.0, 0.0, -4.0), (3.0, 2.0, 1.0), (0.3, 5.0, 0.5)], 2000)
    ds = sdf.sample_direction(it, _uniform(rng, dr.width(it.p)))
    pdf = np.array(ds.pdf)
    assert np.all(pdf > 0)
    _on_surface_as_seen(sdf, it, ds, np.ones(len(pdf), dtype=bool))
    centre = np.array([0.3, -0.2, 0.5])
    assert np.allclose(np.linalg.norm(_rows(ds.p) - centre, axis=1), 1.5, atol=1e-5)
    assert np.allclose(pdf, np.array(ref.pdf_direction(it, ds)), rtol=1e-4)
    # Both spread their samples alike: the same mean point from each reference.
    theirs = _rows(ref.sample_direction(it, _uniform(rng, dr.width(it.p))).p).reshape(3, -1, 3)
    ours = _rows(ds.p).reshape(3, -1, 3)
    se = np.hypot(ours.std(axis=1), theirs.std(axis=1)) / np.sqrt(ours.shape[1])
    assert np.all(np.abs(ours.mean(axis=1) - theirs.mean(axis=1)) < 4 * se)


def _solid_angle_checks(shape, origin, rng, n=200_000):
    """From ``origin``: (∫ pdf_direction dω over the directions that hit
    the shape, and the solid angle the shape covers), each as a Monte
    Carlo estimate over uniform directions with its standard error."""
    d = mi.warp.square_to_uniform_sphere(_uniform(rng, n))
    it = _references([origin], n)
    si = shape.ray_intersect(mi.Ray3f(it.p, d))
    hit = np.isfinite(np.array(si.t))
    ds = dr.zeros(mi.DirectionSample3f, n)
    ds.p, ds.n, ds.d, ds.dist = si.p, si.n, d, si.t
    pdf = np.where(hit, np.array(shape.pdf_direction(it, ds)), 0.0)
    x = 4 * np.pi * pdf
    return (x.mean(), x.std() / np.sqrt(n)), (4 * np.pi * hit.mean(),
                                             4 * np.pi * hit.std() / np.sqrt(n))


@pytest.mark.parametrize("node", [
    mi_sdf.box((0.6, 0.5, 0.5)) - mi_sdf.sphere(0.7, center=(0.1, 0.0, 0.0)),
    mi_sdf.box((0.6, 0.5, 0.4)).rotate((0.0, 1.0, 1.0), 30.0)])
def test_direction_samples_of_a_part_lie_on_it_and_their_pdf_integrates_to_one(node, rng):
    """A CSG part (sampled through the cone of its bounding sphere) and a
    box (by area over its facing faces): valid samples lie on the surface
    as seen from the point; over the directions that hit the shape the pdf
    integrates to the fraction of valid samples (the rest are wasted, pdf
    0: together 1), and the samples' mean of 1/pdf is the shape's solid
    angle, each within four standard errors."""
    shape = mi.load_dict(node.to_dict())
    origin, n = (0.4, 1.1, -1.8), 50_000
    it = _references([origin], n)
    ds = shape.sample_direction(it, _uniform(rng, n))
    pdf = np.array(ds.pdf)
    valid = pdf > 0
    assert valid.mean() > 0.2
    _on_surface_as_seen(shape, it, ds, valid)
    (integral, se), (solid_angle, se_angle) = _solid_angle_checks(shape, origin, rng)
    rate, se_rate = valid.mean(), valid.std() / np.sqrt(n)
    assert abs(integral - rate) < 4 * np.hypot(se, se_rate)
    inverse = np.where(valid, 1.0 / np.where(valid, pdf, 1.0), 0.0)
    estimate, se_estimate = inverse.mean(), inverse.std() / np.sqrt(n)
    assert abs(estimate - solid_angle) < 4 * np.hypot(se_estimate, se_angle)
