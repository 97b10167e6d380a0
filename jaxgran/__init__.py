"""jaxgran: a differentiable 2D discrete-element simulator of disk/dumbbell mixtures with a
dragged intruder, in JAX, in float64.

Start a program with `jaxgran.setup()` (float64, and the CPU cores from
`JAXGRAN_CPU_THREADS`), before it creates arrays; the `jaxgran` command does. Importing jaxgran
changes neither: a state made without it is refused with a one-line error that names the fix
(`process/precision.py`), never run in float32.

The subpackages are the layers, each importing only those before it (`tests/test_layers.py`):

    process   precision and CPU cores (`setup`), the compilation cache (set at import)
    core      state, contact law, dumbbells, intruder, forces, neighbor lists, the step
    engine    time loops: simulate, batches, differentiable windows
    analysis  the paper's observables (stress, profiles, angles, contact types, fields)
    io        LAMMPS data files and dumps, atoms <-> state, running LAMMPS
    packing   insertion, compression, homogeneity check, the packing store
    report    figures
    study     config files and their typed specs, runs, scans and sweeps, sensitivities,
              input checks
    cli       the `jaxgran` command

The modules' old flat names (`jaxgran.simulation`, `jaxgran.sweeps`, ...) still work: they are
the same module objects (`jaxgran/_compat.py`).
"""

# JAX's persistent compilation cache (JAXGRAN_COMPILATION_CACHE), before jax-md compiles. It
# stays a side effect of the import: it changes no result, only how long a second process
# compiles (precision and cores are `setup()`'s, explicit)
from .process import compile_cache as _compile_cache  # noqa: E402

_compile_cache.from_environment()

# jax-md's package __init__ only when something needs more than its neighbor lists
from .process import lazy_jax_md as _lazy_jax_md  # noqa: E402

_lazy_jax_md.install()

# the old flat module names, before anything imports them
from . import _compat  # noqa: E402

_compat.install()

from .process import setup  # noqa: E402
from .process.precision import PrecisionError  # noqa: E402
from .core.contact import ContactParams, hertz_history  # noqa: E402
from .core.state import Bodies, Intruder, Particles, Springs, State, System  # noqa: E402
from .engine.simulation import RunInfo, SimulationError, simulate  # noqa: E402
from .io.lammps_data import AtomData, read_data, write_data  # noqa: E402
from .io.systems import Layout, from_atoms, lattice_atoms, to_atoms  # noqa: E402

__version__ = "0.1.0"


def __getattr__(name):
    """`jaxgran.systems`, `jaxgran.sweeps`, ...: an old flat name as an attribute imports it."""
    if name in _compat.ALIASES:
        import importlib

        return importlib.import_module(f"jaxgran.{name}")
    raise AttributeError(f"module 'jaxgran' has no attribute {name!r}")

__all__ = [
    "AtomData", "Bodies", "ContactParams", "Intruder", "Layout", "Particles", "PrecisionError",
    "RunInfo", "SimulationError", "Springs", "State", "System", "from_atoms", "hertz_history",
    "lattice_atoms", "read_data", "setup", "simulate", "to_atoms", "write_data",
]
