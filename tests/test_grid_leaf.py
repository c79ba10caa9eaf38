"""The grid leaf (``mi_sdf.grid``, ``sdf_grid``): Mitsuba's sdfgrid meaning
of a .vol file (samples at the unit cube's lattice points, trilinear in
between, hits where sdfgrid's are), its gradient and Lipschitz bound from
the samples, a conservative field outside its box, CSG with primitives,
its samples as an ``mi.traverse`` tensor, and bad input in one line."""

import os
import subprocess
import sys

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from mi_sdf.apps import cli
from mi_sdf.core import grid_file
from mi_sdf.core.grid import Grid, lipschitz_bound
from mi_sdf.plugins.shape.nodes import SceneError

T = mi.ScalarTransform4f
MI_SDF = os.path.join(os.path.dirname(sys.executable), "mi-sdf")
#: The unit cube placed as the cube [-1, 1]^3.
CENTRED = T().translate([-1, -1, -1]).scale(2)


def lattice(n):
    """(x, y, z) of an n^3 lattice over the unit cube, each (n, n, n) as
    the samples are indexed: [z, y, x]."""
    axis = np.linspace(0.0, 1.0, n)
    z, y, x = np.meshgrid(axis, axis, axis, indexing="ij")
    return x, y, z


def torus_values(n=20):
    """A torus's distance sampled on an n^3 lattice; its surface passes
    through no sample (sdfgrid's own hits are unreliable there)."""
    x, y, z = lattice(n)
    ring = np.sqrt((x - 0.5) ** 2 + (z - 0.5) ** 2) - 0.27
    return (np.sqrt(ring ** 2 + (y - 0.5) ** 2) - 0.131).astype(np.float32)


def sphere_values(n=16, radius=0.33):
    x, y, z = lattice(n)
    return (np.sqrt((x - 0.5) ** 2 + (y - 0.5) ** 2 + (z - 0.5) ** 2) - radius).astype(np.float32)


def points(array):
    """mi.Point3f of an (N, 3) array."""
    array = np.asarray(array, dtype=np.float32)
    return mi.Point3f(array[:, 0], array[:, 1], array[:, 2])


def numbers(value):
    return np.array(value, dtype=np.float64)


# ------------------------------------------------------- Mitsuba's meaning
def test_samples_sit_at_the_lattice_points_and_interpolate_as_sdfgrid(rng):
    """At the lattice points the field is the sample; between them it is
    what Mitsuba's sdfgrid evaluates: its Texture3f (linear, clamped) at
    the point rescaled to texel centres, p (1 - 1/n) + 1/(2n)."""
    values = rng.uniform(0.1, 1.0, (5, 7, 6)).astype(np.float32)  # (nz, ny, nx)
    node = mi_sdf.grid(values=values)
    k, j, i = (a.ravel() for a in np.meshgrid(range(5), range(7), range(6), indexing="ij"))
    at_samples = node.eval(points(np.stack([i / 5, j / 6, k / 4], axis=1)))
    np.testing.assert_allclose(numbers(at_samples), values[k, j, i], rtol=1e-6)
    p = rng.uniform(0.0, 1.0, (500, 3))
    texture = mi.Texture3f(mi.TensorXf(values[..., None]), use_accel=False,
                           filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)
    n = np.array([6, 7, 5])  # samples along x, y, z
    theirs = texture.eval(points(p * (1 - 1 / n) + 0.5 / n))[0]
    np.testing.assert_allclose(numbers(node.eval(points(p))), numbers(theirs), atol=1e-5)


@pytest.mark.parametrize("normals", ["smooth", "analytic"])
def test_rays_hit_where_mitsubas_sdfgrid_hits(rng, normals):
    """The same .vol file: our trace and sdfgrid's intersection (Embree's,
    in this variant) agree on which rays hit and where, and our normal is
    sdfgrid's shading normal of the same ``normals`` mode."""
    values = torus_values()
    node = mi_sdf.grid(values=values, to_world=CENTRED, normals=normals)
    theirs = mi.load_dict({"type": "scene", "g": {"type": "sdfgrid", "grid":
                                                  mi.TensorXf(values[..., None]),
                                                  "to_world": CENTRED, "normals": normals}})
    origins = np.column_stack([rng.uniform(-1.2, 1.2, 400), np.full(400, 3.0),
                               rng.uniform(-1.2, 1.2, 400)])
    ray = mi.Ray3f(points(origins), mi.Vector3f(0.1, -1, 0.05))
    ours = mi_sdf.trace(node, ray)
    si = theirs.ray_intersect(ray)
    hit, their_hit = numbers(ours.hit).astype(bool), numbers(si.is_valid()).astype(bool)
    assert their_hit.sum() > 100 and (hit == their_hit).all()
    np.testing.assert_allclose(numbers(ours.t)[hit], numbers(si.t)[hit], atol=2e-3)
    n_theirs = numbers(si.sh_frame.n)[:, hit]
    n_ours = numbers(node.normal(ray(mi.Float(si.t))))[:, hit]
    np.testing.assert_allclose(n_ours, n_theirs, atol=2e-3)


