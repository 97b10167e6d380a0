"""Tests of jaxgran.lammps_data (data files) and jaxgran.lammps (deck, runner, parsers)."""

from __future__ import annotations

import numpy as np
import pytest

from jaxgran.lammps import (
    LammpsModel,
    input_deck,
    lammps_available,
    mpirun_command,
    parse_loop_time,
    run_lammps,
)
from jaxgran.lammps_data import (
    TYPE_DISK,
    TYPE_INTRUDER,
    TYPE_LOBE,
    TYPE_WALL,
    AtomData,
    atom_masses,
    dumbbell_pairs,
    lammps_density,
    read_data,
    write_data,
)

RHO_A = 20.0
PAPER = {"kn": 2e9, "kt": 2.456e9, "gamma_n": 8e6, "gamma_t": 8e6, "mu": 0.5, "dt": 2e-6}

needs_lammps = [
    pytest.mark.lammps,
    pytest.mark.skipif(not lammps_available(),
                       reason="LAMMPS `lmp` (pip install 'lammps[mpi]') not found or does not "
                              "start"),
]


def lammps_test(f):
    for m in needs_lammps:
        f = m(f)
    return f


def tiny_system(velocities: bool = True) -> AtomData:
    """Three disks, one dumbbell (touching lobes), one intruder, four wall disks."""
    lobe = 0.0071
    rows = [
        # id type mol x y d
        (1, TYPE_DISK, 1, 0.0123456789012345, 0.0201, 0.0101),
        (2, TYPE_DISK, 2, -0.061, 0.03, 0.0093),
        (3, TYPE_DISK, 3, 0.15, -0.021, 0.0108),
        (4, TYPE_LOBE, 4, 0.06, 0.0, lobe),
        (5, TYPE_LOBE, 4, 0.06 + lobe * np.cos(0.3), lobe * np.sin(0.3), lobe),
        (6, TYPE_INTRUDER, 5, -0.1, 0.0, 0.05),
        (7, TYPE_WALL, 6, -0.01, -0.09, 0.01),
        (8, TYPE_WALL, 7, 0.0, -0.09, 0.01),
        (9, TYPE_WALL, 8, 0.0, 0.09, 0.01),
        (10, TYPE_WALL, 9, 0.01, 0.09, 0.01),
    ]
    ids, types, mol, x, y, d = (np.array(c) for c in zip(*rows, strict=True))
    n = len(rows)
    vel = np.zeros((n, 2))
    om = np.zeros(n)
    if velocities:
        vel[0] = [0.1, -0.2 / 3.0]
        vel[1] = [1e-7, 0.3]
        vel[2] = [-0.25, 0.125]
        om[0] = 3.14159
        om[2] = -1.0 / 7.0
    return AtomData(ids=ids.astype(np.int64), types=types.astype(np.int64),
                    molecule=mol.astype(np.int64), position=np.stack([x, y], 1).astype(float),
                    diameter=d.astype(float), velocity=vel, omega=om,
                    box=(-0.2, 0.2, -0.1, 0.1))


def assert_same_atoms(a: AtomData, b: AtomData, image=True):
    np.testing.assert_array_equal(a.ids, b.ids)
    np.testing.assert_array_equal(a.types, b.types)
    np.testing.assert_array_equal(a.molecule, b.molecule)
    np.testing.assert_array_equal(a.position, b.position)
    np.testing.assert_array_equal(a.diameter, b.diameter)
    np.testing.assert_array_equal(a.velocity, b.velocity)
    np.testing.assert_array_equal(a.omega, b.omega)
    assert a.box == b.box
    if image:
        ia = np.zeros((a.n_atoms, 2), int) if a.image is None else a.image
        ib = np.zeros((b.n_atoms, 2), int) if b.image is None else b.image
        np.testing.assert_array_equal(ia, ib)


# --------------------------------------------------------------------------------------------
# data files, no LAMMPS needed


