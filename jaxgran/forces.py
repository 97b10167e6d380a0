"""Grain-grain and grain-wall contact forces over the neighbor list (the intruder's contacts are
in `intruder.py`).

The list is a half list (each pair once, `neighbors.ContactLists`): the kernel runs once per
pair and the equal and opposite force and the partner's torque are scattered to the second
particle. Measured against a full dense list (each pair in both rows, no scatter): about 2x
fewer kernel evaluations, since the dense rows were padded to the most crowded row, for one
scatter-add (see benchmarks/RESULTS.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .contact import ContactParams, PairResult, hertz_history
from .neighbors import ContactLists, minimum_image
from .state import System


def grain_pairs(position, velocity, spin, spring, lists: ContactLists, system: System,
                params: ContactParams, dt, update_spring: bool = True) -> PairResult:
    """Evaluate the contact law on every grain pair of the list.

    **Arguments:** `position`, `velocity` `[N, 2]`, `spin` `[N]` of all disks (walls included),
    `spring` `[2, K]` (x and y components), the `lists`, `system`, `params`, `dt`.

    **Returns:** a `PairResult` of shape `[K]` (forces and `torque_i` on i, `torque_j` on j).
    """
    i, j = lists.pair_i, lists.pair_j

    # One contiguous gather per column and side (structure of arrays): gathering packed
    # [N, 5] rows and slicing them strided was 1.5-2x slower on the CPU.
    def diff(a):
        return jnp.take(a, i, mode="clip") - jnp.take(a, j, mode="clip")

    del_x, del_y = minimum_image(diff(position[:, 0]), diff(position[:, 1]), system)
    return hertz_history(
        del_x, del_y, diff(velocity[:, 0]), diff(velocity[:, 1]),
        jnp.take(spin, i, mode="clip"), jnp.take(spin, j, mode="clip"),
        lists.radius_i, lists.radius_j, lists.m_eff,
        spring[0], spring[1],
        lists.candidate, params, dt, update_spring,
    )


def grain_forces(position, velocity, spin, spring, lists: ContactLists, system: System,
                 params: ContactParams, dt, update_spring: bool = True):
    """Total grain-grain and grain-wall contact force and torque on each mobile disk.

    **Returns:** `(force [n_mobile, 2], torque [n_mobile], spring [2, K])`.
    """
    pairs = grain_pairs(position, velocity, spin, spring, lists, system, params, dt,
                        update_spring)
    n_mobile = system.n_mobile
    i, j = lists.pair_i, lists.pair_j
    f = jnp.stack([pairs.force_x, pairs.force_y], axis=-1)
    # materialize the pair results once: without the barrier XLA fuses the whole kernel into
    # each scatter's operand and computes the forces twice
    f, torque_i, torque_j = jax.lax.optimization_barrier((f, pairs.torque_i, pairs.torque_j))
    # Newton's third law: +f on i, -f on j. Rows >= n_mobile (walls, padding) are dropped.
    # `pair_i` is sorted (neighbors._finish): a sorted scatter-add is 2x faster on the CPU
    force = (jnp.zeros((n_mobile, 2), f.dtype).at[i].add(f, mode="drop", indices_are_sorted=True)
             .at[j].subtract(f, mode="drop"))
    torque = (jnp.zeros((n_mobile,), f.dtype)
              .at[i].add(torque_i, mode="drop", indices_are_sorted=True)
              .at[j].add(torque_j, mode="drop"))
    spring = jnp.stack([pairs.spring_x, pairs.spring_y], axis=0)
    return force, torque, spring
