"""The step's two halves differentiated: the native vjp kernels (`integrate_vjp.cc`,
`native.drift_vjp`, `native.kick_vjp`) against `jax.vjp` of the JAX halves they mirror
(`integrate.jax_drift`, `jax_kick`), on random rows, one process, alternated rounds.

    python benchmarks/step_vjp.py [--disks 400] [--bodies 200] [--rounds 7]

Each is timed in a scan of 200 calls whose carry is the cotangent, every result summed into
it (so that XLA can drop none of them); us per call, min over rounds, compilation excluded.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

import jaxgran as jg
jg.setup()  # float64 and the cores
from jaxgran import native

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_native_step import _random_halves  # noqa: E402  (the tests' random rows)

CALLS = 200


def per_call_us(vjp, args, cotangent, rounds: int) -> float:
    def loop(cotangent):
        def body(c, _):
            total = sum(jnp.sum(out) for out in vjp(args, c))
            return tuple(ci + 1e-30 * total for ci in c), None
        return jax.lax.scan(body, cotangent, None, length=CALLS)[0]

    program = jax.jit(loop).lower(cotangent).compile()
    jax.block_until_ready(program(cotangent))
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        jax.block_until_ready(program(cotangent))
        times.append(time.perf_counter() - t0)
    return min(times) / CALLS * 1e6


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--disks", type=int, default=400)
    ap.add_argument("--bodies", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=7)
    a = ap.parse_args()
    if not native.available():
        raise SystemExit("the native kernels are not in use here: nothing to compare")
    print(f"{a.disks} disks, {a.bodies} dumbbells, 3 wall rows; jax {jax.__version__}\n")
    print("| half | native vjp (us) | JAX halves' vjp (us) | JAX / native |\n|---|---|---|---|")
    for half, vjp, args, cotangent in _random_halves(a.disks, a.bodies, 2e-6):
        def jax_vjp(args, cotangent, half=half):
            return jax.vjp(half, *args)[1](cotangent)
        mine = per_call_us(vjp, args, cotangent, a.rounds)
        theirs = per_call_us(jax_vjp, args, cotangent, a.rounds)
        print(f"| {half.__name__} | {mine:.1f} | {theirs:.1f} | {theirs / mine:.2f} |")


if __name__ == "__main__":
    main()
