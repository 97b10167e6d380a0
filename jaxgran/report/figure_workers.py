"""Figures drawn by worker processes while a run computes.

A run's seven figures cost seconds of a short run's wall time: matplotlib's import, its fonts
and mathtext parser, then drawing and encoding each PNG (benchmarks/RESULTS.md, "Figures in
worker processes"). `FigureWorkers(count)` starts `count` Python processes at once. Each one
imports matplotlib and draws a small figure (fonts, mathtext, PNG encoder) while this process
simulates, then waits. `draw(jobs)` hands the jobs out one at a time to whichever worker is
free and returns when every figure is written.

A worker imports the figure modules without running jaxgran's package `__init__`, so without
JAX: a bare package module stands in for `jaxgran` (`BOOT`), and the figures' imports
(`report`, `io.atomic`, `io.lammps_data`, `core.constants`) are plain numpy and matplotlib.

Whatever a worker could not do is done again here: a worker that did not start or died, a job
that raised. So a figure's error is raised in this process with its traceback, as it would
have been without workers, and no figure goes missing because a worker failed. A worker gets
the same files and the same matplotlib as this process, and writes the same bytes
(`tests/test_figure_workers.py`).

```python
with FigureWorkers(2) as workers:
    ...                                   # the run
    workers.draw([("run_figure", (folder, view, "angular.png")), ...])
```
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import threading
import time
from pathlib import Path

__all__ = ["ENVIRONMENT_VARIABLE", "FigureWorkers", "default_count", "serve"]

#: how many workers a run starts (0: every figure is drawn in the run's process)
ENVIRONMENT_VARIABLE = "JAXGRAN_FIGURE_WORKERS"
#: a worker's start: `jaxgran` as a bare package (its `__init__` imports JAX), then `serve`
BOOT = """\
import importlib.util, sys
root = sys.argv[1]
spec = importlib.util.spec_from_file_location(
    "jaxgran", root + "/__init__.py", submodule_search_locations=[root])
