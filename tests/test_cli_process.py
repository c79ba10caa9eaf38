"""The mi-sdf command as a user meets it: a separate process, a piped or
terminal stderr, a real Ctrl-C (SIGINT), run.sh, and no libLLVM."""

import glob
import os
import pty
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time

import OpenEXR
import pytest

from conftest import REPO, SCENES
from test_cli import FIXED, SPHERE

SCENE = os.path.join(SCENES, "default.xml")
MI_SDF = os.path.join(os.path.dirname(sys.executable), "mi-sdf")
TIMEOUT = 120


def _command():
    if os.path.exists(MI_SDF):
        return [MI_SDF]
    return [sys.executable, "-m", "mi_sdf.apps.cli"]


def _run(args, **kwargs):
    return subprocess.run(_command() + args, capture_output=True, text=True,
                          timeout=TIMEOUT, **kwargs)


def _tree(folder):
    return sorted(os.path.relpath(os.path.join(d, f), folder)
                  for d, _, files in os.walk(folder) for f in files)


#: The 8x8 scene of test_cli.py with a radius given by -D.
PARAMETRISED = FIXED.format(
    node='\n    <texture type="sdf_sphere"><float name="radius" value="$radius"/></texture>\n  ')


@pytest.mark.slow
def test_render_any_scene_with_overrides_and_piped_progress(tmp_path):
    # No $resx in the scene, -D for its parameter, the output beside the scene,
    # and a log-friendly progress: one plain line per pass on a pipe.
    scene = tmp_path / "ball.xml"
    scene.write_text(PARAMETRISED)
    run = _run(["render", str(scene), "-D", "radius=0.8", "--resolution", "16x12",
                "--spp", "20", "--seed", "3"])
    assert run.returncode == 0, run.stderr
    assert _tree(tmp_path) == ["ball.exr", "ball.png", "ball.xml"]
    with OpenEXR.File(str(tmp_path / "ball.exr")) as f:
        assert f.channels()["RGB"].pixels.shape[:2] == (12, 16)
    assert "\r" not in run.stderr
    lines = run.stderr.splitlines()
    assert [line.split(",")[0] for line in lines] == ["rendering: pass 1/2", "rendering: pass 2/2"]
    assert "ETA" in lines[0] and "20/20 spp" in lines[1]


@pytest.mark.slow
def test_progress_on_a_terminal_is_one_updating_line(tmp_path):
    master, slave = pty.openpty()
    proc = subprocess.Popen(_command() + ["render", SCENE, "-o", str(tmp_path / "x.exr"),
                                          "--spp", "32", "--resolution", "8x8"],
                            stdout=subprocess.PIPE, stderr=slave)
    os.close(slave)
    data = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        data += chunk
    os.close(master)
    assert proc.wait(timeout=TIMEOUT) == 0
    text = data.decode()
    assert text.count("\r") >= 2 and text.count("\n") == 1, repr(text)  # pty: \n -> \r\n
    first, last = text.split("\r")[1], text.rstrip().split("\r")[-1]
    assert first.startswith("rendering: pass 1/2, 16/32 spp") and "ETA" in first, repr(text)
    assert last.startswith("rendering: pass 2/2, 32/32 spp") and "ETA" not in last, repr(text)


