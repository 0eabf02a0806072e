import os
import shutil
import sys
import tempfile

os.environ.setdefault("OMP_NUM_THREADS", "1")
# a cache of the suite's own (syntheses, kernels): the tests see what a fresh machine sees, never the user's cache; one
# folder for the whole session, shared by pytest-xdist's workers (they inherit the controller's environment)
if "SOSRL_CACHE_DIR" not in os.environ:
    _CACHE = tempfile.mkdtemp(prefix="sosrl-test-cache-")
    os.environ["SOSRL_CACHE_DIR"] = _CACHE
    os.environ["SOSRL_TEST_CACHE_OWNER"] = str(os.getpid())

import numpy as np
import pytest
import toy_system  # noqa: F401  (registers the toy system: the contract tests run over it too)

import sosrl  # noqa: F401  (registers the environments)
from sosrl.systems.registry import system_spec

#: the tutorial's outside system (examples/acc.py), registered by its import string like a user's file
EXAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples")
TUTORIAL = "acc:acc"
if EXAMPLES not in sys.path:
    sys.path.append(EXAMPLES)
system_spec(TUTORIAL)


def pytest_unconfigure(config):
    # the process that made the folder removes it at the end
    if os.environ.get("SOSRL_TEST_CACHE_OWNER") == str(os.getpid()):
        shutil.rmtree(os.environ["SOSRL_CACHE_DIR"], ignore_errors=True)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
