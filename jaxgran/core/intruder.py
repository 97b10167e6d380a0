"""The intruder: a disk moved kinematically at constant velocity (no rotation), its contacts
with the grains, the drag and the contact number (docs/model.md, intruder; docs/observables.md,
drag and contact number).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import native
from .contact import ContactParams, PairResult, hertz_history
from .neighbors import ContactLists, minimum_image
from .state import Intruder, System


def position_at(intruder: Intruder, step, dt):
    """`x(t) = origin + V t` with `t = step dt`, the arithmetic of LAMMPS's `fix move linear`."""
    return intruder.origin + intruder.velocity * (step * dt)


def _recomputed_law(update_spring: bool):
    """`hertz_history` differentiated by recomputing it: its backward pass is `jax.vjp` of the
    law at the saved inputs. The forward is the law itself; what changes is what a gradient
    stores. Differentiated directly, the law's ~75 intermediates on the intruder's slots were
    each a residual, stored and read back at every step of a window (one small XLA operation
    apiece: the largest share of the JAX part of a gradient's cost, benchmarks/RESULTS.md,
    "Gradient cost"); recomputed, its dozen inputs are."""

    def law(*args):
        return hertz_history(*args, update_spring=update_spring)

    recomputed = jax.custom_vjp(law)
    recomputed.defvjp(lambda *args: (law(*args), args),
                      lambda args, cotangent: jax.vjp(law, *args)[1](cotangent))
    return recomputed


_LAW = {True: _recomputed_law(True), False: _recomputed_law(False)}


def intruder_pairs(position, velocity, spin, spring, intruder: Intruder, lists: ContactLists,
                   system: System, params: ContactParams, dt,
                   update_spring: bool = True) -> PairResult:
    """The contact law on each intruder candidate pair `(grain, intruder)`, shape `[C]`.

    Forces and torques are those on the grain; the intruder does not rotate.
    """
    idx = lists.intruder_neighbors
    pos = jnp.take(position, idx, axis=0, mode="clip")
    vel = jnp.take(velocity, idx, axis=0, mode="clip")
    w = jnp.take(spin, idx, mode="clip")
    del_x, del_y = minimum_image(
        pos[:, 0] - intruder.position[0], pos[:, 1] - intruder.position[1], system
    )
    radius = jnp.take(system.radius, idx, mode="clip")
    return _LAW[bool(update_spring)](
        del_x, del_y,
        vel[:, 0] - intruder.velocity[0], vel[:, 1] - intruder.velocity[1],
        w, 0.0, radius, system.intruder_radius, lists.intruder_m_eff,
        spring[:, 0], spring[:, 1],
        lists.intruder_candidate, params, dt,
    )


def intruder_forces(position, velocity, spin, spring, intruder: Intruder, lists: ContactLists,
                    system: System, params: ContactParams, dt, update_spring: bool = True,
                    grain_force=None, grain_torque=None):
    """Forces between the intruder and the grains.

    `grain_force` `[n_mobile, 2]` and `grain_torque` `[n_mobile]`, if given, are the
    accumulators the grains' shares are added to (saves a zero array and a pass over it).

    On the CPU in float64 the native kernel computes them (`native.intruder_forces`, the same
    law to rounding, one loop instead of about twenty small XLA operations a step), and a
    gradient differentiates the JAX path below at the same inputs.

    **Returns:** `(grain_force [n_mobile, 2], grain_torque [n_mobile], intruder_force [2],
    spring [C, 2])`. The intruder's force is minus the sum of the forces on its partners.
    """
    n_mobile = system.n_mobile
    if grain_force is None:
        grain_force = jnp.zeros((n_mobile, 2), position.dtype)
    if grain_torque is None:
        grain_torque = jnp.zeros((n_mobile,), position.dtype)
    args = (position, velocity, spin, spring, intruder, lists, system, params, dt,
            grain_force, grain_torque)
    if position.dtype == jnp.float64 and native.available():
        return _NATIVE[bool(update_spring)](*args)
    return _jax_intruder_forces(*args, update_spring=update_spring)


def _native_or_jax(update_spring: bool):
    """`intruder_forces` by the native kernel on the CPU (the JAX path elsewhere),
    differentiated by the JAX path's vjp at the same inputs."""

    def native_path(*args):
        *head, grain_force, grain_torque = args
        return native.intruder_forces(*head, update_spring, grain_force, grain_torque)

    def jax_path(*args):
        return _jax_intruder_forces(*args, update_spring=update_spring)

    @jax.custom_vjp
    def forces(*args):
        return native.by_platform(*args, cpu=native_path, default=jax_path)

    def forward(*args):
        # the accumulators are not saved: the outputs are them plus what the other inputs
        # give, so their cotangents are the outputs' (and a gradient stores no copy of the
        # grain forces per step)
        return forces(*args), args[:-2]

    def backward(head, cotangent):
        c_force, c_torque = cotangent[0], cotangent[1]

        def from_head(*head):
            return jax_path(*head, jnp.zeros_like(c_force), jnp.zeros_like(c_torque))

        return (*jax.vjp(from_head, *head)[1](cotangent), c_force, c_torque)

    forces.defvjp(forward, backward)
    return forces


def _jax_intruder_forces(position, velocity, spin, spring, intruder: Intruder,
                         lists: ContactLists, system: System, params: ContactParams, dt,
                         grain_force, grain_torque, update_spring: bool = True):
    """`intruder_forces` in JAX (other platforms, float32, gradients, and the kernel's
    reference)."""
    pairs = intruder_pairs(position, velocity, spin, spring, intruder, lists, system, params,
                           dt, update_spring)
    idx = lists.intruder_neighbors
    f = jnp.stack([pairs.force_x, pairs.force_y], axis=-1)
    grain_force = grain_force.at[idx].add(f, mode="drop")
    grain_torque = grain_torque.at[idx].add(pairs.torque_i, mode="drop")
    intruder_force = -jnp.sum(f, axis=0)
    spring = jnp.stack([pairs.spring_x, pairs.spring_y], axis=-1)
    return grain_force, grain_torque, intruder_force, spring


_NATIVE = {True: _native_or_jax(True), False: _native_or_jax(False)}


def drag(intruder: Intruder):
    """Drag `F_D`: the contact force on the intruder along -V (positive when it opposes the
    motion). For V = 0 it is the force along -x."""
    v = intruder.velocity
    speed = jnp.sqrt(jnp.sum(v * v))
    direction = jnp.where(speed > 0, v / jnp.where(speed > 0, speed, 1.0), jnp.array([1.0, 0.0]))
    return -jnp.sum(intruder.force * direction)


def contact_count(position, intruder: Intruder, lists: ContactLists, system: System):
    """`N_c`: the number of grains (bodies) touching the intruder; a dumbbell with both lobes
    in contact counts once."""
    idx = lists.intruder_neighbors
    pos = jnp.take(position, idx, axis=0, mode="clip")
    dx, dy = minimum_image(
        pos[:, 0] - intruder.position[0], pos[:, 1] - intruder.position[1], system
    )
    reach = jnp.take(system.radius, idx, mode="clip") + system.intruder_radius
    touching = lists.intruder_candidate & (dx * dx + dy * dy < reach * reach)
    body = jnp.where(touching, jnp.take(system.body, idx, mode="clip"), -1)
    # count distinct bodies: a touching slot counts unless an earlier slot has the same body
    same = (body[:, None] == body[None, :]) & touching[None, :]
    earlier = jnp.tril(same, k=-1).any(axis=1)
    return jnp.sum(touching & ~earlier)
