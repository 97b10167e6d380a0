"""Rigid dumbbells: two lobes moving as one body (docs/model.md, grains and integrator).

The body is integrated (centre of mass and orientation) and its lobes are placed from it every
step; lobe forces and torques are summed to the body with the lever arm of each lobe. The
orientation update is LAMMPS's `fix rigid/small` Richardson iteration restricted to rotations
about z, so that a dumbbell follows the same discrete trajectory in both codes.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

# the constants live in a module without JAX (the names stay importable from here)
from .constants import (AREAL_DENSITY, DISK_DIAMETER, DUMBBELL_FRACTION,  # noqa: F401
                        INERTIA, INERTIA_PREFACTOR, LOBE_DIAMETER, POLYDISPERSITY)


def rotate(orientation, offset):
    """Rotate body-frame vectors by the body's orientation.

    **Arguments:**
    - `orientation`: `[B, 2]` quaternion components `(q0, q3)`.
    - `offset`: `[B, K, 2]` vectors in the body frame.

    **Returns:** `[B, K, 2]` the same vectors in the lab frame. Uses LAMMPS's `q_to_exyz`
    (`ex = (q0^2 - q3^2, 2 q0 q3)`, `ey = (-2 q0 q3, q0^2 - q3^2)`).
    """
    xp = _namespace(orientation, offset)
    q0, q3 = orientation[:, 0], orientation[:, 1]
    c = (q0 * q0 - q3 * q3)[:, None]
    s = (2.0 * q0 * q3)[:, None]
    ox, oy = offset[..., 0], offset[..., 1]
    return xp.stack([c * ox - s * oy, s * ox + c * oy], axis=-1)


def _namespace(*arrays):
    """numpy where every array is a host (numpy) array, else jax.numpy: a system being built
    from atoms is computed on the host, one rounding per operation as JAX's op-by-op dispatch
    gives, without a compilation per operation."""
    return np if all(isinstance(a, np.ndarray) for a in arrays) else jnp


def _normalize(q):
    return q / jnp.sqrt(jnp.sum(q * q, axis=-1, keepdims=True))


def _half_omega_q(orientation, spin):
    """`w q` for `w = (0, 0, spin)`: the quaternion derivative `dq/dt = 1/2 w q` without 1/2."""
    q0, q3 = orientation[:, 0], orientation[:, 1]
    return jnp.stack([-spin * q3, spin * q0], axis=-1)


def richardson(orientation, spin, dt):
    """Advance the orientation one step at constant spin (LAMMPS `MathExtra::richardson`).

    With `dtq = dt/2`: a full Euler step and two half steps of `dq/dt = 1/2 w q` are combined as
    `q = normalize(2 q_half - q_full)`. For a rotation about a principal axis (z is one for a
    dumbbell lying in the plane) the spin is unchanged at the half step.

    **Arguments:** `orientation` `[B, 2]`, `spin` `[B]`, `dt` scalar. **Returns:** `[B, 2]`.
    """
    dtq = 0.5 * dt
    wq = _half_omega_q(orientation, spin)
    q_full = _normalize(orientation + dtq * wq)
    q_half = _normalize(orientation + 0.5 * dtq * wq)
    q_half = _normalize(q_half + 0.5 * dtq * _half_omega_q(q_half, spin))
    return _normalize(2.0 * q_half - q_full)


def lobe_kinematics(position, orientation, velocity, spin, lobe_offset):
    """Lobe positions and velocities of rigid bodies.

    **Arguments:** body `position` `[B, 2]`, `orientation` `[B, 2]`, `velocity` `[B, 2]`,
    `spin` `[B]`, `lobe_offset` `[B, 2, 2]` (body frame).

    **Returns:** `(lobe_position, lobe_velocity, lever)`, each `[B, 2, 2]`; `lever` is the
    lab-frame vector from the centre of mass to each lobe; `v = V + w z x lever`.
    """
    xp = _namespace(position, orientation, velocity, spin, lobe_offset)
    lever = rotate(orientation, lobe_offset)
    lobe_position = position[:, None, :] + lever
    w = spin[:, None]
    lobe_velocity = velocity[:, None, :] + xp.stack(
        [-w * lever[..., 1], w * lever[..., 0]], axis=-1
    )
    return lobe_position, lobe_velocity, lever


def sum_to_bodies(lobe_force, lobe_torque, lever):
    """Total force and torque on each body from its lobes.

    **Arguments:** `lobe_force` `[B, 2, 2]`, `lobe_torque` `[B, 2]`, `lever` `[B, 2, 2]`.

    **Returns:** `(force [B, 2], torque [B])`, the torque being
    `sum_k (lever_k x f_k)_z + tau_k`.
    """
    force = jnp.sum(lobe_force, axis=1)
    arm = lever[..., 0] * lobe_force[..., 1] - lever[..., 1] * lobe_force[..., 0]
    torque = jnp.sum(arm + lobe_torque, axis=1)
    return force, torque


def body_inertia(lobe_mass, lobe_radius, lobe_offset, prefactor):
    """Moment of inertia of a rigid body about its centre of mass (numpy, host side).

    **Arguments:** `lobe_mass`, `lobe_radius` `[B, 2]`, `lobe_offset` `[B, 2, 2]` relative to
    the centre of mass, `prefactor` 0.5 (disk) or 0.4 (sphere, LAMMPS).

    **Returns:** `[B]`: `sum_k (c m_k r_k^2 + m_k |offset_k|^2)`.
    """
    arm2 = np.sum(np.asarray(lobe_offset) ** 2, axis=-1)
    return np.sum(prefactor * lobe_mass * lobe_radius**2 + lobe_mass * arm2, axis=1)


def bodies_from_lobes(lobe_position, lobe_velocity, lobe_spin, lobe_mass, lobe_radius, prefactor):
    """Rigid-body state from the lobes of each dumbbell (numpy, host side).

    The lobes of one body must already be in the same periodic image. The velocity is the
    mass-weighted mean; the spin follows from the angular momentum about the centre of mass
    (orbital plus the lobes' own spins), divided by the body's inertia, as LAMMPS's fix
    rigid/small does in its setup. The body frame has lobe 0 on its +x axis.

    **Returns:** `(com [B,2], orientation [B,2], velocity [B,2], spin [B], offset [B,2,2],
    mass [B], inertia [B])`.
    """
    lobe_mass = np.asarray(lobe_mass, dtype=np.float64)
    mass = lobe_mass.sum(axis=1)
    w = lobe_mass[..., None] / mass[:, None, None]
    com = np.sum(w * lobe_position, axis=1)
    velocity = np.sum(w * lobe_velocity, axis=1)
    lever = lobe_position - com[:, None, :]
    axis = lobe_position[:, 0] - lobe_position[:, 1]
    theta = np.arctan2(axis[:, 1], axis[:, 0])
    orientation = np.stack([np.cos(0.5 * theta), np.sin(0.5 * theta)], axis=-1)
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    # body-frame offset = R(-theta) lever
    offset = np.stack(
        [c * lever[..., 0] + s * lever[..., 1], -s * lever[..., 0] + c * lever[..., 1]], axis=-1
    )
    inertia = body_inertia(lobe_mass, lobe_radius, offset, prefactor)
    rel = lobe_velocity - velocity[:, None, :]
    orbital = lobe_mass * (lever[..., 0] * rel[..., 1] - lever[..., 1] * rel[..., 0])
    own = prefactor * lobe_mass * lobe_radius**2 * lobe_spin
    spin = np.sum(orbital + own, axis=1) / inertia
    return com, orientation, velocity, spin, offset, mass, inertia
