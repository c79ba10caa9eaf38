"""The README's Python example runs as written."""

import os
import re

from conftest import REPO


def test_readme_python_example_runs(tmp_path, monkeypatch):
    text = open(os.path.join(REPO, "README.md"), encoding="utf-8").read()
    code = re.search(r"## Python\n\n```python\n(.*?)```", text, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    namespace = {}
    exec(compile(code, "README.md", "exec"), namespace)
    assert (tmp_path / "union.png").stat().st_size > 1000
    assert bool(namespace["r"].hit[0]) and abs(namespace["r"].t[0] - 4.0) < 1e-3