def test_the_default_normals_are_sdfgrids_default_and_a_bad_mode_is_one_line():
    assert mi_sdf.grid(values=sphere_values(4)).normals == "smooth"
    with pytest.raises(ValueError, match=r"grid\(\): parameter 'normals' must be 'smooth' "
                                         r"or 'analytic', got 'flat'") as error:
        mi_sdf.grid(values=sphere_values(4), normals="flat")
    assert "\n" not in str(error.value)


def test_interpolate_gives_the_derivative_of_the_interpolant(rng):
    node = Grid(values=rng.uniform(0.1, 1.0, (4, 5, 6)).astype(np.float32))
    p = rng.uniform(0.02, 0.98, (200, 3))
    h = 1e-3
    grad = numbers(node.interpolate(points(p))[1])
    for axis in range(3):
        e = np.eye(3)[axis] * h
        fd = (numbers(node.eval(points(p + e))) - numbers(node.eval(points(p - e)))) / (2 * h)
        # (Central differences across a cell's face see both cells.)
        inner = np.abs(((p[:, axis] * (np.array([6, 5, 4])[axis] - 1)) % 1) - 0.5) < 0.45
        np.testing.assert_allclose(grad[axis][inner], fd[inner], rtol=2e-2, atol=2e-2)


def test_smooth_normals_are_continuous_across_cells_and_exact_for_linear_samples(rng):
    """The smooth normal has no jump at a cell face or where the nearest
    lattice point changes (halfway across a cell), where the
    interpolant's gradient, the analytic normal, jumps; for samples of a
    linear function it is that function's unit gradient (away from the
    upper faces, where sdfgrid's cells beyond the cube have no slope)."""
    values = rng.uniform(0.1, 1.0, (4, 5, 6)).astype(np.float32)
    node = Grid(values=values)
    e = np.array([1e-5, 0.0, 0.0])
    for x in (2 / 5, 2.5 / 5):  # a cell face; a cell's middle
        at = np.column_stack([np.full(50, x), rng.uniform(0.05, 0.95, (50, 2))])
        left, right = (numbers(node.smooth_normal(points(at + s * e))) for s in (-1, 1))
        np.testing.assert_allclose(left, right, atol=1e-3)
    face = np.column_stack([np.full(50, 2 / 5), rng.uniform(0.05, 0.95, (50, 2))])
    exact_left, exact_right = (numbers(node.interpolate(points(face + s * e))[1])
                               for s in (-1, 1))
    assert np.abs(exact_left - exact_right).max() > 0.1  # (what the smooth normal avoids)
    x, y, z = lattice(6)
    linear = Grid(values=(0.3 * x - 0.5 * y + 0.2 * z + 1.0).astype(np.float32))
    p = rng.uniform(0.0, 0.89, (100, 3))  # (the nearest lattice point below the last)
    unit = np.array([0.3, -0.5, 0.2]) / np.linalg.norm([0.3, -0.5, 0.2])
    np.testing.assert_allclose(numbers(linear.smooth_normal(points(p))).T,
                               np.tile(unit, (100, 1)), atol=1e-4)


@pytest.mark.parametrize("normals", ["smooth", "analytic"])
def test_the_gradient_is_the_chosen_normal_and_differentiates_as_it(rng, normals):
    """eval_grad's gradient points along the chosen normal (the smooth one,
    or the interpolant's gradient) with the interpolant's slope, and its
    derivative is that same function's: no other field stands in for it."""
    node = Grid(values=rng.uniform(0.1, 1.0, (4, 5, 6)).astype(np.float32), normals=normals)
    p = points(rng.uniform(0.05, 0.95, (100, 3)))
    slope = numbers(node.interpolate(p)[1])
    if normals == "analytic":
        np.testing.assert_array_equal(numbers(node.grad(p)), slope)
    else:
        np.testing.assert_allclose(numbers(node.grad(p)), numbers(node.smooth_normal(p))
                                   * np.linalg.norm(slope, axis=0), rtol=1e-5, atol=1e-6)
    h = 1e-4
    q = mi.Point3f(p)
    dr.enable_grad(q)
    g = node.grad(q)
    dr.forward_from(q.x)
    ad = numbers(dr.grad(g))
    fd = (numbers(node.grad(p + mi.Vector3f(h, 0, 0)))
          - numbers(node.grad(p - mi.Vector3f(h, 0, 0)))) / (2 * h)
    # (Central differences across a cell face, or a change of nearest lattice point, see a kink.)
    u = numbers(p.x) * 5
    inner = (np.abs((u % 1) - 0.5) < 0.45) & (np.abs(((u + 0.5) % 1) - 0.5) < 0.45)
    np.testing.assert_allclose(ad[:, inner], fd[:, inner], rtol=2e-2, atol=2e-2)
    if normals == "smooth":
        assert np.abs(ad).max() > 0.1


