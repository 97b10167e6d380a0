"""The findings study's statistics (`studies/findings/findings.py`) on made-up points whose
answers are known: the V exponent of each of Fig. 7's curves, per seed then over seeds."""

import math

import pytest
from helpers import study_module


@pytest.fixture(scope="module")
def findings():
    return study_module("studies/findings/findings.py")


def _points(findings, exponents: dict, seeds=(0, 1, 2)):
    """Steady members at BASE but for V and (fraction, mu): drag = c_seed V^exponent."""
    points = []
    for (fraction, mu), exponent in exponents.items():
        for seed in seeds:
            for velocity in (0.01, 0.025, 0.05, 0.1, 0.25):
                drag = (1.0 + 0.1 * seed) * velocity ** exponent
                points.append(dict(findings.BASE, dumbbell_fraction=fraction, mu=mu,
                                   velocity=velocity, seed=seed, drag=drag, outcome="steady"))
    return points


def test_each_curve_gets_its_own_exponent(findings):
    exponents = {(0.5, 0.5): 2.0, (0.0, 0.5): 1.5, (1.0, 0.0): 2.5}
    points = _points(findings, exponents)
    for (fraction, mu), want in exponents.items():
        slope, error, n, velocities = findings.exponent(points, dumbbell_fraction=fraction,
                                                        mu=mu)
        assert n == 3 and math.isclose(slope, want, rel_tol=1e-12)
        assert error < 1e-12 and velocities == [0.01, 0.025, 0.05, 0.1, 0.25]


def _scatter(points):
    """Scatter between seeds that leaves the mean exponent where it was: seed 0's drags
    tilted one way, seed 1's the other way by as much, seed 2's not at all."""
    sign = {0: 1.0, 1: -1.0, 2: 0.0}
    for p in points:
        p["drag"] *= math.exp(0.05 * sign[p["seed"]] * math.log(p["velocity"] / 0.05))
    return points


def test_finding_1_lists_fig7_curves_and_judges_them_all(findings):
    row = findings._finding_1(_scatter(_points(findings, {(0.5, 0.5): 2.0, (0.0, 0.5): 2.0})))
    assert "fraction 0, mu 0.5: 2" in row["measured"] and row["verdict"] == "reproduced"
    # one curve far from V^2 (its exponent 1 +- 0.03): the finding holds only in part, and
    # the verdict names that curve
    off = _scatter(_points(findings, {(0.5, 0.5): 2.0, (1.0, 0.0): 1.0}))
    assert findings._finding_1(off)["verdict"] == ("partly: V^2 within errors except for "
                                                   "fraction 1, mu 0")
    # every curve far from it: not reproduced
    far = _scatter(_points(findings, {(0.5, 0.5): 2.6, (1.0, 0.0): 1.0}))
    assert findings._finding_1(far)["verdict"] == "not reproduced"
    assert findings._finding_1([])["verdict"] == "open"


def test_finding_3_compares_the_frictionless_fractions_at_every_velocity(findings):
    fractions, velocities = [0.0, 0.5, 1.0], [0.01, 0.025, 0.05, 0.1, 0.25]
    same = _points(findings, {(f, 0.0): 2.0 for f in fractions})
    row = findings._finding_3(same, fractions, velocities)
    assert "at V = 0.01: 1.00, V = 0.025: 1.00" in row["measured"]
    assert row["verdict"] == "reproduced"
    # dumbbells alone with another exponent: equal at V = 1 m/s (c V^e), so 0.25^-0.5 = 2x
    # at 0.25 m/s (BASE's V) and 0.01^-0.5 = 10x at 0.01 m/s: not independent of the fraction
    apart = _points(findings, {(0.0, 0.0): 2.0, (0.5, 0.0): 2.0, (1.0, 0.0): 1.5})
    row = findings._finding_3(apart, fractions, velocities)
    assert "largest / smallest 2.00" in row["measured"] and "V = 0.01: 10.00" in row["measured"]
    assert row["verdict"] == "not reproduced"
