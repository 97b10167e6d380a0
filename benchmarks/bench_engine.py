"""Throughput of the jaxgran engine against LAMMPS on the same configurations.

    python benchmarks/bench_engine.py [--sizes 2000 8000 32000] [--steps N] [--quick]

For each target size N (mobile grains: disks + dumbbell lobes) one configuration is built with
`jaxgran.lattice_atoms` (lx = 2h, h chosen so that the count is close to N) and run

1. in jaxgran (float64, dt = 2e-6, `ContactParams(mu=0.5)`, `inertia="sphere"`): a warm-up
   `simulate` call (compilation), then a timed `simulate` of `--steps` steps continuing from the
   warm-up's state and lists. Each size runs in a fresh subprocess (this script with
   `--worker`), so that the peak RSS is per size and XLA caches do not mix;
2. in LAMMPS (`jaxgran.lammps.run_lammps`, no dump) on 1 and 2 MPI ranks; the time is the
   "Loop time" LAMMPS reports for the `run`.

jaxgran runs once per `--threads` value (default 1 and all cores), each in its own worker with
`JAXGRAN_CPU_THREADS` set, as LAMMPS runs once per rank count; the ratio compares the best of
each.

Throughput is particle-steps per second: n_mobile * steps / wall time. The table is printed as
markdown and written with machine information to `benchmarks/results/engine_<date>.json`.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import resource
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

DT = 2e-6
V = 0.25
SAMPLE_EVERY = 100
WALL_DIAMETER = 0.01
INTRUDER_DIAMETER = 0.05
# sites per unit area of lattice_atoms(spacing=1.0): n_mobile ~ DENSITY * h^2 for lx = 2h
DENSITY = 36300.0


# --dumbbell-fraction travels to the worker processes through the environment
DUMBBELL_FRACTION = float(os.environ.get("JAXGRAN_BENCH_DUMBBELL_FRACTION", "0.5"))


def atoms_for(h: float):
    import jaxgran
    jaxgran.setup()  # float64 and the cores: importing jaxgran does neither

    return jaxgran.lattice_atoms(2.0 * h, h, dumbbell_fraction=DUMBBELL_FRACTION,
                                 intruder_diameter=INTRUDER_DIAMETER, speed=0.05, spacing=1.0,
                                 seed=0, intruder_velocity=V)


def n_mobile_of(atoms) -> int:
    t = np.asarray(atoms.types)
    return int(np.sum((t == 1) | (t == 2)))


def choose_height(n_target: int) -> float:
    """h (lx = 2h) whose configuration has the mobile count closest to `n_target`."""
    h = float(np.sqrt(n_target / DENSITY))
    best = None
    for _ in range(4):
        n = n_mobile_of(atoms_for(h))
        if best is None or abs(n - n_target) < abs(best[1] - n_target):
            best = (h, n)
        if n == n_target:
            break
        h *= float(np.sqrt(n_target / n))
    return round(best[0], 6)


def area_fraction(atoms, h: float) -> float:
    """Grain area / (lx (2h - wall diameter) - intruder area)."""
    t = np.asarray(atoms.types)
    d = np.asarray(atoms.diameter)
    grains = np.pi * 0.25 * np.sum(d[(t == 1) | (t == 2)] ** 2)
    lx = float(atoms.box[1] - atoms.box[0])
    free = lx * (2.0 * h - WALL_DIAMETER) - np.pi * 0.25 * np.sum(d[t == 3] ** 2)
    return float(grains / free)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


# --------------------------------------------------------------------------------------------
# jaxgran, in a worker process


def load_or_make_dense(n_target: int, phi: float = 0.8):
    """The dense packing for a size (made once by benchmarks/dense_packing.py, then cached in
    benchmarks/data/, which git ignores). Returns (path, atoms, h)."""
    import jaxgran
    jaxgran.setup()  # float64 and the cores: importing jaxgran does neither

    path = os.path.join(HERE, "data", f"dense_{n_target}_phi{phi}.data")
    if not os.path.exists(path):
        sys.path.insert(0, HERE)
        import dense_packing

        dense, _ = dense_packing.make(n_target, phi)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        jaxgran.write_data(path, dense)
    atoms = jaxgran.read_data(path)
    t = np.asarray(atoms.types)
    h = float(np.max(np.asarray(atoms.position)[t == 4, 1]))
    return path, atoms, h


def worker(h, steps: int, warmup_steps: int) -> dict:
    t_import = time.perf_counter()
    import jax

    import jaxgran
    jaxgran.setup()  # float64 and the cores: importing jaxgran does neither

    atoms = jaxgran.read_data(h) if isinstance(h, str) else atoms_for(h)
    system, state, _ = jaxgran.from_atoms(atoms, inertia="sphere", intruder_velocity=V)
    params = jaxgran.ContactParams(mu=0.5)
    rss_setup = peak_rss_mb()

    t0 = time.perf_counter()
    state, lists, _, info_w = jaxgran.simulate(state, system, params, DT, warmup_steps,
                                               sample_every=SAMPLE_EVERY)
    jax.block_until_ready(state)
    t_warm = time.perf_counter() - t0

    t0 = time.perf_counter()
    state, lists, samples, info = jaxgran.simulate(state, system, params, DT, steps,
                                                   sample_every=SAMPLE_EVERY, lists=lists)
    jax.block_until_ready(state)
    wall = time.perf_counter() - t0
    n = system.n_mobile
    return dict(
        n_mobile=n, n_walls=system.n_walls, steps=steps, warmup_steps=warmup_steps,
        warmup_s=t_warm, wall_s=wall, runinfo_wall_s=info.wall_time_s,
        pps=n * steps / wall, rebuilds=info.rebuilds, reallocations=info.reallocations,
        redone_chunks=info.redone_chunks, warmup_rebuilds=info_w.rebuilds,
        list_capacity=int(lists.capacity),
        intruder_capacity=int(lists.intruder_neighbors.shape[0]),
        peak_rss_mb=peak_rss_mb(), rss_after_setup_mb=rss_setup,
        final_drag=float(samples["drag"][-1]), final_step=int(state.step),
        total_s=time.perf_counter() - t_import,
    )


def run_worker(h, steps: int, warmup_steps: int, threads: int | None = None) -> dict:
    """One size in a fresh process; `threads`: the cores XLA may use (JAXGRAN_CPU_THREADS),
    None for all."""
    cmd = [sys.executable, os.path.abspath(__file__), "--worker",
           h if isinstance(h, str) else repr(h), "--steps", str(steps),
           "--warmup-steps", str(warmup_steps)]
    env = dict(os.environ)
    env.pop("JAXGRAN_CPU_THREADS", None)
    if threads is not None:
        env["JAXGRAN_CPU_THREADS"] = str(threads)
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"worker failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    line = [s for s in proc.stdout.splitlines() if s.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


# --------------------------------------------------------------------------------------------
# LAMMPS


def run_lammps_size(atoms, steps: int, nprocs: int) -> dict:
    from jaxgran.lammps import LammpsModel, run_lammps

    model = LammpsModel(kn=2e9, kt=2.456e9, gamma_n=8e6, gamma_t=8e6, mu=0.5, dt=DT,
                        inertia="sphere", intruder_velocity=V)
    t0 = time.perf_counter()
    res = run_lammps(atoms, model, n_steps=steps, dump_every=None, nprocs=nprocs)
    total = time.perf_counter() - t0
    n = n_mobile_of(atoms)
    m = re.search(r"Neighbor list builds = (\d+)", res.log)
    v = re.search(r"^LAMMPS \((.*?)\)", res.log, re.MULTILINE)
    return dict(nprocs=nprocs, n_mobile=n, steps=steps, loop_s=res.wall_time_s,
                process_s=total, pps=n * steps / res.wall_time_s,
                neighbor_builds=int(m.group(1)) if m else None,
                final_drag=float(np.hypot(*res.intruder_force[-1]))
                if res.intruder_force is not None else None,
                version=v.group(1) if v else None)


# --------------------------------------------------------------------------------------------
# reporting


def machine_info(lammps_version) -> dict:
    cpu = None
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    from jaxgran.core import native

    info = dict(cpu_model=cpu, cpu_vectors=native.vector_extension(), nproc=os.cpu_count(),
                nproc_available=len(os.sched_getaffinity(0)), platform=platform.platform(),
                python=platform.python_version(), lammps_version=lammps_version)
    try:
        from importlib import metadata

        info["jax_version"] = metadata.version("jax")
        info["jaxlib_version"] = metadata.version("jaxlib")
        info["jax_md_version"] = metadata.version("jax-md")
        info["lammps_wheel_version"] = metadata.version("lammps")
    except Exception:  # noqa: BLE001
        pass
    try:
        info["loadavg_start"] = os.getloadavg()
    except OSError:
        pass
    return info


def fmt(x, spec=".3g"):
    return "-" if x is None else format(x, spec)


def table(rows) -> str:
    """Markdown: jaxgran on 1 and 2 cores (JAXGRAN_CPU_THREADS) and LAMMPS on 1 and 2 ranks;
    the ratio is the best jaxgran figure over the best LAMMPS one."""
    out = ["| N | phi | jaxgran 1-core pps | jaxgran 2-core pps | jaxgran peak RSS MB | "
           "LAMMPS 1-proc pps | LAMMPS 2-proc pps | best jaxgran / best LAMMPS |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lp = [r["lammps"].get(k, {}).get("pps") for k in ("1", "2")]
        jp = [r.get("jaxgran_threads", {}).get(k, {}).get("pps") for k in ("1", "2")]
        if not any(jp):
            jp = [None, r["jaxgran"]["pps"]]
        best = max([p for p in lp if p is not None], default=None)
        ratio = max(p for p in jp if p is not None) / best if best else None
        r["ratio_jaxgran_over_best_lammps"] = ratio
        out.append(f"| {r['n_mobile']} | {r['phi']:.3f} | {fmt(jp[0])} | {fmt(jp[1])} | "
                   f"{r['jaxgran']['peak_rss_mb']:.0f} | {fmt(lp[0])} | {fmt(lp[1])} | "
                   f"{fmt(ratio, '.3f')} |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[2000, 8000, 32000])
    ap.add_argument("--steps", type=int, default=None, help="timed steps (default 2000)")
    ap.add_argument("--warmup-steps", type=int, default=None,
                    help="steps of the warm-up call (default: one 200-step chunk plus the "
                         "remainder of --steps, so that every chunk shape is compiled)")
    ap.add_argument("--nprocs", type=int, nargs="+", default=[1, 2], help="LAMMPS ranks")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, len(os.sched_getaffinity(0))],
                    help="cores jaxgran may use (JAXGRAN_CPU_THREADS), one worker each")
    ap.add_argument("--quick", action="store_true", help="sizes 500 2000, 200 steps")
    ap.add_argument("--no-lammps", action="store_true")
    ap.add_argument("--out", default=None, help="JSON path (default benchmarks/results/...)")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--dense", action="store_true",
                    help="benchmark on dense packings (phi = 0.8, made by growing the lattice; "
                         "cached in benchmarks/data/) instead of the lattice")
    ap.add_argument("--dumbbell-fraction", type=float, default=None,
                    help="fraction of grains that are dumbbells (default 0.5); 0 gives the "
                         "densest lattice, phi ~ 0.75")
    a = ap.parse_args(argv)
    if a.dumbbell_fraction is not None:
        global DUMBBELL_FRACTION
        DUMBBELL_FRACTION = a.dumbbell_fraction
        os.environ["JAXGRAN_BENCH_DUMBBELL_FRACTION"] = repr(a.dumbbell_fraction)

    if a.quick:
        if a.sizes == ap.get_default("sizes"):
            a.sizes = [500, 2000]
        a.steps = a.steps or 200
    steps = a.steps or 2000
    if steps % SAMPLE_EVERY:
        ap.error(f"--steps must be a multiple of {SAMPLE_EVERY}")
    # the warm-up must compile everything the timed call runs: the chunk and a rebuild between
    # chunks (200 steps each); a 200-step warm-up left the rebuild's compilation inside the
    # timed call (2k dense: 2.4e6 instead of 8e6 particle-steps/s)
    warmup = a.warmup_steps or (steps if steps <= 200 else 600 + steps % 200)

    if a.worker is not None:
        h = a.worker if a.worker.endswith(".data") else float(a.worker)
        print("RESULT " + json.dumps(worker(h, steps, warmup)), flush=True)
        return

    rows = []
    lammps_version = None
    for n_target in a.sizes:
        if a.dense:
            path, atoms, h = load_or_make_dense(n_target)
        else:
            h = choose_height(n_target)
            atoms = atoms_for(h)
        n = n_mobile_of(atoms)
        row = dict(n_target=n_target, n_mobile=n, lx=float(atoms.box[1] - atoms.box[0]), h=h,
                   phi=area_fraction(atoms, h), n_atoms=int(atoms.n_atoms), lammps={},
                   configuration="dense (grown)" if a.dense else "lattice")
        print(f"[N={n} (target {n_target}), lx={row['lx']:.4f} m, h={h:.4f} m, "
              f"phi={row['phi']:.3f}]", flush=True)
        row["jaxgran_threads"] = {}
        for threads in a.threads:
            j = run_worker(path if a.dense else h, steps, warmup, threads)
            row["jaxgran_threads"][str(threads)] = j
            print(f"  jaxgran on {threads} core(s): {j['pps']:.3g} pps, {j['wall_s']:.2f} s for "
                  f"{steps} steps, warm-up {j['warmup_s']:.1f} s ({warmup} steps), rebuilds "
                  f"{j['rebuilds']}, peak RSS {j['peak_rss_mb']:.0f} MB", flush=True)
        # "jaxgran": the figure on all cores, as the tables before the 1-core column had it
        row["jaxgran"] = row["jaxgran_threads"][str(max(a.threads))]
        if not a.no_lammps:
            for p in a.nprocs:
                r = run_lammps_size(atoms, steps, p)
                lammps_version = lammps_version or r["version"]
                row["lammps"][str(p)] = r
                print(f"  LAMMPS {p} proc: {r['pps']:.3g} pps, loop {r['loop_s']:.2f} s, "
                      f"{r['neighbor_builds']} neighbor builds", flush=True)
        rows.append(row)

    md = table(rows)
    print()
    print(md)
    out = a.out or os.path.join(
        HERE, "results", f"engine_{datetime.datetime.now():%Y-%m-%d}.json")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    doc = dict(date=datetime.datetime.now().isoformat(timespec="seconds"),
               command=" ".join([os.path.basename(sys.executable)] + sys.argv),
               steps=steps, warmup_steps=warmup, dt=DT, sample_every=SAMPLE_EVERY,
               machine=machine_info(lammps_version), results=rows, table_markdown=md)
    with open(out, "w") as fh:
        json.dump(doc, fh, indent=1)
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
