"""The drag experiment end to end (docs/observables.md): a config in, an output folder out.

    run(config, out_dir)   packing -> state -> segments of `simulate` -> output folder
    resume(out_dir)        continue an interrupted run from its last checkpoint

The run is cut into **segments** of `run.checkpoint_every` steps (the whole run when 0). Each
segment is one `simulation.simulate` call and starts from fresh neighbor lists built from the
state, so a run resumed from the checkpoint written at a segment's end takes exactly the same
decisions as the uninterrupted run: the same lists, chunks and round-off, hence a
bit-identical result on the same machine.

Output folder (docs/observables.md, output files). Every file but two is written whole to a
temporary name and renamed, so a kill at any moment leaves the previous version intact;
`timeseries.csv` and `trajectory.dump` grow by appending whole rows and frames with one write
each (a kill can at worst cut the last one short, and `resume` cuts both back to its
checkpoint):

- `config.toml`: the resolved config;
- `summary.json`: `drag_mean`, `drag_err` (block averaging), `contacts_mean`, `velocity`,
  `travel`, `steps`, `n_grains`, `wall_time_s`, `particle_steps_per_s`, `code_version`,
  `machine` (the CPU, the cores XLA's pool used, platform, jax, native kernels, Python),
  `seed`, ...;
- `timeseries.csv`: `step, t, x_intruder, drag, n_contacts, intruder_fx, intruder_fy,
  intruder_stress, max_overlap, wall_top, wall_bottom` (one row per sample, instantaneous
  values after that step; `max_overlap` is the largest overlap over the smaller radius of any
  pair; `wall_top`, `wall_bottom` the normal force of the grains on each wall per metre of
  wall, N/m, positive outward);
- `drag.png`: drag against intruder travel;
- `samples.npz`: the per-sample analyses (`analysis.SAMPLE_KEYS`: intruder stress, the
  binned stress ahead, angular counts and forces, dumbbell contact types);
- `analysis.json`: their time averages after the transient (`analysis.reduce_samples`:
  `sigma_s` and its profile, `N_ctheta`, `P_theta`, the intruder's stress PDF, contact types);
  `summary.json` repeats `sigma_s`, `sigma_s_err`, `intruder_stress_mean`, `contacts_a_mean`,
  `contacts_b_mean`;
- `fields.npz`: the coarse-grained fields averaged over frames every
  `analysis.fields_every` steps after the transient (`analysis.FieldAverage`);
- `snapshot.npz` and `final.data`: the last state's contact network and particles (the
  force-chain picture; `final.data` is a LAMMPS data file);
- the figures of `figures.run_figures` (`stress_profile.png`, `stress_pdf.png`,
  `angular.png`, `contact_types.png`, `fields.png`, `force_chains.png`);
- `trajectory.dump`: LAMMPS dump frames every `output.dump_every` steps (OVITO);
- `packing.data`: the packing the run started from (LAMMPS data file; `resume` uses it);
- `checkpoint.npz`: everything needed to continue (one file; removed when the run finishes).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from ..io import atomic
from ..io.run_folder import (COLUMNS, LEGACY_ROW_ORDER, RunError,  # noqa: F401
                             append_timeseries, checkpoint_info, load_checkpoint, load_samples,
                             read_timeseries, save_checkpoint, save_samples, write_timeseries)
from ..io.run_folder import columns as _columns
from ..io.run_folder import json_text as _json
from . import config as cfg
from .. import analysis as analysis_mod
from ..core.contact import ContactParams
from .inputs import config_fingerprint
from .specs import RunSettings, analysis_spec, field_spec, run_view
from .specs import contact_params as _contact_params
from ..io.lammps_data import write_data
from ..engine.simulation import SimulationError, simulate
from ..core.state import State, System, replace  # noqa: F401  (experiment.replace: used by callers)
from ..io.systems import from_atoms, to_atoms
from ..io.trajectory import TrajectoryWriter, frame_from_state
from ..report.figures import RUN_FIGURES

ANALYSIS_FILES = ("samples.npz", "analysis.json", "fields.npz", "snapshot.npz", "final.data")
FIGURES = tuple(RUN_FIGURES)


# --------------------------------------------------------------------------------------------
# from a config to a state


def contact_params(config: dict) -> ContactParams:
    """The `ContactParams` of a config (`specs.contact_params`; kept here for its callers)."""
    return _contact_params(config)


def velocity_of(config: dict) -> float:
    v = config["intruder"]["velocity"]
    if isinstance(v, list):
        if len(v) != 1:
            raise cfg.ConfigError(f"intruder.velocity is a list ({v}): a list is a scan "
                                  "(`jaxgran scan`); `jaxgran run` takes one velocity")
        v = v[0]
    return float(v)


def step_count(config: dict) -> int:
    """`run.steps`, or the steps for `intruder.travel` at the intruder's speed, rounded up to
    a multiple of `run.sample_every` (`RunSettings.step_count`)."""
    run = RunSettings.from_config(config)
    if run.steps is not None:
        return int(run.steps)  # no velocity needed (nor checked)
    return run.step_count(velocity_of(config), config["intruder"]["travel"])


def initial_atoms(config: dict, progress=None):
    """The atoms a config starts from: `packing.file` (checked: `inputs.read_packing`), or the
    packing it asks for."""
    path = config["packing"]["file"]
    if path:
        from .inputs import read_packing

        return read_packing(path, config), dict(source=str(path))
    from ..packing import make_packing
    from .specs import packing_spec

    atoms, record = make_packing(packing_spec(config), progress=progress)
    return atoms, dict(source="store" if record.get("from_store") else "generated",
                       seed=record.get("seed"), phi=record.get("phi"),
                       homogeneity=record.get("homogeneity", {}).get("message"))


# --------------------------------------------------------------------------------------------
# guards


def collision_time(system: System, params: ContactParams, speed: float) -> float:
    """Duration of a head-on Hertz collision of the two smallest grains at relative speed
    `speed` (undamped): `m xi'' = -k xi^(3/2)`, `k = kn sqrt(R_eff)`, gives
    `t_c = 3.2145 (m_eff / k)^(2/5) speed^(-1/5)`."""
    r = np.asarray(system.radius)[: system.n_mobile]
    m = np.asarray(system.contact_mass)[: system.n_mobile]
    if r.size == 0:
        return math.inf
    k = int(np.argmin(r))
    r_eff, m_eff = r[k] / 2, m[k] / 2
    stiffness = float(params.kn) * math.sqrt(r_eff)
    return 3.2145 * (m_eff / stiffness) ** 0.4 * max(speed, 1e-3) ** -0.2


def check_time_step(system: System, params: ContactParams, dt: float, speed: float) -> str:
    """Refuse a time step above a fifth of the shortest collision, warn above a twentieth.

    **Returns:** a warning (or ""). **Raises:** `cfg.ConfigError`.
    """
    return _refuse_dt(dt, collision_time(system, params, 2 * speed), 2 * speed)


def check_config(config: dict) -> None:
    """What can be checked of a run's config before anything is built: one velocity, and the
    time step against the shortest collision of the smallest grains the config can make
    (for a `packing.file` the check is repeated on its atoms)."""
    axes = [k for k, v in cfg.scan_axes(config).items()
            if not (k == "intruder.velocity" and len(v) == 1)]
    if axes:
        raise cfg.ConfigError(
            f"{', '.join(axes)} {'is a list' if len(axes) == 1 else 'are lists'}: a list is a "
            "scan (`jaxgran scan`); `jaxgran run` takes one value")
    v = velocity_of(config)
    step_count(config)
    g, s = config["grains"], config["system"]
    d = min(g["disk_diameter"], g["lobe_diameter"]) * (1 - s["polydispersity"])
    mass = 2 * g["areal_density"] * np.pi * d * d / 4  # a lobe counts its dumbbell's mass
    radius = 0.5 * d
    t_c = 3.2145 * (0.5 * mass / (config["contact"]["kn"] * math.sqrt(0.5 * radius))) ** 0.4 \
        * max(2 * v, 1e-3) ** -0.2
    _refuse_dt(RunSettings.from_config(config).dt, t_c, 2 * v)


def _refuse_dt(dt: float, t_c: float, speed: float) -> str:
    if dt > t_c / 5:
        raise cfg.ConfigError(
            f"run.dt = {dt:g} s is too large for the contact stiffness: a collision of the "
            f"smallest grains at {speed:g} m/s lasts {t_c:.3g} s; run.dt must be below "
            f"{t_c / 5:.3g} s (a fifth of it; 1/20 or less is accurate)")
    if dt > t_c / 20:
        return (f"warning: run.dt = {dt:g} s resolves the shortest collision ({t_c:.3g} s) "
                f"with only {t_c / dt:.0f} steps; 20 or more are advised")
    return ""


# --------------------------------------------------------------------------------------------
# files


def _atomic_write(path: Path, text: str | bytes) -> None:
    atomic.write_bytes(path, text.encode() if isinstance(text, str) else text)


def block_error(x, n_blocks: int = 10) -> float:
    """Standard error of the mean of a correlated series by block averaging (`n_blocks`
    contiguous blocks; NaN with fewer than 2 blocks)."""
    x = np.asarray(x, float)
    if len(x) < 2 * n_blocks:
        n_blocks = max(1, len(x) // 2)
    blocks = [b for b in np.array_split(x, n_blocks) if len(b)]
    if len(blocks) < 2:
        return float("nan")
    means = np.array([b.mean() for b in blocks])
    return float(means.std(ddof=1) / np.sqrt(len(means)))


# --------------------------------------------------------------------------------------------
# the run


@dataclasses.dataclass
class Progress:
    """Prints percent, steps per second, time left and the current drag, about every
    `every_s` seconds (printing is host-side, between chunks: it does not slow the run)."""

    total: int
    quiet: bool = False
    every_s: float = 5.0
    start_step: int = 0

    def __post_init__(self):
        self.t0 = time.perf_counter()
        self.last = -math.inf

    def __call__(self, done: int, drag: float):
        now = time.perf_counter()
        if self.quiet or (now - self.last < self.every_s and done < self.total):
            return
        self.last = now
        rate = (done - self.start_step) / max(now - self.t0, 1e-9)
        left = (self.total - done) / rate if rate > 0 else math.inf
        print(f"  {100 * done / self.total:5.1f}%  step {done}/{self.total}  "
              f"{rate:8.0f} steps/s  {left:7.0f} s left  drag {drag:+.4g} N", flush=True)


def averaged(config: dict, samples: dict) -> np.ndarray:
    """Which samples enter the time averages: those after `run.transient` of travel."""
    return RunSettings.from_config(config).after_transient(velocity_of(config),
                                                           samples.get("step", []))


def analyze(config: dict, samples: dict) -> dict:
    """`analysis.reduce_samples` of a run's samples with the config's transient and bins
    (`{}` when the samples hold no analyses, e.g. none yet)."""
    if not len(samples.get("profile_sum", [])):
        return {}
    return analysis_mod.reduce_samples(samples, averaged(config, samples),
                                       analysis_spec(config))


def write_analyses(folder: Path, config: dict, samples: dict, fields=None) -> dict:
    """`samples.npz`, `analysis.json` and `fields.npz` of a run's samples and field frames.

    **Returns:** the `summary.json` keys of the analyses (`analysis.summary_keys`)."""
    if not len(samples.get("profile_sum", [])):
        return {}
    save_samples(folder / "samples.npz", samples)
    reduced = analyze(config, samples)
    _atomic_write(folder / "analysis.json", _json(reduced))
    if fields is not None and fields.frames:
        atomic.save_npz(folder / "fields.npz", fields.contents())
    return analysis_mod.summary_keys(reduced)


def final_atoms(atoms, state: State, system: System, layout):
    """`atoms` (the packing a run started from) with the positions, velocities and spins of
    `state`: the last state as a LAMMPS data file's rows."""
    got = to_atoms(state, system, layout, atoms.box)
    order = np.searchsorted(got["ids"], np.asarray(atoms.ids))
    return atoms.replace(position=got["position"][order], velocity=got["velocity"][order],
                         omega=got["omega"][order], image=None)