def test_write_read_roundtrip_exact(tmp_path):
    atoms = tiny_system()
    p = tmp_path / "a.data"
    write_data(p, atoms)
    back = read_data(p)
    assert_same_atoms(atoms, back)
    assert back.image is not None  # the writer always writes image flags
    # a second write of what was read is byte-identical
    q = tmp_path / "b.data"
    write_data(q, back)
    assert p.read_bytes() == q.read_bytes()


def test_density_column_gives_2d_mass(tmp_path):
    atoms = tiny_system()
    rho = lammps_density(atoms.diameter, RHO_A)
    r = atoms.diameter / 2
    np.testing.assert_allclose(4.0 / 3.0 * np.pi * r**3 * rho, atom_masses(atoms, RHO_A),
                               rtol=1e-15)


def test_reader_accepts_lammps_style_file(tmp_path):
    text = """LAMMPS data file via write_data, version 22 Jul 2025, timestep = 0, units = si

3 atoms
4 atom types
0 bonds
0 bond types

-0.1 0.1 xlo xhi
-0.1 0.1 ylo yhi
-0.5 0.5 zlo zhi

Masses

1 0
2 0
3 0
4 0

Atoms # hybrid

3 2 0.037 0.03 0 0.007 4285.714285714285 2 0 0 0
1 1 0.0123 0.02 0 0.01 3000.000000000001 1 -1 0 0
2 2 0.03 0.03 0 0.007 4285.714285714285 2 0 0 0

Velocities

2 0 0 0 0 0 0
1 0.1 0.2 0 0 0 3
3 0 0 0 0 0 0
"""
    p = tmp_path / "lmp.data"
    p.write_text(text)
    a = read_data(p)
    np.testing.assert_array_equal(a.ids, [1, 2, 3])
    np.testing.assert_array_equal(a.types, [1, 2, 2])
    np.testing.assert_array_equal(a.molecule, [1, 2, 2])
    np.testing.assert_array_equal(a.position, [[0.0123, 0.02], [0.03, 0.03], [0.037, 0.03]])
    np.testing.assert_array_equal(a.velocity, [[0.1, 0.2], [0, 0], [0, 0]])
    np.testing.assert_array_equal(a.omega, [3, 0, 0])
    np.testing.assert_array_equal(a.image, [[-1, 0], [0, 0], [0, 0]])
    assert a.box == (-0.1, 0.1, -0.1, 0.1)

    # without image flags and without Velocities
    no_img = (text.split("Velocities")[0].replace(" 1 -1 0 0\n", " 1\n")
              .replace(" 2 0 0 0\n", " 2\n"))
    p.write_text(no_img)
    b = read_data(p)
    assert b.image is None
    np.testing.assert_array_equal(b.velocity, np.zeros((3, 2)))


def _file_with(tmp_path, atoms_lines: str, n: int) -> str:
    p = tmp_path / "bad.data"
    p.write_text(f"title\n\n{n} atoms\n4 atom types\n-1 1 xlo xhi\n-1 1 ylo yhi\n"
                 f"-0.5 0.5 zlo zhi\n\nAtoms # hybrid\n\n{atoms_lines}\n")
    return str(p)


@pytest.mark.parametrize("lines,n,pattern", [
    ("1 5 0 0 0 0.01 1 1", 1, r"atom 1 has unknown atom type 5"),
    ("1 2 0 0 0 0.01 1 1", 1, r"atom 1 is a dumbbell lobe .* no other atom shares"),
    ("1 2 0 0 0 0.01 1 1\n2 2 0.1 0 0 0.01 1 1\n3 2 0.2 0 0 0.01 1 1", 3,
     r"molecule id 1 is shared by 3 atoms"),
    ("1 1 0 0 0 0.01 1 7\n2 2 0.1 0 0 0.01 1 7", 2,
     r"molecule id 7 is shared by 2 atoms .*atom 1 \(disk\)"),
    ("1 1 0 0 0 0.01 1 1\n1 1 0.1 0 0 0.01 1 2", 2, r"atom id 1 appears more than once"),
    # molecule 0 is LAMMPS's "no molecule": never a lobe's; negative ids are no molecule id
    ("1 2 0 0 0 0.01 1 0\n2 2 0.1 0 0 0.01 1 0", 2,
     r"atom 1 is a dumbbell lobe \(type 2\) with molecule id 0"),
    ("1 1 0 0 0 0.01 1 -3", 1, r"atom 1 has molecule id -3"),
    ("1 1 0 0 0.2 0.01 1 1", 1, r"atom 1 has z = 0.2"),
    ("1 1 0 0 0 0 1 1", 1, r"atom 1 has diameter 0.0"),
    ("1 1 0 0 0 0.01 1 1", 2, r"header says 2 atoms but the Atoms section has 1"),
    ("1 1 0 0 0.01 1 1", 1, r"7 columns, expected 8 or 11"),
])
def test_reader_rejects_bad_files(tmp_path, lines, n, pattern):
    path = _file_with(tmp_path, lines, n)
    with pytest.raises(ValueError, match=pattern) as e:
        read_data(path)
    assert path in str(e.value)


