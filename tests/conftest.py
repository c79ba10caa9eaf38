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