def save_network(path: Path, network: dict) -> None:
    """`snapshot.npz`: `analysis.force_network` of a state (for the force-chain picture)."""
    atomic.save_npz(path, network)


def summarize(config: dict, samples: dict, n_grains: int, steps: int, wall_time_s: float,
              extra: dict) -> dict:
    """`summary.json` (docs/observables.md, output files) from the samples so far."""
    v = velocity_of(config)
    x = np.asarray(samples.get("x_intruder", []))
    keep = averaged(config, samples)
    drag = np.asarray(samples.get("drag", []))[keep]
    contacts = np.asarray(samples.get("n_contacts", []))[keep]
    # nanmean: a run resumed from a folder older than these columns has nan rows before
    walls = {f"{k}_mean": float(np.nanmean(np.asarray(samples[k])[keep]))
             if np.any(np.isfinite(np.asarray(samples[k])[keep])) else float("nan")
             for k in ("wall_top", "wall_bottom") if k in samples}
    done = int(samples["step"][-1]) if len(x) else 0
    return dict(
        drag_mean=float(drag.mean()) if len(drag) else float("nan"),
        drag_err=block_error(drag) if len(drag) else float("nan"),
        contacts_mean=float(contacts.mean()) if len(contacts) else float("nan"),
        velocity=v,
        travel=v * done * RunSettings.from_config(config).dt,
        steps=done,
        steps_requested=steps,
        n_grains=n_grains,
        samples_averaged=int(len(drag)),
        packing_seed=extra.get("source", {}).get("seed"),
        max_overlap=float(np.max(samples["max_overlap"])) if len(x) else 0.0,
        wall_time_s=wall_time_s,
        particle_steps_per_s=n_grains * done / wall_time_s if wall_time_s > 0 else 0.0,
        seed=config["system"]["seed"],
        code_version=_version(),
        machine=machine(),
        **walls,
        **extra,
    )