@pytest.mark.slow
def test_ctrl_c_during_a_render_exits_130_in_one_line_and_leaves_nothing(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen(_command() + ["render", SCENE, "-o", str(out / "x.exr"),
                                          "--spp", "100000", "--resolution", "64x64"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stderr.readline()  # the render has started
        assert first.startswith("rendering: pass 1/"), first
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=TIMEOUT)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    messages = [line for line in stderr.splitlines() if not line.startswith("rendering: ")]
    assert messages == ["mi-sdf: interrupted"], stderr
    assert "Traceback" not in stderr + stdout and "winding down" not in stdout
    assert not out.exists() or _tree(out) == []
    assert _tree(tmp_path) == []


BAD_NODES = {
    "typo.xml": '<texture type="sdf_spher"/>',
    "value.xml": '<texture type="sdf_sphere" id="s1"><float name="radius" value="-1"/></texture>',
    "param.xml": '<texture type="sdf_sphere"/><float name="epz" value="1"/>',
}


def test_errors_are_one_line_each_without_traceback(tmp_path):
    for name, node in BAD_NODES.items():
        (tmp_path / name).write_text(PARAMETRISED.replace(
            '<texture type="sdf_sphere"><float name="radius" value="$radius"/></texture>', node))
    run = _run(["render"] + [str(tmp_path / n) for n in BAD_NODES] +
               ["-o", str(tmp_path / "out"), "--resolution", "16x16", "--spp", "1"])
    assert run.returncode == 2
    assert "Traceback" not in run.stderr and "parser.cpp" not in run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 3, run.stderr
    typo, value, param = lines
    assert "typo.xml (line 8" in typo and "shape 'ball'" in typo
    assert "unknown node type 'sdf_spher' (did you mean sdf_sphere?)" in typo
    assert "value.xml (line 8" in value and "sdf_sphere 's1'" in value and "'radius'" in value
    assert "param.xml" in param and "sdf shape 'ball'" in param and "'epz'" in param
    assert _tree(tmp_path) == sorted(BAD_NODES)


@pytest.mark.parametrize("args,says", [
    (["render", "scenes/default.xml", "--spp", "abc"], "mi-sdf render: error: argument --spp"),
    (["rendr"], "invalid choice: 'rendr'"),
    ([], "required: COMMAND"),
])
def test_a_command_line_mistake_is_one_line(args, says):
    run = _run(args, cwd=REPO)
    assert run.returncode == 2 and run.stdout == ""
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0] and "-h' lists the options" in lines[0], run.stderr


def test_version():
    run = _run(["--version"])
    assert run.returncode == 0 and run.stdout.startswith("mi-sdf 0.1.0 (mitsuba 3.9.1")


def _no_llvm_env(tmp_path):
    env = dict(os.environ, MI_SDF_LLVM_SEARCH_PATH=str(tmp_path))  # an empty folder
    env.pop("DRJIT_LIBLLVM_PATH", None)
    return env


@pytest.mark.slow
def test_import_works_without_libllvm_and_llvm_variants_say_why(tmp_path):
    code = ("import mi_sdf, mitsuba as mi\n"
            "print('imported', mi_sdf.LIBLLVM_PATH)\n"
            "try:\n"
            "    mi.set_variant('llvm_ad_rgb')\n"
            "except Exception as e:\n"
            "    print(type(e).__name__ + ': ' + str(e))\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=TIMEOUT, env=_no_llvm_env(tmp_path))
    assert run.returncode == 0, run.stderr
    assert run.stdout.splitlines()[0] == "imported None"
    assert run.stdout.splitlines()[1] == (
        "LLVMNotFoundError: mi_sdf needs libLLVM 17+ for Mitsuba's llvm_* variants. Install it "
        "with 'apt-get install libllvm19' (Debian/Ubuntu), or set DRJIT_LIBLLVM_PATH to the "
        "full path of a libLLVM.so of version 17 or newer.")
    cli = _run(["render", SCENE, "-o", str(tmp_path / "x.exr")], env=_no_llvm_env(tmp_path))
    assert cli.returncode == 2
    assert cli.stderr.count("\n") == 1 and "needs libLLVM 17+" in cli.stderr, cli.stderr
    # A DRJIT_LIBLLVM_PATH that names nothing: the same message, not Dr.Jit's
    # "LLVM backend is inactive" (Dr.Jit itself prints two lines when it is
    # imported and fails to load the file).
    cli = _run(["render", SCENE, "-o", str(tmp_path / "x.exr")],
               env=dict(os.environ, DRJIT_LIBLLVM_PATH=str(tmp_path / "libLLVM-19.so")))
    assert cli.returncode == 2
    last = cli.stderr.strip().splitlines()[-1]
    assert last.startswith("mi-sdf: error: ") and "does not exist" in last, cli.stderr
    assert "needs libLLVM 17+" in last and "Traceback" not in cli.stderr
    assert _tree(tmp_path) == []


@pytest.mark.slow
def test_run_sh_render_takes_a_scene(tmp_path):
    scene = tmp_path / "ball.xml"
    scene.write_text(PARAMETRISED)
    run = subprocess.run([os.path.join(REPO, "run.sh"), "render", str(scene), "-D", "radius=1",
                          "--spp", "1", "-q"], capture_output=True, text=True, timeout=TIMEOUT)
    assert run.returncode == 0, run.stderr
    assert _tree(tmp_path) == ["ball.exr", "ball.png", "ball.xml"]
    # Options only: the default scene, here with an explicit -o.
    run = subprocess.run([os.path.join(REPO, "run.sh"), "render", "--spp", "1",
                          "--resolution", "8x8", "-q", "-o", str(tmp_path / "d.exr")],
                         capture_output=True, text=True, timeout=TIMEOUT)
    assert run.returncode == 0, run.stderr
    assert "d.exr" in run.stdout and (tmp_path / "d.png").exists()


@pytest.mark.parametrize("found", [True, False])
def test_run_sh_probes_interpreters_quietly(tmp_path, found):
    # A pyenv shim for a version that is not installed prints "command not
    # found" and fails; run.sh must skip it silently.
    shims = tmp_path / "shims"
    shims.mkdir()
    for name in ("python3.13", "python3.12", "python3.11", "python3.10", "python3"):
        shim = shims / name
        shim.write_text(f"#!/bin/sh\necho 'pyenv: {name}: command not found' >&2\nexit 127\n")
        shim.chmod(0o755)
    if found:
        (shims / "python3.11").unlink()
        os.symlink(sys.executable, shims / "python3.11")
    functions = subprocess.run(["sed", "-n", "/^say()/p;/^die()/p;/^pick_python()/,/^}/p",
                                os.path.join(REPO, "run.sh")],
                               capture_output=True, text=True, check=True).stdout
    run = subprocess.run(["bash", "-c", functions + "\npick_python"], capture_output=True,
                         text=True, env=dict(os.environ, PATH=f"{shims}:/usr/bin:/bin"))
    assert "command not found" not in run.stderr
    if found:
        assert run.returncode == 0 and run.stdout.strip() == "python3.11" and not run.stderr
    else:
        assert run.returncode == 1
        assert run.stderr == ("run.sh: needs CPython 3.10-3.13 (Mitsuba 3.9.1 has wheels "
                              "for those only)\n")


#: The 8x8 scene of test_cli.py with a torus: Mitsuba's own integrators see
#: it as a dual-contoured proxy mesh (a torus has no closed-form one), which
#: a parameter change refits.
TORUS = FIXED.format(node='<texture type="sdf_torus"/>')
NO_ESCAPES = "\x1b"  # (Mitsuba's logger colours its WARN lines, into pipes too)


@pytest.mark.slow
def test_a_script_that_loads_changes_and_renders_a_scene_prints_nothing(tmp_path):
    """With sdf_path the proxy meshes are never seen: a script hears nothing
    of them, neither when the scene loads nor when a change of a parameter
    leaves the refit mesh far off the surface."""
    scene = tmp_path / "torus.xml"
    scene.write_text(TORUS)
    code = ("import mitsuba as mi\n"
            "mi.set_variant('llvm_ad_rgb')\n"
            "import mi_sdf\n"
            f"scene = mi.load_file({str(scene)!r})\n"
            "params = mi.traverse(scene)\n"
            "params['ball.root.major_radius'] = 0.5\n"
            "params.update()\n"
            "assert mi_sdf.plugins.shape.proxy.drifted(scene.shapes()[0].proxy)\n"
            "mi.render(scene, spp=1)\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=TIMEOUT, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert (run.stdout, run.stderr) == ("", "")


@pytest.mark.slow
def test_mitsubas_own_integrator_is_warned_of_in_plain_lines(tmp_path):
    """Rendered by Mitsuba's path, the proxy mesh is what is seen: the
    command and the sweep say so in plain lines, the sweep also from which
    frame on the refit mesh lies far off; with sdf_path the sweep says
    nothing of proxies."""
    scene = tmp_path / "torus.xml"
    scene.write_text(TORUS.replace('"sdf_path"', '"path"'))
    render = _run(["render", str(scene), "--spp", "1", "-q"])
    assert render.returncode == 0, render.stderr
    lines = render.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        "mi-sdf: warning: the scene's integrator (PathIntegrator) renders its sdf shapes "
        "approximately, as proxy meshes ('ball': "), render.stderr
    sweep = ["sweep", str(scene), "--set", "ball.root.major_radius=0.5:0.6:2", "--spp", "1",
             "-q", "-o"]
    path_sweep = _run(sweep + [str(tmp_path / "path")])
    assert path_sweep.returncode == 0, path_sweep.stderr
    lines = path_sweep.stderr.splitlines()
    assert len(lines) == 2 and lines[0] == render.stderr.strip(), path_sweep.stderr
    assert lines[1].startswith("mi-sdf: warning: from frame 0 (ball.root.major_radius=0.5) on: "
                               "sdf shape 'ball': its proxy mesh, refit after parameter "
                               "changes, now lies up to "), lines[1]
    scene.write_text(TORUS)
    sdf_sweep = _run(sweep + [str(tmp_path / "sdf")])
    assert sdf_sweep.returncode == 0 and sdf_sweep.stderr == "", sdf_sweep.stderr
    for run in (render, path_sweep, sdf_sweep):
        assert NO_ESCAPES not in run.stdout + run.stderr


@pytest.mark.slow
def test_explain_heads_each_scene_and_names_its_integrator_once(tmp_path):
    """Several scenes explained in one call: each under its file's name; a
    lone sphere is traced in closed form, with no set operation to speak of."""
    ball, path = tmp_path / "ball.xml", tmp_path / "path.xml"
    ball.write_text(FIXED.format(node=SPHERE))
    path.write_text(TORUS.replace('"sdf_path"', '"path"'))
    run = _run(["render", str(ball), str(path), "--explain"])
    assert run.returncode == 0, run.stderr
    blocks = run.stdout.split("\n\n")
    assert len(blocks) == 2, run.stdout
    for block, scene, integrator in zip(blocks, (ball, path),
                                        ("SDFPathIntegrator", "PathIntegrator")):
        lines = block.splitlines()
        assert lines[0] == f"{scene}:" and lines[1].startswith("variant: "), block
        assert lines[2] == f"integrator: {integrator}", block
    sphere = [line for line in blocks[0].splitlines() if "sdf 'ball'" in line]
    assert len(sphere) == 1 and "set operation" not in sphere[0], blocks[0]
    assert "csg tracing (auto: a closed-form primitive" in sphere[0]
    assert _tree(tmp_path) == ["ball.xml", "path.xml"]


def _help_examples():
    """[command, what it says] of each example in ``mi-sdf --help``."""
    text = _run(["--help"]).stdout
    examples = []
    for line in text.split("examples:\n", 1)[1].split("\n\n", 1)[0].splitlines():
        if line.startswith("  mi-sdf "):
            command, _, says = line.strip().partition("  ")
            examples.append([command, says.strip()])
        else:  # (what the example above says, on a line of its own)
            examples[-1][1] += line.strip()
    return examples


#: Options that make an example quick, given after its own (the last wins).
QUICK = {"render": ["--resolution", "8x6", "--spp", "1", "-q"],
         "aov": ["--resolution", "8x6", "--spp", "1", "-q"],
         "sweep": ["--resolution", "8x6", "--spp", "1", "-q"],
         "mesh": ["--resolution", "16"], "bake": ["--resolution", "16"]}


@pytest.mark.slow
def test_every_example_in_the_help_works_on_the_shipped_scenes(tmp_path):
    """Run in a folder holding a copy of scenes/, each writes what it says."""
    shutil.copytree(SCENES, tmp_path / "scenes")
    examples = _help_examples()
    assert len(examples) >= 9 and {shlex.split(c)[1] for c, _ in examples} == set(QUICK)
    for command, says in examples:
        args = []
        for arg in shlex.split(command)[1:]:
            args += sorted(glob.glob(arg, root_dir=tmp_path)) if "*" in arg else [arg]
        run = _run(args + QUICK[args[0]], cwd=tmp_path)
        assert run.returncode == 0, f"{command}: {run.stderr}"
        for written in re.findall(r"writes (\S+)", says):
            assert (tmp_path / written).is_file(), f"{command}: no {written}"


@pytest.mark.parametrize("args, status", [(["--help"], 0), (["-h"], 0), (["help"], 0),
                                          ([], 2), (["rendr"], 2)])
def test_run_sh_help_prints_the_usage(args, status):
    """Asked for: the usage on stdout, status 0; no job or an unknown one:
    the usage on stderr, status 2 (a command-line error, as mi-sdf's)."""
    run = subprocess.run([os.path.join(REPO, "run.sh")] + args, capture_output=True,
                         text=True, timeout=TIMEOUT)
    assert run.returncode == status, run.stderr
    usage, other = (run.stdout, run.stderr) if status == 0 else (run.stderr, run.stdout)
    assert "usage: ./run.sh render [SCENE ...]" in usage and "./run.sh test" in usage
    assert other == ""
    assert ("unknown job 'rendr'" in usage) == (args == ["rendr"])


def test_a_cuda_variant_without_a_gpu_is_one_line(tmp_path):
    import drjit as dr
    if dr.has_backend(dr.JitBackend.CUDA):
        pytest.skip("this machine has a CUDA device")
    run = _run(["render", SCENE, "--variant", "cuda_ad_rgb", "-o", str(tmp_path / "x.exr")])
    assert run.returncode == 2
    assert run.stderr.count("\n") == 1 and "Traceback" not in run.stderr, run.stderr
    assert run.stderr.startswith(f"mi-sdf: error: {SCENE}: --variant cuda_ad_rgb: no CUDA "
                                 f"device is present"), run.stderr
    assert "--variant llvm_ad_rgb" in run.stderr and "jit_init" not in run.stderr
    assert _tree(tmp_path) == []
