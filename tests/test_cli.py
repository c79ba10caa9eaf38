"""The mi-sdf command, called in this process: outputs, atomic writes, overrides,
clear one-line errors. tests/test_cli_process.py runs it as a user does."""

import os
import re
import signal

import mitsuba as mi
import numpy as np
import OpenEXR
import pytest

from conftest import SCENES
from mi_sdf.apps import cli, errors, scenes

SCENE = os.path.join(SCENES, "default.xml")

#: A scene with a fixed 8x8 film and no $resx/$resy: --resolution must still apply.
FIXED = '''<scene version="3.0.0">
  <integrator type="sdf_path"/>
  <sensor type="perspective">
    <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>
  </sensor>
  <shape type="sdf" id="ball">{node}</shape>
  <emitter type="constant"/>
</scene>'''
SPHERE = '<texture type="sdf_sphere"/>'


def _files(folder):
    return sorted(os.listdir(folder))


def _exr(path):
    with OpenEXR.File(str(path)) as f:  # readable by the OpenEXR library itself
        return f.channels()["RGB"].pixels


def _scene(folder, name="s.xml", node=SPHERE, body=FIXED):
    path = folder / name
    path.write_text(body.format(node=node))
    return path


def _error_line(capsys):
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("mi-sdf: error: ") and "Traceback" not in err
    return lines[0]


def test_render_writes_exr_and_png(tmp_path, capsys):
    out = tmp_path / "img.exr"
    rc = cli.main(["render", SCENE, "-o", str(out), "--spp", "2", "--resolution", "24x16"])
    assert rc == 0
    assert _files(tmp_path) == ["img.exr", "img.png"]
    rgb = _exr(out)
    assert rgb.shape[:2] == (16, 24) and np.all(np.isfinite(rgb)) and rgb.mean() > 0.01
    png = np.array(mi.Bitmap(str(tmp_path / "img.png")))
    assert png.shape == (16, 24, 3) and png.dtype == np.uint8
    assert "rendering: pass 1/1" in capsys.readouterr().err


def test_more_spp_than_one_pass_averages_passes(tmp_path):
    """40 spp in passes of 16, 16 and 8: the image is their spp-weighted
    mean, an estimate of the same image as one 40-spp render, with its
    noise. (Summing them is 40x too bright; keeping one pass has the noise
    of 8-16 spp: 2.5-5x the squared error.)"""
    out = tmp_path / "img.exr"
    assert errors.PASS_SPP < 40
    assert cli.main(["render", SCENE, "-o", str(out), "--spp", "40", "--resolution", "16x16",
                     "-q"]) == 0
    img = np.asarray(_exr(out), dtype=np.float64)
    scene = scenes.load_scene(SCENE, "llvm_ad_rgb", (16, 16), quiet=True)
    reference = np.array(mi.render(scene, spp=1024, seed=7), dtype=np.float64)
    single = [np.array(mi.render(scene, spp=40, seed=s), dtype=np.float64) for s in (8, 9)]
    assert abs(img.mean() / reference.mean() - 1) < 0.05
    error = np.mean((img - reference) ** 2)
    expected = np.mean([np.mean((x - reference) ** 2) for x in single])
    assert 0.6 < error / expected < 1.6


def test_resolution_and_spp_override_a_scene_without_parameters(tmp_path):
    # No $resx, a crop window and a stratified sampler: the film and sampler
    # are set through Mitsuba's parser, not through scene parameters.
    body = FIXED.replace('<integer name="height" value="8"/>',
                         '<integer name="height" value="8"/><integer name="crop_width" '
                         'value="4"/><integer name="crop_height" value="4"/>')
    scene = _scene(tmp_path, body=body)
    scene_obj = scenes.load_scene(str(scene), "llvm_ad_rgb", (20, 12), quiet=True, spp=5)
    film = scene_obj.sensors()[0].film()
    assert tuple(film.size()) == (20, 12) and tuple(film.crop_size()) == (20, 12)
    assert scene_obj.sensors()[0].sampler().sample_count() == 5
    assert cli.main(["render", str(scene), "--resolution", "20x12", "--spp", "1", "-q"]) == 0
    assert _exr(tmp_path / "s.exr").shape[:2] == (12, 20)


