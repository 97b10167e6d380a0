"""The dtype check: jaxgran computes in float64 and refuses anything else with a one-line
error that names the fix, instead of running in float32 and giving other numbers silently.

JAX computes in float32 unless `jax_enable_x64` is on (`jaxgran.setup()` turns it on, as does
`JAX_ENABLE_X64=1` in the environment). Importing jaxgran no longer switches it (issue 17), so a
script that relied on the import gets this error, not float32 results. Where it is checked:

- `io.systems.from_atoms` (where every run's state is made, from a LAMMPS data file, a packing
  or a lattice): the flag itself, before any array exists;
- `engine.simulation.simulate`, `prepare` and `evaluate`, `engine.batch.simulate_batch` and
  the gradient windows (`engine.gradients`): the dtype of the state they are given, which also
  catches a state made by hand or made before `setup()` was called, and the flag (a float64
  NumPy state would still be computed in float32);
- `analysis.coarse_graining.density_fields` and `stress_field`, which take NumPy arrays: the
  flag.

With float64 on but `setup()` never called (`JAX_ENABLE_X64=1` alone), a
`JAXGRAN_CPU_THREADS` or `JAXGRAN_CPU_LIST` in the environment would be ignored without a word
(they used to act at import), and the thread count changes the rounding of the native kernels'
sums: `from_atoms` then warns, in one line, that it has no effect.

Reading a LAMMPS data file needs no check: `read_data` gives NumPy float64 arrays whatever
JAX's mode; the state made from them is checked.
"""

from __future__ import annotations

import os
import warnings

import jax
import numpy as np

FIX = ("jaxgran needs float64 states: call jaxgran.setup() before creating arrays, or set "
       "JAX_ENABLE_X64=1")


class PrecisionError(TypeError):
    """A computation asked of jaxgran in another precision than float64."""


def require_x64(where: str) -> None:
    """Refuse to build arrays while JAX is in float32 mode.

    **Arguments:** `where`: the function that asks, named in the message.

    **Raises:** `PrecisionError`, one line naming the fix."""
    if not jax.config.jax_enable_x64:
        raise PrecisionError(f"{where}: JAX is in float32 mode; {FIX}")
    _warn_unapplied_cores()


def _warn_unapplied_cores() -> None:
    """A one-line warning when the environment asks for cores that nothing applied."""
    from . import is_set_up

    asked = [f"{k}={os.environ[k].strip()}" for k in ("JAXGRAN_CPU_THREADS", "JAXGRAN_CPU_LIST")
             if os.environ.get(k, "").strip()]
    if asked and not is_set_up():
        warnings.warn(f"{', '.join(asked)} has no effect: jaxgran.setup() was not called "
                      "(call it first, before creating arrays)", RuntimeWarning, stacklevel=4)


def check_float64(array, where: str) -> None:
    """Refuse an array (a state's positions, say) that is not float64. Works on traced values
    too (their dtype is static).

    **Arguments:** `array`: a JAX or NumPy array; `where`: named in the message.

    **Raises:** `PrecisionError`, one line naming the fix."""
    dtype = np.dtype(array.dtype)
    if dtype != np.float64:
        raise PrecisionError(f"{where} got a {dtype} state; {FIX}")
    # a float64 NumPy state (read back from a file, say) would still be computed in float32
    # with JAX in float32 mode
    require_x64(where)
