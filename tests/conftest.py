import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import sosrl  # noqa: E402,F401  (registers the environments)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
