"""Coarse-grained fields (jaxgran.coarse_graining): known answers to round-off.

Tolerances: "round-off" below means a few 1e-15 of the largest value, and the checks assert
1e-12 (sums of ~1e3 positive terms, each with a relative error of ~1e-16) unless a smaller
known error is stated.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import erfc, roots_legendre

import jaxgran  # noqa: F401  (float64: tests/conftest.py calls jaxgran.setup())
from jaxgran import coarse_graining as cg

ROUND_OFF = 1e-12


def _relative_error(value, expected):
    value, expected = np.asarray(value), np.asarray(expected)
    return float(np.max(np.abs(value - expected)) / np.max(np.abs(expected)))


# --------------------------------------------------------------------------------------------
# grid


def test_grid_layout_and_inside_mask():
    g = cg.grid(0.15, 0.01)
    assert g.shape == (31, 31) and hash(g) == hash(cg.grid(0.15, 0.01))
    np.testing.assert_allclose(g.offsets_x[[0, 15, 30]], [-0.15, 0.0, 0.15], atol=1e-15)
    # the points on the circle count as inside although 15 * 0.01 > 0.15 in floating point
    assert g.inside[15, 30] and g.inside[0, 15] and not g.inside[0, 0]
    assert g.inside.sum() == np.sum(np.hypot(*np.meshgrid(np.arange(-15, 16),
                                                          np.arange(-15, 16))) <= 15)
    points = np.asarray(g.points(jnp.array([2.0, -1.0])))
    assert points.shape == (31, 31, 2)
    # field[iy, ix] is at origin + (offsets_x[ix], offsets_y[iy])
    np.testing.assert_allclose(points[3, 7], [2.0 + g.offsets_x[7], -1.0 + g.offsets_y[3]])


# --------------------------------------------------------------------------------------------
# area fraction of a uniform lattice


def _square_lattice(count, spacing, shift):
    steps = (np.arange(count) - (count - 1) / 2) * spacing
    x, y = np.meshgrid(steps, steps)
    return np.stack([x.ravel(), y.ravel()], axis=-1) + np.asarray(shift)


def _lattice_area_fraction(cutoff):
    """phi / (pi r^2 / a^2) - 1 on a grid around a point inside a 40 x 40 square lattice of
    spacing a = 1 (kernel width w = 2 a): every grid point is further than c w from the
    lattice's edges (grid half-width ~5 a, lattice half-width 19.5 a)."""
    spacing, radius, width = 1.0, 0.4, 2.0
    position = _square_lattice(40, spacing, (0.0, 0.0))
    g = cg.grid(4.0, 0.6)
    origin = jnp.array([0.123, -0.311])  # the grid points fall anywhere in the lattice's cells
    assert g.half_count * g.spacing + 0.311 + cutoff * width <= 19.5 * spacing
    fields = cg.density_fields_jit(g, origin, position, np.full(40 * 40, radius),
                                   np.zeros((40 * 40, 2)), width=width, cutoff=cutoff)
    return np.asarray(fields["area_fraction"]) / (np.pi * radius**2 / spacing**2) - 1.0


def test_lattice_area_fraction_is_exact_with_a_far_cut():
    """Poisson summation: the lattice sum of a Gaussian of width w over a square lattice of
    spacing a equals its integral over the plane divided by a^2, up to terms
    ~4 exp(-pi^2 w^2 / a^2) (w = 2 a: 3e-17). The cut at c = 6 w removes a tail of relative
    size exp(-36) = 2e-16, and the renormalization puts it back up to the lattice's
    discreteness at the cut (smaller still), so phi = pi r^2 / a^2 to round-off."""
    error = _lattice_area_fraction(cutoff=6.0)
    assert np.max(np.abs(error)) < ROUND_OFF  # measured 1.8e-15


