"""What the analyses of docs/observables.md cost a run: sampled analyses and coarse-grained
field frames.

    python benchmarks/analysis_cost.py PACKING.data [--steps 20000] [--sample-every 100]
                                       [--fields-every 1000]

On one packing (a run folder's `packing.data`), each timed after a warm-up that compiles it:

1. `simulate` with the bare observables (drag, N_c, ...: `observe=None`),
2. `simulate` with `analysis.observer` (contacts re-evaluated at every sample, per-particle
   stress, profile, angles, contact types),
3. one `analysis.frame_fields` call (the default grid: 0.15 m disk, spacing d/2, w = d),
   timed alone; its share of a run with a frame every `--fields-every` steps follows.

Prints particle-steps/s and the ratios, and writes `benchmarks/results/analysis_cost_<date>.json`.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("packing")
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--sample-every", type=int, default=100)
    ap.add_argument("--fields-every", type=int, default=1000)
    ap.add_argument("--velocity", type=float, default=0.25)
    args = ap.parse_args(argv)

    import jax

    import jaxgran as jg
    jg.setup()  # float64 and the cores: importing jaxgran does neither
    from jaxgran import analysis

    atoms = jg.read_data(args.packing)
    system, state0, _ = jg.from_atoms(atoms, intruder_velocity=args.velocity)
    params = jg.ContactParams(mu=0.5)
    dt = 2e-6
    state0, lists0, _, _ = jg.simulate(state0, system, params, dt, 0)
    results = {}
    for name, observe in (("bare", None),
                          ("sampled analyses", analysis.observer(dt, analysis.AnalysisSpec()))):
        # warm-up (compilation), then the timed call from the same start
        jg.simulate(state0, system, params, dt, 10 * args.sample_every,
                    sample_every=args.sample_every, lists=lists0, observe=observe)
        t0 = time.perf_counter()
        state, lists, _, _ = jg.simulate(state0, system, params, dt, args.steps,
                                         sample_every=args.sample_every, lists=lists0,
                                         observe=observe)
        jax.block_until_ready(state)
        wall = time.perf_counter() - t0
        results[name] = dict(wall_s=wall, pps=system.n_mobile * args.steps / wall)
    fields = analysis.FieldSpec(radius=0.15, spacing=0.005, width=0.01, cutoff=3.0)
    analysis.frame_fields(state, system, lists, params, dt, fields)  # compile
    t0 = time.perf_counter()
    repeats = 5
    for _ in range(repeats):
        analysis.frame_fields(state, system, lists, params, dt, fields)
    frame_s = (time.perf_counter() - t0) / repeats
    step_s = results["sampled analyses"]["wall_s"] / args.steps
    out = dict(
        date=datetime.date.today().isoformat(), packing=args.packing,
        n_mobile=system.n_mobile, steps=args.steps, sample_every=args.sample_every,
        results=results,
        sampled_over_bare=results["sampled analyses"]["pps"] / results["bare"]["pps"],
        frame_fields_s=frame_s, frame_in_steps=frame_s / step_s,
        fields_share_at_every=frame_s / (frame_s + args.fields_every * step_s),
        fields_every=args.fields_every)
    print(f"N = {system.n_mobile}: bare {results['bare']['pps']:.3g} pps, with sampled "
          f"analyses {results['sampled analyses']['pps']:.3g} pps "
          f"({out['sampled_over_bare']:.3f}x); one field frame {frame_s * 1e3:.1f} ms "
          f"= {out['frame_in_steps']:.0f} steps, {100 * out['fields_share_at_every']:.1f}% of "
          f"a run with a frame every {args.fields_every} steps")
    path = os.path.join(HERE, "results", f"analysis_cost_{out['date']}.json")
    with open(path, "a") as fh:
        fh.write(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()
