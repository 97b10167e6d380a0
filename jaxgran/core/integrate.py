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

import functools

import jax
import jax.numpy as jnp

from . import bodies as rigid
from . import native
from .contact import ContactParams
from .forces import grain_forces
from .intruder import contact_count, drag, intruder_forces, position_at
from .neighbors import ContactLists, max_displacement_sq
from .state import Springs, State, System, replace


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
    p, b = state.particles, state.bodies
    force, torque, intruder, springs = contact_forces(state, system, lists, params, dt,
                                                      update_spring)
    force, torque, body_force, body_torque = _stored_forces(
        force, torque, p.velocity, p.spin, b.orientation, b.velocity, b.spin,
        *_constants(system), params.viscous)
    return replace(
        state,
        particles=replace(p, force=force, torque=torque),
        bodies=replace(b, force=body_force, torque=body_torque),
        intruder=intruder,
        springs=springs,
    )


def contact_forces(state: State, system: System, lists: ContactLists, params: ContactParams,
                   dt, update_spring: bool = True):
    """The contact forces of the state's mobile particles (grains, walls and the intruder).

    **Returns:** `(force [n_mobile, 2], torque [n_mobile], intruder, springs)`: the intruder
    with its force stored, the springs advanced (or only read, `update_spring=False`)."""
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
    return force, torque, intruder, Springs(grain=grain_spring, intruder=intruder_spring)


def _constants(system: System):
    """The disks' `mass`, `inertia` `[n_disks]`, the bodies' `body_mass`, `body_inertia`
    `[B]` and `lobe_offset` `[B, 2, 2]`: the constants of both halves of a step."""
    n = system.n_disks
    return (system.mass[:n], system.disk_inertia, system.body_mass, system.body_inertia,
            system.lobe_offset)


def _stored_forces(force, torque, velocity, spin, orientation, body_velocity, body_spin, mass,
                   inertia, body_mass, body_inertia, lobe_offset, viscous):
    """The forces a state stores, from the contact forces of the mobile rows `[n_mobile]`:
    the lobes' summed to their bodies, background damping, the walls' rows zero.

    **Returns:** `(force [N, 2], torque [N], body_force [B, 2], body_torque [B])`."""
    n, n_bodies = mass.shape[0], body_spin.shape[0]
    walls = spin.shape[0] - n - 2 * n_bodies
    lever = rigid.rotate(orientation, lobe_offset)
    body_force, body_torque = rigid.sum_to_bodies(
        force[n:].reshape(n_bodies, 2, 2), torque[n:].reshape(n_bodies, 2), lever)
    # background viscous damping (zero in the drag experiment): F = -c m v, T = -c I omega,
    # on free disks and on dumbbell bodies as wholes; written with the walls' zero rows as one
    # concatenation (an update of the disk rows and then a concatenation were two passes)
    c = viscous
    force = jnp.concatenate([force[:n] - c * mass[:, None] * velocity[:n], force[n:],
                             jnp.zeros((walls, 2), force.dtype)])
    torque = jnp.concatenate([torque[:n] - c * inertia * spin[:n], torque[n:],
                              jnp.zeros((walls,), torque.dtype)])
    body_force = body_force - c * body_mass[:, None] * body_velocity
    body_torque = body_torque - c * body_inertia * body_spin
    return force, torque, body_force, body_torque


def _half_kick(velocity, spin, force, torque, mass, inertia, half_dt):
    """`v += dt/2 F / m`, `w += dt/2 T / I` of free disks or of bodies."""
    velocity = velocity + half_dt * force / mass[:, None]
    spin = spin + half_dt * torque / inertia
    return velocity, spin


