"""The performance table of issue 8 in one command: particle-steps per second and peak memory
against N and batch size, for the step alone and for a run with the sampled analyses, beside
LAMMPS (1 and 2 processes) on the same data.

    python benchmarks/suite.py [--sizes 2000 8000 32000 188000] [--batches 1 2 4 8]
        [--batch-n 2000] [--steps 2000] [--no-lammps] [--lammps-max-n 300000]
        [--data 188000=paper.data] [--rounds 3] [--repeats 3]

For each size, in a fresh worker process (so that the peak RSS is that size's):

- the configuration: the dense packing of bench_engine.py (phi = 0.8, half dumbbells,
  `benchmarks/data/dense_<N>_phi0.8.data`) where it is cached or quick to grow (N <= 8 000),
  otherwise `bench_engine.atoms_for`'s lattice (also half dumbbells, spaced: phi 0.49
  in the table), or the data file `--data N=FILE` names for
  that size (for example a paper-size packing of `jaxgran pack`: `jaxgran pack
  studies/box_ladder/configs/h3.0_seed1.toml --no-store --out paper.data` gives the paper's
  283 465 atoms, with `--set system.lx=1.0 --set system.h=1.0` 31 421 atoms at the same
  phi = 0.82; the lattice is a gas with almost no contacts, where the pair kernel is a small
  part of the step). N counts atoms (a dumbbell's two lobes are two), and so does
  `--lammps-max-n`;
- **step**: `simulate` with the bare observables (drag, N_c), after a warm-up that compiles
  the chunk and the rebuild, `--repeats` calls of `--steps` steps one after another
  (rebuilds included), the fastest of them (all are in the JSON; a call in which the lists
  grew, which recompiles, is set aside and another made, up to twice, and the discarded calls
  are listed in the JSON);
- **run**: the same, continuing, with `analysis.observer` (contacts re-evaluated at every
  sample: stress per particle, profile ahead, angular distribution, contact types, overlap
  guard), sampling every 100 steps as a drag run does; coarse-grained field frames are not
  included (their cost is `benchmarks/analysis_cost.py`'s);
- both on 1 and on 2 cores (`JAXGRAN_CPU_THREADS`, one worker each), as LAMMPS runs on 1
  and 2 ranks (`bench_engine.run_lammps_size`, same atoms, its loop time); the ratios compare
  the best of each. `--rounds R` runs every worker and LAMMPS R times, alternated (1 core, 2
  cores, 1, 2, ...), and keeps each one's best and its range: a host whose speed swings
  between processes (this project's cloud CPUs: 5-50%) then falls on both alike, and the
  best is the figure least affected by what else the host runs; the round trip of a cache
  line between the first two cores, before and after each size (`probes/core_latency.c`),
  says how far apart the host had placed them;

Then a batch table at `--batch-n`, on all cores: `simulate_batch` of B members (mu from 0.3
to 0.5) against B single runs, each timed after an untimed call of the same shapes.

float64 throughout: float32 has not been shown accurate for this study (not measured). Prints
both tables as markdown and writes `benchmarks/results/suite_<date>.json` (with the time of
day added where that file exists; `--out` names another).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for p in (ROOT, HERE):
    if p not in sys.path:
        sys.path.insert(0, p)

import bench_engine as be  # noqa: E402
from cpu_pool import core_round_trip_ns  # noqa: E402

WARMUP = 600  # compiles the chunk and the rebuild between chunks (bench_engine's finding)
DENSE_GROW_MAX = 8000


def configuration(n_target: int, files: dict | None = None):
    """`(source, atoms, h, kind)`: the file `files` names for the size, a dense packing if
    cached (or small), else the lattice."""
    import jaxgran

    if n_target in (files or {}):
        path = os.path.abspath(files[n_target])
        atoms = jaxgran.read_data(path)
        t = atoms.types
        return path, atoms, float(max(atoms.position[t == 4, 1])), f"file {os.path.basename(path)}"
    path = os.path.join(HERE, "data", f"dense_{n_target}_phi0.8.data")
    if os.path.exists(path) or n_target <= DENSE_GROW_MAX:
        path, atoms, h = be.load_or_make_dense(n_target)
        return path, atoms, h, "dense (grown)"
    h = be.choose_height(n_target)
    return repr(h), be.atoms_for(h), h, "lattice"


def worker(source: str, steps: int, repeats: int) -> dict:
    import jax

    import jaxgran
    jaxgran.setup()  # float64 and the cores: importing jaxgran does neither
    from jaxgran import analysis

    atoms = jaxgran.read_data(source) if source.endswith(".data") else be.atoms_for(float(source))
    system, state0, _ = jaxgran.from_atoms(atoms, inertia="sphere", intruder_velocity=be.V)
    params = jaxgran.ContactParams(mu=0.5)
    t0 = time.perf_counter()
    state0, lists0, _, _ = jaxgran.simulate(state0, system, params, be.DT, 0)
    setup_s = time.perf_counter() - t0
    from jaxgran.process import threads as process_threads

    out = dict(n_mobile=system.n_mobile, setup_s=setup_s, list_capacity=int(lists0.capacity),
               cpu_runtime=getattr(process_threads, "RUNTIME", None))
    def timed(state, lists, n_steps, observe):
        t0 = time.perf_counter()
        state, lists, _, info = jaxgran.simulate(state, system, params, be.DT, n_steps,
                                                 sample_every=be.SAMPLE_EVERY, lists=lists,
                                                 observe=observe)
        jax.block_until_ready(state)
        return state, lists, info, time.perf_counter() - t0

    # each phase continues from the last one's state and lists: a warm-up that compiles the
    # chunk and the rebuild (and lets the lists grow to the contacts that form), then
    # `repeats` timed calls, one after another, of which the fastest is the figure (as
    # cpu_pool.py's workers do; benchmarks/RESULTS.md, "An AVX2 Zen 1 machine": one process's
    # calls differed by up to 1.65x); the sampled-analyses run comes after the bare one. A
    # timed call in which the lists grew (a reallocation compiles the chunk anew, seconds) is
    # set aside and another made, up to twice: the figure is the stepping's, not a compilation's
    state, lists = state0, lists0
    for name, observe in (("step", None), ("run", analysis.observer(be.DT))):
        state, lists, warm_info, warm = timed(state, lists, WARMUP, observe)
        kept, discarded = [], []
        while len(kept) < repeats:
            state, lists, info, wall = timed(state, lists, steps, observe)
            if info.reallocations == 0 or len(discarded) == 2:
                kept.append((wall, info))
            else:
                discarded.append(dict(wall_s=wall, reallocations=info.reallocations))
        wall, info = min(kept, key=lambda item: item[0])
        out[name] = dict(pps=system.n_mobile * steps / wall, wall_s=wall, warmup_s=warm,
                         walls_s=[w for w, _ in kept],
                         rebuilds=info.rebuilds, reallocations=info.reallocations,
                         warmup_reallocations=warm_info.reallocations,
                         discarded_for_reallocation=discarded,
                         redone_chunks=info.redone_chunks, list_capacity=int(lists.capacity),
                         peak_rss_mb=be.peak_rss_mb())
    return out


def run_worker(source: str, steps: int, threads: int, repeats: int) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", source, "--steps", str(steps),
           "--repeats", str(repeats)]
    env = dict(os.environ, JAXGRAN_CPU_THREADS=str(threads))
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"worker failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    line = [s for s in proc.stdout.splitlines() if s.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def batch_rows(n_target: int, batches, steps: int, rounds: int = 1) -> list[dict]:
    import jax
    import numpy as np

    import jaxgran
    jaxgran.setup()  # float64 and the cores: importing jaxgran does neither
    from jaxgran.batch import simulate_batch, stack

    source, atoms, _, kind = configuration(n_target)
    system, state, _ = jaxgran.from_atoms(atoms, inertia="sphere", intruder_velocity=be.V)

    def timed(fn):
        fn()
        t0 = time.perf_counter()
        fn()
        return time.perf_counter() - t0

    rows = []
    for b in batches:
        members = [jaxgran.ContactParams(mu=float(mu))
                   for mu in (np.linspace(0.3, 0.5, b) if b > 1 else [0.5])]

        def batch(members=members, b=b):
            results = simulate_batch(stack([state] * b), stack([system] * b), stack(members),
                                     be.DT, [steps] * b, sample_every=be.SAMPLE_EVERY)
            jax.block_until_ready(results[-1].state)

        def singles(members=members):
            for p in members:
                jax.block_until_ready(jaxgran.simulate(state, system, p, be.DT, steps,
                                                       sample_every=be.SAMPLE_EVERY)[0])

        n = system.n_mobile
        # alternated `rounds` times, the best of each
        t_batch, t_singles = float("inf"), float("inf")
        for _ in range(rounds):
            t_batch, t_singles = min(t_batch, timed(batch)), min(t_singles, timed(singles))
        rows.append(dict(B=b, n_mobile=n, configuration=kind, steps=steps,
                         batch_pps=b * n * steps / t_batch,
                         singles_pps=b * n * steps / t_singles,
                         peak_rss_mb=be.peak_rss_mb()))
        print(f"  B = {b}: batch {rows[-1]['batch_pps']:.3g} pps, singles "
              f"{rows[-1]['singles_pps']:.3g} pps", flush=True)
    return rows


def size_table(rows) -> str:
    out = ["| N | configuration | phi | step pps, 1 core | step pps, 2 cores | run pps, 1 core | "
           "run pps, 2 cores | peak RSS MB | LAMMPS 1-proc pps | LAMMPS 2-proc pps | "
           "best step / best LAMMPS | best run / best LAMMPS | step 2 cores / 1 core "
           "(efficiency) | rounds: step pps 1 core, 2 cores (min-max) |",
           "|" + "---|" * 14]
    for r in rows:
        j = r["jaxgran"]
        cores = [j.get(k) for k in ("1", "2")]
        step = [c["step"]["pps"] if c else None for c in cores]
        run = [c["run"]["pps"] if c else None for c in cores]
        rss = max(c["run"]["peak_rss_mb"] for c in cores if c)
        lp = [r["lammps"].get(k, {}).get("pps") for k in ("1", "2")]
        best = max([p for p in lp if p is not None], default=None)
        best_step = max(p for p in step if p is not None)
        best_run = max(p for p in run if p is not None)
        out.append(
            f"| {r['n_mobile']} | {r['configuration']} | {r['phi']:.3f} | "
            f"{be.fmt(step[0])} | {be.fmt(step[1])} | {be.fmt(run[0])} | {be.fmt(run[1])} | "
            f"{rss:.0f} | {be.fmt(lp[0])} | {be.fmt(lp[1])} | "
            f"{be.fmt(best_step / best if best else None, '.2f')} | "
            f"{be.fmt(best_run / best if best else None, '.2f')} | "
            f"{_gain(step)} | {_spread(r.get('jaxgran_rounds', {}))} |")
    return "\n".join(out)


def _gain(step) -> str:
    """`2 cores / 1 core (efficiency)` of the best step figures, or nothing."""
    if step[0] is None or step[1] is None:
        return ""
    return f"{step[1] / step[0]:.2f} ({step[1] / (2 * step[0]):.2f})"


def _spread(rounds: dict) -> str:
    """Each thread count's step pps over the rounds, `min-max (R)`, where there were several."""
    cells = [f"{min(v):.3g}-{max(v):.3g} ({len(v)})" for _, v in sorted(rounds.items())
             if len(v) > 1]
    return ", ".join(cells)


