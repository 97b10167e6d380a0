"""The step on 1 and 2 cores with the native pair kernels split over threads (issue 19), and
where its time goes: the kernel or the JAX parts (integration, rigid bodies, intruder).

    JAXGRAN_CPU_THREADS=2 python benchmarks/parallel_step.py --n 8000 [--rounds 5]
        [--data PACKING.data] [--steps 2000] [--min-slots 4096] [--out results/parallel_step.jsonl]
    python benchmarks/parallel_step.py --table results/parallel_step.jsonl

One process measures one thread count (XLA sizes its pool once per process): run it once per
`JAXGRAN_CPU_THREADS`. On the dense packing of `benchmarks/data/` (bench_engine.py's; or the
data file `--data` names), after a
400-step `simulate`, compiled variants alternated in the process, min (median) over
`--rounds`:

- `step`: 100-step scans of `integrate.step` on fixed lists, the kernels split as configured
  (`native.PIECES = None`: one piece per thread) and, where there are several threads, in one
  piece (the serial kernel, same process);
- `jax_parts`: the same scans with the pair kernel replaced by a stand-in of no cost (forces
  proportional to the positions): what the rest of the step costs; `step - jax_parts` is the
  kernel's share;
- `kernel`: the pair forces alone, 100 calls in a scan; `vjp`: their vjp alone, 20 calls;
- `rebuild`: the lists rebuilt (`neighbors.rebuild`: the native half list, split over the
  threads, and the pair constants); `rebuild, springs carried`: and the springs moved to
  their new slots (`neighbors.carry_springs`), as `simulate` does at every rebuild;
- `simulate`: particle-steps/s of a `--steps`-step `simulate` (rebuilds included; bare
  observables), after a 600-step warm-up, as `suite.py`'s "step" column, best of 2;
- on two or more threads, `simulate` with the kernels split and in one piece, alternated
  `--rounds` times in the process (`split_against_serial`): the split's gain where the host's
  swings fall on both alike (the table's last column, best / best).

Appends one JSON line per run to `--out`; `--table` prints the markdown of a file of them.
Figures in benchmarks/RESULTS.md ("a parallel native step").
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [os.path.dirname(HERE), HERE]

import jaxgran  # noqa: E402

getattr(jaxgran, "setup", lambda: None)()  # float64 and the cores, where setup() exists

import jax  # noqa: E402
from bench_engine import DT, SAMPLE_EVERY, V, load_or_make_dense  # noqa: E402

from jaxgran import forces, integrate, native  # noqa: E402
from jaxgran import neighbors as nl  # noqa: E402
from jaxgran.simulation import default_skin  # noqa: E402

SCAN = 100  # steps (or kernel calls) per timed scan


def compiled(function, args, pieces=None, stand_in=False, jax_halves=False):
    """`function` jitted and compiled with `native.PIECES = pieces`, with the pair kernel
    replaced by a stand-in, or with the step's two halves in JAX instead of the native
    kernels (`integrate.NATIVE_STEP = False`)."""
    kept = native.PIECES, native.grain_forces, integrate.NATIVE_STEP
    native.PIECES = pieces
    integrate.NATIVE_STEP = not jax_halves
    if stand_in:
        native.grain_forces = _stand_in
    try:
        # a new function object each time: jit reuses the trace of one it has seen
        return jax.jit(lambda *a: function(*a)).lower(*args).compile()
    finally:
        native.PIECES, native.grain_forces, integrate.NATIVE_STEP = kept


def _stand_in(position, velocity, spin, spring, lists, system, params, dt, update_spring):
    """The kernel's outputs at the cost of one multiplication: data-dependent (XLA cannot
    fold them away), too small to move anything."""
    n = system.n_mobile
    return position[:n] * 1e-30, spin[:n] * 1e-30, spring


def timing(functions: dict, args, rounds: int) -> dict:
    """Seconds per call of each function: min and median over `rounds`, alternated."""
    times = {name: [] for name in functions}
    for _ in range(rounds):
        for name, f in functions.items():
            jax.block_until_ready(f(*args))
            t0 = time.perf_counter()
            jax.block_until_ready(f(*args))
            times[name].append(time.perf_counter() - t0)
    return {name: (min(t), statistics.median(t)) for name, t in times.items()}


def programs(system, params, threads: int):
    """The timed functions of `(state, lists)` and how many steps or calls each does."""
    def steps(state, lists):
        def body(s, _):
            return integrate.step(s, system, lists, params, DT), None
        return jax.lax.scan(body, state, None, length=SCAN)[0]

    def kernel(state, lists):
        p = state.particles

        def body(x, _):
            # the next call's positions depend on this one's forces: no hoisting
            f, t, s = forces.grain_forces(x, p.velocity, p.spin, state.springs.grain, lists,
                                          system, params, DT, True)
            return x.at[0, 0].add(1e-30 * (f[0, 0] + t[0] + s[0, 0])), None
        return jax.lax.scan(body, p.position, None, length=SCAN)[0]

    def vjp(state, lists):
        p = state.particles

        def body(x, _):
            outputs, back = jax.vjp(lambda y: forces.grain_forces(
                y, p.velocity, p.spin, state.springs.grain, lists, system, params, DT, True), x)
            return x + 1e-30 * back(outputs)[0], None
        return jax.lax.scan(body, p.position, None, length=SCAN // 5)[0]

    skin = default_skin(system)

    def rebuild(state, lists):
        return nl.rebuild(lists, state, system, skin)

    def rebuild_and_carry(state, lists):
        new = nl.rebuild(lists, state, system, skin)
        return new, nl.carry_springs(lists, new, state.springs)

    table = {"step": (steps, SCAN, {}), "jax_parts": (steps, SCAN, dict(stand_in=True)),
             "kernel": (kernel, SCAN, {}), "vjp": (vjp, SCAN // 5, {}),
             "rebuild": (rebuild, 1, {}), "rebuild, springs carried": (rebuild_and_carry, 1, {}),
             "step, JAX halves": (steps, SCAN, dict(jax_halves=True)),
             "jax_parts, JAX halves": (steps, SCAN, dict(stand_in=True, jax_halves=True))}
    if threads > 1:
        table["step, one piece"] = (steps, SCAN, dict(pieces=1))
        table["kernel, one piece"] = (kernel, SCAN, dict(pieces=1))
        table["vjp, one piece"] = (vjp, SCAN // 5, dict(pieces=1))
    return table


def simulate_pps(state, lists, system, params, steps: int, jax_halves=False) -> float:
    """Particle-steps/s of a `steps`-step `simulate` after a 600-step warm-up, best of 2 (with
    the step's halves in JAX: `jax_halves`)."""
    kept = integrate.NATIVE_STEP
    integrate.NATIVE_STEP = not jax_halves
    jax.clear_caches()  # simulate's programs are traced anew with the switch as it is now
    try:
        state, lists, _, _ = jaxgran.simulate(state, system, params, DT, 600, lists=lists,
                                              sample_every=SAMPLE_EVERY)
        best = 0.0
        for _ in range(2):
            t0 = time.perf_counter()
            state, lists, _, _ = jaxgran.simulate(state, system, params, DT, steps,
                                                  lists=lists, sample_every=SAMPLE_EVERY)
            jax.block_until_ready(state)
            best = max(best, system.n_mobile * steps / (time.perf_counter() - t0))
    finally:
        integrate.NATIVE_STEP = kept
        jax.clear_caches()
    return best


def split_against_serial(state, lists, system, params, steps: int, rounds: int) -> dict:
    """Particle-steps/s of `steps`-step `simulate`s with the kernels split over the threads
    (`native.PIECES = None`) and in one piece (`PIECES = 1`, the serial kernels) in this one
    process, alternated `rounds` times: the split's gain measured where the host's swings fall
    on both alike (separate one- and two-thread processes differed by 5-50% on the same code).
    Each setting is traced anew (`jax.clear_caches`) and called once untimed per round.

    **Returns:** `{"split": [pps...], "one_piece": [pps...]}`."""
    kept = native.PIECES
    out = {"split": [], "one_piece": []}
    try:
        for _ in range(rounds):
            for name, pieces in (("split", None), ("one_piece", 1)):
                native.PIECES = pieces
                jax.clear_caches()
                state, lists, _, _ = jaxgran.simulate(state, system, params, DT, steps,
                                                      lists=lists, sample_every=SAMPLE_EVERY)
                t0 = time.perf_counter()
                state, lists, _, _ = jaxgran.simulate(state, system, params, DT, steps,
                                                      lists=lists, sample_every=SAMPLE_EVERY)
                jax.block_until_ready(state)
                out[name].append(system.n_mobile * steps / (time.perf_counter() - t0))
    finally:
        native.PIECES = kept
        jax.clear_caches()
    return out


def measure(n_target: int, rounds: int, steps: int, data: str | None = None) -> dict:
    atoms = jaxgran.read_data(data) if data else load_or_make_dense(n_target)[1]
    system, state, _ = jaxgran.from_atoms(atoms, inertia="sphere", intruder_velocity=V)
    params = jaxgran.ContactParams(mu=0.5)
    state, lists, _, _ = jaxgran.simulate(state, system, params, DT, 400,
                                          sample_every=SAMPLE_EVERY)
    threads = len(os.sched_getaffinity(0))
    args = (state, lists)
    table = programs(system, params, threads)
    variants = {name: compiled(f, args, **kw) for name, (f, _, kw) in table.items()}
    result = timing(variants, args, rounds)
    per_call_us = {name: [t / table[name][1] * 1e6 for t in result[name]] for name in result}
    return dict(n_mobile=system.n_mobile, slots=int(lists.capacity), threads=threads,
                min_slots_per_piece=native.MIN_SLOTS_PER_PIECE,
                rounds=rounds, us=per_call_us,
                simulate_pps=simulate_pps(state, lists, system, params, steps),
                simulate_pps_jax_halves=simulate_pps(state, lists, system, params, steps,
                                                     jax_halves=True),
                simulate_split_vs_one_piece=(
                    split_against_serial(state, lists, system, params, steps, rounds)
                    if threads > 1 else None),
                date=datetime.datetime.now().isoformat(timespec="seconds"),
                loadavg=os.getloadavg(), jax=jax.__version__)


def same_process(row: dict) -> str:
    """`split / one piece` of `split_against_serial`'s bests (and medians), or nothing."""
    pair = row.get("simulate_split_vs_one_piece")
    if not pair:
        return ""
    best = max(pair["split"]) / max(pair["one_piece"])
    median = statistics.median(pair["split"]) / statistics.median(pair["one_piece"])
    return f"{best:.2f} ({median:.2f})"


def markdown(rows: list[dict]) -> str:
    """The table of RESULTS.md from the JSON lines, one row per run, sorted by size and
    threads; the efficiency against the size's first one-thread run."""
    rows = sorted(rows, key=lambda r: (r["n_mobile"], r["threads"]))
    single = {}
    for r in rows:
        if r["threads"] == 1:
            single.setdefault(r["n_mobile"], r)
    out = ["| N (slots) | threads | simulate pps | efficiency | step us | kernel in the step "
           "us | JAX parts us | step, one-piece kernel us | kernel alone us (one piece) | "
           "vjp alone us (one piece) | rebuild us | rebuild, springs carried us | "
           "simulate split / one piece, same process |",
           "|" + "---|" * 13]
    for r in rows:
        n, t, us = r["n_mobile"], r["threads"], r["us"]
        one = single.get(n)
        eff = (f"{r['simulate_pps'] / (t * one['simulate_pps']):.2f}" if one and t > 1
               else "")
        threads = str(t)
        if r.get("min_slots_per_piece", native.MIN_SLOTS_PER_PIECE) != \
                native.MIN_SLOTS_PER_PIECE:
            threads += f" (pieces of {r['min_slots_per_piece']}+ slots)"

        def cell(name, us=us):
            return f"{us[name][0]:.0f} ({us[name][1]:.0f})" if name in us else ""

        def pair(name, us=us):
            alone = cell(name)
            return alone + (f" / {cell(name + ', one piece')}" if name + ", one piece" in us
                            else "")
        out.append(f"| {n} ({r['slots']}) | {threads} | {r['simulate_pps']:.3g} | {eff} | "
                   f"{cell('step')} | {us['step'][0] - us['jax_parts'][0]:.0f} | "
                   f"{cell('jax_parts')} | {cell('step, one piece')} | {pair('kernel')} | "
                   f"{pair('vjp')} | {cell('rebuild')} | {cell('rebuild, springs carried')} | "
                   f"{same_process(r)} |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=8000)
    ap.add_argument("--data", default=None,
                    help="a LAMMPS data file to measure instead of the dense packing of --n")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--out", default=os.path.join(HERE, "results", "parallel_step.jsonl"))
    ap.add_argument("--min-slots", type=int, default=None,
                    help="native.MIN_SLOTS_PER_PIECE for this run (default: the module's)")
    ap.add_argument("--table", default=None, help="print the markdown of this JSON-lines file")
    a = ap.parse_args(argv)
    if a.min_slots is not None:
        native.MIN_SLOTS_PER_PIECE = a.min_slots
    if a.table:
        with open(a.table) as fh:
            print(markdown([json.loads(line) for line in fh if line.strip()]))
        return
    if not native.available():
        sys.exit("the native kernels are not in use here (see the warning above)")
    row = measure(a.n, a.rounds, a.steps, a.data)
    print(json.dumps(row), flush=True)
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    with open(a.out, "a") as fh:
        fh.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
