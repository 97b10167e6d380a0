"""Per-particle stress (jaxgran.stress): an analytic Hertz check and LAMMPS's
`compute stress/atom NULL pair` on the same run."""

from __future__ import annotations

import functools
import os
import tempfile

import numpy as np
import pytest

import jaxgran as jg
from jaxgran import neighbors as nl
from jaxgran import stress
from jaxgran.lammps import LammpsModel, lammps_available, parse_dump, run_lammps
from jaxgran.lammps_data import TYPE_DISK, TYPE_INTRUDER, TYPE_LOBE, TYPE_WALL, AtomData
from jaxgran.state import replace
from jaxgran.systems import lattice_atoms

DT = 2e-6
N_STEPS = 50
V_INTRUDER = 2.0
MU = 0.5

needs_lammps = [
    pytest.mark.lammps,
    pytest.mark.skipif(not lammps_available(), reason="LAMMPS unavailable"),
]


# --------------------------------------------------------------------------------------------
# analytic: overlapping disks at rest


def test_overlapping_disks_at_rest_give_the_hertz_tensor():
    # pairs at rest, each with a known overlap xi and direction n: the force is the Hertz
    # spring F = k_n xi sqrt(xi R), R = r_i r_j / (r_i + r_j), and both partners get
    # S = -(1/2) F d n (x) n (d = r_i + r_j - xi), divided by their own area
    xi, d_disk = 2e-4, 0.01
    rows = []  # (type, mol, x, y, diameter)

    def add(kind, x, y, diameter, mol=None):
        rows.append((kind, len(rows) + 1 if mol is None else mol, x, y, diameter))
        return len(rows) - 1

    expected = []  # (row a, row b, direction angle, r_a, r_b)
    # 1. two disks across the periodic x boundary, oblique
    theta = 0.5
    sep = d_disk - xi
    a = add(TYPE_DISK, 0.0495, 0.0, d_disk)
    bx = 0.0495 + sep * np.cos(theta) - 0.1  # wrapped into [-0.05, 0.05)
    b = add(TYPE_DISK, bx, sep * np.sin(theta), d_disk)
    expected.append((a, b, theta, 0.005, 0.005))
    # 2. a disk against the intruder (D = 0.02)
    phi = 2.0
    c = add(TYPE_DISK, (0.015 - xi) * np.cos(phi), (0.015 - xi) * np.sin(phi), d_disk)
    i = add(TYPE_INTRUDER, 0.0, 0.0, 0.02)
    expected.append((i, c, phi, 0.01, 0.005))
    # 3. a disk on a wall disk
    psi = 1.2
    w = add(TYPE_WALL, 0.02, -0.04, 0.01)
    e = add(TYPE_DISK, 0.02 + sep * np.cos(psi), -0.04 + sep * np.sin(psi), d_disk)
    expected.append((w, e, psi, 0.005, 0.005))
    # 4. a disk on the lobe of a dumbbell
    d_lobe = 0.007
    l1 = add(TYPE_LOBE, -0.025, -0.02, d_lobe)
    l2 = add(TYPE_LOBE, -0.025 + d_lobe, -0.02, d_lobe, mol=rows[l1][1])
    sep_l = 0.5 * (d_lobe + d_disk) - xi
    f = add(TYPE_DISK, rows[l2][2] + sep_l * np.cos(-0.3), -0.02 + sep_l * np.sin(-0.3),
            d_disk)
    expected.append((l2, f, -0.3, 0.0035, 0.005))

    arr = np.array(rows, dtype=float)
    n = len(rows)
    atoms = AtomData(ids=np.arange(1, n + 1), types=arr[:, 0].astype(int),
                     molecule=arr[:, 1].astype(int), position=arr[:, 2:4], diameter=arr[:, 4],
                     velocity=np.zeros((n, 2)), omega=np.zeros(n),
                     box=(-0.05, 0.05, -0.05, 0.05))
    system, state, layout = jg.from_atoms(atoms)
    lists = nl.allocate(state, system, skin=0.001)
    state = replace(state, springs=nl.empty_springs(lists))
    params = jg.ContactParams(mu=MU)
    out = stress.per_particle_stress_jit(state, system, lists, params, DT)
    virial = stress.per_particle_virial_jit(state, system, lists, params, DT)

    # per atom id: our rows are [disks, lobes, walls] + the intruder apart
    by_id = {int(k): np.asarray(out["grain"])[r] for r, k in enumerate(layout.atom_ids)}
    by_id[layout.intruder_id] = np.asarray(out["intruder"])
    s_by_id = {int(k): np.asarray(virial["grain"])[r] for r, k in enumerate(layout.atom_ids)}
    s_by_id[layout.intruder_id] = np.asarray(virial["intruder"])
    kn = params.kn
    seen = set()
    for ra, rb, angle, r_a, r_b in expected:
        overlap = xi
        reduced = r_a * r_b / (r_a + r_b)
        force = kn * overlap * np.sqrt(overlap * reduced)
        dist = r_a + r_b - overlap
        nvec = np.array([np.cos(angle), np.sin(angle)])
        s_pair = -0.5 * force * dist * np.outer(nvec, nvec)
        for row, radius in ((ra, r_a), (rb, r_b)):
            atom_id = row + 1
            seen.add(atom_id)
            area = np.pi * radius**2
            np.testing.assert_allclose(s_by_id[atom_id], s_pair, rtol=1e-12, atol=0)
            np.testing.assert_allclose(by_id[atom_id], s_pair / area, rtol=1e-12, atol=0)
            # docs/observables.md: sigma = (1/(4A)) r_ij . F_ij, positive in compression
            sigma = float(stress.pressure_like(by_id[atom_id]))
            np.testing.assert_allclose(sigma, force * dist / (4 * area), rtol=1e-12)
            assert sigma > 0
    # every other atom (the first lobe, the lone partner-less rows) has no stress
    for atom_id, t in by_id.items():
        if atom_id not in seen:
            assert np.all(t == 0), atom_id


