"""Building a `System` and its initial `State` from atoms (a LAMMPS data file's content), and a
simple built-in configuration for the default run and for tests.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from ..core import bodies as rigid
from .lammps_data import TYPE_DISK, TYPE_INTRUDER, TYPE_LOBE, TYPE_WALL, AtomData
from ..core.state import Bodies, Intruder, Particles, Springs, State, System
from ..process.precision import require_x64

WALL_DIAMETER = 0.01

#: How `from_atoms` orders the engine's rows within the disks and within the dumbbells:
#: `"spatial"` along a Z-order (Morton) curve over cells two grains wide, `"file"` in the
#: atoms' id order (every version before issue 19's spatial order). Results do not depend on
#: it beyond rounding (the force sums run in another order); speed does, from about 10^5 rows
#: on (docs/model.md, "Row order").
ROW_ORDERS = ("spatial", "file")


@dataclasses.dataclass(frozen=True)
class Layout:
    """Host-side map between LAMMPS atoms and the engine's rows.

    `atom_ids[k]` is the LAMMPS id of particle row `k` (disks, lobes in body order, walls);
    `intruder_id` the intruder's id (or -1); `row_order` how the rows were ordered
    (`ROW_ORDERS`).
    """

    atom_ids: np.ndarray
    intruder_id: int
    n_disks: int
    n_bodies: int
    n_walls: int
    row_order: str = "file"


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """The bits of `v` (`[M]`, below 2^21) moved to the even bit positions of a uint64."""
    v = v.astype(np.uint64) & np.uint64(0x1FFFFF)
    for shift, mask in ((16, 0x0000FFFF0000FFFF), (8, 0x00FF00FF00FF00FF),
                        (4, 0x0F0F0F0F0F0F0F0F), (2, 0x3333333333333333),
                        (1, 0x5555555555555555)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def spatial_order(xy: np.ndarray, x_low: float, lx: float, cell: float) -> np.ndarray:
    """The permutation that puts points along a Z-order curve over square cells.

    Rows whose grains touch then sit close together in memory, so a step's gathers of
    neighbours' positions hit the caches (without it, a packing's insertion order scatters
    them over the whole array). Ties within a cell keep the given order.

    **Arguments:** `xy` `[M, 2]` positions (x wrapped into `[x_low, x_low + lx)` here), `cell`
    the cells' side (m).

    **Returns:** `[M]` int indices into `xy`.
    """
    if len(xy) < 2:
        return np.arange(len(xy))
    x = np.mod(xy[:, 0] - x_low, lx)
    y = xy[:, 1] - np.min(xy[:, 1])
    cell = max(cell, float(max(lx, np.max(y))) / (1 << 21))  # every index fits 21 bits
    key = _spread_bits(np.floor(x / cell)) | (_spread_bits(np.floor(y / cell)) << np.uint64(1))
    return np.argsort(key, kind="stable")


def from_atoms(atoms: AtomData, areal_density: float = rigid.AREAL_DENSITY,
               inertia: str = rigid.INERTIA, intruder_velocity: float = 0.0,
               periodic_y: bool = False, row_order: str = "spatial"):
    """The system, initial state and layout described by a set of atoms.

    **Arguments:**
    - `atoms`: the atoms (types 1 disk, 2 lobe, 3 intruder, 4 wall; lobes paired by molecule).
    - `areal_density`: `rho_A` (kg/m^2); masses are `rho_A pi r^2`.
    - `inertia`: `"disk"` (1/2 m r^2) or `"sphere"` (2/5 m r^2, as LAMMPS's defaults).
    - `intruder_velocity`: `V` (m/s) along +x.
    - `periodic_y`: wrap y too (test boxes without walls).
    - `row_order`: `"spatial"` (disks, and dumbbells by their centres, along a Z-order curve
      over cells two grains wide)
      or `"file"` (id order): see `ROW_ORDERS`. `layout.atom_ids` maps rows to atoms either way.

    **Returns:** `(system, state, layout)`. The state's forces and springs are zero: the first
    call of `simulation.simulate` evaluates the initial forces. **Raises:** `PrecisionError`
    while JAX is in float32 mode (`jaxgran.setup()` first).
    """
    require_x64("from_atoms")
    if inertia not in rigid.INERTIA_PREFACTOR:
        raise ValueError(f"grains.inertia must be 'disk' or 'sphere', got {inertia!r}")
    if row_order not in ROW_ORDERS:
        raise ValueError(f"row_order must be one of {ROW_ORDERS}, got {row_order!r}")
    prefactor = rigid.INERTIA_PREFACTOR[inertia]
    types = np.asarray(atoms.types)
    lx = float(atoms.box[1] - atoms.box[0])
    height = float(atoms.box[3] - atoms.box[2])

    disks = np.flatnonzero(types == TYPE_DISK)
    walls = np.flatnonzero(types == TYPE_WALL)
    intruders = np.flatnonzero(types == TYPE_INTRUDER)
    if len(intruders) > 1:
        raise ValueError(f"at most one intruder (type 3) atom is allowed, found {len(intruders)}")
    lobe_rows = np.flatnonzero(types == TYPE_LOBE)
    order = np.lexsort((atoms.ids[lobe_rows], atoms.molecule[lobe_rows]))
    lobes = lobe_rows[order].reshape(-1, 2) if len(lobe_rows) else np.zeros((0, 2), int)
    n_disks, n_bodies, n_walls = len(disks), len(lobes), len(walls)

    radius_all = 0.5 * np.asarray(atoms.diameter, dtype=np.float64)
    mass_all = areal_density * np.pi * radius_all**2
    position_all = np.asarray(atoms.position, dtype=np.float64).copy()
    velocity_all = np.asarray(atoms.velocity, dtype=np.float64)
    omega_all = np.asarray(atoms.omega, dtype=np.float64)

    # Put the two lobes of a dumbbell in the same periodic image.
    if n_bodies:
        d = position_all[lobes[:, 1]] - position_all[lobes[:, 0]]
        shift = -lx * np.round(d[:, 0] / lx)
        position_all[lobes[:, 1], 0] += shift
        if periodic_y:
            position_all[lobes[:, 1], 1] += -height * np.round(d[:, 1] / height)
    if row_order == "spatial":
        # cells two of the largest grains wide (not the intruder's or the walls' size)
        grains = np.concatenate([disks, lobes.reshape(-1)])
        cell = 2.0 * float(np.max(np.asarray(atoms.diameter)[grains], initial=0.0)) or 1.0
        disks = disks[spatial_order(position_all[disks], atoms.box[0], lx, cell)]
        centres = 0.5 * (position_all[lobes[:, 0]] + position_all[lobes[:, 1]])
        lobes = lobes[spatial_order(centres, atoms.box[0], lx, cell)]

    com, orientation, v_body, w_body, offset, body_mass, body_inertia = rigid.bodies_from_lobes(
        position_all[lobes], velocity_all[lobes], omega_all[lobes], mass_all[lobes],
        radius_all[lobes], prefactor,
    )
    rows = np.concatenate([disks, lobes.reshape(-1), walls]).astype(int)
    radius = radius_all[rows]
    mass = mass_all[rows]
    contact_mass = mass.copy()
    contact_mass[n_disks:n_disks + 2 * n_bodies] = np.repeat(body_mass, 2)
    body = np.arange(len(rows))
    body[n_disks:n_disks + 2 * n_bodies] = n_disks + np.repeat(np.arange(n_bodies), 2)

    if periodic_y:
        y_low, ly = float(atoms.box[2]), height
    else:
        margin = 0.1 * height
        y_low, ly = float(atoms.box[2]) - margin, height + 2 * margin

    has_intruder = len(intruders) == 1
    if has_intruder:
        k = intruders[0]
        intruder_radius, intruder_mass = radius_all[k], mass_all[k]
        origin = position_all[k]
    else:
        intruder_radius, intruder_mass, origin = 0.0, 1.0, np.zeros(2)

    system = System(
        radius=_put(radius),
        mass=_put(mass),
        contact_mass=_put(contact_mass),
        body=_put(body, np.int32),
        disk_inertia=_put(prefactor * mass[:n_disks] * radius[:n_disks] ** 2),
        body_mass=_put(body_mass),
        body_inertia=_put(body_inertia),
        lobe_offset=_put(offset.reshape(n_bodies, 2, 2)),
        intruder_radius=_put(intruder_radius, np.float64),
        intruder_mass=_put(intruder_mass, np.float64),
        lx=lx, ly=ly, y_low=y_low, periodic_y=bool(periodic_y),
        n_disks=n_disks, n_bodies=n_bodies, n_walls=n_walls, has_intruder=has_intruder,
    )

    # Lobe velocities and spins follow from their body (rigid motion); walls are at rest.
    # On the host in numpy, one rounding per operation (as JAX's op-by-op dispatch, which
    # compiled a dozen small programs here); not jitted: XLA's fused program rounds the lobe
    # positions differently (1e-18 m)
    lobe_position, lobe_velocity, _ = rigid.lobe_kinematics(
        *(np.asarray(a, np.float64) for a in (
            com.reshape(n_bodies, 2), orientation.reshape(n_bodies, 2),
            v_body.reshape(n_bodies, 2), w_body.reshape(n_bodies),
            np.asarray(system.lobe_offset))),
    )
    position = position_all[rows].copy()
    velocity = velocity_all[rows].copy()
    spin = omega_all[rows].copy()
    sl = slice(n_disks, n_disks + 2 * n_bodies)
    position[sl] = np.asarray(lobe_position).reshape(-1, 2)
    velocity[sl] = np.asarray(lobe_velocity).reshape(-1, 2)
    spin[sl] = np.repeat(w_body, 2)
    velocity[n_disks + 2 * n_bodies:] = 0.0
    spin[n_disks + 2 * n_bodies:] = 0.0

    n = len(rows)
    state = State(
        particles=Particles(
            position=_put(position), velocity=_put(velocity),
            spin=_put(spin), force=_zeros((n, 2)), torque=_zeros((n,)),
        ),
        bodies=Bodies(
            position=_put(com.reshape(n_bodies, 2)),
            orientation=_put(orientation.reshape(n_bodies, 2)),
            velocity=_put(v_body.reshape(n_bodies, 2)),
            spin=_put(w_body.reshape(n_bodies)),
            force=_zeros((n_bodies, 2)), torque=_zeros((n_bodies,)),
        ),
        intruder=Intruder(
            origin=_put(origin), velocity=_put([intruder_velocity, 0.0]),
            position=_put(origin), force=_zeros(2),
        ),
        springs=Springs(grain=_zeros((0, 0, 2)), intruder=_zeros((0, 2))),
        step=_put(0, np.int64),
    )
    layout = Layout(
        atom_ids=np.asarray(atoms.ids)[rows],
        intruder_id=int(atoms.ids[intruders[0]]) if has_intruder else -1,
        n_disks=n_disks, n_bodies=n_bodies, n_walls=n_walls, row_order=row_order,
    )
    return system, state, layout


def to_atoms(state: State, system: System, layout: Layout, box) -> dict:
    """Per-atom arrays of a state keyed by LAMMPS atom id order (for comparison and output).

    **Returns:** dict with `ids` `[N]` sorted, and `position`, `velocity` `[N, 2]`, `omega`,
    `force` `[N, 2]`, `torque` rows for those ids (intruder included when present).
    """
    p = state.particles
    ids = layout.atom_ids
    pos, vel = np.asarray(p.position), np.asarray(p.velocity)
    spin, force, torque = np.asarray(p.spin), np.asarray(p.force), np.asarray(p.torque)
    if system.has_intruder:
        ids = np.append(ids, layout.intruder_id)
        pos = np.vstack([pos, np.asarray(state.intruder.position)])
        vel = np.vstack([vel, np.asarray(state.intruder.velocity)])
        spin = np.append(spin, 0.0)
        force = np.vstack([force, np.asarray(state.intruder.force)])
        torque = np.append(torque, 0.0)
    order = np.argsort(ids)
    return dict(ids=ids[order], position=pos[order], velocity=vel[order], omega=spin[order],
                force=force[order], torque=torque[order])


def lattice_atoms(lx: float = 0.2, h: float = 0.1,
                  dumbbell_fraction: float = rigid.DUMBBELL_FRACTION,
                  intruder_diameter: float = 0.02, disk_diameter: float = rigid.DISK_DIAMETER,
                  lobe_diameter: float = rigid.LOBE_DIAMETER,
                  polydispersity: float = rigid.POLYDISPERSITY,
                  spacing: float = 1.1, speed: float = 0.0, seed: int = 0,
                  walls: bool = True, intruder: bool = True,
                  intruder_velocity: float = 0.0) -> AtomData:
    """A simple built-in configuration: grains on a triangular lattice between two walls.

    Disks sit on lattice sites (spacing `spacing` x the largest disk diameter); a dumbbell
    replaces two neighbouring sites of a row and lies along the row. Sites near the intruder at
    the origin are left empty, and the grains are shifted along x so that the first grain
    ahead of the intruder is 1 um from its surface. Diameters are uniform in `[1 - p, 1 + p]` x
    nominal; velocities
    are random with standard deviation `speed` (m/s). `walls=False` makes a box periodic in y
    (use with `from_atoms(..., periodic_y=True)`). It is a quick, deterministic start, not the
    paper's packing protocol (that is the packing module's job).
    """
    rng = np.random.default_rng(seed)
    a0 = spacing * disk_diameter * (1 + polydispersity)
    n_cols = max(3, int(np.floor(lx / a0)))
    a = lx / n_cols
    dy = a * np.sqrt(3) / 2
    if walls:
        y_min = -h + 0.5 * WALL_DIAMETER + 0.5 * a
        n_rows = int(np.floor((2 * h - WALL_DIAMETER - a) / dy)) + 1
    else:
        n_rows = max(4, 2 * int(np.floor(h / dy)))
        dy = 2 * h / n_rows
        y_min = -h + 0.5 * dy
    sites = []
    for row in range(n_rows):
        for col in range(n_cols):
            x = -0.5 * lx + (col + 0.5 * (row % 2) + 0.25) * a
            sites.append((x, y_min + row * dy, row, col))
    sites = np.array(sites)
    keep = np.ones(len(sites), bool)
    if intruder:
        clear = 0.5 * intruder_diameter + 0.5 * disk_diameter * (1 + polydispersity) * 1.01
        keep &= np.hypot(sites[:, 0], sites[:, 1]) > clear
    # choose dumbbell pairs: (row, col) with (row, col + 1), both kept
    index = {(int(r), int(c)): k for k, (_, _, r, c) in enumerate(sites) if keep[k]}
    n_sites = int(keep.sum())
    target = int(round(dumbbell_fraction * n_sites / (1 + dumbbell_fraction)))
    used = np.zeros(len(sites), bool)
    pairs = []
    for k in rng.permutation(len(sites)):
        if len(pairs) >= target:
            break
        r, c = int(sites[k, 2]), int(sites[k, 3])
        k2 = index.get((r, c + 1))
        if not keep[k] or used[k] or k2 is None or used[k2]:
            continue
        used[k] = used[k2] = True
        pairs.append((k, k2))

    kinds, pos, diam, mol = [], [], [], []
    def uniform(n, d):
        return d * rng.uniform(1 - polydispersity, 1 + polydispersity, n)

    for k in np.flatnonzero(keep & ~used):
        kinds.append(TYPE_DISK)
        pos.append(sites[k, :2])
        diam.append(uniform(1, disk_diameter)[0])
    for k, k2 in pairs:
        centre = 0.5 * (sites[k, :2] + sites[k2, :2])
        d = uniform(1, lobe_diameter)[0]
        for sign in (+1, -1):
            kinds.append(TYPE_LOBE)
            pos.append(centre + sign * np.array([0.5 * d, 0.0]))
            diam.append(d)
    if intruder and pos:
        # shift the grains along x so that the first grain ahead of the intruder nearly
        # touches it: the drag starts at once instead of after a stretch of empty travel
        p, r = np.array(pos), 0.5 * np.array(diam)
        ahead = (p[:, 0] > 0) & (np.abs(p[:, 1]) < 0.5 * intruder_diameter + r)
        if ahead.any():
            front = p[ahead, 0] - np.sqrt(np.maximum(
                (0.5 * intruder_diameter + r[ahead]) ** 2 - p[ahead, 1] ** 2, 0.0))
            gap = front.min()
            pos = [q - np.array([gap - 1e-6, 0.0]) for q in pos]
    if intruder:
        kinds.append(TYPE_INTRUDER)
        pos.append(np.zeros(2))
        diam.append(intruder_diameter)
    if walls:
        n_wall = int(round(lx / WALL_DIAMETER))
        for y in (-h, h):
            for i in range(n_wall):
                kinds.append(TYPE_WALL)
                pos.append(np.array([-0.5 * lx + (i + 0.5) * lx / n_wall, y]))
                diam.append(WALL_DIAMETER)
    kinds = np.array(kinds)
    n = len(kinds)
    ids = np.arange(1, n + 1)
    mol = ids.copy()
    lobe_rows = np.flatnonzero(kinds == TYPE_LOBE)
    mol[lobe_rows[1::2]] = mol[lobe_rows[0::2]]
    velocity = speed * rng.standard_normal((n, 2))
    omega = np.zeros(n)
    velocity[kinds == TYPE_WALL] = 0.0
    velocity[kinds == TYPE_INTRUDER] = (intruder_velocity, 0.0)
    # a dumbbell starts as a rigid body: both lobes with the same velocity
    velocity[lobe_rows[1::2]] = velocity[lobe_rows[0::2]]
    if walls:
        box = (-0.5 * lx, 0.5 * lx, -h - WALL_DIAMETER, h + WALL_DIAMETER)
    else:
        box = (-0.5 * lx, 0.5 * lx, -h, h)
    return AtomData(ids=ids, types=kinds, molecule=mol, position=np.array(pos),
                    diameter=np.array(diam), velocity=velocity, omega=omega, box=box)


def squeezed_mixture(intruder_velocity: float = 1.0, squeeze_rate: float = 16.0,
                     lx: float = 0.6, h: float = 0.25, intruder_diameter: float = 0.05,
                     seed: int = 0) -> AtomData:
    """The dense-parity configuration: by default ~2 700 grains (half dumbbells) on the
    lattice of a 0.6 m x 0.5 m box (walls at +-h), given a converging flow
    `v_y -= rate * y` (1/s) that squeezes them onto the path of an intruder (D = 0.05 m)
    moving at `intruder_velocity`: many frictional contacts within a few thousand steps. Used
    by the LAMMPS parity test and `benchmarks/parity_chaos.py`; smaller boxes by the fit test
    and the gradients notebook. Lobes of one dumbbell lie along a lattice row (same y), so
    the flow keeps each dumbbell rigid.
    """
    atoms = lattice_atoms(lx=lx, h=h, dumbbell_fraction=0.5,
                          intruder_diameter=intruder_diameter, speed=0.05, seed=seed,
                          spacing=1.0, intruder_velocity=intruder_velocity)
    velocity = atoms.velocity.copy()
    mobile = (atoms.types == TYPE_DISK) | (atoms.types == TYPE_LOBE)
    velocity[mobile, 1] -= squeeze_rate * atoms.position[mobile, 1]
    return atoms.replace(velocity=velocity)


def _put(values, dtype=None):
    """`values` as a device array, through `device_put`: `jnp.asarray` of a host array
    compiles a small copy program for every new shape (a few dozen per system built)."""
    return jax.device_put(np.array(values, dtype=dtype))


def _zeros(shape):
    return _put(np.zeros(shape))
