"""The bias of `jaxgran sens`'s short-window estimate of d<F_D>/d theta (issue 20, part 2),
measured against central differences of ensemble means, for mu and k_n at the default run's
point (configs/default.toml: 555 grains, phi 0.77, half dumbbells, D = 3 cm, V = 0.25 m/s,
5 cm of travel, mu = 0.5, k_n = 2e9).

- Ensemble side: eight seeds (each a new packing) at mu = 0.4 ... 0.6 and k_n = 1.6e9 ...
  2.4e9 (`configs/mu.toml`, `configs/kn.toml`, one resumable `jaxgran sweep`). For each seed
  the paired difference `(F(theta + h) - F(theta - h)) / 2h` on the same packing, at
  h = 10% and 20% of the value; mean and standard error over seeds. Pairing removes most of
  the packing-to-packing scatter of F itself (1.5 +- 0.6 N over seeds).
- Estimate side: `jaxgran sens --windows 10 --no-whole-run` per seed at the base point (ten
  windows of 1 000 steps spread along the averaged part of the run); mean and standard error
  over seeds of each seed's estimate.

    JAXGRAN_CPU_THREADS=1 nice python studies/sensitivity_bias/bias.py run OUT   # resumable
    python studies/sensitivity_bias/bias.py summarize OUT                        # results/

`summarize` writes `results/bias.json` and `results/bias.md` from OUT alone (it can run while
`run` is still going: it uses the seeds that are complete).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
SEEDS = range(8)
BASE = {"mu": 0.5, "kn": 2.0e9}
STEPS = {"mu": (0.1, 0.2), "kn": (0.1, 0.2)}  # relative h of the central differences
WINDOWS, WINDOW = 10, 1000


def jaxgran(*args) -> int:
    return subprocess.call([sys.executable, "-m", "jaxgran.cli", *map(str, args)])


def run(out: Path) -> None:
    jaxgran("sweep", HERE / "configs" / "mu.toml", HERE / "configs" / "kn.toml",
            "--out", out / "ensemble")
    for seed in SEEDS:
        folder = out / "sens" / f"seed_{seed}"
        if (folder / "sensitivity.json").exists():
            continue
        jaxgran("sens", "--set", f"system.seed={seed}", "--wrt", "contact.mu,contact.kn",
                "--windows", WINDOWS, "--window", WINDOW, "--no-whole-run", "--out", folder)
        summarize(out)


def _members(scan_folder: Path, key: str) -> dict:
    """{(seed, value): drag_mean} of a scan folder's finished members."""
    path = scan_folder / "scan.csv"
    if not path.exists():
        return {}
    out = {}
    for row in csv.DictReader(path.open()):
        seed_col = next(c for c in row if c.split(".")[-1] == "seed")
        value_col = next(c for c in row if c.split(".")[-1] == key)
        if row["drag_mean"] not in ("", "nan"):
            out[(int(float(row[seed_col])), float(row[value_col]))] = float(row["drag_mean"])
    return out


def _mean_err(values) -> tuple[float, float, int]:
    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return math.nan, math.nan, 0
    err = float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan
    return float(v.mean()), err, len(v)


def summarize(out: Path) -> dict:
    mu = _members(out / "ensemble" / "scan_000", "mu")
    kn = _members(out / "ensemble" / "scan_001", "kn")
    # the k_n ensemble's base member is the mu ensemble's mu = 0.5 member (same packing)
    kn.update({(s, BASE["kn"]): f for (s, v), f in mu.items() if v == BASE["mu"]})
    ensembles = {"mu": mu, "kn": kn}
    estimates = {}
    for seed in SEEDS:
        path = out / "sens" / f"seed_{seed}" / "sensitivity.json"
        if path.exists():
            estimates[seed] = json.loads(path.read_text())
    result = {"point": "configs/default.toml", "seeds_with_estimates": sorted(estimates),
              "parameters": {}}
    for name in ("mu", "kn"):
        base = BASE[name]
        entry = {"value": base, "differences": {}}
        drags = [f for (s, v), f in ensembles[name].items() if v == base]
        entry["drag_mean_over_seeds"] = _mean_err(drags)
        for rel in STEPS[name]:
            h = rel * base
            lo, hi = round(base - h, 12), round(base + h, 12)
            pairs = [(ensembles[name][(s, hi)] - ensembles[name][(s, lo)]) / (2 * h)
                     for s in SEEDS if (s, hi) in ensembles[name] and (s, lo) in ensembles[name]]
            # the unpaired difference: what independent packings at +-h would give
            unpaired_err = math.sqrt(
                np.var([f for (s, v), f in ensembles[name].items() if v == hi], ddof=1)
                / max(len(pairs), 1)
                + np.var([f for (s, v), f in ensembles[name].items() if v == lo], ddof=1)
                / max(len(pairs), 1)) / (2 * h) if len(pairs) > 1 else math.nan
            entry["differences"][f"{rel:g}"] = dict(
                zip(("mean", "err", "seeds"), _mean_err(pairs), strict=True), h=h,
                unpaired_err=unpaired_err)
        key = f"contact.{name}"
        values = [e["parameters"][key]["estimate"] for e in estimates.values()]
        inner = [e["parameters"][key]["estimate_err"] for e in estimates.values()]
        entry["estimate"] = dict(zip(("mean", "err", "seeds"), _mean_err(values), strict=True),
                                 per_seed=values, per_seed_window_err=inner)
        result["parameters"][name] = entry
    folder = HERE / "results"
    folder.mkdir(exist_ok=True)
    (folder / "bias.json").write_text(json.dumps(result, indent=2) + "\n")
    (folder / "bias.md").write_text(table(result))
    return result


def table(result: dict) -> str:
    lines = ["| parameter | <F_D> over seeds (N) | central difference, h | dF/dtheta (paired) "
             "| same, unpaired error | short-window estimate | estimate / difference |",
             "|---|---|---|---|---|---|---|"]
    for name, e in result["parameters"].items():
        f, fe, fn = e["drag_mean_over_seeds"]
        est = e["estimate"]
        for rel, d in e["differences"].items():
            ratio = est["mean"] / d["mean"] if d["mean"] else math.nan
            lines.append(
                f"| {name} = {e['value']:g} | {f:.3g} +- {fe:.2g} ({fn}) | {float(rel):.0%} | "
                f"{d['mean']:.4g} +- {d['err']:.2g} ({d['seeds']} seeds) | "
                f"+- {d['unpaired_err']:.2g} | {est['mean']:.4g} +- {est['err']:.2g} "
                f"({est['seeds']} seeds) | {ratio:.3g} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("command", choices=("run", "summarize"))
    p.add_argument("out", type=Path, help="where the runs go (large; not committed)")
    args = p.parse_args(argv)
    if args.command == "run":
        run(args.out)
    result = summarize(args.out)
    print(table(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
