"""Parameter sweeps in one process: frames and manifest, values that reach
the render, kernels compiled once, resume, and bad input refused before
anything is written. (tests/test_sweep_cluster.py: the same on Dask.)"""

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

import mi_sdf
from mi_sdf.apps import cli, scenes
from mi_sdf.apps.sweep import Sweep, SweepError, render_frame
from sweep_scene import exr, tree, write_scene
from test_parameters import kernel_hashes

RADIUS = "ball.root.radius"
COLOUR = "ball.bsdf.reflectance.value"


def _reference(scene, values, spp, seed):
    """The scene loaded with the values in the file ($radius, $colour),
    rendered by the CLI's render path: what the frame should show."""
    colour = ", ".join(map(str, values[COLOUR]))
    loaded = scenes.load_scene(str(scene), "llvm_ad_rgb", quiet=True, spp=spp,
                            params=[("radius", str(values[RADIUS])), ("colour", colour)])
    return scenes.render_passes(loaded, spp, seed, progress=False)


def test_a_grid_sweep_writes_ordered_frames_a_manifest_and_the_values_it_names(tmp_path):
    scene = write_scene(tmp_path)
    out = tmp_path / "frames"
    paths = mi_sdf.sweep(scene, {RADIUS: (0.4, 0.8, 3), COLOUR: ((0.2, 0.2, 0.2), 0.9, 2)},
                         out, spp=8, seed=5)
    assert paths == [str(out / f"ball_{i:04d}.exr") for i in range(6)]
    assert tree(out) == sorted([f"ball_{i:04d}.{e}" for i in range(6) for e in ("exr", "png")]
                               + ["ball_sweep.json"])
    manifest = json.loads((out / "ball_sweep.json").read_text())
    assert manifest["mode"] == "grid"
    frames = manifest["frames"]
    # The grid: the last --set varies fastest; a single number fills a vector.
    assert [f["values"][RADIUS] for f in frames] == pytest.approx([0.4, 0.4, 0.6, 0.6, 0.8, 0.8])
    assert [f["values"][COLOUR] for f in frames[:2]] == [[0.2, 0.2, 0.2], [0.9, 0.9, 0.9]]
    assert {(f["seed"], f["spp"]) for f in frames} == {(5, 8)}
    assert [f["exr"] for f in frames] == [os.path.basename(p) for p in paths]
    # Each frame is the scene with its values, as a freshly loaded one renders it.
    for k in (0, 5):
        want = _reference(scene, frames[k]["values"], 8, 5)
        assert np.allclose(exr(paths[k]), want, rtol=1e-4, atol=1e-5), k
    assert not np.allclose(exr(paths[0]), exr(paths[4]), atol=1e-2)  # radius alone
    assert not np.allclose(exr(paths[0]), exr(paths[1]), atol=1e-2)  # colour alone


def test_zipped_settings_take_the_ith_value_of_each(tmp_path):
    scene = write_scene(tmp_path)
    plan = Sweep(scene, [f"{RADIUS}=0.4:0.8:3", f"{COLOUR}=0.1,0.2,0.3:0.3,0.2,0.1:3"],
                 str(tmp_path / "z"), spp=4, zipped=True)
    assert [f.values for f in plan.frames] == [
        {RADIUS: (0.4,), COLOUR: (0.1, 0.2, 0.3)},
        {RADIUS: pytest.approx((0.6,)), COLOUR: pytest.approx((0.2, 0.2, 0.2))},
        {RADIUS: (0.8,), COLOUR: (0.3, 0.2, 0.1)}]
    assert plan.manifest()["mode"] == "zip"
    with pytest.raises(SweepError, match=r"--zip needs the same COUNT .*: 3, .*: 2"):
        Sweep(scene, [f"{RADIUS}=0.4:0.8:3", f"{COLOUR}=0:1:2"], str(tmp_path / "z"),
              zipped=True)


def test_every_frame_after_the_first_reuses_the_first_frames_kernels(tmp_path):
    """The swept values are kernel inputs (opaque), not literals: changing
    them compiles nothing (compared by hash, as in test_parameters.py).
    Numbers and 3-vectors, of an sdf node and of Mitsuba's own plugins."""
    scene = write_scene(tmp_path)
    plan = Sweep(scene, {RADIUS: (0.4, 0.8, 5), COLOUR: (0.3, 0.9, 5),
                         "camera.x_fov": (30, 50, 5), "sky.radiance.value": (0.5, 2, 5)},
                 str(tmp_path / "k"), spp=20, zipped=True)  # 20 spp: two passes

    def frame(k):
        return lambda: render_frame(plan.spec, plan.frames[k], plan.spp, plan.seed)

    frame(0)()
    first = kernel_hashes(frame(1))
    for k in (2, 3, 4):
        assert kernel_hashes(frame(k)) <= first, k


