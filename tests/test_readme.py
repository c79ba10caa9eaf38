"""The README's Python example runs as written and gives what its comments
say: the union's distance, normal, bounds and exactness at the point it
evaluates, the hit of the ray it traces, the torus's ring around y, and a
rendered image of the union."""

import os
import re

import mitsuba as mi
import numpy as np
import pytest

from conftest import REPO

#: It renders at Mitsuba's default film size, 64 samples per pixel.
pytestmark = pytest.mark.slow


def _near(value, expected):
    return np.allclose(np.array(value, dtype=np.float64).ravel(), np.ravel(expected), atol=1e-5)


def test_readme_python_example_gives_what_its_comments_say(tmp_path, monkeypatch):
    text = open(os.path.join(REPO, "README.md"), encoding="utf-8").read()
    code = re.search(r"## Python\n\n```python\n(.*?)```", text, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    ns = {}
    exec(compile(code, "README.md", "exec"), ns)
    u = ns["u"]
    # p = (0, 0, 2): 1 from the unit sphere (0.8 box: 1.2), outside; negative inside.
    assert _near(ns["dist"], 1.0) and u.eval(mi.Point3f(0, 0, 0))[0] < 0
    assert _near(ns["g"], (0, 0, 1)) and _near(ns["nrm"], (0, 0, 1))
    bounds = u.bbox()
    assert np.all(np.array(bounds.min) <= -1) and np.all(np.array(bounds.max) >= 1)
    assert u.lipschitz == 1.0 and not u.exact  # (a union: exact outside only)
    # The ray from z = -5 meets the sphere at z = -1; "auto" traces the
    # union of two closed forms by ray-CSG.
    r = ns["r"]
    assert bool(r.hit[0]) and abs(r.t[0] - 4.0) < 1e-3 and r.method == "csg"
    # The torus: a ring in the xz-plane around y (its tube's centre line at radius 1).
    c = ns["c"]
    assert _near(c.eval(mi.Point3f([1, 0, -1], [0, 0, 0], [0, 1, 0])), [-0.25] * 3)
    assert c.eval(mi.Point3f(0, 1, 0))[0] > 0
    image = np.array(mi.Bitmap(str(tmp_path / "union.png")))
    assert image.ndim == 3 and image.std() > 5  # the union, not a blank frame
