"""Invariants of the engine checked against exact statements: energy conservation order,
momentum conservation, rigid dumbbells, springs across rebuilds, capacity recovery, intruder
kinematics and Newton's third law across the separate intruder list."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
from jaxgran import neighbors as nl
from jaxgran import observables

FRICTIONLESS_ELASTIC = jg.ContactParams(gamma_n=0.0, gamma_t=0.0, mu=0.0)
FRICTIONAL = jg.ContactParams(mu=0.5)


def periodic_box(seed=0, speed=0.5, spacing=1.02):
    """~100 disks and dumbbells in a box periodic in x and y, no walls, no intruder."""
    atoms = jg.lattice_atoms(lx=0.1, h=0.05, dumbbell_fraction=0.5, speed=speed, seed=seed,
                             walls=False, intruder=False, spacing=spacing)
    return jg.from_atoms(atoms, periodic_y=True)


def energy_and_momentum(state, system, lists, params):
    return dict(energy=observables.total_energy(state, system, lists, params.kn),
                momentum=observables.momentum(state, system))


def test_energy_conserved_to_second_order():
    # same physical time, sampled every step, short enough that chaos has not yet made the
    # two runs see different collisions
    system, state, _ = periodic_box(speed=1.0)
    drifts = []
    for dt, n in [(4e-6, 1000), (2e-6, 2000)]:
        final, _, samples, info = jg.simulate(state, system, FRICTIONLESS_ELASTIC, dt, n,
                                              sample_every=1, observe=energy_and_momentum)
        e = samples["energy"]
        e0 = float(observables.kinetic_energy(state, system))  # no overlaps at t = 0
        drifts.append(np.max(np.abs(e - e0)) / e0)
        assert np.max(samples["step"]) == n
    # many collisions happened: the energy was exchanged with the contacts
    assert drifts[1] > 0
    order = np.log2(drifts[0] / drifts[1])
    assert 1.7 < order < 2.3, (drifts, order)
    assert drifts[1] < 1e-4
    assert 1e-6 < drifts[0]  # collisions did happen


def test_momentum_conserved_with_friction_and_damping():
    system, state, _ = periodic_box(seed=1)
    p0 = np.asarray(observables.momentum(state, system))
    scale = float(jnp.sum(system.mass[: system.n_mobile]) * 0.5)  # |p| scale: sum m |v|
    final, lists, samples, _ = jg.simulate(state, system, FRICTIONAL, 2e-6, 2000,
                                           sample_every=10, observe=energy_and_momentum)
    # dissipation happened, so the check is not trivial
    e = samples["energy"]
    assert e[-1] < 0.999 * float(observables.kinetic_energy(state, system))
    np.testing.assert_allclose(samples["momentum"], np.broadcast_to(p0, (len(e), 2)),
                               rtol=0, atol=1e-13 * scale)


def lobe_separation(state, system, lists, params):
    n, nb = system.n_disks, system.n_bodies
    lobes = state.particles.position[n:n + 2 * nb].reshape(nb, 2, 2)
    d = lobes[:, 0] - lobes[:, 1]
    return dict(lobe_distance=jnp.sqrt(jnp.sum(d * d, axis=-1)))


def test_dumbbells_stay_rigid_through_collisions():
    system, state, _ = periodic_box(seed=2, speed=1.0)
    nominal = 2 * np.asarray(system.radius[system.n_disks::2][: system.n_bodies])
    final, _, samples, _ = jg.simulate(state, system, FRICTIONAL, 2e-6, 2000, sample_every=10,
                                       observe=lobe_separation)
    # the bodies did turn and get hit
    turned = np.abs(np.asarray(final.bodies.orientation) - np.asarray(state.bodies.orientation))
    assert turned.max() > 1e-3
    np.testing.assert_allclose(samples["lobe_distance"],
                               np.broadcast_to(nominal, samples["lobe_distance"].shape),
                               rtol=1e-13)


def drag_system(seed=5, walls=True, velocity=2.0):
    atoms = jg.lattice_atoms(lx=0.15, h=0.06, dumbbell_fraction=0.5, intruder_diameter=0.02,
                             speed=0.05, seed=seed, spacing=1.02, intruder_velocity=velocity,
                             walls=walls)
    return jg.from_atoms(atoms, intruder_velocity=velocity, periodic_y=not walls)


@pytest.fixture(scope="module")
def pushing():
    """A dense frictional granular gas (about a quarter of the grains in contact at any time,
    many of them sliding)."""
    atoms = jg.lattice_atoms(lx=0.2, h=0.1, dumbbell_fraction=0.5, speed=1.0, seed=3,
                             walls=False, intruder=False, spacing=1.0)
    system, state, _ = jg.from_atoms(atoms, periodic_y=True)
    state, lists, s, _ = jg.simulate(state, system, FRICTIONAL, 2e-6, 1000, sample_every=50)
    return system, state, lists


def test_springs_follow_their_pairs_across_a_rebuild(pushing):
    system, state, lists = pushing

    def springs_by_pair(lists, springs):
        pairs = zip(np.asarray(lists.pair_i), np.asarray(lists.pair_j),
                    np.asarray(springs.grain).T, strict=True)
        return {(int(i), int(j)): tuple(v) for i, j, v in pairs
                if i < system.n_particles and np.any(v != 0)}

    before = springs_by_pair(lists, state.springs)
    assert len(before) >= 4  # real, loaded contacts
    # force a rebuild with a different capacity, so that slots change
    bigger = nl.allocate(state, system, 0.002, capacity_multiplier=2.5)
    moved = nl.carry_springs(lists, bigger, state.springs)
    assert bigger.capacity != lists.capacity
    assert springs_by_pair(bigger, moved) == before
    # the lists are distinct pairs j < i, sorted by i (the force scatter relies on it),
    # after an allocation and after a rebuild
    for built in (lists, bigger, nl.rebuild(bigger, state, system, 0.002)):
        i, j = np.asarray(built.pair_i), np.asarray(built.pair_j)
        real = i < system.n_particles
        assert np.all(np.diff(i) >= 0) and np.all(j[real] < i[real])
        assert len(set(zip(i[real], j[real], strict=True))) == real.sum()


def test_rebuild_every_step_matches_rare_rebuilds(pushing):
    system, state, lists = pushing
    rare, _, s_rare, i_rare = jg.simulate(state, system, FRICTIONAL, 2e-6, 300, sample_every=1,
                                          chunk_samples=50, lists=lists)
    often, _, s_often, i_often = jg.simulate(state, system, FRICTIONAL, 2e-6, 300,
                                             sample_every=1, chunk_samples=1,
                                             rebuild_every_chunk=True, lists=lists)
    assert i_often.rebuilds >= 300 and i_rare.rebuilds < 10
    # sliding, loaded contacts existed during the run
    assert np.count_nonzero(np.asarray(rare.springs.grain)) >= 4
    np.testing.assert_allclose(np.asarray(often.particles.position),
                               np.asarray(rare.particles.position), rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(often.particles.velocity),
                               np.asarray(rare.particles.velocity), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(often.particles.spin),
                               np.asarray(rare.particles.spin), rtol=1e-9, atol=1e-9)


def test_tiny_capacity_recovers_and_matches_generous_one():
    system, state, _ = drag_system()
    tiny = nl.allocate(state, system, 0.0012, intruder_capacity=1, pair_capacity=2,
                       capacity_multiplier=0.6)
    # pair capacities are rounded up to whole vector rows (an odd one was 1.55x slower)
    assert tiny.capacity == nl.PAIR_ALIGNMENT and tiny.intruder_neighbors.shape == (1,)
    tiny_state = jg.state.replace(state, springs=nl.empty_springs(tiny))
    a, grown, sa, ia = jg.simulate(tiny_state, system, FRICTIONAL, 2e-6, 2500, sample_every=50,
                                   skin=0.0012, lists=tiny)
    assert grown.capacity > tiny.capacity and grown.capacity % nl.PAIR_ALIGNMENT == 0
    b, _, sb, ib = jg.simulate(state, system, FRICTIONAL, 2e-6, 2500, sample_every=50,
                               skin=0.0012)
    assert ia.reallocations >= 1
    assert np.max(sa["n_contacts"]) > 0  # the intruder was in contact
    np.testing.assert_allclose(sa["drag"], sb["drag"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(a.particles.position),
                               np.asarray(b.particles.position), rtol=0, atol=1e-15)


def intruder_balance(state, system, lists, params):
    return dict(momentum=observables.momentum(state, system),
                intruder_force=state.intruder.force)


def test_intruder_kinematics_and_third_law():
    # periodic in y and without walls, the grains' momentum changes only by the intruder's
    # reaction: dP = -dt/2 (F_I(n) + F_I(n+1)) for each velocity-Verlet step
    system, state, _ = drag_system(seed=6, walls=False)
    dt, v = 2e-6, 2.0
    final, _, s, _ = jg.simulate(state, system, FRICTIONAL, dt, 2500, sample_every=1,
                                 chunk_samples=50, observe=intruder_balance)
    assert np.all(s["x_intruder"] == 0.0 + v * (s["step"] * dt))
    assert np.count_nonzero(s["n_contacts"]) > 100 and np.max(np.abs(s["drag"])) > 1.0
    f = s["intruder_force"]
    dp = np.diff(s["momentum"], axis=0)
    expected = -0.5 * dt * (f[1:] + f[:-1])
    scale = np.max(np.abs(expected))
    np.testing.assert_allclose(dp, expected, rtol=0, atol=1e-9 * scale)
    assert np.allclose(s["drag"], -f[:, 0])
