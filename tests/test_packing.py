"""Random sequential insertion (docs/packing.md): target area fraction, no overlaps, size and
orientation statistics, refused requests."""

import numpy as np
import pytest
from scipy import stats

from jaxgran.lammps_data import TYPE_DISK, TYPE_INTRUDER, TYPE_LOBE, TYPE_WALL
from jaxgran.packing import grain_area_fraction, random_insertion

LX, H = 0.8, 0.3


def overlapping_pairs(atoms, lx):
    p, r, t = atoms.position, 0.5 * atoms.diameter, atoms.types
    dx = p[:, None, 0] - p[None, :, 0]
    dx -= lx * np.round(dx / lx)
    dy = p[:, None, 1] - p[None, :, 1]
    reach = r[:, None] + r[None, :]
    touching = dx * dx + dy * dy < reach * reach * (1 - 1e-12)
    exempt = (atoms.molecule[:, None] == atoms.molecule[None, :])  # self, own lobes
    exempt |= (t[:, None] == TYPE_WALL) & (t[None, :] == TYPE_WALL)
    return np.argwhere(np.triu(touching & ~exempt, 1))


@pytest.mark.parametrize("fraction", [0.0, 0.5, 1.0])
def test_insertion_hits_phi_without_overlaps(fraction):
    atoms = random_insertion(LX, H, 0.43, fraction, intruder_diameter=0.05, seed=3)
    assert grain_area_fraction(atoms, H) == pytest.approx(0.43, rel=1e-3)
    assert len(overlapping_pairs(atoms, LX)) == 0
    t = atoms.types
    n_db, n_disk = np.sum(t == TYPE_LOBE) // 2, np.sum(t == TYPE_DISK)
    assert n_db / (n_db + n_disk) == pytest.approx(fraction, abs=0.03)
    assert np.sum(t == TYPE_INTRUDER) == 1
    # every grain lies between the walls' inner surfaces
    grains = (t == TYPE_DISK) | (t == TYPE_LOBE)
    y, r = atoms.position[grains, 1], 0.5 * atoms.diameter[grains]
    assert np.all(np.abs(y) + r <= H - 0.005 + 1e-15)


def test_sizes_and_orientations_are_uniform():
    atoms = random_insertion(LX, H, 0.43, 0.5, intruder_diameter=0.05, seed=4)
    t, d = atoms.types, atoms.diameter
    disks = d[t == TYPE_DISK] / 0.01
    lobes = d[t == TYPE_LOBE][::2] / 0.007
    for sample in (disks, lobes):
        assert sample.min() >= 0.9 and sample.max() <= 1.1
        assert stats.kstest(sample, stats.uniform(loc=0.9, scale=0.2).cdf).pvalue > 1e-3
    # the two lobes of a dumbbell touch, and the axis direction is uniform on [0, pi)
    lobe = np.flatnonzero(t == TYPE_LOBE)
    axis = atoms.position[lobe[0::2]] - atoms.position[lobe[1::2]]
    np.testing.assert_allclose(np.hypot(axis[:, 0], axis[:, 1]), d[lobe[0::2]], rtol=1e-12)
    angle = np.mod(np.arctan2(axis[:, 1], axis[:, 0]), np.pi)
    assert stats.kstest(angle, stats.uniform(loc=0, scale=np.pi).cdf).pvalue > 1e-3


@pytest.mark.parametrize("kwargs, key", [
    (dict(phi=0.6), "system.phi"),
    (dict(phi=-0.1), "system.phi"),
    (dict(dumbbell_fraction=1.5), "system.dumbbell_fraction"),
    (dict(intruder_diameter=0.7), "intruder.diameter"),
    (dict(lx=0.03), "system.lx"),
])
def test_bad_requests_fail_before_any_work(kwargs, key):
    args = dict(lx=LX, h=H, phi=0.43, dumbbell_fraction=0.5, intruder_diameter=0.05)
    args.update(kwargs)
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        random_insertion(**args)


@pytest.mark.parametrize("lx", [1.0, 0.07, 0.05, 0.02])  # 33, 2 and 1 cells across x
def test_close_pairs_holds_every_close_pair_once(lx):
    """The cell search of `overlap_pairs` against all pairs by brute force, x periodic, in
    boxes down to one cell across (where neighbouring cells wrap onto each other)."""
    from jaxgran.packing import close_pairs

    rng = np.random.default_rng(4)
    xy = np.column_stack([rng.uniform(0, lx, 400), rng.uniform(-0.3, 0.5, 400)])
    a, b = close_pairs(xy, lx, 0.03)
    found = [tuple(sorted(q)) for q in zip(a.tolist(), b.tolist(), strict=True)]
    assert len(found) == len(set(found)) and all(i != j for i, j in found)
    d = xy[:, None, :] - xy[None, :, :]
    d[..., 0] -= lx * np.round(d[..., 0] / lx)
    close = np.triu(np.hypot(d[..., 0], d[..., 1]) < 0.03, 1)
    want = set(zip(*(k.tolist() for k in np.nonzero(close)), strict=True))
    assert want and want <= set(found)
