"""jaxgran against LAMMPS on identical inputs (the `lmp` of `lammps[mpi]`, run by the tests).

LAMMPS's model: gran/hertz/history (dampflag 1), nve/sphere disks, rigid/small dumbbells,
frozen wall disks, fix move intruder. Its default inertia is the sphere's 2/5 m r^2
(jaxgran's `inertia="sphere"`); jaxgran's default, the disk's 1/2 m r^2, is `nve/sphere disc`
for disks and, for dumbbells, the body inertias `jaxgran.lammps` writes into rigid/small's
infile (rigid/small itself has no disc option). Tests with dumbbells run both.
"""

import numpy as np
import pytest

import jaxgran as jg
from jaxgran.systems import squeezed_mixture
from jaxgran.lammps import LammpsModel, lammps_available, run_lammps
from jaxgran.lammps_data import AtomData

pytestmark = [
    pytest.mark.lammps,
    pytest.mark.skipif(not lammps_available(), reason="LAMMPS unavailable"),
]

DT = 2e-6


def both(atoms, n_steps, mu=0.5, velocity=0.0, dump_every=None, sample_every=None,
         inertia="sphere"):
    """Run the same atoms in LAMMPS and in jaxgran, with the `inertia` prefactor; return
    (lammps result, jaxgran final per-atom arrays sorted by id, jaxgran samples)."""
    params = jg.ContactParams(mu=mu)
    model = LammpsModel(kn=params.kn, kt=params.kt, gamma_n=params.gamma_n,
                        gamma_t=params.gamma_t, mu=mu, dt=DT, inertia=inertia,
                        intruder_velocity=velocity)
    ref = run_lammps(atoms, model, n_steps, dump_every=dump_every or n_steps)
    system, state, layout = jg.from_atoms(atoms, inertia=inertia, intruder_velocity=velocity)
    final, _, samples, _ = jg.simulate(state, system, params, DT, n_steps,
                                       sample_every=sample_every or n_steps)
    return ref, jg.to_atoms(final, system, layout, atoms.box), samples


def assert_close(ours, theirs, rel=1e-8, what=""):
    ours, theirs = np.asarray(ours), np.asarray(theirs)
    scale = np.max(np.abs(theirs))
    assert scale > 0
    err = np.max(np.abs(ours - theirs)) / scale
    assert err < rel, f"{what}: relative difference {err:.3g}"


def atoms_from(rows, box=(-0.05, 0.05, -0.05, 0.05)):
    """rows: (type, molecule, x, y, diameter, vx, vy, omega)."""
    rows = np.array(rows, float)
    n = len(rows)
    return AtomData(ids=np.arange(1, n + 1), types=rows[:, 0].astype(int),
                    molecule=rows[:, 1].astype(int), position=rows[:, 2:4],
                    diameter=rows[:, 4], velocity=rows[:, 5:7], omega=rows[:, 7], box=box)


def check_final_state(ref, ours):
    lmp = {k: v[-1] for k, v in ref.frames.items()}
    np.testing.assert_array_equal(ref.ids, ours["ids"])
    assert_close(ours["velocity"], lmp["velocity"], what="velocity")
    assert_close(ours["omega"], lmp["omega"], what="spin")
    assert_close(ours["position"], lmp["position"], rel=1e-12, what="position")


def test_oblique_frictional_disk_collision():
    # impact parameter 0.6 of the contact distance, spins on both: sticking then sliding
    reach = 0.5 * (0.0100 + 0.0108) + 2e-5
    dy = 0.6 * reach
    dx = np.sqrt(reach**2 - dy**2)
    atoms = atoms_from([
        (1, 1, -dx / 2, -dy / 2, 0.0100, 0.30, 0.02, 5.0),
        (1, 2, dx / 2, dy / 2, 0.0108, -0.25, 0.00, -12.0),
    ])
    ref, ours, _ = both(atoms, 600)
    assert np.max(np.abs(ref.frames["omega"][-1] - atoms.omega)) > 1.0  # friction acted
    check_final_state(ref, ours)


@pytest.mark.parametrize("inertia", ["sphere", "disk"])
def test_dumbbell_disk_collision(inertia):
    # a spinning dumbbell hit off-centre by a disk
    d = 0.0072
    atoms = atoms_from([
        (2, 1, -0.002, 0.0005, d, 0.05, 0.0, 0.0),
        (2, 1, -0.002 + d * np.cos(0.4), 0.0005 + d * np.sin(0.4), d, 0.05, 0.0, 0.0),
        (1, 3, 0.0135, -0.004, 0.0102, -0.4, 0.1, 3.0),
    ])
    # the disk reaches the dumbbell after about 3000 steps (within 500, as this test once
    # ran, nothing touched); at the end the two inertias differ by 7% in velocity
    ref, ours, _ = both(atoms, 5000, sample_every=100, inertia=inertia)
    assert np.min(np.abs(ref.frames["omega"][-1][:2])) > 1.0  # the dumbbell was set turning
    check_final_state(ref, ours)


def test_grain_wall_collision():
    # a spinning disk hitting a row of frozen wall disks obliquely
    walls = [(4, 10 + i, -0.02 + 0.01 * i, -0.03, 0.01, 0.0, 0.0, 0.0) for i in range(5)]
    atoms = atoms_from([(1, 1, 0.0021, -0.0196, 0.0105, 0.2, -0.35, 20.0)] + walls)
    ref, ours, _ = both(atoms, 1500)
    assert ref.frames["velocity"][-1][0, 1] > 0  # it bounced
    check_final_state(ref, ours)


@pytest.mark.parametrize("inertia", ["sphere", "disk"])
def test_dense_mixture_with_moving_intruder_tracks_lammps(inertia):
    # ~2700 grains (half dumbbells) on a lattice, squeezed towards the intruder's path by a
    # converging flow while the intruder moves at 1 m/s: many frictional contacts
    atoms = squeezed_mixture(intruder_velocity=1.0)
    n_steps = 3000
    ref, ours, samples = both(atoms, n_steps, velocity=1.0, sample_every=1, inertia=inertia)
    fx_ref = ref.intruder_force[1:, 0]
    assert np.count_nonzero(fx_ref) > 300  # the intruder was in contact for many steps
    scale = np.max(np.abs(fx_ref))
    # before chaos separates the two codes, the drag agrees to near round-off at every step
    np.testing.assert_allclose(samples["intruder_fx"], fx_ref, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(ours["position"], ref.frames["position"][-1], rtol=0, atol=1e-12)
    assert_close(ours["velocity"], ref.frames["velocity"][-1], rel=1e-8, what="velocity")
