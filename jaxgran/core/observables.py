"""Whole-system diagnostics: energies, momentum and the largest overlap (checks of the
integrator and contact law, and the overlap guards).

The drag and contact number of the intruder are in `intruder.py`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .contact import hertz_energy
from .neighbors import ContactLists, minimum_image
from .state import State, System, kinetic_energy


def elastic_energy(state: State, system: System, lists: ContactLists, kn):
    """Hertz elastic energy of all grain, wall and intruder contacts (each pair once)."""
    pos = state.particles.position
    i, j = lists.pair_i, lists.pair_j
    pi = jnp.take(pos, i, axis=0, mode="clip")
    pj = jnp.take(pos, j, axis=0, mode="clip")
    dx, dy = minimum_image(pi[:, 0] - pj[:, 0], pi[:, 1] - pj[:, 1], system)
    r_i, r_j = lists.radius_i, lists.radius_j
    overlap = jnp.where(lists.candidate, r_i + r_j - jnp.sqrt(dx * dx + dy * dy), 0.0)
    grains = jnp.sum(hertz_energy(overlap, r_i * r_j / (r_i + r_j), kn))
    if not system.has_intruder:
        return grains
    idx = lists.intruder_neighbors
    p = jnp.take(pos, idx, axis=0, mode="clip")
    dx, dy = minimum_image(p[:, 0] - state.intruder.position[0],
                           p[:, 1] - state.intruder.position[1], system)
    r_g = jnp.take(system.radius, idx, mode="clip")
    r_big = system.intruder_radius
    overlap = jnp.where(lists.intruder_candidate,
                        r_g + r_big - jnp.sqrt(dx * dx + dy * dy), 0.0)
    return grains + jnp.sum(hertz_energy(overlap, r_g * r_big / (r_g + r_big), kn))


def total_energy(state: State, system: System, lists: ContactLists, kn):
    """Kinetic plus elastic energy (J)."""
    return kinetic_energy(state, system) + elastic_energy(state, system, lists, kn)


def momentum(state: State, system: System):
    """Total linear momentum `[2]` of the free disks and the dumbbells."""
    n = system.n_disks
    p = jnp.sum(system.mass[:n, None] * state.particles.velocity[:n], axis=0)
    return p + jnp.sum(system.body_mass[:, None] * state.bodies.velocity, axis=0)


def largest_overlap(state: State, system: System, lists: ContactLists) -> jax.Array:
    """The largest overlap over the smaller radius of any listed pair, grain-grain,
    grain-wall or grain-intruder (0 when nothing overlaps). Jittable, `[]`."""
    p = state.particles.position
    n = p.shape[0]
    pi, pj = jnp.minimum(lists.pair_i, n - 1), jnp.minimum(lists.pair_j, n - 1)
    dx, dy = minimum_image(p[pi, 0] - p[pj, 0], p[pi, 1] - p[pj, 1], system)
    xi = lists.radius_i + lists.radius_j - jnp.sqrt(dx * dx + dy * dy)
    rel = jnp.where(lists.candidate, xi / jnp.minimum(lists.radius_i, lists.radius_j), 0.0)
    worst = jnp.max(rel, initial=0.0)
    if system.has_intruder:
        k = jnp.minimum(lists.intruder_neighbors, system.n_mobile - 1)
        dx, dy = minimum_image(p[k, 0] - state.intruder.position[0],
                               p[k, 1] - state.intruder.position[1], system)
        r = system.radius[k]
        xi = r + system.intruder_radius - jnp.sqrt(dx * dx + dy * dy)
        worst = jnp.maximum(worst, jnp.max(jnp.where(lists.intruder_candidate, xi / r, 0.0),
                                           initial=0.0))
    return worst
