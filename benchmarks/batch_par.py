"""A batch of B members against B single runs, on the default config's packing (issue 19).

    JAXGRAN_CPU_THREADS=1 python benchmarks/batch_par.py [--steps 5000] [--sample-every 100]
        [--rounds 3] [--batches 1,2] [--profile]

`simulate` of one member for `--steps` steps is timed against `simulate_batch` of B members
(B = 1: the same member; B = 2: the second one with mu 0.4 instead of the config's, so that
their trajectories differ; B up to 11: more members, each with its own mu) for the same
steps. Compilation is excluded (one untimed call of
every program first); the programs alternate over `--rounds` rounds and each keeps its
fastest round, since on a shared machine the noise only ever adds time. Prints particle-steps
per second (all rows of the state: grains, lobes, intruder, walls) and the ratio
(B x single time) / batch time, i.e. the batch's rate over the single run's: 1 means a batch
of B costs what B single runs one after another cost.

`--baseline FILE` also times the `simulate_batch` of another version of
`jaxgran/engine/batch.py` (e.g. `git show HEAD~1:jaxgran/engine/batch.py > /tmp/batch_old.py`)
in the same rounds, so that before and after share the machine's load.

`--insertion` replaces the packing with `bench_batch.py`'s small system (a random insertion
at phi = 0.45 in a 0.2 m x 0.1 m channel, half dumbbells, 3 cm intruder at 0.25 m/s, dt =
2e-6 s, mu = 0.5), where the loop's fixed costs weigh more.

`--profile` also times the pieces of the batch loop (each wrapped in a blocking timer, so the
pieces' sum is a little above an unwrapped run) for one more batch call of every B.
"""

import argparse
import collections
import dataclasses
import functools
import importlib.util
import subprocess
import sys
import time

import jax

from jaxgran.core.contact import ContactParams
import jaxgran  # noqa: E402
jaxgran.setup()  # float64 and the cores: importing jaxgran does neither
from jaxgran.engine import batch as batch_mod
from jaxgran.engine import simulation as simulation_mod
from jaxgran.engine.batch import simulate_batch, stack
from jaxgran.engine.simulation import simulate
from jaxgran.io.systems import from_atoms
from jaxgran.packing import random_insertion
from jaxgran.study import config as cfg
from jaxgran.study import experiment


def member_inputs():
    config = cfg.load()
    atoms, _ = experiment.initial_atoms(config)
    v = experiment.velocity_of(config)
    system, state, _ = from_atoms(atoms, config["grains"]["areal_density"],
                                  config["grains"]["inertia"], intruder_velocity=v)
    params = experiment.contact_params(config)
    return config, system, state, params


def insertion_inputs():
    atoms = random_insertion(0.2, 0.1, 0.45, 0.5, intruder_diameter=0.03, seed=0)
    system, state, _ = from_atoms(atoms, 20.0, "disk", intruder_velocity=0.25)
    params = ContactParams(kn=2e9, kt=2.456e9, gamma_n=8e6, gamma_t=8e6, mu=0.5)
    return system, state, params, 2e-6


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--sample-every", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--batches", default="1,2")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--insertion", action="store_true")
    ap.add_argument("--baseline", help="another batch.py to time beside this one")
    a = ap.parse_args()
    if a.insertion:
        system, state, params, dt = insertion_inputs()
    else:
        config, system, state, params = member_inputs()
        dt = config["run"]["dt"]
    steps, every = a.steps, a.sample_every
    rows = int(state.particles.position.shape[0])
    sizes = [int(b) for b in a.batches.split(",")]
    # the members after the first differ in mu only, so that their trajectories differ
    others = [m for m in (0.4, 0.3, 0.45, 0.35, 0.25, 0.42, 0.38, 0.33, 0.28, 0.48)
              if m != params.mu]
    if max(sizes) > len(others) + 1:
        raise SystemExit(f"--batches: at most {len(others) + 1} members")
    members = [params] + [dataclasses.replace(params, mu=m) for m in others[:max(sizes) - 1]]

    def single():
        out = simulate(state, system, params, dt, steps, sample_every=every)
        jax.block_until_ready(out[0])

    def batch(b, run=simulate_batch):
        results = run(stack([state] * b), stack([system] * b), stack(members[:b]), dt,
                      [steps] * b, sample_every=every)
        jax.block_until_ready([r.state for r in results])

    programs = {"single": single} | {f"batch {b}": functools.partial(batch, b) for b in sizes}
    if a.baseline:
        old = baseline_module(a.baseline).simulate_batch
        programs |= {f"baseline {b}": functools.partial(batch, b, run=old) for b in sizes}
    for fn in programs.values():
        fn()  # compile
    best = {name: float("inf") for name in programs}
    for _ in range(a.rounds):
        for name, fn in programs.items():
            t0 = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - t0)
    load = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    print(f"{rows} particle rows ({system.n_grains} grains), {steps} steps, sample_every "
          f"{every}, min of {a.rounds} rounds; {load}")
    print("| B | version | batch (particle-steps/s) | single (particle-steps/s) | "
          "B x single / batch |")
    print("|---|---|---|---|---|")
    single_rate = rows * steps / best["single"]
    for b in sizes:
        for version, name in (("baseline", f"baseline {b}"), ("this", f"batch {b}")):
            if name in best:
                rate = b * rows * steps / best[name]
                print(f"| {b} | {version} | {rate:.3g} | {single_rate:.3g} | "
                      f"{rate / single_rate:.2f} |")
    if a.profile:
        profile(single, 0, simulation_mod, ["_chunk", "_rebuild", "prepare", "evaluate"])
        for b in sizes:
            profile(functools.partial(batch, b), b)


BATCH_PIECES = ["_batch_chunk", "_batch_rebuild", "_all_finite", "_batch_setup",
                "_prepare", "_take", "_member", "_broadcast", "_place"]


def baseline_module(path):
    """Another version of `jaxgran/engine/batch.py`, imported as a sibling of the package's
    (its relative imports resolve in `jaxgran.engine`)."""
    spec = importlib.util.spec_from_file_location("jaxgran.engine._batch_baseline", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def profile(fn, b, module=batch_mod, names=BATCH_PIECES):
    """Time the pieces (`names` in `module`) of one call (each blocking, so attributable;
    a piece called inside another counts in both). `b` = 0: the single run."""
    spent = collections.Counter()
    calls = collections.Counter()
    saved = {name: getattr(module, name) for name in names if hasattr(module, name)}

    def timed(name, f):
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            out = jax.block_until_ready(f(*args, **kwargs))
            spent[name] += time.perf_counter() - t0
            calls[name] += 1
            return out
        return wrapper

    for name, f in saved.items():
        setattr(module, name, timed(name, f))
    try:
        t0 = time.perf_counter()
        fn()
        wall = time.perf_counter() - t0
    finally:
        for name, f in saved.items():
            setattr(module, name, f)
    print(f"B = {b}: {wall:.3f} s in all" if b else f"single: {wall:.3f} s in all")
    for name in saved:
        if calls[name]:
            print(f"  {name:14s} {calls[name]:4d} calls {spent[name]:.3f} s")


if __name__ == "__main__":
    main()
