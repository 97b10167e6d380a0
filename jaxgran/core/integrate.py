"""Velocity-Verlet time integration: one jitted step and chunks of steps under `lax.scan`.

The step follows LAMMPS's `run` sequence so that both codes produce the same discrete
trajectory:

1. first half kick and drift: free disks (`fix nve/sphere`), dumbbell bodies (`fix
   rigid/small`: centre of mass, spin, Richardson orientation update, lobes placed from the
   body), intruder placed at `origin + V t` (`fix move linear`);
2. contact forces at the new positions and the half-step velocities (springs advanced);
3. second half kick; lobe forces and torques summed to their bodies first.

Wall disks never move and receive no force (`fix freeze`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import bodies as rigid
from .contact import ContactParams
from .forces import grain_forces
from .intruder import contact_count, drag, intruder_forces, position_at
from .neighbors import ContactLists, max_displacement_sq
from .state import Bodies, Springs, State, System, replace


def _assemble(walls, disks, lobes):
    """Concatenate per-disk arrays in the particle layout: disks, lobes (from `[B, 2, ...]`),
    walls."""
    lobes = lobes.reshape((-1,) + lobes.shape[2:])
    return jnp.concatenate([disks, lobes, walls], axis=0)


def evaluate_forces(state: State, system: System, lists: ContactLists, params: ContactParams,
                    dt, update_spring: bool = True) -> State:
    """Contact forces and torques at the state's positions and velocities.

    Stores them on the particles (walls get zero), sums the lobes' to their bodies, and stores
    the intruder's force and the advanced springs. `update_spring=False` is LAMMPS's `setup`
    evaluation (history read, not advanced), used once before the first step.
    """
    p = state.particles
    force, torque, grain_spring = grain_forces(
        p.position, p.velocity, p.spin, state.springs.grain, lists, system, params, dt,
        update_spring,
    )
    intruder = state.intruder
    intruder_spring = state.springs.intruder
    if system.has_intruder:
        force, torque, f_intruder, intruder_spring = intruder_forces(
            p.position, p.velocity, p.spin, state.springs.intruder, intruder, lists, system,
            params, dt, update_spring, grain_force=force, grain_torque=torque,
        )
        intruder = replace(intruder, force=f_intruder)
    n, nb = system.n_disks, system.n_bodies
    b = state.bodies
    lever = rigid.rotate(b.orientation, system.lobe_offset)
    body_force, body_torque = rigid.sum_to_bodies(
        force[n:].reshape(nb, 2, 2), torque[n:].reshape(nb, 2), lever
    )
    # background viscous damping (zero in the drag experiment): F = -c m v, T = -c I omega,
    # on free disks and on dumbbell bodies as wholes; written with the walls' zero rows as one
    # concatenation (an update of the disk rows and then a concatenation were two passes)
    c = params.viscous
    walls = system.n_walls
    particles = replace(
        p,
        force=jnp.concatenate([force[:n] - c * system.mass[:n, None] * p.velocity[:n], force[n:],
                               jnp.zeros((walls, 2), force.dtype)]),
        torque=jnp.concatenate([torque[:n] - c * system.disk_inertia * p.spin[:n], torque[n:],
                                jnp.zeros((walls,), torque.dtype)]),
    )
    body_force = body_force - c * system.body_mass[:, None] * b.velocity
    body_torque = body_torque - c * system.body_inertia * b.spin
    return replace(
        state,
        particles=particles,
        bodies=replace(b, force=body_force, torque=body_torque),
        intruder=intruder,
        springs=Springs(grain=grain_spring, intruder=intruder_spring),
    )


def _half_kick_disks(velocity, spin, force, torque, mass, inertia, half_dt):
    velocity = velocity + half_dt * force / mass[:, None]
    spin = spin + half_dt * torque / inertia
    return velocity, spin


def _half_kick_bodies(b: Bodies, system: System, half_dt):
    velocity = b.velocity + half_dt * b.force / system.body_mass[:, None]
    spin = b.spin + half_dt * b.torque / system.body_inertia
    return velocity, spin


def step(state: State, system: System, lists: ContactLists, params: ContactParams, dt) -> State:
    """Advance the state by one velocity-Verlet step of length `dt`."""
    n, nm = system.n_disks, system.n_mobile
    half_dt = 0.5 * dt
    p, b = state.particles, state.bodies

    # 1. half kick and drift
    v_disk, w_disk = _half_kick_disks(
        p.velocity[:n], p.spin[:n], p.force[:n], p.torque[:n], system.mass[:n],
        system.disk_inertia, half_dt,
    )
    x_disk = p.position[:n] + dt * v_disk
    v_body, w_body = _half_kick_bodies(b, system, half_dt)
    x_body = b.position + dt * v_body
    q_body = rigid.richardson(b.orientation, w_body, dt)
    x_lobe, v_lobe, _ = rigid.lobe_kinematics(x_body, q_body, v_body, w_body, system.lobe_offset)
    w_lobe = jnp.repeat(w_body, 2)

    zeros2 = jnp.zeros((system.n_walls, 2), p.velocity.dtype)
    moved = replace(
        state,
        particles=replace(
            p,
            position=_assemble(p.position[nm:], x_disk, x_lobe),
            velocity=_assemble(zeros2, v_disk, v_lobe),
            spin=jnp.concatenate([w_disk, w_lobe, jnp.zeros((system.n_walls,), p.spin.dtype)]),
        ),
        bodies=replace(b, position=x_body, orientation=q_body, velocity=v_body, spin=w_body),
        intruder=replace(state.intruder,
                         position=position_at(state.intruder, state.step + 1, dt)),
        step=state.step + 1,
    )

    # 2. forces at the new positions, half-step velocities
    moved = evaluate_forces(moved, system, lists, params, dt)

    # 3. second half kick
    p, b = moved.particles, moved.bodies
    v_disk, w_disk = _half_kick_disks(
        p.velocity[:n], p.spin[:n], p.force[:n], p.torque[:n], system.mass[:n],
        system.disk_inertia, half_dt,
    )
    v_body, w_body = _half_kick_bodies(b, system, half_dt)
    _, v_lobe, _ = rigid.lobe_kinematics(b.position, b.orientation, v_body, w_body,
                                         system.lobe_offset)
    particles = replace(
        p,
        velocity=_assemble(zeros2, v_disk, v_lobe),
        spin=jnp.concatenate([w_disk, jnp.repeat(w_body, 2),
                              jnp.zeros((system.n_walls,), p.spin.dtype)]),
    )
    return replace(moved, particles=particles, bodies=replace(b, velocity=v_body, spin=w_body))


def measure(state: State, system: System, lists: ContactLists, dt):
    """The per-sample observables (`timeseries.csv`, docs/observables.md), instantaneous after
    the step."""
    return dict(
        step=state.step,
        t=state.step * dt,
        x_intruder=state.intruder.position[0],
        drag=drag(state.intruder),
        n_contacts=contact_count(state.particles.position, state.intruder, lists, system),
        intruder_fx=state.intruder.force[0],
        intruder_fy=state.intruder.force[1],
    )


def run_chunk(state: State, system: System, lists: ContactLists, params: ContactParams, dt,
              n_samples, capacity: int, sample_every: int, observe=None):
    """`n_samples * sample_every` steps with fixed lists, one sample after every
    `sample_every` steps.

    `n_samples` may be a traced integer (at most the static `capacity`, the length of the
    sample buffers), so chunks of any length share one compiled program.

    `observe(state, system, lists, params)`, if given, returns a dict of extra observables
    sampled with the others.

    **Returns:** `(state, samples, moved_sq)`: `samples` a dict of `[capacity]` arrays of
    which the first `n_samples` are filled, and `moved_sq` the largest squared displacement of
    any mobile particle or the intruder from the lists' reference positions seen at any step
    (the caller compares it with `(skin/2)^2`).
    """

    def one_step(carry, _):
        state, moved_sq = carry
        state = step(state, system, lists, params, dt)
        d2 = max_displacement_sq(state.particles.position, state.intruder.position, lists,
                                 system)
        return (state, jnp.maximum(moved_sq, d2)), None

    def sample_of(state):
        sample = measure(state, system, lists, dt)
        if observe is not None:
            sample.update(observe(state, system, lists, params))
        return sample

    buffers = jax.tree_util.tree_map(
        lambda s: jnp.zeros((capacity,) + s.shape, s.dtype), jax.eval_shape(sample_of, state))

    def one_sample(k, carry):
        state, moved_sq, buffers = carry
        (state, moved_sq), _ = jax.lax.scan(one_step, (state, moved_sq), None,
                                            length=sample_every)
        buffers = jax.tree_util.tree_map(lambda b, v: b.at[k].set(v), buffers, sample_of(state))
        return state, moved_sq, buffers

    moved0 = jnp.zeros((), state.particles.position.dtype)
    state, moved_sq, samples = jax.lax.fori_loop(0, n_samples, one_sample,
                                                 (state, moved0, buffers))
    return state, samples, moved_sq


__all__ = ["evaluate_forces", "measure", "run_chunk", "step"]
