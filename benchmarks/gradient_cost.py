"""What a gradient through the time loop costs against the forward run it differentiates, with
the two backward passes of the grain-pair forces: the JAX law's vjp and the native vjp kernel
(issue 20). One process, one system, one window; compiled programs alternated over rounds so
that machine drift hits all alike.

    python benchmarks/gradient_cost.py [--config FILE] [--set table.key=value ...]
        [--steps 1000] [--sample-every 20] [--wrt all|mu,kn,...] [--rounds 3]

Measured (seconds per call, compilation excluded: each program is compiled first, then
called once to warm up, then timed):
- `simulate`: `jaxgran.simulate` over the window's steps (native forces), the forward run;
- `window`: the mean-drag window the gradient differentiates (`gradients.window_mean_drag`:
  the same steps in checkpointed chunks, lists rebuilt at each chunk start), forward only;
- `grad, JAX-law backward` and `grad, native backward`: `jax.value_and_grad` of that window
  with `forces.NATIVE_BACKWARD` False and True (the step's halves differentiated as by
  default, `integrate.NATIVE_STEP_BACKWARD`: the kick by its native vjp kernel, the drift by
  the JAX vjp);
- `grad, native backward, native halves' vjp` and `..., JAX halves' vjp`: the native pair
  backward with both halves differentiated by their native vjp kernels
  (`NATIVE_STEP_BACKWARD = True`) and by the JAX halves' vjp (False; not with
  `--jax-halves`);
and the ratios gradient / forward for both forwards. Min (median) over `--rounds`. Then the
pair forces' pieces alone, us per call at the window's start (a scan of 200 calls): the
forward kernel, the native vjp kernel, the JAX law's vjp. `--json PATH` writes the timings
there too. `--profile` traces one call of the native-backward gradient with `jax.profiler`
and sums the time of XLA's CPU thunks by the JAX primitive each comes from (forward,
recomputed forward of the checkpointed chunks, transpose).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import time

import jax
import jax.numpy as jnp

import jaxgran as jg
jg.setup()  # float64 and the cores: importing jaxgran does neither
from jaxgran import config as cfg
from jaxgran import experiment, forces, integrate, native
from jaxgran import gradients as G
from jaxgran.sensitivity import chunk_samples_for, gradient_lists
from jaxgran.simulation import default_skin


#: the gradient with the native pair backward and both native halves differentiated by their
#: native vjp kernels (`integrate.NATIVE_STEP_BACKWARD = True`), and by the JAX halves' vjp
#: (False); the default differentiates the kick by its kernel and the drift by JAX
HALVES_NATIVE_VJP = "grad, native backward, native halves' vjp"
HALVES_JAX_VJP = "grad, native backward, JAX halves' vjp"


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def window_problem(config: dict, steps: int, every: int):
    """The window a gradient is measured on: the config's packing at step 0 with lists valid
    there, `steps` steps in checkpointed chunks of samples every `every` steps (from step 0,
    LAMMPS-style setup).

    **Returns:** `(system, state, lists, params, base, dt, shape)`: `base` the parameters'
    values, `shape` the keyword arguments of `gradients.window_mean_drag` after `dt`."""
    _, system, state, _, params, _, _ = experiment.prepare_run(config)
    dt, skin = config["run"]["dt"], default_skin(system)
    lists, state = gradient_lists(state, system, skin)
    base = G.parameter_values(state, system, params, config["grains"]["areal_density"])
    total = steps // every
    chunk = chunk_samples_for(total, every)
    shape = dict(n_chunks=total // chunk, chunk_samples=chunk, sample_every=every, skin=skin,
                 setup=True)
    return system, state, lists, params, base, dt, shape


def kernel_times(state, system, lists, params, dt, repeat: int = 200, rounds: int = 5):
    """us per call of the forward kernel, the native vjp kernel and the JAX law's vjp, each in
    a scan of `repeat` calls (min over `rounds`), on the lists' slots at `state`."""
    p = state.particles
    args = (p.position, p.velocity, p.spin, state.springs.grain, lists, system, params, dt)
    outputs = native.grain_forces(*args, True)
    keys = jax.random.split(jax.random.key(0), len(outputs))
    cotangent = tuple(jax.random.normal(k, o.shape) for k, o in zip(keys, outputs,
                                                                   strict=True))

    def looped(piece):
        # each call's result feeds the next one's position (1e-30 x: the same values), so
        # that XLA can neither hoist nor drop a call
        def body(carry, _):
            out = piece(carry)
            return (carry[0] + 1e-30 * jnp.sum(out[0]), *carry[1:]), None

        return jax.jit(lambda a: jax.lax.scan(body, a, None, length=repeat)[0][0])

    pieces = {
        "forward kernel": looped(lambda a: native.grain_forces(*a, True)),
        "native vjp kernel": looped(lambda a: native.grain_forces_vjp(*a, cotangent, True)),
        "JAX law's vjp": looped(lambda a: forces._jax_law_backward(True, a, cotangent)),
    }
    out = {}
    for name, f in pieces.items():
        jax.block_until_ready(f(args))
        best = float("inf")
        for _ in range(rounds):
            t0 = time.perf_counter()
            jax.block_until_ready(f(args))
            best = min(best, time.perf_counter() - t0)
        out[name] = best / repeat * 1e6
    return out


