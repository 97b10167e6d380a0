"""Trajectory frames in LAMMPS's text dump format (``dump custom``), for OVITO
(docs/observables.md, output files).

A frame is what LAMMPS's ``dump custom ... sort id`` writes::

    ITEM: TIMESTEP
    1000
    ITEM: NUMBER OF ATOMS
    445
    ITEM: BOX BOUNDS pp ff pp
    -0.1 0.1
    -0.11 0.11
    -0.5 0.5
    ITEM: ATOMS id type mol x y z ix radius vx vy vz fx fy fz omegaz tqz c_stress[1] ...
    1 1 1 -0.0991 -0.0862 0 0 0.005 ...

x is periodic (``pp``), y is bounded by the walls (``ff``, LAMMPS's ``boundary p f p``), z is
the dummy third axis of a 2D LAMMPS run (``pp``, bounds ``-0.5 0.5`` as LAMMPS's 2D data files
have them). One row per atom, sorted by id: disks (type 1), dumbbell lobes (type 2, the two
lobes of a dumbbell share their ``mol``), the intruder (type 3) and the wall disks (type 4):
the atom ids and types of the LAMMPS data file the system came from (`systems.Layout`).

Columns and how OVITO maps them. OVITO's ``LAMMPSTextDumpImporter::
generateAutomaticColumnMapping`` (``src/ovito/particles/import/lammps/
LAMMPSTextDumpImporter.cpp``; read in the OVITO 3.x sources, e.g. the mirror hheei/ovito at
4a0bf24c, and the same table in an older 3.x mirror, CHN-beta/ovito at 067f918c) maps these names,
case-insensitively, to standard particle properties:

| column | OVITO property | here |
|---|---|---|
| `id` | Particle Identifier | LAMMPS atom id |
| `type` | Particle Type | 1 disk, 2 lobe, 3 intruder, 4 wall |
| `mol` | Molecule Identifier | body id (a dumbbell's two lobes share it) |
| `x`, `y`, `z` (or `xu`...) | Position | x wrapped into the box, z = 0 |
| `ix` | Periodic Image (X) | image flag of the wrapped x |
| `radius` (`diameter` is halved) | Radius | |
| `vx`, `vy`, `vz` | Velocity | full-step velocity after the step |
| `fx`, `fy`, `fz` | Force | contact force of the last evaluation |
| `omegaz` | Angular Velocity (Z) | spin (lobes: their body's) |
| `tqz` | Torque (Z) | contact torque of the last evaluation (intruder: 0) |
| `c_stress[1]`, `[2]`, `[4]` | Stress Tensor XX, YY, XY | see below |

(also `mass` -> Mass, `q`, `mux`..., `c_orient[1..4]`; recent versions further map any column
named like a standard property, e.g. `StressTensor.XX`; every other column, e.g. `v_sigma`,
becomes a user property of that name.) OVITO flags the cell as 2D when no column maps to
Position.Z: write with ``z=False`` for that; the default keeps ``z`` (and ``vz``, ``fz``),
as LAMMPS's own dumps of 2D runs do. The boundary flags give OVITO's periodicity
(``pp`` = periodic), and ``ITEM: TIME`` its "Time" attribute. Checked with the `ovito` Python
module 3.17.2 (`tests/test_trajectory.py::test_ovito_maps_the_columns`, skipped when `ovito`
is not installed): every column above lands in the property `OVITO_PROPERTIES` names,
`v_sigma` in a user property, pbc = (True, False, True), 2D iff ``z=False``.

Stress columns. ``c_stress[1]``, ``c_stress[2]``, ``c_stress[4]`` are exactly the columns
``compute stress all stress/atom NULL pair`` gives a LAMMPS dump (xx, yy, xy; LAMMPS's units of
stress x area, N m, negative in compression; `stress.per_particle_virial`), so a jaxgran dump
and a LAMMPS dump of the same run agree column by column (checked in
``tests/test_trajectory.py``: LAMMPS writes a dump with these very column names, and the
frame built here from the jaxgran state at the same step matches it). ``v_sigma`` is the
scalar stress of docs/observables.md, ``sigma_i = -(S_xx + S_yy)/(2 pi r_i^2)`` (N/m, positive
in compression), what LAMMPS dumps for
``variable sigma atom -(c_stress[1]+c_stress[2])/(2*PI*radius*radius)``.

Writing. Floats are written as shortest round-trip decimals (a frame read back is bit-exact).
`TrajectoryWriter` appends each frame to one file with a single ``os.write`` of the whole
frame (no user-space buffer): a run killed between frames leaves only whole frames; one killed
inside
that ``write`` can leave a partial last frame, which `TrajectoryWriter` cuts off when it
reopens the file (and `read_frames` skips). A path containing ``*`` writes one file per frame
(``*`` replaced by the timestep, LAMMPS's convention, which OVITO opens as a file sequence),
each written to a temporary file and renamed into place, so a frame file is whole or absent.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable

import numpy as np

from . import atomic
from .lammps_data import TYPE_DISK, TYPE_INTRUDER, TYPE_LOBE, TYPE_WALL, AtomData
from ..core.state import State, System
from .systems import Layout

__all__ = [
    "OVITO_PROPERTIES",
    "Frame",
    "TrajectoryWriter",
    "frame_from_state",
    "format_frame",
    "molecule_ids",
    "columns_by_id",
    "read_frames",
    "write_frame",
]

#: the standard OVITO particle property each of our columns is mapped to by OVITO's LAMMPS
#: dump importer (`(property, component)`; component None for scalars)
OVITO_PROPERTIES = {
    "id": ("Particle Identifier", None), "type": ("Particle Type", None),
    "mol": ("Molecule Identifier", None),
    "x": ("Position", 0), "y": ("Position", 1), "z": ("Position", 2),
    "ix": ("Periodic Image", 0), "radius": ("Radius", None),
    "vx": ("Velocity", 0), "vy": ("Velocity", 1), "vz": ("Velocity", 2),
    "fx": ("Force", 0), "fy": ("Force", 1), "fz": ("Force", 2),
    "omegaz": ("Angular Velocity", 2), "tqz": ("Torque", 2),
    "c_stress[1]": ("Stress Tensor", 0), "c_stress[2]": ("Stress Tensor", 1),
    "c_stress[4]": ("Stress Tensor", 3),
}

#: columns LAMMPS would write as integers
INT_COLUMNS = frozenset({"id", "type", "mol", "ix", "iy", "iz"})

#: the stress columns (LAMMPS `compute stress all stress/atom NULL pair`) and the tensor entry
#: each one holds
STRESS_COLUMNS = {"c_stress[1]": (0, 0), "c_stress[2]": (1, 1), "c_stress[4]": (0, 1)}


@dataclasses.dataclass
class Frame:
    """One dump frame.

    `columns` maps column names, in file order, to `[N]` arrays (rows sorted by `id`);
    `box` is `((xlo, xhi), (ylo, yhi), (zlo, zhi))`, `boundary` LAMMPS's flags per axis;
    `time` (s), when given, is written as LAMMPS's ``ITEM: TIME`` (``dump_modify time yes``).
    """

    timestep: int
    box: tuple
    columns: dict
    boundary: tuple = ("pp", "ff", "pp")
    time: float | None = None

    @property
    def n_atoms(self) -> int:
        return int(len(next(iter(self.columns.values())))) if self.columns else 0


# --------------------------------------------------------------------------------------------
# building frames


def molecule_ids(layout: Layout, atoms: AtomData | None = None) -> np.ndarray:
    """LAMMPS molecule ids of the particle rows (disks, lobes, walls) of `layout`, `[N]`.

    From `atoms` (the data the system was built from) when given, looked up by atom id;
    otherwise each atom is its own molecule (id = atom id) except that both lobes of a
    dumbbell get the id of their body's first lobe (what `systems.lattice_atoms` writes).
    """
    ids = np.asarray(layout.atom_ids)
    if atoms is not None:
        lookup = dict(zip(np.asarray(atoms.ids).tolist(), np.asarray(atoms.molecule).tolist(),
                          strict=True))
        return np.array([lookup[int(k)] for k in ids], dtype=np.int64)
    mol = ids.astype(np.int64).copy()
    n, nb = layout.n_disks, layout.n_bodies
    first = ids[n:n + 2 * nb:2]
    mol[n:n + 2 * nb] = np.repeat(first, 2)
    return mol


def _intruder_molecule(layout: Layout, atoms: AtomData | None) -> int:
    if atoms is not None:
        k = np.flatnonzero(np.asarray(atoms.ids) == layout.intruder_id)
        if len(k):
            return int(np.asarray(atoms.molecule)[k[0]])
    return int(layout.intruder_id)


def frame_from_state(state: State, system: System, layout: Layout, *, virial=None,
                     lists=None, params=None, dt=None, atoms: AtomData | None = None,
                     box=None, z: bool = True, time: float | None = None) -> Frame:
    """The dump frame of a state: every disk, lobe, wall disk and the intruder.

    **Arguments:**
    - `state`, `system`, `layout`: from `systems.from_atoms` (and a run).
    - `virial`: `stress.per_particle_virial(...)` of this state, to write the stress columns;
      or give `lists`, `params` and `dt` to have it computed here. Without either, the frame
      has no stress columns.
    - `atoms`: the `AtomData` the system came from, for its molecule ids and box (optional).
    - `box`: `(xlo, xhi, ylo, yhi)`; default `atoms.box`, else `x` centred on 0 with length
      `lx` and `y` the system's padded box.
    - `z`: write the dummy `z`, `vz`, `fz` columns (zeros); `False` makes OVITO treat the cell
      as 2D.
    - `time`: written as ``ITEM: TIME`` when given (e.g. `step * dt`).

    **Returns:** a `Frame` with columns `id type mol x y [z] ix radius vx vy [vz] fx fy [fz]
    omegaz tqz [c_stress[1] c_stress[2] c_stress[4] v_sigma]`, rows sorted by id.
    """
    if virial is None and lists is not None:
        if params is None or dt is None:
            raise ValueError("frame_from_state: give `params` and `dt` with `lists`")
        from ..analysis import stress

        virial = stress.per_particle_virial_jit(state, system, lists, params, dt)
    p = state.particles
    n, nb, nw = layout.n_disks, layout.n_bodies, layout.n_walls
    ids = np.asarray(layout.atom_ids, dtype=np.int64)
    types = np.concatenate([np.full(n, TYPE_DISK), np.full(2 * nb, TYPE_LOBE),
                            np.full(nw, TYPE_WALL)]).astype(np.int64)
    mol = molecule_ids(layout, atoms)
    pos = np.asarray(p.position, dtype=np.float64)
    vel = np.asarray(p.velocity, dtype=np.float64)
    force = np.asarray(p.force, dtype=np.float64)
    spin = np.asarray(p.spin, dtype=np.float64)
    torque = np.asarray(p.torque, dtype=np.float64)
    radius = np.asarray(system.radius, dtype=np.float64)
    s_tensor = None if virial is None else np.asarray(virial["grain"], dtype=np.float64)
    if system.has_intruder:
        ids = np.append(ids, layout.intruder_id)
        types = np.append(types, TYPE_INTRUDER)
        mol = np.append(mol, _intruder_molecule(layout, atoms))
        pos = np.vstack([pos, np.asarray(state.intruder.position)])
        vel = np.vstack([vel, np.asarray(state.intruder.velocity)])
        force = np.vstack([force, np.asarray(state.intruder.force)])
        spin = np.append(spin, 0.0)
        torque = np.append(torque, 0.0)
        radius = np.append(radius, float(system.intruder_radius))
        if s_tensor is not None:
            s_tensor = np.concatenate([s_tensor, np.asarray(virial["intruder"])[None]])
    if box is None:
        if atoms is not None:
            box = atoms.box
        else:
            box = (-0.5 * system.lx, 0.5 * system.lx, system.y_low, system.y_low + system.ly)
    xlo, xhi, ylo, yhi = (float(b) for b in box)
    lx = xhi - xlo
    image = np.floor((pos[:, 0] - xlo) / lx)
    x = pos[:, 0] - image * lx
    # round-off can put x on xhi; LAMMPS's box is [xlo, xhi)
    over = x >= xhi
    x = np.where(over, x - lx, x)
    image = np.where(over, image + 1, image)
    zero = np.zeros(len(ids))

    cols = {"id": ids, "type": types, "mol": mol, "x": x, "y": pos[:, 1]}
    if z:
        cols["z"] = zero
    cols["ix"] = image.astype(np.int64)
    cols["radius"] = radius
    cols["vx"], cols["vy"] = vel[:, 0], vel[:, 1]
    if z:
        cols["vz"] = zero
    cols["fx"], cols["fy"] = force[:, 0], force[:, 1]
    if z:
        cols["fz"] = zero
    cols["omegaz"] = spin
    cols["tqz"] = torque
    if s_tensor is not None:
        for name, (a, b) in STRESS_COLUMNS.items():
            cols[name] = s_tensor[:, a, b]
        cols["v_sigma"] = -(s_tensor[:, 0, 0] + s_tensor[:, 1, 1]) / (2 * np.pi * radius**2)
    order = np.argsort(ids, kind="stable")
    cols = {k: np.asarray(v)[order] for k, v in cols.items()}
    return Frame(timestep=int(state.step), box=((xlo, xhi), (ylo, yhi), (-0.5, 0.5)),
                 columns=cols, time=time)


# --------------------------------------------------------------------------------------------
# writing


def format_frame(frame: Frame) -> str:
    """The text of one frame (LAMMPS ``dump custom`` layout, shortest round-trip floats)."""
    names = list(frame.columns)
    if "id" not in frame.columns:
        raise ValueError("a dump frame needs an 'id' column")
    for name in names:
        if not name or any(c.isspace() for c in name):
            raise ValueError(f"dump column names cannot be empty or contain spaces: {name!r}")
    n = frame.n_atoms
    values = []
    fmt = []
    for name in names:
        col = np.asarray(frame.columns[name])
        if col.shape != (n,):
            raise ValueError(f"column {name!r} has shape {col.shape}, expected ({n},)")
        if name in INT_COLUMNS or np.issubdtype(col.dtype, np.integer):
            values.append(col.astype(np.int64).tolist())
            fmt.append("%d")
        else:
            values.append(col.astype(np.float64).tolist())
            fmt.append("%r")
    head = []
    if frame.time is not None:
        head += ["ITEM: TIME", repr(float(frame.time))]
    head += ["ITEM: TIMESTEP", str(int(frame.timestep)), "ITEM: NUMBER OF ATOMS", str(n),
             "ITEM: BOX BOUNDS " + " ".join(frame.boundary)]
    head += [f"{float(lo)!r} {float(hi)!r}" for lo, hi in frame.box]
    head.append("ITEM: ATOMS " + " ".join(names))
    row = " ".join(fmt) + "\n"
    flat = tuple(v for r in zip(*values, strict=True) for v in r)
    return "\n".join(head) + "\n" + (row * n) % flat


def write_frame(path, frame: Frame) -> None:
    """Write one frame to its own file atomically (temporary file in the same folder, then
    renamed over `path`): the file is either the whole frame or absent."""
    atomic.write_text(os.path.abspath(os.fspath(path)), format_frame(frame))


class TrajectoryWriter:
    """Writes frames to one dump file (appended) or to one file per frame (`*` in the path).

    **Arguments:**
    - `path`: the dump file; if it contains `*`, one file per frame with `*` replaced by the
      timestep (e.g. ``frames/dump.*.txt``).
    - `append`: keep the frames already in the file (default); `False` starts it empty.
    - `after_step`: when appending, drop the frames with a timestep above it first (to resume
      a run from a checkpoint at that step without duplicate frames).
    - `fsync`: also `os.fsync` after every frame (survives a power loss, slower).

    A partial last frame (a run killed while writing it) is cut off when the file is reopened.
    Usable as a context manager.
    """

    def __init__(self, path, append: bool = True, after_step: int | None = None,
                 fsync: bool = False):
        self.path = os.fspath(path)
        self.per_frame = "*" in os.path.basename(self.path)
        self.fsync = bool(fsync)
        self.frames_written = 0
        self._fd = None
        if self.per_frame:
            return
        folder = os.path.dirname(os.path.abspath(self.path))
        os.makedirs(folder, exist_ok=True)
        if append and os.path.exists(self.path):
            keep = _whole_frames_end(self.path, after_step)
            with open(self.path, "r+b") as fh:
                fh.truncate(keep)
        elif os.path.exists(self.path):
            os.truncate(self.path, 0)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)

    def write(self, frame: Frame) -> None:
        """Append one frame (or write its own file)."""
        if self.per_frame:
            folder = os.path.dirname(os.path.abspath(self.path))
            os.makedirs(folder, exist_ok=True)
            write_frame(self.path.replace("*", str(int(frame.timestep))), frame)
            self.frames_written += 1
            return
        if self._fd is None:
            raise ValueError("TrajectoryWriter is closed")
        data = memoryview(format_frame(frame).encode())
        while data:  # one write for the whole frame; loop only if the OS writes it in parts
            done = os.write(self._fd, data)
            data = data[done:]
        if self.fsync:
            os.fsync(self._fd)
        self.frames_written += 1

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --------------------------------------------------------------------------------------------
# reading


def _frame_starts(lines: list[str]) -> list[int]:
    """Line indices where frames begin (an ``ITEM: TIME`` right before a TIMESTEP belongs to
    that frame)."""
    starts = []
    for k, ln in enumerate(lines):
        if ln.startswith("ITEM: TIMESTEP"):
            if k >= 2 and lines[k - 2].startswith("ITEM: TIME") and not \
                    lines[k - 2].startswith("ITEM: TIMESTEP"):
                starts.append(k - 2)
            else:
                starts.append(k)
    return starts


def _parse_frame(lines: list[str]) -> Frame | None:
    """One frame from its lines, or None if it is incomplete."""
    time = timestep = natoms = None
    box, boundary, names = [], ("pp", "pp", "pp"), None
    k = 0
    try:
        while k < len(lines):
            ln = lines[k]
            if ln.startswith("ITEM: TIMESTEP"):
                timestep = int(lines[k + 1].split()[0])
                k += 2
            elif ln.startswith("ITEM: TIME"):
                time = float(lines[k + 1].split()[0])
                k += 2
            elif ln.startswith("ITEM: NUMBER OF ATOMS"):
                natoms = int(lines[k + 1])
                k += 2
            elif ln.startswith("ITEM: BOX BOUNDS"):
                flags = ln.split()[3:]
                if len(flags) >= 3:
                    boundary = tuple(flags[-3:])
                box = [tuple(float(v) for v in lines[k + 1 + a].split()[:2]) for a in range(3)]
                k += 4
            elif ln.startswith("ITEM: ATOMS"):
                names = ln.split()[2:]
                k += 1
                break
            else:
                k += 1
    except (IndexError, ValueError):
        return None
    if timestep is None or natoms is None or names is None or len(box) != 3:
        return None
    body = lines[k:k + natoms]
    if len(body) != natoms:
        return None
    tokens = " ".join(body).split()
    if len(tokens) != natoms * len(names):
        return None
    table = np.array(tokens, dtype=np.float64).reshape(natoms, len(names))
    columns = {}
    for c, name in enumerate(names):
        columns[name] = table[:, c].astype(np.int64) if name in INT_COLUMNS else table[:, c]
    return Frame(timestep=timestep, box=tuple(box), columns=columns, boundary=boundary,
                 time=time)


def read_frames(path, strict: bool = False) -> list[Frame]:
    """All frames of a LAMMPS text dump (ours or LAMMPS's own), in file order.

    Integer columns (`id`, `type`, `mol`, `ix`...) come back as int64, others as float64; rows
    in file order. An incomplete last frame (a partial write) is skipped, or raises
    `ValueError` with `strict=True`; an incomplete frame elsewhere always raises.
    """
    with open(path) as fh:
        text = fh.read()
    lines = text.splitlines()
    if text and not text.endswith("\n"):
        lines = lines[:-1]  # a line cut short by an interrupted write
    starts = _frame_starts(lines)
    frames = []
    if not starts:  # an empty file, or no frame in it: zip(strict) below needs one
        return frames
    for a, b in zip(starts, starts[1:] + [len(lines)], strict=True):
        frame = _parse_frame(lines[a:b])
        if frame is None:
            if b != len(lines) or strict:
                raise ValueError(f"{path}: incomplete frame at line {a + 1}")
            continue
        frames.append(frame)
    return frames


def _whole_frames_end(path, after_step: int | None) -> int:
    """Byte offset just past the last whole frame (with timestep <= after_step, if given).

    Streams the file: headers are read, atom lines only counted.
    """
    end = 0
    with open(path, "rb") as fh:
        while True:
            step = natoms = None
            while True:
                ln = fh.readline()
                if not ln.endswith(b"\n"):
                    return end
                try:
                    if ln.startswith(b"ITEM: TIMESTEP"):
                        nxt = fh.readline()
                        if not nxt.endswith(b"\n"):
                            return end
                        step = int(nxt.split()[0])
                    elif ln.startswith(b"ITEM: NUMBER OF ATOMS"):
                        nxt = fh.readline()
                        if not nxt.endswith(b"\n"):
                            return end
                        natoms = int(nxt)
                    elif ln.startswith(b"ITEM: ATOMS"):
                        break
                except (ValueError, IndexError):
                    return end
            if step is None or natoms is None:
                return end
            if after_step is not None and step > after_step:
                return end
            for _ in range(natoms):
                if not fh.readline().endswith(b"\n"):
                    return end
            end = fh.tell()


def columns_by_id(frames: Iterable[Frame], name: str) -> np.ndarray:
    """`[S, N]` values of one column over frames, rows sorted by id in each frame."""
    out = []
    for f in frames:
        order = np.argsort(f.columns["id"], kind="stable")
        out.append(np.asarray(f.columns[name])[order])
    return np.stack(out)


def frame_atoms(frame: Frame) -> AtomData:
    """The atoms of a dump frame (positions, radii, types, molecule ids, velocities), e.g. to
    draw it with `plots.draw_packing` or write it as a data file. Needs the columns `id type
    mol x y radius` (`vx vy omegaz` when present)."""
    c = frame.columns
    missing = [k for k in ("id", "type", "mol", "x", "y", "radius") if k not in c]
    if missing:
        raise ValueError(f"the frame at step {frame.timestep} lacks the columns {missing}")
    n = frame.n_atoms
    zeros = np.zeros(n)
    velocity = np.column_stack([c.get("vx", zeros), c.get("vy", zeros)]).astype(np.float64)
    (xlo, xhi), (ylo, yhi) = frame.box[0], frame.box[1]
    return AtomData(ids=np.asarray(c["id"], np.int64), types=np.asarray(c["type"], np.int64),
                    molecule=np.asarray(c["mol"], np.int64),
                    position=np.column_stack([c["x"], c["y"]]).astype(np.float64),
                    diameter=2.0 * np.asarray(c["radius"], np.float64), velocity=velocity,
                    omega=np.asarray(c.get("omegaz", zeros), np.float64),
                    box=(float(xlo), float(xhi), float(ylo), float(yhi)))
