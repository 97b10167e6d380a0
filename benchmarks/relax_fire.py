"""Viscous and FIRE relaxation of the same compressed packings (issue 19, benchmarks/RESULTS.md,
"FIRE relaxation").

Each case (phi, seed) is inserted and compressed by `compression.compress` once per
relaxation (the compression is the same, step for step: `relax` only acts after it), then
measured: relaxation steps, phi, largest overlap, contacts per grain z, the pressure on the
walls, the largest net force on a grain over the mean contact force (`fire.force_balance`,
forces without viscous damping), the homogeneity check and the kinetic energy per grain.

    python benchmarks/relax_fire.py --phis 0.8 --seeds 1        # one case, both relaxations
    python benchmarks/relax_fire.py --table                     # the table of every run so far

Rows are appended to `benchmarks/results/relax_fire.jsonl` (one JSON object a line).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import numpy as np

import jaxgran

jaxgran.setup()  # float64 and the cores
from jaxgran import homogeneity  # noqa: E402
from jaxgran.compression import PackingError, Protocol, compress  # noqa: E402
from jaxgran.core.contact import ContactParams  # noqa: E402
from jaxgran.io.lammps_data import TYPE_DISK, TYPE_LOBE, TYPE_WALL  # noqa: E402
from jaxgran.io.systems import from_atoms  # noqa: E402
from jaxgran.packing import (grain_area_fraction, insertion_height, overlap_pairs,  # noqa: E402
                             overlaps, random_insertion)

RESULTS = os.path.join(os.path.dirname(__file__), "results", "relax_fire.jsonl")


def wall_pressure(atoms, kn: float) -> float:
    """Mean normal stress on the two walls (N/m, 2D): the y components of the Hertz elastic
    forces `k_n sqrt(R xi) xi` of the grain-wall contacts, over `2 lx`."""
    t, r = atoms.types, 0.5 * atoms.diameter
    i, j, rel = overlap_pairs(atoms)
    wall = (t[i] == TYPE_WALL) ^ (t[j] == TYPE_WALL)
    i, j, rel = i[wall], j[wall], rel[wall]
    xi = rel * np.minimum(r[i], r[j])
    force = kn * np.sqrt(r[i] * r[j] / (r[i] + r[j]) * xi) * xi
    dy = np.abs(atoms.position[i, 1] - atoms.position[j, 1])
    lx = atoms.box[1] - atoms.box[0]
    return float(np.sum(force * dy / (r[i] + r[j] - xi)) / (2 * lx))


def balance(atoms, params: ContactParams):
    """`(largest net force on a grain, mean contact force)` (N) of a packing at rest, its forces
    evaluated without viscous damping (`fire.force_balance`)."""
    from jaxgran.engine.simulation import default_skin, evaluate, prepare
    from jaxgran.packing.fire import force_balance

    system, state, _ = from_atoms(atoms, intruder_velocity=0.0)
    lists, state, _ = prepare(state, system, default_skin(system))
    state = evaluate(state, system, lists, dataclasses.replace(params, viscous=0.0), 2e-6,
                     False)
    return tuple(float(v) for v in force_balance(state, system, lists, params.kn))


def one_case(phi: float, seed: int, relax: str, lx: float, h: float, diameter: float,
             fraction: float = 0.5) -> dict:
    """Insert (`fraction` of the grains dumbbells), compress and relax one packing;
    **Returns:** its row (a dict)."""
    h0 = insertion_height(lx, h, phi, 0.45, diameter)
    loose = random_insertion(lx, h0, 0.45, fraction, intruder_diameter=diameter, seed=seed)
    contact = ContactParams()
    t0 = time.perf_counter()
    atoms, report = compress(loose, h, Protocol(relax=relax), contact)
    seconds = time.perf_counter() - t0
    t = atoms.types
    grains = int(np.sum(t == TYPE_DISK) + np.sum(t == TYPE_LOBE) // 2)
    over = overlaps(atoms)
    largest, typical = balance(atoms, dataclasses.replace(contact, mu=0.0))
    check = homogeneity.check(atoms, h)
    return dict(phi_target=phi, seed=seed, relax=relax, lx=lx, h=h, grains=grains,
                dumbbell_fraction=fraction,
                compression_steps=report["compression_steps"],
                relax_steps=report["relax_steps"], phi=grain_area_fraction(atoms, h),
                max_overlap=max(over["grain"], over["wall"], over["intruder"]),
                z=2 * over["pairs"] / grains, pressure=wall_pressure(atoms, contact.kn),
                force_ratio=largest / typical, mean_contact_force=typical,
                homogeneity_ok=bool(check.ok), homogeneity_worst=float(check.worst),
                ke_per_grain=report["kinetic_energy"] / grains, seconds=seconds,
                fire_dt=report.get("fire_dt"))


def row_text(row: dict) -> str:
    return (f"| {row.get('dumbbell_fraction', 0.5):g} | {row['phi_target']:.2f} | {row['seed']} | "
            f"{row['relax']} | {row['grains']} | "
            f"{row['compression_steps']} | {row['relax_steps']} | {row['phi']:.5f} | "
            f"{row['max_overlap']:.2g} | {row['z']:.2f} | {row['pressure']:.3g} | "
            f"{row['force_ratio']:.2g} | "
            f"{'ok' if row['homogeneity_ok'] else 'FAIL'} {100 * row['homogeneity_worst']:.2f}% "
            f"| {row['ke_per_grain']:.2g} | {row['seconds']:.0f} |")


HEADER = ("| dumbbells | phi | seed | relax | grains | compression steps | relaxation steps | "
          "phi reached | "
          "largest overlap / r | z | wall pressure (N/m) | max net force / mean contact force | "
          "homogeneity (worst band) | KE per grain (J) | seconds |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--phis", default="0.8,0.82")
    ap.add_argument("--seeds", default="1,2")
    ap.add_argument("--relax", default="viscous,fire")
    ap.add_argument("--lx", type=float, default=0.4)
    ap.add_argument("--h", type=float, default=0.13)
    ap.add_argument("--diameter", type=float, default=0.05)
    ap.add_argument("--fraction", type=float, default=0.5, help="dumbbell fraction")
    ap.add_argument("--table", action="store_true", help="print the rows stored so far")
    a = ap.parse_args()
    if a.table:
        with open(RESULTS) as fh:
            rows = [json.loads(line) for line in fh if line.strip()]
        rows.sort(key=lambda r: (r["lx"], r.get("dumbbell_fraction", 0.5), r["phi_target"],
                                 r["seed"], r["relax"] != "viscous"))
        print(HEADER)
        for row in rows:
            print(row_text(row))
        return
    print(HEADER, flush=True)
    for phi in (float(v) for v in a.phis.split(",")):
        for seed in (int(v) for v in a.seeds.split(",")):
            for relax in a.relax.split(","):
                try:
                    row = one_case(phi, seed, relax, a.lx, a.h, a.diameter, a.fraction)
                except PackingError as err:  # the compression arrested short of phi: a result
                    print(f"| {a.fraction:g} | {phi:.2f} | {seed} | {relax} | {err} |",
                          flush=True)
                    continue
                print(row_text(row), flush=True)
                with open(RESULTS, "a") as fh:
                    fh.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
