"""What the rows' order costs: the same packing built with its rows in spatial order and in
the file's id order (`from_atoms(..., row_order=...)`), `simulate` timed on both in one process,
alternated (issue 19).

    python benchmarks/row_order.py PACKING.data [--steps 300] [--rounds 3]
        [--params drag|packing] [--json results/row_order.jsonl]

`--params drag`: the drag run's law (mu 0.5, no background damping, the intruder at 0.25 m/s);
`--params packing`: the packing protocol's relaxation (mu 0, viscous damping 1000/s, the
intruder at rest). Each round runs `--steps` steps of `simulate` on each order (rebuilds
included, bare observables), after a 200-step warm-up and an untimed call of the same length;
prints ms per step, min (median) over rounds, the rebuilds a round made, and particle-steps/s.
Figures in benchmarks/RESULTS.md ("Rows in spatial order").
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [os.path.dirname(HERE), HERE]

import jaxgran  # noqa: E402

jaxgran.setup()

import jax  # noqa: E402
from bench_engine import DT, SAMPLE_EVERY, V  # noqa: E402

from jaxgran.io.lammps_data import read_data  # noqa: E402

PARAMS = {"drag": (jaxgran.ContactParams(mu=0.5), V),
          "packing": (jaxgran.ContactParams(mu=0.0, viscous=1000.0), 0.0)}


def prepared(atoms, order: str, params, velocity: float, steps: int = 200):
    """`(system, state, lists)` of the packing in `order`, after a 200-step warm-up and an
    untimed call of `steps` steps (what the timed calls run: nothing left to compile)."""
    system, state, _ = jaxgran.from_atoms(atoms, inertia="sphere", intruder_velocity=velocity,
                                          row_order=order)
    state, lists, _, _ = jaxgran.simulate(state, system, params, DT, 200,
                                          sample_every=SAMPLE_EVERY)
    state, lists, _, _ = jaxgran.simulate(state, system, params, DT, steps, lists=lists,
                                          sample_every=SAMPLE_EVERY)
    return system, state, lists


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("packing", help="a LAMMPS data file")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--params", choices=sorted(PARAMS), default="drag")
    ap.add_argument("--json", help="append one JSON line of the results to this file")
    args = ap.parse_args(argv)
    if args.steps % SAMPLE_EVERY:
        ap.error(f"--steps must be a multiple of {SAMPLE_EVERY}")
    params, velocity = PARAMS[args.params]
    atoms = read_data(args.packing)
    runs = {order: prepared(atoms, order, params, velocity, args.steps)
            for order in ("file", "spatial")}
    seconds = {order: [] for order in runs}
    rebuilds = {order: [] for order in runs}
    for _ in range(args.rounds):
        for order, (system, state, lists) in runs.items():
            t0 = time.perf_counter()
            state, lists, _, info = jaxgran.simulate(state, system, params, DT, args.steps,
                                                     lists=lists, sample_every=SAMPLE_EVERY)
            jax.block_until_ready(state)
            seconds[order].append(time.perf_counter() - t0)
            rebuilds[order].append(info.rebuilds)
            runs[order] = (system, state, lists)
    n = runs["file"][0].n_mobile
    result = dict(packing=os.path.basename(args.packing), n_mobile=n, params=args.params,
                  steps=args.steps, rounds=args.rounds, threads=len(os.sched_getaffinity(0)),
                  date=datetime.datetime.now().isoformat(timespec="seconds"),
                  loadavg=os.getloadavg(), jax=jax.__version__)
    print(f"{n} mobile rows, {args.params} parameters, {args.steps} steps x {args.rounds} rounds")
    print("| order | ms/step, min (median) | rebuilds a round | particle-steps/s (best) |")
    print("|---|---|---|---|")
    for order in runs:
        per_step = [t / args.steps * 1e3 for t in seconds[order]]
        result[order] = dict(ms_per_step=per_step, rebuilds=rebuilds[order])
        print(f"| {order} | {min(per_step):.2f} ({statistics.median(per_step):.2f}) | "
              f"{statistics.median(rebuilds[order]):g} | {n / min(per_step) * 1e3:.3g} |")
    ratio = min(result["file"]["ms_per_step"]) / min(result["spatial"]["ms_per_step"])
    print(f"spatial order {ratio:.2f}x faster (min against min)")
    if args.json:
        with open(args.json, "a") as f:
            f.write(json.dumps(result) + "\n")


if __name__ == "__main__":
    main()