def test_a_sweep_resumes_skipping_complete_frames_and_removing_killed_writes(tmp_path, capsys):
    scene = write_scene(tmp_path)
    out = tmp_path / "frames"
    paths = mi_sdf.sweep(scene, {RADIUS: (0.4, 0.8, 4)}, out, spp=4)
    stamps = {p: os.stat(p).st_mtime_ns for p in paths}
    first = exr(paths[2])
    # Frame 2 lost its files (a PNG alone is not a complete frame); frame 3
    # has the temporary file a killed writer leaves.
    os.remove(paths[2])
    stale = out / ".partial-ball_0003.exr.abc123.exr"
    stale.write_bytes(b"half a frame")
    capsys.readouterr()
    mi_sdf.sweep(scene, {RADIUS: (0.4, 0.8, 4)}, out, spp=4, progress=True)
    lines = capsys.readouterr().err.splitlines()
    assert [line.split(" (")[0] for line in lines[:4]] == [
        "sweep: 1/4 ball_0000.exr already written, skipped",
        "sweep: 2/4 ball_0001.exr already written, skipped",
        "sweep: 3/4 ball_0003.exr already written, skipped",
        "sweep: 4/4 ball_0002.exr"]
    assert lines[4].startswith("sweep: 4 frames (3 already written) in ")
    assert {p: os.stat(p).st_mtime_ns for p in paths if p != paths[2]} == \
        {p: t for p, t in stamps.items() if p != paths[2]}
    # The same seed: the same frame, to float rounding (a sweep without
    # workers renders on the whole thread pool, where the film's atomic
    # splats of a filter wider than a pixel add in any order).
    np.testing.assert_allclose(exr(paths[2]), first, rtol=1e-5, atol=0)
    assert not stale.exists()


def test_another_sweep_into_the_same_folder_is_refused(tmp_path):
    scene = write_scene(tmp_path)
    out = tmp_path / "frames"
    mi_sdf.sweep(scene, {RADIUS: (0.4, 0.8, 2)}, out, spp=4)
    before = tree(out)
    with pytest.raises(SweepError, match=r"ball_sweep\.json describes another sweep "
                                         r"\(its settings, frames differ\)"):
        mi_sdf.sweep(scene, {RADIUS: (0.4, 0.9, 2)}, out, spp=4)
    with pytest.raises(SweepError, match=r"\(its frames differ\)"):
        mi_sdf.sweep(scene, {RADIUS: (0.4, 0.8, 2)}, out, spp=4, seed=1)
    assert tree(out) == before


def _cli(capsys, *args):
    status = cli.main(["sweep", *map(str, args)])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


@pytest.mark.parametrize("settings, message", [
    (["ball.root.radius=0.4:0.8"], r"--set 'ball.root.radius=0.4:0.8': expected "
                                   r"KEY=START:STOP:COUNT"),
    (["ball.root.radius=a:0.8:3"], r"--set ball.root.radius: expected a number or three "
                                   r"separated by commas, got 'a'"),
    (["ball.root.radius=0.4:0.8:0"], r"--set ball.root.radius: COUNT must be an integer "
                                     r">= 1, got 0"),
    (["ball.root.radius=0.4:0.8:2.5"], r"COUNT must be an integer >= 1, got '2.5'"),
    (["ball.root.radius=nan:0.8:3"], r"--set ball.root.radius: values must be finite, got nan"),
    (["ball.root.radius=0.4:inf:3"], r"values must be finite, got inf"),
    (["ball.root.radius=0.4:0.8:2", "ball.root.radius=0.4:0.8:2"], r"given twice"),
    (["ball.root.radius=0,1:0,1:2"], r"--set ball.root.radius: the parameter is one number, "
                                     r"got 2"),
    (["ball.root.radios=0.4:0.8:3"],
     r"no parameter 'ball.root.radios' \(did you mean ball.root.radius\?\); parameters that "
     r"can be swept: .*ball.bsdf.reflectance.value, ball.root.radius, ball.root.center, "
     r".*sky.radiance.value"),
    (["floor.to_world=0:1:2"], r"'floor.to_world' is not a number or a 3-vector a sweep can "
                               r"set \(AffineTransform4f\)"),
    # Mitsuba's loader refuses a field of view outside (0, 180); update() does not.
    (["camera.x_fov=40:200:3"],
     r"ball.xml: frame 2 \(camera.x_fov=200\): parameter 'camera.x_fov' = 200: sensor "
     r"'perspective': The horizontal field of view must be in the range \[0, 180\]!$"),
    # A value outside the parameter's range: the frame, its values and the key.
    (["ball.root.radius=0.9:-0.3:3"],
     r"ball.xml: frame 2 \(ball.root.radius=-0.3\): sdf shape 'ball': parameter "
     r"'ball.root.radius' = -0.3\d*: sphere\(\): parameter 'radius' must be > 0"),
])
def test_bad_settings_are_one_line_before_anything_is_written(tmp_path, capsys, settings,
                                                              message):
    scene = write_scene(tmp_path)
    out = tmp_path / "frames"
    args = [x for s in settings for x in ("--set", s)]
    status, stdout, stderr = _cli(capsys, scene, *args, "-o", out, "--spp", 4)
    assert status == 2, stderr
    assert len(stderr.splitlines()) == 1 and stderr.startswith("mi-sdf: error: "), stderr
    assert re.search(message, stderr), stderr
    assert not out.exists()


