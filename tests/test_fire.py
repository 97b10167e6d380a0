"""The FIRE relaxation of packings (issue 19, `packing.relax = "fire"`, docs/packing.md): FIRE's
velocity update on every degree of freedom, a relaxation that stops at rest and in force balance,
its resumption from a checkpoint, and the default (viscous) protocol untouched."""

import dataclasses
import functools

import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.compression import PackingError, Protocol, compress
from jaxgran.core import bodies as rigid
from jaxgran.core.contact import ContactParams
from jaxgran.core.state import replace
from jaxgran.io.systems import from_atoms
from jaxgran.packing import compression, fire, grain_area_fraction, insertion_height, overlaps
from jaxgran.packing import random_insertion
from jaxgran.lammps_data import TYPE_WALL

LX, H = 0.2, 0.08


@functools.cache
def loose(phi=0.8, seed=2):
    """~300 grains at 0.45 in the channel that compresses to `phi` with walls at +-0.08 m."""
    h0 = insertion_height(LX, H, phi, 0.45, 0.03)
    return random_insertion(LX, h0, 0.45, 0.5, intruder_diameter=0.03, seed=seed)


#: a fast compression (50/s: ~8 000 steps) and short relaxation chunks
FAST = dict(strain_rate=50.0, relax_chunk=200)


@functools.cache
def relaxed(relax="fire"):
    return compress(loose(), H, Protocol(relax=relax, **FAST))


def _moving_state(seed=0):
    """A small system with random velocities, spins, forces and torques on every free disk
    and dumbbell body."""
    system, state, _ = from_atoms(random_insertion(0.1, 0.06, 0.3, 0.5, intruder_diameter=0.02,
                                                   seed=seed))
    rng = np.random.default_rng(seed)
    n, b = system.n_disks, system.n_bodies
    p = state.particles
    particles = replace(
        p, velocity=p.velocity.at[:n].set(rng.normal(size=(n, 2))),
        spin=p.spin.at[:n].set(rng.normal(size=n) * 100),
        force=p.force.at[:n].set(rng.normal(size=(n, 2))),
        torque=p.torque.at[:n].set(rng.normal(size=n) * 1e-3))
    bodies = replace(state.bodies, velocity=jnp.asarray(rng.normal(size=(b, 2))),
                     spin=jnp.asarray(rng.normal(size=b) * 100),
                     force=jnp.asarray(rng.normal(size=(b, 2))),
                     torque=jnp.asarray(rng.normal(size=b) * 1e-3))
    return system, replace(state, particles=particles, bodies=bodies)


def test_fire_mixes_every_degree_of_freedom_in_mass_weighted_coordinates():
    system, state = _moving_state()
    n = system.n_disks
    m, i_d = np.asarray(system.mass[:n]), np.asarray(system.disk_inertia)
    bm, bi = np.asarray(system.body_mass), np.asarray(system.body_inertia)
    p, b = state.particles, state.bodies
    # u = sqrt(m) v (sqrt(I) w), g = F / sqrt(m) (tau / sqrt(I)), every row one vector
    u = np.concatenate([(np.sqrt(m)[:, None] * p.velocity[:n]).ravel(), np.sqrt(i_d) * p.spin[:n],
                        (np.sqrt(bm)[:, None] * b.velocity).ravel(), np.sqrt(bi) * b.spin])
    g = np.concatenate([(p.force[:n] / np.sqrt(m)[:, None]).ravel(), p.torque[:n] / np.sqrt(i_d),
                        (b.force / np.sqrt(bm)[:, None]).ravel(), b.torque / np.sqrt(bi)])
    power, u_norm, g_norm = fire.power_and_norms(state, system)
    np.testing.assert_allclose([power, u_norm, g_norm],
                               [u @ g, np.linalg.norm(u), np.linalg.norm(g)], rtol=1e-12)
    sign = 1.0 if u @ g > 0 else -1.0  # make P > 0: flip the forces if needed
    state = replace(state, particles=replace(p, force=sign * p.force, torque=sign * p.torque),
                    bodies=replace(b, force=sign * b.force, torque=sign * b.torque))
    g = sign * g
    start = fire.Fire(dt=2e-6, alpha=0.1, n_positive=fire.N_MIN)  # the next P > 0 grows dt
    mixed, after = fire.fire_update(state, system, start, 2e-5, adaptive=True)
    u_new = 0.9 * u + 0.1 * np.linalg.norm(u) * g / np.linalg.norm(g)
    q = mixed.particles
    got = np.concatenate([(np.sqrt(m)[:, None] * q.velocity[:n]).ravel(), np.sqrt(i_d) * q.spin[:n],
                          (np.sqrt(bm)[:, None] * mixed.bodies.velocity).ravel(),
                          np.sqrt(bi) * mixed.bodies.spin])
    np.testing.assert_allclose(got, u_new, rtol=1e-10, atol=1e-14)
    assert float(after.dt) == pytest.approx(1.1 * 2e-6) and float(after.alpha) == 0.099
    assert int(after.n_positive) == fire.N_MIN + 1
    # lobes follow their bodies: v = V + W z x lever
    _, v_lobe, _ = rigid.lobe_kinematics(mixed.bodies.position, mixed.bodies.orientation,
                                              mixed.bodies.velocity, mixed.bodies.spin,
                                              system.lobe_offset)
    np.testing.assert_array_equal(q.velocity[n:system.n_mobile], v_lobe.reshape(-1, 2))
    np.testing.assert_array_equal(q.spin[n:system.n_mobile], np.repeat(mixed.bodies.spin, 2))
    # a fixed step stays fixed
    _, fixed = fire.fire_update(state, system, start, 2e-6, adaptive=False)
    assert float(fixed.dt) == 2e-6