def machine() -> dict:
    """What ran: the CPU's model and widest vector extension, the cores this process could
    use (XLA's thread pool), JAX's platform and version, whether the native CPU kernels ran,
    Python's version; so a `wall_time_s` can be compared with another machine's."""
    import platform

    import jax

    from ..core import native
    from ..process import threads

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh
                       if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return dict(cpu=cpu, cpu_vectors=native.vector_extension(),
                cpu_threads=len(os.sched_getaffinity(0)) if hasattr(
                    os, "sched_getaffinity") else os.cpu_count(),
                platform=jax.default_backend(), jax=jax.__version__,
                native_kernels=bool(native.available()) and jax.default_backend() == "cpu",
                threads_chosen=threads.CHOICE,
                cpu_runtime=threads.RUNTIME, python=platform.python_version())


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"jaxgran {version('jaxgran')}"
    except PackageNotFoundError:
        return "jaxgran (not installed)"


def plot(out_dir: str | Path) -> list[Path]:
    """Figures of an existing output folder (`jaxgran plot`).

    A run folder: `drag.png` from `timeseries.csv`, the analyses' figures
    (`figures.run_figures`: stress profile, stress PDF, angular distributions, contact types,
    fields, force chains, as far as the folder has their files), and pictures of the first
    and last trajectory frames (`packing_first.png`, `packing_last.png`) when the run wrote
    any. A scan folder (`scan.csv`): `figures.scan_figures` and each member's figures.

    **Returns:** the files written."""
    from ..report import figures

    folder = Path(out_dir)
    if (folder / "scan.csv").exists():
        from .scans import read_scan

        written = figures.scan_figures(folder)
        for row in read_scan(folder):
            member = folder / str(row["folder"])
            if (member / "timeseries.csv").exists():
                written += plot(member)
        return written
    if not (folder / "timeseries.csv").exists():
        raise cfg.ConfigError(f"{folder} holds no run output (no timeseries.csv) and no scan "
                              "(no scan.csv)")
    config = cfg.load(folder / "config.toml")
    written = []
    plot_drag(folder, read_timeseries(folder / "timeseries.csv"), config)
    written.append(folder / "drag.png")
    written += figures.run_figures(folder, run_view(config))
    if (folder / "trajectory.dump").exists():
        from ..report.packing_picture import save_packing_figure
        from ..io.trajectory import frame_atoms, read_frames

        frames = read_frames(folder / "trajectory.dump")
        for name, frame in (("first", frames[0]), ("last", frames[-1])):
            path = folder / f"packing_{name}.png"
            save_packing_figure(frame_atoms(frame), path,
                                title=f"step {frame.timestep}, t = {frame.time or 0:.4g} s")
            written.append(path)
    return written


