"""Reading and writing LAMMPS data files (host side, numpy only).

The files use ``atom_style hybrid sphere molecular`` (docs/model.md, LAMMPS atom types). Verified
against LAMMPS
22 Jul 2025 by writing a file here, reading it in ``lmp`` and writing it back with LAMMPS's own
``write_data``:

* ``Atoms`` section: ``atom-ID atom-type x y z diameter density molecule-ID [ix iy iz]``
  (LAMMPS labels the section ``Atoms # hybrid``).
* ``Velocities`` section: ``atom-ID vx vy vz wx wy wz``.

Atom types by kind: 1 disk, 2 dumbbell lobe, 3 intruder, 4 wall disk. The two lobes of a
dumbbell share a nonzero molecule id. Every other atom has molecule id 0, LAMMPS's "no
molecule" (what `create_atoms` gives and `write_data` keeps; any number of atoms may have it),
or an id of its own (files written here give every atom one).

The density column is LAMMPS's 3D density (LAMMPS sets ``mass = 4/3 π r³ ρ`` on reading). We
write ``ρ = 3 ρ_A / (2 d)`` so that LAMMPS's own formula gives the 2D mass ``ρ_A π d²/4``; the
input deck of :mod:`jaxgran.lammps` still applies ``set type * density/disc ρ_A``. On reading,
the density column is ignored: masses follow from the diameters and the areal density.

Floats are written as Python's shortest round-trip repr. LAMMPS's ``write_data`` writes
positions and velocities that way too, but per-atom scalars (diameter, density) with 16
significant digits, so a LAMMPS → jaxgran → LAMMPS round trip is exact for files LAMMPS wrote
(whose diameters already have 16 digits); the density column is recomputed from the diameter
(`tests/test_packing_lammps.py`).
"""

from __future__ import annotations

import dataclasses
import os
import re

import numpy as np

from ..core.constants import AREAL_DENSITY
from . import atomic
from .errors import InputError

__all__ = [
    "KNOWN_TYPES",
    "TYPE_DISK",
    "TYPE_INTRUDER",
    "TYPE_LOBE",
    "TYPE_WALL",
    "AtomData",
    "DataFileError",
    "atom_masses",
    "dumbbell_pairs",
    "lammps_density",
    "read_data",
    "unwrapped_position",
    "validate",
    "write_data",
]

TYPE_DISK, TYPE_LOBE, TYPE_INTRUDER, TYPE_WALL = 1, 2, 3, 4
KNOWN_TYPES = (TYPE_DISK, TYPE_LOBE, TYPE_INTRUDER, TYPE_WALL)
_TYPE_NAMES = {TYPE_DISK: "disk", TYPE_LOBE: "dumbbell lobe", TYPE_INTRUDER: "intruder",
               TYPE_WALL: "wall disk"}


class DataFileError(InputError):
    """A LAMMPS data file (or atoms) that breaks the conventions above; the message names the
    file, the atom or line, and the fault. A `ValueError`, as these errors always were."""


@dataclasses.dataclass(frozen=True)
class AtomData:
    """One row per atom, in the order of `ids` (sorted ascending on read)."""

    ids: np.ndarray        # [N] int64, LAMMPS atom ids
    types: np.ndarray      # [N] int64: 1 disk, 2 dumbbell lobe, 3 intruder, 4 wall disk
    molecule: np.ndarray   # [N] int64: the lobes of a dumbbell share an id; others their own
    position: np.ndarray   # [N, 2] float64 (z is 0 in the file); as in the file (wrapped)
    diameter: np.ndarray   # [N] float64
    velocity: np.ndarray   # [N, 2] float64 (zeros if the file has no Velocities section)
    omega: np.ndarray      # [N] float64, z spin (zeros if no Velocities section)
    box: tuple[float, float, float, float]   # xlo, xhi, ylo, yhi
    image: np.ndarray | None = None  # [N, 2] int64 image flags if present in the file, else None

    @property
    def n_atoms(self) -> int:
        return int(self.ids.shape[0])

    def replace(self, **changes) -> AtomData:
        return dataclasses.replace(self, **changes)


# --------------------------------------------------------------------------------------------
# helpers


def lammps_density(diameter, areal_density: float) -> np.ndarray:
    """The 3D density for the data file: LAMMPS's 4/3 π r³ ρ equals ρ_A π r² for it."""
    d = np.asarray(diameter, dtype=np.float64)
    return 3.0 * float(areal_density) / (2.0 * d)


