"""Checks of the files a command is given, before anything is built or compiled.

Every foreseeable fault of an input (a config, a LAMMPS data file, a checkpoint, a run or scan
folder) raises `InputError` (or `config.ConfigError`) with a one-line message that names the
file and what is wrong; the command line prints it and exits with status 2
(`jaxgran/cli.py`). The checks here are the ones that need more than one file or more than
parsing: overlapping atoms, a checkpoint that belongs to another config or packing, a scan
folder with a member missing, and the data-file velocities jaxgran will not use.
"""

from __future__ import annotations


from ..core.bodies import AREAL_DENSITY, INERTIA
from ..io.errors import InputError  # noqa: F401  (raised here, and re-exported)


def read_packing(path, config: dict, warn: bool = True):
    """The atoms of a config's `packing.file`, checked for what a run needs beyond the file's
    format (`lammps_data.read_data` checks that): no pair overlapping beyond
    `run.max_overlap` (the run's own guard would stop it at the first chunk, after the
    compilation). Prints `velocity_note` to stderr (with `warn`) when the file's velocities
    are not the ones the run starts from.

    **Returns:** the `AtomData`. **Raises:** `DataFileError` naming the file.
    """
    import sys

    from ..io.lammps_data import read_data

    from ..io.lammps_data import TYPE_INTRUDER, DataFileError

    atoms = read_data(path)
    intruders = int((atoms.types == TYPE_INTRUDER).sum())
    if intruders > 1:
        raise DataFileError(f"{path}: {intruders} atoms of type 3 (intruder); a run has at "
                            "most one")
    check_overlaps(atoms, str(path), config["run"]["max_overlap"])
    if not warn:
        return atoms
    note = velocity_note(atoms, str(path), config["grains"]["areal_density"],
                         config["grains"]["inertia"])
    if note:
        print(note, file=sys.stderr, flush=True)
    return atoms


def check_overlaps(atoms, source: str, limit: float) -> None:
    """Refuse atoms of which two that interact overlap by more than `limit` of the smaller
    radius (the run's `run.max_overlap` guard; the intruder and wall disks never interact).

    **Raises:** `DataFileError` naming `source`, the two atoms and the overlap.
    """
    import numpy as np

    from ..io.lammps_data import TYPE_INTRUDER, TYPE_WALL, DataFileError
    from ..packing import overlap_pairs

    if atoms.n_atoms < 2:
        return
    i, j, rel = overlap_pairs(atoms)
    t = np.asarray(atoms.types)
    kinds = {(int(a), int(b)) for a, b in ((TYPE_INTRUDER, TYPE_WALL), (TYPE_WALL, TYPE_INTRUDER))}
    interacting = np.array([(int(a), int(b)) not in kinds for a, b in zip(t[i], t[j],
                                                                          strict=True)], bool)
    rel = np.where(interacting, rel, 0.0)
    if rel.size == 0 or rel.max() <= limit:
        return
    k = int(np.argmax(rel))
    first, second = sorted((int(atoms.ids[i[k]]), int(atoms.ids[j[k]])))
    raise DataFileError(
        f"{source}: atoms {first} and {second} overlap by "
        f"{100 * rel[k]:.3g}% of the smaller radius ({int(np.sum(rel > limit))} pairs beyond "
        f"run.max_overlap = {100 * limit:g}%); the run would stop at its first step")


def velocity_note(atoms, source: str, areal_density: float = AREAL_DENSITY,
                  inertia: str = INERTIA) -> str:
    """A one-line warning where a file's velocities are not the ones a run starts from.

    `systems.from_atoms` replaces each lobe's velocity and spin by its dumbbell's rigid motion
    (the mass-weighted mean velocity and the spin of the angular momentum) and puts wall disks
    at rest; LAMMPS uses the file's values in its setup forces and keeps a wall's velocity in
    every contact. Differences below 1e-9 of the fastest speed in the file are rounding. (The
    intruder's velocity is `intruder.velocity` in both codes, `jaxgran.lammps.run_lammps`.)

    **Returns:** the warning, or "" when the file's velocities are used as they are.
    """
    import numpy as np

    from ..io.lammps_data import TYPE_LOBE, TYPE_WALL
    from ..io.systems import from_atoms, to_atoms

    t = np.asarray(atoms.types)
    mask = (t == TYPE_LOBE) | (t == TYPE_WALL)
    if not mask.any():
        return ""
    system, state, layout = from_atoms(atoms, areal_density, inertia)
    used = to_atoms(state, system, layout, atoms.box)
    order = np.argsort(np.asarray(atoms.ids))
    radius = 0.5 * np.asarray(atoms.diameter)[order]
    dv = np.hypot(*(used["velocity"] - np.asarray(atoms.velocity)[order]).T)
    dw = np.abs(used["omega"] - np.asarray(atoms.omega)[order]) * radius  # as a rim speed
    diff = np.where(mask[order], np.maximum(dv, dw), 0.0)
    speed = np.hypot(*np.asarray(atoms.velocity).T)
    scale = max(float(speed.max()), float((np.abs(atoms.omega) * 0.5 * atoms.diameter).max()))
    off = diff > 1e-9 * scale
    if not off.any():
        return ""
    lobes = int(np.sum(off & (t[order] == TYPE_LOBE)))
    walls = int(np.sum(off & (t[order] == TYPE_WALL)))
    return (f"warning: {source}: the velocities of {int(off.sum())} atoms ({lobes} dumbbell "
            f"lobes, {walls} wall disks) are not used (largest difference {diff.max():.3g} m/s "
            "of velocity or rim speed): a run starts lobes with their dumbbell's rigid motion "
            "and walls at rest, while LAMMPS would use the file's values")