def test_lattice_area_fraction_with_the_default_cut_is_within_the_derived_bound():
    """At c = 3 the cut kernel is discontinuous at r = c w = R and its lattice sum differs
    from its integral by the lattice points' discreteness at the cut. With N(rho) the number of
    lattice points within rho of the grid point and E = N - pi rho^2 / a^2, integration by
    parts gives sum_{|y|>R} G - int_{|y|>R} G / a^2 = -G(R) E(R) - int_R^oo G'(rho) E(rho)
    d rho (G = exp(-rho^2 / w^2)), and the cells of the points inside a circle of radius rho
    lie within rho + a / sqrt(2) and cover rho - a / sqrt(2), so |E| <= sqrt(2) pi rho / a +
    pi / 2. Hence |phi / phi_0 - 1| <= a^2 / (pi w^2 (1 - e^{-c^2})) [2 e^{-c^2} B(R)
    + sqrt(2) pi^{3/2} (w / (2 a)) erfc(c)], with B(R) = sqrt(2) pi R / a + pi / 2: 5.7e-4 for
    a = 1, w = 2, c = 3 (measured: 3.4e-5). Not round-off: the renormalization is exact for
    the integral, not for a lattice sum of a discontinuous kernel."""
    spacing, width, cutoff = 1.0, 2.0, 3.0
    cut = cutoff * width
    tail = math.exp(-(cutoff**2))
    bound_cut_points = math.sqrt(2.0) * math.pi * cut / spacing + math.pi / 2.0
    bound = (spacing**2 / (math.pi * width**2 * (1.0 - tail))
             * (2.0 * tail * bound_cut_points
                + math.sqrt(2.0) * math.pi**1.5 * width / (2.0 * spacing) * erfc(cutoff)))
    error = np.max(np.abs(_lattice_area_fraction(cutoff)))
    assert 1e-8 < error < bound


# --------------------------------------------------------------------------------------------
# velocity of a uniform flow, masks


def _random_particles(count, seed, half_box=2.5):
    rng = np.random.default_rng(seed)
    position = rng.uniform(-half_box, half_box, (count, 2))
    radius = rng.uniform(0.1, 0.3, count)
    return position, radius


def test_uniform_velocity_is_recovered_exactly():
    # momentum / phi = sum A W u / sum A W = u: a ratio of sums of positive terms, exact to
    # round-off at every point with phi > 0 whatever the configuration
    position, radius = _random_particles(200, seed=1)
    u = np.array([0.3, -1.7])
    g = cg.grid(6.0, 0.25)
    fields = cg.density_fields_jit(g, jnp.array([0.2, 0.1]), position, radius,
                                   np.tile(u, (200, 1)), width=1.0)
    phi = np.asarray(fields["area_fraction"])
    covered = phi > 0
    assert covered.sum() > 0.5 * phi.size and not covered.all()  # the corners are empty
    velocity = np.asarray(fields["momentum"])[covered] / phi[covered, None]
    assert np.max(np.abs(velocity - u)) / np.max(np.abs(u)) < 1e-14  # measured 1.4e-15


def test_masked_particles_do_not_count_even_with_nan_positions():
    position, radius = _random_particles(50, seed=2)
    velocity = np.random.default_rng(3).normal(size=(50, 2))
    mask = np.arange(50) % 3 != 0
    position_padded = np.where(mask[:, None], position, np.nan)
    g = cg.grid(3.0, 0.25)
    origin = jnp.array([0.0, 0.0])
    masked = cg.density_fields_jit(g, origin, position_padded, radius, velocity, width=1.0,
                                   mask=mask)
    subset = cg.density_fields_jit(g, origin, position[mask], radius[mask], velocity[mask],
                                   width=1.0)
    for name in ("area_fraction", "momentum"):
        assert np.all(np.isfinite(masked[name]))
        assert _relative_error(masked[name], subset[name]) < 1e-14  # adds zeros only


# --------------------------------------------------------------------------------------------
# stress: the virial