def atom_masses(atoms: AtomData, areal_density: float) -> np.ndarray:
    """Per-atom 2D masses ρ_A π d²/4 (a lobe's own mass, not its dumbbell's)."""
    d = np.asarray(atoms.diameter, dtype=np.float64)
    return float(areal_density) * np.pi * d * d / 4.0


def unwrapped_position(atoms: AtomData) -> np.ndarray:
    """Positions unwrapped by the image flags (the positions themselves if there are none)."""
    pos = np.asarray(atoms.position, dtype=np.float64)
    if atoms.image is None:
        return pos.copy()
    xlo, xhi, ylo, yhi = atoms.box
    length = np.array([xhi - xlo, yhi - ylo])
    return pos + np.asarray(atoms.image, dtype=np.float64) * length


def dumbbell_pairs(atoms: AtomData) -> np.ndarray:
    """[M, 2] row indices of the two lobes of each dumbbell, by molecule id, then atom id."""
    lobe_rows = np.flatnonzero(np.asarray(atoms.types) == TYPE_LOBE)
    if lobe_rows.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    mol = np.asarray(atoms.molecule)[lobe_rows]
    ids = np.asarray(atoms.ids)[lobe_rows]
    order = np.lexsort((ids, mol))
    rows = lobe_rows[order]
    if rows.size % 2:
        raise DataFileError("odd number of dumbbell lobes (type 2 atoms)")
    pairs = rows.reshape(-1, 2)
    m = np.asarray(atoms.molecule)
    if np.any(m[pairs[:, 0]] != m[pairs[:, 1]]):
        raise DataFileError("dumbbell lobes (type 2) are not in pairs sharing a molecule id")
    return pairs


def validate(atoms: AtomData, source: str = "<AtomData>") -> None:
    """Check the conventions of the module docstring (the README's "LAMMPS data files"); raise
    `DataFileError` naming `source`, the atom and the fault."""
    ids = np.asarray(atoms.ids)
    n = ids.shape[0]
    for name, arr, shape in (
        ("types", atoms.types, (n,)), ("molecule", atoms.molecule, (n,)),
        ("position", atoms.position, (n, 2)), ("diameter", atoms.diameter, (n,)),
        ("velocity", atoms.velocity, (n, 2)), ("omega", atoms.omega, (n,)),
    ):
        if np.shape(arr) != shape:
            raise DataFileError(f"{source}: {name} has shape {np.shape(arr)}, expected {shape}")
    if atoms.image is not None and np.shape(atoms.image) != (n, 2):
        raise DataFileError(f"{source}: image has shape {np.shape(atoms.image)}, expected {(n, 2)}")
    xlo, xhi, ylo, yhi = (float(v) for v in atoms.box)
    if not (xhi > xlo and yhi > ylo):
        raise DataFileError(f"{source}: empty box {atoms.box}")

    uniq, counts = np.unique(ids, return_counts=True)
    if np.any(counts > 1):
        raise DataFileError(f"{source}: atom id {int(uniq[counts > 1][0])} appears more than once")
    if n and ids.min() < 1:
        raise DataFileError(f"{source}: atom id {int(ids.min())} is not positive")

    types = np.asarray(atoms.types)
    bad = ~np.isin(types, KNOWN_TYPES)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise DataFileError(
            f"{source}: atom {int(ids[i])} has unknown atom type {int(types[i])} "
            f"(allowed: 1 disk, 2 dumbbell lobe, 3 intruder, 4 wall disk)")

    d = np.asarray(atoms.diameter, dtype=np.float64)
    bad = ~(np.isfinite(d) & (d > 0))
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise DataFileError(
            f"{source}: atom {int(ids[i])} has diameter {float(d[i])!r}; it must be > 0")
    for name, arr in (("position", atoms.position), ("velocity", atoms.velocity),
                      ("omega", atoms.omega)):
        a = np.asarray(arr, dtype=np.float64).reshape(n, -1)
        bad = ~np.all(np.isfinite(a), axis=1)
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise DataFileError(f"{source}: atom {int(ids[i])} has a non-finite {name}")

    _check_molecules(ids, types, np.asarray(atoms.molecule), source)


