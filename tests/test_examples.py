"""The examples as a user runs them: where they write, and what the
integrator of one's own (examples/ambient_occlusion.py) renders against
mi_sdf's own integrators and Mitsuba's shapes."""

import importlib.util
import os
import shutil
import subprocess
import sys

import mitsuba as mi
import numpy as np
import pytest

import mi_sdf
from conftest import REPO
from scenes_util import noise_ratio
from test_render_reference import MAX_RATIO


@pytest.mark.slow
def test_inverse_csg_writes_its_plot_to_out_not_to_the_tracked_figure(tmp_path):
    """Run from a copy of the checkout's layout: the default plot lands in
    out/, docs/img (the README's figure, under version control) is left alone."""
    (tmp_path / "examples").mkdir()
    shutil.copy(os.path.join(REPO, "examples", "inverse_csg.py"), tmp_path / "examples")
    run = subprocess.run([sys.executable, os.path.join("examples", "inverse_csg.py"),
                          "--iterations", "1", "--res", "8", "--spp", "1"],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "out" / "inverse_csg.png").stat().st_size > 1000
    assert not (tmp_path / "docs").exists()
    assert "wrote out/inverse_csg.png" in run.stdout


def _ambient_occlusion():
    """examples/ambient_occlusion.py as a module (in the tests' variant: it
    keeps a variant that is set); importing it registers its integrator."""
    spec = importlib.util.spec_from_file_location(
        "ambient_occlusion", os.path.join(REPO, "examples", "ambient_occlusion.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_ao_examples_depth_and_normal_are_sdf_aovs():
    """The example's camera hits are the sdf_* integrators' (same queries,
    same camera rays for one seed): its AOV channels are sdf_aov's."""
    ao = _ambient_occlusion()
    own = np.array(mi.render(mi.load_dict(ao.scene_dict(24, 2)), seed=1))
    aov = np.array(mi.render(mi.load_dict(ao.scene_dict(
        24, 2, {"type": "sdf_aov", "aovs": "depth,normal"})), seed=1))
    assert own.shape == aov.shape == (24, 24, 7)
    assert np.array_equal(own[..., 3:], aov[..., 3:])
    part = own[..., 3] > 0
    assert 0.1 < part.mean() < 0.9  # (the part, the cube and the floor fill part of the frame)


def _sphere_ao(ao, sdf, seed, spp=64):
    """The example's AO of a sphere on its floor, the sphere an sdf shape or
    Mitsuba's ``sphere``."""
    scene = ao.scene_dict(32, spp, part=mi_sdf.sphere(0.4, center=(0.3, 0.0, 0.0)))
    if not sdf:
        scene["part"] = {"type": "sphere", "radius": 0.4, "center": [0.3, 0.0, 0.0]}
    return np.array(mi.render(mi.load_dict(scene), seed=seed), dtype=np.float64)[..., :3]


@pytest.mark.slow
def test_the_ao_example_renders_an_sdf_sphere_as_mitsubas_sphere():
    """Within the Monte Carlo noise (the limit of test_render_reference);
    and, for one seed, sample for sample: the same random numbers, the same
    hits, so the images differ only where a shadow ray grazes a surface."""
    ao = _ambient_occlusion()
    ref_a, ref_b = _sphere_ao(ao, False, 1), _sphere_ao(ao, False, 2)
    assert noise_ratio(_sphere_ao(ao, True, 3), ref_a, ref_b) < MAX_RATIO
    same = np.abs(_sphere_ao(ao, True, 1) - ref_a)
    assert same.mean() < 0.01 * np.abs(ref_b - ref_a).mean()


@pytest.mark.slow
def test_the_ao_example_writes_its_image_to_out(tmp_path):
    (tmp_path / "examples").mkdir()
    shutil.copy(os.path.join(REPO, "examples", "ambient_occlusion.py"), tmp_path / "examples")
    run = subprocess.run([sys.executable, os.path.join("examples", "ambient_occlusion.py"),
                          "--res", "16", "--spp", "2"],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "out" / "ambient_occlusion.png").stat().st_size > 200
    assert "wrote out/ambient_occlusion.png" in run.stdout