def _random_pairs(count, seed, longest=1.5, half_box=3.0):
    rng = np.random.default_rng(seed)
    x_i = rng.uniform(-half_box, half_box, (count, 2))
    angle = rng.uniform(0.0, 2.0 * np.pi, count)
    length = rng.uniform(0.1, longest, count)
    branch = length[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    force = rng.normal(size=(count, 2))  # not parallel to the branch: an asymmetric tensor
    return x_i, branch, force


def test_stress_integrates_to_the_virial():
    """sum_p sigma(p) h^2 = -sum_k r_k (x) F_k. The grid (h = w / 4) contains every contact's
    support (|x_i|, |x_j| <= 4.5 w, cut at 6 w, grid half-width 10.5 w): the trapezoid sum of
    a Gaussian over a uniform grid equals its integral up to ~4 exp(-pi^2 w^2 / h^2) (1e-69),
    the cut at 6 w changes this by ~exp(-36), and the renormalized kernel integrates to one:
    exact to round-off, antisymmetric part included."""
    x_i, branch, force = _random_pairs(30, seed=4)
    width = 1.0
    g = cg.grid(10.5 * width, width / 4)
    fields = cg.stress_field_jit(g, jnp.array([0.0, 0.0]), x_i, branch, force, width=width,
                                 cutoff=6.0, max_branch=1.5)
    assert int(fields["too_long"]) == 0
    integral = np.asarray(fields["stress"]).sum(axis=(0, 1)) * g.spacing**2
    virial = -np.einsum("ka,kb->ab", branch, force)
    assert abs(virial[0, 1] - virial[1, 0]) > 0.1 * np.max(np.abs(virial))
    assert _relative_error(integral, virial) < ROUND_OFF  # measured 4.6e-16
    # pressure = -tr / 2 integrates to sum r.F / 2, positive for repulsive contacts
    repulsive = cg.stress_field_jit(g, jnp.array([0.0, 0.0]), x_i, branch, 2.0 * branch,
                                    width=width, cutoff=6.0, max_branch=1.5)["stress"]
    total_pressure = float(np.sum(cg.pressure(repulsive))) * g.spacing**2
    assert total_pressure > 0
    assert abs(total_pressure / np.sum(branch**2) - 1.0) < ROUND_OFF


def test_pressure_and_shear():
    stress = np.array([[-3.0, 1.0], [0.5, -1.0]])
    assert float(cg.pressure(stress)) == 2.0
    assert float(cg.shear(stress)) == 0.75
    assert float(cg.shear(-stress)) == 0.75


# --------------------------------------------------------------------------------------------
# the line integral


def _kernel_reference(r_sq, width, cutoff):
    inside = r_sq <= (cutoff * width) ** 2
    return np.where(inside, np.exp(-r_sq / width**2), 0.0) / (
        np.pi * width**2 * -np.expm1(-(cutoff**2)))


def _segment_reference(a, b, width, cutoff):
    """int_0^1 W_c(a + s (b - a)) ds by 100-point Gauss-Legendre on each piece of [0, 1] between
    the cut crossings and the closest approach: a smooth Gaussian on each piece, converged to
    round-off (checked against 40-digit quadrature: within 2.2e-15 for the segments below;
    in the far tail, |q|^2 ~ 30 w^2, each sample of exp(-|q|^2 / w^2) carries an error of
    ~|q|^2 / w^2 eps)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    breaks = [0.0, 1.0]
    quadratic = d @ d, 2.0 * (a @ d), a @ a - (cutoff * width) ** 2  # |a + s d|^2 - (c w)^2
    discriminant = quadratic[1] ** 2 - 4.0 * quadratic[0] * quadratic[2]
    if quadratic[0] > 0 and discriminant > 0:
        # the roots without cancellation: q = -(B + sign(B) sqrt(disc)) / 2, s = q / A, C / q
        q = -0.5 * (quadratic[1] + math.copysign(math.sqrt(discriminant), quadratic[1]))
        breaks += [q / quadratic[0], quadratic[2] / q]
    if quadratic[0] > 0:
        breaks.append(-quadratic[1] / (2.0 * quadratic[0]))
    breaks = np.unique(np.clip(breaks, 0.0, 1.0))
    nodes, weights = roots_legendre(100)
    total = 0.0
    for s0, s1 in zip(breaks[:-1], breaks[1:], strict=True):
        s = 0.5 * (s0 + s1) + 0.5 * (s1 - s0) * nodes
        points = a + s[:, None] * d
        total += 0.5 * (s1 - s0) * weights @ _kernel_reference(np.sum(points**2, -1), width,
                                                               cutoff)
    return total


SEGMENTS = {
    # name: (a, b, cutoff), width 1
    "crossing the cut": ((0.5, 0.2), (4.0, 1.0), 3.0),
    "a chord of the cut circle": ((-4.0, 1.5), (4.0, 2.5), 3.0),
    "grazing the cut circle": ((-1.0, 2.99), (1.0, 2.99), 3.0),
    "entirely inside": ((0.1, 0.2), (0.3, -0.5), 3.0),
    "entirely outside": ((4.0, 0.0), (4.0, 5.0), 3.0),
    "outside, line through the disk": ((3.5, 0.0), (5.0, 0.0), 3.0),
    "through the centre": ((-2.0, -1.0), (2.0, 1.0), 3.0),
    "from the centre": ((0.0, 0.0), (0.7, 0.2), 3.0),
    "degenerate inside": ((0.3, 0.3), (0.3, 0.3), 3.0),
    "degenerate outside": ((3.0, 0.3), (3.0, 0.3), 3.0),
    "short, Taylor rule": ((1.0, 1.0), (1.0 + 0.99e-2, 1.0), 3.0),
    "short, erf formula": ((1.0, 1.0), (1.0 + 1.01e-2, 1.0), 3.0),
    "tiny": ((2.9, 0.5), (2.9 + 1e-9, 0.5), 3.0),
    "short and tangential near the cut": ((2.9, 0.5), (2.9, 0.51), 3.0),
    "far tail, cut at 6": ((5.0, 1.0), (5.5, 2.0), 6.0),
    "far tail, both ends beyond 5 w": ((5.2, -0.5), (5.6, 0.5), 6.0),
}


@pytest.mark.parametrize("name", list(SEGMENTS))
def test_segment_kernel_matches_quadrature(name):
    a, b, cutoff = SEGMENTS[name]
    value = float(cg.segment_kernel(jnp.array(a), jnp.array(b), 1.0, cutoff))
    expected = _segment_reference(a, b, 1.0, cutoff)
    if expected == 0.0:
        assert value == 0.0
    else:
        # relative to the local value: erf is good to ~2 ulp, the Taylor rule that takes over
        # below a chord of 1e-2 w to 4e-14 near the cut (its next term), the reference to
        # ~3e-15 in the far tail (measured: at most 3.2e-15 here)
        assert abs(value / expected - 1.0) < 1e-13


def test_segment_kernel_matches_quadrature_on_random_segments():
    # lengths from 1e-4 w (Taylor rule) to 2 w, anywhere in and around the cut
    rng = np.random.default_rng(3)
    a = rng.uniform(-4.0, 4.0, (300, 2))
    b = a + rng.normal(size=(300, 2)) * rng.choice([1e-4, 1e-2, 0.3, 2.0], (300, 1))
    values = np.asarray(cg.segment_kernel(jnp.array(a), jnp.array(b), 1.0))
    expected = np.array([_segment_reference(p, q, 1.0, 3.0) for p, q in zip(a, b, strict=True)])
    assert np.all(values[expected == 0] == 0) and np.sum(expected > 0) > 150
    covered = expected > 0
    # worst case: a chord of 1.1e-2 w at 2.8 w, erf formula, 4.4e-14 of its value (see
    # segment_kernel); the largest absolute error is 1.7e-15 of the kernel's peak, 1 / pi
    assert np.max(np.abs(values[covered] / expected[covered] - 1.0)) < 1e-13
    assert np.max(np.abs(values - expected)) < 1e-14 / np.pi


def test_segment_kernel_broadcasts_and_degenerates_to_the_kernel():
    a = np.random.default_rng(5).normal(size=(7, 2)) * 2.0
    values = cg.segment_kernel(jnp.array(a), jnp.array(a), 1.0)
    np.testing.assert_allclose(values, cg.kernel(np.sum(a**2, -1), 1.0), rtol=1e-15)
    b = np.array([0.5, 0.5])
    assert cg.segment_kernel(jnp.array(a), jnp.array(b), 1.0).shape == (7,)


def test_segment_kernel_gradient_at_a_point_is_half_the_kernel_gradient_each():
    # d/da int_0^1 W(a + s (b - a)) ds = int (1 - s) grad W ds -> grad W(a) / 2 at b = a
    a = jnp.array([0.4, -0.7])
    grad_a, grad_b = jax.grad(cg.segment_kernel, argnums=(0, 1))(a, a, 1.0)
    grad_kernel = -2.0 * a * cg.kernel(a @ a, 1.0)
    np.testing.assert_allclose(grad_a, grad_kernel / 2, rtol=1e-14)
    np.testing.assert_allclose(grad_b, grad_kernel / 2, rtol=1e-14)
    # at the kernel's centre, and on both branches of the Taylor / erf switch
    for b in (a, a + jnp.array([0.0, 0.5e-2]), a + jnp.array([0.0, 2e-2])):
        for grads in jax.grad(cg.segment_kernel, argnums=(0, 1))(a - a, b - a, 1.0):
            assert np.all(np.isfinite(grads))


# --------------------------------------------------------------------------------------------
# periodicity


def test_periodic_image_is_used_near_the_box_edge():
    # a particle just inside +lx/2 contributes to points beyond -lx/2 exactly as its image at
    # x - lx would without periodicity
    lx = 10.0
    position = np.array([[4.9, 0.1], [4.6, -0.3], [-4.8, 0.2]])
    radius, velocity = np.array([0.3, 0.2, 0.25]), np.array([[1.0, 0.0], [0.0, 2.0], [1, 1]])
    image = position - np.array([[lx, 0.0], [lx, 0.0], [0.0, 0.0]])
    g = cg.grid(2.0, 0.25)
    origin = jnp.array([-4.5, 0.0])
    periodic = cg.density_fields_jit(g, origin, position, radius, velocity, width=0.5, lx=lx)
    imaged = cg.density_fields_jit(g, origin, image, radius, velocity, width=0.5)
    beyond_edge = origin[0] + g.offsets_x < -lx / 2
    assert np.asarray(periodic["area_fraction"])[:, beyond_edge].max() > 0.1
    for name in ("area_fraction", "momentum"):
        assert _relative_error(periodic[name], imaged[name]) < 1e-14  # measured 0


def test_grid_wider_than_the_box_sees_every_image():
    # lx = 12 h and a grid of 21 columns: columns j and j + 12 are the same physical points,
    # and the fields are the explicit sum over images without periodicity
    lx, width = 3.0, 0.5
    g = cg.grid(2.5, 0.25)
    origin = jnp.array([0.1, 0.0])
    position, radius = _random_particles(20, seed=6, half_box=1.5)
    velocity = np.random.default_rng(7).normal(size=(20, 2))
    x_i, branch, force = _random_pairs(10, seed=8, longest=0.5, half_box=1.5)
    shifts = np.array([[k * lx, 0.0] for k in range(-3, 4)])
    tile = functools.partial(np.tile, reps=(len(shifts), 1))

    phi = cg.density_fields_jit(g, origin, position, radius, velocity, width=width,
                                lx=lx)["area_fraction"]
    phi_images = cg.density_fields_jit(
        g, origin, (position[None] + shifts[:, None]).reshape(-1, 2), np.tile(radius, 7),
        tile(velocity), width=width)["area_fraction"]
    assert _relative_error(phi, phi_images) < 1e-14  # measured 3.5e-16
    phi = np.asarray(phi)
    np.testing.assert_allclose(phi[:, 12:], phi[:, :9], rtol=0, atol=1e-14 * phi.max())

    stress = cg.stress_field_jit(g, origin, x_i, branch, force, width=width, lx=lx,
                                 max_branch=0.5)["stress"]
    stress_images = cg.stress_field_jit(
        g, origin, (x_i[None] + shifts[:, None]).reshape(-1, 2), tile(branch), tile(force),
        width=width, max_branch=0.5)["stress"]
    assert _relative_error(stress, stress_images) < 1e-14  # measured 8e-16
    stress = np.asarray(stress)
    np.testing.assert_allclose(stress[:, 12:], stress[:, :9], rtol=0,
                               atol=1e-14 * np.abs(stress).max())


# --------------------------------------------------------------------------------------------
# long pairs, gradients, vmap


def test_too_long_counts_touching_pairs_beyond_max_branch():
    branch = np.array([[0.5, 0.0], [0.0, 1.2], [1.5, 0.0], [2.0, 0.0], [0.6, 0.8]])
    force = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    mask = np.array([True, True, True, False, True])
    # counted: the 1.2 one; not: 0.5, 1.5 with zero force (not touching), 2.0 masked, |r| = 1
    g = cg.grid(2.0, 0.25)
    fields = cg.stress_field_jit(g, jnp.zeros(2), np.zeros((5, 2)), branch, force, width=0.5,
                                 mask=mask, max_branch=1.0)
    assert int(fields["too_long"]) == 1
    fields = cg.stress_field_jit(g, jnp.zeros(2), np.zeros((5, 2)), branch, force, width=0.5,
                                 mask=mask, max_branch=1.3)
    assert int(fields["too_long"]) == 0


def test_gradients_are_finite_and_match_finite_differences():
    x_i, branch, force = _random_pairs(6, seed=9, longest=0.5, half_box=1.0)
    branch[0] = 0.0  # a degenerate pair with a force
    x_i[1] = [0.25, 0.5]  # its branch starts on a grid point
    mask = np.array([True] * 5 + [False])
    g = cg.grid(2.0, 0.25)
    weights = np.random.default_rng(10).normal(size=g.shape + (2, 2))

    @jax.jit
    def objective(x_i, branch, force):
        stress = cg.stress_field(g, jnp.zeros(2), x_i, branch, force, width=0.5, cutoff=6.0,
                                 mask=mask, max_branch=0.5)["stress"]
        return jnp.sum(weights * stress)

    grads = jax.grad(objective, argnums=(0, 1, 2))(x_i, branch, force)
    for grad in grads:
        assert np.all(np.isfinite(grad))
    assert np.all(np.asarray(grads[0])[5] == 0)  # the masked pair
    # a directional derivative against central differences: their error is step^2 f''' / 6
    # (measured 3.7e-7 relative at step 1e-4, 3.7e-9 at 1e-5) plus eps f / step (~1e-9 at
    # 1e-6; measured 2e-10); the cut at 6 w keeps the kernel's jump (e^{-36}) out of them
    directions = [np.random.default_rng(11 + k).normal(size=x_i.shape) for k in range(3)]
    step = 1e-6
    plus = objective(*(v + step * e for v, e in zip((x_i, branch, force), directions,
                                                    strict=True)))
    minus = objective(*(v - step * e for v, e in zip((x_i, branch, force), directions,
                                                     strict=True)))
    analytic = sum(float(np.sum(gr * e)) for gr, e in zip(grads, directions, strict=True))
    assert abs((plus - minus) / (2 * step) - analytic) < 1e-8 * abs(analytic)

    def density_objective(position):
        fields = cg.density_fields(g, jnp.zeros(2), position, np.full(6, 0.2), np.ones((6, 2)),
                                   width=0.5)
        return jnp.sum(weights[..., 0, 0] * fields["area_fraction"])

    assert np.all(np.isfinite(jax.grad(density_objective)(x_i)))


def test_vmap_over_origins_and_positions_equals_a_loop():
    g = cg.grid(2.0, 0.25)
    rng = np.random.default_rng(12)
    origins = rng.uniform(-0.5, 0.5, (3, 2))
    positions = rng.uniform(-2.0, 2.0, (3, 40, 2))
    velocities = rng.normal(size=(3, 40, 2))
    radius = np.full(40, 0.2)
    fields = functools.partial(cg.density_fields, g, width=0.5, lx=6.0)
    batched = jax.jit(jax.vmap(lambda o, x, v: fields(o, x, radius, v)))(origins, positions,
                                                                          velocities)
    for b in range(3):
        one = cg.density_fields_jit(g, origins[b], positions[b], radius, velocities[b],
                                    width=0.5, lx=6.0)
        for name in ("area_fraction", "momentum"):
            assert _relative_error(batched[name][b], one[name]) < 1e-14


def test_the_field_grid_has_a_name_of_its_own_and_keeps_the_old_one():
    # three grids used to be called Grid (issue 17): the fields' points, the homogeneity
    # check's cells, the insertion's cell list
    from jaxgran import homogeneity

    assert cg.Grid is cg.PointGrid and isinstance(cg.grid(0.05, 0.01), cg.PointGrid)
    assert homogeneity.Grid is homogeneity.ChannelCells
    assert isinstance(homogeneity.channel_grid(0.2, 0.08), homogeneity.ChannelCells)