sys.modules["jaxgran"] = importlib.util.module_from_spec(spec)
from jaxgran.report.figure_workers import serve
serve()
"""
#: the workers' scheduling priority, below the run's (Unix `nice`)
NICE = 10
#: how long `close` lets an idle worker exit before it kills it
CLOSE_WAIT_S = 0.5
#: the longest a `draw` waits for its workers before it kills them and draws what is left
TIMEOUT_S = 600.0


def default_count() -> int:
    """Workers for a run: `JAXGRAN_FIGURE_WORKERS` if set, else 2 where this process may use
    two cores or more, else 0 (on one core a worker would only take the run's time).

    **Raises:** `ValueError` naming the variable for a value that is not a whole number >= 0."""
    value = os.environ.get(ENVIRONMENT_VARIABLE, "").strip()
    if value:
        if not value.isdigit():
            raise ValueError(f"{ENVIRONMENT_VARIABLE}={value!r}: not a whole number >= 0")
        return int(value)
    from ..process.threads import allowed_cores

    return 2 if len(allowed_cores()) >= 2 else 0


class FigureWorkers:
    """`count` worker processes that draw figures (see the module docstring); a context
    manager that ends them on exit.

    **Arguments:** `count` (0: none, `draw` draws here)."""

    def __init__(self, count: int):
        self._workers: list[subprocess.Popen] = []
        #: the indices of the last `draw`'s jobs that were drawn in this process
        self.drawn_here: list[int] = []
        root = str(Path(__file__).resolve().parent.parent)
        for _ in range(count if sys.executable else 0):
            try:
                self._workers.append(subprocess.Popen(
                    # -P: the working folder's files never shadow numpy or matplotlib
                    [sys.executable, "-P", "-c", BOOT, root], stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE, stderr=subprocess.DEVNULL))
            except OSError:  # no process to be had: the figures are drawn here
                break
        #: how many workers were started
        self.started = len(self._workers)

    def __enter__(self) -> FigureWorkers:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def draw(self, jobs: list[tuple[str, tuple]]) -> list:
        """Run every job, each a `(name, args)` of a function of `report.figures`.

        **Returns:** the functions' results (the figures' paths), in the order of `jobs`.
        **Raises:** what a job raises when it is drawn again here."""
        results: list = [None] * len(jobs)
        done = [False] * len(jobs)
        waiting = list(range(len(jobs)))
        lock = threading.Lock()
        live = [w for w in self._workers if w.poll() is None]
        feeders = [threading.Thread(target=_feed, args=(w, jobs, waiting, lock, results, done),
                                    daemon=True) for w in live]
        for feeder in feeders:
            feeder.start()
        deadline = time.monotonic() + TIMEOUT_S
        for feeder in feeders:
            feeder.join(max(0.0, deadline - time.monotonic()))
        if any(feeder.is_alive() for feeder in feeders):
            # a worker that hangs is killed first: its feeder may be blocked writing a large
            # job to it (holding the pipe's lock); then its job is drawn here
            for worker, feeder in zip(live, feeders, strict=True):
                if feeder.is_alive():
                    worker.kill()
            for feeder in feeders:
                feeder.join()
            self.close()
        from . import figures

        self.drawn_here = [i for i in range(len(jobs)) if not done[i]]
        for i in self.drawn_here:
            name, args = jobs[i]
            results[i] = getattr(figures, name)(*args)
        return results

    def close(self) -> None:
        """End the workers: each exits when its input closes; one still warming up (a run
        that stopped early) or hung is killed. None is drawing: `draw` has returned."""
        for worker in self._workers:
            try:
                worker.stdin.close()
            except OSError:
                pass
        for worker in self._workers:
            try:
                worker.wait(timeout=CLOSE_WAIT_S)
            except subprocess.TimeoutExpired:
                worker.kill()
                worker.wait()
            worker.stdout.close()
        self._workers = []


def _feed(worker, jobs, waiting, lock, results, done) -> None:
    """One worker's jobs, taken from `waiting` until it is empty or the worker fails."""
    while True:
        with lock:
            if not waiting:
                return
            i = waiting.pop(0)
        try:
            pickle.dump(jobs[i], worker.stdin)
            worker.stdin.flush()
            status, value = pickle.load(worker.stdout)
        except (OSError, EOFError, pickle.UnpicklingError, ValueError):
            return  # job i (and any left) are drawn by the caller
        if status == "ok":
            results[i], done[i] = value, True


def _warm_up() -> None:
    """What every figure needs first: matplotlib, its fonts, the mathtext of log axes, the
    layout and the PNG encoder, and the figure modules."""
    import io

    from matplotlib.figure import Figure

    from . import figures, packing_picture  # noqa: F401

    fig = Figure(figsize=(2, 2))
    ax = fig.subplots()
    ax.semilogy([1, 2], [1, 100], label="a")
    ax.set_title("warm-up")
    ax.legend()
    fig.tight_layout()
    fig.savefig(io.BytesIO(), format="png", dpi=40)


def serve() -> None:
    """A worker's loop: warm up, then draw each pickled `(name, args)` read from stdin and
    write back `("ok", result)` or `("error", message)`, until stdin closes."""
    answers, requests = sys.stdout.buffer, sys.stdin.buffer
    sys.stdout = sys.stderr  # what the drawing code prints must not mix with the answers
    if hasattr(os, "nice"):
        # the run's process goes first while it computes; when it waits for the figures, the
        # workers have the cores to themselves
        os.nice(NICE)
    _warm_up()
    from . import figures

    while True:
        try:
            name, args = pickle.load(requests)
        except EOFError:
            # every answer is flushed and every figure closed: no teardown of matplotlib
            os._exit(0)
        try:
            answer = ("ok", getattr(figures, name)(*args))
        except Exception as err:  # drawn again by the caller, which raises it
            answer = ("error", f"{type(err).__name__}: {err}")
        pickle.dump(answer, answers)
        answers.flush()
