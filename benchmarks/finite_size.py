"""Finite-size check of the drag (docs/model.md, finite size): the same physics in boxes of
several sizes.

    python benchmarks/finite_size.py [--sizes 0.4x0.15,0.4x0.3,0.8x0.3] [--seeds 0]
        [--travel 0.1] [--set table.key=value ...] [--tag _name]

Defaults: the paper's study A condition (phi = 0.82, mu = 0.5, D = 0.05 m, half dumbbells,
V = 0.25 m/s). For each box and seed: make (or reuse) the homogeneous packing, run, and
print drag +- block error, N_c, the largest overlap, and whether the run jammed (stopped by
the overlap guard). Writes benchmarks/results/finite_size_<date>.json.
"""

import argparse
import datetime
import json
import os
import tempfile

from jaxgran import config as cfg
import jaxgran  # noqa: E402
jaxgran.setup()  # float64 and the cores: importing jaxgran does neither
from jaxgran import experiment
from jaxgran.compression import PackingError


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="0.4x0.15,0.4x0.3,0.8x0.3")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--travel", type=float, default=0.1)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--tag", default="", help="appended to the results file's name")
    a = ap.parse_args()
    base = ["system.phi=0.82", "contact.mu=0.5", "intruder.diameter=0.05",
            "intruder.velocity=0.25", f"intruder.travel={a.travel}", "run.transient=0.02"]
    print("| lx x h (m) | seed | grains | drag (N) | N_c | largest overlap / r | seconds | "
          "outcome |")
    print("|---|---|---|---|---|---|---|---|")
    rows = []
    for size in a.sizes.split(","):
        lx, h = (float(v) for v in size.split("x"))
        for seed in (int(s) for s in a.seeds.split(",")):
            config = cfg.load(overrides=base + [f"system.lx={lx}", f"system.h={h}",
                                                f"system.seed={seed}", *a.set])
            out = tempfile.mkdtemp(prefix="finite_size_")
            row = dict(lx=lx, h=h, seed=seed, folder=out)
            try:
                row.update(summary=experiment.run(config, out, quiet=True), outcome="steady")
            except experiment.RunError as err:
                row.update(summary=getattr(err, "summary", {}), outcome=f"stopped: {err}")
            except PackingError as err:
                row.update(summary={}, outcome=f"no packing: {err}")
            s = row["summary"]
            print(f"| {lx} x {h} | {seed} | {s.get('n_grains', '-')} | "
                  f"{s.get('drag_mean') or float('nan'):.4g} +- "
                  f"{s.get('drag_err') or float('nan'):.2g} | "
                  f"{s.get('contacts_mean') or float('nan'):.3g} | "
                  f"{s.get('max_overlap', float('nan')):.2g} | "
                  f"{s.get('wall_time_s', float('nan')):.0f} | {row['outcome'][:100]} |",
                  flush=True)
            rows.append(row)
    path = os.path.join(os.path.dirname(__file__), "results",
                        f"finite_size_{datetime.date.today()}{a.tag}.json")
    with open(path, "w") as fh:
        json.dump(rows, fh, indent=2, default=float)


if __name__ == "__main__":
    main()
