"""Figures drawn by worker processes (`report.figure_workers`): the same bytes as drawn in
this process, no JAX in a worker, what a worker cannot do drawn here, and
`JAXGRAN_FIGURE_WORKERS`."""

import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest

from jaxgran import config as cfg
from jaxgran import experiment
from jaxgran.report import figure_workers
from jaxgran.report.figure_workers import BOOT, ENVIRONMENT_VARIABLE, FigureWorkers
from jaxgran.report.figures import RunView, run_figure_names
from jaxgran.io.run_folder import read_timeseries

SMALL = ["system.lx=0.2", "system.h=0.08", "intruder.diameter=0.03", "intruder.velocity=0.5",
         "run.sample_every=100", "run.transient=0", "packing.store=none", "run.steps=1000",
         "analysis.fields_every=500"]


@pytest.fixture(scope="module")
def run_folder(packing_file, tmp_path_factory):
    """A finished run with every figure's files, its figures drawn by two workers."""
    folder = tmp_path_factory.mktemp("run")
    config = cfg.load(overrides=SMALL + [f'packing.file="{packing_file}"'])
    experiment.run(config, folder, quiet=True, figure_workers=2)
    return folder, config


def jobs_of(folder, config):
    return experiment.figure_jobs(folder, read_timeseries(folder / "timeseries.csv"), config)


def copy_without_figures(folder, to):
    shutil.copytree(folder, to)
    for png in to.glob("*.png"):
        png.unlink()
    return to


def test_workers_draw_every_figure_as_this_process_does(run_folder, tmp_path):
    folder, config = run_folder
    jobs = jobs_of(folder, config)
    assert [args[2] for name, args in jobs[1:]] == list(experiment.FIGURES)
    by_workers = copy_without_figures(folder, tmp_path / "workers")
    here = copy_without_figures(folder, tmp_path / "here")
    with FigureWorkers(2) as workers:
        paths = workers.draw(jobs_of(by_workers, config))
        assert workers.drawn_here == []  # the workers drew them all
    assert [p.name for p in paths] == ["drag.png"] + list(experiment.FIGURES)
    with FigureWorkers(0) as workers:
        workers.draw(jobs_of(here, config))
        assert workers.drawn_here == list(range(len(jobs)))
    for path in paths:
        assert path.read_bytes() == (here / path.name).read_bytes(), path.name
        # and as the run's own workers drew them
        assert path.read_bytes() == (folder / path.name).read_bytes(), path.name


def test_a_worker_draws_without_jax(run_folder, tmp_path):
    folder, config = run_folder
    copy = copy_without_figures(folder, tmp_path / "copy")
    root = str(experiment.__file__).rsplit("/study/", 1)[0]
    probe = BOOT.replace("from jaxgran.report.figure_workers import serve\nserve()\n", "") + (
        "from jaxgran.report import figure_workers, figures\n"
        "figure_workers._warm_up()\n"
        f"print(len(figures.run_figures({str(copy)!r})))\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib')))\n")
    out = subprocess.run([sys.executable, "-c", probe, root], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:2] == [str(len(experiment.FIGURES)), "[]"]
    assert sorted(p.name for p in copy.glob("*.png")) == sorted(experiment.FIGURES)


def test_what_the_workers_cannot_draw_is_drawn_here(run_folder, tmp_path):
    folder, config = run_folder
    copy = copy_without_figures(folder, tmp_path / "copy")
    jobs = jobs_of(copy, config)
    with FigureWorkers(2) as workers:
        for worker in workers._workers:  # both die before the figures are due
            worker.kill()
            worker.wait()
        paths = workers.draw(jobs)
        assert workers.drawn_here == list(range(len(jobs)))
    for path in paths:
        assert path.read_bytes() == (folder / path.name).read_bytes(), path.name


