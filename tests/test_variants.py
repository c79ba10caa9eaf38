"""Switching Mitsuba variants after ``import mi_sdf``: the shape, its nodes and
every sdf_* integrator work in the new variant, gradients included, and give
what a process started in that variant gives. Each case runs in a fresh
process (a variant switch cannot be undone inside the test process)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

PROBE = Path(__file__).with_name("variant_probe.py")
INTEGRATORS = ("sdf_path", "sdf_volpath", "sdf_aov", "sdf_prb")


def _probe(*variants):
    done = subprocess.run([sys.executable, str(PROBE), *variants], capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "could not register" not in done.stderr, done.stderr
    return json.loads(done.stdout.rsplit("RESULT", 1)[1])


@pytest.fixture(scope="module")
def fresh():
    return {v: _probe(v) for v in ("llvm_ad_rgb", "llvm_ad_spectral")}


@pytest.mark.parametrize("path", [("llvm_ad_rgb", "llvm_ad_spectral"),
                                  ("llvm_ad_spectral", "llvm_ad_rgb"),
                                  ("llvm_ad_rgb", "llvm_ad_spectral", "llvm_ad_rgb")],
                         ids=lambda p: "->".join(v.split("_")[-1] for v in p))
def test_every_integrator_renders_after_a_variant_switch_as_in_a_fresh_process(fresh, path):
    switched = _probe(*path)
    reference = fresh[path[-1]]
    assert switched["variant"] == path[-1]
    for name in INTEGRATORS:
        assert switched[name] is not None, f"{name} has no integrator after {' -> '.join(path)}"
        assert switched[name] == pytest.approx(reference[name], rel=1e-5), name
    assert reference["sdf_prb_gradient"] != 0
    assert switched["sdf_prb_gradient"] == pytest.approx(reference["sdf_prb_gradient"], rel=1e-4)
