"""How far gradients through the time loop can be trusted: jax.grad of the mean drag over a
window against central finite differences, as the window grows; time and memory of a gradient
against the forward run it differentiates, with and without checkpointing.

    python benchmarks/gradient_windows.py [--windows 200,1000,4000,16000] [--wrt mu]
        [--set table.key=value ...]

System: the default config's packing (555 grains at phi = 0.77, mu = 0.5, V = 0.25 m/s), the
window starting at step 0 (as `jaxgran sens` does). Memory is XLA's temporary buffer size of
the compiled program (`memory_analysis().temp_size_in_bytes`). Writes
benchmarks/results/gradient_windows_<date>.json.
"""

import argparse
import datetime
import json
import os
import time

import jax
import jax.numpy as jnp

from jaxgran import config as cfg
import jaxgran  # noqa: E402
jaxgran.setup()  # float64 and the cores: importing jaxgran does neither
from jaxgran import experiment
from jaxgran import gradients as G
from jaxgran.sensitivity import chunk_samples_for, gradient_lists
from jaxgran.simulation import default_skin


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--windows", default="200,1000,4000,16000")
    ap.add_argument("--wrt", default="mu")
    ap.add_argument("--steps-fd", default="1e-4,1e-6", help="relative central-difference steps")
    ap.add_argument("--set", action="append", default=[])
    a = ap.parse_args()
    config = cfg.load(overrides=["run.sample_every=20", *a.set])
    _, system, state, _, params, _, _ = experiment.prepare_run(config)
    dt, every = config["run"]["dt"], config["run"]["sample_every"]
    skin = default_skin(system)
    lists, state = gradient_lists(state, system, skin)
    base = G.parameter_values(state, system, params, config["grains"]["areal_density"])
    name = a.wrt
    rows = []
    print(f"{system.n_grains} grains, d mean drag / d {name} at {name} = {base[name]:g}")
    print("| window (steps) | mean drag (N) | jax.grad | central differences (rel. step: "
          "value, rel. difference) | forward s | gradient s | ratio | temp MB forward / "
          "grad / grad without checkpoints |")
    print("|---|---|---|---|---|---|---|---|")
    for window in (int(w) for w in a.windows.split(",")):
        total = window // every
        chunk = chunk_samples_for(total, every)
        shape = dict(n_chunks=total // chunk, chunk_samples=chunk, sample_every=every,
                     skin=skin, setup=True)

        def f(x, remat=True, shape=shape):
            theta = {name: x}
            return G.window_mean_drag(theta, state, system, lists, params, base, dt,
                                      remat=remat, **shape)[0]

        x0 = jnp.asarray(base[name])
        forward = jax.jit(f)
        grad = jax.jit(jax.value_and_grad(f))
        memory = []
        for fn in (forward, grad, jax.jit(jax.value_and_grad(lambda x: f(x, remat=False)))):
            analysis = fn.lower(x0).compile().memory_analysis()
            memory.append(getattr(analysis, "temp_size_in_bytes", float("nan")) / 1e6)
        forward(x0).block_until_ready()
        t0 = time.perf_counter()
        value = float(forward(x0))
        t_forward = time.perf_counter() - t0
        grad(x0)[1].block_until_ready()
        t0 = time.perf_counter()
        g = float(grad(x0)[1])
        t_grad = time.perf_counter() - t0
        fds = []
        for rel in (float(r) for r in a.steps_fd.split(",")):
            h = rel * abs(base[name])
            fd = (float(forward(x0 + h)) - float(forward(x0 - h))) / (2 * h)
            fds.append(dict(rel_step=rel, value=fd, rel_difference=abs(g - fd) / abs(fd)
                            if fd else float("inf")))
        row = dict(window=window, drag=value, grad=g, fd=fds, forward_s=t_forward,
                   gradient_s=t_grad, temp_mb=memory)
        rows.append(row)
        fd_text = "; ".join(f"{d['rel_step']:g}: {d['value']:.4g}, {d['rel_difference']:.1e}"
                            for d in fds)
        print(f"| {window} | {value:.4g} | {g:.4g} | {fd_text} | {t_forward:.2f} | "
              f"{t_grad:.2f} | {t_grad / t_forward:.1f} | {memory[0]:.1f} / {memory[1]:.1f} / "
              f"{memory[2]:.1f} |", flush=True)
    path = os.path.join(os.path.dirname(__file__), "results",
                        f"gradient_windows_{datetime.date.today()}.json")
    with open(path, "w") as fh:
        json.dump(dict(n_grains=system.n_grains, wrt=name, rows=rows), fh, indent=2)


if __name__ == "__main__":
    main()
