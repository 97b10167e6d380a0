"""Running the same model in LAMMPS: input deck, subprocess runner, output parsers.

The deck reproduces the model of docs/model.md with LAMMPS's own commands (checked against
LAMMPS 22 Jul 2025, the ``lammps[mpi]`` wheel):

* ``pair_style gran/hertz/history kn kt gamma_n gamma_t mu 1`` (dampflag 1);
* disks: ``fix nve/sphere`` (``disc`` for the 1/2 inertia prefactor, else LAMMPS's 2/5);
* dumbbell lobes: ``fix rigid/small molecule``. rigid/small adds ``SINERTIA = 0.4`` (RIGID's
  ``rigid_const.h``) times m r² for each finite-size sphere atom, in 2D too, and has no option
  for a disc prefactor; for ``inertia="disk"`` the deck passes the body masses, centres of mass,
  disc inertia tensors, velocities and angular momenta through rigid/small's ``infile`` keyword
  (bodies read from the infile skip the principal-moment check);
* walls: ``fix freeze`` (the pair style then uses the other particle's mass for m_eff);
* intruder: ``fix move linear V 0.0 0.0`` (x = x0 + V·(step·dt), v = V from step 1 on; at
  step 0 it has the data file's velocity, which run_lammps sets to V; its spin is never
  integrated);
* ``fix enforce2d`` last: LAMMPS requires it after every fix with its own 2D handling (rigid).

Step 0 forces come from LAMMPS's ``setup``, during which gran/*/history does not update the
shear history (``if (update->setupflag) shearupdate = 0``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Sequence

import numpy as np

from ..core.bodies import AREAL_DENSITY
from .lammps_data import (
    KNOWN_TYPES,
    TYPE_DISK,
    TYPE_INTRUDER,
    TYPE_LOBE,
    TYPE_WALL,
    AtomData,
    atom_masses,
    dumbbell_pairs,
    lobe_images,
    unwrapped_position,
    write_data,
)

__all__ = [
    "DATA_FILE",
    "DUMP_FILE",
    "INTRUDER_FORCE_FILE",
    "RIGID_INFILE",
    "LammpsModel",
    "LammpsResult",
    "input_deck",
    "lammps_available",
    "lammps_command",
    "mpirun_command",
    "parse_dump",
    "parse_intruder_force",
    "parse_loop_time",
    "rigid_infile_text",
    "run_lammps",
]

DATA_FILE = "data.lmp"
DUMP_FILE = "dump.atoms"
INTRUDER_FORCE_FILE = "intruder_force.txt"
RIGID_INFILE = "rigid_bodies.txt"
INPUT_FILE = "in.lmp"
LOG_FILE = "log.lammps"

_BASE_DUMP_COLUMNS = ("id", "type", "xu", "yu", "vx", "vy", "omegaz", "fx", "fy", "tqz")


@dataclasses.dataclass(frozen=True)
class LammpsModel:
    kn: float
    kt: float
    gamma_n: float
    gamma_t: float
    mu: float
    dt: float
    areal_density: float = AREAL_DENSITY
    inertia: str = "sphere"        # "sphere" (2/5, LAMMPS default) or "disk" (1/2)
    intruder_velocity: float = 0.0  # m/s along +x (fix move linear); intruder = type 3 atoms
    skin: float = 0.002
    periodic_y: bool = False       # boundary p p p instead of p f p
    neighbor: str = "multi"        # "multi" (per-collection bins) or "bin"

    def __post_init__(self):
        for name in ("kn", "kt", "gamma_n", "gamma_t", "mu", "dt", "areal_density", "skin",
                     "intruder_velocity"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
                raise ValueError(f"LammpsModel.{name} must be a finite number, got {v!r}")
        for name in ("kn", "kt", "gamma_n", "gamma_t", "mu"):
            if getattr(self, name) < 0:
                raise ValueError(f"LammpsModel.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.mu > 10000.0:
            raise ValueError(f"LammpsModel.mu must be <= 10000 (LAMMPS limit), got {self.mu!r}")
        for name in ("dt", "areal_density", "skin"):
            if getattr(self, name) <= 0:
                raise ValueError(f"LammpsModel.{name} must be > 0, got {getattr(self, name)!r}")
        if self.inertia not in ("sphere", "disk"):
            raise ValueError(
                f"LammpsModel.inertia must be 'sphere' or 'disk', got {self.inertia!r}")
        if self.neighbor not in ("multi", "bin"):
            raise ValueError(
                f"LammpsModel.neighbor must be 'multi' or 'bin', got {self.neighbor!r}")


@dataclasses.dataclass(frozen=True)
class LammpsResult:
    steps: np.ndarray              # [S] steps at which per-atom frames were dumped
    frames: dict                   # name -> [S, N, ...] sorted by atom id (see run_lammps)
    ids: np.ndarray                # [N] atom ids, sorted
    intruder_force: np.ndarray | None  # [n_steps+1, 2] total force on the intruder, steps 0..n
    wall_time_s: float             # wall time of the `run` command ("Loop time of ...")
    log: str
    workdir: str | None = None     # where the files are, if they were kept
    nprocs: int = 1


# --------------------------------------------------------------------------------------------
# finding the executables


def lammps_command() -> str | None:
    """Path of the `lmp` executable: $JAXGRAN_LMP, next to sys.executable, or on PATH."""
    env = os.environ.get("JAXGRAN_LMP")
    if env:
        return env
    here = os.path.join(os.path.dirname(sys.executable), "lmp")
    if os.path.isfile(here) and os.access(here, os.X_OK):
        return here
    return shutil.which("lmp")


def mpirun_command() -> str | None:
    """mpirun/mpiexec of the MPI that `lmp` was built with (the wheel's mpich), else on PATH."""
    env = os.environ.get("JAXGRAN_MPIRUN")
    if env:
        return env
    dirs = [os.path.dirname(sys.executable)]
    lmp = lammps_command()
    if lmp:
        dirs.append(os.path.dirname(os.path.realpath(lmp)))
        dirs.append(os.path.dirname(lmp))
    for d in dirs:
        for name in ("mpirun", "mpiexec"):
            p = os.path.join(d, name)
            if os.path.isfile(p) and os.access(p, os.X_OK):
                return p
    return shutil.which("mpirun") or shutil.which("mpiexec")


@functools.cache
def _probe(lmp: str) -> tuple[bool, str]:
    try:
        proc = subprocess.run([lmp, "-h"], capture_output=True, text=True, timeout=120, check=False,
                              stdin=subprocess.DEVNULL)
    except (OSError, subprocess.SubprocessError) as e:
        return False, f"{lmp} -h failed: {e}"
    out = proc.stdout + proc.stderr
    if proc.returncode != 0 or "Large-scale Atomic/Molecular" not in out:
        return False, f"{lmp} -h exited with {proc.returncode}: {out[-500:]}"
    pkgs = out.split("Installed packages:", 1)[-1].split("List of individual", 1)[0].split()
    missing = [p for p in ("GRANULAR", "RIGID") if p not in pkgs]
    if missing:
        return False, f"{lmp} lacks the LAMMPS package(s) {', '.join(missing)}"
    return True, ""


def lammps_available() -> bool:
    """True if `lmp` is on PATH (or next to sys.executable), starts, and has GRANULAR + RIGID."""
    lmp = lammps_command()
    return bool(lmp) and _probe(lmp)[0]


def lammps_unavailable_reason() -> str:
    lmp = lammps_command()
    if not lmp:
        return ("no `lmp` executable next to sys.executable or on PATH "
                "(pip install 'lammps[mpi]', or set JAXGRAN_LMP)")
    ok, why = _probe(lmp)
    return "" if ok else why


# --------------------------------------------------------------------------------------------
# the input deck


def _g(x: float) -> str:
    return repr(float(x))


def input_deck(model: LammpsModel, data_file: str, n_steps: int, dump_every: int | None, *,
               present_types: Iterable[int] = KNOWN_TYPES,
               dump_file: str = DUMP_FILE,
               intruder_force_file: str | None = INTRUDER_FORCE_FILE,
               rigid_infile: str | None = None,
               extra_dump_columns: Sequence[str] = (),
               extra_commands: Sequence[str] = (),
               post_commands: Sequence[str] = ()) -> str:
    """The LAMMPS input script for `model`.

    present_types: the atom types that have atoms (fixes are only defined for those; LAMMPS
    rejects e.g. rigid/small on an empty group). intruder_force_file: where fix ave/time writes
    the intruder's total force every step from step 0 (None: not written). rigid_infile: a
    rigid/small infile (see :func:`rigid_infile_text`); required for inertia="disk" when there
    are dumbbells. extra_commands go just before ``run``, post_commands after it.
    """
    if int(n_steps) != n_steps or n_steps < 0:
        raise ValueError(f"n_steps must be an integer >= 0, got {n_steps!r}")
    n_steps = int(n_steps)
    if dump_every is not None and (int(dump_every) != dump_every or dump_every < 1):
        raise ValueError(f"dump_every must be an integer >= 1 or None, got {dump_every!r}")
    present = {int(t) for t in present_types}
    has = {t: (t in present) for t in KNOWN_TYPES}
    if has[TYPE_LOBE] and model.inertia == "disk" and rigid_infile is None:
        raise ValueError("inertia='disk' with dumbbells needs a rigid/small infile "
                         "(LAMMPS's rigid/small always uses the sphere prefactor 2/5)")

    L = []
    a = L.append
    a("# LAMMPS input deck written by jaxgran.lammps (the model of docs/model.md)")
    a("units           si")
    a("dimension       2")
    a("atom_style      hybrid sphere molecular")
    a(f"boundary        p {'p' if model.periodic_y else 'f'} p")
    a("newton          on")
    a("atom_modify     map array")
    a("comm_modify     vel yes")
    a(f"read_data       {data_file}")
    # 2D masses m = rho_A pi r^2 (the data file's density column already gives them; this makes
    # them exact whatever a data file's density column says)
    a(f"set             type * density/disc {_g(model.areal_density)}")
    a("")
    a("group           disks type 1")
    a("group           lobes type 2")
    a("group           intruder type 3")
    a("group           walls type 4")
    a("")
    a(f"pair_style      gran/hertz/history {_g(model.kn)} {_g(model.kt)} "
      f"{_g(model.gamma_n)} {_g(model.gamma_t)} {_g(model.mu)} 1")
    a("pair_coeff      * *")
    a("")
    use_multi = model.neighbor == "multi" and has[TYPE_INTRUDER]
    if use_multi:
        # one bin grid per collection: grains (disks, lobes, walls) and the intruder; grain
        # bins are sized by grain-grain cutoffs instead of the intruder's diameter
        a(f"neighbor        {_g(model.skin)} multi")
        a("neigh_modify    collection/type 2 1,2,4 3")
    else:
        a(f"neighbor        {_g(model.skin)} bin")
    a("neigh_modify    delay 0 every 1 check yes")
    # wall disks never interact with each other, nor with the intruder; the lobes of one
    # dumbbell never interact
    a("neigh_modify    exclude type 4 4")
    a("neigh_modify    exclude type 3 4")
    if has[TYPE_LOBE]:
        a("neigh_modify    exclude molecule/intra lobes")
    a("")
    a(f"timestep        {_g(model.dt)}")
    a("")
    if has[TYPE_DISK]:
        a("fix             integrate_disks disks nve/sphere"
          + (" disc" if model.inertia == "disk" else ""))
    if has[TYPE_LOBE]:
        a("fix             integrate_lobes lobes rigid/small molecule"
          + (f" infile {rigid_infile}" if rigid_infile else ""))
    if has[TYPE_INTRUDER]:
        a(f"fix             move_intruder intruder move linear "
          f"{_g(model.intruder_velocity)} 0.0 0.0")
    if has[TYPE_WALL]:
        a("fix             freeze_walls walls freeze")
    a("fix             two_d all enforce2d")
    a("")
    if has[TYPE_INTRUDER] and intruder_force_file:
        a("compute         intruder_force intruder reduce sum fx fy")
        a("fix             intruder_force_out all ave/time 1 1 1 "
          "c_intruder_force[1] c_intruder_force[2] "
          f"file {intruder_force_file} format ' %.17g'")
    if dump_every is not None:
        cols = " ".join(_BASE_DUMP_COLUMNS + tuple(extra_dump_columns))
        a(f"dump            atoms all custom {int(dump_every)} {dump_file} {cols}")
        a("dump_modify     atoms sort id format float %.17g")
    # no temperature in thermo output: a system of rigid bodies alone has dof < 0 for it
    a("thermo_style    custom step atoms cpu")
    a(f"thermo          {max(n_steps, 1)}")
    for c in extra_commands:
        a(str(c))
    a(f"run             {n_steps}")
    for c in post_commands:
        a(str(c))
    a("")
    return "\n".join(L)


def rigid_infile_text(atoms: AtomData, areal_density: float, prefactor: float = 0.5) -> str:
    """A fix rigid/small infile giving each dumbbell its disc inertia (lobe spin `prefactor`).

    One line per body: mol-ID masstotal xcm ycm zcm ixx iyy izz ixy ixz iyz vxcm vycm vzcm
    lx ly lz ixcm iycm izcm (LAMMPS reads vcm and angmom from the file instead of from the
    atoms). The angular momentum is LAMMPS's own sum over atoms, with `prefactor` in place of
    its sphere prefactor.
    """
    pairs = dumbbell_pairs(atoms)
    m = atom_masses(atoms, areal_density)
    # the unwrapped positions LAMMPS sees: the image flags write_data writes
    pos = unwrapped_position(atoms.replace(image=lobe_images(atoms)))
    vel = np.asarray(atoms.velocity, dtype=np.float64)
    om = np.asarray(atoms.omega, dtype=np.float64)
    r = 0.5 * np.asarray(atoms.diameter, dtype=np.float64)
    lines = [f"# rigid/small infile written by jaxgran.lammps: lobe inertia {prefactor!r} m r^2",
             str(len(pairs))]
    mol = np.asarray(atoms.molecule)
    for i, j in pairs:
        mi, mj = m[i], m[j]
        mt = mi + mj
        xcm = (pos[i] * mi + pos[j] * mj) / mt
        vcm = (vel[i] * mi + vel[j] * mj) / mt
        ixx = iyy = izz = ixy = 0.0
        lz = 0.0
        for k, mk in ((i, mi), (j, mj)):
            dx, dy = pos[k] - xcm
            ixx += mk * dy * dy
            iyy += mk * dx * dx
            izz += mk * (dx * dx + dy * dy)
            ixy -= mk * dx * dy
            spin = prefactor * mk * r[k] * r[k]
            ixx += spin
            iyy += spin
            izz += spin
            lz += mk * (dx * vel[k, 1] - dy * vel[k, 0]) + spin * om[k]
        vals = [mt, xcm[0], xcm[1], 0.0, ixx, iyy, izz, ixy, 0.0, 0.0,
                vcm[0], vcm[1], 0.0, 0.0, 0.0, lz]
        lines.append(f"{int(mol[i])} " + " ".join(_g(v) for v in vals) + " 0 0 0")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# parsing


_LOOP_RE = re.compile(r"Loop time of (\S+) on (\d+) procs for (\d+) steps")


def parse_loop_time(log: str) -> float:
    """Wall time of the last `run` from LAMMPS's "Loop time of X on P procs ..." line."""
    hits = _LOOP_RE.findall(log)
    if not hits:
        raise ValueError("no 'Loop time of ...' line in the LAMMPS log")
    return float(hits[-1][0])


def parse_intruder_force(path) -> tuple[np.ndarray, np.ndarray]:
    """Steps [S] and forces [S, 2] from the fix ave/time file."""
    steps, rows = [], []
    with open(path) as fh:
        for line in fh:
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            t = s.split()
            steps.append(int(t[0]))
            rows.append([float(t[1]), float(t[2])])
    return np.array(steps, dtype=np.int64), np.array(rows, dtype=np.float64).reshape(-1, 2)


def parse_dump(path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Parse a sorted `dump custom` file: (steps [S], ids [N], {column: [S, N] array})."""
    with open(path) as fh:
        text = fh.read()
    chunks = text.split("ITEM: TIMESTEP")[1:]
    steps = []
    cols = None
    per_frame = []
    ids0 = None
    for k, chunk in enumerate(chunks):
        lines = chunk.strip("\n").split("\n")
        step = int(lines[0].split()[0])
        i = 1
        natoms = None
        while i < len(lines):
            ln = lines[i]
            if ln.startswith("ITEM: NUMBER OF ATOMS"):
                natoms = int(lines[i + 1])
                i += 2
            elif ln.startswith("ITEM: BOX BOUNDS"):
                i += 4
            elif ln.startswith("ITEM: ATOMS"):
                names = ln.split()[2:]
                if cols is None:
                    cols = names
                elif names != cols:
                    raise ValueError(f"{path}: frame {k} has columns {names}, expected {cols}")
                i += 1
                break
            else:
                i += 1
        if natoms is None or cols is None:
            raise ValueError(f"{path}: frame {k} (step {step}) is incomplete")
        body = lines[i:i + natoms]
        if len(body) != natoms:
            raise ValueError(f"{path}: frame at step {step} has {len(body)} of {natoms} atoms")
        arr = np.array(" ".join(body).split(), dtype=np.float64).reshape(natoms, len(cols))
        ids = arr[:, cols.index("id")].astype(np.int64)
        order = np.argsort(ids, kind="stable")
        arr = arr[order]
        ids = ids[order]
        if ids0 is None:
            ids0 = ids
        elif not np.array_equal(ids, ids0):
            raise ValueError(f"{path}: the atoms changed between frames (step {step})")
        steps.append(step)
        per_frame.append(arr)
    if cols is None:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), {}
    stack = np.stack(per_frame)  # [S, N, C]
    columns = {name: stack[:, :, c] for c, name in enumerate(cols)}
    return np.array(steps, dtype=np.int64), ids0, columns


def _frames_from_columns(columns: dict, extra: Sequence[str]) -> dict:
    frames = {
        "position": np.stack([columns["xu"], columns["yu"]], axis=-1),
        "velocity": np.stack([columns["vx"], columns["vy"]], axis=-1),
        "omega": columns["omegaz"].copy(),
        "force": np.stack([columns["fx"], columns["fy"]], axis=-1),
        "torque": columns["tqz"].copy(),
        "type": columns["type"].astype(np.int64),
    }
    for name in extra:
        frames[name] = columns[name].copy()
    return frames


# --------------------------------------------------------------------------------------------
# running


def _tail(text: str, n: int = 40) -> str:
    return "\n".join(text.splitlines()[-n:])


def run_lammps(atoms: AtomData, model: LammpsModel, n_steps: int,
               dump_every: int | None = None, nprocs: int = 1,
               extra_commands: Sequence[str] = (), workdir=None, timeout: float | None = 3600.0,
               *, extra_dump_columns: Sequence[str] = (), post_commands: Sequence[str] = (),
               record_intruder_force: bool = True, omp_threads: int = 1,
               intruder_at_speed: bool = True) -> LammpsResult:
    """Write `atoms`, run LAMMPS on them for `n_steps`, and parse what it wrote.

    frames (sorted by atom id, one entry per dumped step, step 0 included): "position" [S,N,2]
    (unwrapped xu yu), "velocity" [S,N,2], "omega" [S,N], "force" [S,N,2], "torque" [S,N],
    "type" [S,N], plus each of `extra_dump_columns` [S,N] (any `dump custom` attribute, e.g.
    "mass"). intruder_force: total force on the type-3 atoms after each step 0..n_steps.

    Runs in a fresh temporary directory (removed afterwards) unless `workdir` is given, in
    which case the input, data, log and output files are left there. nprocs > 1 runs
    ``mpirun -np nprocs lmp``; omp_threads > 1 adds ``-sf omp -pk omp N`` (OPENMP styles).
    intruder_at_speed: write the intruder with velocity (V, 0) and no spin, so that the step-0
    forces see it moving (fix move sets v = V only from step 1 on; step 0 uses the file's v).
    Raises RuntimeError with the last 40 lines of the log if LAMMPS
    fails or times out.
    """
    lmp = lammps_command()
    if not lmp:
        raise RuntimeError("LAMMPS is not available: " + lammps_unavailable_reason())
    n_steps = int(n_steps)
    nprocs = int(nprocs)
    if nprocs < 1:
        raise ValueError(f"nprocs must be >= 1, got {nprocs}")
    types = np.asarray(atoms.types)
    n_intruders = int(np.sum(types == TYPE_INTRUDER))
    if n_intruders > 1:
        raise ValueError(f"at most one intruder (type 3 atom) is supported, found {n_intruders}")
    present = sorted({int(t) for t in np.unique(types)})

    if intruder_at_speed and n_intruders:
        vel = np.array(atoms.velocity, dtype=np.float64)
        om = np.array(atoms.omega, dtype=np.float64)
        vel[types == TYPE_INTRUDER] = (model.intruder_velocity, 0.0)
        om[types == TYPE_INTRUDER] = 0.0
        atoms = atoms.replace(velocity=vel, omega=om)

    own_tmp = workdir is None
    wd = tempfile.mkdtemp(prefix="jaxgran_lammps_") if own_tmp else os.fspath(workdir)
    os.makedirs(wd, exist_ok=True)
    try:
        write_data(os.path.join(wd, DATA_FILE), atoms, areal_density=model.areal_density)
        rigid_infile = None
        if model.inertia == "disk" and TYPE_LOBE in present:
            with open(os.path.join(wd, RIGID_INFILE), "w") as fh:
                fh.write(rigid_infile_text(atoms, model.areal_density, 0.5))
            rigid_infile = RIGID_INFILE
        force_file = INTRUDER_FORCE_FILE if (record_intruder_force and n_intruders) else None
        for stale in (DUMP_FILE, INTRUDER_FORCE_FILE, LOG_FILE):
            p = os.path.join(wd, stale)
            if os.path.exists(p):
                os.remove(p)
        deck = input_deck(model, DATA_FILE, n_steps, dump_every, present_types=present,
                          intruder_force_file=force_file, rigid_infile=rigid_infile,
                          extra_dump_columns=extra_dump_columns, extra_commands=extra_commands,
                          post_commands=post_commands)
        with open(os.path.join(wd, INPUT_FILE), "w") as fh:
            fh.write(deck)

        cmd = [lmp, "-in", INPUT_FILE, "-log", LOG_FILE, "-screen", "none", "-nocite"]
        if int(omp_threads) > 1:
            # OPENMP package variants (pair gran/hertz/history/omp, rigid/small/omp, ...)
            cmd += ["-sf", "omp", "-pk", "omp", str(int(omp_threads))]
        if nprocs > 1:
            mpirun = mpirun_command()
            if not mpirun:
                raise RuntimeError("nprocs > 1 needs mpirun/mpiexec (from the lammps[mpi] wheel)")
            cmd = [mpirun, "-np", str(nprocs)] + cmd
        env = dict(os.environ)
        env["OMP_NUM_THREADS"] = str(max(int(omp_threads), 1))
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, cwd=wd, capture_output=True, text=True, timeout=timeout,
                                  check=False, stdin=subprocess.DEVNULL, env=env)
            rc, out = proc.returncode, proc.stdout + proc.stderr
        except subprocess.TimeoutExpired as e:
            so = e.stdout or ""
            rc, out = None, (so.decode(errors="replace") if isinstance(so, bytes) else so)
        elapsed = time.perf_counter() - t0
        log_path = os.path.join(wd, LOG_FILE)
        log = ""
        if os.path.exists(log_path):
            with open(log_path, errors="replace") as fh:
                log = fh.read()
        if rc != 0 or "Loop time of" not in log:
            where = f"in {wd}" if not own_tmp else "(temporary directory removed)"
            what = (f"timed out after {elapsed:.0f} s" if rc is None else
                    f"exited with status {rc}")
            raise RuntimeError(f"LAMMPS {what} {where}; command: {' '.join(cmd)}\n"
                               f"--- last 40 lines of the log ---\n{_tail(log or out)}"
                               + (f"\n--- stdout/stderr ---\n{_tail(out, 20)}" if out.strip()
                                  and log else ""))

        wall = parse_loop_time(log)
        if dump_every is not None:
            steps, ids, columns = parse_dump(os.path.join(wd, DUMP_FILE))
            frames = _frames_from_columns(columns, extra_dump_columns)
        else:
            steps = np.zeros(0, dtype=np.int64)
            ids = np.sort(np.asarray(atoms.ids, dtype=np.int64))
            frames = {}
        intruder_force = None
        if force_file:
            fsteps, forces = parse_intruder_force(os.path.join(wd, force_file))
            if not np.array_equal(fsteps, np.arange(n_steps + 1)):
                raise RuntimeError(f"intruder force file has steps {fsteps[:3]}...{fsteps[-3:]}, "
                                   f"expected 0..{n_steps}")
            intruder_force = forces
        return LammpsResult(steps=steps, frames=frames, ids=ids, intruder_force=intruder_force,
                            wall_time_s=wall, log=log, workdir=None if own_tmp else wd,
                            nprocs=nprocs)
    finally:
        if own_tmp:
            shutil.rmtree(wd, ignore_errors=True)