def _check_molecules(ids, types, mol, source) -> None:
    """Molecule ids as LAMMPS uses them: 0 is "no molecule", the id of every atom that belongs
    to none (`create_atoms` gives it, `write_data` keeps it), so any number of single atoms
    may have it; a nonzero id is shared by the two lobes of one dumbbell, or held by one
    single atom (files written by jaxgran give every atom an id of its own)."""
    n = ids.shape[0]
    if n and mol.min() < 0:
        i = int(np.argmin(mol))
        raise DataFileError(f"{source}: atom {int(ids[i])} has molecule id {int(mol[i])}; "
                            "molecule ids must be 0 (no molecule) or positive")
    lone = (mol == 0) & (types == TYPE_LOBE)
    if np.any(lone):
        i = int(np.flatnonzero(lone)[0])
        raise DataFileError(
            f"{source}: atom {int(ids[i])} is a dumbbell lobe (type 2) with molecule id 0 (no "
            "molecule); the two lobes of a dumbbell share a nonzero molecule id")
    keep = mol != 0
    ids, types, mol = ids[keep], types[keep], mol[keep]
    n = ids.shape[0]
    order = np.argsort(mol, kind="stable")
    mol_sorted = mol[order]
    starts = np.flatnonzero(np.r_[True, mol_sorted[1:] != mol_sorted[:-1]])
    sizes = np.diff(np.r_[starts, n])
    # every molecule of size 1 must not be a lobe; every molecule of size 2 must be two lobes;
    # nothing else is allowed
    for s, size in zip(starts, sizes, strict=True):
        rows = order[s:s + size]
        rtypes = types[rows]
        m_id = int(mol_sorted[s])
        if size == 1:
            if rtypes[0] == TYPE_LOBE:
                raise DataFileError(
                    f"{source}: atom {int(ids[rows[0]])} is a dumbbell lobe (type 2) but no other "
                    f"atom shares its molecule id {m_id}; lobes must come in pairs")
        elif size == 2 and np.all(rtypes == TYPE_LOBE):
            continue
        else:
            desc = ", ".join(
                f"atom {int(ids[r])} "
                f"({_TYPE_NAMES.get(int(types[r]), 'type ' + str(int(types[r])))})"
                for r in rows[:6])
            if size > 6:
                desc += ", ..."
            raise DataFileError(
                f"{source}: molecule id {m_id} is shared by {size} atoms ({desc}); only the two "
                f"lobes (type 2) of one dumbbell may share a molecule id")


# --------------------------------------------------------------------------------------------
# reading

_HEADER_PATTERNS = [
    (re.compile(r"^(\d+)\s+atoms$"), "atoms"),
    (re.compile(r"^(\d+)\s+atom\s+types$"), "atom types"),
    (re.compile(r"^(\S+)\s+(\S+)\s+xlo\s+xhi$"), "x"),
    (re.compile(r"^(\S+)\s+(\S+)\s+ylo\s+yhi$"), "y"),
    (re.compile(r"^(\S+)\s+(\S+)\s+zlo\s+zhi$"), "z"),
    (re.compile(r"^(\S+)\s+(\S+)\s+(\S+)\s+xy\s+xz\s+yz$"), "tilt"),
]


def _is_section_header(line: str) -> bool:
    # data lines of every section start with a number; headers and section names with a letter
    return bool(line) and line[0].isalpha()


def _strip_comment(line: str) -> tuple[str, str]:
    i = line.find("#")
    if i < 0:
        return line.strip(), ""
    return line[:i].strip(), line[i + 1:].strip()


def _parse_table(lines, ncols_allowed, what, path):
    """lines: list of (lineno, text). Returns an [n, ncol] array of str."""
    if not lines:
        return np.zeros((0, ncols_allowed[0]), dtype=str)
    ncol = len(lines[0][1].split())
    if ncol not in ncols_allowed:
        raise DataFileError(
            f"{path}: line {lines[0][0]}: {what} line has {ncol} columns, expected "
            f"{' or '.join(str(c) for c in ncols_allowed)}")
    rows = []
    for lineno, text in lines:
        toks = text.split()
        if len(toks) != ncol:
            raise DataFileError(f"{path}: line {lineno}: {what} line has {len(toks)} columns, "
                             f"expected {ncol} like the first line of the section")
        rows.append(toks)
    return np.array(rows, dtype=str)


def _to_int(col, what, path):
    try:
        return col.astype(np.int64)
    except ValueError:
        # e.g. "1.0": accept integral floats, reject the rest
        f = col.astype(np.float64)
        if np.any(f != np.round(f)):
            raise DataFileError(f"{path}: non-integer value in {what}") from None
        return f.astype(np.int64)


def _to_float(col, what, path):
    try:
        return np.array([float(v) for v in col], dtype=np.float64)
    except ValueError as e:
        raise DataFileError(f"{path}: bad number in {what}: {e}") from None