def test_reader_accepts_molecule_id_zero_for_single_atoms(tmp_path):
    # LAMMPS's create_atoms gives every atom molecule 0; lobes still pair by their own id
    path = _file_with(tmp_path, "1 1 0 0 0 0.01 1 0\n2 4 0.1 0 0 0.01 1 0\n3 3 0.3 0 0 0.02 1 0"
                      "\n4 2 -0.2 0 0 0.007 1 5\n5 2 -0.21 0 0 0.007 1 5\n6 1 0.5 0 0 0.01 1 0",
                      6)
    atoms = read_data(path)
    np.testing.assert_array_equal(atoms.molecule, [0, 0, 0, 5, 5, 0])
    np.testing.assert_array_equal(dumbbell_pairs(atoms), [[3, 4]])


def test_reader_rejects_other_atom_style(tmp_path):
    p = tmp_path / "sphere.data"
    p.write_text("t\n\n1 atoms\n1 atom types\n-1 1 xlo xhi\n-1 1 ylo yhi\n-0.5 0.5 zlo zhi\n\n"
                 "Atoms # sphere\n\n1 1 0.01 1 0 0 0\n")
    with pytest.raises(ValueError, match="hybrid sphere molecular"):
        read_data(p)


def test_writer_keeps_dumbbell_across_periodic_boundary(tmp_path):
    atoms = tiny_system()
    pos = atoms.position.copy()
    # put lobe 2 (row 4) just across the periodic x boundary from lobe 1 (row 3)
    pos[3] = [0.1965, 0.0]
    pos[4] = [0.1965 + 0.0071 - 0.4, 0.0]
    a = atoms.replace(position=pos)
    p = tmp_path / "wrap.data"
    write_data(p, a)
    b = read_data(p)
    np.testing.assert_array_equal(b.image[4], [1, 0])
    np.testing.assert_array_equal(b.image[3], [0, 0])


def test_model_and_deck_validation(tmp_path):
    with pytest.raises(ValueError, match="inertia"):
        LammpsModel(**PAPER, inertia="cylinder")
    with pytest.raises(ValueError, match="dt"):
        LammpsModel(**{**PAPER, "dt": 0.0})
    m = LammpsModel(**PAPER, inertia="disk", intruder_velocity=0.25)
    with pytest.raises(ValueError, match="infile"):
        input_deck(m, "data.lmp", 10, 5)
    deck = input_deck(m, "data.lmp", 10, 5, rigid_infile="rb.txt")
    order = [ln.split()[1] for ln in deck.splitlines() if ln.startswith("fix ")]
    assert order == ["integrate_disks", "integrate_lobes", "move_intruder", "freeze_walls",
                     "two_d", "intruder_force_out"]
    assert "nve/sphere disc" in deck and "rigid/small molecule infile rb.txt" in deck
    assert "gran/hertz/history 2000000000.0 2456000000.0 8000000.0 8000000.0 0.5 1" in deck
    assert "move linear 0.25 0.0 0.0" in deck
    assert "boundary        p f p" in deck
    assert "p p p" in input_deck(LammpsModel(**PAPER, periodic_y=True), "d", 1, None)


