"""The mi-sdf command: outputs, atomic writes, clear errors."""

import os

import mitsuba as mi
import numpy as np
import OpenEXR
import pytest

from conftest import SCENES
from mi_sdf import cli

SCENE = os.path.join(SCENES, "default.xml")


def _files(folder):
    return sorted(os.listdir(folder))


def test_render_writes_exr_and_png(tmp_path, capsys):
    out = tmp_path / "img.exr"
    rc = cli.main(["render", SCENE, "-o", str(out), "--spp", "2", "--resolution", "24x16"])
    assert rc == 0
    assert _files(tmp_path) == ["img.exr", "img.png"]
    with OpenEXR.File(str(out)) as f:  # readable by the OpenEXR library itself
        rgb = f.channels()["RGB"].pixels
    assert rgb.shape[:2] == (16, 24) and np.all(np.isfinite(rgb)) and rgb.mean() > 0.01
    png = np.array(mi.Bitmap(str(tmp_path / "img.png")))
    assert png.shape == (16, 24, 3) and png.dtype == np.uint8
    assert "rendering: pass 1/1" in capsys.readouterr().err


def test_more_spp_than_one_pass_averages_passes(tmp_path):
    out = tmp_path / "img.exr"
    assert cli.main(["render", SCENE, "-o", str(out), "--spp", "40", "--resolution", "8x8",
                     "-q"]) == 0
    with OpenEXR.File(str(out)) as f:
        assert np.all(np.isfinite(f.channels()["RGB"].pixels))


def test_failed_render_leaves_no_file(tmp_path, monkeypatch):
    def explode(*args, **kwargs):
        raise RuntimeError("interrupted")
    monkeypatch.setattr(mi, "render", explode)
    with pytest.raises(RuntimeError):
        cli.main(["render", SCENE, "-o", str(tmp_path / "img.exr"), "--spp", "1", "-q"])
    assert _files(tmp_path) == []


def test_failure_while_writing_leaves_no_partial_file(tmp_path, monkeypatch):
    from mi_sdf import output
    real = output.write_png

    def broken_png(image, path):
        real(image, path)
        raise OSError("disk full")
    monkeypatch.setattr(output, "write_png", broken_png)
    with pytest.raises(OSError):
        cli.main(["render", SCENE, "-o", str(tmp_path / "img.exr"), "--spp", "1",
                  "--resolution", "8x8", "-q"])
    assert not any(name.startswith(".partial") for name in _files(tmp_path))


@pytest.mark.parametrize("args,message", [
    (["render", "missing.xml", "-o", "x.exr"], "scene file not found"),
    (["render", SCENE, "-o", "x.png"], "must name an .exr"),
    (["render", SCENE, "-o", "x.exr", "--variant", "nope"], "unknown variant"),
])
def test_clear_errors(tmp_path, capsys, args, message):
    os.chdir(tmp_path)
    assert cli.main(args) == 2
    assert message in capsys.readouterr().err
    assert _files(tmp_path) == []


def test_sdf_scene_with_mitsubas_path_integrator_is_refused(tmp_path, capsys):
    scene = tmp_path / "wrong.xml"
    scene.write_text('<scene version="3.0.0"><integrator type="path"/>'
                     '<shape type="sdf"><texture type="sdf_sphere"/></shape></scene>')
    assert cli.main(["render", str(scene), "-o", str(tmp_path / "x.exr")]) == 2
    err = capsys.readouterr().err
    assert "sdf_path" in err and "cannot see them" in err
    assert _files(tmp_path) == ["wrong.xml"]


def test_resolution_needs_a_scene_that_declares_it(tmp_path, capsys):
    scene = tmp_path / "fixed.xml"
    scene.write_text('<scene version="3.0.0"><integrator type="sdf_path"/>'
                     '<sensor type="perspective"><film type="hdrfilm"><integer name="width" '
                     'value="8"/><integer name="height" value="8"/></film></sensor>'
                     '<shape type="sdf"><texture type="sdf_sphere"/></shape></scene>')
    assert cli.main(["render", str(scene), "-o", str(tmp_path / "x.exr"),
                     "--resolution", "16x16"]) == 2
    assert "resx" in capsys.readouterr().err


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
    from mi_sdf.variant import choose_variant
    scene = tmp_path / "s.xml"
    scene.write_text(body)
    chosen, reason = choose_variant(str(scene))
    assert chosen == variant and reason


def test_auto_variant_renders_spectral_scenes_and_explains(tmp_path):
    # A separate process: the spectral variant is set there, not in this one.
    import subprocess
    import sys
    scene = tmp_path / "s.xml"
    scene.write_text(SPECTRAL_SCENE)
    run = subprocess.run([sys.executable, "-m", "mi_sdf.cli", "render", str(scene), "-o",
                          str(tmp_path / "s.exr"), "--spp", "2", "--explain"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "variant: llvm_ad_spectral (wavelength-sampled spectral data" in run.stdout
    assert "emitter sampling (next-event estimation, MIS): simulated" in run.stdout
    assert "Embree ray queries: left out" in run.stdout
    with OpenEXR.File(str(tmp_path / "s.exr")) as f:
        assert np.all(np.isfinite(f.channels()["RGB"].pixels))


def test_malformed_xml_is_a_clear_error(tmp_path, capsys):
    scene = tmp_path / "bad.xml"
    scene.write_text("<scene version='3.0.0'><shape type='sdf'>")
    assert cli.main(["render", str(scene), "-o", str(tmp_path / "x.exr")]) == 2
    assert "malformed scene file" in capsys.readouterr().err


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
    assert cli.main(["render", SCENE, "-o", str(tmp_path / "x.exr"), "--spp", "1",
                     "--resolution", "8x8", "-q", "--explain", "--method", "local"]) == 0
    assert "local tracing (set on the command line)" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["render", SCENE, "-o", str(tmp_path / "y.exr"), "--method", "magic"])