def read_data(path) -> AtomData:
    """Read a LAMMPS data file in ``atom_style hybrid sphere molecular``.

    Accepts the files LAMMPS's own ``write_data`` produces (``Masses`` sections, ``Bonds``-less
    files, extra header lines such as ``0 bonds``, image flags, ``Atoms # hybrid`` comments).
    Rows are sorted by atom id. Molecule id 0 (LAMMPS's "no molecule") is accepted for every
    atom but a lobe. Raises `DataFileError` (a ValueError) naming the file, the atom and the
    fault.
    """
    path = os.fspath(path)
    try:
        with open(path) as fh:
            raw = fh.read().splitlines()
    except FileNotFoundError:
        raise DataFileError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise DataFileError(f"{path}: cannot be read as a text file ({err})") from None

    header = {}
    sections: dict[str, list] = {}
    section_hint: dict[str, str] = {}
    current = None
    # first line is the title, always skipped
    for lineno, line in enumerate(raw[1:], start=2):
        text, comment = _strip_comment(line)
        if not text:
            continue
        if _is_section_header(text):
            # a header keyword line such as "0 bonds" starts with a digit, so a leading letter
            # means a section name
            name = " ".join(text.split())
            if name in sections:
                raise DataFileError(f"{path}: line {lineno}: section {name!r} appears twice")
            sections[name] = []
            section_hint[name] = comment
            current = name
            continue
        if current is None:
            for pat, key in _HEADER_PATTERNS:
                m = pat.match(" ".join(text.split()))
                if m:
                    header[key] = m.groups()
                    break
            # other header lines ("0 bonds", "1 extra bond per atom", ...) are ignored
            continue
        sections[current].append((lineno, text))

    if "atoms" not in header:
        raise DataFileError(f"{path}: no 'N atoms' line in the header")
    natoms = int(header["atoms"][0])
    if "tilt" in header and any(float(v) != 0.0 for v in header["tilt"]):
        raise DataFileError(f"{path}: triclinic boxes are not supported")
    for key in ("x", "y"):
        if key not in header:
            raise DataFileError(f"{path}: no '{key}lo {key}hi' line in the header")
    xlo, xhi = (float(v) for v in header["x"])
    ylo, yhi = (float(v) for v in header["y"])
    if "atom types" in header:
        ntypes = int(header["atom types"][0])
        if ntypes > max(KNOWN_TYPES):
            # allowed as long as no atom uses a type beyond 4; checked per atom below
            pass

    if "Atoms" not in sections:
        if natoms == 0:
            sections["Atoms"] = []
        else:
            raise DataFileError(f"{path}: no Atoms section")
    hint = section_hint.get("Atoms", "")
    if hint:
        words = hint.split()
        if words[0] != "hybrid" or (len(words) > 1 and words[1:] != ["sphere", "molecular"]):
            raise DataFileError(
                f"{path}: Atoms section is for atom style {hint!r}; expected 'hybrid sphere "
                "molecular' (columns: id type x y z diameter density molecule [ix iy iz])")

    table = _parse_table(sections["Atoms"], (8, 11), "Atoms", path)
    if table.shape[0] != natoms:
        raise DataFileError(f"{path}: header says {natoms} atoms but the Atoms section has "
                         f"{table.shape[0]} lines")
    ids = _to_int(table[:, 0], "atom ids", path)
    types = _to_int(table[:, 1], "atom types", path)
    xyz = np.stack([_to_float(table[:, c], "Atoms coordinates", path) for c in (2, 3, 4)], axis=1)
    diameter = _to_float(table[:, 5], "Atoms diameters", path)
    molecule = _to_int(table[:, 7], "molecule ids", path)
    image = None
    if table.shape[1] == 11:
        image3 = np.stack([_to_int(table[:, c], "image flags", path) for c in (8, 9, 10)], axis=1)
        image = image3[:, :2].copy()

    bad = xyz[:, 2] != 0.0
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise DataFileError(
            f"{path}: atom {int(ids[i])} has z = {float(xyz[i, 2])!r}; a 2D file needs z = 0")

    order = np.argsort(ids, kind="stable")
    ids = ids[order]
    types = types[order]
    position = xyz[order, :2].copy()
    diameter = diameter[order]
    molecule = molecule[order]
    if image is not None:
        image = image[order]

    velocity = np.zeros((natoms, 2))
    omega = np.zeros(natoms)
    if "Velocities" in sections:
        vt = _parse_table(sections["Velocities"], (7,), "Velocities", path)
        if vt.shape[0] != natoms:
            raise DataFileError(f"{path}: header says {natoms} atoms but the Velocities "
                                f"section has {vt.shape[0]} lines")
        vids = _to_int(vt[:, 0], "Velocities atom ids", path)
        vals = np.stack([_to_float(vt[:, c], "Velocities", path) for c in range(1, 7)], axis=1)
        vorder = np.argsort(vids, kind="stable")
        vids = vids[vorder]
        vals = vals[vorder]
        if not np.array_equal(vids, ids):
            missing = np.setdiff1d(ids, vids)
            extra = np.setdiff1d(vids, ids)
            what = (f"atom {int(missing[0])} has no Velocities line" if missing.size else
                    f"Velocities line for atom {int(extra[0])}, which is not in Atoms" if extra.size
                    else "an atom id appears twice in Velocities")
            raise DataFileError(f"{path}: {what}")
        velocity = vals[:, 0:2].copy()
        omega = vals[:, 5].copy()
        bad = (vals[:, 2] != 0.0) | (vals[:, 3] != 0.0) | (vals[:, 4] != 0.0)
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise DataFileError(f"{path}: atom {int(ids[i])} has a nonzero vz, wx or wy; a 2D file "
                             "needs only vx vy wz")

    atoms = AtomData(ids=ids, types=types, molecule=molecule, position=position,
                     diameter=diameter, velocity=velocity, omega=omega,
                     box=(xlo, xhi, ylo, yhi), image=image)
    validate(atoms, path)
    return atoms


