"""Set-up shared by the tests: the Mitsuba variant they run in
(MI_SDF_TEST_VARIANT, default llvm_ad_rgb; mi_sdf is imported first, so that
Dr.Jit finds libLLVM), this folder on sys.path for the helper modules, the
repository's paths, and a seeded random generator."""

import os
import sys

import pytest

import mi_sdf  # noqa: F401  (configures libLLVM before the variant is set)


def pytest_configure(config):
    """The variant, set before any test module is collected; the command
    line's checks say in one line why one cannot be used (no GPU, no libLLVM)."""
    from mi_sdf.apps.errors import CLIError
    from mi_sdf.apps.scenes import set_variant
    try:
        set_variant(os.environ.get("MI_SDF_TEST_VARIANT", "llvm_ad_rgb"))
    except CLIError as e:
        raise pytest.UsageError(f"MI_SDF_TEST_VARIANT: {e}") from None


sys.path.insert(0, os.path.dirname(__file__))

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The suite tests this checkout: an environment whose editable install points
# at another one would test that one's code instead.
for _package in (mi_sdf, mi_sdf.plugins):
    if not os.path.abspath(_package.__file__).startswith(REPO + os.sep):
        raise pytest.UsageError(f"{_package.__name__} is imported from {_package.__file__}, "
                                f"not from this checkout ({REPO}): reinstall it here "
                                f"(pip install -e .)")
SCENES = os.path.join(REPO, "scenes")


@pytest.fixture
def rng():
    import numpy as np
    return np.random.default_rng(12345)
