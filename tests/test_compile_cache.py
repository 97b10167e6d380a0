"""JAX's persistent compilation cache (jaxgran/process/compile_cache.py): on by default in jaxgran's
cache folder, a path or `off` from JAXGRAN_COMPILATION_CACHE, the user's own setting kept, and
a second process that loads the cached programs gets bit-identical results."""

import os
import subprocess
import sys
import textwrap

# a short run on a lattice (native forces on the CPU), printed to the last bit
PROGRAM = textwrap.dedent("""
    import jax, numpy as np
    import jaxgran as jg
    jg.setup()
    print("cache:", jax.config.jax_compilation_cache_dir)
    atoms = jg.lattice_atoms(lx=0.1, h=0.05, speed=0.05, seed=1)
    system, state, _ = jg.from_atoms(atoms, intruder_velocity=0.1)
    state, _, samples, _ = jg.simulate(state, system, jg.ContactParams(), 2e-6, 400,
                                       sample_every=100)
    print("position:", np.asarray(state.particles.position).tobytes().hex()[:4000])
    print("drag:", repr(samples["drag"].tolist()))
""")


def run(env_update, program=PROGRAM):
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION")}
    env.update(env_update)
    out = subprocess.run([sys.executable, "-c", program], env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_a_second_process_reuses_the_cache_with_identical_results(tmp_path):
    folder = tmp_path / "xla"
    first = run({"JAXGRAN_COMPILATION_CACHE": str(folder)})
    assert f"cache: {folder}" in first
    entries = set(os.listdir(folder))
    assert entries, "the first process wrote no cache entries"
    second = run({"JAXGRAN_COMPILATION_CACHE": str(folder)})
    assert second == first  # the same programs, loaded from the cache: the same bits
    # nothing new to compile: the second process found every program it needed
    assert set(os.listdir(folder)) == entries
    off = run({"JAXGRAN_COMPILATION_CACHE": "off"})
    assert "cache: None" in off
    assert off.split("\n", 1)[1] == first.split("\n", 1)[1]  # and the same without it


def test_default_folder_and_the_users_own_setting(tmp_path):
    out = run({"JAXGRAN_CACHE_DIR": str(tmp_path), "JAXGRAN_COMPILATION_CACHE": ""},
              'import jax, jaxgran; print(jax.config.jax_compilation_cache_dir)')
    assert out.strip() == str(tmp_path / "xla")
    own = tmp_path / "mine"
    out = run({"JAX_COMPILATION_CACHE_DIR": str(own), "JAXGRAN_COMPILATION_CACHE": ""},
              'import jax, jaxgran; print(jax.config.jax_compilation_cache_dir)')
    assert out.strip() == str(own)


SIZE = 'import jax, jaxgran; print(jax.config.jax_compilation_cache_max_size)'

# a short program whose compilation is written to the cache
WRITE = ("import jax, jax.numpy as jnp, jaxgran; "
         "print(jax.jit(lambda x: x * 3.0 + 1.0)(jnp.ones(7)).sum())")


def test_a_size_limit_is_opt_in_and_keeps_the_old_entries_writable(tmp_path):
    base = {"JAXGRAN_CACHE_DIR": str(tmp_path), "JAXGRAN_COMPILATION_CACHE": ""}
    assert int(run(base, SIZE).strip()) == -1  # no limit by default
    run(base, WRITE)  # entries without access-time files, as a cache made before
    folder = tmp_path / "xla"
    old = sorted(p.name for p in folder.glob("*-cache"))
    assert old and not list(folder.glob("*-atime"))
    limited = dict(base, JAXGRAN_COMPILATION_CACHE_MAX_MB="5")
    assert int(run(limited, SIZE).strip()) == 5 * 1024**2
    # every old entry got its access-time file, so JAX's eviction can read them all
    assert sorted(p.name[: -len("-atime")] for p in folder.glob("*-atime")) == \
        sorted(n[: -len("-cache")] for n in old)
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION")}
    env.update(limited)
    out = subprocess.run([sys.executable, "-c", WRITE.replace("3.0", "5.0")], env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and "Error writing persistent compilation cache" not in \
        out.stderr, out.stderr[-2000:]
    assert len(list(folder.glob("*-cache"))) > len(old)  # the new program was written
    # a value that is not a number: one warning line, and no limit
    env.update(JAXGRAN_COMPILATION_CACHE_MAX_MB="lots")
    out = subprocess.run([sys.executable, "-c", SIZE], env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0 and int(out.stdout.strip()) == -1
    assert "JAXGRAN_COMPILATION_CACHE_MAX_MB='lots' is not a whole number" in out.stderr
