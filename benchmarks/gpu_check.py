"""One short, prepared check for a GPU machine (issue 8): the paper-size step, a batch of
velocities, and the physics that must not change on another backend. Prints one table.

    python benchmarks/gpu_check.py [--n 188000] [--steps 2000] [--batch 8] [--batch-n 8000]
                                   [--gradient-steps 1000] [--dense] [--data FILE] [--smoke]

What it does, in this order (each line printed as soon as it is measured):

1. Device, jax version, float64 on.
2. Physics on this backend: a two-disk head-on collision against the analytic Hertz result
   (restitution within 1e-6 of the CPU's), and `ContactParams` defaults.
3. The paper-size system: `jaxgran.lattice_atoms` with about `--n` mobile grains (half
   dumbbells, phi ~ 0.48; with `--dense` it is grown to phi ~ 0.8 by
   `benchmarks/dense_packing.py`, which takes minutes more), an intruder of 5 cm at
   0.25 m/s. A warm-up `simulate` (compilation), then `--steps` timed steps, twice (the faster
   counts): particle-steps per second, and the paper's V = 0.25 m/s run (3 m, 6e6 steps)
   extrapolated in minutes.
   With `--data FILE` (the paper's packing: `benchmarks/data/paper_h3.0_seed1.data`, which
   git ignores: carry it to the machine, 50 MB) that packing instead, timed with its rows in
   spatial order (the default) and again in the file's id order.
4. A batch of `--batch` velocities on a `--batch-n` system (`simulate_batch`), timed the
   same way: member-particle-steps per second.
5. The gradient of a `--gradient-steps`-step window's mean drag (all 8 parameters) against
   `simulate` over the same steps, on the default config (`gradient_ratio`; issue 20's cost
   off the CPU, where the backward pass is JAX's own).
6. Peak device memory (`memory_stats`, when the backend gives it).

`--smoke` runs everything at tiny sizes (for checking the script on a CPU). Results are
appended as one JSON line to `benchmarks/results/gpu_<date>.json`. Sized to finish in a few
minutes on an H100 (the session's device time is short: run it once, read the table).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

DT = 2e-6
V = 0.25
DENSITY = 36300.0  # mobile grains per m^2 of lattice_atoms(spacing=1), lx = 2h


def say(*parts):
    print(*parts, flush=True)


def collision_check() -> dict:
    """Two disks head on, no damping: the rebound speed equals the approach speed."""
    import jax.numpy as jnp
    import numpy as np

    import jaxgran as jg
    jg.setup()  # float64 and the cores: importing jaxgran does neither
    from jaxgran.lammps_data import AtomData

    d = 0.01
    atoms = AtomData(ids=np.array([1, 2]), types=np.array([1, 1]), molecule=np.array([1, 2]),
                     position=np.array([[-0.0051, 0.0], [0.0051, 0.0]]),
                     diameter=np.array([d, d]), velocity=np.array([[0.1, 0.0], [-0.1, 0.0]]),
                     omega=np.zeros(2), box=(-0.05, 0.05, -0.05, 0.05))
    system, state, _ = jg.from_atoms(atoms, periodic_y=True)
    params = jg.ContactParams(gamma_n=0.0, gamma_t=0.0, mu=0.0)
    # 1 mm apart at 0.2 m/s: they touch after 1 ms and part ~0.1 ms later
    state, _, _, _ = jg.simulate(state, system, params, 1e-7, 20000, sample_every=100)
    v = np.asarray(state.particles.velocity)
    return dict(rebound_over_approach=float(-v[0, 0] / 0.1), dtype=str(jnp.zeros(1).dtype))


def step_rate(n_target: int, steps: int, dense: bool, data: str | None = None,
              row_order: str = "spatial") -> dict:
    import jax
    import numpy as np

    import jaxgran as jg
    jg.setup()  # float64 and the cores: importing jaxgran does neither

    h = float(np.sqrt(n_target / DENSITY))
    made_s = 0.0
    if data:
        atoms = jg.read_data(data)
    elif dense:
        sys.path.insert(0, HERE)
        import dense_packing

        t0 = time.perf_counter()
        atoms, _ = dense_packing.make(n_target, 0.8)
        made_s = time.perf_counter() - t0
    else:
        atoms = jg.lattice_atoms(2 * h, h, dumbbell_fraction=0.5, intruder_diameter=0.05,
                                 speed=0.05, spacing=1.0, seed=0, intruder_velocity=V)
    system, state, _ = jg.from_atoms(atoms, intruder_velocity=V, row_order=row_order)
    params = jg.ContactParams(mu=0.5)
    t0 = time.perf_counter()
    state, lists, _, _ = jg.simulate(state, system, params, DT, 400, sample_every=100)
    jax.block_until_ready(state)
    warm = time.perf_counter() - t0
    wall = float("inf")
    for _ in range(2):  # the faster of two calls: a call whose lists grew compiles again
        t0 = time.perf_counter()
        state, lists, samples, info = jg.simulate(state, system, params, DT, steps,
                                                  sample_every=100, lists=lists)
        jax.block_until_ready(state)
        wall = min(wall, time.perf_counter() - t0)
    pps = system.n_mobile * steps / wall
    return dict(n_mobile=system.n_mobile, steps=steps, wall_s=wall, warmup_s=warm,
                source=data or ("dense" if dense else "lattice"), row_order=row_order,
                packing_s=made_s, pps=pps, rebuilds=info.rebuilds,
                paper_run_minutes=6e6 * system.n_mobile / pps / 60,
                final_drag=float(samples["drag"][-1]))


def batch_rate(n_target: int, batch: int, steps: int) -> dict:
    import jax
    import numpy as np

    import jaxgran as jg
    jg.setup()  # float64 and the cores: importing jaxgran does neither
    from jaxgran.batch import simulate_batch, stack

    h = float(np.sqrt(n_target / DENSITY))
    atoms = jg.lattice_atoms(2 * h, h, dumbbell_fraction=0.5, intruder_diameter=0.05,
                             speed=0.05, spacing=1.0, seed=0)
    speeds = np.geomspace(0.01, 0.25, batch)
    members = [jg.from_atoms(atoms, intruder_velocity=float(v))[:2] for v in speeds]
    systems = stack([m[0] for m in members])
    states = stack([m[1] for m in members])
    params = stack([jg.ContactParams(mu=0.5) for _ in speeds])
    simulate_batch(states, systems, params, DT, [200] * batch, sample_every=100)  # compile
    t0 = time.perf_counter()
    results = simulate_batch(states, systems, params, DT, [steps] * batch, sample_every=100)
    jax.block_until_ready(results[0].state)
    wall = time.perf_counter() - t0
    n = members[0][0].n_mobile
    return dict(n_mobile=n, batch=batch, steps=steps, wall_s=wall,
                member_pps=n * steps * batch / wall, errors=[r.error for r in results])


def gradient_ratio(steps: int, every: int = 20) -> dict:
    """The gradient of the mean drag over a `steps`-step window (d / d all 8 parameters,
    `gradients.window_mean_drag`, as `benchmarks/gradient_cost.py` measures on the CPU) and
    the forward run over the same steps (`simulate`), on the default config's packing: their
    times and ratio, min of 3 after a warm-up call each. Off the CPU the pair forces and
    the step are JAX's, differentiated by JAX (no native kernels)."""
    import jax
    import jax.numpy as jnp

    import jaxgran as jg
    jg.setup()  # float64 and the cores: importing jaxgran does neither
    from jaxgran import config as cfg
    from jaxgran import gradients as G

    sys.path.insert(0, HERE)
    from gradient_cost import window_problem  # the CPU benchmark's window

    system, state, lists, params, base, dt, shape = window_problem(cfg.load(None), steps,
                                                                   every)
    total = shape["n_chunks"] * shape["chunk_samples"]
    theta = {k: jnp.asarray(base[k], jnp.float64) for k in G.PARAMETERS}
    grad = jax.jit(jax.value_and_grad(
        lambda th: G.window_mean_drag(th, state, system, lists, params, base, dt,
                                      **shape)[0]))

    def forward():
        return jg.simulate(state, system, params, dt, total * every, sample_every=every,
                           skin=shape["skin"])[0]

    times = {}
    for name, call in (("simulate", forward), ("gradient", lambda: grad(theta))):
        jax.block_until_ready(call())
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(call())
            best = min(best, time.perf_counter() - t0)
        times[name] = best
    return dict(n_grains=system.n_grains, steps=total * every, simulate_s=times["simulate"],
                gradient_s=times["gradient"], ratio=times["gradient"] / times["simulate"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=188_000)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--batch-n", type=int, default=8000)
    ap.add_argument("--dense", action="store_true")
    ap.add_argument("--data", default=None,
                    help="a LAMMPS data file for the step (e.g. the paper's packing), timed "
                         "in both row orders")
    ap.add_argument("--gradient-steps", type=int, default=1000)
    ap.add_argument("--smoke", action="store_true", help="tiny sizes, for a CPU")
    a = ap.parse_args(argv)
    if a.smoke:
        a.n, a.steps, a.batch, a.batch_n, a.gradient_steps = 2000, 200, 2, 500, 200

    import jax

    import jaxgran  # noqa: F401  (float64)
    jaxgran.setup()  # float64 and the cores: importing jaxgran does neither

    device = jax.devices()[0]
    out = dict(date=datetime.date.today().isoformat(), device=str(device),
               platform=device.platform, jax=jax.__version__, args=vars(a))
    say(f"device {device} ({device.platform}), jax {jax.__version__}, "
        f"x64 {jax.config.jax_enable_x64}")
    out["collision"] = collision_check()
    say(f"two-disk elastic collision: rebound/approach = "
        f"{out['collision']['rebound_over_approach']:.9f} (1 exactly for Hertz without damping;"
        f" dtype {out['collision']['dtype']})")
    out["step"] = s = step_rate(a.n, a.steps, a.dense, a.data)
    say(f"step: N = {s['n_mobile']}, {s['steps']} steps in {s['wall_s']:.2f} s "
        f"(compile+warm-up {s['warmup_s']:.1f} s): {s['pps']:.3g} particle-steps/s; "
        f"paper V = 0.25 run (6e6 steps) ~ {s['paper_run_minutes']:.0f} min")
    if a.data:  # what the spatial row order gains on this backend (gathers, scatters)
        out["step_file_order"] = sf = step_rate(a.n, a.steps, a.dense, a.data, "file")
        say(f"step, rows in the file's id order: {sf['pps']:.3g} particle-steps/s "
            f"(spatial order {s['pps'] / sf['pps']:.2f}x)")
    out["batch"] = batch_rate(a.batch_n, a.batch, a.steps)
    b = out["batch"]
    say(f"batch: {b['batch']} velocities x N = {b['n_mobile']}, {b['steps']} steps in "
        f"{b['wall_s']:.2f} s: {b['member_pps']:.3g} member-particle-steps/s")
    out["gradient"] = g = gradient_ratio(a.gradient_steps)
    say(f"gradient: {g['n_grains']} grains, {g['steps']} steps, d mean drag / d 8 parameters "
        f"{g['gradient_s']:.3f} s against simulate {g['simulate_s']:.3f} s: "
        f"{g['ratio']:.2f}x")
    stats = getattr(device, "memory_stats", lambda: None)()
    if stats:
        out["peak_memory_gb"] = stats.get("peak_bytes_in_use", 0) / 1e9
        say(f"peak device memory {out['peak_memory_gb']:.2f} GB")
    say("\n| what | N | batch | particle-steps/s |\n|---|---|---|---|")
    say(f"| step, float64 | {s['n_mobile']} | 1 | {s['pps']:.3g} |")
    if a.data:
        say(f"| step, float64, rows in id order | {sf['n_mobile']} | 1 | {sf['pps']:.3g} |")
    say(f"| batch of velocities, float64 | {b['n_mobile']} | {b['batch']} | "
        f"{b['member_pps']:.3g} |")
    say(f"| gradient / simulate ({g['steps']} steps) | {g['n_grains']} grains | 1 | "
        f"{g['ratio']:.2f}x |")
    path = os.path.join(HERE, "results", f"gpu_{out['date']}.json")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "a") as fh:
        fh.write(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()