def test_resolution_adds_a_film_to_a_sensor_without_one(tmp_path):
    body = FIXED.replace('<film type="hdrfilm"><integer name="width" value="8"/>'
                         '<integer name="height" value="8"/></film>', "")
    scene = _scene(tmp_path, body=body)
    scene_obj = scenes.load_scene(str(scene), "llvm_ad_rgb", (6, 4), quiet=True, spp=3)
    assert tuple(scene_obj.sensors()[0].film().size()) == (6, 4)
    assert scene_obj.sensors()[0].sampler().sample_count() == 3


def test_define_passes_scene_parameters(tmp_path, capsys):
    scene = _scene(tmp_path, node='<texture type="sdf_sphere"><float name="radius" '
                                  'value="$r"/></texture>')
    assert cli.main(["render", str(scene), "-D", "r=0.5", "-Dr2=1", "--spp", "1", "-q"]) == 2
    assert "-D r2: not a parameter of this scene" in _error_line(capsys)
    assert cli.main(["render", str(scene), "--spp", "1", "-q"]) == 2  # $r has no default
    assert "s.xml" in _error_line(capsys)
    assert cli.main(["render", str(scene), "-D", "r=0.5", "--spp", "1", "-q"]) == 0
    assert _files(tmp_path) == ["s.exr", "s.png", "s.xml"]
    assert cli.main(["render", str(scene), "-D", "r=abc", "--spp", "1", "-q"]) == 2
    assert "(from -D r=abc)" in _error_line(capsys)
    with pytest.raises(SystemExit):
        cli.main(["render", str(scene), "-D", "novalue"])


def test_default_output_is_beside_the_scene(tmp_path, capsys):
    scene = _scene(tmp_path, "part.xml")
    assert cli.main(["render", str(scene), "--spp", "1", "-q"]) == 0
    assert cli.main(["aov", str(scene), "-q"]) == 0
    assert _files(tmp_path) == ["part.exr", "part.png", "part.xml", "part_iterations.png"]
    assert f"wrote {tmp_path / 'part.exr'} and {tmp_path / 'part.png'}" in capsys.readouterr().out


def test_output_folder_is_created(tmp_path):
    scene = _scene(tmp_path)
    out = tmp_path / "a" / "b" / "img.exr"
    assert cli.main(["render", str(scene), "-o", str(out), "--spp", "1", "-q"]) == 0
    assert _files(out.parent) == ["img.exr", "img.png"]
    assert cli.main(["render", str(scene), "-o", str(tmp_path / "c") + "/", "--spp", "1",
                     "-q"]) == 0
    assert _files(tmp_path / "c") == ["s.exr", "s.png"]


def test_several_scenes_in_one_call(tmp_path, capsys):
    a, b = _scene(tmp_path, "a.xml"), _scene(tmp_path, "b.xml")
    out = tmp_path / "out"
    assert cli.main(["render", str(a), str(b), "-o", str(out), "--spp", "1", "-q"]) == 0
    assert _files(out) == ["a.exr", "a.png", "b.exr", "b.png"]
    capsys.readouterr()
    assert cli.main(["render", str(a), str(b), "-o", str(tmp_path / "x.exr")]) == 2
    assert "with several scenes, -o must name a folder" in _error_line(capsys)
    (tmp_path / "sub").mkdir()
    c = _scene(tmp_path / "sub", "a.xml")
    assert cli.main(["render", str(a), str(c), "-o", str(out)]) == 2
    assert "would both write" in _error_line(capsys)
    assert _files(out) == ["a.exr", "a.png", "b.exr", "b.png"]  # nothing rendered again


def test_one_bad_scene_does_not_stop_the_others(tmp_path, capsys):
    bad = _scene(tmp_path, "bad.xml", node='<texture type="sdf_spher"/>')
    good = _scene(tmp_path, "good.xml")
    assert cli.main(["render", str(bad), str(good), "--spp", "1", "-q"]) == 2
    assert "did you mean sdf_sphere?" in _error_line(capsys)
    assert _files(tmp_path) == ["bad.xml", "good.exr", "good.png", "good.xml"]


