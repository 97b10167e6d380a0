"""Time to make packings: random sequential insertion (phi = 0.43) and the dense protocol
(insertion at packing.insert_phi, compression, relaxation to the kinetic-energy threshold).

    python benchmarks/bench_packing.py [--paper] [--dense] [--sizes 0.4x0.15,0.8x0.3]
                                       [--fraction 0.5] [--phi 0.82] [--mu 0]

Prints a markdown table and writes benchmarks/results/packing_<date>.json. `--paper` adds the
paper's phi = 0.43 system (Lx = 3 m, walls at +-3 m, about 100 000 grains) to the insertion
table; `--dense` times the compression protocol at the given sizes (the paper's phi = 0.82
system at 188 000 grains takes hours on a 2-core CPU: the table gives steps and time per
grain-step so it can be extrapolated).
"""

import argparse
import datetime
import json
import os
import platform
import time

import numpy as np

from jaxgran import config as cfg
import jaxgran  # noqa: E402
jaxgran.setup()  # float64 and the cores: importing jaxgran does neither
from jaxgran import homogeneity
from jaxgran.packing import generate, grain_area_fraction, overlaps, random_insertion


def grains_of(atoms):
    t = atoms.types
    return int((t == 1).sum() + (t == 2).sum() // 2)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--paper", action="store_true")
    ap.add_argument("--dense", action="store_true")
    ap.add_argument("--sizes", default="0.4x0.15,0.8x0.3")
    ap.add_argument("--fraction", type=float, default=0.5)
    ap.add_argument("--phi", type=float, default=0.82)
    ap.add_argument("--mu", type=float, default=0.0)
    a = ap.parse_args()
    rows = []
    if not a.dense:
        cases = [(0.4, 0.2), (1.0, 0.5)] + ([(3.0, 3.0)] if a.paper else [])
        print("| lx (m) | h (m) | grains | phi | seconds |")
        print("|---|---|---|---|---|")
        for lx, h in cases:
            t0 = time.perf_counter()
            atoms = random_insertion(lx, h, 0.43, 0.5, intruder_diameter=0.05, seed=1)
            seconds = time.perf_counter() - t0
            print(f"| {lx} | {h} | {grains_of(atoms)} | {grain_area_fraction(atoms, h):.5f} | "
                  f"{seconds:.1f} |", flush=True)
            rows.append(dict(kind="insertion", lx=lx, h=h, grains=grains_of(atoms),
                             seconds=seconds))
    else:
        print("| lx x h (m) | grains | phi | steps (compress + relax) | seconds | "
              "grain-steps/s | max overlap / r | contacts per grain | homogeneity |")
        print("|---|---|---|---|---|---|---|---|---|")
        for size in a.sizes.split(","):
            lx, h = (float(v) for v in size.split("x"))
            config = cfg.load(overrides=[f"system.lx={lx}", f"system.h={h}",
                                         f"system.phi={a.phi}",
                                         f"system.dumbbell_fraction={a.fraction}",
                                         f"packing.mu={a.mu}", "system.seed=1"])
            atoms, report = generate(config, seed=1)
            check = homogeneity.check(atoms, h)
            n = grains_of(atoms)
            over = overlaps(atoms)
            rate = n * report["steps"] / report["wall_time_s"]
            print(f"| {lx} x {h} | {n} | {grain_area_fraction(atoms, h):.5f} | "
                  f"{report['compression_steps']} + {report['relax_steps']} | "
                  f"{report['wall_time_s']:.0f} | {rate:.3g} | "
                  f"{max(over['grain'], over['wall'], over['intruder']):.2g} | "
                  f"{2 * over['pairs'] / n:.2f} | {check.message()} |", flush=True)
            rows.append(dict(kind="dense", lx=lx, h=h, grains=n, phi=a.phi, mu=a.mu,
                             fraction=a.fraction, report=report, overlaps=over,
                             homogeneity=check.message()))
    out = os.path.join(os.path.dirname(__file__), "results",
                       f"packing_{datetime.date.today()}"
                       + (f"_dense_phi{a.phi}_f{a.fraction}_mu{a.mu}" if a.dense else "")
                       + ".json")
    with open(out, "w") as fh:
        json.dump(dict(machine=platform.processor() or platform.machine(),
                       cpus=os.cpu_count(), rows=rows), fh, indent=2, default=float)


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    main()
