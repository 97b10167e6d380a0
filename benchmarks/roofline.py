"""The roofline of one jaxgran step: bytes and flops per particle-step against what this machine
can move and compute, and how far the measured step is from either limit.

    python benchmarks/roofline.py [PACKING.data ...] [--steps 200] [--repeats 7]

Default packings: the dense ones of bench_engine.py (`benchmarks/data/dense_*_phi0.8.data`):
N = 2 000 and 8 000, grown if missing, and 32 000 if `bench_engine.py --dense` has grown it
(minutes). For each packing, after a warm-up:

- **XLA's count**: `cost_analysis()` of one compiled `integrate.step` (fixed lists): the
  flops and the bytes each fused loop reads and writes, summed. Every loop reads its operands
  from memory, so this counts the recomputation and the intermediate buffers XLA chose.
- **The minimum**: what the step must move at least, by the data layout (each particle's
  position, velocity, spin, force and torque read and written once, each pair's indices,
  constants and spring read once and the spring written once, the gathers of both partners),
  and the flops of the step's jaxpr with every elementwise operation counted once (no
  recomputation).
- **The machine**: the DRAM bandwidth of a large copy and of a triad on every core at once
  (`all_core_bandwidth`: one numpy process per CPU, arrays far larger than the caches and
  written before the clock starts), through XLA the bandwidth of a triad `a + s b` on a
  2 MiB working set (L2), and the flop rate of a long fused chain of multiply-adds in
  float64.
- **The step**: a 200-step chunk timed (median of `--repeats`), particle-steps/s, the bytes
  and flops rates it implies, and the fraction of each limit.

Writes `benchmarks/results/roofline_<date>.json` and prints a markdown table.

This is the roofline of the JAX path (`JAXGRAN_NATIVE=off` unless set otherwise): XLA's
`cost_analysis` does not see inside the native kernels' custom calls, so with them it would
count only the rest of the step. With `JAXGRAN_NATIVE=auto` (the native step, the CPU's
default) the XLA columns count only XLA's part; the minimum bytes and flops are those of the
JAX step either way (the same model), so the last two columns, the minimum bytes over the
measured step time against the machine's DRAM triad, are the roofline of the native step:

    JAXGRAN_NATIVE=auto JAXGRAN_CPU_THREADS=2 python benchmarks/roofline.py
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
# the JAX path: XLA cannot count the bytes and flops of a custom call
os.environ.setdefault("JAXGRAN_NATIVE", "off")
for p in (ROOT, HERE):
    if p not in sys.path:
        sys.path.insert(0, p)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from bench_engine import DT, V, fmt, load_or_make_dense  # noqa: E402

jax.config.update("jax_enable_x64", True)

#: elementwise primitives: each counts one flop per output element (a square root or a
#: division counts one, as do compares and selects)
ELEMENTWISE = {"add", "sub", "mul", "div", "neg", "abs", "sqrt", "rsqrt", "max", "min",
               "select_n", "lt", "gt", "le", "ge", "eq", "ne", "and", "or", "not", "round",
               "sign", "integer_pow", "square", "floor", "exp", "log", "pow", "rem"}
#: bytes a pair slot must move: pair_i, pair_j (4 + 4), candidate (1), radius_i, radius_j,
#: m_eff, reduced_radius (4 x 8), spring read and written (2 x 16), and the gathers of
#: position, velocity and spin of both particles (2 x 5 x 8, from cache when sorted)
PAIR_BYTES = 4 + 4 + 1 + 32 + 32 + 80
#: bytes a particle must move: position, velocity, force (2 x 8 each), spin, torque (8 each),
#: read and written, plus the force scatter's read-modify-write (24 + 24)
PARTICLE_BYTES = 2 * 64 + 48


def jaxpr_flops(jaxpr) -> int:
    """Elementwise operations of a jaxpr, one per output element, each counted once: the
    step's flops without any recomputation (sub-jaxprs of jit and custom rules included)."""
    total = 0
    for eqn in jaxpr.eqns:
        if eqn.primitive.name in ELEMENTWISE:
            total += sum(int(np.prod(v.aval.shape)) for v in eqn.outvars)
        for param in eqn.params.values():
            inner = getattr(param, "jaxpr", None)
            if inner is not None:
                total += jaxpr_flops(getattr(inner, "jaxpr", inner))
    return total