def test_explain_is_a_dry_run(tmp_path, capsys):
    scene = _scene(tmp_path)
    assert cli.main(["render", str(scene), "--explain"]) == 0
    out = capsys.readouterr().out
    assert "variant: llvm_ad_rgb" in out and "sdf 'ball':" in out
    assert "emitter sampling (next-event estimation, MIS): simulated" in out
    assert "Embree ray queries: left out" in out
    assert _files(tmp_path) == ["s.xml"]


def test_failed_render_leaves_no_file(tmp_path, monkeypatch, capsys):
    def explode(*args, **kwargs):
        raise RuntimeError("kernel\nfailed")
    monkeypatch.setattr(mi, "render", explode)
    assert cli.main(["render", SCENE, "-o", str(tmp_path / "img.exr"), "--spp", "1",
                     "-q"]) == 1
    assert _error_line(capsys).endswith(": kernel failed (--debug shows the traceback)")
    assert _files(tmp_path) == []


def test_failure_while_writing_leaves_no_partial_file(tmp_path, capsys):
    # A folder where the PNG goes: the EXR is in place when the PNG cannot
    # be; neither may be left behind. (Ctrl-C there: the next test.)
    (tmp_path / "img.png").mkdir()
    rc = cli.main(["render", SCENE, "-o", str(tmp_path / "img.exr"), "--spp", "1",
                   "--resolution", "8x8", "-q"])
    assert rc == 1 and "Is a directory" in _error_line(capsys)
    assert _files(tmp_path) == ["img.png"] and not os.listdir(tmp_path / "img.png")


def test_interrupt_wrapped_by_drjit_is_still_an_interrupt(tmp_path, monkeypatch, capsys):
    # Dr.Jit turns a KeyboardInterrupt raised inside drjit.custom into a
    # RuntimeError; the CLI knows from its SIGINT handler that the user pressed Ctrl-C.
    def interrupted(*args, **kwargs):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the handler runs between bytecodes
                pass
        except KeyboardInterrupt:
            raise RuntimeError("drjit.custom(): error while evaluating the operation")
        raise AssertionError("SIGINT did not arrive")
    monkeypatch.setattr(mi, "render", interrupted)
    # (What the CLI must restore: Python's default, or SIG_IGN where the
    # suite runs as a background job of a shell without job control.)
    before = signal.getsignal(signal.SIGINT)
    assert cli.main(["render", SCENE, "-o", str(tmp_path / "img.exr"), "-q"]) == 130
    assert capsys.readouterr().err == "mi-sdf: interrupted\n"
    assert _files(tmp_path) == []
    assert signal.getsignal(signal.SIGINT) is before  # restored


def test_interrupted_renames_leave_neither_file(tmp_path, monkeypatch):
    # Ctrl-C between the two renames: the EXR already in place is removed too.
    from mi_sdf.apps import output
    real, calls = os.replace, []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise KeyboardInterrupt
        real(src, dst)
    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        output.write_render(np.ones((4, 4, 3), np.float32), str(tmp_path / "a.exr"),
                            str(tmp_path / "a.png"))
    assert len(calls) == 2 and _files(tmp_path) == []


def test_mitsuba_logs_only_errors_while_rendering(tmp_path, monkeypatch):
    # Mitsuba's own Ctrl-C handler would log "winding down" on stdout.
    real, levels = mi.render, []

    def render(*args, **kwargs):
        levels.append(mi.logger().log_level())
        return real(*args, **kwargs)
    monkeypatch.setattr(mi, "render", render)
    before = mi.logger().log_level()
    assert cli.main(["render", SCENE, "-o", str(tmp_path / "x.exr"), "--spp", "1",
                     "--resolution", "4x4", "-q"]) == 0
    assert levels == [mi.LogLevel.Error] and mi.logger().log_level() == before


