"""jaxgran: a differentiable 2D discrete-element simulator of disk/dumbbell mixtures with a
dragged intruder, in JAX (float64 by default)."""

import jax

# Float64 by default (docs/model.md, units): at the paper's time step a grain moves ~5e-7 m per
# step near |x| ~ 3 m, which float32 cannot resolve.
jax.config.update("jax_enable_x64", True)

# JAXGRAN_CPU_THREADS: the cores XLA's CPU runtime may use, before its backend exists
from . import threads as _threads  # noqa: E402

_threads.from_environment()

# JAX's persistent compilation cache (JAXGRAN_COMPILATION_CACHE), before jax-md compiles
from . import compile_cache as _compile_cache  # noqa: E402

_compile_cache.from_environment()

from .contact import ContactParams, hertz_history  # noqa: E402
from .lammps_data import AtomData, read_data, write_data  # noqa: E402
from .simulation import RunInfo, SimulationError, simulate  # noqa: E402
from .state import Bodies, Intruder, Particles, Springs, State, System  # noqa: E402
from .systems import Layout, from_atoms, lattice_atoms, to_atoms  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "AtomData", "Bodies", "ContactParams", "Intruder", "Layout", "Particles", "RunInfo",
    "SimulationError", "Springs", "State", "System", "from_atoms", "hertz_history",
    "lattice_atoms", "read_data", "simulate", "to_atoms", "write_data",
]
