"""Per-particle contact stress of every disk, lobe, wall disk and of the intruder
(docs/observables.md, per-particle stress).

Definitions (2D, SI). For a contact between particles `i` and `j` let `r_ij = x_i - x_j` (the
minimum image in the periodic x direction) and `F_ij` the contact force on `i` from `j`
(normal plus tangential, exactly the force the engine applies). Then, for each particle,

    S_i     = -(1/2) sum_j r_ij (x) F_ij          [2, 2], S[a, b] = -(1/2) sum_j r_a F_b
    T_i     = S_i / A_i ,    A_i = pi r_i^2       "per-particle stress tensor"
    sigma_i = -tr(T_i) / 2 = (1 / (4 A_i)) sum_j r_ij . F_ij     (positive in compression)

`S_i` is, number for number, LAMMPS's `compute stress/atom NULL pair` (LAMMPS 22 Jul 2025,
`tests/test_stress.py`: ~450 atoms, disks, spinning dumbbells, walls and a moving intruder, at
step 0 and after 50 steps: largest difference 1.5e-13 of the largest component). LAMMPS
tallies `v = r_ij (x) F_ij` for each pair (`Pair::ev_tally_xyz`, called by
`pair gran/hertz/history` with `delx = x_i - x_j` and the total pair force on `i`), gives
half of it to each partner (`vatom[i] += v/2`,
`vatom[j] += v/2`), and `compute stress/atom` reports `-vatom` times `nktv2p` (1 in `units
si`). Its components are `c_stress[1..6] = xx, yy, zz, xy, xz, yz` with `xy = -(1/2) sum r_x F_y`
= `S[0, 1]`; in 2D `zz = xz = yz = 0`. LAMMPS's values are *stress times volume* and in 2D
(`dimension 2`, `atom_style sphere`) nothing is divided by any area or volume: they are the
plain `S_i` above, in N m (measured: equal to our `S_i` to round-off, not to `S_i / A_i` nor
to anything with a thickness). The sum over all atoms relates to LAMMPS's `compute pressure
NULL pair` in 2D by `P = -sum_i tr(S_i) / (2 A_box)`, `A_box = Lx Ly` of the LAMMPS box
(also checked). `S[1, 0] = -(1/2) sum r_y F_x`, which LAMMPS does not report, is kept: with
tangential forces the tensor is not symmetric (its antisymmetric part is set by the contact
torques).

Contributions included: the contact (pair) forces only, which is the definition of
docs/observables.md; compare with LAMMPS's `compute stress/atom NULL pair`, not with its
default. Not included: the kinetic term `-m v (x) v` (`compute stress/atom`'s `ke` keyword, on
by default) and the constraint virial of `fix rigid/small` (its `fix`/`virial` keywords, on by
default): for each lobe rigid/small tallies `(1/2) x_unwrapped (x) f_constraint`
(`FixRigidSmall::set_xv`, the force that keeps the body rigid times the lobe's *absolute*
unwrapped position), which only makes sense summed over a body and over the box (the global
pressure), not per lobe; the test checks that `NULL virial` differs from `NULL pair` on lobes
only. Wall disks get their share of each grain-wall pair, as in LAMMPS (they are atoms there,
`fix freeze` leaves the virial alone); the intruder gets its share of each intruder-grain pair
and its own area `pi R^2`.

Which forces? `S_i` of a sampled state is that of the **last force evaluation of its step**,
as LAMMPS's stress/atom at that timestep: positions `x(n)`, the half-step velocities
`v(n - 1/2)` (the forces of velocity Verlet are evaluated after the first half kick) and the
tangential springs as advanced in that evaluation. The state after a step holds `x(n)`, the
full-step velocities `v(n)` and the advanced springs; this module recovers `v(n - 1/2)` by
undoing the second half kick with the stored forces (`v - dt/2 F/m` for disks, the same for
bodies, lobes from their body; the stored forces include any `viscous` term, as the kick
did) and re-evaluates the contact law with `update_spring=False`
(history read, not advanced). When the force was capped by friction the stored spring is the
rescaled one, and re-evaluating with it gives the capped force again, so the forces are those
of the step to round-off. At step 0 (after `simulate`'s setup evaluation, which is LAMMPS's
`setup`) the velocities are used as stored. `half_step` overrides the choice. (The choice
matters: evaluating at the stored full-step velocities instead differs from LAMMPS by ~3e-3
of the largest component in the test, through the damping terms.)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..core.contact import ContactParams
from .sampled_contacts import Contacts, force_velocities, sampled_contacts
from ..core.neighbors import ContactLists
from ..core.state import State, System

__all__ = [
    "force_velocities",
    "per_particle_stress",
    "per_particle_stress_jit",
    "per_particle_virial",
    "per_particle_virial_jit",
    "pressure_like",
    "stress_from_virial",
    "virial_from_contacts",
]


def _outer(branch, force):
    """`[..., 2, 2]` with `[a, b] = branch_a force_b`.

    Built with `stack`, not as `branch[..., :, None] * force[..., None, :]`: that broadcast
    form, fused with the contact law and the scatter-adds in one jit, gave wrong rows on the
    CPU (jax/jaxlib 0.10.1: 16 of 444 particles off by up to 5 N m in
    `tests/test_stress.py`, while each piece jitted alone was right)."""
    (dx, dy), (fx, fy) = (branch[..., 0], branch[..., 1]), (force[..., 0], force[..., 1])
    return jnp.stack([jnp.stack([dx * fx, dx * fy], -1), jnp.stack([dy * fx, dy * fy], -1)], -2)


def per_particle_virial(state: State, system: System, lists: ContactLists,
                        params: ContactParams, dt, half_step: bool | None = None) -> dict:
    """LAMMPS's per-atom stress `S_i = -(1/2) sum_j r_ij (x) F_ij` (stress x area, N m).

    Equal to LAMMPS's `compute stress/atom NULL pair` at the same step: `S[..., 0, 0]`,
    `S[..., 1, 1]`, `S[..., 0, 1]` are its `c_stress[1]`, `c_stress[2]`, `c_stress[4]` (see the
    module docstring for the conventions and the choice of forces). Jittable (`half_step`
    static).

    **Arguments:**
    - `state`: the state (after a step, or after `simulate`'s setup evaluation at step 0).
    - `system`, `lists` (valid for the state, springs in their slots), `params`, `dt`.
    - `half_step`: see `force_velocities`.

    **Returns:** dict with `grain` `[N, 2, 2]` (disks, lobes, walls in the particle layout)
    and `intruder` `[2, 2]` (zeros without an intruder).
    """
    return virial_from_contacts(sampled_contacts(state, system, lists, params, dt, half_step),
                                system)


def virial_from_contacts(c: Contacts, system: System) -> dict:
    """`per_particle_virial` from the contacts of a sampled state (`contacts.sampled_contacts`).

    **Returns:** dict with `grain` `[N, 2, 2]` and `intruder` `[2, 2]`.
    """
    dtype = c.force.dtype
    # non-touching slots have zero force, so their outer product is zero
    half = -0.5 * _outer(c.branch, c.force)  # [K, 2, 2]
    grain = (jnp.zeros((system.n_particles, 2, 2), dtype)
             .at[c.pair_i].add(half, mode="drop").at[c.pair_j].add(half, mode="drop"))
    intruder = jnp.zeros((2, 2), dtype)
    if system.has_intruder:
        # r (x) F is the same seen from either partner: (-r) (x) (-F)
        ihalf = -0.5 * _outer(c.intruder_branch, c.intruder_force)  # [C, 2, 2]
        grain = grain.at[c.intruder_neighbors].add(ihalf, mode="drop")
        intruder = jnp.sum(ihalf, axis=0)
    return dict(grain=grain, intruder=intruder)


def stress_from_virial(virial: dict, system: System) -> dict:
    """Divide `virial_from_contacts`'s tensors by each particle's area (the intruder's by
    `pi R^2`): `per_particle_stress`'s tensors."""
    area = jnp.pi * system.radius**2
    r_big = system.intruder_radius
    area_big = jnp.pi * r_big * r_big
    return dict(grain=virial["grain"] / area[:, None, None],
                intruder=virial["intruder"] / jnp.where(area_big > 0, area_big, 1.0))


def per_particle_stress(state: State, system: System, lists: ContactLists,
                        params: ContactParams, dt, half_step: bool | None = None) -> dict:
    """Per-particle contact stress tensors `T_i = S_i / (pi r_i^2)` (N/m in 2D).

    LAMMPS's sign convention (negative in compression; `T[..., a, b] = -(1/(2 A_i)) sum_j
    r_a F_b`), divided by each particle's own area: disks, lobes and wall disks by theirs, the
    intruder by `pi R^2`. The scalar stress of docs/observables.md is `pressure_like(T)`. Jittable.

    **Arguments:** as `per_particle_virial`.

    **Returns:** dict with `grain` `[N, 2, 2]` and `intruder` `[2, 2]`.
    """
    return stress_from_virial(per_particle_virial(state, system, lists, params, dt, half_step),
                              system)


def pressure_like(sigma_tensor):
    """The scalar stress `sigma = -tr(T) / 2` of docs/observables.md, positive in compression.

    **Arguments:** `sigma_tensor` `[..., 2, 2]` (e.g. `per_particle_stress(...)["grain"]`).

    **Returns:** `[...]`, `(1/(4 A_i)) sum_j r_ij . F_ij`.
    """
    return -0.5 * (sigma_tensor[..., 0, 0] + sigma_tensor[..., 1, 1])


#: `per_particle_virial` and `per_particle_stress` compiled (once per system shape and
#: `half_step`), for calls outside of a jitted function
per_particle_virial_jit = jax.jit(per_particle_virial, static_argnames=("half_step",))
per_particle_stress_jit = jax.jit(per_particle_stress, static_argnames=("half_step",))