def profile(program, theta):
    """One traced call of `program`: XLA's CPU thunk time summed by the JAX primitive of its
    root op (from the compiled HLO's op names) and by pass."""
    import collections
    import glob
    import re
    import tempfile

    names = {}
    for line in program.as_text().splitlines():
        m = re.match(r'\s*(?:ROOT )?%?([\w.\-]+) = .*?op_name="([^"]*)"', line)
        if m:
            names[m.group(1)] = m.group(2)
    with tempfile.TemporaryDirectory() as directory:
        with jax.profiler.trace(directory):
            jax.block_until_ready(program(theta))
        trace = glob.glob(f"{directory}/**/*.xplane.pb", recursive=True)[0]
        data = jax.profiler.ProfileData.from_file(trace)
    total, count = collections.Counter(), collections.Counter()
    for plane in data.planes:
        for line in plane.lines:
            if "XLAEigen" not in line.name:
                continue
            for event in line.events:
                if event.name.startswith(("while", "ThunkExecutor", "conditional", "end:")):
                    continue
                op = names.get(event.name, "")
                primitive = op.split("/")[-1] if op else event.name.split(".")[0]
                # (remat: the checkpointed chunk's forward, run again in the backward pass)
                stage = ("recomputed forward" if "remat" in op
                         else "transpose" if "transpose(" in op else "forward")
                total[(primitive, stage)] += event.duration_ns
                count[(primitive, stage)] += 1
    whole = sum(total.values())
    print(f"\nprofile (profiling slows small thunks: shares, not times): {whole / 1e6:.0f} ms "
          f"in {sum(count.values())} thunks")
    print("| primitive | pass | share | thunks |\n|---|---|---|---|")
    for (primitive, stage), ns in total.most_common(15):
        print(f"| {primitive} | {stage} | {100 * ns / whole:.1f}% | {count[(primitive, stage)]} |")
    print("\n| pass | share | thunks |\n|---|---|---|")
    for stage in ("forward", "recomputed forward", "transpose"):
        ns = sum(v for (_, s), v in total.items() if s == stage)
        thunks = sum(v for (_, s), v in count.items() if s == stage)
        print(f"| {stage} | {100 * ns / whole:.1f}% | {thunks} |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=None, help="a run config (default: the built-in one)")
    ap.add_argument("--set", action="append", default=[], help="table.key=value overrides")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--sample-every", type=int, default=20)
    ap.add_argument("--wrt", default="all", help="parameters (comma-separated) or all")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=None, help="write the timings to this file")
    ap.add_argument("--profile", action="store_true",
                    help="where the native-backward gradient's time goes (jax.profiler)")
    ap.add_argument("--jax-halves", action="store_true",
                    help="the step's two halves in JAX (integrate.NATIVE_STEP = False), as "
                         "before the native step: run once with and once without to compare")
    a = ap.parse_args()
    integrate.NATIVE_STEP = not a.jax_halves
    if not native.available():
        raise SystemExit("the native kernel is not in use here: nothing to compare")

    config = cfg.load(a.config, overrides=a.set)
    every = a.sample_every
    system, state, lists, params, base, dt, shape = window_problem(config, a.steps, every)
    skin, chunk = shape["skin"], shape["chunk_samples"]
    wrt = G.PARAMETERS if a.wrt == "all" else tuple(a.wrt.split(","))
    steps = shape["n_chunks"] * chunk * every
    theta = {k: jnp.asarray(base[k], jnp.float64) for k in wrt}
    print(f"{system.n_grains} grains ({system.n_mobile} disks and lobes, {system.n_walls} wall "
          f"disks), {lists.capacity} pair slots; window {steps} steps = {shape['n_chunks']} "
          f"chunks of {chunk} x {every}; d mean drag / d {', '.join(wrt)}", flush=True)

    def window(th):
        return G.window_mean_drag(th, state, system, lists, params, base, dt, **shape)[0]

    programs = {}
    t0 = time.perf_counter()
    programs["window"] = jax.jit(window).lower(theta).compile()
    compile_s = {"window": time.perf_counter() - t0}
    default_halves = integrate.NATIVE_STEP_BACKWARD
    variants = [("grad, JAX-law backward", False, default_halves),
                ("grad, native backward", True, default_halves)]
    if integrate.NATIVE_STEP:  # the native halves: both by their kernels, both by JAX
        variants[1:1] = [(HALVES_NATIVE_VJP, True, True), (HALVES_JAX_VJP, True, False)]
    for name, native_backward, native_step_backward in variants:
        # the backward pass is chosen when the window is traced: a fresh trace for each (the
        # compiled programs already held stay valid)
        jax.clear_caches()
        forces.NATIVE_BACKWARD = native_backward
        integrate.NATIVE_STEP_BACKWARD = native_step_backward
        t0 = time.perf_counter()
        programs[name] = jax.jit(jax.value_and_grad(window)).lower(theta).compile()
        compile_s[name] = time.perf_counter() - t0
    forces.NATIVE_BACKWARD, integrate.NATIVE_STEP_BACKWARD = True, default_halves

    def run_simulate():
        out = jg.simulate(state, system, params, dt, steps, sample_every=every, skin=skin)
        return jax.block_until_ready(out[0])

    calls = {"simulate": run_simulate}
    for name, program in programs.items():
        calls[name] = lambda p=program: jax.block_until_ready(p(theta))
    results = {}
    for name, call in calls.items():  # warm-up: simulate compiles here
        results[name] = call()
    times = {name: [] for name in calls}
    for _ in range(a.rounds):
        for name, call in calls.items():
            t0 = time.perf_counter()
            call()
            times[name].append(time.perf_counter() - t0)

    (value_j, grad_j), (value_n, grad_n) = (results["grad, JAX-law backward"],
                                            results["grad, native backward"])
    agreement = max(abs(float(grad_n[k]) - float(grad_j[k])) / max(abs(float(grad_j[k])),
                                                                     1e-300) for k in wrt)
    for name in (HALVES_NATIVE_VJP, HALVES_JAX_VJP):
        if name in results:
            grad_h = results[name][1]
            halves = max(abs(float(grad_n[k]) - float(grad_h[k])) / max(abs(float(grad_h[k])),
                                                                         1e-300) for k in wrt)
            print(f"\n{name} and the default: gradients agree to {halves:.1e}")
    best = {k: min(v) for k, v in times.items()}
    median = {k: statistics.median(v) for k, v in times.items()}
    print(f"\nmean drag {float(value_n):.6g} N (window forward {float(results['window']):.6g}, "
          f"with the JAX-law backward {float(value_j):.6g}); native and JAX-law gradients "
          f"agree to {agreement:.1e} relative (largest over {len(wrt)} parameters)")
    print(f"machine: {cpu_model()}, {os.cpu_count()} CPUs; jax {jax.__version__}\n")
    print("| program | s per call, min (median) | / simulate | / window forward |")
    print("|---|---|---|---|")
    for name in calls:
        print(f"| {name} | {best[name]:.3f} ({median[name]:.3f}) | "
              f"{best[name] / best['simulate']:.2f} | {best[name] / best['window']:.2f} |")
    print("\ncompilation (s): " + ", ".join(f"{k} {v:.1f}" for k, v in compile_s.items()))
    kernels = kernel_times(state, system, lists, params, dt)
    print("\n| piece, alone | us per call |\n|---|---|")
    for name, us in kernels.items():
        print(f"| {name} | {us:.1f} |")
    if a.profile:
        profile(programs["grad, native backward"], theta)

    if a.json:
        with open(a.json, "w") as fh:
            json.dump(dict(date=str(datetime.date.today()), n_grains=system.n_grains,
                           n_mobile=system.n_mobile, pair_slots=lists.capacity, steps=steps,
                           shape=shape, wrt=list(wrt), machine=cpu_model(),
                           jax=jax.__version__, seconds=times, compile_seconds=compile_s,
                           gradient_agreement=agreement, kernels_us=kernels,
                           overrides=a.set, config=a.config,
                           native_step=integrate.NATIVE_STEP),
                      fh, indent=2)
        print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