@pytest.mark.parametrize("args,message", [
    (["render", "missing.xml", "-o", "x.exr"], "missing.xml: scene file not found"),
    (["render", SCENE, "-o", "x.png"], "must name an .exr"),
    (["render", SCENE, "-o", "x.exr", "--variant", "nope"], "unknown variant"),
    (["render", SCENE, "--variant", "scalar_rgb"], "needs a JIT variant"),
])
def test_clear_errors(tmp_path, monkeypatch, capsys, args, message):
    monkeypatch.chdir(tmp_path)
    assert cli.main(args) == 2
    assert message in _error_line(capsys)
    assert _files(tmp_path) == []


@pytest.mark.parametrize("node,extra,expected", [
    # An unknown node type, also with --resolution (which once masked it).
    ('<texture type="sdf_spher"/>', ["--resolution", "16x16"],
     ["s.xml (line 7", "in shape 'ball'", "unknown node type 'sdf_spher'",
      "did you mean sdf_sphere?", "valid SDF node types: sdf_bend, sdf_box"]),
    ('<texture type="sphere"/>', [], ["did you mean sdf_sphere?"]),
    # A bad value: the plugin's message names node and parameter.
    ('<texture type="sdf_union"><texture type="sdf_sphere" id="s1"><float name="radius" '
     'value="-1"/></texture><texture type="sdf_box"/></texture>', [],
     ["s.xml (line 7", "sdf_sphere 's1'", "parameter 'radius' must be > 0"]),
    ('<texture type="sdf_sphere"><float name="radius" value="-1"/></texture>', [],
     ["in shape 'ball'", "sdf_sphere (unnamed)", "'radius'"]),
    ('<texture type="sdf_sphere"/><float name="epz" value="1"/>', [],
     ["sdf shape 'ball': unknown parameter 'epz'"]),
    ('<texture type="sdf_sphere"/><bsdf type="difuse"/>', [],
     ["unknown bsdf plugin 'difuse' (did you mean diffuse?)", "in shape 'ball'"]),
    ('<texture type="sdf_sphere"/><bsdf type="diffuse" id="paint"><float name="albedo" '
     'value="1"/></bsdf>', [], ["bsdf 'paint'", 'unreferenced property', '"albedo"']),
])
def test_scene_errors_are_one_line_naming_file_node_and_parameter(
        tmp_path, capsys, node, extra, expected):
    scene = _scene(tmp_path, node=node)
    assert cli.main(["render", str(scene), "-q"] + extra) == 2
    line = _error_line(capsys)
    for text in expected:
        assert text in line, line
    for internal in ("parser.cpp", "plugins/", "File \"", "[PluginManager]"):
        assert internal not in line, line
    assert _files(tmp_path) == ["s.xml"]


def test_debug_shows_the_traceback(tmp_path, capsys):
    scene = _scene(tmp_path, node='<texture type="sdf_spher"/>')
    assert cli.main(["render", str(scene), "--debug"]) == 2
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err
    assert err.strip().splitlines()[-1].startswith("mi-sdf: error: ")