# --------------------------------------------------------------------------------------------
# writing


def _fmt(values) -> list[str]:
    return [repr(float(v)) for v in np.asarray(values, dtype=np.float64).ravel().tolist()]


def lobe_images(atoms: AtomData) -> np.ndarray:
    """Image flags with each dumbbell's second lobe shifted next to its first lobe.

    LAMMPS builds rigid bodies from unwrapped coordinates; a dumbbell whose lobes sit on
    opposite sides of a periodic boundary with equal image flags would span the box.
    """
    n = atoms.n_atoms
    image = (np.zeros((n, 2), dtype=np.int64) if atoms.image is None
             else np.array(atoms.image, dtype=np.int64))
    pairs = dumbbell_pairs(atoms)
    if pairs.size:
        xlo, xhi, ylo, yhi = atoms.box
        length = np.array([xhi - xlo, yhi - ylo])
        unwrapped = np.asarray(atoms.position, dtype=np.float64) + image * length
        d = unwrapped[pairs[:, 1]] - unwrapped[pairs[:, 0]]
        shift = np.round(d / length).astype(np.int64)
        image[pairs[:, 1]] -= shift
    return image


def write_data(path, atoms: AtomData, areal_density: float = AREAL_DENSITY,
               title: str = "jaxgran packing (atom_style hybrid sphere molecular)") -> None:
    """Write `atoms` as a LAMMPS data file for ``atom_style hybrid sphere molecular``.

    Image flags are always written (zeros where `atoms.image` is None), with each dumbbell's
    second lobe given the image flags that put it next to its first lobe. The z box bounds are
    -0.5 0.5; z, vz, wx, wy are 0.
    """
    path = os.fspath(path)
    validate(atoms, f"write_data({path!r})")
    n = atoms.n_atoms
    xlo, xhi, ylo, yhi = (float(v) for v in atoms.box)
    title = " ".join(str(title).splitlines()) or "jaxgran"
    image = lobe_images(atoms)

    ids = np.asarray(atoms.ids, dtype=np.int64).tolist()
    types = np.asarray(atoms.types, dtype=np.int64).tolist()
    mol = np.asarray(atoms.molecule, dtype=np.int64).tolist()
    pos = np.asarray(atoms.position, dtype=np.float64)
    x = _fmt(pos[:, 0])
    y = _fmt(pos[:, 1])
    d = _fmt(atoms.diameter)
    rho = _fmt(lammps_density(atoms.diameter, areal_density))
    vel = np.asarray(atoms.velocity, dtype=np.float64)
    vx = _fmt(vel[:, 0])
    vy = _fmt(vel[:, 1])
    wz = _fmt(atoms.omega)
    ix = image[:, 0].tolist()
    iy = image[:, 1].tolist()

    out = [title, "", f"{n} atoms", f"{max(KNOWN_TYPES)} atom types", "",
           f"{xlo!r} {xhi!r} xlo xhi", f"{ylo!r} {yhi!r} ylo yhi", "-0.5 0.5 zlo zhi", "",
           "Atoms # hybrid", ""]
    out.extend(f"{ids[i]} {types[i]} {x[i]} {y[i]} 0 {d[i]} {rho[i]} {mol[i]} {ix[i]} {iy[i]} 0"
               for i in range(n))
    out.extend(["", "Velocities", ""])
    out.extend(f"{ids[i]} {vx[i]} {vy[i]} 0 0 0 {wz[i]}" for i in range(n))
    out.append("")
    atomic.write_text(os.path.abspath(path), "\n".join(out))
