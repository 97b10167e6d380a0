"""Homogeneity of a packing: local area fraction on a grid and its profiles across and along
the channel (docs/packing.md, homogeneity check; the paper's Section II).

How cells are counted (the paper fixes only the 0.01 m grid and the 2% tolerance):

- The region is the channel between the walls' inner surfaces, `|y| <= h - w/2`, over the
  whole periodic length. It is cut into `nx x ny` cells of about `cell` (default 0.01 m): the
  counts are rounded so the cells tile the channel exactly.
- A cell's grain area is the *exact* area of every disk and lobe inside it (disk-rectangle
  intersection, periodic in x), so a grain cut by a cell edge counts in each cell by the part
  it has there; nothing is counted by centre. Its free area is the cell's area minus the
  intruder's part in it. Grain parts beyond the walls' inner surfaces (grains resting in the
  dimples between wall disks) are outside every cell.
- A single 0.01 m cell holds about one grain, so its own area fraction swings between 0 and 1:
  the 2% criterion is applied to *bands* of cells. Rows of cells are grouped into bands of
  `band` (default 0.05 m, five grain diameters) across the channel, and columns into bands of
  the same width along it. A band's area fraction is its grain area over its free area.
- Bands within `wall_margin` (default 0.02 m) of a wall's inner surface are left out of the
  test: the walls order the first grain layers, which is a wall effect and not an
  inhomogeneity of the packing.
- The packing passes when every band lies within `tolerance` (relative, default 0.02) of the
  area fraction of the whole tested region.

The profile across y is the one that catches the depleted band along the intruder's path that
fast wall compression produces (docs/packing.md, dense packings).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..io.lammps_data import TYPE_DISK, TYPE_INTRUDER, TYPE_LOBE, AtomData
from ..io.systems import WALL_DIAMETER

#: the check's defaults, their one source (`check`, `channel_grid` and the `[packing]`
#: table's `homogeneity_*` keys): cell size (m), band width (m), width left out next to each
#: wall (m), allowed relative deviation of a band
CELL = 0.01
BAND = 0.05
WALL_MARGIN = 0.02
TOLERANCE = 0.02


def _chord_integral(x, r):
    """`G(x) = integral_0^x sqrt(r^2 - t^2) dt` for `|x| <= r`."""
    s = np.sqrt(np.maximum(r * r - x * x, 0.0))
    return 0.5 * (x * s + r * r * np.arcsin(np.clip(x / r, -1.0, 1.0)))


def disk_rectangle_area(cx, cy, r, x1, x2, y1, y2):
    """Exact area of the disk `(cx, cy, r)` inside the rectangle `[x1, x2] x [y1, y2]`.

    All arguments broadcast. The area is the integral over x of the disk's chord clipped to
    `[y1, y2]`; it is split where the disk's edge crosses `y1` or `y2`, so that on every piece
    the clipped chord is one smooth expression integrated in closed form.
    """
    cx, cy, r, x1, x2, y1, y2 = np.broadcast_arrays(
        *(np.asarray(a, dtype=np.float64) for a in (cx, cy, r, x1, x2, y1, y2)))
    lo, hi = y1 - cy, y2 - cy
    left, right = np.maximum(x1 - cx, -r), np.minimum(x2 - cx, r)
    right = np.maximum(left, right)

    def crossing(y):
        return np.sqrt(np.maximum(r * r - y * y, 0.0))

    cuts = np.stack([left, right, -crossing(lo), crossing(lo), -crossing(hi), crossing(hi)], -1)
    cuts = np.sort(np.clip(cuts, left[..., None], right[..., None]), axis=-1)
    u, v = cuts[..., :-1], cuts[..., 1:]
    rr, lo, hi = r[..., None], lo[..., None], hi[..., None]
    mid = 0.5 * (u + v)
    s_mid = np.sqrt(np.maximum(rr * rr - mid * mid, 0.0))
    chord = _chord_integral(v, rr) - _chord_integral(u, rr)  # integral of s(x) over [u, v]
    width = v - u
    top = np.where(s_mid < hi, chord, hi * width)  # integral of min(hi, s)
    bottom = np.where(-s_mid > lo, -chord, lo * width)  # integral of max(lo, -s)
    inside = np.minimum(hi, s_mid) > np.maximum(lo, -s_mid)
    return np.sum(np.where(inside, top - bottom, 0.0), axis=-1)


@dataclasses.dataclass(frozen=True)
class ChannelCells:
    """Cells tiling the channel `[-lx/2, lx/2] x [-g, g]`, `g = h - w/2`, whose covered area
    the check measures (named apart from the coarse-grained fields' grid of points,
    `coarse_graining.PointGrid`; `Grid` is its earlier name, kept)."""

    lx: float
    half_gap: float
    nx: int
    ny: int

    @property
    def dx(self) -> float:
        return self.lx / self.nx

    @property
    def dy(self) -> float:
        return 2 * self.half_gap / self.ny

    def x_edges(self):
        return -0.5 * self.lx + self.dx * np.arange(self.nx + 1)

    def y_edges(self):
        return -self.half_gap + self.dy * np.arange(self.ny + 1)


#: the earlier name of `ChannelCells`
Grid = ChannelCells


def channel_grid(lx: float, h: float, cell: float = CELL) -> ChannelCells:
    g = h - 0.5 * WALL_DIAMETER
    return ChannelCells(lx=float(lx), half_gap=float(g), nx=max(1, round(lx / cell)),
                ny=max(1, round(2 * g / cell)))


def _covered_area(x, y, r, grid: ChannelCells, out):
    """Add the area of disks `(x, y, r)` `[M]` to `out` `[ny, nx]` cell by cell."""
    dx, dy = grid.dx, grid.dy
    x = np.mod(x + 0.5 * grid.lx, grid.lx)  # 0 <= x < lx in grid coordinates
    y = y + grid.half_gap
    reach_x = int(np.ceil(2 * np.max(r, initial=0.0) / dx)) + 1
    reach_y = int(np.ceil(2 * np.max(r, initial=0.0) / dy)) + 1
    first_x = np.floor((x - r) / dx).astype(np.int64)
    first_y = np.floor((y - r) / dy).astype(np.int64)
    for kx in range(reach_x):
        ix = first_x + kx
        x1 = ix * dx
        for ky in range(reach_y):
            iy = first_y + ky
            valid = (iy >= 0) & (iy < grid.ny)
            y1 = iy * dy
            area = disk_rectangle_area(x, y, r, x1, x1 + dx, y1, y1 + dy)
            keep = valid & (area > 0)
            np.add.at(out, (iy[keep], np.mod(ix[keep], grid.nx)), area[keep])
    return out


def cell_areas(atoms: AtomData, h: float, cell: float = 0.01):
    """Grain area and free area of every cell of the channel grid.

    **Returns:** `(grid, grain_area [ny, nx], free_area [ny, nx])`.
    """
    lx = float(atoms.box[1] - atoms.box[0])
    grid = channel_grid(lx, h, cell)
    t = np.asarray(atoms.types)
    p = np.asarray(atoms.position, dtype=np.float64)
    r = 0.5 * np.asarray(atoms.diameter, dtype=np.float64)
    grains = (t == TYPE_DISK) | (t == TYPE_LOBE)
    grain = _covered_area(p[grains, 0], p[grains, 1], r[grains], grid,
                          np.zeros((grid.ny, grid.nx)))
    free = np.full((grid.ny, grid.nx), grid.dx * grid.dy)
    intruder = t == TYPE_INTRUDER
    if np.any(intruder):
        free -= _covered_area(p[intruder, 0], p[intruder, 1], r[intruder], grid,
                              np.zeros((grid.ny, grid.nx)))
    return grid, grain, np.maximum(free, 0.0)


@dataclasses.dataclass(frozen=True)
class Homogeneity:
    """Outcome of `check`. Profiles are band values with their band centres (m)."""

    ok: bool  # no band deviates by more than the tolerance *and* its sampling noise
    within_tolerance: bool  # every band within the tolerance (the paper's literal test)
    tolerance: float
    phi_region: float  # area fraction of the whole tested region
    y: np.ndarray  # [n_bands_y] band centres across the channel
    phi_y: np.ndarray
    noise_y: np.ndarray  # [n_bands_y] detection threshold of each band (relative)
    x: np.ndarray  # [n_bands_x] band centres along the channel
    phi_x: np.ndarray
    noise_x: np.ndarray
    worst: float  # largest relative deviation of a band from phi_region
    where: str  # which band that is, and what it showed
    worst_noise: float  # the detection threshold of that band (relative)

    def message(self) -> str:
        verdict = "homogeneous" if self.ok else "NOT homogeneous"
        return (f"{verdict}: largest band deviation {100 * self.worst:.2f}% from phi = "
                f"{self.phi_region:.4f} at {self.where}; tolerance {100 * self.tolerance:g}%, "
                f"that band's sampling noise threshold {100 * self.worst_noise:.2f}%")


def _bands(n_cells, cell, band):
    per = max(1, round(band / cell))
    edges = list(range(0, n_cells, per))
    if len(edges) > 1 and n_cells - edges[-1] < per // 2 + 1:
        edges.pop()  # a short last band joins the previous one
    return np.array(edges + [n_cells])


def _profile(grain, free, edges, segment, n_tests, alpha):
    """Band values over axis 0 of `[n, m]` cell arrays, and each band's detection threshold.

    A band is cut along its length into segments of `segment` cells; the scatter of the
    segments' area fractions gives the standard error of the band's value, and the threshold
    is the Student-t quantile for a false alarm rate `alpha` shared by `n_tests` bands
    (Bonferroni), relative to the band's value.
    """
    band_grain = np.add.reduceat(grain, edges[:-1], axis=0)  # [n_bands, m]
    band_free = np.add.reduceat(free, edges[:-1], axis=0)
    phi = band_grain.sum(1) / band_free.sum(1)
    m = grain.shape[1]
    cuts = np.arange(0, m - segment + 1, segment)
    seg_grain = np.add.reduceat(band_grain, cuts, axis=1)
    seg_free = np.add.reduceat(band_free, cuts, axis=1)
    k = seg_free.shape[1]
    if k < 3:
        # too short a band to estimate its noise: the plain tolerance test alone
        return phi, np.zeros(len(phi))
    weight = seg_free / seg_free.sum(1, keepdims=True)
    seg_phi = seg_grain / np.maximum(seg_free, 1e-300)
    variance = np.sum(weight * (seg_phi - phi[:, None]) ** 2, axis=1) * k / (k - 1)
    # standard error of a weighted mean of k segments
    stderr = np.sqrt(variance * np.sum(weight**2, axis=1))
    from scipy import stats  # here, not at import: scipy.stats costs ~1 s to import

    quantile = stats.t.ppf(1 - 0.5 * alpha / n_tests, k - 1)
    return phi, quantile * stderr / phi


def check(atoms: AtomData, h: float, cell: float = CELL, band: float = BAND,
          wall_margin: float = WALL_MARGIN, tolerance: float = TOLERANCE,
          false_alarm: float = 0.01) -> Homogeneity:
    """Test the profiles of local area fraction across and along the channel.

    A band fails when it deviates from the region's area fraction by more than `tolerance`
    *and* by more than its sampling noise allows (a t-test at a false-alarm rate
    `false_alarm` for the whole packing, from the scatter along the band). At the paper's size
    the noise is far below 2%, so this is the paper's test; in a small box a random packing's
    bands scatter by more than 2% and only a significant deviation (such as the depleted band
    of a wall-driven compression, docs/packing.md) fails it. `within_tolerance` reports the
    literal 2% test as well.

    **Arguments:**
    - `atoms`: the packing; `h`: walls at `y = +-h` (m).
    - `cell`: grid cell (m, paper 0.01); `band`: band width (m) over which cells are summed;
      `wall_margin`: width (m) next to each wall left out; `tolerance`: relative.

    **Returns:** a `Homogeneity` (see the module docstring for how cells are counted).
    """
    grid, grain, free = cell_areas(atoms, h, cell)
    y_edges = grid.y_edges()
    keep_rows = ((y_edges[:-1] >= -grid.half_gap + wall_margin - 1e-12)
                 & (y_edges[1:] <= grid.half_gap - wall_margin + 1e-12))
    rows = np.flatnonzero(keep_rows)
    if len(rows) == 0:
        raise ValueError(f"packing.homogeneity_wall_margin ({wall_margin} m) leaves no rows "
                         f"between walls at +-{h} m")
    grain, free = grain[rows], free[rows]
    phi_region = float(grain.sum() / free.sum())

    row_edges = _bands(len(rows), grid.dy, band)
    col_edges = _bands(grid.nx, grid.dx, band)
    n_tests = (len(row_edges) - 1) + (len(col_edges) - 1)
    segment = 2  # cells; two grain diameters, so that segments are nearly independent
    phi_y, noise_y = _profile(grain, free, row_edges, segment, n_tests, false_alarm)
    phi_x, noise_x = _profile(grain.T, free.T, col_edges, segment, n_tests, false_alarm)
    y_low = y_edges[rows]
    y_centres = 0.5 * (y_low[row_edges[:-1]] + y_low[row_edges[1:] - 1] + grid.dy)
    x_edges = grid.x_edges()
    x_centres = 0.5 * (x_edges[col_edges[:-1]] + x_edges[col_edges[1:]])
    dev_y = np.abs(phi_y / phi_region - 1)
    dev_x = np.abs(phi_x / phi_region - 1)
    fail_y = (dev_y > tolerance) & (dev_y > noise_y)
    fail_x = (dev_x > tolerance) & (dev_x > noise_x)
    if dev_y.max() >= dev_x.max():
        k = int(np.argmax(dev_y))
        where = f"the band across y = {y_centres[k]:+.3f} m (phi = {phi_y[k]:.4f})"
        worst_noise = float(noise_y[k])
    else:
        k = int(np.argmax(dev_x))
        where = f"the band along x = {x_centres[k]:+.3f} m (phi = {phi_x[k]:.4f})"
        worst_noise = float(noise_x[k])
    worst = float(max(dev_y.max(), dev_x.max()))
    return Homogeneity(ok=not (fail_y.any() or fail_x.any()),
                       within_tolerance=worst <= tolerance, tolerance=tolerance,
                       phi_region=phi_region, y=y_centres, phi_y=phi_y, noise_y=noise_y,
                       x=x_centres, phi_x=phi_x, noise_x=noise_x, worst=worst, where=where,
                       worst_noise=worst_noise)