def plot_drag(folder: Path, samples: dict, config: dict) -> None:
    """`drag.png` of a run folder: the drag against the intruder's travel, the transient
    marked."""
    from ..report.figures import drag_figure

    drag_figure(*_drag_figure_args(folder, samples, config))


def _drag_figure_args(folder: Path, samples: dict, config: dict) -> tuple:
    """The arguments of `figures.drag_figure` for a run's samples and config."""
    run = RunSettings.from_config(config)
    travelled = velocity_of(config) * run.dt * np.asarray(samples["step"], float)
    title = (f"V = {velocity_of(config):g} m/s, mu = {config['contact']['mu']:g}, "
             f"phi = {config['system']['phi']:g}")
    return (Path(folder) / "drag.png", travelled, np.asarray(samples["drag"]), run.transient,
            title)


def _until(samples: dict, done: int) -> dict:
    """The samples at steps up to `done`."""
    keep = np.asarray(samples["step"]) <= done
    return {k: np.asarray(v)[keep] for k, v in samples.items()}


def _concat(a: dict, b: dict) -> dict:
    if not a:
        return {k: np.asarray(v) for k, v in b.items()}
    # keys missing on one side (a run resumed from a version without analyses) are dropped
    return {k: np.concatenate([a[k], np.asarray(b[k])]) for k in a if k in b}


