"""Pictures of packings, in the colours of the paper's Fig. 1.

Every atom is drawn to scale as a filled circle: the intruder red, disks light grey, dumbbell
lobes dark grey, wall disks orange. The x direction is periodic: positions are wrapped into the
box, a disk that crosses the x boundary is drawn on both sides, and everything is clipped to the
box. The disks are one :class:`matplotlib.collections.EllipseCollection` (sizes in data units),
so a paper-size packing of 200 000 disks draws in seconds.

```python
from jaxgran.packing import random_insertion
from jaxgran.plots import draw_packing, save_packing_figure

atoms = random_insertion(lx=0.4, h=0.2, phi=0.43, dumbbell_fraction=0.5)
ax = draw_packing(atoms, window=(-0.1, 0.1, -0.1, 0.1))      # a zoom, in a notebook
save_packing_figure(atoms, "packing.png")                   # Fig. 1: zoom + full packing
```
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np

from ..io import atomic
from ..io.lammps_data import (TYPE_DISK, TYPE_INTRUDER, TYPE_LOBE, TYPE_WALL, AtomData,
                              dumbbell_pairs)

__all__ = [
    "DISKS_GID",
    "LINKS_GID",
    "PAPER_COLORS",
    "draw_packing",
    "periodic_images",
    "save_packing_figure",
    "zoom_window",
]

#: the paper's Fig. 1 colours by atom type: intruder red, disks light grey, dumbbell lobes dark
#: grey, wall disks orange
PAPER_COLORS: dict[int, str] = {
    TYPE_DISK: "#c8c8c8",
    TYPE_LOBE: "#3a3a3a",
    TYPE_INTRUDER: "#d62020",
    TYPE_WALL: "#ff9a1f",
}

#: gid of the disks' EllipseCollection and of the dumbbell links' LineCollection
DISKS_GID = "jaxgran-disks"
LINKS_GID = "jaxgran-dumbbell-links"


def _box(atoms: AtomData):
    xlo, xhi, ylo, yhi = (float(v) for v in atoms.box)
    return xlo, xhi, ylo, yhi, xhi - xlo


def _wrap_x(x, xlo, lx):
    """x wrapped into [xlo, xlo + lx); values already inside are kept to the bit."""
    x = np.asarray(x, dtype=np.float64)
    xw = xlo + np.mod(x - xlo, lx)
    xw = np.where(xw >= xlo + lx, xw - lx, xw)  # np.mod may round up to lx itself
    return np.where((x >= xlo) & (x < xlo + lx), x, xw)


def periodic_images(atoms: AtomData) -> tuple[np.ndarray, np.ndarray]:
    """The circles to draw: every atom once, wrapped into the box in x, plus a copy one box
    length over of every atom that crosses the x boundary.

    **Arguments:**
    - `atoms`: the packing (positions wrapped or not: the image flags are not needed).

    **Returns:** `(rows, centres)`: `rows` `[M]` the atom row of each circle (`0..N-1` first,
    in order, then the images), `centres` `[M, 2]` its centre.
    """
    xlo, _, _, _, lx = _box(atoms)
    pos = np.asarray(atoms.position, dtype=np.float64)
    r = 0.5 * np.asarray(atoms.diameter, dtype=np.float64)
    x = _wrap_x(pos[:, 0], xlo, lx)
    left = np.flatnonzero(x - r < xlo)          # sticks out on the left: copy at x + lx
    right = np.flatnonzero(x + r > xlo + lx)    # sticks out on the right: copy at x - lx
    rows = np.concatenate([np.arange(len(x)), left, right])
    cx = np.concatenate([x, x[left] + lx, x[right] - lx])
    return rows, np.stack([cx, pos[rows, 1]], axis=1)


def _link_segments(atoms: AtomData) -> np.ndarray:
    """[K, 2, 2] segments joining the two lobe centres of each dumbbell, with images."""
    pairs = dumbbell_pairs(atoms)
    if not len(pairs):
        return np.zeros((0, 2, 2))
    xlo, _, _, _, lx = _box(atoms)
    pos = np.asarray(atoms.position, dtype=np.float64)
    a = pos[pairs[:, 0]].copy()
    a[:, 0] = _wrap_x(a[:, 0], xlo, lx)
    d = pos[pairs[:, 1]] - pos[pairs[:, 0]]
    d[:, 0] -= lx * np.round(d[:, 0] / lx)      # minimum image: the lobes touch
    b = a + d
    seg = np.stack([a, b], axis=1)
    out = [seg]
    for shift, beyond in ((lx, b[:, 0] < xlo), (-lx, b[:, 0] > xlo + lx)):
        if np.any(beyond):
            s = seg[beyond].copy()
            s[..., 0] += shift
            out.append(s)
    return np.concatenate(out)


def _face_colors(types, colors: Mapping):
    from matplotlib.colors import to_rgba_array

    types = np.asarray(types)
    present = np.unique(types)
    missing = [int(t) for t in present if int(t) not in colors]
    if missing:
        raise ValueError(f"no colour for atom type(s) {missing}; colors has {sorted(colors)}")
    table = {int(t): to_rgba_array(colors[int(t)])[0] for t in present}
    rgba = np.empty((len(types), 4))
    for t, c in table.items():
        rgba[types == t] = c
    return rgba


def draw_packing(atoms: AtomData, ax=None, *, window=None, title: str | None = None,
                 colors: Mapping[int, str] = PAPER_COLORS, links: bool = False,
                 link_color="0.75", link_width: float = 0.5, edgecolor="none",
                 linewidth: float = 0.0, axis_labels: bool = True):
    """Draw a packing to scale, in the paper's colours, on a matplotlib axes.

    **Arguments:**
    - `atoms`: the packing (an `AtomData`, as `random_insertion` returns and `read_data`
      reads; any frame, positions wrapped or not).
    - `ax`: the axes to draw on; `None` makes a new figure with `matplotlib.pyplot`.
    - `window`: `(x0, x1, y0, y1)` in m to zoom on (only the disks reaching into it are
      drawn); `None` shows the whole box.
    - `title`: the axes title.
    - `colors`: face colour by atom type (1 disk, 2 lobe, 3 intruder, 4 wall); any matplotlib
      colour. Defaults to `PAPER_COLORS`.
    - `links`: draw a thin line of `link_color`, `link_width` (points) joining the two lobe
      centres of each dumbbell.
    - `edgecolor`, `linewidth`: the circles' outline (none by default; a thin dark outline
      helps in a close zoom).
    - `axis_labels`: label the axes `x (m)` and `y (m)`.

    **Returns:** the axes. The circles are `ax.collections` with gid `"jaxgran-disks"`: an
    `EllipseCollection` with one circle per atom in row order, then the periodic images (see
    `periodic_images`), filtered to `window` when one is given; the links, if drawn, a
    `LineCollection` with gid `"jaxgran-dumbbell-links"`. Equal aspect, clipped to the box.
    """
    from matplotlib.collections import EllipseCollection, LineCollection
    from matplotlib.path import Path

    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots()
    xlo, xhi, ylo, yhi, lx = _box(atoms)
    rows, centres = periodic_images(atoms)
    diam = np.asarray(atoms.diameter, dtype=np.float64)[rows]
    if window is not None:
        x0, x1, y0, y1 = (float(v) for v in window)
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"window must be (x0, x1, y0, y1) with x1 > x0, y1 > y0, got "
                             f"{tuple(window)}")
        r = 0.5 * diam
        keep = ((centres[:, 0] + r >= x0) & (centres[:, 0] - r <= x1)
                & (centres[:, 1] + r >= y0) & (centres[:, 1] - r <= y1))
        rows, centres, diam = rows[keep], centres[keep], diam[keep]
    face = _face_colors(np.asarray(atoms.types)[rows], colors)

    # clip to the box with a Path, not a Rectangle patch: matplotlib turns a Rectangle clip
    # path into the clip box, which would drop the axes' own clipping
    clip = Path([(xlo, ylo), (xhi, ylo), (xhi, yhi), (xlo, yhi), (xlo, ylo)], closed=True)
    disks = EllipseCollection(diam, diam, np.zeros_like(diam), units="xy", offsets=centres,
                              offset_transform=ax.transData, facecolors=face,
                              edgecolors=edgecolor, linewidths=linewidth)
    disks.set_gid(DISKS_GID)
    ax.add_collection(disks, autolim=False)
    disks.set_clip_path(clip, ax.transData)
    if links:
        seg = _link_segments(atoms)
        if window is not None and len(seg):
            lo = seg.min(axis=1)
            hi = seg.max(axis=1)
            seg = seg[(hi[:, 0] >= x0) & (lo[:, 0] <= x1) & (hi[:, 1] >= y0) & (lo[:, 1] <= y1)]
        lines = LineCollection(seg, colors=link_color, linewidths=link_width,
                               capstyle="round")
        lines.set_gid(LINKS_GID)
        ax.add_collection(lines, autolim=False)
        lines.set_clip_path(clip, ax.transData)

    ax.set_aspect("equal")
    if window is None:
        ax.set_xlim(xlo, xhi)
        ax.set_ylim(ylo, yhi)
    else:
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
    if axis_labels:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    if title is not None:
        ax.set_title(title)
    return ax


def _intruder(atoms: AtomData):
    t = np.asarray(atoms.types)
    rows = np.flatnonzero(t == TYPE_INTRUDER)
    if len(rows):
        i = rows[0]
        xlo, _, _, _, lx = _box(atoms)
        x = float(_wrap_x(atoms.position[i, 0], xlo, lx))
        return np.array([x, float(atoms.position[i, 1])]), float(atoms.diameter[i])
    return np.array([0.0, 0.0]), 0.0


def zoom_window(atoms: AtomData, zoom=None) -> tuple[float, float, float, float]:
    """The left panel's window: `zoom` as `(x0, x1, y0, y1)`, or a half-width (m) of a square
    around the intruder, or `None` for max(2 D, 0.05 m) (D the intruder's diameter)."""
    if zoom is not None and np.ndim(zoom) == 1:
        if len(zoom) != 4:
            raise ValueError(f"zoom must be a half-width or (x0, x1, y0, y1), got {zoom!r}")
        return tuple(float(v) for v in zoom)
    centre, d = _intruder(atoms)
    half = max(2.0 * d, 0.05) if zoom is None else float(zoom)
    if not half > 0:
        raise ValueError(f"zoom half-width must be > 0, got {zoom!r}")
    return (centre[0] - half, centre[0] + half, centre[1] - half, centre[1] + half)


def save_packing_figure(atoms: AtomData, path, zoom=None, *, title: str | None = None,
                        colors: Mapping[int, str] = PAPER_COLORS, dpi: int = 200,
                        width: float = 10.0):
    """Save a two-panel picture of a packing like the paper's Fig. 1.

    Left: a zoom near the intruder (outlined disks, dumbbell links); right: the full packing,
    with the zoom window outlined.

    **Arguments:**
    - `atoms`: the packing.
    - `path`: the image file; the format follows its extension (`.png`, `.pdf`, `.svg`, ...).
    - `zoom`: the left panel's window: `(x0, x1, y0, y1)`, or the half-width (m) of a square
      centred on the intruder; `None` for `max(2 D, 0.05 m)`.
    - `title`: the figure's title (default: grain counts and the box).
    - `colors`: face colour by atom type (see `draw_packing`).
    - `dpi`, `width`: resolution and width (inches) of the image.

    **Returns:** the `matplotlib.figure.Figure` (not attached to pyplot, so nothing is left
    open).
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    window = zoom_window(atoms, zoom)
    xlo, xhi, ylo, yhi, lx = _box(atoms)
    t = np.asarray(atoms.types)
    n_disks = int(np.sum(t == TYPE_DISK))
    n_dumbbells = int(np.sum(t == TYPE_LOBE)) // 2
    if title is None:
        title = (f"{n_disks} disks, {n_dumbbells} dumbbells, {int(np.sum(t == TYPE_WALL))} wall "
                 f"disks; box {lx:g} m x {yhi - ylo:g} m")
    # right panel's aspect: the box's; left panel square-ish (the window's)
    full_ratio = lx / (yhi - ylo)
    zoom_ratio = (window[1] - window[0]) / (window[3] - window[2])
    height = width / (zoom_ratio + full_ratio) * 0.85 + 0.9
    fig = Figure(figsize=(width, height), layout="constrained")
    ax_zoom, ax_full = fig.subplots(1, 2, width_ratios=[zoom_ratio, full_ratio])
    draw_packing(atoms, ax_zoom, window=window, colors=colors, links=True,
                 edgecolor="0.25", linewidth=0.3, title="near the intruder")
    draw_packing(atoms, ax_full, colors=colors, title="full packing")
    x0, x1, y0, y1 = window
    ax_full.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor="k",
                                linewidth=0.8))
    fig.suptitle(title)
    atomic.save_figure(fig, os.fspath(path), dpi=dpi)
    return fig
