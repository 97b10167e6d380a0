"""The dtype check: jaxgran computes in float64 and refuses anything else with a one-line
error that names the fix, instead of running in float32 and giving other numbers silently.

JAX computes in float32 unless `jax_enable_x64` is on (`jaxgran.setup()` turns it on, as does
`JAX_ENABLE_X64=1` in the environment). Importing jaxgran no longer switches it (issue 17), so a
script that relied on the import gets this error, not float32 results. Where it is checked:

- `io.systems.from_atoms` (where every run's state is made, from a LAMMPS data file, a packing
  or a lattice): the flag itself, before any array exists;
- `engine.simulation.simulate`, `engine.batch.simulate_batch` and the gradient windows
  (`engine.gradients`): the dtype of the state they are given, which also catches a state made
  by hand or made before `setup()` was called.

Reading a LAMMPS data file needs no check: `read_data` gives NumPy float64 arrays whatever
JAX's mode; the state made from them is checked.
"""

from __future__ import annotations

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


def check_float64(array, where: str) -> None:
    """Refuse an array (a state's positions, say) that is not float64. Works on traced values
    too (their dtype is static).

    **Arguments:** `array`: a JAX or NumPy array; `where`: named in the message.

    **Raises:** `PrecisionError`, one line naming the fix."""
    dtype = np.dtype(array.dtype)
    if dtype != np.float64:
        raise PrecisionError(f"{where} got a {dtype} state; {FIX}")