def batch_table(rows) -> str:
    out = ["| B | N per member | batch pps | B single runs pps | batch / singles | peak RSS MB |",
           "|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['B']} | {r['n_mobile']} | {be.fmt(r['batch_pps'])} | "
                   f"{be.fmt(r['singles_pps'])} | {r['batch_pps'] / r['singles_pps']:.2f} | "
                   f"{r['peak_rss_mb']:.0f} |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[2000, 8000, 32000, 188000])
    ap.add_argument("--batches", type=int, nargs="*", default=[1, 2, 4, 8],
                    help="batch sizes of the batch table (none: no batch table)")
    ap.add_argument("--batch-n", type=int, default=2000)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2],
                    help="cores jaxgran may use (JAXGRAN_CPU_THREADS), one worker each")
    ap.add_argument("--no-lammps", action="store_true")
    ap.add_argument("--lammps-max-n", type=int, default=300000)
    ap.add_argument("--data", nargs="*", default=[], metavar="N=FILE",
                    help="use this LAMMPS data file for size N")
    ap.add_argument("--out", default=None)
    ap.add_argument("--rounds", type=int, default=1,
                    help="run each worker and LAMMPS this many times, alternated; keep the best")
    ap.add_argument("--repeats", type=int, default=3,
                    help="timed calls per worker, one after another; keep the fastest")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.steps % be.SAMPLE_EVERY:
        ap.error(f"--steps must be a multiple of {be.SAMPLE_EVERY}")
    if a.worker is not None:
        print("RESULT " + json.dumps(worker(a.worker, a.steps, a.repeats)), flush=True)
        return

    try:
        files = {int(k): v for k, v in (item.split("=", 1) for item in a.data)}
    except ValueError:
        ap.error("--data takes N=FILE items")
    rows, lammps_version = [], None
    for n_target in a.sizes:
        source, atoms, h, kind = configuration(n_target, files)
        n = be.n_mobile_of(atoms)
        row = dict(n_target=n_target, n_mobile=n, configuration=kind, h=h,
                   phi=be.area_fraction(atoms, h), lammps={})
        print(f"[N = {n} ({kind}), phi = {row['phi']:.3f}]", flush=True)
        row["jaxgran"], row["jaxgran_rounds"], row["lammps_rounds"] = {}, {}, {}
        lammps = not a.no_lammps and n <= a.lammps_max_n
        # how far apart the host placed the first two cores, before and after (it changed
        # from ~100 to ~500 ns within minutes on this project's cloud machines, and with it
        # what a second thread gains: benchmarks/RESULTS.md, "A team of helper threads")
        row["core_round_trip_ns"] = [core_round_trip_ns()]
        for _ in range(a.rounds):  # alternated: a swing of the host falls on every setting
            for threads in a.threads:
                j = run_worker(source, a.steps, threads, a.repeats)
                row["jaxgran_rounds"].setdefault(str(threads), []).append(j["step"]["pps"])
                best = row["jaxgran"].get(str(threads))
                if best is None or j["step"]["pps"] > best["step"]["pps"]:
                    row["jaxgran"][str(threads)] = j
                print(f"  jaxgran on {threads} core(s): step {j['step']['pps']:.3g} pps, run "
                      f"{j['run']['pps']:.3g} pps, setup {j['setup_s']:.1f} s, peak RSS "
                      f"{j['run']['peak_rss_mb']:.0f} MB", flush=True)
            for p in (1, 2) if lammps else ():
                r = be.run_lammps_size(atoms, a.steps, p)
                lammps_version = lammps_version or r["version"]
                row["lammps_rounds"].setdefault(str(p), []).append(r["pps"])
                if r["pps"] > row["lammps"].get(str(p), {}).get("pps", 0.0):
                    row["lammps"][str(p)] = r
                print(f"  LAMMPS {p} proc: {r['pps']:.3g} pps", flush=True)
        row["core_round_trip_ns"].append(core_round_trip_ns())
        print(f"  core-to-core round trip before and after: {row['core_round_trip_ns']} ns",
              flush=True)
        rows.append(row)
    print(f"[batches at N ~ {a.batch_n}]", flush=True)
    brows = batch_rows(a.batch_n, a.batches, a.steps, a.rounds) if a.batches else []

    md = size_table(rows) + "\n\n" + (batch_table(brows) if brows else "")
    print()
    print(md)
    out = a.out or default_out(os.path.join(HERE, "results"))
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as fh:
        json.dump(dict(date=datetime.datetime.now().isoformat(timespec="seconds"),
                       command=" ".join(["python", "benchmarks/suite.py"] + sys.argv[1:]),
                       steps=a.steps, warmup_steps=WARMUP, repeats=a.repeats, dt=be.DT,
                       machine=be.machine_info(lammps_version), sizes=rows, batches=brows,
                       table_markdown=md), fh, indent=1)
    print(f"\nwrote {out}")


def default_out(folder: str) -> str:
    """`suite_<date>.json` in `folder`, or `suite_<date>_<HHMMSS>.json` where a run of the
    same day wrote that one already (an earlier run's results are never overwritten)."""
    now = datetime.datetime.now()
    path = os.path.join(folder, f"suite_{now.date()}.json")
    if os.path.exists(path):
        path = os.path.join(folder, f"suite_{now.date()}_{now:%H%M%S}.json")
    return path


if __name__ == "__main__":
    main()