def jax_drift(position, velocity, spin, force, torque, body_position, orientation,
              body_velocity, body_spin, body_force, body_torque, mass, inertia, body_mass,
              body_inertia, lobe_offset, dt):
    """The first half of a step in JAX: half kick and drift of the free disks and the bodies,
    the lobes placed from their bodies, the walls at rest (the reference of the native
    `native.drift`, and the path of other platforms).

    **Arguments:** the particles' `position`, `velocity`, `force` `[N, 2]`, `spin`, `torque`
    `[N]`; the bodies' `body_position`, `orientation`, `body_velocity`, `body_force` `[B, 2]`,
    `body_spin`, `body_torque` `[B]`; the constants of `_constants`; `dt`.

    **Returns:** `(position, velocity [N, 2], spin [N], body_position, orientation,
    body_velocity [B, 2], body_spin [B])` after the half kick and drift.
    """
    n, n_bodies = mass.shape[0], body_spin.shape[0]
    n_mobile = n + 2 * n_bodies
    walls = position.shape[0] - n_mobile
    half_dt = 0.5 * dt
    v_disk, w_disk = _half_kick(velocity[:n], spin[:n], force[:n], torque[:n], mass, inertia,
                                half_dt)
    x_disk = position[:n] + dt * v_disk
    v_body, w_body = _half_kick(body_velocity, body_spin, body_force, body_torque, body_mass,
                                body_inertia, half_dt)
    x_body = body_position + dt * v_body
    q_body = rigid.richardson(orientation, w_body, dt)
    x_lobe, v_lobe, _ = rigid.lobe_kinematics(x_body, q_body, v_body, w_body, lobe_offset)
    zeros2 = jnp.zeros((walls, 2), velocity.dtype)
    return (_assemble(position[n_mobile:], x_disk, x_lobe), _assemble(zeros2, v_disk, v_lobe),
            _spins(w_disk, w_body, walls), x_body, q_body, v_body, w_body)


def jax_kick(force, torque, velocity, spin, orientation, body_velocity, body_spin, mass,
             inertia, body_mass, body_inertia, lobe_offset, dt, viscous):
    """The second half of a step in JAX, after the contact forces: the stored forces
    (`_stored_forces`) and the second half kick (the reference of the native `native.kick`,
    and the path of other platforms).

    **Arguments:** the contact `force` `[n_mobile, 2]` and `torque` `[n_mobile]`; the
    half-step `velocity` `[N, 2]`, `spin` `[N]`, the bodies' `orientation`, `body_velocity`
    `[B, 2]`, `body_spin` `[B]`; the constants of `_constants`; `dt` and the damping rate
    `viscous`.

    **Returns:** `(force [N, 2], torque [N], body_force [B, 2], body_torque [B], velocity
    [N, 2], spin [N], body_velocity [B, 2], body_spin [B])`: the stored forces and the
    velocities at the end of the step.
    """
    n = mass.shape[0]
    walls = spin.shape[0] - n - 2 * body_spin.shape[0]
    force, torque, body_force, body_torque = _stored_forces(
        force, torque, velocity, spin, orientation, body_velocity, body_spin, mass, inertia,
        body_mass, body_inertia, lobe_offset, viscous)
    half_dt = 0.5 * dt
    v_disk, w_disk = _half_kick(velocity[:n], spin[:n], force[:n], torque[:n], mass, inertia,
                                half_dt)
    v_body, w_body = _half_kick(body_velocity, body_spin, body_force, body_torque, body_mass,
                                body_inertia, half_dt)
    # (the lobe positions that lobe_kinematics also returns are not used: XLA drops them)
    _, v_lobe, _ = rigid.lobe_kinematics(body_velocity, orientation, v_body, w_body,
                                         lobe_offset)
    zeros2 = jnp.zeros((walls, 2), velocity.dtype)
    return (force, torque, body_force, body_torque, _assemble(zeros2, v_disk, v_lobe),
            _spins(w_disk, w_body, walls), v_body, w_body)


def _spins(disk_spin, body_spin, walls: int):
    """The particles' spins `[N]`: the disks', each body's on its two lobes, the walls' zero."""
    return jnp.concatenate([disk_spin, jnp.repeat(body_spin, 2),
                            jnp.zeros((walls,), disk_spin.dtype)])


def _native_backward_of(name: str) -> bool:
    """Whether the half `name` ("drift", "kick") is differentiated by its native vjp kernel
    (`NATIVE_STEP_BACKWARD`: a bool for both halves, or a dict by half)."""
    choice = NATIVE_STEP_BACKWARD
    return bool(choice[name] if isinstance(choice, dict) else choice)


def _native_or_jax(name, native_half, native_vjp, jax_half):
    """`native_half` on the CPU, `jax_half` on other platforms, differentiated by `native_vjp`
    on the CPU where `NATIVE_STEP_BACKWARD` says so for `name` and by the vjp of `jax_half`
    otherwise (the kernels mirror `jax_half` and its vjp to rounding)."""

    @jax.custom_vjp
    def half(*args):
        return native.by_platform(*args, cpu=native_half, default=jax_half)

    def forward(*args):
        return half(*args), args

    def jax_backward(args, cotangent):
        return jax.vjp(jax_half, *args)[1](cotangent)

    def backward(args, cotangent):
        if not _native_backward_of(name):
            return jax_backward(args, cotangent)
        return native.by_platform(args, cotangent, cpu=native_vjp, default=jax_backward)

    half.defvjp(forward, backward)
    return half


