"""Packings at the paper's area fractions and dumbbell fractions (the packings issue): phi hit,
homogeneous, no overlaps beyond the stated tolerance, sizes uniform within +-10%.

Slow (the dense ones run the compression protocol on ~1 200 grains): `pytest -m slow`.
"""

import numpy as np
import pytest
from scipy import stats

from jaxgran import config as cfg
from jaxgran import homogeneity
from jaxgran.lammps_data import TYPE_DISK, TYPE_LOBE
from jaxgran.packing import generate, grain_area_fraction, overlaps

SIZE = {0.43: (0.6, 0.3), 0.77: (0.4, 0.15), 0.82: (0.4, 0.15)}


@pytest.mark.slow
@pytest.mark.parametrize("fraction", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("phi", [0.43, 0.77, 0.82])
def test_packing_statistics(phi, fraction):
    lx, h = SIZE[phi]
    config = cfg.load(overrides=[f"system.phi={phi}", f"system.dumbbell_fraction={fraction}",
                                 f"system.lx={lx}", f"system.h={h}", "system.seed=11"])
    atoms, report = generate(config, seed=11)
    t = atoms.types
    n_disks, n_bodies = int(np.sum(t == TYPE_DISK)), int(np.sum(t == TYPE_LOBE) // 2)
    assert n_disks + n_bodies > 1000
    assert grain_area_fraction(atoms, h) == pytest.approx(phi, rel=1e-3)
    check = homogeneity.check(atoms, h)
    assert check.ok, check.message()
    worst = overlaps(atoms)
    assert max(worst["grain"], worst["wall"], worst["intruder"]) < 1e-4, worst
    if phi > 0.45:
        assert report["kinetic_energy"] < report["threshold"]
    # dumbbell fraction: binomial, 4 sigma
    n = n_disks + n_bodies
    assert abs(n_bodies / n - fraction) <= 4 * np.sqrt(fraction * (1 - fraction) / n) + 1e-12
    # diameters uniform in [0.9, 1.1] x nominal (Kolmogorov-Smirnov), disks and lobes
    uniform = stats.uniform(loc=0.9, scale=0.2).cdf
    for sample in (atoms.diameter[t == TYPE_DISK] / 0.01,
                   atoms.diameter[t == TYPE_LOBE][::2] / 0.007):
        if len(sample) > 20:
            assert sample.min() >= 0.9 and sample.max() <= 1.1
            assert stats.kstest(sample, uniform).pvalue > 1e-3
