"""A dense disk/dumbbell packing for benchmarks, made by growing the grains in jaxgran.

    python benchmarks/dense_packing.py --n 8000 --phi 0.8 --out benchmarks/data/dense_8000.data

Not the paper's preparation protocol (that is the packing module's job, issue 3): a quick way
to a contact-rich state at phi ~ 0.8 so that throughput is measured where the study runs. The
lattice start of `jaxgran.lattice_atoms` (phi ~ 0.48 with half dumbbells) is grown in stages
(all radii, lobe offsets, the wall disks and the intruder scaled by g), each stage relaxed with
strong damping and no friction and its velocities quenched, then every length is scaled back by
1/g, so the diameters are nominal and the box is smaller: the same as a compression.
"""

import argparse
import os
import time

import jax.numpy as jnp
import numpy as np

import jaxgran as jg
jg.setup()  # float64 and the cores: importing jaxgran does neither
from jaxgran.lammps_data import TYPE_DISK, TYPE_INTRUDER, TYPE_LOBE, TYPE_WALL, AtomData
from jaxgran.state import replace

HERE = os.path.dirname(os.path.abspath(__file__))


def grain_phi(atoms: AtomData, h: float, wall_diameter=0.01) -> float:
    t = np.asarray(atoms.types)
    d = np.asarray(atoms.diameter)
    grains = np.pi * np.sum(d[(t == TYPE_DISK) | (t == TYPE_LOBE)] ** 2) / 4
    intruder = np.pi * np.sum(d[t == TYPE_INTRUDER] ** 2) / 4
    lx = atoms.box[1] - atoms.box[0]
    return grains / (lx * (2 * h - wall_diameter) - intruder)


def make(n_target: int, phi: float, seed: int = 0, stages: int = 20, relax_steps: int = 1000,
         dumbbell_fraction: float = 0.5):
    h = float(np.sqrt(n_target / 36300.0))
    atoms = jg.lattice_atoms(2 * h, h, dumbbell_fraction=dumbbell_fraction,
                             intruder_diameter=0.05, speed=0.0, spacing=1.0, seed=seed)
    phi0 = grain_phi(atoms, h)
    g_final = float(np.sqrt(phi / phi0))
    system, state, layout = jg.from_atoms(atoms, inertia="sphere")
    radius0, offset0 = system.radius, system.lobe_offset
    intruder0 = system.intruder_radius
    params = jg.ContactParams(gamma_n=1e8, gamma_t=1e8, mu=0.0)
    for k in range(1, stages + 1):
        g = g_final ** (k / stages)
        grown = replace(system, radius=radius0 * g, lobe_offset=offset0 * g,
                        intruder_radius=intruder0 * g)
        state, _, _, _ = jg.simulate(state, grown, params, 2e-6, relax_steps, sample_every=10,
                                     skin=0.002)
        ke = float(jg.state.kinetic_energy(state, grown))
        print(f"  stage {k}/{stages}: g = {g:.4f}, kinetic energy before quench {ke:.3g} J",
              flush=True)
        zero = jnp.zeros_like
        state = replace(
            state,
            particles=replace(state.particles, velocity=zero(state.particles.velocity),
                              spin=zero(state.particles.spin)),
            bodies=replace(state.bodies, velocity=zero(state.bodies.velocity),
                           spin=zero(state.bodies.spin)))
    # back to nominal sizes: scale every length by 1/g
    out = jg.to_atoms(state, system, layout, atoms.box)
    order = np.argsort(atoms.ids)
    assert np.array_equal(out["ids"], atoms.ids[order])
    pos = out["position"] / g_final
    pos[:, 0] = (pos[:, 0] - atoms.box[0] / g_final) % ((atoms.box[1] - atoms.box[0]) / g_final) \
        + atoms.box[0] / g_final
    box = tuple(b / g_final for b in atoms.box)
    dense = AtomData(ids=atoms.ids[order], types=atoms.types[order],
                     molecule=atoms.molecule[order], position=pos,
                     diameter=atoms.diameter[order],
                     velocity=np.zeros_like(pos), omega=np.zeros(len(pos)), box=box)
    assert np.all(dense.types[dense.types == TYPE_WALL] == TYPE_WALL)
    return dense, h / g_final


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--phi", type=float, default=0.8)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    t0 = time.perf_counter()
    dense, h = make(a.n, a.phi)
    out = a.out or os.path.join(HERE, "data", f"dense_{a.n}.data")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    jg.write_data(out, dense)
    print(f"{out}: phi = {grain_phi(dense, h):.3f}, h = {h:.4f} m, "
          f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
