"""Glasser–Goldhirsch coarse-grained fields on a grid around the intruder (docs/observables.md,
coarse-grained fields; the paper's Eq. 4–8), vectorized in JAX.

Kernel. A Gaussian of width `w`, cut at `c w` (`cutoff`, default 3) and renormalized so that
the cut kernel still integrates to one over the plane:

    W_c(r) = exp(-r^2 / w^2) / (pi w^2 (1 - exp(-c^2)))    for r <= c w,   0 beyond.

Without the renormalization a uniform medium would read `1 - exp(-c^2)` of its area fraction
(0.99988 at `c = 3`) and the stress would lose the same fraction of its virial.

Fields at a grid point `p`, for particles of area `A_i = pi r_i^2` at `x_i` with velocity `v_i`,
and contacts `k` between `i` and `j` with branch `r_k = x_i - x_j` and force `F_k` on `i`:

    area fraction     phi(p)      = sum_i A_i W_c(p - x_i)
    momentum-like     j(p)        = sum_i A_i v_i W_c(p - x_i)                 [2]
    contact stress    sigma_ab(p) = -sum_k r_ka F_kb int_0^1 W_c(p - x_i + s r_k) ds

The velocity field is `j / phi`; both are returned so that time averages can be taken as the
ratio of averages, `<j> / <phi>`. The stress is negative in compression (a repulsive contact
has `F` parallel to `r`), so `pressure = -tr(sigma) / 2` is positive in compression, and over
the whole plane `int sigma d^2p = -sum_k r_k (x) F_k` exactly (the virial). The line integral
along the branch is done analytically (`segment_kernel`).

Periodicity: x is periodic with length `lx` (`None`: not periodic), y is not. A particle
contributes through every periodic image that reaches the grid, so the fields are those of
the periodic medium even when the grid is wider than the box (for `c w < lx / 2` this is the
minimum image of `p - x_i`).

Grid and cost. The grid is a square of points `p = origin + (ix h, iy h)`, `ix, iy` in
`-n..n`, `n = ceil(radius / h)`, with a mask `inside` for `|p - origin| <= radius` (the paper's
fields cover a disk of radius 0.15 m around the intruder). No `[points x particles]` matrix is
formed: each particle (each contact) is evaluated on a static stencil of grid points around
its nearest grid point that covers its whole support, and scatter-added into the grid;
stencil points outside the grid are dropped (they are outside the field's region, nothing is
lost inside it). The stencil size depends only on `w`, `c`, `h` (and `max_branch` for
contacts), so each function compiles once for given static arguments. Memory and work are
`O(N (2 s + 1)^2)`, `s ~ c w / h`, for all `N` particles (contacts), also those far from the
grid, whose stencils are then dropped whole: where that matters, pass only those near the
intruder (as `analysis.frame_fields` does; measured costs in benchmarks/RESULTS.md, "The
paper's analyses").
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import erfc

from ..process.precision import require_x64

__all__ = [
    "Grid",
    "PointGrid",
    "density_fields",
    "density_fields_jit",
    "grid",
    "kernel",
    "pressure",
    "segment_kernel",
    "shear",
    "stress_field",
    "stress_field_jit",
]

# Sub-segments shorter than this (in kernel widths) inside the cut use a Taylor rule instead of
# the erf formula: the erfc difference loses ~eps / (chord max(1, 2 x)) of its digits (x <= c
# the position along the chord in widths; up to ~5e-14 just above this chord), the Taylor
# rule (to the 4th derivative) errs by chord^6 |H_6(x)| / 322560 (4e-16 at the centre, 4e-14
# at x = 3, just below it). It also covers `a == b`.
_SHORT_CHORD = 1e-2
# Segments shorter than this (in kernel widths) are points: no division by their length.
_DEGENERATE = 1e-12


@dataclasses.dataclass(frozen=True)
class PointGrid:
    """Square grid of points in the intruder's frame: offsets `(ix h, iy h)`, `ix, iy` in
    `-half_count..half_count` (named apart from the homogeneity check's cells,
    `homogeneity.ChannelCells`; `Grid` is its earlier name, kept). Hashable (floats and ints
    only), so it can be a static argument of `jax.jit`; the arrays are built by properties.

    Array layout: `[m, n]` = `[y, x]`, i.e. `field[iy, ix]` is the point at
    `origin + (offsets_x[ix], offsets_y[iy])`.
    """

    radius: float
    spacing: float
    half_count: int

    @property
    def offsets_x(self) -> np.ndarray:
        """`[n]` x offsets from the origin."""
        return (np.arange(2 * self.half_count + 1) - self.half_count) * self.spacing

    @property
    def offsets_y(self) -> np.ndarray:
        """`[m]` y offsets from the origin."""
        return (np.arange(2 * self.half_count + 1) - self.half_count) * self.spacing

    @property
    def shape(self) -> tuple[int, int]:
        """`(m, n)`: number of rows (y) and columns (x)."""
        return (len(self.offsets_y), len(self.offsets_x))

    @property
    def inside(self) -> np.ndarray:
        """`[m, n]` bool: the point is within `radius` of the origin (the field's disk)."""
        ox, oy = np.meshgrid(self.offsets_x, self.offsets_y, indexing="xy")
        # a relative slack of 1e-12 keeps the points on the circle (`15 * 0.01 > 0.15`)
        return ox**2 + oy**2 <= self.radius**2 * (1.0 + 1e-12)

    def points(self, origin) -> jax.Array:
        """**Arguments:** `origin` `[2]`. **Returns:** `[m, n, 2]` positions of the points (x
        not wrapped into the box)."""
        ox, oy = np.meshgrid(self.offsets_x, self.offsets_y, indexing="xy")
        return jnp.asarray(origin)[..., None, None, :] + jnp.stack([ox, oy], axis=-1)


#: the earlier name of `PointGrid`
Grid = PointGrid


def grid(radius: float, spacing: float) -> PointGrid:
    """The grid of points within a square of half-width `ceil(radius / spacing) spacing`.

    **Arguments:**
    - `radius`: radius of the field's disk (`PointGrid.inside`), e.g. 0.15 m.
    - `spacing`: grid spacing `h`.

    **Returns:** a `PointGrid` of `(2 n + 1)^2` points, `n = ceil(radius / spacing)`.
    """
    if not (radius > 0 and spacing > 0):
        raise ValueError(f"radius and spacing must be positive, got {radius}, {spacing}")
    # the slack keeps 0.15 / 0.01 = 15.000000000000002 from adding a ring of points
    half_count = int(math.ceil(radius / spacing * (1.0 - 1e-12)))
    return PointGrid(radius=float(radius), spacing=float(spacing), half_count=half_count)


def _normalization(width, cutoff):
    # pi w^2 (1 - e^{-c^2}): the integral over the plane of the cut Gaussian
    return jnp.pi * width**2 * -math.expm1(-(cutoff**2))


def kernel(r_sq, width, cutoff=3.0):
    """The cut, renormalized Gaussian `W_c` at squared distance `r_sq`.

    **Arguments:**
    - `r_sq`: `[...]` squared distances.
    - `width`: kernel width `w`.
    - `cutoff`: the kernel is zero beyond `cutoff * width`.

    **Returns:** `[...]`, `exp(-r_sq / w^2) / (pi w^2 (1 - exp(-c^2)))` within the cut, else 0.
    """
    r_sq = jnp.asarray(r_sq)
    within = r_sq <= (cutoff * width) ** 2
    # W_c(r) = exp(-r^2/w^2) / (pi w^2 (1 - e^{-c^2})) for r <= c w
    return jnp.where(within, jnp.exp(-r_sq / width**2), 0.0) / _normalization(width, cutoff)


def _erf_difference(u0, u1):
    """`erf(u1) - erf(u0)` for `u0 <= u1`, from two `erfc`: in a tail `erf` is close to +-1
    and the difference of `erf`s would cancel, that of `erfc`s does not."""
    # erf is odd: mirror the interval so that v0 + v1 >= 0, i.e. v1 >= |v0|
    mirror = u0 + u1 < 0
    v0 = jnp.where(mirror, -u1, u0)
    v1 = jnp.where(mirror, -u0, u1)
    near, far = erfc(jnp.abs(v0)), erfc(v1)
    # v0 >= 0: erfc(v0) - erfc(v1);  v0 < 0 < v1: erf(v1) + erf(-v0) = 2 - erfc(v1) - erfc(-v0)
    return jnp.where(v0 >= 0, near - far, 2.0 - far - near)


def segment_kernel(a, b, width, cutoff=3.0):
    """`int_0^1 W_c(a + s (b - a)) ds`, the kernel averaged over the segment from `a` to `b`,
    computed analytically.

    With `d = b - a`, `|a + s d|^2 = d_perp^2 + |d|^2 (s - s*)^2` (`s*` the closest approach,
    `d_perp` the distance of the line from the origin). The cut keeps the sub-interval
    `[s0, s1]` of `[0, 1]` where `|a + s d| <= c w` (empty if the line misses the disk), and

        int_s0^s1 exp(-|a + s d|^2 / w^2) ds = exp(-d_perp^2 / w^2) (w sqrt(pi) / (2 |d|))
                                            [erf(|d| (s1 - s*) / w) - erf(|d| (s0 - s*) / w)].

    Sub-intervals shorter than 1e-2 w (among them `a == b`, where the result is `W_c(a)`) use
    instead the Taylor rule at their midpoint, to the 4th derivative, where the erf difference
    would cancel; it has no `1 / |d|`, and values and gradients are finite for any input
    (double `where`). The erf difference is taken as an `erfc` difference, which does not
    cancel in the tails (an `erf` difference would lose digits as `exp(u^2)`); with the cut
    at `c <= 6` (`erfc(6) ~ 2e-17`) nothing underflows. Accuracy (against 40-digit
    quadrature): a few 1e-16 relative for chords of order `w`; at worst ~5e-14 of the local
    value for chords just above 1e-2 w in the tail (`erfc`'s own ~2e-15 relative error over a
    difference that is a small part of it), i.e. ~1e-17 of the kernel's peak.

    **Arguments:**
    - `a`, `b`: `[..., 2]` ends of the segment relative to the kernel's centre (for the stress,
      `a = p - x_i`, `b = p - x_j`). Broadcast against each other.
    - `width`, `cutoff`: as `kernel`.

    **Returns:** `[...]`.
    """
    a, b = jnp.broadcast_arrays(jnp.asarray(a), jnp.asarray(b))
    d = b - a
    cut_sq = (cutoff * width) ** 2
    length_sq = jnp.sum(d * d, axis=-1)
    degenerate = length_sq <= (_DEGENERATE * width) ** 2
    safe_length_sq = jnp.where(degenerate, width**2, length_sq)
    safe_length = jnp.sqrt(safe_length_sq)

    # |a + s d|^2 = perp_sq + |d|^2 (s - s_star)^2; the cross product gives perp_sq without
    # the cancellation of |a|^2 - (a.d)^2 / |d|^2
    s_star = -jnp.sum(a * d, axis=-1) / safe_length_sq
    cross = a[..., 0] * d[..., 1] - a[..., 1] * d[..., 0]
    perp_sq = cross**2 / safe_length_sq
    # roots of |a + s d|^2 = (c w)^2: s_star -+ half; no sqrt of a negative (or of 0: its
    # gradient) when the line misses the disk
    hits = perp_sq < cut_sq
    half = jnp.sqrt(jnp.where(hits, cut_sq - perp_sq, 1.0)) / safe_length
    s0 = jnp.where(hits, jnp.clip(s_star - half, 0.0, 1.0), 0.0)
    s1 = jnp.where(hits, jnp.clip(s_star + half, 0.0, 1.0), 0.0)
    # a point: the whole "segment" counts if it is within the cut
    point_within = jnp.sum((a + 0.5 * d) ** 2, axis=-1) <= cut_sq
    s0 = jnp.where(degenerate, 0.0, s0)
    s1 = jnp.where(degenerate, jnp.where(point_within, 1.0, 0.0), s1)
    span = s1 - s0

    # erf formula: exp(-d_perp^2/w^2) (w sqrt(pi) / (2|d|)) [erf(u1) - erf(u0)]
    u0 = safe_length * (s0 - s_star) / width
    u1 = safe_length * (s1 - s_star) / width
    exact = (jnp.exp(-perp_sq / width**2) * (width * math.sqrt(math.pi) / (2.0 * safe_length))
             * _erf_difference(u0, u1))

    # Taylor rule at the midpoint q_m of [s0, s1], f(s) = exp(-|a + s d|^2 / w^2):
    # int f = span f + span^3 f2 / 24 + span^5 f4 / 1920 at q_m, with (Hermite polynomials)
    # f2 / f = 4 beta^2 - 2 gamma, f4 / f = 16 beta^4 - 48 beta^2 gamma + 12 gamma^2,
    # beta = q_m.d / w^2, gamma = |d|^2 / w^2 (f2, f4: 2nd and 4th derivatives in s)
    mid = a + (0.5 * (s0 + s1))[..., None] * d
    at_mid = jnp.exp(-jnp.sum(mid * mid, axis=-1) / width**2)
    beta_sq = (jnp.sum(mid * d, axis=-1) / width**2) ** 2
    gamma = length_sq / width**2
    second = 4.0 * beta_sq - 2.0 * gamma
    fourth = 16.0 * beta_sq**2 - 48.0 * beta_sq * gamma + 12.0 * gamma**2
    taylor = span * at_mid * (1.0 + span**2 * second / 24.0 + span**4 * fourth / 1920.0)

    chord = jnp.where(degenerate, 0.0, safe_length * span / width)
    value = jnp.where(chord < _SHORT_CHORD, taylor, exact)
    return value / _normalization(width, cutoff)


def _wrap_x(displacement, lx):
    """Minimum image of `displacement` `[..., 2]` in the periodic x direction."""
    if lx is None:
        return displacement
    dx = displacement[..., 0] - lx * jnp.round(displacement[..., 0] / lx)
    return displacement.at[..., 0].set(dx)


def _image_shifts(lx, reach):
    """x shifts of the periodic images that can reach the grid: an object whose minimum-image
    offset from the origin is `|dx| <= lx / 2` and whose support reaches `reach` beyond the
    grid's centre (grid half-width plus kernel reach) matters in image `k` only if
    `|k| lx <= reach + lx / 2`."""
    if lx is None:
        return (0.0,)
    count = int(math.floor(reach / lx + 0.5))
    return tuple(k * lx for k in range(-count, count + 1))


def _with_images(centre, shifts):
    """`[P, 2]` -> `[len(shifts) P, 2]`: the centres shifted along x by each image shift."""
    shift = jnp.asarray(shifts, dtype=centre.dtype)
    moved = centre[None, :, :] + jnp.stack([shift, jnp.zeros_like(shift)], -1)[:, None, :]
    return moved.reshape(-1, 2)


def _stencil(grid: PointGrid, centre, half_width: int):
    """The `(2 half_width + 1)^2` grid points around each centre's nearest grid point.

    **Arguments:** `centre` `[P, 2]` offsets from the origin; `half_width` static.

    **Returns:** `flat` `[P, S]` indices into the flattened grid (`m n` for points outside it,
    which a scatter with `mode="drop"` drops), and `offset` `[P, S, 2]` the points' offsets
    from the origin.
    """
    m, n = grid.shape
    steps = np.arange(-half_width, half_width + 1)
    step_y, step_x = np.meshgrid(steps, steps, indexing="ij")
    steps_xy = np.stack([step_x.ravel(), step_y.ravel()], axis=-1)  # [S, 2]
    # far centres are clipped to where their stencil is still entirely off the grid, so the
    # integer indices cannot overflow
    limit = grid.half_count + half_width + 1
    nearest = jnp.clip(jnp.round(centre / grid.spacing), -limit, limit).astype(jnp.int32)
    index = nearest[:, None, :] + steps_xy[None, :, :]  # [P, S, 2], from the grid's centre
    # the same float as PointGrid.offsets_*: integer times spacing
    offset = index.astype(centre.dtype) * grid.spacing
    column = index[..., 0] + grid.half_count
    row = index[..., 1] + grid.half_count
    on_grid = (column >= 0) & (column < n) & (row >= 0) & (row < m)
    # explicit out-of-range index: a negative one would wrap around, not be dropped
    flat = jnp.where(on_grid, row * n + column, m * n)
    return flat, offset


def _scatter(grid: PointGrid, flat, values):
    """Sum `values` `[P, S, C]` into the grid at `flat` `[P, S]`: `[m, n, C]`."""
    m, n = grid.shape
    channels = values.shape[-1]
    total = jnp.zeros((m * n, channels), values.dtype)
    total = total.at[flat.reshape(-1)].add(values.reshape(-1, channels), mode="drop")
    return total.reshape(m, n, channels)


def density_fields(grid: PointGrid, origin, position, radius, velocity, width, cutoff=3.0, lx=None,
                   mask=None) -> dict:
    """Coarse-grained area fraction and momentum-like density on `grid` around `origin`.

    Jittable with `grid`, `width`, `cutoff`, `lx` static (`density_fields_jit`); vmaps over
    origins and particle arrays.

    **Arguments:**
    - `grid`: from `grid(...)`.
    - `origin`: `[2]` the grid's centre (the intruder's position).
    - `position`: `[N, 2]` particle centres.
    - `radius`: `[N]` particle radii; each particle's area is `pi radius^2`.
    - `velocity`: `[N, 2]`.
    - `width`, `cutoff`: the kernel (`kernel`).
    - `lx`: period in x, or `None`.
    - `mask`: `[N]` bool, which particles count (e.g. grains, not walls nor the intruder: the
      caller decides); `None`: all.

    **Returns:** dict with `area_fraction` `[m, n]` (`phi`) and `momentum` `[m, n, 2]`
    (`sum_i A_i v_i W_c`; the velocity field is `momentum / area_fraction`).
    """
    require_x64("coarse_graining.density_fields")  # NumPy float64 inputs would run in float32
    position = jnp.asarray(position)
    dtype = position.dtype
    if mask is None:
        mask = jnp.ones(position.shape[:-1], bool)
    mask = jnp.asarray(mask, bool)
    # masked particles: zero weight at the origin, so that padding (even NaN) is harmless to
    # values and gradients
    area = jnp.where(mask, jnp.pi * jnp.asarray(radius, dtype) ** 2, 0.0)
    velocity = jnp.where(mask[:, None], jnp.asarray(velocity, dtype), 0.0)
    centre = jnp.where(mask[:, None], _wrap_x(position - origin, lx), 0.0)  # x_i - origin

    reach = cutoff * width
    shifts = _image_shifts(lx, grid.half_count * grid.spacing + reach)
    centres = _with_images(centre, shifts)  # [I N, 2]
    half_width = int(math.ceil(reach / grid.spacing)) + 1
    flat, offset = _stencil(grid, centres, half_width)
    to_point = offset - centres[:, None, :]  # p - x_i, [I N, S, 2]
    weight = kernel(jnp.sum(to_point**2, axis=-1), width, cutoff)  # [I N, S]

    # phi = sum_i A_i W_c(p - x_i),  j = sum_i A_i v_i W_c(p - x_i)
    per_particle = jnp.concatenate([area[:, None], area[:, None] * velocity], axis=-1)
    per_particle = jnp.tile(per_particle, (len(shifts), 1))  # [I N, 3]
    fields = _scatter(grid, flat, weight[..., None] * per_particle[:, None, :])
    return dict(area_fraction=fields[..., 0], momentum=fields[..., 1:])


def stress_field(grid: PointGrid, origin, x_i, branch, force, width, cutoff=3.0, lx=None, mask=None,
                 max_branch=None) -> dict:
    """Coarse-grained contact stress tensor (line-integral form) on `grid` around `origin`.

    `sigma_ab(p) = -sum_k r_ka F_kb int_0^1 W_c(p - x_i + s r_k) ds`: negative in compression,
    not symmetric when the forces have tangential parts (`shear` symmetrizes). Each contact is
    evaluated on a stencil centred on its branch's midpoint that covers `max_branch / 2 + c w`;
    contacts longer than `max_branch` are only partly deposited and are counted in
    `too_long` so that the caller can raise. Jittable with `grid`, `width`, `cutoff`, `lx`,
    `max_branch` static (`stress_field_jit`).

    **Arguments:**
    - `grid`, `origin`, `width`, `cutoff`, `lx`: as `density_fields`.
    - `x_i`: `[K, 2]` centre of particle `i` of each contact.
    - `branch`: `[K, 2]` `x_i - x_j` (minimum image).
    - `force`: `[K, 2]` the force on `i` from `j` (zero for slots not in contact).
    - `mask`: `[K]` bool, which slots count; `None`: all.
    - `max_branch`: the longest branch the stencil covers (e.g. the largest sum of two radii,
      the intruder's included); `None`: `2 width`.

    **Returns:** dict with `stress` `[m, n, 2, 2]` and `too_long` (int32 scalar: the number of
    counted slots with a nonzero force and `|branch| > max_branch`).
    """
    require_x64("coarse_graining.stress_field")  # NumPy float64 inputs would run in float32
    if max_branch is None:
        max_branch = 2.0 * width
    x_i = jnp.asarray(x_i)
    dtype = x_i.dtype
    if mask is None:
        mask = jnp.ones(x_i.shape[:-1], bool)
    mask = jnp.asarray(mask, bool)
    branch = jnp.where(mask[:, None], jnp.asarray(branch, dtype), 0.0)
    force = jnp.where(mask[:, None], jnp.asarray(force, dtype), 0.0)

    touching = mask & jnp.any(force != 0, axis=-1)
    too_long = jnp.sum(touching & (jnp.sum(branch**2, axis=-1) > max_branch**2)).astype(jnp.int32)

    # the stencil is centred on the branch's midpoint x_i - r / 2 (offset from the origin)
    midpoint = jnp.where(mask[:, None], _wrap_x(x_i - 0.5 * branch - origin, lx), 0.0)
    reach = cutoff * width + 0.5 * max_branch
    shifts = _image_shifts(lx, grid.half_count * grid.spacing + reach)
    centres = _with_images(midpoint, shifts)  # [I K, 2]
    half_width = int(math.ceil(reach / grid.spacing)) + 1
    flat, offset = _stencil(grid, centres, half_width)
    half_branch = jnp.tile(0.5 * branch, (len(shifts), 1))[:, None, :]  # [I K, 1, 2]
    from_midpoint = offset - centres[:, None, :]
    # p - x_i + s r runs from p - x_i (s = 0) to p - x_j (s = 1)
    weight = segment_kernel(from_midpoint - half_branch, from_midpoint + half_branch, width,
                            cutoff)  # [I K, S]

    # sigma_ab = -sum_k r_a F_b int_0^1 W_c ds
    # (written out, not as the broadcast `branch[:, :, None] * force[:, None, :]`: that form,
    # fused with the contact law in one jit, miscompiled on the CPU; see stress._outer)
    dyad = -jnp.stack([branch[:, 0] * force[:, 0], branch[:, 0] * force[:, 1],
                       branch[:, 1] * force[:, 0], branch[:, 1] * force[:, 1]], axis=-1)
    dyad = jnp.tile(dyad, (len(shifts), 1))  # [I K, 4]
    stress = _scatter(grid, flat, weight[..., None] * dyad[:, None, :])
    m, n = grid.shape
    return dict(stress=stress.reshape(m, n, 2, 2), too_long=too_long)


def pressure(stress):
    """`P = -tr(sigma) / 2`, positive in compression.

    **Arguments:** `stress` `[..., 2, 2]`. **Returns:** `[...]`.
    """
    return -0.5 * (stress[..., 0, 0] + stress[..., 1, 1])


def shear(stress):
    """`|sigma_xy|` of the symmetric part, `|(sigma_xy + sigma_yx) / 2|`: the contact stress is
    not symmetric with tangential forces (its antisymmetric part is set by the contact
    torques), and the symmetric part is the one that enters the shear stress.

    **Arguments:** `stress` `[..., 2, 2]`. **Returns:** `[...]`.
    """
    return jnp.abs(0.5 * (stress[..., 0, 1] + stress[..., 1, 0]))


density_fields_jit = jax.jit(density_fields, static_argnames=("grid", "width", "cutoff", "lx"))
stress_field_jit = jax.jit(
    stress_field, static_argnames=("grid", "width", "cutoff", "lx", "max_branch"))
