"""Can float32 hold a run's state? What a float32 coordinate resolves against what a step
moves a grain and against the contacts' overlaps, read from a run's own checkpoint (issue 19,
float32; measured, not assumed).

    python benchmarks/float32_resolution.py RUN/checkpoint.npz [...] [--dt 2e-6]

For every mobile particle row (a non-zero velocity: the walls' rows are at rest) and every
contact (a candidate pair with a positive overlap) of the checkpointed state it prints:
- the fraction of rows that move less in one step than half a float32 spacing of their own
  coordinates (`|v| dt < ulp32(max(|x|, |y|)) / 2`): in float32 such a position update rounds
  to no motion at all, so those grains would stand still;
- the median of `|v| dt / ulp32` (how many float32 steps a grain moves per time step);
- the contacts' median overlap `delta = r_i + r_j - |x_i - x_j|` and the median of
  `ulp32 / delta`: the relative error float32 positions put into an overlap, 1.5 times that
  into a Hertz force (`F ~ delta^(3/2)`).
Positions in SI metres; `dt` is the run's time step (the checkpoint does not store it).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def ulp32(x):
    """The spacing of float32 numbers at |x| (np.spacing of the float32 value), float64."""
    return np.spacing(np.abs(np.asarray(x, np.float32))).astype(np.float64)


def resolution(path: Path, dt: float) -> dict:
    z = np.load(path, allow_pickle=False)
    if "state.particles.position" not in z.files:
        raise SystemExit(f"{path}: not a checkpoint with named arrays (state.particles.position;"
                         " checkpoints before 2026-12-15 numbered theirs)")
    x = z["state.particles.position"]
    v = z["state.particles.velocity"]
    moving = np.any(v != 0.0, axis=1)
    spacing = ulp32(np.max(np.abs(x), axis=1))[moving]
    step = np.linalg.norm(v[moving], axis=1) * dt
    i, j = z["lists.pair_i"], z["lists.pair_j"]
    real = z["lists.candidate"] & (i < len(x)) & (j < len(x))
    i, j = i[real], j[real]
    d = x[i] - x[j]
    # the box is periodic in x: the minimum image (lx from the largest x extent)
    lx = float(np.max(x[:, 0]) - np.min(x[:, 0]))
    d[:, 0] -= np.round(d[:, 0] / lx) * lx if lx > 0 else 0.0
    overlap = z["lists.radius_i"][real] + z["lists.radius_j"][real] - np.linalg.norm(d, axis=1)
    touching = overlap > 0
    pair_spacing = ulp32(np.maximum(np.max(np.abs(x[i]), axis=1), np.max(np.abs(x[j]), axis=1)))
    return dict(rows=int(moving.sum()), frozen=float(np.mean(step < spacing / 2)),
                step_over_ulp=float(np.median(step / spacing)),
                contacts=int(touching.sum()), overlap=float(np.median(overlap[touching])),
                ulp_over_overlap=float(np.median(pair_spacing[touching] / overlap[touching])),
                x_max=float(np.max(np.abs(x))))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+", type=Path)
    ap.add_argument("--dt", type=float, default=2e-6)
    a = ap.parse_args()
    print(f"dt = {a.dt:g} s\n")
    print("| checkpoint | mobile rows | max abs(x) (m) | rows frozen in float32 | median "
          "abs(v) dt / ulp32 | contacts | median overlap (m) | median ulp32 / overlap |")
    print("|---|---|---|---|---|---|---|---|")
    for path in a.checkpoints:
        r = resolution(path, a.dt)
        print(f"| {path} | {r['rows']} | {r['x_max']:.2f} | {r['frozen']:.1%} | "
              f"{r['step_over_ulp']:.3g} | {r['contacts']} | {r['overlap']:.2e} | "
              f"{r['ulp_over_overlap']:.2e} |")


if __name__ == "__main__":
    main()