def test_a_figure_that_fails_in_a_worker_raises_here(run_folder, tmp_path):
    folder, config = run_folder
    view = RunView.from_config(config)
    empty = tmp_path / "empty"
    empty.mkdir()
    with FigureWorkers(1) as workers:
        with pytest.raises(FileNotFoundError, match="analysis.json"):
            workers.draw([("run_figure", (empty, view, "stress_pdf.png"))])
        assert workers.drawn_here == [0]
        # the worker lives on for the next job
        travel = np.linspace(0, 1e-3, 11)
        paths = workers.draw([("drag_figure", (empty / "drag.png", travel, travel, 0.0, "t"))])
        assert workers.drawn_here == [] and paths[0].stat().st_size > 10_000
    assert run_figure_names(empty) == []


@pytest.mark.parametrize("value, count", [("0", 0), ("3", 3), (" 1 ", 1)])
def test_the_variable_sets_the_count(value, count, monkeypatch):
    monkeypatch.setenv(ENVIRONMENT_VARIABLE, value)
    assert figure_workers.default_count() == count


def test_without_the_variable_two_workers_where_two_cores_are_allowed(monkeypatch):
    from jaxgran.process.threads import allowed_cores

    monkeypatch.delenv(ENVIRONMENT_VARIABLE, raising=False)
    assert figure_workers.default_count() == (2 if len(allowed_cores()) >= 2 else 0)


@pytest.mark.parametrize("value", ["two", "-1", "1.5"])
def test_a_bad_value_is_refused_in_one_line_before_the_run(value, capsys, monkeypatch):
    from jaxgran import cli

    monkeypatch.setenv(ENVIRONMENT_VARIABLE, value)
    monkeypatch.setattr(experiment, "run", lambda *a, **k: pytest.fail("work was done"))
    with pytest.raises(SystemExit) as exit_:
        cli.main(["run", "--quiet"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith(f"jaxgran run: {ENVIRONMENT_VARIABLE}={value!r}: not a whole number")


def test_workers_end_at_once_when_the_run_stops_early():
    import time

    workers = FigureWorkers(2)
    processes = list(workers._workers)
    assert len(processes) == 2
    started = time.perf_counter()
    workers.close()  # still warming up: killed, not waited for
    assert time.perf_counter() - started < 3.0
    assert all(process.poll() is not None for process in processes)


@pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="needs POSIX signals")
@pytest.mark.parametrize("points", [11, 20_000])
def test_a_worker_that_hangs_is_ended_and_its_figure_drawn_here(points, monkeypatch, tmp_path):
    import os
    import threading

    monkeypatch.setattr(figure_workers, "TIMEOUT_S", 3.0)
    # 20 000 points are more than a pipe holds: the feeder blocks writing, not reading
    travel = np.linspace(0, 1e-3, points)
    workers = FigureWorkers(1)
    (worker,) = workers._workers
    os.kill(worker.pid, signal.SIGSTOP)  # it never answers
    paths = []
    drawer = threading.Thread(daemon=True, target=lambda: paths.extend(workers.draw(
        [("drag_figure", (tmp_path / "drag.png", travel, travel, 0.0, "t"))])))
    drawer.start()
    drawer.join(60)
    if drawer.is_alive():
        worker.kill()  # so that the suite goes on
        pytest.fail("draw hung on a worker that reads nothing")
    assert workers.drawn_here == [0] and paths[0].stat().st_size > 10_000
    assert worker.poll() is not None  # killed
    workers.close()


def test_a_run_says_when_its_workers_could_not_draw(packing_file, tmp_path, monkeypatch, capsys):
    """Workers that die at once (a broken start): the run's figures are all there, drawn in
    its own process, and the run says so."""
    monkeypatch.setattr(figure_workers, "BOOT", "raise SystemExit(3)")
    config = cfg.load(overrides=SMALL + [f'packing.file="{packing_file}"'])
    experiment.run(config, tmp_path, figure_workers=2)
    count = 1 + len(experiment.FIGURES)
    assert f"note: {count} of {count} figures were drawn in this process" in (
        capsys.readouterr().out)
    for name in ["drag.png"] + list(experiment.FIGURES):
        assert (tmp_path / name).exists(), name
