"""The stress ahead of the intruder and its decline slope `sigma_s` (docs/observables.md, stress
profile; the paper's Figs. 2b and 4).

Which grains. The disks and lobes (not walls) whose centres lie in the strip ahead of the
intruder: `|lateral offset| <= D/2` from the line of motion through the intruder's centre, and
ahead of its centre (`along > 0`). Each is binned by its distance from the intruder's surface,
`|x_i - x_I| - R` (the radial gap between the surface and the grain's centre: a grain touching
the front has a distance of about its radius). Bins are `[k b, (k + 1) b)` for
`k = 0 .. n - 1`; grains beyond the last bin are not binned (they are still in the system's
mean).

Which stress. The per-particle scalar of docs/observables.md,
`sigma_i = (1/(4 A_i)) sum_j r_ij . F_ij` (`stress.pressure_like` of
`stress.per_particle_stress`), each lobe with its own area.

Time average. Per sample the sums `sum sigma_i` and counts of each bin are kept; the profile is
`sum over samples of the sums / sum of the counts` (every grain-sample weighs the same), and the
system's mean is the time average of the per-sample mean over all disks and lobes.

The slope. `sigma_s` is the magnitude of the least-squares slope of the profile against the bin
centres, from the first bin (at the surface) out to the first bin whose stress is at or below
the system's mean, that bin included. Empty bins are left out of the fit. When the profile
never reaches the mean within the bins, all bins are used and `reached_mean` is False (make
`analysis.profile_length` longer).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

__all__ = ["decline_slope", "profile_centres", "strip_profile"]


def profile_centres(bin_width: float, n_bins: int) -> np.ndarray:
    """Bin centres `[n_bins]` (m from the intruder's surface)."""
    return (np.arange(n_bins) + 0.5) * bin_width


def strip_profile(relative, sigma, grain, direction, intruder_radius, half_width,
                  bin_width: float, n_bins: int) -> dict:
    """One sample's binned stress ahead of the intruder. Jittable (`n_bins` static).

    **Arguments:**
    - `relative` `[N, 2]`: particle centre minus intruder centre (minimum image).
    - `sigma` `[N]`: per-particle scalar stress (positive in compression).
    - `grain` `[N]` bool: disks and lobes (walls and padding False).
    - `direction` `[2]`: the direction of motion; `intruder_radius`, `half_width` (`D/2`).
    - `bin_width` (m), `n_bins`.

    **Returns:** dict with `sum` `[n_bins]`, `count` `[n_bins]` and `mean` (the mean `sigma`
    over all grains of the sample).
    """
    unit = direction / jnp.sqrt(jnp.sum(direction * direction))
    along = relative[:, 0] * unit[0] + relative[:, 1] * unit[1]
    lateral = relative[:, 1] * unit[0] - relative[:, 0] * unit[1]
    distance = jnp.sqrt(jnp.sum(relative * relative, axis=1)) - intruder_radius
    in_strip = grain & (along > 0) & (jnp.abs(lateral) <= half_width) & (distance >= 0)
    index = jnp.floor(distance / bin_width).astype(jnp.int32)
    index = jnp.where(in_strip & (index < n_bins), index, n_bins)  # n_bins: dropped
    total = jnp.zeros(n_bins, sigma.dtype).at[index].add(sigma, mode="drop")
    count = jnp.zeros(n_bins, jnp.int32).at[index].add(1, mode="drop")
    mean = jnp.sum(jnp.where(grain, sigma, 0.0)) / jnp.maximum(jnp.sum(grain), 1)
    return dict(sum=total, count=count, mean=mean)


def decline_slope(centres, profile, system_mean) -> dict:
    """`sigma_s` of a time-averaged profile (host side, numpy).

    **Arguments:** `centres` `[B]` (m), `profile` `[B]` (NaN for empty bins), `system_mean`.

    **Returns:** dict with `sigma_s` (|slope|, N/m per m), `slope` (signed), `intercept`,
    `fit_bins` (how many bins the fit used), `fit_end` (the centre of the last fitted bin, m)
    and `reached_mean`. `sigma_s` is NaN with fewer than two filled bins.
    """
    centres = np.asarray(centres, float)
    profile = np.asarray(profile, float)
    filled = np.isfinite(profile)
    below = np.flatnonzero(filled & (profile <= system_mean))
    reached = len(below) > 0
    end = below[0] + 1 if reached else len(profile)
    use = filled[:end]
    x, y = centres[:end][use], profile[:end][use]
    result = dict(fit_bins=int(len(x)), reached_mean=bool(reached),
                  fit_end=float(x[-1]) if len(x) else float("nan"))
    if len(x) < 2:
        return dict(result, sigma_s=float("nan"), slope=float("nan"), intercept=float("nan"))
    slope, intercept = np.polyfit(x, y, 1)
    return dict(result, sigma_s=float(abs(slope)), slope=float(slope),
                intercept=float(intercept))
