"""Explicit process setup (issue 17): importing jaxgran switches nothing; `jaxgran.setup()`
makes float64 and the cores; a float32 state is refused with one line naming the fix, never
run (a user's script that relied on the import gets the error, not other numbers)."""

import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import pytest

import jaxgran as jg
from jaxgran.process import precision

#: a user's script of before: it imports jaxgran and expects float64
OLD_SCRIPT = textwrap.dedent("""
    import jax, jaxgran as jg
    print("x64 after import:", jax.config.jax_enable_x64)
    atoms = jg.lattice_atoms(lx=0.1, h=0.05, speed=0.05, seed=1)
    try:
        jg.from_atoms(atoms, intruder_velocity=0.1)
    except jg.PrecisionError as err:
        print("refused:", err)
    jg.setup()
    jg.setup()  # a second call changes nothing
    system, state, _ = jg.from_atoms(atoms, intruder_velocity=0.1)
    print("after setup:", state.particles.position.dtype, jax.config.jax_enable_x64)
""")


def _python(code, **env):
    environment = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    environment.update(env)
    return subprocess.run([sys.executable, "-c", code], env=environment, capture_output=True,
                          text=True, timeout=300)


def test_importing_jaxgran_switches_nothing_and_a_float32_state_is_refused():
    proc = _python(OLD_SCRIPT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = proc.stdout
    assert "x64 after import: False" in out
    refused = next(line for line in out.splitlines() if line.startswith("refused:"))
    assert "from_atoms: JAX is in float32 mode" in refused
    assert "call jaxgran.setup() before creating arrays, or set JAX_ENABLE_X64=1" in refused
    assert "after setup: float64 True" in out


def test_jax_enable_x64_in_the_environment_is_enough_but_cores_need_the_setup():
    proc = _python(OLD_SCRIPT, JAX_ENABLE_X64="1")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "x64 after import: True" in proc.stdout and "refused" not in proc.stdout
    # a core count that only setup() applies, asked for without it: said once, in one line
    # (and setup() after the first arrays is too late for it: an error, not a silent no-op)
    proc = _python(OLD_SCRIPT, JAX_ENABLE_X64="1", JAXGRAN_CPU_THREADS="1")
    if len(os.sched_getaffinity(0)) > 1:
        assert "comes too late" in proc.stderr.strip().splitlines()[-1]
    warned = [line for line in proc.stderr.splitlines() if "has no effect" in line]
    assert len(warned) == 1, proc.stderr[-2000:]
    assert "JAXGRAN_CPU_THREADS=1 has no effect: jaxgran.setup() was not called" in warned[0]
    assert "<string>" in warned[0]  # the warning points at the user's call


def test_the_engine_refuses_a_float32_state_in_one_line():
    atoms = jg.lattice_atoms(lx=0.1, h=0.05, speed=0.05, seed=1)
    system, state, _ = jg.from_atoms(atoms, intruder_velocity=0.1)
    p = state.particles
    single = jg.core.state.replace(state, particles=jg.core.state.replace(
        p, position=jnp.asarray(p.position, jnp.float32)))
    with pytest.raises(jg.PrecisionError, match="simulate got a float32 state; jaxgran needs "
                       "float64 states: call jaxgran.setup"):
        jg.simulate(single, system, jg.ContactParams(), 2e-6, 10)
    with pytest.raises(precision.PrecisionError, match="^[^\n]*$"):
        precision.check_float64(single.particles.position, "x")
    precision.check_float64(state.particles.position, "x")  # float64 passes


def test_the_command_makes_the_setup_and_refuses_a_bad_core_count_in_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "jaxgran.cli", "pack", "--out",
                           str(tmp_path / "p.data")],
                          env=dict(os.environ, JAXGRAN_CPU_THREADS="0"), capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxgran pack: JAXGRAN_CPU_THREADS must be")


def test_a_float64_numpy_state_is_refused_while_jax_is_in_float32_mode():
    # a state read back as NumPy float64 arrays passes a dtype check, but JAX would compute
    # with it in float32: refused, as the coarse-graining of NumPy arrays is
    code = textwrap.dedent("""
        import jax, numpy as np, jaxgran as jg
        from jaxgran.analysis import coarse_graining as cg
        jg.setup()
        atoms = jg.lattice_atoms(lx=0.1, h=0.05, speed=0.05, seed=1)
        system, state, _ = jg.from_atoms(atoms, intruder_velocity=0.1)
        state = jax.tree_util.tree_map(np.asarray, state)
        jax.config.update("jax_enable_x64", False)
        for call in (lambda: jg.simulate(state, system, jg.ContactParams(), 2e-6, 10),
                     lambda: cg.density_fields(cg.PointGrid(0.05, 0.01, 5), np.zeros(2),
                                               np.zeros((3, 2)), np.ones(3), np.zeros((3, 2)),
                                               0.01)):
            try:
                call()
                print("ran")
            except jg.PrecisionError as err:
                print("refused:", str(err).splitlines()[0][:60])
    """)
    proc = _python(code)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("refused: simulate: JAX is in float32 mode; jaxgran needs")
    assert lines[1].startswith("refused: coarse_graining.density_fields: JAX is in float32")


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores to narrow")
def test_a_cpu_list_after_the_first_computation_is_refused_not_ignored():
    code = textwrap.dedent("""
        import os, jax.numpy as jnp, jaxgran as jg
        jnp.zeros(3).block_until_ready()  # JAX makes its CPU backend, a pool for every core
        os.environ["JAXGRAN_CPU_LIST"] = str(min(os.sched_getaffinity(0)))
        try:
            jg.setup()
            print("accepted")
        except RuntimeError as err:
            print("refused:", err)
    """)
    proc = _python(code)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("refused: JAXGRAN_CPU_LIST = ")
    assert "comes too late" in proc.stdout
