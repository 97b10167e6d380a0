"""Packings: random sequential insertion of disks and dumbbells around the intruder
(docs/packing.md).

This is the first step of the paper's protocol: phi = 0.43 directly; denser packings start from
it in a taller channel and are compressed (`compression.py`). `make_packing` runs the whole
protocol for a `PackingSpec` (`spec.py`; a resolved config is converted): store lookup,
generation, homogeneity check (`homogeneity.py`), retries with the next seed, storing.
Insertion is vectorized: a batch of candidates is drawn at once, tested against the grains
already placed through a cell grid, and against each other (a candidate is refused when it
overlaps an earlier candidate of its batch, whether or not that one was kept); refused grains
are redrawn in the next batch.
"""

from __future__ import annotations

import time

import numpy as np

from ..core import bodies as _bodies
from ..io.lammps_data import TYPE_DISK, TYPE_INTRUDER, TYPE_LOBE, TYPE_WALL, AtomData
from ..io.systems import WALL_DIAMETER
from .spec import PackingSpec, as_spec

#: random sequential insertion of disks jams near 0.547; refuse targets it cannot reach
MAX_INSERTION_PHI = 0.5


def _check(name, value, low, high, low_open=False):
    ok = (low < value if low_open else low <= value) and value <= high
    if not ok:
        bracket = "(" if low_open else "["
        raise ValueError(f"{name} must be in {bracket}{low}, {high}], got {value}")


def grain_area_fraction(atoms: AtomData, h: float) -> float:
    """Eq. (3) of the paper: grain area / (Lx (2h - wall diameter) - intruder area)."""
    t, d = np.asarray(atoms.types), np.asarray(atoms.diameter)
    grains = np.pi / 4 * np.sum(d[(t == TYPE_DISK) | (t == TYPE_LOBE)] ** 2)
    intruder = np.pi / 4 * np.sum(d[t == TYPE_INTRUDER] ** 2)
    lx = atoms.box[1] - atoms.box[0]
    return float(grains / (lx * (2 * h - WALL_DIAMETER) - intruder))


#: the cell offsets of a 3 x 3 stencil, rows of y
_STENCIL_DY = np.repeat([-1, 0, 1], 3)
_STENCIL_DX = np.tile([-1, 0, 1], 3)


