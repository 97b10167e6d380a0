"""Simulation state and the constant description of a system, as small frozen pytrees.

Particle layout (static counts, fixed for a run), one row per contact disk ("grain"):

    [ disks (n_disks) | dumbbell lobes (2 n_bodies; body b owns rows n_disks+2b, n_disks+2b+1) |
      wall disks (n_walls) ]

The first `n_mobile = n_disks + 2 n_bodies` rows move; wall disks never move. The intruder is
kept apart: it is 5-15x larger than a grain and gets its own contact list (see `intruder.py`).
Because lobes are contiguous and paired, summing lobe forces to bodies is a reshape, not a
scatter.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

static = dict(static=True)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class System:
    """Everything about a system that does not change during a run.

    Shapes: `N` contact disks (disks, lobes, walls), `B` dumbbells.
    """

    radius: jax.Array  # [N]
    mass: jax.Array  # [N] own mass of each disk or lobe (walls: their nominal mass)
    contact_mass: jax.Array  # [N] mass entering m_eff: the whole body's mass for a lobe
    body: jax.Array  # [N] int, rows with equal `body` never interact (a dumbbell's lobes)
    disk_inertia: jax.Array  # [n_disks] moment of inertia of each free disk
    body_mass: jax.Array  # [B]
    body_inertia: jax.Array  # [B] about the centre of mass, parallel-axis term included
    lobe_offset: jax.Array  # [B, 2, 2] lobe centres in the body frame (relative to the COM)
    intruder_radius: jax.Array  # [] (0 when there is no intruder)
    intruder_mass: jax.Array  # []
    lx: float = dataclasses.field(metadata=static)  # periodic length in x
    ly: float = dataclasses.field(metadata=static)  # height of the box holding all particles
    y_low: float = dataclasses.field(metadata=static)  # lower edge of that box
    periodic_y: bool = dataclasses.field(metadata=static)
    n_disks: int = dataclasses.field(metadata=static)
    n_bodies: int = dataclasses.field(metadata=static)
    n_walls: int = dataclasses.field(metadata=static)
    has_intruder: bool = dataclasses.field(metadata=static)

    @property
    def n_mobile(self) -> int:
        return self.n_disks + 2 * self.n_bodies

    @property
    def n_grains(self) -> int:
        """Grains as bodies: free disks plus dumbbells."""
        return self.n_disks + self.n_bodies

    @property
    def n_particles(self) -> int:
        return self.n_mobile + self.n_walls


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Particles:
    """Per-disk kinematics and the last evaluated forces. Shapes `[N, 2]` and `[N]`."""

    position: jax.Array  # [N, 2]
    velocity: jax.Array  # [N, 2]
    spin: jax.Array  # [N] angular velocity about z
    force: jax.Array  # [N, 2] contact force from the last evaluation
    torque: jax.Array  # [N] contact torque from the last evaluation


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Bodies:
    """Rigid dumbbells. Orientation is the unit quaternion of a z rotation, stored as its two
    non-zero components `(q0, q3) = (cos(theta/2), sin(theta/2))`, as LAMMPS's fix rigid/small
    integrates it. Shapes `[B, 2]` and `[B]`."""

    position: jax.Array  # [B, 2] centre of mass
    orientation: jax.Array  # [B, 2] (q0, q3)
    velocity: jax.Array  # [B, 2]
    spin: jax.Array  # [B]
    force: jax.Array  # [B, 2] summed lobe forces
    torque: jax.Array  # [B] summed lobe torques including lever arms


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Intruder:
    """The kinematic intruder: `x(t) = origin + velocity * t`, no rotation."""

    origin: jax.Array  # [2]
    velocity: jax.Array  # [2]
    position: jax.Array  # [2]
    force: jax.Array  # [2] total contact force of the grains on the intruder


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Springs:
    """Tangential springs, stored in the slots of the current contact lists.

    A spring belongs to a pair of particles: when the lists are rebuilt the springs are moved to
    the new slots of the same pairs (`neighbors.carry_springs`).
    """

    grain: jax.Array  # [2, K] x and y of the spring of pair (pair_i[k], pair_j[k]), i's view
    intruder: jax.Array  # [C, 2] spring of pair (intruder_neighbors[k], intruder)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """The full dynamical state advanced by `integrate.step`."""

    particles: Particles
    bodies: Bodies
    intruder: Intruder
    springs: Springs
    step: jax.Array  # [] int, completed steps since t = 0


def replace(obj, **changes):
    """`dataclasses.replace` for the frozen pytrees."""
    return dataclasses.replace(obj, **changes)


def kinetic_energy(state: State, system: System) -> jax.Array:
    """Translational plus rotational kinetic energy of the free disks and the dumbbells."""
    n = system.n_disks
    v = state.particles.velocity[:n]
    w = state.particles.spin[:n]
    disk_mass = system.mass[:n]
    ke = 0.5 * jnp.sum(disk_mass * jnp.sum(v * v, axis=-1))
    ke += 0.5 * jnp.sum(system.disk_inertia * w * w)
    vb, wb = state.bodies.velocity, state.bodies.spin
    ke += 0.5 * jnp.sum(system.body_mass * jnp.sum(vb * vb, axis=-1))
    ke += 0.5 * jnp.sum(system.body_inertia * wb * wb)
    return ke