def test_pressure_like_is_minus_half_the_trace():
    t = np.array([[[-3.0, 1.0], [0.5, -5.0]], [[2.0, 0.0], [0.0, 4.0]]])
    np.testing.assert_array_equal(np.asarray(stress.pressure_like(t)), [4.0, -3.0])


# --------------------------------------------------------------------------------------------
# against LAMMPS


def dense_atoms() -> AtomData:
    """~450 atoms: a jammed lattice (every neighbour pair overlaps by up to 1.5e-4 m) of disks
    and dumbbells whose lobes are disk-sized, wall disks under the outer rows and pushed into them,
    random velocities, spinning rigid dumbbells, and an intruder moving at 2 m/s into it: every
    kind of contact (disk, lobe, wall, intruder), sticking and sliding, within a few steps."""
    atoms = lattice_atoms(lx=0.199, h=0.096145, spacing=0.98, speed=0.05, dumbbell_fraction=0.5,
                          intruder_diameter=0.03, intruder_velocity=V_INTRUDER, seed=3,
                          polydispersity=0.01, lobe_diameter=0.01)
    rng = np.random.default_rng(1)
    types = atoms.types
    omega = rng.uniform(-5.0, 5.0, atoms.n_atoms)
    omega[(types == TYPE_WALL) | (types == TYPE_INTRUDER)] = 0.0
    vel = atoms.velocity.copy()
    pos = atoms.position.copy()
    # wall disks under the grains of the outer rows (same period along x) and 1.5e-4 m inwards
    walls = types == TYPE_WALL
    lx = atoms.box[1] - atoms.box[0]
    period = lx / np.count_nonzero(walls & (pos[:, 1] < 0))
    grains = (types == TYPE_DISK) & (pos[:, 1] == pos[types == TYPE_DISK, 1].min())
    shift = np.mod(pos[grains, 0][0] - pos[walls, 0].min(), period)
    pos[walls, 0] = atoms.box[0] + np.mod(pos[walls, 0] + shift - atoms.box[0], lx)
    pos[walls, 1] -= 1.5e-4 * np.sign(pos[walls, 1])
    # dumbbells spinning rigidly: both lobes with the body's spin and v = V + w z x lever
    lobes = np.flatnonzero(types == TYPE_LOBE)
    first, second = lobes[0::2], lobes[1::2]
    omega[second] = omega[first]
    com = 0.5 * (pos[first] + pos[second])
    v_body = vel[first].copy()
    for rows in (first, second):
        lever = pos[rows] - com
        vel[rows] = v_body + omega[first, None] * np.stack([-lever[:, 1], lever[:, 0]], -1)
    return atoms.replace(position=pos, velocity=vel, omega=omega)


@functools.lru_cache(maxsize=1)
def dense_run():
    """jaxgran on `dense_atoms` (LAMMPS's sphere inertia): `{step: (state, lists)}` for the
    state after the setup evaluation (step 0) and after N_STEPS steps, plus the system,
    layout, params and atoms. Cached: test_trajectory.py reuses it."""
    atoms = dense_atoms()
    params = jg.ContactParams(mu=MU)
    system, state, layout = jg.from_atoms(atoms, inertia="sphere",
                                          intruder_velocity=V_INTRUDER)
    s0, lists0, _, _ = jg.simulate(state, system, params, DT, 0)
    s1, lists1, _, _ = jg.simulate(s0, system, params, DT, N_STEPS, sample_every=10,
                                   lists=lists0)
    return dict(atoms=atoms, system=system, layout=layout, params=params,
                states={0: (s0, lists0), N_STEPS: (s1, lists1)})


def lammps_model(params) -> LammpsModel:
    return LammpsModel(kn=params.kn, kt=params.kt, gamma_n=params.gamma_n,
                       gamma_t=params.gamma_t, mu=params.mu, dt=DT, inertia="sphere",
                       intruder_velocity=V_INTRUDER)


