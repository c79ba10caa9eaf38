"""The examples as a user runs them: where they write."""

import os
import shutil
import subprocess
import sys

import pytest

from conftest import REPO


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
