"""Tracing, lowering and compiling time of a gradient window, and its value to the bit
(issue 19: what a `jaxgran sens` or `fit` process spends before its first step).

    JAXGRAN_COMPILATION_CACHE=off python benchmarks/tracing.py

On the gradients notebook's small system (`tests/helpers.py`'s pushed chain: 47 grains, 14
of them dumbbells, a 2 cm intruder at 0.43 m/s): the mean drag over a 400-step window from
step 0 (4 chunks of 5 samples of 20 steps, `gradients.window_mean_drag`) and its derivative in
mu. For each: `jax.make_jaxpr` (tracing), `jit(...).lower` (tracing again, from JAX's caches,
and lowering), `.compile()`, and the value in hex, so that two commits (run from two
worktrees) can be compared bit for
bit. Figures in benchmarks/RESULTS.md ("Tracing the CPU branch alone").
"""

from __future__ import annotations

import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import jaxgran as jg  # noqa: E402

jg.setup()

from helpers import pushed_chain  # noqa: E402
from jaxgran import gradients as G  # noqa: E402


def main():
    # the notebook's system: `tests/helpers.py`'s pushed chain
    system, state, lists, skin = pushed_chain()
    params = jg.ContactParams(mu=0.5)
    base = G.parameter_values(state, system, params, 20.0)

    def mean_drag(mu):
        return G.window_mean_drag({"mu": mu}, state, system, lists, params, base, 2e-6,
                                  n_chunks=4, chunk_samples=5, sample_every=20, skin=skin,
                                  setup=True)[0]

    mu = jnp.asarray(0.5)
    for name, function in (("forward", mean_drag), ("gradient", jax.grad(mean_drag))):
        t = time.perf_counter()
        jax.make_jaxpr(function)(mu)
        traced = time.perf_counter() - t
        t = time.perf_counter()
        lowered = jax.jit(function).lower(mu)
        lowering = time.perf_counter() - t
        t = time.perf_counter()
        compiled = lowered.compile()
        compiling = time.perf_counter() - t
        print(f"{name:8s}: trace {traced:.2f} s, trace (cached) + lower {lowering:.2f} s, "
              f"compile {compiling:.2f} s, value {float(compiled(mu)).hex()}")


if __name__ == "__main__":
    main()
