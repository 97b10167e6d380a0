"""Observed time series of the intruder's force, read from the files users bring: a CSV with
named columns (`timeseries.csv` of `jaxgran run`, or one written by anything else) or the
output file of LAMMPS's `fix ave/time` (mode scalar).

    series = read_force_series("intruder_force.txt")            # LAMMPS, two value columns
    series = read_force_series("run/timeseries.csv")            # intruder_fx, intruder_fy
    series = read_force_series("data.csv", columns=["Fx"], dt=2e-6)   # steps from a t column

Observed positions come from a LAMMPS text dump (`dump custom`, read by
`trajectory.read_frames`): `read_positions("dump.atoms")` keeps its `id` and `x y` (or
`xu yu`) columns, whatever other columns it has, in any column and row order.

Steps count from the packing the fit starts from (step 0 is the data file's state). A LAMMPS
file's `TimeStep` column is LAMMPS's step counter: if the run that wrote it did not start at
step 0, give `step_offset` (the step of the data file), or `reset_timestep 0` in LAMMPS. The
same holds for a dump's `ITEM: TIMESTEP`.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["ForceSeries", "PositionFrames", "read_force_series", "read_positions"]

#: the force columns a CSV is read with when none are named (those of `timeseries.csv`)
CSV_FORCE_COLUMNS = ("intruder_fx", "intruder_fy")


@dataclasses.dataclass(frozen=True)
class ForceSeries:
    """An observed series: `step [S]` (int, increasing, from the packing's step 0),
    `force [S, C]` (N; C = 1 or 2 components), the `columns` they came from, and the file."""

    step: np.ndarray
    force: np.ndarray
    columns: tuple
    path: str
    components: tuple  # "x", "y": which force components the columns are

    def first(self, steps: int) -> ForceSeries:
        """The samples up to step `steps`."""
        keep = self.step <= steps
        return dataclasses.replace(self, step=self.step[keep], force=self.force[keep])

    @property
    def spacing(self) -> int:
        return int(self.step[1] - self.step[0]) if len(self.step) > 1 else int(self.step[0])


@dataclasses.dataclass(frozen=True)
class PositionFrames:
    """Observed positions: `step [F]` (int, increasing, > 0), `ids [A]` (LAMMPS atom ids,
    sorted), `position [F, A, 2]` (m; x as the file has it, wrapped into the box or not), the
    `columns` they came from and the file."""

    step: np.ndarray
    ids: np.ndarray
    position: np.ndarray
    columns: tuple
    path: str

    def first(self, steps: int) -> PositionFrames:
        """The frames up to step `steps`."""
        keep = self.step <= steps
        return dataclasses.replace(self, step=self.step[keep], position=self.position[keep])


#: the position columns a dump is read with, in order of preference
POSITION_COLUMNS = (("x", "y"), ("xu", "yu"))


def read_positions(path, step_offset: int = 0) -> PositionFrames:
    """The atoms' positions in the LAMMPS text dump `path`, frame by frame.

    **Arguments:** `step_offset`: subtracted from the frames' timesteps (as for the series).

    **Returns:** a `PositionFrames`; a frame at step 0 (the packing itself) is left out.
    **Raises:** `InputError` naming the file and the fault: unreadable, no frames, no `id`
    or no `x y` / `xu yu` columns, atoms that differ between frames or repeat in one,
    non-finite positions, timesteps repeated or before the packing.
    """
    from .trajectory import read_frames

    path = Path(path)
    try:
        frames = read_frames(path, strict=True)
    except OSError as err:
        raise InputError(f"{path}: cannot read the positions dump ({err.strerror})") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: the positions dump is not a text file (not UTF-8)") from None
    except ValueError as err:  # an incomplete frame, a value that is not a number
        fault = str(err).removeprefix(f"{path}: ")
        raise InputError(f"{path}: not a usable LAMMPS text dump ({fault})") from None
    if not frames:
        raise InputError(f"{path}: no dump frames (no 'ITEM: TIMESTEP' ... 'ITEM: ATOMS' "
                         "blocks): the positions dump is empty or not a LAMMPS text dump")
    names = list(frames[0].columns)
    columns = next((c for c in POSITION_COLUMNS if set(c) <= set(names)), None)
    if "id" not in names or columns is None:
        lacking = "'id' column" if "id" not in names else "columns 'x y' (or 'xu yu')"
        raise InputError(f"{path}: the dump has no {lacking} (its columns: "
                         f"{' '.join(names)})")
    step = np.array([f.timestep for f in frames], dtype=np.int64) - int(step_offset)
    ids, position = _frames_by_id(path, frames, columns)
    return _checked_frames(PositionFrames(step, ids, position, columns, str(path)))


def _frames_by_id(path, frames, columns):
    """Ids `[A]` (sorted) and positions `[F, A, 2]` in that order, the same atoms in every
    frame."""
    ids = np.sort(np.asarray(frames[0].columns["id"], np.int64))
    if len(np.unique(ids)) != len(ids):
        raise InputError(f"{path}: atom ids repeat within the frame at step "
                         f"{frames[0].timestep}")
    position = []
    for frame in frames:
        if not set(columns) | {"id"} <= set(frame.columns):
            raise InputError(f"{path}: the frame at step {frame.timestep} lacks the columns "
                             f"id {' '.join(columns)}")
        these = np.asarray(frame.columns["id"], np.int64)
        order = np.argsort(these, kind="stable")
        if not np.array_equal(these[order], ids):
            raise InputError(f"{path}: the frame at step {frame.timestep} holds other atoms "
                             "than the first frame (every frame must hold the same ids)")
        xy = np.stack([np.asarray(frame.columns[c], np.float64) for c in columns], axis=1)
        position.append(xy[order])
    return ids, np.stack(position)


def _checked_frames(frames: PositionFrames) -> PositionFrames:
    if np.any(np.diff(frames.step) <= 0):
        raise InputError(f"{frames.path}: the frames' timesteps must increase (found "
                         f"{frames.step[:6].tolist()}...)")
    if frames.step[0] < 0:
        raise InputError(f"{frames.path}: a frame at timestep {frames.step[0]} is before the "
                         "packing (step 0): give the step offset of the LAMMPS run")
    if not np.all(np.isfinite(frames.position)):
        bad = np.flatnonzero(~np.all(np.isfinite(frames.position), axis=(1, 2)))
        raise InputError(f"{frames.path}: the positions hold NaN or infinite values (the "
                         f"frame at step {frames.step[bad[0]]})")
    keep = frames.step > 0  # step 0 is the packing itself, which the run starts from
    if not np.any(keep):
        raise InputError(f"{frames.path}: no frame after step 0 (the packing itself)")
    return dataclasses.replace(frames, step=frames.step[keep],
                               position=frames.position[keep])


def read_force_series(path, columns=None, dt: float | None = None, step_offset: int = 0,
                      components=None) -> ForceSeries:
    """The force series of `path` (CSV or LAMMPS `fix ave/time`, told apart by a leading `#`).

    **Arguments:**
    - `columns`: the names of the x (and y) force columns; default `intruder_fx, intruder_fy`
      for a CSV, and for a LAMMPS file its value columns when there are one or two.
    - `dt`: the time step, to turn a CSV's `t` column into steps when it has no `step`.
    - `step_offset`: subtracted from the file's steps (a LAMMPS run that started later).
    - `components`: which force components the columns hold (default `x`, then `y`).

    **Returns:** a `ForceSeries`. **Raises:** `InputError` naming the file and the fault.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise InputError(f"{path}: cannot read the target series ({err.strerror})") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: the target series is not a text file (not UTF-8)") from None
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines:
        raise InputError(f"{path}: the target series is empty")
    lammps = lines[0].lstrip().startswith("#")
    names, table = _lammps_table(path, lines) if lammps else _csv_table(path, lines)
    wanted = _force_columns(path, names, columns, lammps=lammps)
    step = _steps(path, names, table, dt) - int(step_offset)
    force = np.stack([table[:, names.index(c)] for c in wanted], axis=1)
    if not np.all(np.isfinite(force)):
        rows = np.flatnonzero(~np.all(np.isfinite(force), axis=1))
        raise InputError(f"{path}: the force columns hold NaN or infinite values (data row "
                         f"{rows[0] + 1}, {len(rows)} rows in all)")
    if components is None and not columns and not lammps:
        # the default CSV columns say which component they are
        components = tuple("x" if c == "intruder_fx" else "y" for c in wanted)
    components = tuple(components or ("x", "y")[: len(wanted)])
    if len(components) != len(wanted) or not set(components) <= {"x", "y"}:
        raise InputError(f"{path}: components {components} do not match the columns {wanted}")
    return _checked(ForceSeries(step, force, tuple(wanted), str(path), components))


def _lammps_table(path, lines):
    """`fix ave/time` mode scalar: comment lines, the last of which names the columns."""
    header = [line for line in lines if line.lstrip().startswith("#")]
    rows = [line.split() for line in lines if not line.lstrip().startswith("#")]
    names = header[-1].lstrip("# \t").split()
    if not names or names[0] != "TimeStep":
        raise InputError(f"{path}: a LAMMPS file's last comment line must name the columns "
                         f"('# TimeStep c_f[1] ...'), found {header[-1]!r}")
    if "Number-of-rows" in names:
        raise InputError(f"{path}: this is fix ave/time mode vector output; write the force "
                         "components as scalars (mode scalar: 'fix ... ave/time 1 1 N "
                         "c_f[1] c_f[2] file ...')")
    return names, _numbers(path, rows, len(names))


def _csv_table(path, lines):
    names = [n.strip() for n in lines[0].split(",")]
    rows = [line.split(",") for line in lines[1:]]
    return names, _numbers(path, rows, len(names))


def _numbers(path, rows, width):
    if not rows:
        raise InputError(f"{path}: no data rows")
    for k, row in enumerate(rows):
        if len(row) != width:
            raise InputError(f"{path}: data row {k + 1} has {len(row)} values, the header "
                             f"names {width} columns")
    try:
        table = np.array([[float(v) for v in row] for row in rows], dtype=np.float64)
    except ValueError as err:
        raise InputError(f"{path}: a value is not a number ({err})") from None
    return table


def _force_columns(path, names, columns, lammps: bool):
    if columns:
        wanted = [c.strip() for c in (columns.split(",") if isinstance(columns, str)
                                      else columns) if c.strip()]
    elif lammps:
        wanted = names[1:]
        if len(wanted) > 2:
            raise InputError(f"{path}: {len(wanted)} value columns ({', '.join(wanted)}): say "
                             "which are the force's x and y with --columns")
    else:
        wanted = [c for c in CSV_FORCE_COLUMNS if c in names]
        if not wanted:
            raise InputError(f"{path}: no column {' or '.join(CSV_FORCE_COLUMNS)}; name the "
                             f"force columns with --columns (the file has {', '.join(names)})")
    if not 1 <= len(wanted) <= 2:
        raise InputError(f"{path}: --columns names {len(wanted)} columns; give the force's x "
                         "column, or its x and y columns")
    missing = [c for c in wanted if c not in names]
    if missing:
        raise InputError(f"{path}: no column {', '.join(missing)} (the file has "
                         f"{', '.join(names)})")
    return wanted


def _steps(path, names, table, dt):
    for name in ("step", "TimeStep"):
        if name in names:
            values = table[:, names.index(name)]
            break
    else:
        if "t" not in names:
            raise InputError(f"{path}: no 'step' or 't' column to place the samples in time")
        if not dt:
            raise InputError(f"{path}: the series gives times ('t'), not steps: the time step "
                             "run.dt is needed to place them")
        values = table[:, names.index("t")] / dt
    if not np.all(np.isfinite(values)):
        raise InputError(f"{path}: the step or time column holds NaN or infinite values")
    steps = np.rint(values)
    if np.max(np.abs(steps - values)) > 1e-6 * max(1.0, float(np.max(np.abs(values)))):
        raise InputError(f"{path}: the sample times are not whole numbers of steps"
                         + (f" of dt = {dt:g} s" if dt else ""))
    return steps.astype(np.int64)


def _checked(series: ForceSeries) -> ForceSeries:
    step = series.step
    keep = step > 0  # step 0 is the packing itself: the forces before any motion
    step, force = step[keep], series.force[keep]
    if len(step) < 2:
        raise InputError(f"{series.path}: fewer than two samples after step 0")
    spacing = np.diff(step)
    if np.any(spacing != spacing[0]) or spacing[0] <= 0:
        raise InputError(f"{series.path}: the samples must be evenly spaced in steps "
                         f"(found spacings {sorted(set(spacing.tolist()))[:5]})")
    if step[0] % spacing[0]:
        raise InputError(f"{series.path}: the first sample (step {step[0]}) is not a multiple "
                         f"of the spacing ({spacing[0]} steps)")
    if math.isclose(float(np.max(np.abs(force))), 0.0):
        raise InputError(f"{series.path}: the force is zero at every sample: nothing to fit")
    return dataclasses.replace(series, step=step, force=force)