def prepare_run(config: dict, progress=None, row_order: str = "spatial"):
    """Atoms, system, initial state, layout and contact parameters of a config, and the
    time-step check (before anything compiles). `row_order` as in `systems.from_atoms`."""
    check_config(config)
    atoms, source = initial_atoms(config, progress)
    v = velocity_of(config)
    system, state, layout = from_atoms(atoms, config["grains"]["areal_density"],
                                       config["grains"]["inertia"], intruder_velocity=v,
                                       row_order=row_order)
    params = contact_params(config)
    warning = check_time_step(system, params, RunSettings.from_config(config).dt, v)
    if config["packing"]["file"]:
        warning = "\n".join(w for w in (warning, _file_geometry(atoms, config)) if w)
    return atoms, system, state, layout, params, source, warning


def _file_geometry(atoms, config: dict) -> str:
    """A note when a packing file's geometry differs from the config's (the file's is used)."""
    from ..io.lammps_data import TYPE_INTRUDER, TYPE_WALL

    t = np.asarray(atoms.types)
    found = {"system.lx": float(atoms.box[1] - atoms.box[0])}
    walls = np.abs(np.asarray(atoms.position)[t == TYPE_WALL, 1])
    if len(walls):
        found["system.h"] = float(walls.max())
    if np.any(t == TYPE_INTRUDER):
        found["intruder.diameter"] = float(np.asarray(atoms.diameter)[t == TYPE_INTRUDER][0])
    differ = []
    for dotted, value in found.items():
        table, key = dotted.split(".")
        if not math.isclose(value, config[table][key], rel_tol=1e-9):
            differ.append(f"{dotted} = {value:g} (config: {config[table][key]:g})")
    if not differ:
        return ""
    return ("note: the packing file's geometry is used, not the config's: " + ", ".join(differ))


