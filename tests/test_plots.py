"""Tests of jaxgran.plots: packings drawn to scale in the paper's Fig. 1 colours."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # before anything imports pyplot: no display in tests

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.colors import to_rgba, to_rgba_array  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from jaxgran.lammps_data import (  # noqa: E402
    TYPE_DISK,
    TYPE_INTRUDER,
    TYPE_LOBE,
    TYPE_WALL,
    AtomData,
    dumbbell_pairs,
)
from jaxgran.packing import random_insertion  # noqa: E402
from jaxgran.plots import (  # noqa: E402
    DISKS_GID,
    LINKS_GID,
    PAPER_COLORS,
    draw_packing,
    periodic_images,
    save_packing_figure,
    zoom_window,
)


@pytest.fixture(scope="module")
def packing():
    return random_insertion(lx=0.4, h=0.2, phi=0.43, dumbbell_fraction=0.5, seed=3)


def collection(ax, gid):
    found = [c for c in ax.collections if c.get_gid() == gid]
    assert len(found) == 1
    return found[0]


def crossing_counts(atoms):
    """Atoms reaching past the left / right x boundary once wrapped into the box."""
    xlo, xhi = atoms.box[:2]
    lx = xhi - xlo
    x = xlo + np.mod(atoms.position[:, 0] - xlo, lx)
    r = atoms.diameter / 2
    return int(np.sum(x - r < xlo)), int(np.sum(x + r > xhi))


def test_every_atom_drawn_to_scale_with_periodic_images(packing):
    fig = Figure()
    ax = fig.add_subplot()
    out = draw_packing(packing, ax)
    assert out is ax
    disks = collection(ax, DISKS_GID)
    n = packing.n_atoms
    n_left, n_right = crossing_counts(packing)
    assert n_left + n_right > 0   # the packing has disks across the periodic boundary
    offsets = np.asarray(disks.get_offsets())
    assert offsets.shape == (n + n_left + n_right, 2)
    # one circle per atom in row order (wrapped into the box), then the images
    xlo, xhi = packing.box[:2]
    lx = xhi - xlo
    x = packing.position[:, 0]
    inside = (x >= xlo) & (x < xhi)
    assert not np.all(inside)   # random insertion leaves some lobe centres outside the box
    np.testing.assert_array_equal(offsets[:n][inside, 0], x[inside])
    np.testing.assert_allclose(offsets[:n][~inside, 0], x[~inside] - lx * np.sign(x[~inside]),
                               rtol=0, atol=1e-15)
    np.testing.assert_array_equal(offsets[:n, 1], packing.position[:, 1])
    rows, centres = periodic_images(packing)
    np.testing.assert_array_equal(rows[:n], np.arange(n))
    np.testing.assert_array_equal(offsets, centres)
    # an image is its atom moved by one box length, across the boundary from it
    shift = centres[n:, 0] - centres[rows[n:], 0]
    np.testing.assert_allclose(np.abs(shift), lx, rtol=1e-15)
    # to scale: width = height = the diameter, in data units
    np.testing.assert_array_equal(disks.get_widths(), packing.diameter[rows])
    np.testing.assert_array_equal(disks.get_heights(), packing.diameter[rows])
    # the paper's colours by type, images included
    face = disks.get_facecolor()
    np.testing.assert_array_equal(
        face, to_rgba_array([PAPER_COLORS[int(t)] for t in packing.types[rows]]))
    # whole box, equal aspect, clipped to the box; it renders
    assert ax.get_xlim() == (xlo, xhi) and ax.get_ylim() == packing.box[2:]
    assert ax.get_aspect() == 1.0
    assert disks.get_clip_path() is not None
    fig.canvas.draw()


def test_paper_colours():
    r, g, b, _ = to_rgba(PAPER_COLORS[TYPE_INTRUDER])
    assert r > 0.8 and g < 0.2 and b < 0.2                      # red
    disk, lobe = to_rgba(PAPER_COLORS[TYPE_DISK]), to_rgba(PAPER_COLORS[TYPE_LOBE])
    assert disk[0] == disk[1] == disk[2] > 0.7                  # light grey
    assert lobe[0] == lobe[1] == lobe[2] < 0.3                  # dark grey
    r, g, b, _ = to_rgba(PAPER_COLORS[TYPE_WALL])
    assert r > 0.9 and 0.4 < g < 0.75 and b < 0.3               # orange


def test_custom_colours_and_missing_type(packing):
    colors = {TYPE_DISK: "blue", TYPE_LOBE: "green", TYPE_INTRUDER: "black", TYPE_WALL: "cyan"}
    ax = Figure().add_subplot()
    disks = collection(draw_packing(packing, ax, colors=colors), DISKS_GID)
    rows, _ = periodic_images(packing)
    np.testing.assert_array_equal(disks.get_facecolor(),
                                  to_rgba_array([colors[int(t)] for t in packing.types[rows]]))
    with pytest.raises(ValueError, match=r"no colour for atom type\(s\) \[4\]"):
        draw_packing(packing, Figure().add_subplot(),
                     colors={k: v for k, v in colors.items() if k != TYPE_WALL})


def test_zoom_window_sets_limits_and_draws_what_reaches_it(packing):
    window = (-0.06, 0.04, -0.03, 0.05)
    ax = Figure().add_subplot()
    draw_packing(packing, ax, window=window, title="zoom")
    assert ax.get_xlim() == window[:2] and ax.get_ylim() == window[2:]
    assert ax.get_aspect() == 1.0 and ax.get_title() == "zoom"
    disks = collection(ax, DISKS_GID)
    c = np.asarray(disks.get_offsets())
    r = disks.get_widths() / 2
    rows, centres = periodic_images(packing)
    reach = ((centres[:, 0] + packing.diameter[rows] / 2 >= window[0])
             & (centres[:, 0] - packing.diameter[rows] / 2 <= window[1])
             & (centres[:, 1] + packing.diameter[rows] / 2 >= window[2])
             & (centres[:, 1] - packing.diameter[rows] / 2 <= window[3]))
    assert len(c) == np.sum(reach) < packing.n_atoms
    assert np.all((c[:, 0] + r >= window[0]) & (c[:, 0] - r <= window[1]))
    # the intruder (at the origin) is in it, drawn red
    i = np.flatnonzero(np.all(c == 0.0, axis=1))
    assert len(i) == 1
    np.testing.assert_array_equal(disks.get_facecolor()[i[0]], to_rgba(PAPER_COLORS[3]))
    with pytest.raises(ValueError, match="window"):
        draw_packing(packing, Figure().add_subplot(), window=(0.1, 0.0, 0.0, 0.1))


def boundary_atoms():
    """A disk across the left boundary, a disk given unwrapped (two boxes to the right), a
    dumbbell whose lobes sit on either side of the boundary, a wall disk inside."""
    rows = [  # type, mol, x, y, d
        (TYPE_DISK, 1, -0.098, 0.0, 0.01),
        (TYPE_DISK, 2, 0.05 + 2 * 0.2, 0.02, 0.01),
        (TYPE_LOBE, 3, 0.0985, -0.03, 0.007),
        (TYPE_LOBE, 3, 0.0985 + 0.007 - 0.2, -0.03, 0.007),
        (TYPE_WALL, 4, 0.0, -0.09, 0.01),
    ]
    t, m, x, y, d = (np.array(c) for c in zip(*rows, strict=True))
    n = len(rows)
    return AtomData(ids=np.arange(1, n + 1), types=t, molecule=m, position=np.c_[x, y],
                    diameter=d.astype(float), velocity=np.zeros((n, 2)), omega=np.zeros(n),
                    box=(-0.1, 0.1, -0.1, 0.1))


def test_periodic_images_and_links_across_the_boundary():
    atoms = boundary_atoms()
    rows, centres = periodic_images(atoms)
    # atom 0 (at -0.098, r 0.005) sticks out left -> a copy on the right; atom 1 is wrapped
    # back by two box lengths; lobe 2 (at 0.0985, r 0.0035) sticks out right -> a copy on the
    # left; its partner, lobe 3, wrapped to -0.0945, reaches -0.098 and has none
    np.testing.assert_array_equal(rows, [0, 1, 2, 3, 4, 0, 2])
    np.testing.assert_allclose(centres[:5, 0], [-0.098, 0.05, 0.0985, -0.0945, 0.0], atol=1e-15)
    np.testing.assert_allclose(centres[5:, 0], [0.102, -0.1015], atol=1e-15)
    np.testing.assert_array_equal(centres[:, 1], atoms.position[rows, 1])

    ax = Figure().add_subplot()
    draw_packing(atoms, ax, links=True)
    links = collection(ax, LINKS_GID)
    seg = np.array([s for s in links.get_segments()])
    # the dumbbell's link joins touching lobes (length = lobe diameter), once in the box and
    # once shifted by lx: its far end is beyond the boundary
    assert seg.shape == (2, 2, 2)
    np.testing.assert_allclose(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1), 0.007, rtol=1e-12)
    np.testing.assert_allclose(seg[1] - seg[0], [[-0.2, 0], [-0.2, 0]], atol=1e-15)


def test_links_join_the_lobes_of_every_dumbbell(packing):
    ax = Figure().add_subplot()
    draw_packing(packing, ax, links=True)
    seg = np.array(collection(ax, LINKS_GID).get_segments())
    pairs = dumbbell_pairs(packing)
    assert len(seg) >= len(pairs) > 0
    # random insertion places the lobes touching: every link is one lobe diameter long
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    np.testing.assert_allclose(length[:len(pairs)], packing.diameter[pairs[:, 0]], rtol=1e-12)


def test_draw_packing_makes_a_figure_when_given_no_axes(packing):
    ax = draw_packing(packing)
    try:
        assert ax.figure is not None and len(collection(ax, DISKS_GID).get_offsets()) > 0
    finally:
        plt.close(ax.figure)


def test_save_packing_figure_two_panels_png(tmp_path, packing):
    path = tmp_path / "fig1.png"
    fig = save_packing_figure(packing, path, zoom=0.06, dpi=80, width=8)
    data = path.read_bytes()
    assert len(data) > 10_000 and data[:8] == b"\x89PNG\r\n\x1a\n"
    ax_zoom, ax_full = fig.axes
    # left: the zoom around the intruder at the origin; right: the whole box
    assert ax_zoom.get_xlim() == (-0.06, 0.06) and ax_zoom.get_ylim() == (-0.06, 0.06)
    assert ax_full.get_xlim() == packing.box[:2] and ax_full.get_ylim() == packing.box[2:]
    assert zoom_window(packing, (-0.1, 0.1, 0.0, 0.1)) == (-0.1, 0.1, 0.0, 0.1)
    # the picture has the paper's colours in it: red intruder, greys, orange walls
    img = plt.imread(path)[..., :3]
    flat = img.reshape(-1, 3)

    def has(color, tol=0.03):
        return bool(np.any(np.all(np.abs(flat - np.array(to_rgba(color)[:3])) < tol, axis=1)))

    for t in (TYPE_INTRUDER, TYPE_DISK, TYPE_LOBE, TYPE_WALL):
        assert has(PAPER_COLORS[t]), f"no {PAPER_COLORS[t]} pixels for type {t}"
    assert not has("blue")