class _PlacedDisks:
    """Placed disks (all of radius <= cell / 2) binned in square cells: the cell list that
    random insertion tests each candidate against (not the homogeneity check's
    `homogeneity.ChannelCells`, nor the fields' `coarse_graining.PointGrid`)."""

    def __init__(self, lx, y_low, height, cell, size, capacity=8):
        self.lx, self.y_low = lx, y_low
        self.nx = max(3, int(lx // cell))
        self.ny = max(3, int(height // cell) + 1)
        self.cx, self.cy = lx / self.nx, height / (self.ny - 1)
        self.capacity = capacity
        self.slots = np.full((self.ny * self.nx, capacity), -1, np.int64)
        self.count = np.zeros(self.ny * self.nx, np.int64)
        self.x, self.y, self.r = np.zeros(size), np.zeros(size), np.zeros(size)
        self.n = 0

    def cells(self, x, y):
        ix = np.floor((x + 0.5 * self.lx) / self.cx).astype(np.int64) % self.nx
        iy = np.floor((y - self.y_low) / self.cy).astype(np.int64)
        return ix, np.minimum(np.maximum(iy, 0), self.ny - 1)  # np.clip's checks cost more

    def overlaps(self, x, y, r):
        """[M] bool: disk (x, y, r) overlaps a placed disk."""
        ix, iy = self.cells(x, y)
        # the 3 x 3 cells around each disk in one gather, [M, 9 capacity]: the insertion's
        # last grains come one or two per batch, where nine small gathers cost most of its time
        jy = np.minimum(np.maximum(iy[:, None] + _STENCIL_DY, 0), self.ny - 1)
        jx = (ix[:, None] + _STENCIL_DX) % self.nx
        idx = self.slots[jy * self.nx + jx].reshape(len(x), -1)
        valid = idx >= 0
        k = np.where(valid, idx, 0)
        ddx = x[:, None] - self.x[k]
        ddx -= self.lx * np.round(ddx / self.lx)
        ddy = y[:, None] - self.y[k]
        reach = r[:, None] + self.r[k]
        return np.any(valid & (ddx * ddx + ddy * ddy < reach * reach), axis=1)

    def add(self, x, y, r):
        m = len(x)
        if m == 0:
            return
        ix, iy = self.cells(x, y)
        cell = iy * self.nx + ix
        order = np.argsort(cell, kind="stable")
        sorted_cell = cell[order]
        first = np.searchsorted(sorted_cell, sorted_cell, side="left")
        rank = np.empty(m, np.int64)
        rank[order] = np.arange(m) - first
        slot = self.count[cell] + rank
        while m and slot.max() >= self.capacity:
            self.slots = np.concatenate([self.slots, np.full_like(self.slots, -1)], axis=1)
            self.capacity *= 2
        index = self.n + np.arange(m)
        self.slots[cell, slot] = index
        np.add.at(self.count, cell, 1)
        self.x[index], self.y[index], self.r[index] = x, y, r
        self.n += m


def random_insertion(lx: float, h: float, phi: float,
                     dumbbell_fraction: float = _bodies.DUMBBELL_FRACTION,
                     intruder_diameter: float = 0.05, seed: int = 0,
                     disk_diameter: float = _bodies.DISK_DIAMETER,
                     lobe_diameter: float = _bodies.LOBE_DIAMETER,
                     polydispersity: float = _bodies.POLYDISPERSITY, batch: int = 1024,
                     max_batches: int = 100000) -> AtomData:
    """Random sequential insertion up to area fraction `phi` between walls at `y = +-h`.

    Grains are drawn in a random order with the dumbbell fraction (by bodies) and diameters
    uniform in `[1 - p, 1 + p]` x nominal; dumbbells get a random orientation; a candidate
    overlapping a grain, the intruder (at the origin) or a wall is redrawn. The grains are
    drawn until the next would exceed the target area; the remaining gap is then filled with
    the largest of 64 draws that fits, repeatedly, so `phi` is reached from below within a
    small fraction of the smallest grain's area.

    **Returns:** the atoms (types 1-4, lobes paired by molecule id), velocities zero.
    """
    _check("system.phi", phi, 0.0, MAX_INSERTION_PHI, low_open=True)
    _check("system.dumbbell_fraction", dumbbell_fraction, 0.0, 1.0)
    _check("system.polydispersity", polydispersity, 0.0, 0.5)
    _check("system.lx", lx, intruder_diameter + 2 * disk_diameter, 1e3)
    _check("intruder.diameter", intruder_diameter, 0.0, 2 * h - WALL_DIAMETER - 2 * disk_diameter,
           low_open=True)
    rng = np.random.default_rng(seed)
    free = lx * (2 * h - WALL_DIAMETER) - np.pi / 4 * intruder_diameter**2
    target = phi * free

    def draw():
        dumbbell = rng.random() < dumbbell_fraction
        d = (lobe_diameter if dumbbell else disk_diameter) * rng.uniform(
            1 - polydispersity, 1 + polydispersity)
        return dumbbell, d, np.pi / 4 * d * d * (2 if dumbbell else 1)

    # the grains to insert, in order
    kinds, sizes, area = [], [], 0.0
    while True:
        dumbbell, d, a = draw()
        if area + a > target:
            break
        kinds.append(dumbbell)
        sizes.append(d)
        area += a
    # close the gap to the target (up to one grain, 1/N of it) with the largest of a few
    # draws that still fits, until none does: phi is then hit within a small fraction of a
    # grain also in small boxes (the last grains' sizes are conditioned on fitting)
    while target - area > 1e-5 * target:
        fits = [g for g in (draw() for _ in range(64)) if g[2] <= target - area]
        if not fits:
            break
        dumbbell, d, a = max(fits, key=lambda g: g[2])
        kinds.append(dumbbell)
        sizes.append(d)
        area += a
    kinds, sizes = np.array(kinds, bool), np.array(sizes)

    d_max = max(disk_diameter, lobe_diameter, WALL_DIAMETER) * (1 + polydispersity)
    n_wall = int(round(lx / WALL_DIAMETER))
    size = 2 * len(kinds) + 2 * n_wall
    grid = _PlacedDisks(lx, -h, 2 * h, cell=d_max, size=size)
    # the walls are placed disks too; the intruder (larger than a cell) is tested apart
    wx = -0.5 * lx + (np.arange(n_wall) + 0.5) * lx / n_wall
    for y in (-h, h):
        grid.add(wx, np.full(n_wall, y), np.full(n_wall, 0.5 * WALL_DIAMETER))

    placed = np.zeros((len(kinds), 2, 2))  # centres of the (one or two) disks of each grain
    todo = np.arange(len(kinds))
    y_room = h - 0.5 * WALL_DIAMETER
    for _ in range(max_batches):
        if len(todo) == 0:
            break
        k = todo[:batch]
        n = len(k)
        r = 0.5 * sizes[k]
        cx = rng.uniform(-0.5 * lx, 0.5 * lx, n)
        cy = rng.uniform(-y_room, y_room, n)
        theta = rng.uniform(0, 2 * np.pi, n)
        arm = np.where(kinds[k], r, 0.0)  # lobe centres at +-r from the centre
        centres = np.stack([np.stack([cx + arm * np.cos(theta), cy + arm * np.sin(theta)], -1),
                            np.stack([cx - arm * np.cos(theta), cy - arm * np.sin(theta)], -1)],
                           axis=1)  # [n, 2, 2]
        # inside the walls' inner surfaces, and clear of placed disks
        inside = np.all(np.abs(centres[..., 1]) + r[:, None] <= y_room, axis=1)
        clear = 0.5 * intruder_diameter + r[:, None]
        inside &= np.all(np.sum(centres**2, axis=-1) >= clear**2, axis=1)
        hit = grid.overlaps(centres[:, 0, 0], centres[:, 0, 1], r)
        hit |= np.where(kinds[k], grid.overlaps(centres[:, 1, 0], centres[:, 1, 1], r), False)
        ok = inside & ~hit
        # candidates of one batch: refuse one overlapping an earlier candidate of the batch
        cand = np.flatnonzero(ok)
        if len(cand) > 1:
            pts = centres[cand].reshape(-1, 2)
            owner = np.repeat(np.arange(len(cand)), 2)
            rr = np.repeat(r[cand], 2)
            dx = pts[:, None, 0] - pts[None, :, 0]
            dx -= lx * np.round(dx / lx)
            dy = pts[:, None, 1] - pts[None, :, 1]
            close = dx * dx + dy * dy < (rr[:, None] + rr[None, :]) ** 2
            earlier = owner[None, :] < owner[:, None]
            conflict = np.zeros(len(cand), bool)
            np.logical_or.at(conflict, owner, np.any(close & earlier, axis=1))
            ok[cand[conflict]] = False
        keep = np.flatnonzero(ok)
        for disk in (0, 1):
            sel = keep if disk == 0 else keep[kinds[k][keep]]
            grid.add(centres[sel, disk, 0], centres[sel, disk, 1], r[sel])
        placed[k[keep]] = centres[keep]
        todo = np.concatenate([todo[batch:], k[~ok]])
    else:
        raise RuntimeError(f"random insertion did not place {len(todo)} grains in "
                           f"{max_batches} batches: phi = {phi} is too dense for insertion")

    types, pos, diam, mol = [], [], [], []
    for g in range(len(kinds)):
        if kinds[g]:
            for disk in (0, 1):
                types.append(TYPE_LOBE)
                pos.append(placed[g, disk])
                diam.append(sizes[g])
        else:
            types.append(TYPE_DISK)
            pos.append(placed[g, 0])
            diam.append(sizes[g])
    types.append(TYPE_INTRUDER)
    pos.append(np.zeros(2))
    diam.append(intruder_diameter)
    for y in (-h, h):
        for x in wx:
            types.append(TYPE_WALL)
            pos.append(np.array([x, y]))
            diam.append(WALL_DIAMETER)
    types = np.array(types)
    ids = np.arange(1, len(types) + 1)
    mol = ids.copy()
    lobes = np.flatnonzero(types == TYPE_LOBE)
    mol[lobes[1::2]] = mol[lobes[0::2]]
    pos = np.array(pos)
    return AtomData(ids=ids, types=types, molecule=mol, position=pos, diameter=np.array(diam),
                    velocity=np.zeros_like(pos), omega=np.zeros(len(types)),
                    box=(-0.5 * lx, 0.5 * lx, -h - WALL_DIAMETER, h + WALL_DIAMETER))


def overlaps(atoms: AtomData) -> dict:
    """Largest overlaps of a packing, relative to the smaller radius of each pair.

    Pairs exempt: a dumbbell's own lobes, wall-wall. Periodic in x.

    **Returns:** dict `grain`, `wall`, `intruder`: the largest `xi / min(r_i, r_j)` of
    grain-grain, grain-wall and grain-intruder pairs (0 when nothing overlaps), and `pairs`:
    the number of overlapping pairs.
    """
    t = np.asarray(atoms.types)
    i, j, rel = overlap_pairs(atoms)
    wall = (t[i] == TYPE_WALL) | (t[j] == TYPE_WALL)
    intruder = (t[i] == TYPE_INTRUDER) | (t[j] == TYPE_INTRUDER)
    grain = ~wall & ~intruder
    return dict(grain=float(rel[grain].max(initial=0)), wall=float(rel[wall].max(initial=0)),
                intruder=float(rel[intruder].max(initial=0)), pairs=int(np.sum(rel > 0)))


def overlap_pairs(atoms: AtomData):
    """The pairs of atoms that overlap (the exemptions of `overlaps`).

    **Returns:** `(i, j, rel)`: row indices of the two atoms and `xi / min(r_i, r_j)`.
    """
    t = np.asarray(atoms.types)
    p = np.asarray(atoms.position, dtype=np.float64).copy()
    r = 0.5 * np.asarray(atoms.diameter, dtype=np.float64)
    xlo, xhi = atoms.box[0], atoms.box[1]
    lx = xhi - xlo
    p[:, 0] = np.mod(p[:, 0] - xlo, lx)
    small = np.flatnonzero(t != TYPE_INTRUDER)
    pairs = [tuple(small[q] for q in close_pairs(p[small], lx, 2 * r[small].max(initial=0.0)))]
    for big in np.flatnonzero(t == TYPE_INTRUDER):  # its own reach: no cell of the grains' size
        pairs.append((np.full(len(small), big), small))
    i, j = (np.concatenate(side).astype(np.int64) for side in zip(*pairs, strict=True))
    d = p[i] - p[j]
    d[:, 0] -= lx * np.round(d[:, 0] / lx)
    xi = r[i] + r[j] - np.hypot(d[:, 0], d[:, 1])
    # a dumbbell's own lobes share a nonzero molecule id (0 is LAMMPS's "no molecule")
    mol = np.asarray(atoms.molecule)
    same_body = (mol[i] == mol[j]) & (mol[i] != 0)
    exempt = same_body | ((t[i] == TYPE_WALL) & (t[j] == TYPE_WALL))
    keep = ~exempt & (xi > 0)
    i, j = i[keep], j[keep]
    return i, j, xi[keep] / np.minimum(r[i], r[j])


def close_pairs(xy: np.ndarray, lx: float, cutoff: float):
    """Every pair of points that may lie within `cutoff` of each other, x periodic with
    period `lx` (y not), each pair once: the points binned into cells at least `cutoff`
    wide, each cell paired with itself and four of its neighbours (numpy only: scipy's
    k-d tree costs a third of a second to import at every run's start).

    **Arguments:** `xy` `[M, 2]` positions, x in `[0, lx)`.

    **Returns:** `(a, b)` `[P]` int indices into `xy`, `a != b`, a superset of the close pairs.
    (A stencil of five cells is the usual cell list's half: each neighbouring pair of cells
    once, as LAMMPS's half neighbor lists do.)
    """
    m = len(xy)
    if m < 2 or not cutoff > 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    nx = max(1, int(lx // cutoff))
    y = xy[:, 1] - xy[:, 1].min()
    ny = int(y.max() // cutoff) + 1
    ix = np.minimum((xy[:, 0] * (nx / lx)).astype(np.int64), nx - 1)
    iy = (y // cutoff).astype(np.int64)
    order = np.argsort(iy * nx + ix, kind="stable")
    first = np.searchsorted((iy * nx + ix)[order], np.arange(nx * ny + 1))
    found = []
    for dx, dy in ((0, 0), (1, 0), (-1, 1), (0, 1), (1, 1)):
        jx, jy = (ix + dx) % nx, iy + dy
        inside = jy < ny
        cell = np.where(inside, jy * nx + jx, 0)
        count = np.where(inside, first[cell + 1] - first[cell], 0)
        a = np.repeat(np.arange(m), count)
        start = np.repeat(first[cell] - np.cumsum(count) + count, count)
        b = order[start + np.arange(len(a))]
        found.append((a, b))
        if (dx, dy) == (0, 0):  # a cell meets itself: each pair in both orders
            found[-1] = (a[a < b], b[a < b])
    a, b = (np.concatenate(side) for side in zip(*found, strict=True))
    if nx >= 3:  # the five cells are distinct: each pair was found once
        return a, b
    # with 1-2 cells across x the neighbours wrap onto each other: each pair once
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = np.unique(lo[lo != hi] * m + hi[lo != hi])
    return key // m, key % m


def insertion_height(lx: float, h: float, phi: float, insert_phi: float,
                     intruder_diameter: float) -> float:
    """Wall position of the taller channel in which insertion at `insert_phi` puts the grain
    area that fills the channel of walls at `+-h` to `phi`."""
    intruder = np.pi / 4 * intruder_diameter**2
    grain_area = phi * (lx * (2 * h - WALL_DIAMETER) - intruder)
    return 0.5 * ((grain_area / insert_phi + intruder) / lx + WALL_DIAMETER)


def protocol_of(spec: PackingSpec | dict):
    """The compression protocol of a spec, or of a resolved config's `[packing]` table."""
    return as_spec(spec).protocol


def generate(spec: PackingSpec | dict, seed: int, progress=None, checkpoint=None):
    """One packing of a spec (or resolved config) with a given seed, without the homogeneity
    check.

    Area fractions up to `packing.insert_phi` are made by random insertion directly; denser
    ones by insertion in a taller channel, then compression and relaxation
    (`compression.compress`).

    **Arguments:** `spec`: a `PackingSpec` or a resolved config dict; `seed`: the insertion's
    random seed (it replaces `spec.seed`: retries use the next ones); `progress`: None or a
    callable taking a message; `checkpoint`: None or a folder where the compression keeps a
    checkpoint to continue from when killed (`compression.compress`).

    **Returns:** `(atoms, report)`.
    """
    from .compression import compress
    from ..core.contact import ContactParams

    spec = as_spec(spec)
    lx, h, phi = spec.lx, spec.h, spec.phi
    diameter, insert_phi = spec.intruder_diameter, spec.insert_phi
    common = dict(dumbbell_fraction=spec.dumbbell_fraction, intruder_diameter=diameter,
                  seed=seed, disk_diameter=spec.disk_diameter, lobe_diameter=spec.lobe_diameter,
                  polydispersity=spec.polydispersity)
    t0 = time.perf_counter()
    if phi <= insert_phi:
        atoms = random_insertion(lx, h, phi, **common)
        return atoms, dict(method="insertion", steps=0,
                           wall_time_s=time.perf_counter() - t0)
    h0 = insertion_height(lx, h, phi, insert_phi, diameter)
    loose = random_insertion(lx, h0, insert_phi, **common)
    insertion_time = time.perf_counter() - t0
    contact = ContactParams(kn=spec.kn, kt=spec.kt, gamma_n=spec.gamma_n, gamma_t=spec.gamma_t)
    atoms, report = compress(loose, h, spec.protocol, contact,
                             areal_density=spec.areal_density, inertia=spec.inertia,
                             progress=progress, checkpoint=checkpoint)
    report.update(method="insertion + compression", insertion_h=h0,
                  insertion_time_s=insertion_time,
                  wall_time_s=time.perf_counter() - t0)
    return atoms, report


def make_packing(spec: PackingSpec | dict, progress=None, use_store: bool = True):
    """The packing a spec (or resolved config) asks for: from the store if it was made before,
    else generated, checked for homogeneity (regenerated with the next seed up to
    `packing.retries` times) and stored.

    **Arguments:** `spec`: a `PackingSpec` (`PackingSpec.from_config`) or a resolved config
    dict; `progress`: None or a callable taking a message; `use_store`: look up and store.

    **Returns:** `(atoms, record)`: the record holds the seed used, the protocol's report and
    the homogeneity check. **Raises:** `PackingError` when no seed gives a homogeneous packing
    (the last attempt is attached).
    """
    from . import homogeneity
    from . import store
    from .compression import PackingError

    spec = as_spec(spec)
    if use_store:
        found = store.lookup(spec)
        if found is not None:
            atoms, record = found
            return atoms, dict(record, from_store=True)
    failures = []
    partial = store.store_folder(spec) if use_store else None
    for attempt in range(spec.retries + 1):
        seed = spec.seed + attempt
        # a compression killed part way (a session cut off, a machine taken away) continues
        # from its checkpoint in the store when the same packing is asked for again
        checkpoint = (None if partial is None
                      else partial / f"{store.packing_key(spec)}.seed{seed}.partial")
        atoms, report = generate(spec, seed, progress, checkpoint)
        check = homogeneity.check(atoms, spec.h, cell=spec.homogeneity_cell,
                                  band=spec.homogeneity_band,
                                  wall_margin=spec.homogeneity_margin,
                                  tolerance=spec.homogeneity_tolerance)
        record = dict(seed=seed, requested_seed=spec.seed, report=report,
                      phi=grain_area_fraction(atoms, spec.h), overlaps=overlaps(atoms),
                      homogeneity=dict(ok=check.ok, within_tolerance=check.within_tolerance,
                                       message=check.message(), phi_region=check.phi_region,
                                       y=check.y, phi_y=check.phi_y, x=check.x,
                                       phi_x=check.phi_x),
                      code_version=_code_version())
        if check.ok:
            if use_store:
                store.save(spec, atoms, record)
            return atoms, dict(record, from_store=False)
        failures.append(f"seed {seed}: {check.message()}")
        if progress is not None:
            progress(f"packing with seed {seed} failed the homogeneity check: "
                     f"{check.message()}")
    raise PackingError("no homogeneous packing within packing.retries = "
                       f"{spec.retries}: " + "; ".join(failures), atoms=atoms, report=record)


def _code_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    from .store import PACKING_VERSION

    try:
        package = version("jaxgran")
    except PackageNotFoundError:
        package = "unknown"
    return f"jaxgran {package}, packing algorithm {PACKING_VERSION}"
