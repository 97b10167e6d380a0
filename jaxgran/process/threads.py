"""How many CPU cores XLA's CPU runtime uses: the process's CPU affinity, set before JAX makes
its CPU backend.

XLA sizes its thread pool from the cores the process may run on when the backend is created
(the first computation), and there is no other switch for it (jax-ml/jax#1539: "setting the
task affinity map is the correct way to limit JAX's CPU usage"). On small systems the second
core costs more than it gives: on this project's 2-core CPU the dense N = 1 949 step took
146 us on one core and 197 us on two, N = 8 132 about the same either way, and only from
N ~ 30 000 do two cores win (benchmarks/RESULTS.md). Two one-core runs side by side then do
twice the work of one two-core run.

`JAXGRAN_CPU_THREADS=N` in the environment, read when jaxgran is imported (before it imports
jax-md, whose import runs JAX's first computation), restricts the process to its first N
allowed cores: `JAXGRAN_CPU_THREADS=1 jaxgran run config.toml`. There is no command-line flag:
the package is imported, and the backend made, before a flag could be parsed.
"""

from __future__ import annotations

import os

ENVIRONMENT_VARIABLE = "JAXGRAN_CPU_THREADS"


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge._backends)
    except (ImportError, AttributeError):  # a JAX without the private registry: assume not
        return False


def limit_cpu_threads(n: int, source: str = "cpu_threads") -> None:
    """Restrict this process (and so XLA's CPU thread pool) to `n` of its allowed cores.

    **Arguments:** `n`, from 1 to the number of cores the process may use; `source` names the
    setting in error messages.

    Raises `ValueError` for an `n` out of range and `RuntimeError` when JAX's CPU backend
    already exists (its pool is sized; the limit would not apply to it).
    """
    allowed = sorted(os.sched_getaffinity(0))
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= len(allowed):
        raise ValueError(f"{source} must be an integer from 1 to {len(allowed)} (the cores "
                         f"this process may use), got {n!r}")
    if _backend_started():
        if len(allowed) == n:
            return
        raise RuntimeError(f"{source} = {n} comes too late: JAX has already made its CPU "
                           "backend with a thread pool for every core; set it before the "
                           "first computation")
    os.sched_setaffinity(0, set(allowed[:n]))


def from_environment() -> None:
    """Apply `JAXGRAN_CPU_THREADS` if it is set (and not empty)."""
    value = os.environ.get(ENVIRONMENT_VARIABLE, "").strip()
    if not value:
        return
    try:
        n = int(value)
    except ValueError:
        n = value
    limit_cpu_threads(n, ENVIRONMENT_VARIABLE)
