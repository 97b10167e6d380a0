"""How long jaxgran and LAMMPS stay together on identical dense input, and where chaos
separates them.

    python benchmarks/parity_chaos.py [--steps 20000]

Same configuration as tests/test_lammps_parity.py's dense test (about 2 700 grains, half
dumbbells, a converging flow squeezing them onto the path of an intruder moving at 1 m/s,
mu = 0.5, 2/5 inertia). Prints, every `--every` steps, the largest position difference and the
drag difference relative to the largest drag.
"""

import argparse

import numpy as np

import jaxgran as jg
jg.setup()  # float64 and the cores: importing jaxgran does neither
from jaxgran.systems import squeezed_mixture
from jaxgran.lammps import LammpsModel, run_lammps


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--every", type=int, default=500)
    args = ap.parse_args()
    atoms = squeezed_mixture(intruder_velocity=1.0)
    params = jg.ContactParams(mu=0.5)
    model = LammpsModel(kn=params.kn, kt=params.kt, gamma_n=params.gamma_n,
                        gamma_t=params.gamma_t, mu=0.5, dt=2e-6, inertia="sphere",
                        intruder_velocity=1.0)
    ref = run_lammps(atoms, model, args.steps, dump_every=args.every)
    system, state, layout = jg.from_atoms(atoms, inertia="sphere", intruder_velocity=1.0)
    print(f"{system.n_mobile} grains, {system.n_bodies} dumbbells")
    fx = []
    lists = None
    print("| step | max position difference (m) | drag difference / max drag |")
    print("|---|---|---|")
    scale = np.max(np.abs(ref.intruder_force[1:, 0]))
    for k in range(args.steps // args.every):
        state, lists, s, _ = jg.simulate(state, system, params, 2e-6, args.every, sample_every=1,
                                         chunk_samples=250, lists=lists, setup=(k == 0))
        fx.append(s["intruder_fx"])
        ours = jg.to_atoms(state, system, layout, atoms.box)
        dpos = np.max(np.abs(ours["position"] - ref.frames["position"][k + 1]))
        step = (k + 1) * args.every
        f = np.concatenate(fx)
        ddrag = np.max(np.abs(f - ref.intruder_force[1:step + 1, 0])) / scale
        print(f"| {step} | {dpos:.2e} | {ddrag:.2e} |", flush=True)


if __name__ == "__main__":
    main()
