"""Shared test setup.

float64 is deliberately NOT enabled: jaxcover runs in float32 and the tests check it there
(the NumPy reference in ``reference_numpy.py`` supplies the float64 side).

XLA's CPU compile time dominates this suite (tiny programs, compiled once each), so the tests
compile without LLVM's backend optimisation and without the fusion emitters: about 2x faster
compiles, the same operations and float32 semantics. ``JAXCOVER_TEST_OPTIMIZED=1`` runs the
suite with XLA's defaults instead. The flags reach the tests' subprocesses through the
environment (``JAXCOVER_TEST_XLA_FLAGS`` for the ones that build their own ``XLA_FLAGS``).

The README's command runs the suite on two pytest-xdist workers with ``--dist loadfile``: each
module stays on one worker, so the compiled functions a module shares (module-level jits and
fixtures) are compiled once, as in a serial run. Serial ``python -m pytest -q`` also works.

The property tests (hypothesis) draw the same examples in every run (profile ``ci``,
derandomized), so a CI run cannot fail on a draw that no earlier run saw.
``JAXCOVER_HYPOTHESIS=explore`` draws fresh examples in each run to look for new failures; a
failure it finds prints a blob for ``@reproduce_failure``.
"""

import os
import subprocess
import sys

COMPILE_SPEED_FLAGS = "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"


def _compile_speed_flags() -> str:
    """The flags if this XLA accepts them (an unknown flag aborts XLA), else ""."""
    if os.environ.get("JAXCOVER_TEST_OPTIMIZED") == "1":
        return ""
    probe = "import jax.numpy as jnp; jnp.zeros(2).block_until_ready()"
    env = dict(os.environ, XLA_FLAGS=COMPILE_SPEED_FLAGS, JAX_PLATFORMS="cpu")
    r = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, timeout=120)
    return COMPILE_SPEED_FLAGS if r.returncode == 0 else ""


# the CLIs run in-process here: no persistent compilation cache (jaxcover.parallel), so a test
# never depends on what an earlier run compiled
os.environ.setdefault("JAXCOVER_XLA_CACHE", "off")

if "JAXCOVER_TEST_XLA_FLAGS" not in os.environ:  # decided once; pytest may load us twice
    os.environ["JAXCOVER_TEST_XLA_FLAGS"] = _compile_speed_flags()
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " " + os.environ["JAXCOVER_TEST_XLA_FLAGS"]
    ).strip()

import jax  # noqa: E402  (after XLA_FLAGS: the backend reads them when it starts)
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

settings.register_profile("ci", derandomize=True, database=None)
settings.register_profile("explore", database=None, print_blob=True)
settings.load_profile(os.environ.get("JAXCOVER_HYPOTHESIS", "ci"))

sys.path.insert(0, os.path.dirname(__file__))  # so tests can `import reference_numpy`


@pytest.fixture(autouse=True, scope="session")
def _float32_only():
    assert not jax.config.jax_enable_x64, "the tests expect JAX's default float32"
    yield
