"""`drag_gradient` at several values of mu in one process (issue 19): the first call traces
and compiles (or loads) the window, each later one should only run it.

    python benchmarks/gradient_values.py [--mu 0.5 0.41 0.3 0.2]

On the pushed chain of `tests/helpers.py` (47 grains): a 400-step window from step 0 (4 chunks
of 5 samples of 20 steps), every parameter of `gradients.PARAMETERS` differentiated. Prints
the seconds of each call and, per call, the mean drag and d/dmu in hex (to compare two commits
bit for bit, run from two worktrees). Figures in benchmarks/RESULTS.md ("Compilation on both
cores, gradients at new values without a new trace").
"""

from __future__ import annotations

import argparse
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mu", type=float, nargs="+", default=[0.5, 0.41, 0.3, 0.2])
    args = parser.parse_args()
    import jaxgran as jg

    jg.setup()
    from helpers import pushed_chain
    from jaxgran import gradients as G

    system, state, lists, skin = pushed_chain()
    for mu in args.mu:
        start = time.perf_counter()
        value, grads, _ = G.drag_gradient(state, system, lists, jg.ContactParams(mu=mu), 2e-6,
                                          wrt=G.PARAMETERS, skin=skin, setup=True, n_chunks=4,
                                          chunk_samples=5, sample_every=20)
        print(f"mu {mu}: {time.perf_counter() - start:.2f} s, drag {float(value).hex()}, "
              f"d/dmu {float(grads['mu']).hex()}", flush=True)


if __name__ == "__main__":
    main()
