"""Time-step convergence of the drag: the same config run at several time steps.

    python benchmarks/dt_study.py [--dts 2e-6,4e-6,8e-6,1.6e-5,3.2e-5] [--travel 0.15]
                                  [--set table.key=value ...]

Runs the built-in config (or the overrides) from one packing (made once, from the store) at
each `run.dt` (the guard's refusal is lifted only in the sense that a refused dt is reported
as refused), and prints drag mean +- block error, contacts, the largest overlap seen and the
wall time. Writes benchmarks/results/dt_study_<date>.json.
"""

import argparse
import datetime
import json
import os
import tempfile

import numpy as np

from jaxgran import config as cfg
import jaxgran  # noqa: E402
jaxgran.setup()  # float64 and the cores: importing jaxgran does neither
from jaxgran import experiment


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dts", default="2e-6,4e-6,8e-6,1.6e-5,3.2e-5")
    ap.add_argument("--travel", type=float, default=0.15)
    ap.add_argument("--set", action="append", default=[])
    a = ap.parse_args()
    print("| dt (s) | steps | drag (N) | N_c | largest overlap / r | seconds | outcome |")
    print("|---|---|---|---|---|---|---|")
    rows = []
    for dt in (float(v) for v in a.dts.split(",")):
        config = cfg.load(overrides=[f"intruder.travel={a.travel}", f"run.dt={dt}",
                                     "run.sample_every=10", *a.set])
        out = tempfile.mkdtemp(prefix="dt_study_")
        row = dict(dt=dt)
        try:
            summary = experiment.run(config, out, quiet=True)
            row.update(summary=summary, outcome="ok")
        except cfg.ConfigError as err:
            row.update(outcome=f"refused: {err}")
        except experiment.RunError as err:
            row.update(summary=getattr(err, "summary", {}), outcome=f"stopped: {err}")
        s = row.get("summary", {})
        print(f"| {dt:g} | {s.get('steps', '-')} | {s.get('drag_mean', np.nan):.4g} +- "
              f"{s.get('drag_err', np.nan):.2g} | {s.get('contacts_mean', np.nan):.3g} | "
              f"{s.get('max_overlap', np.nan):.2g} | {s.get('wall_time_s', np.nan):.0f} | "
              f"{row['outcome'][:90]} |", flush=True)
        rows.append(row)
    path = os.path.join(os.path.dirname(__file__), "results",
                        f"dt_study_{datetime.date.today()}.json")
    with open(path, "w") as fh:
        json.dump(rows, fh, indent=2, default=float)


if __name__ == "__main__":
    main()
