"""jaxgran: a differentiable 2D discrete-element simulator of disk/dumbbell mixtures with a
dragged intruder, in JAX (float64 by default).

The subpackages are the layers, each importing only those before it (`tests/test_layers.py`):

    process   CPU cores and the compilation cache, set at import
    core      state, contact law, dumbbells, intruder, forces, neighbor lists, the step
    engine    time loops: simulate, batches, differentiable windows
    analysis  the paper's observables (stress, profiles, angles, contact types, fields)
    io        LAMMPS data files and dumps, atoms <-> state, running LAMMPS
    packing   insertion, compression, homogeneity check, the packing store
    report    figures
    study     config files, runs, scans and sweeps, sensitivities, input checks
    cli       the `jaxgran` command

The modules' old flat names (`jaxgran.simulation`, `jaxgran.sweeps`, ...) still work: they are
the same module objects (`jaxgran/_compat.py`).
"""

import jax

# Float64 by default (docs/model.md, units): at the paper's time step a grain moves ~5e-7 m per
# step near |x| ~ 3 m, which float32 cannot resolve.
jax.config.update("jax_enable_x64", True)

# JAXGRAN_CPU_THREADS: the cores XLA's CPU runtime may use, before its backend exists
from .process import threads as _threads  # noqa: E402

_threads.from_environment()

# JAX's persistent compilation cache (JAXGRAN_COMPILATION_CACHE), before jax-md compiles
from .process import compile_cache as _compile_cache  # noqa: E402

_compile_cache.from_environment()

# jax-md's package __init__ only when something needs more than its neighbor lists
from .process import lazy_jax_md as _lazy_jax_md  # noqa: E402

_lazy_jax_md.install()

# the old flat module names, before anything imports them
from . import _compat  # noqa: E402

_compat.install()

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
    "AtomData", "Bodies", "ContactParams", "Intruder", "Layout", "Particles", "RunInfo",
    "SimulationError", "Springs", "State", "System", "from_atoms", "hertz_history",
    "lattice_atoms", "read_data", "simulate", "to_atoms", "write_data",
]
