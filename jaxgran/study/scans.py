"""Scans: a config whose keys hold lists becomes one member per combination of values, run as
batches (`batch.simulate_batch`), with one output folder per member and a scan table.

    scan(config, out_dir) -> rows of scan.csv

The scan folder holds:

- `NNN_key=value.../`: each member's folder, as a single run writes it (docs/observables.md, output
  files:
  `config.toml`, `summary.json`, `timeseries.csv`, plus `packing.data` and `drag.png`);
- `scan.csv`: a row per member (the varied keys, drag mean and error, N_c, steps, folder);
- `scan.json`: the fits of `F_D = F_0 + c V^2` and of a power law `F_D ~ V^n` over
  `V > 0.01 m/s`, one per series (members that differ only in velocity), with uncertainties;
- `drag_vs_velocity.png`: the drag against V on log axes with the fits.

Members share a batch when their particle counts, `run.dt` and `run.sample_every` agree
(velocities, mu, kn, intruder diameters ... on one packing; seeds and dumbbell fractions make
other packings and, with other particle counts, other batches). Within a batch every member
runs its own number of steps (the same travel at its own speed) and leaves the batch when done
(`batch.py`). Scans write no trajectory frames and no checkpoints: a killed scan is rerun.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from pathlib import Path

import jax
import numpy as np

from ..io import atomic, run_folder
from ..io.scan_folder import read_scan, scan_summary, series_by_key  # noqa: F401 (public here too)
from .. import analysis
from . import config as cfg
from . import experiment
from .specs import RunSettings, analysis_spec
from ..engine.batch import simulate_batch, stack
from ..io.lammps_data import write_data
from ..packing.spec import PackingSpec
from ..packing.store import packing_key
from ..io.systems import from_atoms

__all__ = ["fit_power_law", "fit_quadratic", "group_members", "member_status", "plan",
           "read_scan", "resumable_scan", "scan", "sweep", "write_scan"]

#: columns of scan.csv after the varied keys
SCAN_COLUMNS = ("drag_mean", "drag_err", "contacts_mean", "velocity", "travel", "steps",
                "n_grains", "wall_time_s", "batch", "error", "folder", "sigma_s", "sigma_s_err",
                "intruder_stress_mean", "contacts_a_mean", "contacts_b_mean")


def member_name(index: int, varied: dict) -> str:
    """Folder name of a member: `003_velocity=0.1_mu=0.5`."""
    parts = [f"{dotted.split('.')[1]}={value:g}" for dotted, value in varied.items()]
    return "_".join([f"{index:03d}", *parts])


def plan(config: dict) -> list[tuple[dict, dict]]:
    """The members of a scan, each checked as a run's config would be (before anything is
    built). **Returns:** `cfg.members(config)`. **Raises:** `cfg.ConfigError` naming the member."""
    members = cfg.members(config)
    for varied, member in members:
        try:
            experiment.check_config(member)
        except cfg.ConfigError as err:
            where = ", ".join(f"{k} = {v:g}" for k, v in varied.items())
            raise cfg.ConfigError(f"scan member {where}: {err}") from None
    return members


def group_members(prepared: list[dict]) -> list[list[int]]:
    """Members that can share a batch: equal static shapes, `run.dt`, `run.sample_every` and
    analysis bins."""
    groups: dict = {}
    for k, p in enumerate(prepared):
        leaves, treedef = jax.tree_util.tree_flatten((p["system"], p["state"]))
        run = RunSettings.from_config(p["config"])
        key = (treedef, tuple(np.shape(x) for x in leaves), run.dt, run.sample_every,
               analysis_spec(p["config"]))
        groups.setdefault(key, []).append(k)
    return list(groups.values())


def _prepare(members, say) -> list[dict]:
    prepared, atoms_of = [], {}
    for varied, member in members:
        # one packing per packing config (the store does this too; this also covers
        # packing.store = "none")
        key = (member["packing"]["file"], packing_key(PackingSpec.from_config(member)))
        if key not in atoms_of:
            atoms_of[key] = experiment.initial_atoms(member, say)
        atoms, source = atoms_of[key]
        v = experiment.velocity_of(member)
        system, state, _ = from_atoms(atoms, member["grains"]["areal_density"],
                                      member["grains"]["inertia"], intruder_velocity=v)
        params = experiment.contact_params(member)
        warning = experiment.check_time_step(system, params,
                                             RunSettings.from_config(member).dt, v)
        if warning:
            say(warning)
        prepared.append(dict(varied=varied, config=member, atoms=atoms, source=source,
                             system=system, state=state, params=params,
                             steps=experiment.step_count(member)))
    return prepared


def scan(config: dict, out_dir: str | Path | None = None, quiet: bool = False,
         devices=None, only: list[int] | None = None) -> list[dict]:
    """Run every member of a scan config into `out_dir` (default `output.dir`).

    `only`: run just these member indices (the others keep their folders; `resumable_scan`
    uses it to skip finished members); the table is then not written.

    **Returns:** the rows of `scan.csv` (dicts) of the members run. A member stopped by a
    guard keeps its folder with what it measured, and its row carries the error.
    """
    say = (lambda text: None) if quiet else (lambda text: print(text, flush=True))
    members = plan(config)
    folder = Path(out_dir or config["output"]["dir"])
    chosen = list(range(len(members))) if only is None else list(only)
    prepared = _prepare([members[k] for k in chosen], say)
    folder.mkdir(parents=True, exist_ok=True)  # after the packing files passed their checks
    groups = group_members(prepared)
    say(f"jaxgran scan: {len(prepared)} members in {len(groups)} batch(es) -> {folder}")
    rows: list[dict | None] = [None] * len(prepared)
    for number, group in enumerate(groups):
        indices = [chosen[k] for k in group]
        for k, summary in zip(group, _run_group([prepared[k] for k in group], folder, indices,
                                                devices, say, number), strict=True):
            rows[k] = _row(prepared[k]["varied"], summary, number, folder / member_name(
                chosen[k], prepared[k]["varied"]))
    if only is None:
        write_scan(folder, rows, list(cfg.scan_axes(config)))
    return rows


def _run_group(group: list[dict], folder: Path, indices: list[int], devices, say,
               number: int = 0) -> list:
    first = group[0]["config"]
    run = RunSettings.from_config(first)
    dt, sample_every = run.dt, run.sample_every
    limits = [RunSettings.from_config(p["config"]).max_overlap for p in group]

    def guard(k, piece):
        return experiment.overlap_error(limits[k], piece)

    last = [-math.inf]
    t0 = time.perf_counter()

    def progress(done, total):
        now = time.perf_counter()
        if now - last[0] >= 5.0 or np.all(done == total):
            last[0] = now
            say(f"  {100 * done.sum() / total.sum():5.1f}% of {total.sum()} member-steps, "
                f"{len(group)} members, {now - t0:.0f} s")

    for p, k in zip(group, indices, strict=True):
        member_folder = folder / member_name(k, p["varied"])
        member_folder.mkdir(parents=True, exist_ok=True)
        cfg.save(dict(p["config"], output=dict(p["config"]["output"], dir=str(member_folder))),
                 member_folder / "config.toml")
        write_data(member_folder / "packing.data", p["atoms"],
                   p["config"]["grains"]["areal_density"])
    results = simulate_batch(stack([p["state"] for p in group]),
                             stack([p["system"] for p in group]),
                             stack([p["params"] for p in group]), dt,
                             [p["steps"] for p in group], sample_every=sample_every,
                             observe=analysis.observer(dt, analysis_spec(first)), guard=guard,
                             progress=progress,
                             devices=devices)
    summaries = []
    for p, k, result in zip(group, indices, results, strict=True):
        member_folder = folder / member_name(k, p["varied"])
        samples = result.samples or {}
        experiment.write_timeseries(member_folder / "timeseries.csv",
                                    run_folder.columns(samples))
        extra = dict(source=p["source"], scan=dict(member=k, batch=number,
                                                   batch_size=len(group)))
        # no field frames and no force-chain snapshot in a scan: `jaxgran run` a member
        extra.update(experiment.write_analyses(member_folder, p["config"], samples))
        if result.error:
            extra["error"] = result.error
        # the wall time is the batch's until this member left it, shared with the others
        summary = experiment.summarize(p["config"], samples, p["system"].n_grains, p["steps"],
                                       result.wall_time_s, extra)
        atomic.write_text(member_folder / "summary.json", run_folder.json_text(summary))
        if samples:
            experiment.plot_drag(member_folder, samples, p["config"])
        summaries.append(summary)
    return summaries


def _row(varied: dict, summary: dict, batch_number, member_folder: Path) -> dict:
    row = dict(varied)
    for name in SCAN_COLUMNS:
        row[name] = summary.get(name, "")
    row.update(batch=batch_number, error=summary.get("error", ""), folder=member_folder.name)
    return row


# --------------------------------------------------------------------------------------------
# fits


def fit_quadratic(velocity, drag, error=None) -> dict:
    """Weighted least squares of `F_D = F_0 + c V^2`.

    Weights `1/error^2` when every error is finite and positive (uncertainties from the
    covariance, as given errors); otherwise unweighted with the scatter as the error.
    **Returns:** `F0`, `F0_err`, `c`, `c_err`, `chi2_per_dof`, `points`.
    """
    v, f = np.asarray(velocity, float), np.asarray(drag, float)
    design = np.stack([np.ones_like(v), v * v], axis=1)
    return _linear_fit(design, f, error, ("F0", "c"))


def fit_power_law(velocity, drag, error=None, v_min: float = 0.01) -> dict:
    """Least squares of `log F_D = log A + n log V` over `V > v_min` (and `F_D > 0`).

    **Returns:** `exponent`, `exponent_err`, `log_A`, `log_A_err`, `chi2_per_dof`, `points`
    (NaN values with fewer than two points).
    """
    v, f = np.asarray(velocity, float), np.asarray(drag, float)
    e = None if error is None else np.asarray(error, float)
    keep = (v > v_min) & (f > 0) & np.isfinite(f)
    design = np.stack([np.ones(keep.sum()), np.log(v[keep])], axis=1)
    log_error = None if e is None else e[keep] / f[keep]
    out = _linear_fit(design, np.log(f[keep]), log_error, ("log_A", "exponent"))
    out["v_min"] = v_min
    return out


def _linear_fit(design, y, error, names) -> dict:
    n, p = design.shape
    out = {"points": int(n)}
    if n < p:
        for name in names:
            out[name] = out[name + "_err"] = float("nan")
        out["chi2_per_dof"] = float("nan")
        return out
    weighted = error is not None and np.all(np.isfinite(error)) and np.all(np.asarray(error) > 0)
    w = 1.0 / np.asarray(error, float) ** 2 if weighted else np.ones(n)
    normal = design.T @ (w[:, None] * design)
    coef = np.linalg.solve(normal, design.T @ (w * y))
    residual = y - design @ coef
    dof = n - p
    chi2 = float(np.sum(w * residual**2))
    cov = np.linalg.inv(normal)
    if not weighted:
        cov = cov * (chi2 / dof if dof > 0 else float("nan"))
    for name, value, var in zip(names, coef, np.diag(cov), strict=True):
        out[name] = float(value)
        out[name + "_err"] = float(np.sqrt(var))
    out["chi2_per_dof"] = chi2 / dof if dof > 0 else float("nan")
    out["weighted"] = bool(weighted)
    return out


# --------------------------------------------------------------------------------------------
# the scan's own files


def write_scan(folder: Path, rows: list[dict], axes: list[str]) -> None:
    """`scan.csv`, `scan.json` (fits per series) and `drag_vs_velocity.png`."""
    columns = list(axes) + list(SCAN_COLUMNS)
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({c: ("" if row.get(c) is None else row.get(c, "")) for c in columns})
    atomic.write_text(folder / "scan.csv", text.getvalue())
    fits = []
    for key, members in series_by_key(rows, axes).items():
        good = [r for r in members if not r["error"] and _finite(r["drag_mean"])]
        v = [r["velocity"] for r in good]
        f = [r["drag_mean"] for r in good]
        e = [r["drag_err"] for r in good]
        fits.append(dict(series=dict(key), members=len(members), fitted=len(good),
                         quadratic=fit_quadratic(v, f, e), power_law=fit_power_law(v, f, e)))
    summary = dict(members=len(rows), axes=axes, fits=fits,
                   failed=[r["folder"] for r in rows if r["error"]])
    atomic.write_text(folder / "scan.json", run_folder.json_text(summary))
    _plot_scan(folder, rows, axes, fits)


def _finite(x) -> bool:
    return isinstance(x, int | float) and math.isfinite(x)


def _plot_scan(folder: Path, rows: list[dict], axes: list[str], fits: list[dict]) -> None:
    from ..report.figures import subplots

    fig, ax = subplots(figsize=(5.5, 4))
    for (key, members), fit in zip(series_by_key(rows, axes).items(), fits, strict=True):
        good = [r for r in members if not r["error"] and _finite(r["drag_mean"])
                and r["drag_mean"] > 0]
        if not good:
            continue
        v = np.array([r["velocity"] for r in good])
        f = np.array([r["drag_mean"] for r in good])
        e = np.array([r["drag_err"] if _finite(r["drag_err"]) else 0.0 for r in good])
        label = ", ".join(f"{a.split('.')[1]} = {val:g}" for a, val in key) or "drag"
        n = fit["power_law"]["exponent"]
        if math.isfinite(n):
            label += f" (n = {n:.2f} +- {fit['power_law']['exponent_err']:.2f})"
        line = ax.errorbar(v, f, yerr=e, fmt="o", ms=4, capsize=2, label=label)
        q = fit["quadratic"]
        if math.isfinite(q["c"]) and len(v) > 1:
            grid = np.geomspace(v.min(), v.max(), 50)
            ax.plot(grid, q["F0"] + q["c"] * grid**2, color=line[0].get_color(), lw=0.8,
                    ls="--")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("intruder velocity V (m/s)")
    ax.set_ylabel("drag F_D (N)")
    ax.set_title("drag against velocity (dashed: F_0 + c V^2)", fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.tight_layout()
    atomic.save_figure(fig, folder / "drag_vs_velocity.png", dpi=120)


# --------------------------------------------------------------------------------------------
# sweeps larger than one machine: whole scans dispatched to Dask distributed


def _scan_task(config: dict, folder: str, jobs: int = 1) -> list[dict]:
    """One scan, as a task (module level, so that Dask can send it to another process)."""
    return resumable_scan(config, folder, jobs=jobs, quiet=True)


def _worker_scan_task(config: dict, folder: str, jobs: int = 1) -> list[dict]:
    """`_scan_task` on a Dask worker: a process of its own, which nothing else set up, so the
    task makes jaxgran's process settings first (`jaxgran.setup()`: float64, the worker's
    `JAXGRAN_CPU_THREADS`; a second task on the same worker finds them made)."""
    from ..process import setup

    setup()
    return _scan_task(config, folder, jobs)


# --------------------------------------------------------------------------------------------
# resumable scans: what a sweep runs, so that a sweep run again continues where it stopped


def _without_dir(config: dict) -> dict:
    return dict(config, output={k: v for k, v in config["output"].items() if k != "dir"})


def member_status(member_folder: Path, member: dict) -> str:
    """Where a member of a scan stands: `"done"` (a `summary.json`: finished, or stopped by a
    guard, which is a result too; such a run keeps its last checkpoint), `"checkpoint"` (a
    `checkpoint.npz` and no summary: interrupted, to be resumed) or `"todo"`.

    **Raises:** `cfg.ConfigError` when the folder holds a run of another config (a sweep must
    not overwrite a result it did not make, nor mix it into its table)."""
    saved = member_folder / "config.toml"
    has_summary = (member_folder / "summary.json").exists()
    has_checkpoint = (member_folder / "checkpoint.npz").exists()
    if not saved.exists() or not (has_summary or has_checkpoint):
        return "todo"
    if _without_dir(cfg.load(saved)) != _without_dir(member):
        raise cfg.ConfigError(f"{member_folder} holds a run of another config than this "
                              "sweep's member (different arguments?): give another --out")
    return "done" if has_summary else "checkpoint"


def _member_row(varied: dict, member_folder: Path) -> dict:
    summary = json.loads((member_folder / "summary.json").read_text())
    batch = summary.get("scan", {}).get("batch", "")
    return _row(varied, {k: v for k, v in summary.items() if v is not None}, batch,
                member_folder)


def resumable_scan(config: dict, out_dir: str | Path, jobs: int = 1,
                   quiet: bool = False) -> list[dict]:
    """A scan that can be killed at any point and run again with the same arguments.

    Each member's folder says where it stands (`member_status`): finished members are not run
    again, members with a checkpoint are resumed (`experiment.resume`), the others run. When
    `run.checkpoint_every` is set, members run one by one as single runs (each `jaxgran run`
    with its checkpoints, up to `jobs` side by side as separate processes, members of one
    packing one after another in the same queue so that a packing is made once); without it
    the members left run as batches (`scan`), which a kill restarts from their first step.
    The table (`scan.csv`, `scan.json`, the figure) is rebuilt from the members' own
    `summary.json` files, so it is the same whether or not the scan was interrupted (up to
    the wall times).

    **Returns:** the rows of `scan.csv`.
    """
    say = (lambda text: None) if quiet else (lambda text: print(text, flush=True))
    members = plan(config)
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    folders = [folder / member_name(k, varied) for k, (varied, _) in enumerate(members)]
    status = [member_status(f, member) for f, (_, member) in zip(folders, members, strict=True)]
    singles = [k for k, (_, m) in enumerate(members)
               if status[k] == "checkpoint" or (status[k] == "todo"
                                                and m["run"]["checkpoint_every"])]
    batched = [k for k in range(len(members)) if status[k] == "todo" and k not in singles]
    say(f"jaxgran sweep: {folder}: {status.count('done')} of {len(members)} members done, "
        f"{status.count('checkpoint')} to resume, {status.count('todo')} to run")
    if batched:
        scan(config, folder, quiet=quiet, only=batched)
    _run_singles([(members[k][1], folders[k], status[k]) for k in singles], jobs, say)
    rows = []
    for k, (varied, _) in enumerate(members):
        if (folders[k] / "summary.json").exists():
            rows.append(_member_row(varied, folders[k]))
        else:
            error = (folders[k] / "error.txt").read_text().strip() if (
                folders[k] / "error.txt").exists() else "no summary.json"
            rows.append(_row(varied, {}, "", folders[k]) | dict(error=error))
    write_scan(folder, rows, list(cfg.scan_axes(config)))
    return rows


def _run_singles(work: list[tuple[dict, Path, str]], jobs: int, say) -> None:
    """Run or resume single-run members, members of one packing in one queue, `jobs` queues
    side by side (separate processes when `jobs` > 1, each on a core of its own)."""
    queues: dict = {}
    for member, member_folder, state in work:
        key = (member["packing"]["file"], packing_key(PackingSpec.from_config(member)))
        queues.setdefault(key, []).append((member, member_folder, state))
    if jobs <= 1:
        for queue in queues.values():
            for item in queue:
                _run_single(*item, say)
        return
    import queue as queue_mod
    from concurrent.futures import ThreadPoolExecutor

    from ..process.threads import STARTING_CORES

    # one core per job slot, from the cores jaxgran could use when it was imported (the
    # sweep itself may have been restricted to one by JAXGRAN_CPU_THREADS)
    cores = queue_mod.Queue()
    for k in range(jobs):
        cores.put(STARTING_CORES[k % len(STARTING_CORES)])

    def run_queue(items):
        core = cores.get()
        try:
            _run_queue_in_processes(items, core, say)
        finally:
            cores.put(core)

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        for done in [pool.submit(run_queue, items) for items in queues.values()]:
            done.result()


class _MemberLock:
    """An exclusive lock on a member folder (`.lock`, `fcntl.flock`) while a process of this
    sweep runs it, so that two sweeps on one folder (or a rerun while an earlier child still
    runs) never write one member at once. Released when the holder exits, even killed."""

    def __init__(self, member_folder: Path):
        self.path = member_folder / ".lock"

    def __enter__(self) -> bool:
        import fcntl

        self.fh = open(self.path, "w")  # noqa: SIM115 - held until __exit__
        try:
            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        return True

    def __exit__(self, *exc):
        self.fh.close()  # releases the lock


def _busy(member_folder: Path) -> None:
    atomic.write_text(member_folder / "error.txt", f"{member_folder} is being run by another "
                      "process (its .lock is held): not run again here")


def _run_single(member: dict, member_folder: Path, state: str, say) -> None:
    member_folder.mkdir(parents=True, exist_ok=True)
    with _MemberLock(member_folder) as mine:
        if not mine:
            return _busy(member_folder)
        (member_folder / "error.txt").unlink(missing_ok=True)
        try:
            if state == "checkpoint":
                say(f"  resuming {member_folder.name}")
                experiment.resume(member_folder, quiet=True)
            else:
                say(f"  running {member_folder.name}")
                experiment.run(member, member_folder, quiet=True)
        except Exception as err:  # noqa: BLE001 - reported in the table, never lost
            # a guard stop wrote its summary.json (a result); anything else is an error
            if not (member_folder / "summary.json").exists():
                atomic.write_text(member_folder / "error.txt", f"{type(err).__name__}: {err}")


def _run_queue_in_processes(queue, core: int, say) -> None:
    import os
    import subprocess
    import sys

    # the member's own core, and its death with the sweep (a killed sweep leaves no member
    # running, so a rerun cannot start a second writer): both set by the member process
    # itself at start (`process.threads`), not by a preexec_fn, which would fork a
    # multithreaded JAX process
    env = dict(os.environ, JAXGRAN_CPU_LIST=str(core), JAXGRAN_CPU_THREADS="1",
               JAXGRAN_PARENT_PID=str(os.getpid()))
    for member, member_folder, state in queue:
        member_folder.mkdir(parents=True, exist_ok=True)
        with _MemberLock(member_folder) as mine:
            if not mine:
                _busy(member_folder)
                continue
            (member_folder / "error.txt").unlink(missing_ok=True)
            if state == "checkpoint":
                command = ["resume", str(member_folder), "--quiet"]
            else:
                cfg.save(dict(member, output=dict(member["output"], dir=str(member_folder))),
                         member_folder / "config.toml")
                command = ["run", str(member_folder / "config.toml"), "--out",
                           str(member_folder), "--quiet"]
            say(f"  {command[0]} {member_folder.name} (separate process, core {core})")
            done = subprocess.run([sys.executable, "-m", "jaxgran.cli", *command], env=env,
                                  capture_output=True, text=True)
            if not (member_folder / "summary.json").exists():
                last = (done.stderr.strip().splitlines()
                        or [f"exit status {done.returncode}"])[-1]
                atomic.write_text(member_folder / "error.txt", last)


def sweep(configs: list[dict], out_dir: str | Path, cluster: str | None = None,
          retries: int = 1, workers: int = 2, jobs: int = 1) -> list[dict]:
    """Run a list of scan configs (each one or more batches) and gather one table.

    A sweep run again with the same arguments continues where it stopped
    (`resumable_scan`): finished members are skipped, checkpointed ones resumed.

    **Arguments:**
    - `configs`: resolved configs (list-valued keys allowed); scan `k` writes into
      `out_dir/scan_NNN/`.
    - `cluster`: `None` runs the scans here, one after another (no server); `"local"` starts a
      Dask `LocalCluster` of `workers` processes on this machine; an address such as
      `"tcp://scheduler:8786"` sends the scans to that existing Dask scheduler (its workers
      need jaxgran installed and `out_dir` on a shared file system).
    - `retries`: a scan that raises is run again up to this many times (Dask's own retries on
      a cluster); after that each of its members is reported with the error.
    - `jobs`: single-run members (`run.checkpoint_every` set) run this many side by side, each
      in its own process (here, without `cluster`).

    **Returns:** the rows of `sweep.csv` (a `scan` column, then each scan's `scan.csv` rows).
    """
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    for config in configs:
        plan(config)  # every member of every scan checked before anything runs
    targets = [str(folder / f"scan_{k:03d}") for k in range(len(configs))]
    if cluster is None:
        outcomes = [_in_process(config, target, retries, jobs)
                    for config, target in zip(configs, targets, strict=True)]
    else:
        outcomes = _on_dask(configs, targets, cluster, retries, workers)
    rows = []
    for k, (config, outcome) in enumerate(zip(configs, outcomes, strict=True)):
        if isinstance(outcome, BaseException):
            # the scan failed: one row per member it should have run, with the error
            for varied, _ in cfg.members(config):
                rows.append(dict(scan=k, **varied, error=f"{type(outcome).__name__}: "
                                                         f"{outcome}"))
        else:
            rows.extend(dict(scan=k, **row) for row in outcome)
    _write_sweep(folder / "sweep.csv", rows)
    return rows


def _in_process(config: dict, target: str, retries: int, jobs: int = 1):
    for attempt in range(retries + 1):
        try:
            return _scan_task(config, target, jobs)
        except Exception as err:  # noqa: BLE001 - reported in the table, never lost
            if attempt == retries:
                return err
    raise AssertionError("unreachable")


def _on_dask(configs, targets, cluster: str, retries: int, workers: int) -> list:
    from distributed import Client, LocalCluster, wait

    local = None
    if cluster == "local":
        # one thread per worker: JAX already uses the cores a worker process has
        local = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                             dashboard_address=None)
        client = Client(local)
    else:
        client = Client(cluster)
    try:
        futures = [client.submit(_worker_scan_task, config, target, retries=retries,
                                 pure=False)
                   for config, target in zip(configs, targets, strict=True)]
        wait(futures)
        return [f.exception() if f.status == "error" else f.result() for f in futures]
    finally:
        client.close()
        if local is not None:
            local.close()


def _write_sweep(path: Path, rows: list[dict]) -> None:
    columns: list[str] = []
    for row in rows:
        columns.extend(c for c in row if c not in columns)
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns, lineterminator="\n", restval="")
    writer.writeheader()
    writer.writerows(rows)
    atomic.write_text(path, text.getvalue())