@pytest.mark.parametrize("extra, message", [
    (["--workers", "0"], r"--workers must be an integer >= 1, got 0"),
    (["--workers", "two"], r"--workers must be an integer >= 1, got 'two'"),
    (["--worker-timeout", "0"], r"--worker-timeout must be a finite number of seconds > 0, "
                                 r"got '0'"),
    (["--worker-timeout", "inf"], r"got 'inf'"),
])
def test_bad_engine_options_are_one_line(tmp_path, capsys, extra, message):
    scene = write_scene(tmp_path)
    out = tmp_path / "frames"
    status, _, stderr = _cli(capsys, scene, "--set", f"{RADIUS}=0.4:0.8:2", "-o", out, *extra)
    assert status == 2 and len(stderr.splitlines()) == 1, stderr
    assert message in stderr
    assert not out.exists()


@pytest.mark.slow
def test_the_command_as_a_process_prints_a_line_per_frame(tmp_path):
    scene = write_scene(tmp_path)
    out = tmp_path / "frames"
    mi_sdf_command = os.path.join(os.path.dirname(sys.executable), "mi-sdf")
    run = subprocess.run([mi_sdf_command, "sweep", str(scene), "--set", f"{RADIUS}=0.4:0.8:3",
                          "-o", str(out), "--spp", "4", "--resolution", "6x4"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == (f"wrote 3 frames to {out} (0 already there) and "
                                  f"{out / 'ball_sweep.json'}")
    lines = run.stderr.splitlines()
    assert [line.split(" (")[0] for line in lines[:3]] == [
        f"sweep: {k + 1}/3 ball_{k:04d}.exr" for k in range(3)]
    assert "ball.root.radius=0.6)" in lines[1]
    assert exr(out / "ball_0002.exr").shape == (4, 6, 3)
    bad = subprocess.run([mi_sdf_command, "sweep", str(scene), "--set", "nope=0:1:2",
                          "-o", str(tmp_path / "bad")], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and len(bad.stderr.splitlines()) == 1, bad.stderr
    assert "Traceback" not in bad.stderr and "ball.root.radius" in bad.stderr
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("spp", [0, -4, 2.5, True, 2**20 + 1])
def test_the_python_api_refuses_a_bad_spp_before_anything_is_written(tmp_path, spp):
    scene = write_scene(tmp_path)
    out = tmp_path / "frames"
    with pytest.raises(SweepError, match=r"spp must be an integer from 1 to 1048576"):
        mi_sdf.sweep(scene, {RADIUS: (0.4, 0.8, 2)}, out, spp=spp)
    assert not out.exists()


@pytest.mark.parametrize("content, why", [
    (b'{"scene": "ball.xml", "frames": [', r"Expecting value: line 1 column \d+"),
    (b"\xff\xfe not text", r"'utf-8' codec can't decode"),
    (b"[1, 2]", r"a JSON list, not an object"),
])
def test_an_unreadable_manifest_is_named_as_such_and_nothing_is_touched(tmp_path, content,
                                                                         why):
    scene = write_scene(tmp_path)
    out = tmp_path / "frames"
    mi_sdf.sweep(scene, {RADIUS: (0.4, 0.8, 2)}, out, spp=4)
    (out / "ball_sweep.json").write_bytes(content)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(SweepError) as error:
        mi_sdf.sweep(scene, {RADIUS: (0.4, 0.8, 2)}, out, spp=4)
    message = str(error.value)
    assert message.startswith(f"{out / 'ball_sweep.json'}: the sweep manifest is unreadable (")
    assert re.search(why, message) and "another sweep" not in message, message
    assert "remove it" in message and "another -o folder" in message
    assert len(message.splitlines()) == 1
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_a_frame_that_fails_to_render_is_named_in_one_line(tmp_path, monkeypatch, capsys):
    """Mitsuba's and Dr.Jit's errors span several lines, with source tags:
    the sweep names the frame and words the error as the CLI does."""
    scene = write_scene(tmp_path)
    render = scenes.render_passes

    def second_frame_fails(loaded, spp, seed, **kwargs):
        if not second_frame_fails.calls:
            second_frame_fails.calls.append(1)
            return render(loaded, spp, seed, **kwargs)
        raise RuntimeError('[integrator.cpp:412] drjit.eval(): the kernel failed:\n'
                           '  - while rendering: out of memory\n  - (see above)')
    second_frame_fails.calls = []
    monkeypatch.setattr(scenes, "render_passes", second_frame_fails)
    with pytest.raises(RuntimeError) as error:
        mi_sdf.sweep(scene, {RADIUS: (0.4, 0.8, 3)}, tmp_path / "api", spp=4)
    assert str(error.value) == ("frame 1 (ball.root.radius=0.6): drjit.eval(): the kernel "
                                "failed: while rendering: out of memory (see above)")
    assert tree(tmp_path / "api") == ["ball_0000.exr", "ball_0000.png", "ball_sweep.json"]
    second_frame_fails.calls = []
    status, _, stderr = _cli(capsys, scene, "--set", f"{RADIUS}=0.4:0.8:3", "-o",
                             tmp_path / "cli", "--spp", 4, "-q")
    assert status == 1
    assert stderr == (f"mi-sdf: error: {scene}: frame 1 (ball.root.radius=0.6): drjit.eval(): "
                      f"the kernel failed: while rendering: out of memory (see above) "
                      f"(--debug shows the traceback)\n")


def test_the_scene_cache_keeps_the_latest_scenes_and_loads_an_edited_file_again(tmp_path):
    from mi_sdf.apps.sweep import _LOADED, SCENES_KEPT
    scenes = [write_scene(tmp_path, f"ball{k}.xml") for k in range(SCENES_KEPT + 2)]
    for k, scene in enumerate(scenes):
        mi_sdf.sweep(scene, {RADIUS: (0.4, 0.8, 2)}, tmp_path / f"out{k}", spp=4)
        assert len(_LOADED) <= SCENES_KEPT
    assert [key[0].path for key in _LOADED] == [str(s) for s in scenes[-SCENES_KEPT:]]
    # The same file edited (another colour): loaded again, and the old one dropped.
    scene = scenes[-1]
    first = exr(tmp_path / f"out{len(scenes) - 1}" / "ball1_0000.exr".replace(
        "ball1", scene.stem))
    scene.write_text(scene.read_text().replace('value="0.7, 0.4, 0.2"', 'value="0.1, 0.6, 0.9"'))
    paths = mi_sdf.sweep(scene, {RADIUS: (0.4, 0.8, 2)}, tmp_path / "edited", spp=4)
    assert not np.allclose(exr(paths[0]), first, atol=1e-2)
    assert sum(key[0].path == str(scene) for key in _LOADED) == 1


@pytest.mark.parametrize("seed", [-1, 65536, 1.0, None])
def test_the_python_api_refuses_a_seed_mitsuba_cannot_take(tmp_path, seed):
    # (Pass k of seed S renders with Mitsuba's 32-bit seed S * 65536 + k.)
    with pytest.raises(SweepError, match=r"seed must be an integer from 0 to 65535"):
        mi_sdf.sweep(write_scene(tmp_path), {RADIUS: (0.4, 0.8, 2)}, tmp_path / "f", seed=seed)
    assert not (tmp_path / "f").exists()


@pytest.mark.parametrize("timeout", [0, -1, float("inf"), float("nan"), True, "60"])
def test_the_python_api_refuses_a_bad_worker_timeout(tmp_path, timeout):
    with pytest.raises(SweepError, match=r"--worker-timeout must be a finite number of "
                                         r"seconds > 0"):
        mi_sdf.sweep(write_scene(tmp_path), {RADIUS: (0.4, 0.8, 2)}, tmp_path / "f",
                     workers=2, worker_timeout=timeout)
    assert not (tmp_path / "f").exists()


def test_a_thin_lens_field_of_view_is_checked_as_the_loader_checks_it(tmp_path):
    scene = write_scene(tmp_path)
    scene.write_text(scene.read_text().replace(
        '<sensor type="perspective" id="camera">', '<sensor type="thinlens" id="camera">'
        '<float name="aperture_radius" value="0.05"/><float name="focus_distance" value="4"/>'))
    Sweep(scene, {"camera.x_fov": (20, 179, 2)}, str(tmp_path / "ok"), spp=4)
    with pytest.raises(SweepError, match=r"frame 0 \(camera.x_fov=-20\): parameter "
                                         r"'camera.x_fov' = -20: sensor 'thinlens': The "
                                         r"horizontal field of view must be in the range"):
        Sweep(scene, {"camera.x_fov": (-20, 40, 2)}, str(tmp_path / "bad"), spp=4)