def config_fingerprint(config: dict) -> str:
    """A short hash of everything in a resolved config that decides a run's trajectory and
    its analyses: every table but `[output]`, without `packing.file` and `packing.store`
    (where the packing was read from; a resumed run reads its own copy) and without
    `packing.relax` when it is the default. Stored in a
    checkpoint, so that `resume` can refuse a checkpoint of another config."""
    import hashlib

    from ..packing.compression import Protocol
    from .config import dumps

    kept = {table: dict(keys) for table, keys in config.items() if table != "output"}
    for key in ("file", "store"):
        kept.get("packing", {}).pop(key, None)
    # `packing.relax` at its default is left out, so that the checkpoints of runs made before
    # the key existed keep their fingerprint
    if kept.get("packing", {}).get("relax") == Protocol.relax:
        del kept["packing"]["relax"]
    return hashlib.sha256(dumps(kept).encode()).hexdigest()[:16]


def check_checkpoint(folder, config: dict) -> None:
    """Refuse a run folder's `checkpoint.npz` that cannot be resumed with its `config.toml`
    and `packing.data`: unreadable, written by a run of another config (checkpoints carry
    `config_fingerprint`; older ones without it are only checked for their size), for a
    packing of another size, or past the run's end.

    **Raises:** `InputError` naming the checkpoint.
    """
    import json
    from pathlib import Path

    import numpy as np

    from .experiment import step_count
    from ..io.lammps_data import TYPE_DISK, TYPE_LOBE, read_data

    path = Path(folder) / "checkpoint.npz"
    try:
        with np.load(path) as data:
            info = json.loads(str(data["info"]))
    except Exception as err:  # noqa: BLE001 - zip, pickle, json and key errors all mean one thing
        raise InputError(f"{path} is not a readable checkpoint ({type(err).__name__}: "
                         f"{err})") from None
    if info.get("config", config_fingerprint(config)) != config_fingerprint(config):
        raise InputError(f"{path} was written by a run of another config than "
                         f"{Path(folder) / 'config.toml'}; it cannot be resumed here")
    atoms = read_data(Path(folder) / "packing.data")
    grains = int(np.sum(atoms.types == TYPE_DISK) + np.sum(atoms.types == TYPE_LOBE) // 2)
    if info.get("n_grains") != grains:
        raise InputError(f"{path} is of a packing of {info.get('n_grains')} grains, "
                         f"{Path(folder) / 'packing.data'} has {grains}; it cannot be resumed "
                         "here")
    steps = step_count(config)
    if not 0 < int(info.get("steps_done", -1)) < steps:
        raise InputError(f"{path} is at step {info.get('steps_done')}, outside the run's "
                         f"0 to {steps} steps")


def check_plot_folder(folder) -> None:
    """Refuse a folder `jaxgran plot` cannot draw: missing; a scan folder (`scan.csv`) whose
    table or `scan.json` cannot be read, or a member folder it lists that is missing; a run
    folder without its `config.toml`.

    **Raises:** `InputError` naming the folder or file.
    """
    import csv
    import json
    from pathlib import Path

    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such folder")
    if not (folder / "scan.csv").exists():
        if (folder / "timeseries.csv").exists() and not (folder / "config.toml").exists():
            raise InputError(f"{folder} holds a run's timeseries.csv but no config.toml")
        return
    try:
        with open(folder / "scan.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        json.loads((folder / "scan.json").read_text())
    except (OSError, UnicodeDecodeError, csv.Error, ValueError) as err:
        raise InputError(f"{folder} is not a readable scan folder ({err})") from None
    for number, row in enumerate(rows, start=1):
        name = row.get("folder")
        if not name:
            raise InputError(f"{folder / 'scan.csv'}: row {number} names no member folder")
        if not (folder / name).is_dir():
            raise InputError(f"{folder / 'scan.csv'} lists member {name}, which is missing "
                             f"from {folder}")


def atom_count(config: dict) -> int:
    """How many atoms a run of `config` will have, before anything is read or made: the
    `N atoms` line of `packing.file`'s header, else the grains that `system.phi` puts between
    the walls (a dumbbell two atoms, each lobe of it half its area). For choosing the thread
    count (`process.threads.choose_for`); 0 where a file's header does not say."""
    import math
    import re

    path = config["packing"]["file"]
    if path:
        try:
            with open(path) as fh:
                for _, line in zip(range(40), fh, strict=False):
                    found = re.match(r"\s*(\d+)\s+atoms\b", line)
                    if found:
                        return int(found.group(1))
        except (OSError, UnicodeDecodeError):
            return 0  # read_packing says what is wrong with it, in one line
        return 0

    def largest(value):  # a scan config's list: its largest member
        return max(value) if isinstance(value, list) else value

    s, g = config["system"], config["grains"]
    disk = math.pi * largest(g["disk_diameter"]) ** 2 / 4
    dumbbell = 2 * math.pi * largest(g["lobe_diameter"]) ** 2 / 4
    fraction = largest(s["dumbbell_fraction"])
    grains = largest(s["phi"]) * largest(s["lx"]) * 2 * largest(s["h"]) / (
        (1 - fraction) * disk + fraction * dumbbell)
    return int(grains * (1 + fraction))

