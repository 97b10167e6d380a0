"""The native kernels' helper threads: jaxgran's own (pieces.h's `HelperPool`, polling for
`JAXGRAN_SPIN_US` after each call) against XLA's intra-op pool (`JAXGRAN_HELPERS=xla`), in
one process, alternated over rounds so that the host's drift hits both alike (issue 19).

    JAXGRAN_CPU_THREADS=2 python benchmarks/helpers_ab.py [--n 8000] [--steps 1000] [--rounds 6]

Run it with JAXGRAN_CPU_THREADS=1 for the one-thread baseline of the same machine (the
helpers play no part there). On bench_engine.py's dense packing; `simulate` with the bare
observables after a 600-step warm-up; the two modes give bit-identical states (checked here).
Prints particle-steps/s, min and median over the rounds, per mode.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))

import bench_engine as be  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=8000)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=6)
    args = ap.parse_args()

    import jax
    import numpy as np

    import jaxgran
    jaxgran.setup()
    path, atoms, _ = be.load_or_make_dense(args.n)
    system, state, _ = jaxgran.from_atoms(atoms, inertia="sphere", intruder_velocity=be.V)
    params = jaxgran.ContactParams(mu=0.5)
    state, lists, _, _ = jaxgran.simulate(state, system, params, be.DT, 600,
                                          sample_every=be.SAMPLE_EVERY)
    modes = {"own helpers": "own", "XLA's pool": "xla"}
    seconds = {name: [] for name in modes}
    finals = {}
    for _ in range(args.rounds):
        for name, value in modes.items():
            os.environ["JAXGRAN_HELPERS"] = value  # read by the kernels at every call
            t0 = time.perf_counter()
            out, _, _, _ = jaxgran.simulate(state, system, params, be.DT, args.steps,
                                            sample_every=be.SAMPLE_EVERY, lists=lists)
            jax.block_until_ready(out)
            seconds[name].append(time.perf_counter() - t0)
            finals[name] = np.asarray(out.particles.position)
    same = np.array_equal(*finals.values())
    print(f"N = {system.n_mobile} ({os.path.basename(path)}), {jax.local_device_count()} device, "
          f"threads {os.environ.get('JAXGRAN_CPU_THREADS', 'default')}, "
          f"JAXGRAN_SPIN_US {os.environ.get('JAXGRAN_SPIN_US', '200 (default)')}; "
          f"states bit-identical: {same}")
    for name, times in seconds.items():
        pps = [system.n_mobile * args.steps / t for t in times]
        print(f"  {name}: {max(pps):.3g} pps best, {statistics.median(pps):.3g} median")


if __name__ == "__main__":
    main()
