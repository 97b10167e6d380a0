"""Packings made by jaxgran (random insertion) against LAMMPS's own reading and writing.

tests/test_lammps_io.py checks the data-file conventions on a hand-made ten-atom system run
through :func:`jaxgran.lammps.run_lammps` (with the whole model deck). These tests use a real
packing (about 1400 atoms, lobes sticking out of the periodic box) and a bare deck that only
reads and writes, so that nothing but LAMMPS's ``read_data``, ``set`` and ``write_*`` acts on
the atoms:

* (a) what jaxgran writes reads in LAMMPS with the same atoms, molecule ids, types, diameters,
  positions and 2D masses (both from the file's density column and after ``set density/disc``);
* (b) LAMMPS -> jaxgran -> LAMMPS gives the same atom data, number for number.

Found on the way (LAMMPS 22 Jul 2025): LAMMPS's ``write_data`` prints per-atom scalars
(diameter, density) with 16 significant digits (``{:.16}`` in ``AtomVec::write_data``) and only
per-atom vectors (x, v, omega) round-trip; so a full-precision diameter comes back from a
LAMMPS-written file up to 1 ulp off, and since jaxgran recomputes the density column from the
diameter, the density column of a first LAMMPS round trip may differ in its last digit. Also,
LAMMPS cannot read back its own ``write_data`` file of this atom style unless per-type masses
were set (its ``Masses`` section is all zeros: "Invalid mass value 0"); jaxgran's files have no
``Masses`` section and read fine.
"""

from __future__ import annotations

import os
import subprocess

import numpy as np
import pytest

from jaxgran.lammps import lammps_available, lammps_command, parse_dump
from jaxgran.lammps_data import TYPE_DISK, TYPE_LOBE, read_data, write_data
from jaxgran.packing import random_insertion

pytestmark = [
    pytest.mark.lammps,
    pytest.mark.skipif(not lammps_available(),
                       reason="LAMMPS `lmp` (pip install 'lammps[mpi]') not found or does not "
                              "start"),
]

RHO_A = 20.0
EPS = np.finfo(np.float64).eps

#: the first lines of every deck: the data files' atom style (docs/model.md), 2D, x periodic, walls
#: in y
DECK_HEAD = """units           si
dimension       2
atom_style      hybrid sphere molecular
boundary        p f p
atom_modify     map array
"""
DUMP_COLUMNS = "id type mol mass diameter x y xu yu ix iy"


@pytest.fixture(scope="module")
def packing():
    """A random-insertion packing with some atom centres outside the periodic box in x.

    Random insertion itself may leave lobe centres up to a lobe radius beyond the box (it
    keeps the dumbbell centre inside); to have the case whatever it does, three disks near
    x = xhi are also moved to their periodic image one box length to the left (x - lx, exact
    here). LAMMPS wraps such atoms on reading and counts them in the image flags.
    """
    atoms = random_insertion(lx=0.4, h=0.2, phi=0.43, dumbbell_fraction=0.5, seed=3)
    xlo, xhi = atoms.box[:2]
    pos = atoms.position.copy()
    disks = np.flatnonzero(atoms.types == TYPE_DISK)
    moved = disks[np.argsort(-pos[disks, 0])[:3]]
    assert np.all(pos[moved, 0] > 0.5 * xhi)
    pos[moved, 0] -= xhi - xlo
    atoms = atoms.replace(position=pos)
    assert np.sum(atoms.position[:, 0] < xlo) >= 3
    return atoms