def test_sdf_scene_with_mitsubas_path_renders_its_proxy_mesh_with_a_warning(tmp_path, capsys):
    """Mitsuba's path sees the sphere's proxy mesh: the render shows it (the
    centre is the sphere's diffuse shade, not the sky behind it), and the
    warning on stderr says it is approximate and names sdf_path."""
    scene = tmp_path / "mitsuba_path.xml"
    scene.write_text('<scene version="3.0.0"><integrator type="path"/>'
                     '<emitter type="constant"/>'
                     '<sensor type="perspective"><float name="fov" value="30"/>'
                     '<transform name="to_world"><lookat origin="0,0,5" target="0,0,0" '
                     'up="0,1,0"/></transform>'
                     '<film type="hdrfilm"><integer name="width" value="16"/>'
                     '<integer name="height" value="16"/></film></sensor>'
                     '<shape type="sdf" id="ball"><texture type="sdf_sphere"/>'
                     '<bsdf type="diffuse"><rgb name="reflectance" value="0.2"/></bsdf>'
                     '</shape></scene>')
    out = tmp_path / "x.exr"
    assert cli.main(["render", str(scene), "-o", str(out), "--spp", "4", "-q"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "'ball'" in err and "proxy mesh" in err and "sdf_path" in err
    image = np.asarray(_exr(out), dtype=np.float64)
    # (Under a constant sky of 1 a diffuse ball of albedo 0.2 has radiance
    # at most 0.2, its silhouette aside; the sky behind it is 1.)
    assert image[8, 8].mean() < 0.3 and image[0, 0].mean() > 0.9


def test_sdf_scene_with_mitsubas_path_and_no_proxy_mesh_is_refused(tmp_path, capsys):
    scene = tmp_path / "wrong.xml"
    scene.write_text('<scene version="3.0.0"><integrator type="path"/>'
                     '<shape type="sdf" id="ball"><texture type="sdf_sphere"/>'
                     '<integer name="proxy_resolution" value="0"/></shape></scene>')
    assert cli.main(["render", str(scene), "-o", str(tmp_path / "x.exr")]) == 2
    err = _error_line(capsys)
    assert "wrong.xml" in err and "'ball'" in err and "proxy_resolution 0" in err
    assert "sdf_path" in err and "cannot see them" in err
    assert _files(tmp_path) == ["wrong.xml"]


class _OwnIntegrator(mi.SamplingIntegrator):
    """A user's integrator, which may trace through ``mi_sdf.ray_intersect``."""

    def sample(self, scene, sampler, ray, medium=None, active=True):
        return mi.Spectrum(0), active, []


def test_only_mitsubas_own_integrators_are_warned_of(capsys):
    """A user's integrator (here: on mi_sdf's exact queries, like
    examples/ambient_occlusion.py) is neither warned of nor refused at
    proxy_resolution 0; Mitsuba's Python prb is refused."""
    scene = mi.load_dict({"type": "scene", "ball": {
        "type": "sdf", "root": {"type": "sdf_sphere"}, "proxy_resolution": 0}})
    assert scenes.check_integrator(scene, _OwnIntegrator(mi.Properties())) is False
    assert capsys.readouterr().err == ""
    with pytest.raises(errors.CLIError, match=r"proxy_resolution 0, so the scene's "
                                              r"integrator \(PRBIntegrator\)"):
        scenes.check_integrator(scene, mi.load_dict({"type": "prb"}))


def test_aov_writes_an_iteration_heatmap(tmp_path):
    out = tmp_path / "heat.png"
    assert cli.main(["aov", SCENE, "-o", str(out), "--resolution", "32x24", "-q"]) == 0
    img = np.array(mi.Bitmap(str(out)))
    assert img.shape[0] > 24 and img.shape[1] > 32  # the picture plus its colour bar


SPECTRAL_SCENE = '''<scene version="3.0.0">
  <integrator type="sdf_path"/>
  <sensor type="perspective"><film type="hdrfilm"><integer name="width" value="8"/>
    <integer name="height" value="8"/></film></sensor>
  <shape type="sdf"><texture type="sdf_sphere"/>
    <bsdf type="diffuse"><spectrum name="reflectance" value="400:0.1, 700:0.9"/></bsdf></shape>
  <emitter type="constant"/>
</scene>'''


@pytest.mark.parametrize("body,variant", [
    (SPECTRAL_SCENE, "llvm_ad_spectral"),
    (SPECTRAL_SCENE.replace('<spectrum name="reflectance" value="400:0.1, 700:0.9"/>',
                            '<rgb name="reflectance" value="0.5, 0.2, 0.1"/>'), "llvm_ad_rgb"),
    (SPECTRAL_SCENE.replace('<bsdf type="diffuse">', '<bsdf type="pplastic">').replace(
        '<spectrum name="reflectance" value="400:0.1, 700:0.9"/>', ''),
     "llvm_ad_spectral_polarized"),
])
def test_variant_auto_picks_the_cheapest_faithful_variant(tmp_path, body, variant):
    from mi_sdf.apps.variant import choose_variant
    scene = tmp_path / "s.xml"
    scene.write_text(body)
    chosen, reason = choose_variant(str(scene))
    assert chosen == variant and reason


def test_malformed_xml_is_a_clear_error(tmp_path, capsys):
    scene = tmp_path / "bad.xml"
    scene.write_text("<scene version='3.0.0'><shape type='sdf'>")
    assert cli.main(["render", str(scene), "-o", str(tmp_path / "x.exr")]) == 2
    assert "malformed scene file" in _error_line(capsys)
    assert cli.main(["render", str(scene), "--variant", "llvm_ad_rgb"]) == 2
    assert "bad.xml" in _error_line(capsys)


def test_method_overrides_every_shapes_strategy(tmp_path, capsys):
    heat = {}
    for method in ("hart", None):
        out = tmp_path / f"{method}.png"
        extra = ["--method", method] if method else []
        assert cli.main(["aov", SCENE, "-o", str(out), "--resolution", "32x24", "-q"] + extra) == 0
        heat[method] = capsys.readouterr().out
    # The report line: "wrote ... (mean M, max X evaluations per ray)".
    mean = {k: float(v.split("(mean ")[1].split(",")[0]) for k, v in heat.items()}
    assert mean[None] < 0.5 * mean["hart"]  # auto picks ray-CSG for the CSG part
    assert cli.main(["render", SCENE, "--explain", "--method", "local"]) == 0
    assert "local tracing (set on the command line)" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["render", SCENE, "-o", str(tmp_path / "y.exr"), "--method", "magic"])


def _help(capsys, *command):
    """What ``mi-sdf [COMMAND] --help`` prints (and exits 0)."""
    with pytest.raises(SystemExit) as e:
        cli.main([*command, "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


def _arguments(text):
    """(name, has a description) of each argument a --help text lists under
    "positional arguments:" and "options:": its entry is indented by 2 (a
    command's sub-command by 4), its description follows on the line after
    two spaces or below it, indented further."""
    found, section = [], None
    lines = text.splitlines() + [""]
    for line, below in zip(lines, lines[1:]):
        if not line.strip() or not line.startswith(" "):
            section = line.strip() if line.strip() in ("positional arguments:", "options:") else None
            continue
        indent = len(line) - len(line.lstrip())
        if section and indent in (2, 4):
            entry = line.strip()
            described = re.search(r"\S {2,}\S", entry) is not None or \
                len(below) - len(below.lstrip()) > indent + 2
            found.append((re.split(r" {2,}", entry)[0], described))
    return found


def test_help_describes_every_option_without_markup(capsys):
    top = _help(capsys)
    commands = [name for name, _ in _arguments(top) if re.fullmatch("[a-z]+", name)]
    assert commands == ["render", "aov", "sweep", "mesh", "bake"]
    for command, text in [(None, top)] + [(c, _help(capsys, c)) for c in commands]:
        arguments = _arguments(text)
        assert len(arguments) > 2 and all(d for _, d in arguments), (command, arguments)
        assert "`" not in text, command
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    import mi_sdf
    assert out.startswith(f"mi-sdf {mi_sdf.__version__} (mitsuba 3.9.1, drjit 1.5.0)")


def test_a_ctrl_c_whose_exception_was_lost_still_stops_the_render(tmp_path, monkeypatch, capsys):
    """Mitsuba's own SIGINT handler cancels a render and passes the signal
    on; the KeyboardInterrupt our handler then raises can be lost inside the
    render, which then went on for every remaining pass. The flag stops it
    after the pass."""
    passes = []
    real_render = mi.render

    def render_and_lose_the_interrupt(*args, **kwargs):
        passes.append(1)
        errors.Interrupt.active.hit = True  # the handler ran; its exception was lost
        return real_render(*args, **kwargs)

    monkeypatch.setattr(mi, "render", render_and_lose_the_interrupt)
    out = tmp_path / "x.exr"
    status = cli.main(["render", os.path.join(SCENES, "default.xml"), "-o", str(out), "--spp", "64",
                       "--resolution", "16x12", "--quiet"])
    assert status == 130 and len(passes) == 1
    assert capsys.readouterr().err.strip().splitlines() == ["mi-sdf: interrupted"]
    assert list(tmp_path.iterdir()) == []


def test_a_pass_holds_what_one_mitsuba_render_can(tmp_path):
    """Mitsuba refuses a render call of more than 2^32 samples: a film of
    more than 2^32 / PASS_SPP pixels renders fewer spp per pass (the film is
    only loaded here, never rendered)."""
    scene = _scene(tmp_path)
    for size, per_pass in [((64, 48), errors.PASS_SPP), ((16384, 16384), 16),
                           ((20000, 16000), 13), ((65536, 65536), 1)]:
        loaded = scenes.load_scene(str(scene), "llvm_ad_rgb", size, quiet=True)
        assert scenes.pass_spp(loaded) == per_pass, size
    # 13 spp per pass: the most spp would take more passes than a seed has (refused at once).
    loaded = scenes.load_scene(str(scene), "llvm_ad_rgb", (20000, 16000), quiet=True)
    with pytest.raises(errors.CLIError, match=r"1048576 spp at 13 spp per pass is 80660 passes, "
                                           r"more than a seed's 65536"):
        scenes.render_passes(loaded, errors.MAX_SPP, 0, progress=False)
    loaded = scenes.load_scene(str(scene), "llvm_ad_rgb", (65536, 65537), quiet=True)
    with pytest.raises(errors.CLIError, match=r"the film is 65536x65537 pixels"):
        scenes.pass_spp(loaded)


@pytest.mark.parametrize("command, option, message", [
    ("render", ["--seed", "-1"], "argument --seed: expected an integer from 0 to 65535, got -1"),
    # (Pass k of seed S is Mitsuba's 32-bit seed S * 65536 + k.)
    ("aov", ["--seed", "65536"], "argument --seed: expected an integer from 0 to 65535, "
                                 "got 65536"),
    ("render", ["--spp", "0"], "argument --spp: expected an integer from 1 to 1048576, got 0"),
    ("render", ["--spp", "2.5"], "argument --spp: expected an integer from 1 to 1048576, "
                                 "got '2.5'"),
    ("aov", ["--spp", "nan"], "expected an integer from 1 to 1048576, got 'nan'"),
    ("render", ["--resolution", "0x8"], "argument --resolution: --resolution must be positive"),
    ("sweep", ["--seed", "-3"], "argument --seed: expected an integer from 0 to 65535, got -3"),
    ("sweep", ["--spp", "inf"], "argument --spp: expected an integer from 1 to 1048576, "
                                "got 'inf'"),
    ("mesh", ["--resolution", "2"], "argument --resolution: --resolution must be between 4 and "
                                    "4096 cells, got 2"),
    ("bake", ["--resolution", "1e3"], "argument --resolution: expected an integer number of "
                                      "cells, got '1e3'"),
    # More pixels than one Mitsuba render holds at 1 spp (2^32 samples): refused at once.
    ("render", ["--resolution", "70000x70000"], "the film is 70000x70000 pixels, more samples "
                                                "at 1 spp (4900000000) than one Mitsuba render "
                                                "holds (2^32); give a smaller --resolution"),
    ("sweep", ["--resolution", "70000x70000"], "the film is 70000x70000 pixels"),
])
def test_bad_numeric_options_are_refused_in_one_line(tmp_path, capsys, command, option,
                                                     message):
    scene = _scene(tmp_path)  # (its sdf shape is 'ball')
    out = {"render": ["-o", str(tmp_path / "out.exr")], "aov": ["-o", str(tmp_path / "h.png")],
           "sweep": ["-o", str(tmp_path / "frames"), "--set", "ball.root.radius=0.4:0.6:2"],
           "mesh": ["-o", str(tmp_path / "meshes")], "bake": ["-o", str(tmp_path / "b.xml")]}
    try:
        status = cli.main([command, str(scene), *out[command], *option])
    except SystemExit as e:  # (argparse's errors)
        status = e.code
    stderr = capsys.readouterr().err
    assert status == 2, stderr
    assert "Traceback" not in stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith(("mi-sdf: error: ", f"mi-sdf {command}: error: ")), stderr
    assert message in last, stderr
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["s.xml"]
