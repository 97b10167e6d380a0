"""The `jaxgran` command. It only parses arguments and calls the Python API.

    jaxgran run [CONFIG] [--set table.key=value ...] [--out DIR] [--quiet]
    jaxgran scan [CONFIG] [--set table.key=[v1, v2, ...] ...] [--out DIR] [--quiet]
    jaxgran sweep CONFIG [CONFIG ...] [--set ...] --out DIR [--cluster local|tcp://HOST:PORT]
                  [--jobs N]
    jaxgran sens [CONFIG] --wrt contact.mu,contact.kn [--set ...] [--out DIR] [--windows K]
    jaxgran fit  [CONFIG] --target FILE --fit contact.mu,contact.kn [--positions DUMP]
                 [--window STEPS] [--out DIR]
    jaxgran resume DIR [--quiet]
    jaxgran plot DIR
    jaxgran pack [CONFIG] [--set table.key=value ...] --out FILE.data [--picture FILE.png]

The command makes the process's settings first (`jaxgran.setup()`: float64, and the CPU cores
of `JAXGRAN_CPU_THREADS` / `JAXGRAN_CPU_LIST`), then, where neither chose the cores, one count
by system size (`_choose_threads`).

Every foreseeable fault of an input (a config, a LAMMPS data file, a checkpoint, a run or scan
folder: `config.ConfigError`, `inputs.InputError`) ends the command with one line on stderr
that names the file and the fault, and exit status 2, before anything is compiled or written
where the check allows (`jaxgran/study/inputs.py`). A run stopped by a guard exits with 1.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from .study.config import ConfigError
from .study.config import describe as describe_config
from .study.config import load as load_config
from .study.inputs import InputError

#: the input errors a command turns into one line and exit status 2
INPUT_ERRORS = (ConfigError, InputError)


def refuse(command: str, err: Exception):
    """Print `err` as one line, `jaxgran COMMAND: ...`, on stderr and exit with status 2."""
    text = "; ".join(line.strip() for line in str(err).splitlines() if line.strip())
    print(f"jaxgran {command}: {text}", file=sys.stderr, flush=True)
    raise SystemExit(2)


def _say(quiet):
    return (lambda text: None) if quiet else (lambda text: print(text, flush=True))


def _print_summary(summary: dict) -> None:
    print(f"drag = {summary['drag_mean']:.6g} +- {summary['drag_err']:.2g} N "
          f"(mean over {summary['samples_averaged']} samples), "
          f"N_c = {summary['contacts_mean']:.3g}; {summary['steps']} steps, "
          f"{summary['n_grains']} grains, {summary['wall_time_s']:.1f} s, "
          f"{summary['particle_steps_per_s']:.3g} particle-steps/s")


def run(config: dict, args) -> int:
    from .packing.compression import PackingError
    from .study.experiment import RunError
    from .study.experiment import run as run_experiment

    try:
        summary = run_experiment(config, args.out, quiet=args.quiet,
                                 figure_workers=getattr(args, "figure_workers", 0))
    except RunError as err:
        print(f"jaxgran run: {err}\n(what was measured until then is in "
              f"{args.out or config['output']['dir']})", file=sys.stderr)
        return 1
    except (ConfigError, PackingError) as err:
        print(f"jaxgran run: {err}", file=sys.stderr)
        return 2
    _print_summary(summary)
    return 0


def scan(config: dict, args) -> int:
    from .packing.compression import PackingError
    from .study.scans import scan as run_scan

    try:
        rows = run_scan(config, args.out, quiet=args.quiet)
    except (ConfigError, PackingError) as err:
        print(f"jaxgran scan: {err}", file=sys.stderr)
        return 2
    keys = [k for k in rows[0] if "." in k]
    print(" | ".join(keys + ["drag (N)", "N_c", "steps", "outcome"]))
    for row in rows:
        values = [f"{row[k]:g}" for k in keys]
        drag = (f"{row['drag_mean']:.5g} +- {row['drag_err']:.2g}"
                if isinstance(row["drag_mean"], float) else "-")
        contacts = (f"{row['contacts_mean']:.3g}" if isinstance(row["contacts_mean"], float)
                    else "-")
        print(" | ".join(values + [drag, contacts, str(row["steps"]),
                                   row["error"][:80] or "done"]))
    folder = args.out or config["output"]["dir"]
    print(f"scan table {folder}/scan.csv, fits {folder}/scan.json, figure "
          f"{folder}/drag_vs_velocity.png")
    return 1 if any(row["error"] for row in rows) else 0


def sweep(args) -> int:
    from .study.inputs import read_packing
    from .study.scans import plan
    from .study.scans import sweep as run_sweep

    # every scan's config, members and packing file checked here: inside the sweep a fault
    # would only be a failed row of sweep.csv
    configs = [load_config(path, args.set) for path in args.configs]
    for config in configs:
        plan(config)
        if config["packing"]["file"]:
            read_packing(config["packing"]["file"], config, warn=False)
    rows = run_sweep(configs, args.out, cluster=args.cluster, retries=args.retries,
                     workers=args.workers, jobs=args.jobs)
    failed = [row for row in rows if row.get("error")]
    print(f"{len(rows)} members in {len(args.configs)} scans, {len(failed)} failed; table "
          f"{args.out}/sweep.csv")
    for row in failed:
        print(f"  scan {row['scan']}: {row['error'][:200]}", file=sys.stderr)
    return 1 if failed else 0


def sens(config: dict, args) -> int:
    from .packing.compression import PackingError
    from .study.sensitivity import sensitivity

    try:
        result = sensitivity(config, args.wrt, args.out, windows=args.windows,
                             window_steps=args.window, quiet=args.quiet,
                             whole_run=not args.no_whole_run)
    except (ConfigError, PackingError, ValueError) as err:
        print(f"jaxgran sens: {err}", file=sys.stderr)
        return 2
    print(f"drag_mean = {result['drag_mean']:.6g} N over {result['steps']} steps "
          f"({result['samples_averaged']} samples averaged)")
    for key, entry in result["parameters"].items():
        line = f"  d drag_mean / d {key} (= {entry['value']:g}): " + (
            f"{entry['gradient']:.6g}" if "gradient" in entry else "(whole run not taken)")
        if "estimate" in entry:
            line += (f"; short-window estimate {entry['estimate']:.4g} +- "
                     f"{entry['estimate_err']:.2g} ({entry['windows']} windows of "
                     f"{entry['window_steps']} steps)")
        print(line)
    if "warning" in result:
        print(f"warning: {result['warning']}")
    print(f"written: {args.out or config['output']['dir']}/sensitivity.json")
    return 0


def fit(config: dict, args) -> int:
    from .packing.compression import PackingError
    from .study.fit import FitError, fit as fit_series

    try:
        result = fit_series(config, args.target, args.fit, args.out, window=args.window,
                            iterations=args.iterations, columns=args.columns,
                            stages=args.stages, positions=args.positions,
                            positions_weight=args.positions_weight,
                            step_offset=args.step_offset,
                            min_sensitivity=args.min_sensitivity, quiet=args.quiet)
    except FitError as err:
        refuse("fit", err)
    except (PackingError, ValueError) as err:
        print(f"jaxgran fit: {err}", file=sys.stderr)
        return 2
    print(f"misfit {result['misfit_start']:.3g} -> {result['misfit']:.3g} in "
          f"{result['iterations']} iterations ({result['samples']} samples, "
          f"{result['steps']} steps)")
    if "positions" in result:
        entry = result["positions"]
        print(f"  of which positions ({entry['frames']} frames of {entry['atoms']} atoms, "
              f"weight {entry['weight']:g}): {entry['misfit_start']:.3g} -> "
              f"{entry['misfit']:.3g}")
    for key, entry in result["parameters"].items():
        print(f"  {key}: {entry['start']:.6g} -> {entry['value']:.6g} +- "
              f"{entry['uncertainty']:.2g}")
    print(f"written: {args.out or config['output']['dir']}/fit.json, fit.png")
    return 0


def resume(args) -> int:
    from pathlib import Path

    from .study.experiment import RunError
    from .study.experiment import resume as resume_experiment
    from .study.inputs import check_checkpoint

    folder = Path(args.dir)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such folder")
    if (folder / "config.toml").exists() and (folder / "checkpoint.npz").exists():
        config = load_config(folder / "config.toml")
        check_checkpoint(folder, config)
        if (folder / "packing.data").exists():  # the run's own copy of its packing
            config = dict(config, packing=dict(config["packing"],
                                               file=str(folder / "packing.data")))
        _choose_threads(config)
    try:
        summary = resume_experiment(args.dir, quiet=args.quiet)
    except RunError as err:
        print(f"jaxgran resume: {err}", file=sys.stderr)
        return 1
    _print_summary(summary)
    return 0


def _choose_threads(config: dict) -> None:
    """One process, one system: its size decides the thread count (before JAX's backend)."""
    from .process.threads import choose_for
    from .study.inputs import atom_count

    choose_for(atom_count(config))


def _writable(path: str, what: str) -> None:
    """Refuse an output file whose folder does not exist (before the packing is made)."""
    from pathlib import Path

    parent = Path(path).expanduser().resolve().parent
    if not parent.is_dir():
        raise InputError(f"{path}: {what}'s folder {parent} does not exist")


def pack(config: dict, args) -> int:
    from .packing.compression import PackingError
    from .io.lammps_data import write_data
    from .packing import make_packing
    from .study.specs import packing_spec

    _writable(args.out, "--out")
    if args.picture:
        _writable(args.picture, "--picture")
    say = (lambda text: None) if args.quiet else (lambda text: print(text, flush=True))
    spec = packing_spec(config)
    try:
        atoms, record = make_packing(spec, progress=say, use_store=not args.no_store)
    except PackingError as err:
        print(f"jaxgran pack: {err}", file=sys.stderr)
        return 1
    write_data(args.out, atoms, areal_density=spec.areal_density)
    grains = int(np.sum(atoms.types <= 2) - np.sum(atoms.types == 2) // 2)
    source = "from the packing store" if record.get("from_store") else (
        f"made in {record['report']['wall_time_s']:.1f} s")
    print(f"{args.out}: {grains} grains, phi = {record['phi']:.5f}, seed {record['seed']}, "
          f"{source}; {record['homogeneity']['message']}")
    if args.picture:
        from .report.packing_picture import save_packing_figure

        save_packing_figure(atoms, args.picture)
    return 0


def _config_arguments(p) -> None:
    p.add_argument("config", nargs="?", help="TOML config (default: the built-in one)")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override one config entry (repeatable), e.g. --set contact.mu=0")
    p.add_argument("--quiet", action="store_true", help="print only the result")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="jaxgran",
        description="Differentiable 2D DEM of an intruder dragged through disks and dumbbells.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser(
        "run", help="run the drag experiment of a config (default: the built-in small one)",
        description="Make (or reuse) the packing of CONFIG, move the intruder through it and "
        "write the output folder: config.toml, summary.json, timeseries.csv, drag.png, "
        "trajectory frames (output.dump_every) and checkpoints (run.checkpoint_every). "
        "Prints the mean drag with its block-averaging error bar.",
        epilog="config keys (--set table.key=value):\n" + describe_config(),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    _config_arguments(p)
    p.add_argument("--out", help="output folder (default: output.dir)")
    p = sub.add_parser(
        "scan", help="run every combination of the list-valued keys of a config as batches",
        description="A config key given as a list (intruder.velocity = [0.01, 0.1, 0.25], or "
        "--set contact.mu=[0,0.5]) is a scan axis; every combination of values is a member. "
        "Members on packings of one size run together as one vmapped batch. Writes one "
        "folder per member (as jaxgran run does), scan.csv, scan.json (fits of "
        "F_0 + c V^2 and a power law over V > 0.01 m/s) and drag_vs_velocity.png.",
        epilog="config keys (--set table.key=value):\n" + describe_config(),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    _config_arguments(p)
    p.add_argument("--out", help="scan folder (default: output.dir)")
    p = sub.add_parser(
        "sweep", help="run several scan configs, here or on a Dask cluster, into one table",
        description="Each CONFIG is a scan (see jaxgran scan) run into OUT/scan_NNN/. "
        "Without --cluster the scans run here one after another; --cluster local starts a "
        "Dask LocalCluster on this machine; --cluster tcp://HOST:PORT uses an existing Dask "
        "scheduler (workers need jaxgran installed and OUT on a shared file system). A scan "
        "that fails is retried (--retries) and then reported in sweep.csv, member by member. "
        "Run again with the same arguments, a sweep continues where it stopped: finished "
        "members are skipped, checkpointed ones (run.checkpoint_every) resumed.")
    p.add_argument("configs", nargs="+", help="TOML scan configs")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override one entry of every config (repeatable)")
    p.add_argument("--out", required=True, help="sweep folder")
    p.add_argument("--cluster", help="'local' or a Dask scheduler address (default: none)")
    p.add_argument("--workers", type=int, default=2, help="workers of --cluster local")
    p.add_argument("--retries", type=int, default=1, help="reruns of a failed scan")
    p.add_argument("--jobs", type=int, default=1,
                   help="single-run members (run.checkpoint_every set) run side by side, one "
                   "process and one core each (default 1)")
    p = sub.add_parser(
        "sens", help="gradients of a run's mean drag with respect to its parameters",
        description="jax.grad of drag_mean (the quantity and window of summary.json) with "
        "respect to the keys of --wrt, through the whole run (exact for the discrete "
        "trajectory; chaotic growth makes it large over long runs), and with --windows K a "
        "short-window estimate with its standard error. Writes sensitivity.json.")
    _config_arguments(p)
    p.add_argument("--wrt", required=True,
                   help="comma-separated keys: contact.mu, contact.kn, contact.kt, "
                   "contact.gamma_n, contact.gamma_t, intruder.velocity, intruder.diameter, "
                   "grains.areal_density")
    p.add_argument("--out", help="output folder (default: output.dir)")
    p.add_argument("--windows", type=int, default=0, help="short windows for the estimate")
    p.add_argument("--window", type=int, help="steps per short window (default 10 samples)")
    p.add_argument("--no-whole-run", action="store_true",
                   help="skip the gradient through the whole run (the short-window estimate "
                   "alone, after a forward run)")
    p = sub.add_parser(
        "fit", help="fit parameters to an observed series of the force on the intruder",
        description="Start from the config's packing and values and fit the keys of --fit "
        "(those of `jaxgran sens` but intruder.velocity) so that the simulated force on "
        "the intruder matches the observed series of --target (a CSV with "
        "timeseries.csv's columns, or a LAMMPS fix ave/time file) sample by sample, by "
        "L-BFGS (optax) on gradients through windows of --window steps. Refuses a "
        "parameter the series cannot identify. With --positions, the grains' positions in "
        "a LAMMPS dump are matched too (by atom id, at the dump's timesteps). Writes fit.json "
        "(values, uncertainties, misfit history) and fit.png.")
    _config_arguments(p)
    p.add_argument("--target", required=True, help="the observed series (CSV or LAMMPS)")
    p.add_argument("--fit", required=True,
                   help="comma-separated keys: contact.mu, contact.kn, contact.kt, "
                   "contact.gamma_n, contact.gamma_t, intruder.diameter, "
                   "grains.areal_density")
    p.add_argument("--positions", metavar="DUMP",
                   help="also match the grains' positions in this LAMMPS text dump (dump "
                   "custom with columns id and x y, or xu yu; atoms by id, the packing's ids; "
                   "timesteps on the target's sample steps, --step-offset applies)")
    p.add_argument("--positions-weight", type=float, default=1.0, metavar="W",
                   help="weight of the positions term, sum |x_sim - x_obs|^2 / sum |x_obs - "
                   "x_0|^2 (x_0: the packing), against the force's relative misfit (default "
                   "1; motion no parameter changes dilutes the term: fit.json has both "
                   "terms to choose W by)")
    p.add_argument("--window", type=int, help="steps per differentiated window (default 1000)")
    p.add_argument("--columns", help="the target's force columns, x[,y] (default "
                   "intruder_fx,intruder_fy; a LAMMPS file's one or two value columns)")
    p.add_argument("--step-offset", type=int, default=0,
                   help="subtracted from the target's steps (a LAMMPS run that did not start "
                   "at step 0)")
    p.add_argument("--iterations", type=int, default=40,
                   help="most L-BFGS iterations per stage")
    p.add_argument("--stages", type=int, default=4,
                   help="fit the first 1/2^(S-1) of the series first, then twice as much, ... "
                   "(default 4; 1: all at once)")
    p.add_argument("--min-sensitivity", type=float, default=0.01,
                   help="refuse a parameter whose 100%% change moves the series by less than "
                   "this fraction of its RMS (default 0.01)")
    p.add_argument("--out", help="output folder (default: output.dir)")
    p = sub.add_parser("plot", help="make the figures of an existing output folder")
    p.add_argument("dir", help="the run's output folder")
    p = sub.add_parser("resume", help="continue an interrupted run in its own folder")
    p.add_argument("dir", help="the run's output folder")
    p.add_argument("--quiet", action="store_true", help="print only the result")
    p = sub.add_parser(
        "pack", help="make the packing a config asks for and write it as a LAMMPS data file",
        description="Make the packing of CONFIG (random insertion, then compression and "
        "relaxation for phi above packing.insert_phi), check its homogeneity (regenerating "
        "with the next seed up to packing.retries times), keep it in the packing store and "
        "write it as a LAMMPS data file (atom_style hybrid sphere molecular).")
    _config_arguments(p)
    p.add_argument("--out", required=True, help="the LAMMPS data file to write")
    p.add_argument("--picture", help="also draw the packing (PNG), as the paper's Fig. 1")
    p.add_argument("--no-store", action="store_true",
                   help="neither read nor write the packing store")
    p = sub.add_parser(
        "native", help="build the native CPU kernels now and say which force path runs",
        description="Compile (or find in the cache) the C++ contact-force kernels for this "
        "CPU, jaxlib and compiler, load them, and print which force path a run will use. "
        "Exit status 0 when the native kernels are in use, 1 when the JAX law would run "
        "instead (the line says why: no compiler, a failed build, JAXGRAN_NATIVE=off). Run "
        "it after installing to see a missing compiler then, not as a warning in a run.")
    args = parser.parse_args(argv)
    _setup_process(args.command)
    try:
        return _dispatch(args)
    except INPUT_ERRORS as err:
        refuse(args.command, err)


def _setup_process(command: str) -> None:
    """`jaxgran.setup()`: float64 and the environment's core settings, before anything is
    computed (XLA sizes its thread pool at the first computation). A bad `JAXGRAN_CPU_THREADS`
    or `JAXGRAN_CPU_LIST` is an input error: one line, exit status 2."""
    from .process import setup

    try:
        setup(start_runtime=False)  # (the thread count may still depend on the system)
    except (ValueError, RuntimeError) as err:
        refuse(command, err)


def _figure_workers() -> int:
    """The figure workers of a run (`report.figure_workers.default_count`); a bad
    `JAXGRAN_FIGURE_WORKERS` is an input error."""
    from .report.figure_workers import default_count

    try:
        return default_count()
    except ValueError as err:
        raise ConfigError(str(err)) from None


def _native() -> int:
    from .core import native

    try:
        reason = native.unavailable_reason()
    except native.NativeBuildError as err:  # JAXGRAN_NATIVE=require
        reason = str(err).splitlines()[0]
    if reason is None:
        print(f"jaxgran native: in use: {native.build()} (flags {' '.join(native.FLAGS)})")
        return 0
    print(f"jaxgran native: not in use, the JAX contact law runs instead: {reason}")
    return 1


def _plot(args) -> int:
    from .study.experiment import plot
    from .study.inputs import check_plot_folder

    check_plot_folder(args.dir)  # a scan folder's members all there before anything is drawn
    for path in plot(args.dir):
        print(path)
    return 0


def _check_fit_arguments(config: dict, args) -> None:
    """Everything `jaxgran fit` can check before anything compiles (ConfigError/InputError)."""
    from .io.series import read_force_series
    from .study.experiment import check_config
    from .study.fit import parse_fit_keys

    parse_fit_keys(args.fit)
    check_config(config)
    if args.iterations < 1:
        raise ConfigError(f"--iterations must be at least 1, got {args.iterations}")
    if args.stages < 1:
        raise ConfigError(f"--stages must be at least 1, got {args.stages}")
    if not 0 <= args.min_sensitivity < 1:
        raise ConfigError(f"--min-sensitivity must be in [0, 1), got {args.min_sensitivity}")
    if args.window is not None and args.window < 1:
        raise ConfigError(f"--window must be a positive number of steps, got {args.window}")
    series = read_force_series(args.target, args.columns, dt=config["run"]["dt"],
                               step_offset=args.step_offset)
    if args.window is not None and args.window % series.spacing:
        raise ConfigError(f"--window ({args.window}) must be a multiple of the target's "
                          f"spacing ({series.spacing} steps)")
    if not args.positions_weight >= 0:
        raise ConfigError(f"--positions-weight must be >= 0, got {args.positions_weight}")
    if args.positions is not None:
        _check_positions(config, args, series)


def _check_positions(config: dict, args, series) -> None:
    """The dump of --positions: readable, on the target's grid and, where the packing is a
    file (read without compiling anything), of its atoms; a packing the config makes is
    checked by `fit` once it is made, before the fit compiles."""
    from .io.series import read_positions
    from .study.fit import check_positions
    from .study.inputs import read_packing

    path = config["packing"]["file"]
    check_positions(read_positions(args.positions, args.step_offset), series,
                    read_packing(path, config, warn=False) if path else None)


def _dispatch(args) -> int:
    """Run the command; input errors propagate to `main` (one line, exit status 2)."""
    if args.command == "sweep":
        return sweep(args)
    if args.command == "resume":
        return resume(args)
    if args.command == "plot":
        return _plot(args)
    if args.command == "native":
        return _native()
    # configs are validated here, before anything is built or compiled; a packing file is
    # read and checked before the first compilation (experiment.initial_atoms)
    config = load_config(args.config, args.set)
    if args.command == "run":
        from .study.experiment import check_config

        check_config(config)  # a velocity list, a time step too large: refused here
        args.figure_workers = _figure_workers()
    if args.command == "scan":
        from .study.scans import plan

        plan(config)  # every member checked as a run's config
    if args.command == "sens":
        from .study.experiment import check_config
        from .study.sensitivity import parse_wrt

        parse_wrt(args.wrt)
        check_config(config)
    if args.command == "fit":
        _check_fit_arguments(config, args)
    if args.command in ("run", "sens", "fit", "pack"):
        _choose_threads(config)
    else:  # a scan's members share one process and its cores
        from .process.threads import start_cpu_runtime

        start_cpu_runtime()
    if args.command == "fit":
        return fit(config, args)
    if args.command == "scan":
        return scan(config, args)
    if args.command == "sens":
        return sens(config, args)
    if args.command == "pack":
        return pack(config, args)
    return run(config, args)


def command() -> None:
    """The `jaxgran` console script: `main`, then the process ends without Python's teardown
    of JAX's modules and XLA's objects, which took 0.3-0.6 s of every command's wall time
    (benchmarks/RESULTS.md, "Start-up, third pass"). Every output file is written and closed
    when `main` returns; stdout and stderr are flushed here. Where Dask was used (`sweep`),
    or `main` raised (a refusal's exit status, a traceback), Python exits as usual."""
    code = main()
    if "distributed" in sys.modules:  # Dask's clients and clusters close at interpreter exit
        sys.exit(code)
    import logging
    import os

    sys.stdout.flush()
    sys.stderr.flush()
    logging.shutdown()
    os._exit(int(code or 0))


if __name__ == "__main__":
    command()