def test_smooth_normals_are_bent_to_face_the_viewer_continuously(rng):
    """face_the_viewer leaves a normal that faces the viewer by FACING_BLEND
    or more as it is, bends any other to face it by about half that,
    continuously (no step as n·wi crosses the blend's ends); only shapes
    with smooth grid normals bend theirs."""
    from mi_sdf.plugins.shape.sdf_shape import FACING_BLEND, face_the_viewer
    wi = mi.Vector3f(0.0, 0.0, 1.0)
    angle = np.linspace(0.0, 0.9 * np.pi, 20001)  # (from wi; straight away, it turns fast)
    c = np.cos(angle)
    n = mi.Vector3f(np.sin(angle), 0.0 * c, c)
    bent = numbers(face_the_viewer(n, wi))
    facing = bent[2]
    assert np.array_equal(bent[:, c >= FACING_BLEND], numbers(n)[:, c >= FACING_BLEND])
    assert facing.min() >= 0.49 * FACING_BLEND
    assert np.abs(np.diff(bent, axis=1)).max() < 2 * (angle[1] - angle[0])
    np.testing.assert_allclose(np.linalg.norm(bent, axis=0), 1.0, atol=1e-6)
    shapes = [mi.load_dict({"type": "sdf", "root": node.to_dict()["root"]}) for node in
              (mi_sdf.grid(values=sphere_values(4)), mi_sdf.grid(values=sphere_values(4),
               normals="analytic") | mi_sdf.sphere(0.1), mi_sdf.sphere(0.3))]
    assert [shape.bends_shading for shape in shapes] == [True, False, False]


def test_hits_from_inside_are_bent_on_the_inner_side(rng):
    """A ray leaving a grid ball (a refracted one) meets its surface from
    inside: its shading normal stays the outward normal where that faces
    along the ray, as a ray from outside keeps it where it faces back,
    and faces away from the ray (lit from inside) wherever bent."""
    from mi_sdf.plugins.shape.sdf_shape import FACING_BLEND
    scene = mi.load_dict({"type": "scene", "obj": mi_sdf.grid(values=sphere_values(24))
                          .to_dict(bsdf={"type": "dielectric"})})
    d = rng.normal(size=(400, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for origin, sign in (([0.5, 0.5, 0.5], 1.0), (0.5 - 2.0 * d, -1.0)):
        ray = mi.Ray3f(points(np.broadcast_to(origin, d.shape)), mi.Vector3f(*d.T))
        si = mi_sdf.ray_intersect(scene, ray)
        assert np.all(numbers(si.is_valid()))
        n, sh_n = numbers(si.n), numbers(si.sh_frame.n)
        along = sign * np.sum(n * d.T, axis=0)
        assert along.min() > 0.0
        kept = along >= FACING_BLEND
        assert kept.mean() > 0.9
        np.testing.assert_array_equal(sh_n[:, kept], n[:, kept])
        assert (sign * np.sum(sh_n * d.T, axis=0)).min() > 0.0


def _glass_ball_mean(node):
    """The mean of a 1-spp-per-sample render of ``node`` as glass over a
    checkered floor (sdf_path, 8 bounces), a seed fixed."""
    look = T().look_at(origin=[0.5, 0.5, 4], target=[0.5, 0.5, 0.5], up=[0, 1, 0])
    floor = T().translate([0.5, 0.5, -1]).scale(3)
    return np.array(mi.render(mi.load_dict({
        "type": "scene", "integrator": {"type": "sdf_path", "max_depth": 8},
        "sensor": {"type": "perspective", "fov": 30, "to_world": look,
                   "film": {"type": "hdrfilm", "width": 24, "height": 24,
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 32}},
        "light": {"type": "constant"},
        "floor": {"type": "rectangle", "to_world": floor,
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "checkerboard"}}},
        "obj": node.to_dict(bsdf={"type": "dielectric"})}), seed=1)).mean()


