"""Shared test setup.

float64 is deliberately NOT enabled: jaxcover runs in float32 and the tests check it there
(the NumPy reference in ``reference_numpy.py`` supplies the float64 side).
"""

import os
import sys

import jax
import pytest

sys.path.insert(0, os.path.dirname(__file__))  # so tests can `import reference_numpy`


@pytest.fixture(autouse=True, scope="session")
def _float32_only():
    assert not jax.config.jax_enable_x64, "the tests expect JAX's default float32"
    yield