_native_drift = _native_or_jax("drift", native.drift, native.drift_vjp, jax_drift)
_native_kick = _native_or_jax("kick", native.kick, native.kick_vjp, jax_kick)

#: which native halves are differentiated by their native vjp kernels (`integrate_vjp.cc`)
#: rather than by the JAX halves' vjp: True or False for both, or a dict by half. By default
#: the kick by its kernel and the drift by the JAX vjp, the faster in a whole gradient
#: (`benchmarks/RESULTS.md`, "Gradient cost"): the drift kernel's scalar rows (the bodies'
#: rotation, divisions and square roots) cost more than XLA's vjp, which also drops the
#: cotangents nothing uses; the kick kernel beats XLA's. Read when a gradient is traced.
NATIVE_STEP_BACKWARD = {"drift": False, "kick": True}

#: whether `step` runs its two halves in the native kernels on the CPU in float64 (True) or
#: in JAX (False: for comparisons; read when a function is traced)
NATIVE_STEP = True


def step(state: State, system: System, lists: ContactLists, params: ContactParams, dt) -> State:
    """Advance the state by one velocity-Verlet step of length `dt`.

    On the CPU in float64 the two halves around the force evaluation run in the native kernels
    (`native.drift`, `native.kick`: one pass over the rows each, split over threads) where they
    are available; elsewhere, and with `NATIVE_STEP = False`, in JAX (`jax_drift`,
    `jax_kick`). The two agree to rounding (`tests/test_native_step.py`), and so do their
    gradients: each native half is differentiated by its native vjp kernel
    (`native.drift_vjp`, `native.kick_vjp`) or by the JAX half's vjp, as
    `NATIVE_STEP_BACKWARD` says."""
    if NATIVE_STEP and state.particles.position.dtype == jnp.float64 and native.available():
        return _step(state, system, lists, params, dt, _native_drift, _native_kick)
    return _jax_step(state, system, lists, params, dt)


def _jax_step(state: State, system: System, lists: ContactLists, params: ContactParams,
              dt) -> State:
    """`step` with both halves in JAX."""
    return _step(state, system, lists, params, dt, jax_drift, jax_kick)


def _native_step(state: State, system: System, lists: ContactLists, params: ContactParams,
                 dt) -> State:
    """`step` with both halves in the native kernels (CPU, float64)."""
    return _step(state, system, lists, params, dt, _native_drift, _native_kick)


def _step(state, system, lists, params, dt, drift, kick) -> State:
    # 1. half kick and drift (intruder placed at origin + V t); 2. contact forces at the new
    # positions and half-step velocities (springs advanced); 3. stored forces, second half kick
    p, b = state.particles, state.bodies
    x, v, w, bx, bq, bv, bw = drift(p.position, p.velocity, p.spin, p.force, p.torque,
                                    b.position, b.orientation, b.velocity, b.spin, b.force,
                                    b.torque, *_constants(system), dt)
    moved = replace(
        state,
        particles=replace(p, position=x, velocity=v, spin=w),
        bodies=replace(b, position=bx, orientation=bq, velocity=bv, spin=bw),
        intruder=replace(state.intruder,
                         position=position_at(state.intruder, state.step + 1, dt)),
        step=state.step + 1,
    )
    force, torque, intruder, springs = contact_forces(moved, system, lists, params, dt)
    f, t, bf, bt, v, w, bv, bw = kick(force, torque, v, w, bq, bv, bw, *_constants(system),
                                      dt, params.viscous)
    return replace(
        moved,
        particles=replace(moved.particles, force=f, torque=t, velocity=v, spin=w),
        bodies=replace(moved.bodies, force=bf, torque=bt, velocity=bv, spin=bw),
        intruder=intruder,
        springs=springs,
    )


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


@functools.partial(jax.jit, static_argnames=("observe",))
def _sample(state: State, system: System, lists: ContactLists, params: ContactParams, dt,
            observe=None) -> dict:
    """One sample of `run_chunk`: `measure`, and `observe`'s observables. Jitted on its own so
    that a chunk traces it once: the `jax.eval_shape` that sizes the sample buffers and the
    loop's body share the trace (XLA inlines the call: the same program)."""
    sample = measure(state, system, lists, dt)
    if observe is not None:
        sample.update(observe(state, system, lists, params))
    return sample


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
        return _sample(state, system, lists, params, dt, observe=observe)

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


__all__ = ["NATIVE_STEP", "NATIVE_STEP_BACKWARD", "contact_forces", "evaluate_forces",
           "jax_drift", "jax_kick", "measure", "run_chunk", "step"]
