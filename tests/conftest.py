import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pytest

import sosrl  # noqa: F401  (registers the environments)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
