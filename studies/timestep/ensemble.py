"""The time-step study's chaotic half (issue 16): the mean drag over seeds against dt.

    jaxgran sweep studies/timestep/configs/ensemble.toml --out OUT      # resumable
    python studies/timestep/ensemble.py OUT                             # results/ensemble.*

Eight seeds (each a new packing) at dt = 2e-6 (the paper's), 5e-6 and 1e-5 s, at the default
run's point (configs/default.toml). Per dt: the mean drag over the seeds that finished, its
standard error over seeds, and the mean paired difference to dt = 2e-6 on the same packings
(a run at another dt is another trajectory from the same packing, so the pairing removes the
packing's part of the scatter, not the chaos). Writes `results/ensemble.csv` (every member)
and `results/ensemble.md` (the table) from OUT alone; it can run while the sweep goes on.
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
BASE_DT = 2e-6


def members(out: Path) -> dict:
    """{(seed, dt): (drag_mean, contacts_mean)} of the finished members."""
    path = out / "scan_000" / "scan.csv"
    found = {}
    if path.exists():
        for row in csv.DictReader(path.open()):
            if row["drag_mean"] not in ("", "nan"):
                found[(int(float(row["system.seed"])), float(row["run.dt"]))] = (
                    float(row["drag_mean"]), float(row["contacts_mean"]))
        return found
    # a scan still running has no scan.csv yet: read the members' summaries
    import json

    for folder in sorted((out / "scan_000").glob("*_seed=*_dt=*")):
        summary = folder / "summary.json"
        if summary.exists():
            s = json.loads(summary.read_text())
            seed = int(folder.name.split("_seed=")[1].split("_")[0])
            dt = float(folder.name.split("_dt=")[1])
            found[(seed, dt)] = (s["drag_mean"], s["contacts_mean"])
    return found


def stats(values) -> tuple[float, float, int]:
    v = np.asarray(values, float)
    err = float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan
    return (float(v.mean()) if len(v) else math.nan), err, len(v)


def main(out: Path) -> str:
    found = members(out)
    (HERE / "results").mkdir(exist_ok=True)
    with open(HERE / "results" / "ensemble.csv", "w") as fh:
        fh.write("seed,dt,drag_mean,contacts_mean\n")
        for (seed, dt), (drag, nc) in sorted(found.items()):
            fh.write(f"{seed},{dt:g},{drag!r},{nc!r}\n")
    lines = ["| dt (s) | seeds | mean drag over seeds (N) | N_c | paired difference to 2e-6 (N) |",
             "|---|---|---|---|---|"]
    for dt in sorted({dt for _, dt in found}):
        seeds = sorted(s for s, d in found if d == dt)
        f, fe, n = stats([found[(s, dt)][0] for s in seeds])
        c, _, _ = stats([found[(s, dt)][1] for s in seeds])
        paired = [found[(s, dt)][0] - found[(s, BASE_DT)][0] for s in seeds
                  if (s, BASE_DT) in found]
        d, de, dn = stats(paired) if dt != BASE_DT else (0.0, 0.0, len(seeds))
        lines.append(f"| {dt:g} | {n} | {f:.3g} +- {fe:.2g} | {c:.2f} | "
                     + ("(base)" if dt == BASE_DT else f"{d:+.3g} +- {de:.2g} ({dn} pairs)")
                     + " |")
    text = "\n".join(lines) + "\n"
    (HERE / "results" / "ensemble.md").write_text(text)
    return text


if __name__ == "__main__":
    print(main(Path(sys.argv[1])))