def run(config: dict, out_dir: str | Path | None = None, quiet: bool = False,
        _resume: bool = False, *, figure_workers: int = 0) -> dict:
    """Run the drag experiment of a resolved config into `out_dir` (default `output.dir`).

    `figure_workers` processes (`report.figure_workers`; the `jaxgran` command starts
    `figure_workers.default_count()`) start with the run and draw its figures at the end; 0
    draws them in this process. The figures are the same either way.

    **Returns:** the summary (also written to `summary.json`). **Raises:** `RunError` when a
    guard stops the run (NaN, overlaps beyond `run.max_overlap` of a radius); the folder then
    holds everything measured until then. `cfg.ConfigError` for a time step too large.
    """
    from ..report.figure_workers import FigureWorkers

    with FigureWorkers(figure_workers) as workers:  # they warm up while the run computes
        return _run(config, out_dir, quiet, _resume, workers)


def _run(config: dict, out_dir, quiet: bool, _resume: bool, workers) -> dict:
    folder = Path(out_dir or config["output"]["dir"])
    say = (lambda text: None) if quiet else (lambda text: print(text, flush=True))
    resuming = _resume and (folder / "checkpoint.npz").exists()
    row_order = "spatial"
    if resuming:
        # the packing the run started from, not a new one, in the checkpoint's row order
        config = dict(config, packing=dict(config["packing"], file=str(folder / "packing.data")))
        # (an unreadable checkpoint is refused by load_checkpoint below, with its reason)
        row_order = (checkpoint_info(folder) or {}).get("row_order", LEGACY_ROW_ORDER)
    atoms, system, state, layout, params, source, warning = prepare_run(config, say,
                                                                        row_order=row_order)
    folder.mkdir(parents=True, exist_ok=True)  # after the inputs passed their checks
    if warning:
        say(warning)
    settings = RunSettings.from_config(config)
    dt, sample_every = settings.dt, settings.sample_every
    steps = step_count(config)
    dump_every = config["output"]["dump_every"]
    checkpoint_every = settings.checkpoint_every
    n_grains = system.n_grains
    fields_spec = field_spec(config)
    fields_every = config["analysis"]["fields_every"]
    fields = None if fields_spec is None else analysis_mod.FieldAverage(fields_spec)
    samples, done, wall, skin, lists = {}, 0, 0.0, None, None
    if resuming:
        state, lists, info = load_checkpoint(folder, state, system, layout.row_order)
        done, wall, skin = info["steps_done"], info["wall_time_s"], info["skin"]
        source = info["source"]
        samples = _until(read_timeseries(folder / "timeseries.csv"), done)
        write_timeseries(folder / "timeseries.csv", samples)  # drop rows past the checkpoint
        if (folder / "samples.npz").exists():
            # written at each checkpoint, so it holds at least the checkpoint's samples (more
            # if the kill came between it and the checkpoint); timeseries.csv grows at every
            # segment, so each file is cut back by its own steps
            analyses = _until(load_samples(folder / "samples.npz"), done)
            if not np.array_equal(analyses["step"], samples["step"]):
                raise RunError(f"{folder}/samples.npz does not hold the samples of the "
                               f"checkpoint at step {done}")
            samples.update({k: v for k, v in analyses.items() if k != "step"})
        if fields_spec is not None and "frames" in info["extra"]:
            fields = analysis_mod.FieldAverage.from_arrays(fields_spec, info["extra"])
        say(f"resuming at step {done} of {steps}")
    else:
        for stale in (("checkpoint.npz", "trajectory.dump", "summary.json", "timeseries.csv",
                       "drag.png", "packing_first.png", "packing_last.png") + ANALYSIS_FILES
                      + FIGURES):
            (folder / stale).unlink(missing_ok=True)
        cfg.save(dict(config, output=dict(config["output"], dir=str(folder))),
                 folder / "config.toml")
        write_data(folder / "packing.data", atoms, config["grains"]["areal_density"])
        write_timeseries(folder / "timeseries.csv", {})
    say(f"jaxgran: {n_grains} grains ({system.n_bodies} dumbbells) from {source['source']}, "
        f"intruder D = {2 * float(system.intruder_radius):g} m at V = {velocity_of(config)} "
        f"m/s, {steps} steps of {dt} s -> {folder}")
    writer = None
    if dump_every:
        writer = TrajectoryWriter(folder / "trajectory.dump", append=True, after_step=done)
        if done == 0:
            writer.write(frame_from_state(state, system, layout, atoms=atoms, time=0.0))
    extra = dict(source=source)
    progress = Progress(steps, quiet, start_step=done)
    observe = analysis_mod.observer(dt, analysis_spec(config))
    boundaries = _boundaries(steps, config)
    limit = settings.max_overlap
    try:
        while done < steps:
            n = int(boundaries[np.searchsorted(boundaries, done, side="right")]) - done
            t0 = time.perf_counter()
            seen = []

            def watch(d, total, pieces, base=done, seen=seen):
                # the overlap guard, chunk by chunk (between chunks, on the host)
                seen[:] = pieces
                _check_overlap(limit, pieces[-1])
                progress(base + d, float(pieces[-1]["drag"][-1]))

            try:
                state, lists, new, info = simulate(
                    state, system, params, dt, n, sample_every=sample_every, lists=lists,
                    skin=skin, setup=done == 0, observe=observe, progress=watch)
            except (SimulationError, RunError) as err:
                wall += time.perf_counter() - t0
                got = err.samples if isinstance(err, SimulationError) else _joined(seen)
                if got:
                    samples = _concat(samples, got)
                    append_timeseries(folder / "timeseries.csv", _columns(got))
                if isinstance(err, RunError):
                    raise
                raise RunError(f"the run stopped: {err}") from err
            wall += time.perf_counter() - t0
            skin = info.skin  # a skin widened in this segment stays (lists allocated with it)
            samples = _concat(samples, new)
            append_timeseries(folder / "timeseries.csv", _columns(new))
            done += n
            if (fields is not None and done % fields_every == 0
                    and velocity_of(config) * dt * done >= settings.transient):
                fields.add(analysis_mod.frame_fields(state, system, lists, params, dt,
                                                     fields_spec))
            if writer is not None and (done % dump_every == 0 or done == steps):
                writer.write(frame_from_state(state, system, layout, lists=lists, params=params,
                                              dt=dt, atoms=atoms, time=done * dt))
            if done < steps and checkpoint_every and done % checkpoint_every == 0:
                write_analyses(folder, config, samples, fields)
                save_checkpoint(folder, state, lists,
                                dict(steps_done=done, wall_time_s=wall, skin=skin,
                                     n_grains=n_grains, source=source,
                                     row_order=layout.row_order,
                                     config=config_fingerprint(config)),
                                extra=fields.arrays() if fields is not None else None)
    except RunError as err:
        extra.update(write_analyses(folder, config, samples, fields))
        summary = summarize(config, samples, n_grains, steps, wall, dict(extra, error=str(err)))
        _atomic_write(folder / "summary.json", _json(summary))
        err.summary = summary
        raise
    finally:
        if writer is not None:
            writer.close()
    extra.update(write_analyses(folder, config, samples, fields))
    save_network(folder / "snapshot.npz",
                 analysis_mod.force_network(state, system, lists, params, dt))
    write_data(folder / "final.data", final_atoms(atoms, state, system, layout),
               config["grains"]["areal_density"])
    summary = summarize(config, samples, n_grains, steps, wall, extra)
    _atomic_write(folder / "summary.json", _json(summary))
    (folder / "checkpoint.npz").unlink(missing_ok=True)  # finished: nothing to resume
    jobs = figure_jobs(folder, samples, config)
    workers.draw(jobs)
    if workers.started and workers.drawn_here:  # slower, the same figures: said, not refused
        say(f"note: {len(workers.drawn_here)} of {len(jobs)} figures were drawn in this "
            "process: the figure workers could not (JAXGRAN_FIGURE_WORKERS=0 skips them)")
    return summary