@pytest.mark.slow
def test_a_glass_grid_ball_renders_as_the_glass_sphere():
    """Smooth normals bent on the side each ray arrives from: the light
    leaving a glass grid ball refracts out as it leaves the sphere."""
    n = 24
    sphere = _glass_ball_mean(mi_sdf.sphere(radius=0.35, center=(0.5, 0.5, 0.5)))
    ball = _glass_ball_mean(mi_sdf.grid(values=sphere_values(n, 0.35)))
    assert abs(ball - sphere) < 0.01 * sphere


def test_the_lipschitz_bound_is_the_largest_gradient_norm_over_the_cells(rng):
    values = rng.uniform(-1.0, 1.0, (4, 5, 6)).astype(np.float32)
    bound = lipschitz_bound(values)
    # Dense samples of every cell: no gradient exceeds the bound, and the
    # largest, found at a corner of some cell, reaches it.
    node = Grid(values=values)
    p = rng.uniform(0.0, 1.0, (20000, 3))
    corners = np.stack(np.meshgrid(*(np.linspace(0, 1, n) for n in (6, 5, 4)),
                                   indexing="ij"), axis=-1).reshape(-1, 3)
    near = np.clip(corners[:, None, :] + rng.choice([-1e-4, 1e-4], (len(corners), 8, 3)),
                   0, 1).reshape(-1, 3)
    norms = np.linalg.norm(numbers(node.interpolate(points(np.vstack([p, near])))[1]), axis=0)
    assert norms.max() <= bound * (1 + 1e-5)
    assert norms.max() == pytest.approx(bound, rel=1e-3)
    assert node.lipschitz == max(bound, 1.0) and not node.exact


def test_the_lipschitz_bound_is_the_same_computed_a_slab_at_a_time(rng, monkeypatch):
    from mi_sdf.core import grid as grid_module
    values = rng.normal(size=(9, 6, 5)).astype(np.float32)
    whole = lipschitz_bound(values)
    for samples in (1, 30, 60):  # one plane of cells, two, and a remainder
        monkeypatch.setattr(grid_module, "SLAB_SAMPLES", samples)
        assert lipschitz_bound(values) == whole


def test_a_grid_of_a_true_distance_has_a_lipschitz_bound_near_its_own():
    """Sampled from a plane (linear: the interpolant is exact), the bound is 1."""
    x, y, z = lattice(9)
    assert lipschitz_bound((0.6 * x + 0.8 * y - 0.5).astype(np.float32)) == \
        pytest.approx(1.0, abs=1e-5)


# -------------------------------------------------------- outside the box
def test_outside_its_box_the_field_is_positive_and_bounds_the_distance(rng):
    node = mi_sdf.grid(values=sphere_values())
    p = rng.uniform(-3.0, 4.0, (4000, 3))
    outside = np.any((p < 0) | (p > 1), axis=1)
    f = numbers(node.eval(points(p)))
    box = np.linalg.norm(np.maximum(np.abs(p - 0.5) - 0.5, 0.0), axis=1)
    assert (f[outside] >= box[outside] - 1e-6).all() and (f[outside] > 0).all()
    # Lipschitz everywhere, across the box's faces too.
    q = p + rng.normal(0.0, 0.2, p.shape)
    fq = numbers(node.eval(points(q)))
    assert (np.abs(f - fq) <= node.lipschitz * np.linalg.norm(p - q, axis=1) + 1e-5).all()


def test_negative_samples_on_the_faces_close_the_solid_there():
    """A grid that is solid up to its faces (a half-space's samples) is a
    solid cut by the cube: its field is that of the box where the box is
    nearer."""
    x, y, z = lattice(5)
    node = mi_sdf.grid(values=(y - 0.5).astype(np.float32))
    f = numbers(node.eval(points([[0.5, 0.2, 0.5], [0.5, -0.1, 0.5], [0.5, 0.7, 0.5],
                                  [-0.25, 0.25, 0.5]])))
    np.testing.assert_allclose(f, [-0.2, 0.1, 0.2, 0.25], atol=1e-6)


def test_a_union_with_a_far_sphere_traces_both():
    node = mi_sdf.grid(values=sphere_values(), to_world=CENTRED) | \
        mi_sdf.sphere(0.5, center=(6.0, 0.0, 0.0))
    ray = mi.Ray3f(mi.Point3f([0.0, 6.0, 3.0], [0.0, 0.0, 0.0], [-5.0, -5.0, -5.0]),
                   mi.Vector3f(0, 0, 1))
    for method in ("auto", "hart", "csg"):
        result = mi_sdf.trace(node, ray, method=method)
        assert numbers(result.hit).tolist() == [1, 1, 0], method
        # The grid's sphere (its interpolant's first zero on the ray), the far one.
        np.testing.assert_allclose(numbers(result.t)[:2], [first_zero(node, (0, 0, -5)), 4.5],
                                   atol=2e-3)


