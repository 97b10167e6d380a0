"""The drag of a jaxgran run beside LAMMPS's on the same packing (LAMMPS, the reference of
docs/model.md).

    python benchmarks/lammps_drag.py RUN_DIR [RUN_DIR ...] [--nprocs 1] [--bins 8]

For each output folder of `jaxgran run` (it holds the run's own `packing.data`, the resolved
`config.toml` and `timeseries.csv`): run LAMMPS on that packing with the same contact law,
time step, inertia and intruder velocity for as many steps as the jaxgran run completed, and
print both drags binned by travel, with the mean over the part after the transient. The
trajectories are chaotic, so agreement is statistical: the means agree within their error
bars in a steady state, and both grow alike where the packing jams.
Writes benchmarks/results/lammps_drag_<date>.json.
"""

import argparse
import datetime
import json
import os
from pathlib import Path

import numpy as np

from jaxgran import config as cfg
import jaxgran  # noqa: E402
jaxgran.setup()  # float64 and the cores: importing jaxgran does neither
from jaxgran import experiment
from jaxgran.lammps import LammpsModel, run_lammps
from jaxgran.lammps_data import read_data


def model_of(config: dict) -> LammpsModel:
    c, g = config["contact"], config["grains"]
    return LammpsModel(kn=c["kn"], kt=c["kt"], gamma_n=c["gamma_n"], gamma_t=c["gamma_t"],
                       mu=c["mu"], dt=config["run"]["dt"], areal_density=g["areal_density"],
                       inertia=g["inertia"], intruder_velocity=experiment.velocity_of(config))


def binned(travel: np.ndarray, drag: np.ndarray, edges: np.ndarray) -> list[float]:
    index = np.digitize(travel, edges) - 1
    return [float(drag[index == k].mean()) if np.any(index == k) else float("nan")
            for k in range(len(edges) - 1)]


def compare(folder: Path, nprocs: int, n_bins: int) -> dict:
    config = cfg.load(folder / "config.toml")
    series = experiment.read_timeseries(folder / "timeseries.csv")
    steps = int(series["step"][-1])
    v, dt = experiment.velocity_of(config), config["run"]["dt"]
    result = run_lammps(read_data(folder / "packing.data"), model_of(config), steps,
                        nprocs=nprocs, timeout=None)
    # drag: the x force of the grains on the intruder, positive against the motion (+x)
    lammps_drag = -result.intruder_force[1:, 0]            # after steps 1..steps
    lammps_travel = v * dt * np.arange(1, steps + 1)
    jax_travel = series["x_intruder"] - series["x_intruder"][0] + v * dt * series["step"][0]
    edges = np.linspace(0.0, v * dt * steps, n_bins + 1)
    transient = config["run"]["transient"]
    after_j = jax_travel >= transient
    # LAMMPS sampled every sample_every steps, as the jaxgran series is
    every = config["run"]["sample_every"]
    lammps_samples = lammps_drag[every - 1::every]
    lammps_after = lammps_samples[lammps_travel[every - 1::every] >= transient]
    return dict(
        folder=str(folder),
        n_grains=json.loads((folder / "summary.json").read_text())["n_grains"],
        phi=config["system"]["phi"], mu=config["contact"]["mu"], lx=config["system"]["lx"],
        h=config["system"]["h"], steps=steps, travel_edges=edges.tolist(),
        jaxgran_binned=binned(jax_travel, series["drag"], edges),
        lammps_binned=binned(lammps_travel, lammps_drag, edges),
        jaxgran_mean=float(series["drag"][after_j].mean()) if after_j.any() else None,
        jaxgran_err=experiment.block_error(series["drag"][after_j]) if after_j.any() else None,
        lammps_mean=float(lammps_after.mean()) if len(lammps_after) else None,
        lammps_err=experiment.block_error(lammps_after) if len(lammps_after) else None,
        lammps_wall_s=result.wall_time_s, nprocs=nprocs)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--nprocs", type=int, default=1)
    ap.add_argument("--bins", type=int, default=8)
    a = ap.parse_args()
    rows = []
    for folder in a.folders:
        row = compare(folder, a.nprocs, a.bins)
        rows.append(row)
        print(f"\n{folder}: phi {row['phi']}, mu {row['mu']}, {row['lx']} x {row['h']} m, "
              f"{row['n_grains']} grains, {row['steps']} steps "
              f"(LAMMPS {row['lammps_wall_s']:.0f} s)")
        print("| travel (mm) | jaxgran drag (N) | LAMMPS drag (N) |\n|---|---|---|")
        e = row["travel_edges"]
        for k, (dj, dl) in enumerate(zip(row["jaxgran_binned"], row["lammps_binned"], strict=True)):
            print(f"| {1e3 * e[k]:.1f}-{1e3 * e[k + 1]:.1f} | {dj:.4g} | {dl:.4g} |")
        if row["jaxgran_mean"] is not None:
            print(f"| mean after transient | {row['jaxgran_mean']:.4g} +- {row['jaxgran_err']:.2g}"
                  f" | {row['lammps_mean']:.4g} +- {row['lammps_err']:.2g} |", flush=True)
    path = os.path.join(os.path.dirname(__file__), "results",
                        f"lammps_drag_{datetime.date.today()}.json")
    with open(path, "w") as fh:
        json.dump(rows, fh, indent=2)


if __name__ == "__main__":
    main()
