"""The homogeneity check (docs/packing.md): exact cell areas, known area fractions, a depleted band
caught, random packings passed."""

import numpy as np
import pytest

from jaxgran import homogeneity as hm
from jaxgran.lammps_data import TYPE_DISK, TYPE_INTRUDER, AtomData
from jaxgran.packing import random_insertion


def test_disk_rectangle_area_exact_cases():
    r = 0.3
    assert hm.disk_rectangle_area(0, 0, r, -1, 1, -1, 1) == pytest.approx(np.pi * r * r,
                                                                          rel=1e-14)
    # a quadrant, a half, a thin strip through the centre (2 r w - O(w^3))
    assert hm.disk_rectangle_area(0, 0, r, 0, 1, 0, 1) == pytest.approx(np.pi * r * r / 4,
                                                                        rel=1e-14)
    assert hm.disk_rectangle_area(0, 0, r, -1, 1, 0, 1) == pytest.approx(np.pi * r * r / 2,
                                                                         rel=1e-14)
    # circular segment beyond x = a: r^2 acos(a/r) - a sqrt(r^2 - a^2)
    a = 0.1
    segment = r * r * np.arccos(a / r) - a * np.sqrt(r * r - a * a)
    assert hm.disk_rectangle_area(0, 0, r, a, 1, -1, 1) == pytest.approx(segment, rel=1e-13)
    assert hm.disk_rectangle_area(0, 0, r, 0.4, 1, -1, 1) == 0.0


def test_cells_tile_every_disk_exactly():
    rng = np.random.default_rng(0)
    n = 300
    lx, h = 0.3, 0.1
    g = h - 0.005
    pos = np.column_stack([rng.uniform(-lx / 2, lx / 2, n), rng.uniform(-g + 0.006, g - 0.006,
                                                                        n)])
    d = rng.uniform(0.009, 0.011, n)
    atoms = AtomData(ids=np.arange(1, n + 1), types=np.full(n, TYPE_DISK),
                     molecule=np.arange(1, n + 1), position=pos, diameter=d,
                     velocity=np.zeros((n, 2)), omega=np.zeros(n),
                     box=(-lx / 2, lx / 2, -h - 0.01, h + 0.01))
    _, grain, free = hm.cell_areas(atoms, h)
    # disks crossing the periodic boundary are counted on both sides, nothing lost
    assert grain.sum() == pytest.approx(np.pi / 4 * np.sum(d * d), rel=1e-12)
    assert free.sum() == pytest.approx(lx * 2 * g, rel=1e-12)


def square_lattice(lx, h, spacing, d, with_intruder=False):
    g = h - 0.005
    xs = -lx / 2 + spacing * (np.arange(round(lx / spacing)) + 0.5)
    ys = -g + spacing * (np.arange(round(2 * g / spacing)) + 0.5)
    pos = np.array([(x, y) for y in ys for x in xs])
    types = np.full(len(pos), TYPE_DISK)
    diam = np.full(len(pos), d)
    if with_intruder:
        keep = np.hypot(pos[:, 0], pos[:, 1]) > 0.02 + d / 2
        pos, types, diam = pos[keep], types[keep], diam[keep]
        pos = np.vstack([pos, [0.0, 0.0]])
        types = np.append(types, TYPE_INTRUDER)
        diam = np.append(diam, 0.04)
    n = len(pos)
    return AtomData(ids=np.arange(1, n + 1), types=types, molecule=np.arange(1, n + 1),
                    position=pos, diameter=diam, velocity=np.zeros((n, 2)), omega=np.zeros(n),
                    box=(-lx / 2, lx / 2, -h - 0.01, h + 0.01))


def test_uniform_lattice_gives_its_exact_area_fraction():
    spacing, d = 0.01, 0.008
    atoms = square_lattice(0.4, 0.2 + 0.005 - 0.005, spacing, d)
    check = hm.check(atoms, 0.2)
    exact = np.pi / 4 * d * d / spacing**2
    assert check.phi_region == pytest.approx(exact, rel=1e-12)
    np.testing.assert_allclose(check.phi_y, exact, rtol=1e-12)
    np.testing.assert_allclose(check.phi_x, exact, rtol=1e-12)
    assert check.ok and check.within_tolerance


def test_depleted_band_along_the_path_is_caught():
    atoms = random_insertion(1.0, 0.3, 0.43, 0.5, intruder_diameter=0.05, seed=5)
    assert hm.check(atoms, 0.3).ok
    # remove a quarter of the disks within 4 cm of the intruder's path
    rng = np.random.default_rng(1)
    drop = ((np.abs(atoms.position[:, 1]) < 0.04) & (atoms.types == TYPE_DISK)
            & (rng.random(atoms.n_atoms) < 0.5))
    keep = ~drop
    thin = atoms.replace(**{k: getattr(atoms, k)[keep] for k in
                            ("ids", "types", "molecule", "position", "diameter", "velocity",
                             "omega")})
    check = hm.check(thin, 0.3)
    assert not check.ok
    assert "across y = " in check.where and "NOT homogeneous" in check.message()
    band = np.argmin(np.abs(check.y))
    assert check.phi_y[band] < 0.9 * check.phi_region


@pytest.mark.slow
def test_paper_size_random_packing_passes():
    atoms = random_insertion(3.0, 3.0, 0.43, 0.5, intruder_diameter=0.1, seed=1)
    check = hm.check(atoms, 3.0)
    assert check.ok, check.message()
