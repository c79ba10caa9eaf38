"""Set-up shared by the tests: the Mitsuba variant they run in
(MI_SDF_TEST_VARIANT, default llvm_ad_rgb; mi_sdf is imported first, so that
Dr.Jit finds libLLVM), this folder on sys.path for the helper modules, the
repository's paths, and a seeded random generator."""

import os
import sys

import pytest

import mitsuba as mi
import mi_sdf  # noqa: F401  (configures libLLVM before the variant is set)

mi.set_variant(os.environ.get("MI_SDF_TEST_VARIANT", "llvm_ad_rgb"))

sys.path.insert(0, os.path.dirname(__file__))

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENES = os.path.join(REPO, "scenes")


@pytest.fixture
def rng():
    import numpy as np
    return np.random.default_rng(12345)