def median_time(fn, *args, repeats=7):
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def machine_limits(every_core: dict, repeats=5):
    """`every_core` (`all_core_bandwidth`: the DRAM bandwidth, bytes/s, of a big copy and
    triad on every core at once) with, through XLA, the bandwidth of an L2-sized triad and
    the fused multiply-add rate (flops/s)."""
    small = 2**17  # 1 MiB per array: three arrays in L2
    sa, sb = jnp.ones(small), jnp.full(small, 2.0)

    @jax.jit
    def triad_loop(x, y):
        return jax.lax.fori_loop(0, 200, lambda k, z: z + 1.5 * y, x)

    t_small = median_time(triad_loop, sa, sb, repeats=repeats) / 200

    @jax.jit
    def fma_chain(x):
        def body(k, z):
            for _ in range(16):
                z = z * 0.999 + 0.001
            return z
        return jax.lax.fori_loop(0, 50, body, x)

    t_fma = median_time(fma_chain, sa, repeats=repeats)
    return dict(
        **every_core,
        l2_triad_bytes_per_s=3 * 8 * small / t_small,
        fma_flops_per_s=2 * 16 * 50 * small / t_fma,
    )


def step_costs(path, steps, repeats):
    import jaxgran
    jaxgran.setup()  # float64 and the cores: importing jaxgran does neither
    from jaxgran import simulation
    from jaxgran.integrate import step

    atoms = jaxgran.read_data(path)
    system, state, _ = jaxgran.from_atoms(atoms, inertia="sphere", intruder_velocity=V)
    params = jaxgran.ContactParams(mu=0.5)
    state, lists, _, _ = jaxgran.simulate(state, system, params, DT, 400, sample_every=100)
    compiled = jax.jit(step).lower(state, system, lists, params, DT).compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    n_samples = steps // 100

    def chunk(s):
        return simulation._chunk(s, system, lists, params, DT, n_samples, n_samples, 100, None)

    seconds = median_time(chunk, state, repeats=repeats) / steps
    n, k = system.n_mobile, lists.capacity
    return dict(
        packing=os.path.relpath(path, ROOT), n_mobile=n, pair_slots=k,
        step_s=seconds, pps=n / seconds,
        xla_flops=float(cost.get("flops", float("nan"))),
        xla_bytes=float(cost.get("bytes accessed", float("nan"))),
        min_flops=_jax_step_flops(state, system, lists, params),
        min_bytes=PAIR_BYTES * k + PARTICLE_BYTES * n,
        native=os.environ.get("JAXGRAN_NATIVE", ""),
        threads=len(os.sched_getaffinity(0)),
    )


def _jax_step_flops(state, system, lists, params) -> int:
    """The flops of the JAX step's jaxpr (the native kernels are opaque custom calls)."""
    from jaxgran import native
    from jaxgran.integrate import _jax_step

    kept = native.available
    native.available = lambda: False
    try:
        return jaxpr_flops(jax.make_jaxpr(_jax_step)(state, system, lists, params, DT).jaxpr)
    finally:
        native.available = kept


#: one process's share of `all_core_bandwidth`: numpy copies and in-place triads on arrays
#: written before the clock starts (no first touch), from a common start time, best of each
_BANDWIDTH_WORKER = """
import sys, time
import numpy as np
n, start = int(sys.argv[1]), float(sys.argv[2])
a, b, c = np.ones(n), np.full(n, 2.0), np.full(n, 3.0)
while time.time() < start:
    time.sleep(0.001)
copy = triad = 0.0
for _ in range(6):
    t0 = time.perf_counter(); np.copyto(a, b); t = time.perf_counter() - t0
    copy = max(copy, 2 * 8 * n / t)
    t0 = time.perf_counter(); np.multiply(b, 1.5, out=a); np.add(a, c, out=a)
    t = time.perf_counter() - t0
    triad = max(triad, 5 * 8 * n / t)  # b read, a written, a and c read, a written
print(copy, triad)
"""


