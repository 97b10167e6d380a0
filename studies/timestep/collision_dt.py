"""Time-step check that is not chaotic (issue 16, Part 2): restitution and duration of a
binary head-on collision against `run.dt`, each against an independent high-accuracy
integration of the same force law (scipy's DOP853, `tests/test_collision_analytic.py`).

    python studies/timestep/collision_dt.py      # -> results/collision_dt.csv, a table

Cases: the smallest grains of the mixture (disks of 0.9 x 0.01 m and lobe-sized disks of
0.9 x 0.007 m, the paper's contact law) at relative speeds 2V for V = 0.25 and 0.01 m/s.
The relative errors say what a larger time step does to one contact; the ensemble drag is
the other half of the check (docs/reproduction.md).
"""

import csv
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent / "tests"))

import jaxgran as jg  # noqa: E402
from helpers import crossing_times, fixed_list_run, separation, two_disks  # noqa: E402
from jaxgran import simulation  # noqa: E402
from test_collision_analytic import reference_collision  # noqa: E402

jg.setup()  # float64 (and JAXGRAN_CPU_THREADS), before the first array

DTS = (1e-7, 1e-6, 2e-6, 5e-6, 1e-5, 2e-5)
CASES = ((0.009, 0.5), (0.0063, 0.5), (0.009, 0.02), (0.0063, 0.02))


def collide(diameter: float, speed: float, dt: float, params) -> tuple[float, float]:
    """Restitution and contact duration of two equal disks meeting head-on at `speed`."""
    gap = 0.25 * speed * dt  # first touch inside the first step
    system, state, _ = jg.from_atoms(two_disks(speed, diameter, diameter, gap),
                                     periodic_y=True)
    lists, state, _ = simulation.prepare(state, system, skin=0.2 * diameter)
    _, duration = reference_collision(params, diameter, diameter, speed)
    n = int(1.5 * duration / dt) + 4
    _, (r, vrel) = fixed_list_run(state, system, lists, params, dt, n, separation)
    overlap = diameter - np.asarray(r)
    t_in, t_out = crossing_times(overlap, dt)
    return float(vrel[-1]) / speed, t_out - t_in


def main() -> None:
    params = jg.ContactParams()
    rows = []
    print("| d (m) | v (m/s) | dt (s) | steps in contact | e | e error | t_c (s) | t_c error |")
    print("|---|---|---|---|---|---|---|---|")
    for diameter, speed in CASES:
        e_ref, tc_ref = reference_collision(params, diameter, diameter, speed)
        for dt in DTS:
            e, tc = collide(diameter, speed, dt, params)
            row = dict(diameter=diameter, speed=speed, dt=dt, restitution=e,
                       restitution_ref=e_ref, duration=tc, duration_ref=tc_ref,
                       steps_in_contact=tc_ref / dt)
            rows.append(row)
            print(f"| {diameter} | {speed} | {dt:g} | {tc_ref / dt:.1f} | {e:.5f} | "
                  f"{e / e_ref - 1:+.2e} | {tc:.4g} | {tc / tc_ref - 1:+.2e} |", flush=True)
    with open(HERE / "results" / "collision_dt.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


if __name__ == "__main__":
    main()