def test_an_uphill_step_freezes_every_velocity_and_cuts_the_step():
    system, state = _moving_state(1)
    power, _, _ = fire.power_and_norms(state, system)
    sign = -1.0 if power > 0 else 1.0  # make P < 0
    p, b = state.particles, state.bodies
    state = replace(state, particles=replace(p, force=sign * p.force, torque=sign * p.torque),
                    bodies=replace(b, force=sign * b.force, torque=sign * b.torque))
    frozen, after = fire.fire_update(state, system, fire.Fire(dt=1e-5, alpha=0.05,
                                                              n_positive=40), 2e-5, True)
    nm = system.n_mobile
    assert not np.any(frozen.particles.velocity[:nm]) and not np.any(frozen.particles.spin[:nm])
    assert not np.any(frozen.bodies.velocity) and not np.any(frozen.bodies.spin)
    assert (float(after.dt), float(after.alpha), int(after.n_positive)) == (5e-6, 0.1, 0)


def test_no_force_anywhere_freezes_without_cutting_the_step():
    # P = 0: a packing without contacts; a cut at every step would shrink dt to nothing
    system, state = _moving_state(2)
    p, b = state.particles, state.bodies
    state = replace(state, particles=replace(p, force=0 * p.force, torque=0 * p.torque),
                    bodies=replace(b, force=0 * b.force, torque=0 * b.torque))
    frozen, after = fire.fire_update(state, system, fire.Fire(dt=1e-5, alpha=0.05,
                                                              n_positive=40), 2e-5, True)
    assert not np.any(frozen.bodies.velocity) and not np.any(frozen.particles.spin)
    assert (float(after.dt), float(after.alpha), int(after.n_positive)) == (1e-5, 0.05, 0)


def test_a_fire_relaxation_stops_at_rest_and_in_force_balance():
    atoms, report = relaxed()
    assert report["relax"] == "fire" and report["kinetic_energy"] < report["threshold"]
    assert report["largest_force"] <= compression.FIRE_FORCE_TOL * report["mean_contact_force"]
    assert 2e-6 <= report["fire_dt"] <= 10 * 2e-6
    # the walls do not move while relaxing: exactly at +-h, phi the target within a grain
    np.testing.assert_array_equal(np.abs(atoms.position[atoms.types == TYPE_WALL, 1]), H)
    largest = np.pi / 4 * 0.011**2
    assert 0 <= 0.8 - grain_area_fraction(atoms, H) <= largest / (LX * (2 * H - 0.01))
    worst = overlaps(atoms)
    assert max(worst["grain"], worst["wall"], worst["intruder"]) < 1e-4, worst


def test_a_fire_relaxation_killed_part_way_resumes_to_the_same_packing(tmp_path):
    plain, plain_report = relaxed()
    assert plain_report["relax_steps"] > 200  # the kill below happens in the relaxation
    folder = tmp_path / "partial"

    class Killed(Exception):
        pass

    def kill(text):
        if text.startswith("relaxation: 200 steps"):
            raise Killed

    protocol = Protocol(relax="fire", **FAST)
    with pytest.raises(Killed):
        compress(loose(), H, protocol, progress=kill, checkpoint=folder)
    messages = []
    resumed, report = compress(loose(), H, protocol, progress=messages.append,
                               checkpoint=folder)
    assert messages[0].startswith("packing resumed from") and "(relax)" in messages[0]
    for name in ("position", "velocity", "omega"):
        np.testing.assert_array_equal(getattr(resumed, name), getattr(plain, name))
    for key in ("steps", "relax_steps", "rebuilds", "kinetic_energy", "largest_force",
                "fire_dt"):
        assert report[key] == plain_report[key], key


