import jax
import pytest

import jaxgran  # noqa: F401  (importing jaxgran enables float64)


@pytest.fixture(scope="module", autouse=True)
def _free_compiled_programs():
    """Drop JAX's compiled programs after each test module. The whole suite in one process
    otherwise holds every program it ever compiled (5+ GB, and XLA's CPU compiler once
    segfaulted late in the suite, in a module that passes on its own)."""
    yield
    jax.clear_caches()