def figure_jobs(folder: Path, samples: dict, config: dict) -> list[tuple[str, tuple]]:
    """The figures of a finished run folder as jobs of `FigureWorkers.draw`: `drag.png` of
    `samples`, then those of `figures.run_figures` that the folder's files allow."""
    from ..report.figures import run_figure_names

    # absolute: a worker's working folder is the one it started in
    folder = Path(folder).resolve()
    view = run_view(config)
    return ([("drag_figure", _drag_figure_args(folder, samples, config))]
            + [("run_figure", (folder, view, name)) for name in run_figure_names(folder)])


def _joined(pieces) -> dict:
    if not pieces:
        return {}
    return {k: np.concatenate([p[k] for p in pieces]) for k in pieces[0]}


def _boundaries(steps: int, config: dict) -> np.ndarray:
    """Segment ends: every multiple of `run.checkpoint_every` and of `output.dump_every`, and
    the last step. A function of the config only, so a resumed run cuts the same segments."""
    ends = {steps}
    for every in (RunSettings.from_config(config).checkpoint_every, config["output"]["dump_every"],
                  config["analysis"]["fields_every"]):
        if every:
            ends.update(range(every, steps, every))
    return np.array(sorted(ends))


def overlap_error(limit: float, new: dict) -> str:
    """Why samples `new` break the overlap guard (`run.max_overlap` = `limit`), or ""."""
    worst = np.asarray(new["max_overlap"])
    bad = np.flatnonzero(worst > limit)
    if not len(bad):
        return ""
    k = bad[0]
    return (f"overlap of {worst[k]:.3g} of a grain's radius at step {int(new['step'][k])} "
            f"(run.max_overlap = {limit}): the grains are pushed harder than the contact "
            "stiffness can hold at this time step or speed (or the packing jammed around the "
            "intruder)")


def _check_overlap(limit: float, new: dict) -> None:
    message = overlap_error(limit, new)
    if message:
        raise RunError(message)


def resume(out_dir: str | Path, quiet: bool = False) -> dict:
    """Continue the run in `out_dir` from its last checkpoint, with its own `config.toml` and
    `packing.data`. A finished run (summary, no checkpoint) is not run again."""
    folder = Path(out_dir)
    if not (folder / "config.toml").exists():
        raise cfg.ConfigError(f"{folder} holds no run (no config.toml)")
    config = cfg.load(folder / "config.toml")
    if not (folder / "checkpoint.npz").exists():
        if (folder / "summary.json").exists():
            summary = json.loads((folder / "summary.json").read_text())
            if "error" not in summary:
                return summary  # already finished
        raise cfg.ConfigError(f"{folder} has no checkpoint to resume from (run.checkpoint_every "
                              "was 0, or the run stopped before the first one)")
    return run(config, folder, quiet=quiet, _resume=True)


__all__ = ["RunError", "check_config", "check_time_step", "collision_time", "figure_jobs",
           "plot", "prepare_run", "resume", "run", "step_count", "summarize"]



_plot_drag = plot_drag  # the earlier private name