def test_a_relaxation_must_be_viscous_or_fire():
    with pytest.raises(ValueError, match=r'packing\.relax must be "viscous" or "fire", '
                                         r"got 'adam'"):
        Protocol(relax="adam")


def test_the_default_protocol_keeps_its_checkpoint_fingerprint():
    # computed at 9f0cfdd, before `relax` existed: a viscous compression's checkpoint
    # written then is still resumed
    atoms = random_insertion(0.2, 0.12, 0.45, 0.5, intruder_diameter=0.03, seed=0)
    protocol = Protocol()
    params = dataclasses.replace(ContactParams(), mu=protocol.mu, viscous=protocol.viscous)
    assert compression._fingerprint(atoms, 0.1, protocol, params, 20.0, "disk") == (
        "da23895981364709cc89a6a2e6b0e093384ddf29bc532d5212d0f109c03c9cab")
    fire_protocol = Protocol(relax="fire")
    assert compression._fingerprint(atoms, 0.1, fire_protocol, params, 20.0, "disk") != (
        "da23895981364709cc89a6a2e6b0e093384ddf29bc532d5212d0f109c03c9cab")


def test_a_fire_relaxation_that_cannot_finish_says_why():
    _, report = relaxed()
    with pytest.raises(PackingError, match=r"largest net force on a grain at most 1e-30"):
        compress(loose(), H, Protocol(relax="fire", fire_force_tol=1e-30, **FAST,
                                      max_steps=report["compression_steps"] + 400))


def _benchmark():
    """`benchmarks/relax_fire.py`, the measurements of the comparison (one source)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "benchmarks" / "relax_fire.py"
    spec = importlib.util.spec_from_file_location("relax_fire", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
@pytest.mark.parametrize("phi, seed", [(0.8, 1), (0.8, 2), (0.82, 1), (0.82, 2)])
def test_fire_and_viscous_relax_the_same_compression(phi, seed):
    # ~1 000 grains (0.4 m long, walls at +-0.13 m, D = 5 cm), half dumbbells:
    # benchmarks/RESULTS.md, "FIRE relaxation (issue 19)"; 1-2 minutes per case on one core
    bench = _benchmark()
    viscous, fire_row = (bench.one_case(phi, seed, relax, 0.4, 0.13, 0.05)
                         for relax in ("viscous", "fire"))
    # the same compression, the same walls: the same phi, bit for bit
    assert fire_row["compression_steps"] == viscous["compression_steps"]
    assert fire_row["phi"] == viscous["phi"]
    # both at rest and clean; FIRE in force balance too, in fewer steps
    for row in (viscous, fire_row):
        assert row["ke_per_grain"] < compression.PAPER_KE_PER_GRAIN
        assert row["max_overlap"] < 1e-4
    assert fire_row["force_ratio"] <= compression.FIRE_FORCE_TOL
    assert fire_row["relax_steps"] <= viscous["relax_steps"]
    # the relaxation moves grains far less than a cell: the homogeneity profile is the same
    assert fire_row["homogeneity_worst"] == pytest.approx(viscous["homogeneity_worst"],
                                                         abs=2e-3)
    if phi < 0.81:  # both at rest with (next to) no contact: the same kind of packing
        for row in (viscous, fire_row):
            assert row["z"] < 0.1 and row["pressure"] < 1e-6
    else:  # FIRE relaxes the stressed network the viscous threshold stops (RESULTS.md)
        assert fire_row["z"] < viscous["z"] and fire_row["pressure"] < 1e-2 * viscous["pressure"]


def test_a_fire_packing_from_a_config_is_stored_under_its_own_key(tmp_path):
    from jaxgran import config as cfg
    from jaxgran.packing import make_packing, store

    base = ["system.lx=0.2", "system.h=0.08", "intruder.diameter=0.03", "system.phi=0.8",
            "system.seed=2", "packing.strain_rate=50", f'packing.store="{tmp_path}"']
    config = cfg.load(overrides=base + ['packing.relax="fire"'])
    atoms, record = make_packing(config)
    assert not record["from_store"] and record["report"]["relax"] == "fire"
    key = store.packing_key(config)
    assert key != store.packing_key(cfg.load(overrides=base))
    assert (tmp_path / f"{key}.data").exists()
    again, record = make_packing(config)
    assert record["from_store"]
    np.testing.assert_allclose(again.position, atoms.position, rtol=0, atol=1e-12)