def first_zero(node, origin, direction=(0, 0, 1), far=10.0):
    """The first t at which node's field changes sign on the ray, to 1e-4."""
    t = np.linspace(0.0, far, 100001)
    p = np.asarray(origin) + t[:, None] * np.asarray(direction)
    f = numbers(node.eval(points(p)))
    return t[np.argmax(f <= 0)]


@pytest.mark.parametrize("combine", ["intersection with a half-space", "difference",
                                     "smooth union", "twist", "offset"])
def test_grids_combine_with_every_kind_of_node(combine, rng):
    g = mi_sdf.grid(values=torus_values(), to_world=CENTRED)
    tree = {"intersection with a half-space": lambda: g & mi_sdf.plane((0, 1, 0), 0.05),
            "difference": lambda: g - mi_sdf.sphere(0.4, center=(0.55, 0, 0)),
            "smooth union": lambda: mi_sdf.smooth_union(g, mi_sdf.box((0.2, 0.6, 0.2)), 0.1),
            "twist": lambda: mi_sdf.twist(g, 40),
            "offset": lambda: g.offset(0.05)}[combine]()
    origins = np.column_stack([rng.uniform(-1, 1, 300), np.full(300, 4.0),
                               rng.uniform(-1, 1, 300)])
    ray = mi.Ray3f(points(origins), mi.Vector3f(0.05, -1, 0.1))
    result = mi_sdf.trace(tree, ray)
    hit = numbers(result.hit).astype(bool)
    assert hit.sum() > 100
    f = numbers(tree.eval(ray(result.t)))[hit]
    assert np.abs(f).max() < 5e-3, combine


# ------------------------------------------------------------------ files
def test_a_vol_file_reads_back_its_samples_and_xml_finds_it_beside_the_scene(tmp_path,
                                                                            monkeypatch):
    values = torus_values(12)
    grid_file.write(values, str(tmp_path / "torus.vol"))
    (tmp_path / "scene.xml").write_text('''<scene version="3.0.0">
      <shape type="sdf" id="part">
        <texture type="sdf_grid" id="g"><string name="filename" value="torus.vol"/>
          <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/></transform>
        </texture>
      </shape></scene>''')
    monkeypatch.chdir(os.path.dirname(tmp_path))  # (not the scene's folder)
    scene = mi.load_file(str(tmp_path / "scene.xml"))
    params = mi.traverse(scene)
    assert isinstance(params["part.g.values"], mi.TensorXf)
    np.testing.assert_array_equal(np.array(params["part.g.values"]), values)
    assert "part.g.to_world" in params.keys()


def test_written_samples_move_the_surface_and_bad_ones_apply_nothing():
    scene = mi.load_dict({"type": "scene", "part": mi_sdf.grid(
        values=sphere_values()).named("g").to_dict()})
    params = mi.traverse(scene)
    shape = scene.shapes()[0]
    centre = mi.Point3f(0.5, 0.5, 0.5)
    before = numbers(shape.root.eval(centre))[0]
    params["part.g.values"] = params["part.g.values"] + 0.1
    params.update()
    assert numbers(shape.root.eval(centre))[0] == pytest.approx(before + 0.1, abs=1e-6)
    for bad, words in ((np.full((3, 3, 3), np.nan), "non-finite"),
                       (np.ones((1, 3, 3)), "at least 2 samples")):
        params["part.g.values"] = mi.TensorXf(bad.astype(np.float32))
        with pytest.raises(SceneError, match=f"parameter 'part.g.values' = <array|{words}"):
            params.update()
        assert numbers(shape.root.eval(centre))[0] == pytest.approx(before + 0.1, abs=1e-6)


@pytest.mark.parametrize("make, message", [
    (lambda d: mi_sdf.grid(filename=str(d / "missing.vol")), r"grid file '.*missing.vol' does not exist"),
    (lambda d: mi_sdf.grid(filename=_bad_file(d)), r"grid file '.*bad.vol' is not a Mitsuba volume file"),
    (lambda d: mi_sdf.grid(filename=_rgb_file(d)), r"grid file '.*rgb.vol' has 3 channels"),
    (lambda d: mi_sdf.grid(values=np.ones((4, 4))), r"grid\(\): parameter 'values' must be a 3D grid"),
    (lambda d: mi_sdf.grid(values=np.ones((2, 1, 2))), r"at least 2 samples along each axis"),
    (lambda d: mi_sdf.grid(values=np.array([[[1, 1], [1, np.inf]]] * 2)),
     r"parameter 'values' has 2 non-finite value"),
    (lambda d: mi_sdf.grid(), r"give one of 'values' .* and 'filename'"),
    (lambda d: mi_sdf.grid(values=np.ones((2, 2, 2)), center=(0, 0, 0)), r"unknown parameter"),
])
def test_bad_grids_are_one_line_naming_the_file_or_parameter(tmp_path, make, message):
    with pytest.raises((ValueError, TypeError), match=message) as error:
        make(tmp_path)
    assert "\n" not in str(error.value)


