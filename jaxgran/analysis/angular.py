"""Angular distributions of the contacts around the intruder (docs/observables.md, angular
distributions; the paper's Fig. 6).

The angle `theta` of a contact is that of the grain's centre seen from the intruder's centre,
measured from the direction of motion: 0 deg straight ahead, +-180 deg behind, positive on the
side that the direction of motion turned by +90 deg points to ("above" for motion along +x).
Bins are `[-180 + k w, -180 + (k + 1) w)` for `k = 0 .. 360/w - 1`; +180 deg itself falls in
the last bin.

Per sample, for each bin:

- `N_ctheta`: the number of touching contacts (a dumbbell touching with both lobes counts
  twice: these are contacts, not bodies; `N_c` of `summary.json` counts bodies),
- `P_theta`: the sum of the normal forces of those contacts divided by the bin's arc length on
  the intruder's surface, `R * w` (N/m): normal force per unit arc length.

Both are time-averaged by the caller (`analysis.py`) over the samples after the transient.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

__all__ = ["angle_bins", "angular_distribution", "contact_angles"]


def angle_bins(bin_width_deg: float):
    """Edges `[B + 1]` and centres `[B]` of the angular bins (deg), `B = 360 / bin_width_deg`.

    **Raises:** `ValueError` when `bin_width_deg` does not divide 360.
    """
    count = round(360.0 / bin_width_deg)
    if not math.isclose(count * bin_width_deg, 360.0, rel_tol=0, abs_tol=1e-9):
        raise ValueError(f"an angular bin width of {bin_width_deg} deg does not divide 360")
    edges = [-180.0 + k * bin_width_deg for k in range(count + 1)]
    centres = [0.5 * (a + b) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    return edges, centres


def contact_angles(branch, direction):
    """Angles (deg, in `[-180, 180]`) of contacts from the direction of motion.

    **Arguments:**
    - `branch` `[C, 2]`: grain centre minus intruder centre (minimum image).
    - `direction` `[2]`: the intruder's direction of motion (need not be normalized).

    **Returns:** `[C]`.
    """
    # theta = atan2(d x r, d . r): the signed angle from d to r, positive counter-clockwise
    along = direction[0] * branch[:, 0] + direction[1] * branch[:, 1]
    across = direction[0] * branch[:, 1] - direction[1] * branch[:, 0]
    return jnp.degrees(jnp.arctan2(across, along))


def angular_distribution(branch, normal_force, touching, direction, intruder_radius,
                         bin_width_deg: float) -> dict:
    """`N_ctheta` and `P_theta` of one sample. Jittable (`bin_width_deg` static).

    **Arguments:**
    - `branch` `[C, 2]`, `direction` `[2]`: as `contact_angles`.
    - `normal_force` `[C]`: normal force of each contact (N, > 0 repulsive).
    - `touching` `[C]` bool: which slots are contacts.
    - `intruder_radius`: R (m).
    - `bin_width_deg`: the bin width (deg), dividing 360.

    **Returns:** dict with `count` `[B]` (contacts per bin) and `force_per_arc` `[B]` (N/m).
    """
    edges, _ = angle_bins(bin_width_deg)
    n_bins = len(edges) - 1
    theta = contact_angles(branch, direction)
    # +180 deg belongs to the last bin, not to a bin past the end
    index = jnp.clip(jnp.floor((theta + 180.0) / bin_width_deg).astype(jnp.int32), 0, n_bins - 1)
    index = jnp.where(touching, index, n_bins)  # out of range: dropped, not a contact
    count = jnp.zeros(n_bins, jnp.int32).at[index].add(1, mode="drop")
    force = jnp.zeros(n_bins, branch.dtype).at[index].add(normal_force, mode="drop")
    arc = intruder_radius * math.radians(bin_width_deg)
    return dict(count=count, force_per_arc=force / arc)