def all_core_bandwidth(processes: int | None = None) -> dict:
    """DRAM bandwidth of every core at once (bytes/s): `processes` (default: the CPUs this
    process may run on; call it before anything pins the process to fewer) numpy
    processes started together, each copying 256 MiB arrays and running a two-pass triad on
    them (a multiply, then an add, in place), the sum of each one's best. (A jitted XLA copy
    writes a fresh 256 MiB output at every call, and runs on the threads XLA uses: it timed
    the first touch of the pages: 2-6 GB/s on a 2-core Zen 3 against 42-58, benchmarks/RESULTS.md.)
    """
    if processes is None:
        processes = (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                     else os.cpu_count() or 1)
    start = time.time() + 1.0 + 0.2 * processes  # after every worker has allocated
    workers = [subprocess.Popen([sys.executable, "-c", _BANDWIDTH_WORKER, str(32 * 2**20),
                                 repr(start)], stdout=subprocess.PIPE, text=True)
               for _ in range(processes)]
    rates = [tuple(float(v) for v in w.communicate()[0].split()) for w in workers]
    return dict(processes=processes, copy_bytes_per_s=sum(r[0] for r in rates),
                triad_bytes_per_s=sum(r[1] for r in rates))


def table(limits, rows):
    bw, l2, peak = limits["triad_bytes_per_s"], limits["l2_triad_bytes_per_s"], \
        limits["fma_flops_per_s"]
    out = ["| N | pair slots | step (us) | pps | XLA bytes / particle-step | minimum bytes | "
           "XLA flops / particle-step | minimum flops | time at DRAM triad (us) | "
           "at L2 triad (us) | at FMA rate, minimum flops (us) | measured / L2 bound | "
           "minimum bytes / step time (GB/s) | of DRAM triad |",
           "|" + "---|" * 14]
    for r in rows:
        n = r["n_mobile"]
        t_dram = r["xla_bytes"] / bw
        t_l2 = r["xla_bytes"] / l2
        t_flops = r["min_flops"] / peak
        out.append(
            f"| {n} | {r['pair_slots']} | {r['step_s'] * 1e6:.0f} | {fmt(r['pps'])} | "
            f"{r['xla_bytes'] / n:.0f} | {r['min_bytes'] / n:.0f} | {r['xla_flops'] / n:.0f} | "
            f"{r['min_flops'] / n:.0f} | {t_dram * 1e6:.0f} | {t_l2 * 1e6:.0f} | "
            f"{t_flops * 1e6:.1f} | {r['step_s'] / t_l2:.1f} | "
            f"{r['min_bytes'] / r['step_s'] / 1e9:.2f} | {r['min_bytes'] / r['step_s'] / bw:.2f} |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("packings", nargs="*")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    packings = args.packings
    if not packings:
        packings = [load_or_make_dense(n)[0] for n in (2000, 8000)]
        big = os.path.join(HERE, "data", "dense_32000_phi0.8.data")
        if os.path.exists(big):
            packings.append(big)
    # the machine's bandwidth before jaxgran.setup(), which may pin this process (and the
    # workers it would start) to fewer cores (process/threads.py)
    every_core = all_core_bandwidth()
    import jaxgran
    jaxgran.setup()  # before the first computation: JAXGRAN_CPU_THREADS is read here
    limits = machine_limits(every_core)
    rows = [step_costs(p, args.steps, args.repeats) for p in packings]
    print("machine: DRAM copy {:.1f} GB/s, DRAM triad {:.1f} GB/s (every core at once, {} "
          "processes), L2 triad {:.1f} GB/s, float64 FMA chain {:.1f} GFLOP/s".format(
              limits["copy_bytes_per_s"] / 1e9, limits["triad_bytes_per_s"] / 1e9,
              limits["processes"], limits["l2_triad_bytes_per_s"] / 1e9,
              limits["fma_flops_per_s"] / 1e9))
    print(table(limits, rows))
    out = args.out or os.path.join(
        HERE, "results", f"roofline_{datetime.date.today().isoformat()}.json")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as f:
        json.dump(dict(date=datetime.datetime.now().isoformat(timespec="seconds"),
                       command="python benchmarks/roofline.py " + " ".join(argv or sys.argv[1:]),
                       jax_version=jax.__version__, limits=limits, rows=rows,
                       table_markdown=table(limits, rows)), f, indent=1)
    print("wrote", out)


if __name__ == "__main__":
    main()