def ours_by_id(run, step, half_step=None):
    """Our S_i `[N_atoms, 2, 2]` in atom-id order (intruder included)."""
    state, lists = run["states"][step]
    s = stress.per_particle_virial_jit(state, run["system"], lists, run["params"], DT,
                                       half_step=half_step)
    layout = run["layout"]
    ids = np.append(layout.atom_ids, layout.intruder_id)
    tensors = np.concatenate([np.asarray(s["grain"]), np.asarray(s["intruder"])[None]])
    order = np.argsort(ids)
    return ids[order], tensors[order]


def rel_err(ours, theirs):
    scale = np.max(np.abs(theirs))
    assert scale > 0
    return float(np.max(np.abs(ours - theirs)) / scale)


@pytest.mark.lammps
@pytest.mark.skipif(not lammps_available(), reason="LAMMPS unavailable")
def test_matches_lammps_stress_atom_pair():
    run = dense_run()
    atoms = run["atoms"]
    extra = [
        "compute spair all stress/atom NULL pair",
        "compute svirial all stress/atom NULL virial",
        "compute ppair all pressure NULL pair",
        f"fix pressure_out all ave/time {N_STEPS} 1 {N_STEPS} c_ppair c_ppair[1] c_ppair[2] "
        "c_ppair[4] file pressure.txt format ' %.17g'",
        f"dump sdump all custom {N_STEPS} stress.dump id type "
        + " ".join(f"c_spair[{k}]" for k in range(1, 7))
        + " c_svirial[1] c_svirial[2] c_svirial[4]",
        "dump_modify sdump sort id format float %.17g",
    ]
    with tempfile.TemporaryDirectory() as wd:
        run_lammps(atoms, lammps_model(run["params"]), N_STEPS, dump_every=None,
                   extra_commands=extra, workdir=wd, record_intruder_force=False)
        steps, ids, cols = parse_dump(os.path.join(wd, "stress.dump"))
        pressure = np.loadtxt(os.path.join(wd, "pressure.txt"), comments="#")
    np.testing.assert_array_equal(steps, [0, N_STEPS])
    types = cols["type"][0].astype(int)
    box = atoms.box
    box_area = (box[1] - box[0]) * (box[3] - box[2])
    for k, step in enumerate(steps):
        our_ids, ours = ours_by_id(run, int(step))
        np.testing.assert_array_equal(our_ids, ids)
        touched = np.any(ours != 0, axis=(1, 2))
        # every kind of particle has contacts at the compared steps (the intruder at the end)
        for kind in (TYPE_DISK, TYPE_LOBE, TYPE_WALL) + ((TYPE_INTRUDER,) if step else ()):
            assert np.any(touched & (types == kind)), (step, kind)
        lam = {c: cols[f"c_spair[{c}]"][k] for c in range(1, 7)}
        # LAMMPS's xx, yy, xy are our S[0,0], S[1,1], S[0,1]; to round-off
        for c, (a, b) in ((1, (0, 0)), (2, (1, 1)), (4, (0, 1))):
            assert rel_err(ours[:, a, b], lam[c]) < 1e-10, (step, c)
            intr = types == TYPE_INTRUDER
            if step:
                assert rel_err(ours[intr, a, b], lam[c][intr]) < 1e-10, (step, c)
        # in 2D the z components vanish; LAMMPS does not divide by any area: its numbers are
        # S_i itself (stress x area), not S_i / (pi r^2)
        for c in (3, 5, 6):
            assert np.all(lam[c] == 0)
        # the sum over atoms is LAMMPS's 2D pair pressure times the box area (x2 for the trace)
        p_scalar, pxx, pyy, pxy = pressure[k, 1:]
        np.testing.assert_allclose(-np.sum(ours[:, 0, 0] + ours[:, 1, 1]) / (2 * box_area),
                                   p_scalar, rtol=1e-10)
        np.testing.assert_allclose(
            [-np.sum(ours[:, 0, 0]), -np.sum(ours[:, 1, 1]), -np.sum(ours[:, 0, 1])],
            np.array([pxx, pyy, pxy]) * box_area, rtol=1e-10)
        # fix rigid/small's virial (`NULL virial` = pair + fix) changes only the lobes: why
        # the pair part alone is the contact stress
        for c in (1, 2, 4):
            diff = cols[f"c_svirial[{c}]"][k] - lam[c]
            assert np.all(diff[types != TYPE_LOBE] == 0)
        assert np.any(cols["c_svirial[2]"][k][types == TYPE_LOBE]
                      != lam[2][types == TYPE_LOBE])

    # the choice of velocities matters: the stored full-step velocities are not the forces'
    _, wrong = ours_by_id(run, N_STEPS, half_step=False)
    assert rel_err(wrong[:, 0, 0], cols["c_spair[1]"][1]) > 1e-8