def test_parse_loop_time():
    log = "x\nLoop time of 2.13e-06 on 1 procs for 0 steps with 6 atoms\n" \
          "Loop time of 1.5 on 4 procs for 100 steps with 6 atoms\n"
    assert parse_loop_time(log) == 1.5


# --------------------------------------------------------------------------------------------
# against LAMMPS


@lammps_test
def test_lammps_reads_what_we_write(tmp_path):
    atoms = tiny_system()
    model = LammpsModel(**PAPER, areal_density=RHO_A)
    # write_data before `run` (after init, before setup: rigid/small's setup would reset the
    # lobe velocities to the body's), then run 0 and dump the per-atom masses
    res = run_lammps(atoms, model, 0, dump_every=1, workdir=tmp_path / "a",
                     extra_commands=["write_data lammps_out.data"],
                     extra_dump_columns=("mass", "diameter"))
    back = read_data(tmp_path / "a" / "lammps_out.data")
    assert back.n_atoms == atoms.n_atoms
    assert_same_atoms(atoms, back)

    # masses after set density/disc are the 2D ones
    mass = res.frames["mass"][0]
    np.testing.assert_allclose(mass, RHO_A * np.pi * atoms.diameter**2 / 4, rtol=1e-14, atol=0)
    np.testing.assert_array_equal(res.frames["diameter"][0], atoms.diameter)
    np.testing.assert_array_equal(res.steps, [0])
    np.testing.assert_array_equal(res.frames["position"][0], atoms.position)


@lammps_test
def test_lammps_jaxgran_lammps_roundtrip_is_exact(tmp_path):
    atoms = tiny_system()
    model = LammpsModel(**PAPER)
    run_lammps(atoms, model, 0, workdir=tmp_path / "a",
               extra_commands=["write_data lammps_a.data"])
    first = tmp_path / "a" / "lammps_a.data"
    mid = read_data(first)                       # LAMMPS -> jaxgran
    run_lammps(mid, model, 0, workdir=tmp_path / "b",   # jaxgran -> LAMMPS
               extra_commands=["write_data lammps_b.data"])
    second = tmp_path / "b" / "lammps_b.data"
    assert_same_atoms(mid, read_data(second))
    assert first.read_bytes() == second.read_bytes()