def _bad_file(folder):
    path = folder / "bad.vol"
    path.write_bytes(b"VOL\x03garbage")
    return str(path)


def _rgb_file(folder):
    path = folder / "rgb.vol"
    mi.VolumeGrid(np.ones((2, 2, 2, 3), dtype=np.float32)).write(str(path))
    return str(path)


def test_the_command_line_names_a_missing_grid_file_in_one_line(tmp_path):
    (tmp_path / "scene.xml").write_text('''<scene version="3.0.0">
      <sensor type="perspective"><film type="hdrfilm"><integer name="width" value="8"/>
        <integer name="height" value="8"/></film></sensor>
      <shape type="sdf" id="part"><texture type="sdf_grid" id="g">
        <string name="filename" value="nowhere.vol"/></texture></shape></scene>''')
    command = [MI_SDF] if os.path.exists(MI_SDF) else [sys.executable, "-m", "mi_sdf.apps.cli"]
    result = subprocess.run(command + ["render", str(tmp_path / "scene.xml"),
                                       "-o", str(tmp_path / "out.exr")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "nowhere.vol" in lines[0] and "does not exist" in lines[0], \
        result.stderr
    assert "Traceback" not in result.stderr and not (tmp_path / "out.exr").exists()


# ------------------------------------------------------------ derivatives
def test_the_samples_carry_the_gradient_of_the_field(rng):
    """d f(p) / d values is the trilinear weights of p's cell (forward mode)."""
    values = mi.TensorXf(rng.uniform(0.2, 1.0, (3, 3, 3)).astype(np.float32))
    dr.enable_grad(values)
    node = mi_sdf.grid(values=values)
    f = node.eval(mi.Point3f(0.25, 0.5, 0.75))
    dr.backward(f)
    weights = np.array(dr.grad(values))
    assert weights.sum() == pytest.approx(1.0, abs=1e-6)
    # (0.25, 0.5, 0.75) in cells of 0.5: x halfway into cell 0, y on the
    # lattice plane 1, z halfway into cell 1.
    expected = np.zeros((3, 3, 3))
    for zi, wz in ((1, 0.5), (2, 0.5)):
        for xi, wx in ((0, 0.5), (1, 0.5)):
            expected[zi, 1, xi] = wz * wx
    np.testing.assert_allclose(weights, expected, atol=1e-6)


# ------------------------------------------------------ export and baking
def _grid_scene(folder, values, extra="", normals="smooth"):
    """A scene file beside ``grid.vol``: the grid (id g) in shape 'part',
    placed on [-1, 1]^3, its ``normals`` as given, and ``extra`` inside the
    union with it."""
    grid_file.write(values, str(folder / "grid.vol"))
    node = ('<texture type="sdf_grid" id="g"><string name="filename" value="grid.vol"/>'
            f'<string name="normals" value="{normals}"/>'
            '<transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/>'
            '</transform></texture>')
    if extra:
        node = f'<texture type="sdf_union">{node}{extra}</texture>'
    path = folder / "scene.xml"
    path.write_text(f'''<scene version="3.0.0">
      <integrator type="sdf_path"><integer name="max_depth" value="3"/></integrator>
      <sensor type="perspective"><transform name="to_world">
          <lookat origin="0.5, 2.2, 3.5" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="48"/><integer name="height" value="48"/>
          <rfilter type="box"/></film></sensor>
      <emitter type="directional"><vector name="direction" value="-1, -2, -1"/>
        <rgb name="irradiance" value="3"/></emitter>
      <emitter type="constant"><rgb name="radiance" value="0.2"/></emitter>
      <shape type="sdf" id="part">{node}
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6"/></bsdf></shape>
    </scene>''')
    return path


def test_baking_one_grid_leaf_to_sdfgrid_writes_its_own_samples_and_placement(tmp_path):
    values = torus_values(14)
    scene = _grid_scene(tmp_path, values)
    assert cli.main(["bake", str(scene), "-o", str(tmp_path / "baked.xml"), "--as", "sdfgrid",
                     "--resolution", "40"]) == 0
    np.testing.assert_array_equal(grid_file.read(str(tmp_path / "baked_files" / "part.vol")),
                                  values)
    text = (tmp_path / "baked.xml").read_text()
    assert 'type="sdfgrid"' in text and "2.0 0.0 0.0 -1.0" in text
    assert 'name="normals"' not in text  # (sdfgrid's default, the leaf's too)
    scene.write_text(scene.read_text().replace('value="smooth"', 'value="analytic"'))
    assert cli.main(["bake", str(scene), "-o", str(tmp_path / "baked.xml"), "--as", "sdfgrid",
                     "--resolution", "40"]) == 0
    assert '<string name="normals" value="analytic"' in (tmp_path / "baked.xml").read_text()


def test_trees_with_grid_leaves_mesh_and_bake_as_meshes_and_sdfgrids(tmp_path):
    scene = _grid_scene(tmp_path, torus_values(14), '<texture type="sdf_sphere">'
                        '<float name="radius" value="0.3"/><point name="center" value="1.5, 0, 0"/>'
                        '</texture>')
    assert cli.main(["mesh", str(scene), "-o", str(tmp_path / "meshes"),
                     "--resolution", "48"]) == 0
    mesh = mi.load_dict({"type": "ply", "filename": str(tmp_path / "meshes" / "part.ply")})
    node = mi.load_file(str(scene)).shapes()[0].root
    vertices = np.array(mesh.vertex_positions_buffer()).reshape(-1, 3)
    assert np.abs(numbers(node.eval(points(vertices)))).max() < 0.02
    assert vertices[:, 0].max() > 1.7 and vertices[:, 0].min() < -0.5  # both parts
    for route in ("mesh", "sdfgrid"):
        assert cli.main(["bake", str(scene), "-o", str(tmp_path / f"{route}.xml"), "--as", route,
                         "--resolution", "40"]) == 0
        assert mi.load_file(str(tmp_path / f"{route}.xml")).shapes()


@pytest.mark.slow
@pytest.mark.parametrize("normals", ["smooth", "analytic"])
def test_it_renders_as_mitsubas_sdfgrid_renders_the_same_file(tmp_path, normals):
    """The same .vol file, one scene: the grid leaf under sdf_path and
    Mitsuba's sdfgrid under path, both with the same ``normals``, give the
    same picture within 1 %."""
    scene = _grid_scene(tmp_path, torus_values(), normals=normals)
    ours = mi.load_file(str(scene))
    text = scene.read_text().replace('<integrator type="sdf_path">', '<integrator type="path">')
    start, end = text.index('<shape type="sdf"'), text.index("</shape>")
    text = text[:start] + (
        '<shape type="sdfgrid"><string name="filename" value="grid.vol"/>'
        f'<string name="normals" value="{normals}"/>'
        '<transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/></transform>'
        '<bsdf type="diffuse"><rgb name="reflectance" value="0.6"/></bsdf>') + text[end:]
    (tmp_path / "theirs.xml").write_text(text)
    theirs = mi.load_file(str(tmp_path / "theirs.xml"))
    a, b = (np.array(mi.render(sc, spp=256, seed=3)) for sc in (ours, theirs))
    assert (b > 0.05).mean() > 0.2  # (the part fills much of the frame)
    assert abs(a.mean() - b.mean()) <= 0.01 * b.mean()
    assert np.abs(a - b).mean() <= 0.02 * b.mean()


def _gradient_estimates(sc, make, fd_seeds=6, ad_seeds=12, h=0.01, key="obj.root.0.values"):
    """(FD, its standard error, AD, its standard error) of the loss of
    tests/test_differentiable.py in ``x``, the scene's parameter ``key``
    (its grid samples) being ``make(x)``: central differences of renders
    (the same seeds on both sides) and sdf_prb's reverse mode, each
    averaged over seeds."""
    from test_differentiable import loss
    params = mi.traverse(sc)
    fd = []
    for seed in range(fd_seeds):
        sides = []
        for x in (-h, h):
            params[key] = make(x)
            params.update()
            sides.append(loss(mi.render(sc, spp=256, seed=seed)).array[0])
        fd.append((sides[1] - sides[0]) / (2 * h))
    ad = []
    for seed in range(ad_seeds):
        x = mi.Float(0.0)
        dr.enable_grad(x)
        params[key] = make(x)
        params.update()
        dr.backward(loss(mi.render(sc, params, spp=64, seed=seed, seed_grad=seed + 100)))
        ad.append(dr.grad(x)[0])
    params[key] = make(0.0)
    params.update()
    return (np.mean(fd), np.std(fd) / np.sqrt(fd_seeds), np.mean(ad),
            np.std(ad) / np.sqrt(ad_seeds))


#: A sphere's samples (16^3) and the samples of one region at its right
#: rim (x 11..13, y and z 6..9), as the camera sees it.
REGION = (slice(6, 10), slice(6, 10), slice(11, 14))
#: Silhouettes alone: a black part before a white sky (boundary terms only).
SILHOUETTES = dict(sun=False, sky=1.0, reflectance=0.0)


def region(n):
    """:data:`REGION` at n^3 samples."""
    return tuple(slice(int(s.start * n / 16), int(s.stop * n / 16)) for s in REGION)


def sphere_gradients(n, offset, light, normals="smooth"):
    """(FD, its standard error, AD, its standard error) of the loss of
    tests/test_differentiable.py, seen from afar, in a uniform offset of
    every sample of a sphere's n^3 samples or of :func:`region`'s."""
    from test_differentiable import scene as gradient_scene
    base = sphere_values(n, 0.3)
    mask = np.zeros_like(base)
    mask[region(n) if offset == "one region" else ...] = 1.0
    node = mi_sdf.grid(values=base, normals=normals,
                       to_world=T().translate([-0.7] * 3).scale(1.4))
    sc = gradient_scene(node, origin=(0.5, 1.0, 4), **light)
    start, step = mi.TensorXf(base), mi.TensorXf(mask)
    return _gradient_estimates(sc, lambda x: start + step * x)


def assert_agrees(fd, fd_error, ad, ad_error):
    """AD within 3 % of FD, plus two standard errors of their difference."""
    assert abs(fd) > 10 * fd_error  # a gradient to get right
    assert abs(ad - fd) <= 0.03 * abs(fd) + 2 * np.hypot(fd_error, ad_error), \
        (ad, ad_error, fd, fd_error)


@pytest.mark.slow
@pytest.mark.parametrize("n", [16, 32])
@pytest.mark.parametrize("offset", ["every sample", "one region"])
def test_sdf_prb_differentiates_silhouettes_with_respect_to_the_samples(n, offset):
    """AD of the samples against finite differences, boundary terms alone:
    a uniform offset of every sample and of one region's."""
    assert_agrees(*sphere_gradients(n, offset, SILHOUETTES))


@pytest.mark.slow
def test_the_silhouette_band_is_measured_in_distance_not_in_f_over_the_bound():
    """A box's samples have a Lipschitz bound of sqrt(3) (their kinks on the
    box's diagonal planes), yet a gradient norm of 1 at the surface: the
    band, measured in f / |grad f| there, keeps its width and its small
    bias (in f / L it would be sqrt(3) times wider)."""
    from test_differentiable import scene as gradient_scene
    x, y, z = lattice(16)
    d = np.abs(np.stack([x, y, z]) - 0.5) - 0.22
    box = (np.linalg.norm(np.maximum(d, 0), axis=0) + np.minimum(d.max(axis=0), 0))
    node = mi_sdf.grid(values=box.astype(np.float32),
                       to_world=T().translate([-0.7] * 3).scale(1.4))
    assert node.children[0].lipschitz == pytest.approx(np.sqrt(3), rel=1e-3)
    sc = gradient_scene(node, origin=(2.2, 1.8, 3.0), **SILHOUETTES)
    start = mi.TensorXf(box.astype(np.float32))
    assert_agrees(*_gradient_estimates(sc, lambda x: start + x))


@pytest.mark.slow
@pytest.mark.parametrize("n", [16, 32])
@pytest.mark.parametrize("offset", ["every sample", "one region"])
def test_sdf_prb_differentiates_smooth_shading_with_respect_to_the_samples(n, offset):
    """The same, lit by the sun: interior terms too. Smooth normals bent to
    face the viewer (sdf_shape.face_the_viewer) shade continuously as a
    hit moves, so AD sees what finite differences see."""
    assert_agrees(*sphere_gradients(n, offset, {}))


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="analytic normals jump at cell faces, steps of "
                   "the image that move with the surface and that no derivative taken at "
                   "a point sees (docs/leaves.md, Derivatives)")
def test_sdf_prb_differentiates_analytic_shading_with_respect_to_the_samples():
    """Lit by the sun, analytic normals, one region at the rim."""
    assert_agrees(*sphere_gradients(16, "one region", {}, "analytic"))


@pytest.mark.slow
def test_the_reconstruction_example_writes_its_plot_and_keeps_the_base_flat(tmp_path):
    """examples/grid_reconstruction.py --quick, run from a copy of the
    checkout's layout: its plot lands in out/."""
    import shutil
    from conftest import REPO
    (tmp_path / "examples").mkdir()
    shutil.copy(os.path.join(REPO, "examples", "grid_reconstruction.py"), tmp_path / "examples")
    run = subprocess.run([sys.executable, os.path.join("examples", "grid_reconstruction.py"),
                          "--quick"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "out" / "grid_reconstruction.png").stat().st_size > 1000
    assert "wrote out/grid_reconstruction.png" in run.stdout
    assert "just below the base the field is 0.0100" in run.stdout