def run_deck(workdir, body: str, timeout: float = 120.0) -> str:
    """Run DECK_HEAD + body with `lmp` in workdir; return the log (raise with its tail)."""
    os.makedirs(workdir, exist_ok=True)
    with open(os.path.join(workdir, "in.lmp"), "w") as fh:
        fh.write(DECK_HEAD + body)
    proc = subprocess.run([lammps_command(), "-in", "in.lmp", "-log", "log.lammps", "-screen",
                           "none", "-nocite"], cwd=workdir, capture_output=True, text=True,
                          timeout=timeout, check=False, stdin=subprocess.DEVNULL,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    log_path = os.path.join(workdir, "log.lammps")
    log = open(log_path).read() if os.path.exists(log_path) else ""
    if proc.returncode != 0 or "ERROR" in log:
        tail = "\n".join((log or proc.stdout + proc.stderr).splitlines()[-30:])
        raise AssertionError(f"LAMMPS failed (status {proc.returncode}) in {workdir}:\n{tail}")
    return log


def dump_frame(path) -> dict:
    """The one frame of a `write_dump ... custom` file, columns sorted by atom id."""
    steps, ids, columns = parse_dump(path)
    assert steps.tolist() == [0]
    return {name: col[0] for name, col in columns.items()} | {"id": ids}


def parse_lammps_data(path) -> dict:
    """A data file's header numbers and its sections as {section: {atom id: row of numbers}}.

    Independent of jaxgran.lammps_data.read_data on purpose: every column is kept (the density
    column and the z / image-z columns that read_data drops), each token parsed with float().
    """
    with open(path) as fh:
        lines = fh.read().splitlines()
    out = {"header": {}, "sections": {}}
    current = None
    for line in lines[1:]:
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        if text[0].isalpha():
            current = text
            out["sections"][current] = {}
            continue
        toks = text.split()
        if current is None:
            # "1361 atoms", "-0.2 0.2 xlo xhi", ...: key = the words, value = the numbers
            words = [t for t in toks if t[0].isalpha()]
            nums = tuple(float(t) for t in toks if not t[0].isalpha())
            out["header"][" ".join(words)] = nums
        else:
            row = tuple(float(t) for t in toks)
            assert row[0] not in out["sections"][current], f"{path}: id {toks[0]} twice"
            out["sections"][current][row[0]] = row
    return out


def rows_bitwise_equal(a: dict, b: dict) -> bool:
    """Same keys and, per key, the same numbers compared with == (and the same signs of 0)."""
    if a.keys() != b.keys():
        return False
    return all(len(a[k]) == len(b[k]) and all(
        u == v and np.signbit(u) == np.signbit(v) for u, v in zip(a[k], b[k], strict=True))
        for k in a)


# --------------------------------------------------------------------------------------------
# (a) jaxgran -> LAMMPS


def test_lammps_reads_a_jaxgran_packing(tmp_path, packing):
    atoms = packing
    write_data(tmp_path / "packing.data", atoms, areal_density=RHO_A)
    run_deck(tmp_path, f"""read_data       packing.data
write_dump      all custom dump_file_density.txt {DUMP_COLUMNS} modify sort id format float %.17g
set             group all density/disc {RHO_A!r}
write_dump      all custom dump_disc.txt {DUMP_COLUMNS} modify sort id format float %.17g
write_data      lammps.data
""")
    from_file = dump_frame(tmp_path / "dump_file_density.txt")
    disc = dump_frame(tmp_path / "dump_disc.txt")
    n = atoms.n_atoms

    for lmp in (from_file, disc):
        assert lmp["id"].shape == (n,)
        np.testing.assert_array_equal(lmp["id"], atoms.ids)
        np.testing.assert_array_equal(lmp["type"], atoms.types)
        np.testing.assert_array_equal(lmp["mol"], atoms.molecule)
        # diameters: LAMMPS stores radius = 0.5 d and dumps 2 radius, both exact
        np.testing.assert_array_equal(lmp["diameter"], atoms.diameter)

    # molecule ids as LAMMPS has them: the two lobes of a dumbbell share one, every other atom
    # (disk, intruder, wall disk) has its own
    mol, types = from_file["mol"].astype(np.int64), from_file["type"].astype(np.int64)
    uniq, count = np.unique(mol, return_counts=True)
    shared = uniq[count == 2]
    assert set(count.tolist()) <= {1, 2}
    assert np.all(types[np.isin(mol, shared)] == TYPE_LOBE)
    assert np.all(~np.isin(mol[types == TYPE_LOBE], uniq[count == 1]))
    assert len(shared) == np.sum(types == TYPE_LOBE) // 2 > 0

    # masses rho_A pi r^2. Not bitwise: LAMMPS multiplies in another order (set density/disc:
    # pi*r*r*rho; read_data: 4*pi/3*r*r*r*rho with rho = 3 rho_A / (2 d) from our file) than
    # numpy's rho_A*pi*r**2, a handful of roundings each, so a few ulps (2 and 3 ulps seen).
    r = 0.5 * atoms.diameter
    mass_2d = RHO_A * np.pi * r**2
    np.testing.assert_allclose(disc["mass"], mass_2d, rtol=4 * EPS, atol=0)
    np.testing.assert_allclose(from_file["mass"], mass_2d, rtol=8 * EPS, atol=0)

    # positions: bitwise. y as written; x wrapped into [xlo, xhi) by read_data, which moves an
    # atom outside by exactly one box length (x -/+ lx is exact for |x| in [lx/2, lx]: Sterbenz)
    # and counts it in its image flag; so the unwrapped xu is the x we wrote, to the bit
    xlo, xhi = atoms.box[:2]
    x0, y0 = atoms.position[:, 0], atoms.position[:, 1]
    assert atoms.image is None
    expected_ix = (x0 >= xhi).astype(np.int64) - (x0 < xlo).astype(np.int64)
    for lmp in (from_file, disc):
        np.testing.assert_array_equal(lmp["y"], y0)
        np.testing.assert_array_equal(lmp["yu"], y0)
        np.testing.assert_array_equal(lmp["xu"], x0)
        np.testing.assert_array_equal(lmp["ix"], expected_ix)
        np.testing.assert_array_equal(lmp["iy"], 0)
        np.testing.assert_array_equal(lmp["x"], x0 - expected_ix * (xhi - xlo))
        assert np.all((lmp["x"] >= xlo) & (lmp["x"] < xhi))
    assert np.count_nonzero(expected_ix) >= 3

    # and what LAMMPS writes back reads in jaxgran as the same packing
    back = read_data(tmp_path / "lammps.data")
    np.testing.assert_array_equal(back.ids, atoms.ids)
    np.testing.assert_array_equal(back.types, atoms.types)
    np.testing.assert_array_equal(back.molecule, atoms.molecule)
    # LAMMPS's write_data prints per-atom scalars (diameter, density) with 16 significant
    # digits ({:.16} in AtomVec::write_data), not round-trip: a diameter comes back as the
    # double nearest its 16-digit decimal, 1 ulp off for some atoms (x, v, omega are vectors,
    # printed round-trip, and come back exact)
    assert_is_original_or_16_digits(back.diameter, atoms.diameter)
    np.testing.assert_array_equal(back.image, np.c_[expected_ix, np.zeros(n, np.int64)])
    np.testing.assert_array_equal(back.position[:, 0] + back.image[:, 0] * (xhi - xlo), x0)
    np.testing.assert_array_equal(back.position[:, 1], y0)
    np.testing.assert_array_equal(back.velocity, 0.0)
    np.testing.assert_array_equal(back.omega, 0.0)
    assert back.box[:2] == atoms.box[:2] and back.box[2:] == atoms.box[2:]


# --------------------------------------------------------------------------------------------
# (b) LAMMPS -> jaxgran -> LAMMPS


def sixteen_digits(values) -> np.ndarray:
    """Each double rounded to 16 significant digits and back: what LAMMPS's write_data keeps."""
    return np.array([float(f"{v:.16g}") for v in np.asarray(values, dtype=np.float64)])


def assert_is_original_or_16_digits(got, original):
    got, original = np.asarray(got), np.asarray(original)
    ok = (got == original) | (got == sixteen_digits(original))
    assert np.all(ok), f"{np.count_nonzero(~ok)} values neither as written nor 16-digit"


def lammps_jaxgran_lammps(tmp_path, atoms, density_disc: bool):
    """jaxgran writes `atoms`; LAMMPS reads and writes A; jaxgran reads A and writes it; LAMMPS
    reads that and writes B. Returns (parsed A, parsed B, jaxgran's read of A, path of B)."""
    set_disc = f"set             group all density/disc {RHO_A!r}\n" if density_disc else ""
    write_data(tmp_path / "packing.data", atoms, areal_density=RHO_A)
    run_deck(tmp_path / "a", f"read_data       ../packing.data\n{set_disc}"
                             "write_data      lammps_a.data\n")
    first = tmp_path / "a" / "lammps_a.data"
    mid = read_data(first)                                         # LAMMPS -> jaxgran
    write_data(tmp_path / "jaxgran.data", mid, areal_density=RHO_A)  # jaxgran -> LAMMPS
    run_deck(tmp_path / "b", f"read_data       ../jaxgran.data\n{set_disc}"
                             "write_data      lammps_b.data\n")
    second = tmp_path / "b" / "lammps_b.data"
    a, b = parse_lammps_data(first), parse_lammps_data(second)
    assert a["header"]["atoms"] == b["header"]["atoms"] == (float(atoms.n_atoms),)
    for key in ("xlo xhi", "ylo yhi", "zlo zhi"):
        assert a["header"][key] == b["header"][key]
    assert set(a["sections"]) == set(b["sections"]) >= {"Atoms", "Velocities"}
    assert len(a["sections"]["Atoms"]) == atoms.n_atoms
    assert all(len(row) == 11 for row in a["sections"]["Atoms"].values())
    return a, b, mid, second


DENSITY_COLUMN = 6  # Atoms: id type x y z diameter density molecule ix iy iz


@pytest.mark.parametrize("density_disc", [False, True], ids=["file-density", "density-disc"])
def test_lammps_jaxgran_lammps_roundtrip_is_exact(tmp_path, packing, density_disc):
    """The two LAMMPS-written files hold the same numbers, every column of every atom.

    Compared as parsed numbers with == (and the sign of zero), not as text: two writers may
    spell one double differently. With `density_disc` both LAMMPS runs apply
    ``set group all density/disc`` (as jaxgran's LAMMPS deck does), which sets the masses and
    so the density column LAMMPS writes; without it the masses come from the density column.

    The packing's diameters are rounded to 16 significant digits first: LAMMPS writes
    diameters with 16 digits, so these are the diameters of any packing LAMMPS has read from a
    LAMMPS-written file. (With full-precision diameters see the next test.)
    """
    atoms = packing.replace(diameter=sixteen_digits(packing.diameter))
    a, b, mid, second = lammps_jaxgran_lammps(tmp_path, atoms, density_disc)
    atoms_a, atoms_b = a["sections"]["Atoms"], b["sections"]["Atoms"]
    assert rows_bitwise_equal(atoms_a, atoms_b)
    assert rows_bitwise_equal(a["sections"]["Velocities"], b["sections"]["Velocities"])
    for name in set(a["sections"]) - {"Atoms", "Velocities"}:   # Masses (all 0 here)
        assert a["sections"][name] == b["sections"][name]
    # the diameters went through LAMMPS unchanged, and the image flags LAMMPS gave the lobes
    # it wrapped survived the trip through jaxgran
    np.testing.assert_array_equal(mid.diameter, atoms.diameter)
    assert any(row[8] != 0 for row in atoms_b.values())
    # read by jaxgran, the two files are the same packing
    again = read_data(second)
    for field in ("ids", "types", "molecule", "position", "diameter", "velocity", "omega",
                  "image"):
        np.testing.assert_array_equal(getattr(again, field), getattr(mid, field))
    assert again.box == mid.box


@pytest.mark.parametrize("density_disc", [False, True], ids=["file-density", "density-disc"])
def test_roundtrip_with_full_precision_diameters(tmp_path, packing, density_disc):
    """Random insertion's diameters are full doubles; LAMMPS's first write_data rounds them to
    16 digits (and LAMMPS's masses in its first run came from the unrounded ones), so its
    density column in A and B may differ in the last digit. Everything else is still exact.
    """
    a, b, mid, _ = lammps_jaxgran_lammps(tmp_path, packing, density_disc)
    assert_is_original_or_16_digits(mid.diameter, packing.diameter)
    atoms_a, atoms_b = a["sections"]["Atoms"], b["sections"]["Atoms"]
    assert atoms_a.keys() == atoms_b.keys()
    for k in atoms_a:
        ra, rb = atoms_a[k], atoms_b[k]
        assert ra[:DENSITY_COLUMN] + ra[DENSITY_COLUMN + 1:] == \
            rb[:DENSITY_COLUMN] + rb[DENSITY_COLUMN + 1:], f"atom {k:.0f}"
        # the density LAMMPS derives from its mass, m / (4/3 pi r^3): masses a few ulps apart
        # (from d in run A, from its 16-digit rounding in run B), printed with 16 digits (a
        # step of up to 1e-15 relative); up to 5 ulps (8.9e-16) seen
        np.testing.assert_allclose(rb[DENSITY_COLUMN], ra[DENSITY_COLUMN], rtol=2e-15,
                                   atol=0, err_msg=f"atom {k:.0f}")
    assert rows_bitwise_equal(a["sections"]["Velocities"], b["sections"]["Velocities"])


# --------------------------------------------------------------------------------------------
# (c) a packing made in LAMMPS with its usual commands: single atoms at molecule id 0


def lammps_made_deck() -> str:
    """A box built with `create_atoms single` (so every atom has molecule id 0, LAMMPS's "no
    molecule"), two dumbbells paired afterwards with `set atom ... mol`, velocities set per
    atom (each dumbbell's lobes alike: a rigid motion), written with `write_data`.

    Wall disks at y = +-0.025 (ids 1-20), the intruder (21), a disk 0.2 mm ahead of it (22)
    moving into dumbbell 1 (23, 24), a free spinning disk (25) and dumbbell 2 (26, 27) 0.2 mm
    above a wall disk, moving into it: contacts of every kind within a few hundred steps.
    """
    a = float(np.cos(0.3) * 0.007), float(np.sin(0.3) * 0.007)
    walls = "\n".join(f"create_atoms    4 single {-0.045 + 0.01 * i!r} {y!r} 0 units box"
                      for y in (-0.025, 0.025) for i in range(10))
    atoms = [(3, 0.0, 0.0), (1, 0.0152, 0.0), (2, 0.024, 0.001),
             (2, 0.024 + a[0], 0.001 + a[1]), (1, -0.02, 0.01), (2, -0.025, -0.0163),
             (2, -0.018, -0.0163)]
    singles = "\n".join(f"create_atoms    {t} single {x!r} {y!r} 0 units box" for t, x, y in atoms)
    return f"""region          box block -0.05 0.05 -0.03 0.03 -0.5 0.5
create_box      4 box
{walls}
{singles}
set             type 1 diameter 0.01
set             type 2 diameter 0.007
set             type 3 diameter 0.02
set             type 4 diameter 0.01
set             type * density/disc {RHO_A!r}
set             atom 23*24 mol 1
set             atom 26*27 mol 2
set             atom 22 vx 0.3 vy 0.0
set             atom 23*24 vx -0.05 vy 0.02
set             atom 25 vx -0.2 vy 0.1 omega 0 0 40
set             atom 26*27 vx 0.0 vy -0.3
write_data      lammps_made.data
"""


def test_a_packing_made_in_lammps_loads_and_runs_as_in_lammps(tmp_path):
    import jaxgran as jg
    from jaxgran.lammps import LammpsModel, run_lammps

    run_deck(tmp_path, lammps_made_deck())
    atoms = read_data(tmp_path / "lammps_made.data")
    mol = dict(zip(atoms.ids.tolist(), atoms.molecule.tolist(), strict=True))
    assert {mol[k] for k in range(1, 23)} | {mol[25]} == {0}  # as create_atoms made them
    assert [mol[k] for k in (23, 24, 26, 27)] == [1, 1, 2, 2]
    system, state, layout = jg.from_atoms(atoms, RHO_A, "sphere", intruder_velocity=0.5)
    assert (system.n_disks, system.n_bodies, system.n_walls) == (2, 2, 20)
    # the lobes paired by their molecule id: rows n_disks + 2b, n_disks + 2b + 1
    lobes = layout.atom_ids[system.n_disks:system.n_disks + 4].tolist()
    assert sorted([lobes[0:2], lobes[2:4]]) == [[23, 24], [26, 27]]

    params = jg.ContactParams(mu=0.5)
    model = LammpsModel(kn=params.kn, kt=params.kt, gamma_n=params.gamma_n,
                        gamma_t=params.gamma_t, mu=0.5, dt=2e-6, inertia="sphere",
                        intruder_velocity=0.5)
    n_steps = 1500
    ref = run_lammps(atoms, model, n_steps, dump_every=n_steps)
    final, _, samples, _ = jg.simulate(state, system, params, 2e-6, n_steps,
                                       sample_every=n_steps)
    ours = jg.to_atoms(final, system, layout, atoms.box)
    np.testing.assert_array_equal(ours["ids"], ref.ids)
    theirs = {k: v[-1] for k, v in ref.frames.items()}
    # every grain was hit: the intruder pushed the disk into dumbbell 1, dumbbell 2 bounced
    moved = np.abs(theirs["velocity"] - atoms.velocity).max(axis=1)
    index = {k: i for i, k in enumerate(ref.ids.tolist())}
    assert all(moved[index[k]] > 0.01 for k in (22, 23, 24, 26, 27))
    for name in ("velocity", "omega"):
        scale = np.abs(theirs[name]).max()
        err = np.abs(ours[name] - theirs[name]).max() / scale
        assert err < 1e-8, f"{name}: relative difference {err:.3g}"  # the parity tests' bound
    np.testing.assert_allclose(ours["position"], theirs["position"], rtol=0,
                               atol=1e-12 * np.abs(theirs["position"]).max())
