"""Throughput of a batch of B runs against B single runs and against one system B times larger.

    python benchmarks/bench_batch.py [--batches 1,2,4,8] [--steps 2000] [--lx 0.2] [--h 0.1]
        [--phi 0.45]

The system: a random insertion at `phi` (half dumbbells) in an `lx` x `h` channel with a 3 cm
intruder at 0.25 m/s; the batch members differ in mu (0.3 ... 0.5) so that their trajectories
differ. "B times larger" is the same channel `B lx` long. Every timing excludes compilation
(one untimed call of the same shapes first) and counts grain-steps (grains = disks + dumbbells)
per second of wall time. Writes benchmarks/results/batch_<date>.json.
"""

import argparse
import datetime
import json
import os
import platform
import time

import jax
import numpy as np

from jaxgran.batch import simulate_batch, stack
import jaxgran  # noqa: E402
jaxgran.setup()  # float64 and the cores: importing jaxgran does neither
from jaxgran.contact import ContactParams
from jaxgran.packing import random_insertion
from jaxgran.simulation import simulate
from jaxgran.systems import from_atoms

DT = 2e-6


def params(mu):
    return ContactParams(kn=2e9, kt=2.456e9, gamma_n=8e6, gamma_t=8e6, mu=mu)


def system_of(lx, h, phi, seed=0):
    atoms = random_insertion(lx, h, phi, 0.5, intruder_diameter=0.03, seed=seed)
    system, state, _ = from_atoms(atoms, 20.0, "disk", intruder_velocity=0.25)
    return system, state


def timed(fn):
    fn()  # compile (and warm the caches)
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batches", default="1,2,4,8")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--lx", type=float, default=0.2)
    ap.add_argument("--h", type=float, default=0.1)
    ap.add_argument("--phi", type=float, default=0.45)
    a = ap.parse_args()
    system, state = system_of(a.lx, a.h, a.phi)
    n = system.n_grains
    steps = a.steps
    rows = []
    print(f"{n} grains per member, {steps} steps, {jax.devices()[0].platform}, "
          f"{os.cpu_count()} cores")
    print("| B | batch (grain-steps/s) | B single runs | one system B x larger | "
          "batch / singles | batch / larger |")
    print("|---|---|---|---|---|---|")
    for b in (int(x) for x in a.batches.split(",")):
        mus = np.linspace(0.3, 0.5, b) if b > 1 else [0.5]
        members = [params(float(mu)) for mu in mus]

        def batch(members=members, b=b):
            results = simulate_batch(stack([state] * b), stack([system] * b), stack(members),
                                     DT, [steps] * b, sample_every=100)
            jax.block_until_ready(results[-1].state)

        def singles(members=members):
            for p in members:
                out = simulate(state, system, p, DT, steps, sample_every=100)
                jax.block_until_ready(out[0])

        big_system, big_state = system_of(b * a.lx, a.h, a.phi)

        def larger(big_system=big_system, big_state=big_state):
            out = simulate(big_state, big_system, params(0.5), DT, steps, sample_every=100)
            jax.block_until_ready(out[0])

        t_batch, t_singles, t_larger = timed(batch), timed(singles), timed(larger)
        row = dict(B=b, grains=n, larger_grains=big_system.n_grains, steps=steps,
                   batch=b * n * steps / t_batch, singles=b * n * steps / t_singles,
                   larger=big_system.n_grains * steps / t_larger)
        rows.append(row)
        print(f"| {b} | {row['batch']:.3g} | {row['singles']:.3g} | {row['larger']:.3g} "
              f"({big_system.n_grains} grains) | {row['batch'] / row['singles']:.2f} | "
              f"{row['batch'] / row['larger']:.2f} |", flush=True)
    path = os.path.join(os.path.dirname(__file__), "results",
                        f"batch_{datetime.date.today()}.json")
    with open(path, "w") as fh:
        json.dump(dict(machine=platform.processor() or platform.machine(),
                       cores=os.cpu_count(), jax=jax.__version__, rows=rows), fh, indent=2)
    _figure(rows, path.replace(".json", ".png"))


def _figure(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    b = [r["B"] for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for key, label in (("batch", "batch of B (vmap)"), ("singles", "B single runs"),
                       ("larger", "one system B x larger")):
        ax.plot(b, [r[key] for r in rows], "o-", label=label)
    ax.set_xscale("log", base=2)
    ax.set_xlabel("B")
    ax.set_ylabel("grain-steps per second")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