@lammps_test
def test_two_disk_head_on_collision():
    d, v0 = 0.01, 0.1
    n = 2
    atoms = AtomData(ids=np.array([1, 2]), types=np.array([TYPE_DISK, TYPE_DISK]),
                     molecule=np.array([1, 2]),
                     position=np.array([[-0.00501, 0.0], [0.00501, 0.0]]),
                     diameter=np.full(n, d), velocity=np.array([[v0, 0.0], [-v0, 0.0]]),
                     omega=np.zeros(n), box=(-0.05, 0.05, -0.05, 0.05))
    model = LammpsModel(**PAPER)
    res = run_lammps(atoms, model, 300, dump_every=10)
    assert res.intruder_force is None
    np.testing.assert_array_equal(res.steps, np.arange(0, 301, 10))
    pos, vel, f = res.frames["position"], res.frames["velocity"], res.frames["force"]
    assert pos.shape == (31, 2, 2) and vel.shape == (31, 2, 2) and f.shape == (31, 2, 2)
    # symmetric, head on: equal and opposite forces, no y motion, no spin
    np.testing.assert_allclose(f[:, 0], -f[:, 1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(vel[:, 0], -vel[:, 1], rtol=0, atol=1e-12)
    assert np.all(pos[..., 1] == 0.0) and np.all(res.frames["omega"] == 0)
    assert np.all(res.frames["torque"] == 0)
    # they touched (repulsive force), bounced, and left with less speed than they came with
    assert f[:, 0, 0].min() < -1.0
    v_end = vel[-1, 0, 0]
    assert -v0 < v_end < 0 and f[-1, 0, 0] == 0.0
    assert pos[-1, 1, 0] - pos[-1, 0, 0] > d
    assert res.wall_time_s >= 0


@lammps_test
def test_intruder_force_is_recorded_every_step(tmp_path):
    V, D, d = 0.1, 0.05, 0.01
    atoms = AtomData(ids=np.array([1, 2]), types=np.array([TYPE_INTRUDER, TYPE_DISK]),
                     molecule=np.array([1, 2]),
                     position=np.array([[0.0, 0.0],
                                        [np.sqrt((D / 2 + d / 2 + 1e-6) ** 2 - 0.002**2), 0.002]]),
                     diameter=np.array([D, d]), velocity=np.array([[V, 0.0], [0.0, 0.0]]),
                     omega=np.zeros(2), box=(-0.1, 0.1, -0.1, 0.1))
    n_steps = 100
    model = LammpsModel(**PAPER, intruder_velocity=V)
    res = run_lammps(atoms, model, n_steps, dump_every=1)
    F = res.intruder_force
    assert F.shape == (n_steps + 1, 2)
    np.testing.assert_array_equal(F[0], [0.0, 0.0])       # a gap at step 0
    assert F[:, 0].min() < 0                               # the disk pushes back on it
    # only two atoms: the force on the intruder is minus the force on the disk, every step
    np.testing.assert_allclose(F, -res.frames["force"][:, 1], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(F, res.frames["force"][:, 0])
    # fix move linear: x = x0 + V*(step*dt), v = V, no spin
    k = res.steps.astype(float)
    np.testing.assert_array_equal(res.frames["position"][:, 0, 0], 0.0 + V * (k * PAPER["dt"]))
    np.testing.assert_array_equal(res.frames["velocity"][1:, 0], np.tile([V, 0.0], (n_steps, 1)))
    assert np.all(res.frames["omega"][:, 0] == 0)
    # friction spins the disk
    assert abs(res.frames["omega"][-1, 1]) > 0


@lammps_test
def test_dumbbell_inertia_disk_vs_sphere():
    lobe, w = 0.007, 10.0
    atoms = AtomData(ids=np.array([1, 2]), types=np.array([TYPE_LOBE, TYPE_LOBE]),
                     molecule=np.array([1, 1]), position=np.array([[-lobe / 2, 0], [lobe / 2, 0]]),
                     diameter=np.full(2, lobe),
                     velocity=np.array([[0, -w * lobe / 2], [0, w * lobe / 2]]),
                     omega=np.full(2, w), box=(-0.1, 0.1, -0.1, 0.1))
    m = RHO_A * np.pi * lobe**2 / 4
    r = lobe / 2
    for inertia, k in (("sphere", 0.4), ("disk", 0.5)):
        res = run_lammps(atoms, LammpsModel(**PAPER, inertia=inertia), 2, dump_every=2,
                         extra_commands=[
                             "compute rl lobes rigid/local integrate_lobes inertiaz",
                             "compute iz lobes reduce sum c_rl inputs local",
                             "variable iz equal c_iz",
                             "fix piz all print 2 'IZ ${iz}'"])
        line = [ln for ln in res.log.splitlines() if ln.startswith("IZ ")][-1]
        np.testing.assert_allclose(float(line.split()[1]), 2 * k * m * r * r + 2 * m * r * r,
                                   rtol=1e-12)
        # a free rigid rotation keeps its spin
        np.testing.assert_allclose(res.frames["omega"], w, rtol=1e-12)


@lammps_test
@pytest.mark.skipif(mpirun_command() is None, reason="no mpirun")
def test_mpi_run_matches_serial():
    atoms = tiny_system()
    model = LammpsModel(**PAPER, intruder_velocity=0.2)
    a = run_lammps(atoms, model, 50, dump_every=50, nprocs=1)
    b = run_lammps(atoms, model, 50, dump_every=50, nprocs=2)
    assert b.nprocs == 2 and "on 2 procs" in b.log
    np.testing.assert_allclose(b.frames["position"], a.frames["position"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(b.intruder_force, a.intruder_force, rtol=1e-12, atol=1e-12)


@lammps_test
def test_lammps_error_is_reported():
    with pytest.raises(RuntimeError, match="ERROR") as e:
        run_lammps(tiny_system(), LammpsModel(**PAPER), 1, extra_commands=["not_a_command 1"])
    assert "not_a_command" in str(e.value)
