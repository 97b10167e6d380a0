"""JAXGRAN_CPU_THREADS: the cores XLA's CPU runtime may use (`jaxgran.threads`)."""

import os
import subprocess
import sys

import pytest

from jaxgran import threads


def _import_jaxgran(value):
    env = dict(os.environ, JAXGRAN_CPU_THREADS=value)
    code = ("import os, jaxgran, jax.numpy as jnp; jaxgran.setup(); "
            "jnp.ones(2).block_until_ready(); print(len(os.sched_getaffinity(0)))")
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=120)


def test_one_thread_restricts_the_process_before_the_backend():
    proc = _import_jaxgran("1")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().splitlines()[-1] == "1"


@pytest.mark.parametrize("value", ["0", "many", str(len(os.sched_getaffinity(0)) + 1)])
def test_bad_value_names_the_variable_and_the_range(value):
    proc = _import_jaxgran(value)
    assert proc.returncode != 0
    allowed = len(os.sched_getaffinity(0))
    assert (f"JAXGRAN_CPU_THREADS must be an integer from 1 to {allowed}" in proc.stderr), \
        proc.stderr[-2000:]


def test_too_late_once_the_backend_exists():
    import jax.numpy as jnp

    # make sure this test process has made its backend (importing jaxgran no longer does:
    # jax-md is imported lazily), or the limit would apply, to the whole test process
    jnp.ones(2).block_until_ready()
    allowed = len(os.sched_getaffinity(0))
    if allowed == 1:
        pytest.skip("one core: every valid limit is already in force")
    with pytest.raises(RuntimeError, match="comes too late"):
        threads.limit_cpu_threads(1)
    assert len(os.sched_getaffinity(0)) == allowed


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores")
def test_runs_started_side_by_side_get_different_cores(tmp_path):
    """Two processes with JAXGRAN_CPU_THREADS=1 at once: each claims a core of its own (they
    used to land both on the first)."""
    env = dict(os.environ, JAXGRAN_CPU_THREADS="1", JAXGRAN_CACHE_DIR=str(tmp_path))
    code = ("import os, sys, time, jaxgran; jaxgran.setup(); "
            "print(sorted(os.sched_getaffinity(0)), flush=True); time.sleep(float(sys.argv[1]))")
    first = subprocess.Popen([sys.executable, "-c", code, "20"], env=env,
                             stdout=subprocess.PIPE, text=True)
    first_cores = first.stdout.readline().strip()
    second = subprocess.run([sys.executable, "-c", code, "0"], env=env, capture_output=True,
                            text=True, timeout=120)
    first.kill()
    first.wait()
    assert second.returncode == 0, second.stderr[-2000:]
    assert first_cores != second.stdout.strip(), (first_cores, second.stdout)


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores")
@pytest.mark.parametrize("atoms, env, cores, xla_threads, says", [
    # a small system: XLA's pool of one thread (the steps on one core), the process on every
    # core (XLA's compiler splits a program over them)
    (500, {}, None, 1, "one core: 500 atoms"),
    (5_000, {}, None, 1, "one core: 5000 atoms"),
    (8_000, {}, None, None, "every allowed core: 8000 atoms"),
    (50_000, {}, None, None, "every allowed core: 50000 atoms"),
    (500, {"JAXGRAN_CPU_THREADS": "2"}, 2, 2, "JAXGRAN_CPU_THREADS=2"),
    (50_000, {"JAXGRAN_CPU_THREADS": "1"}, 1, 1, "JAXGRAN_CPU_THREADS=1"),
])
def test_the_thread_count_follows_the_system_size_unless_the_user_chose(tmp_path, atoms, env,
                                                                        cores, xla_threads,
                                                                        says):
    environment = {k: v for k, v in os.environ.items()
                   if k not in ("JAXGRAN_CPU_THREADS", "JAXGRAN_CPU_LIST")}
    # (XLA's pool: the native library, built anew in this cache folder, is not needed here)
    environment.update(env, JAXGRAN_CACHE_DIR=str(tmp_path), JAXGRAN_CPU_POOL="xla")
    # as the command does: the setup, then the count by the system's size, then the backend;
    # XLA's pool threads by their name
    code = ("import os, jax, jaxgran; from jaxgran.process import threads; "
            "jaxgran.setup(start_runtime=False); "
            f"print(threads.choose_for({atoms})); print(len(os.sched_getaffinity(0))); "
            "jax.numpy.ones(4).sum().block_until_ready(); "
            "names = [open(f'/proc/self/task/{t}/comm').read() "
            "for t in os.listdir('/proc/self/task')]; "
            "print(sum('XLAEigen' in n for n in names))")
    proc = subprocess.run([sys.executable, "-c", code], env=environment, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    choice, count, pool_threads = proc.stdout.strip().splitlines()[-3:]
    assert says in choice
    every = len(os.sched_getaffinity(0))
    assert int(count) == (cores or every)
    if int(pool_threads):  # (where XLA's pool threads carry their usual name)
        assert int(pool_threads) == (xla_threads or every)


def test_a_bad_pool_setting_is_refused_in_one_line_naming_it():
    env = dict(os.environ, JAXGRAN_CPU_POOL="eigen")
    proc = subprocess.run([sys.executable, "-c", "import jaxgran; jaxgran.setup()"], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "JAXGRAN_CPU_POOL must be one of team, xla, got 'eigen'" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "jaxgran.cli", "run", "no-such.toml"], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "JAXGRAN_CPU_POOL must be one of team, xla" in lines[0], lines


def test_without_a_cpu_affinity_jaxgran_runs_and_says_the_core_settings_cannot_apply():
    # macOS and Windows have no os.sched_getaffinity: the import and a run must still work,
    # and a core setting is refused in a warning instead of failing the run
    code = ("import os, warnings; del os.sched_getaffinity, os.sched_setaffinity; "
            "warnings.simplefilter('always'); import jax, jaxgran; jaxgran.setup(); "
            "from jaxgran.process import threads; "
            "print(threads.HAS_AFFINITY, threads.STARTING_CORES == tuple(range(os.cpu_count())), "
            "threads.choose_for(500) != '', float(jax.numpy.arange(4.0).sum()))")
    environment = {k: v for k, v in os.environ.items()
                   if k not in ("JAXGRAN_CPU_THREADS", "JAXGRAN_CPU_LIST")}
    proc = subprocess.run([sys.executable, "-c", code], env=dict(environment,
                          JAXGRAN_CPU_THREADS="1"), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["False", "True", "True", "6.0"]
    if (os.cpu_count() or 1) > 1:
        assert "JAXGRAN_CPU_THREADS = 1: this system" in proc.stderr
        assert "has no CPU affinity to restrict" in proc.stderr
