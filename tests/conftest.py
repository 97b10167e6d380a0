import jax
import pytest

import jaxgran
from jaxgran.lammps_data import write_data
from jaxgran.packing import random_insertion

# the process settings a program makes once (float64, JAXGRAN_CPU_THREADS): importing jaxgran
# no longer makes them (issue 17), so the tests do, as the `jaxgran` command does
jaxgran.setup()


@pytest.fixture(scope="session")
def packing_file(tmp_path_factory):
    """A loose packing (phi 0.45, 167 grains) in the small box of the pipeline and scan tests
    (0.2 m x 0.16 m, a 3 cm intruder). Read only."""
    path = tmp_path_factory.mktemp("packing") / "loose.data"
    write_data(path, random_insertion(0.2, 0.08, 0.45, 0.5, intruder_diameter=0.03, seed=3))
    return path


@pytest.fixture(scope="module", autouse=True)
def _free_compiled_programs():
    """Drop JAX's compiled programs after each test module. The whole suite in one process
    otherwise holds every program it ever compiled (5+ GB, and XLA's CPU compiler once
    segfaulted late in the suite, in a module that passes on its own)."""
    yield
    jax.clear_caches()
