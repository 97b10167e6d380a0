"""The native pair kernels split over threads (`native.PIECES`, `hertz_pairs.cc`'s
`run_pieces`): P pieces of the pair slots, each scattering into its own buffer, summed in
piece order. The forces and their vjp in P pieces equal the one-piece kernel's (and the JAX
law's) to rounding, the per-slot springs bit for bit; repeated calls at one P are
bit-identical; by default P follows the process's thread count (`JAXGRAN_CPU_THREADS`, a
subprocess each), and a short simulation on two threads is the same in two runs. The half list
in pieces is the one-piece list exactly."""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

import jaxgran as jg
from helpers import crowded_lattice
from jaxgran import forces, native
from jaxgran.simulation import default_skin

FRICTIONAL = jg.ContactParams(mu=0.5)
DT = 2e-6

pytestmark = pytest.mark.skipif(os.environ.get(native.ENVIRONMENT_VARIABLE) == "off",
                                reason="JAXGRAN_NATIVE=off")


@pytest.fixture(scope="module", params=["walls_intruder", "periodic_xy"])
def crowded(request):
    """tests/test_native.py's jammed lattice (512 pair slots), 200 steps on."""
    if not native.available():
        pytest.skip("the native kernel is not in use here")
    return crowded_lattice(request.param == "periodic_xy", FRICTIONAL, DT)


@pytest.fixture
def split_small(monkeypatch):
    """Pieces of 64 slots at the least, so that a few hundred atoms split."""
    monkeypatch.setattr(native, "MIN_SLOTS_PER_PIECE", 64)
    return lambda pieces: monkeypatch.setattr(native, "PIECES", pieces)


def _inputs(system, state, lists):
    p = state.particles
    return (p.position, p.velocity, p.spin, state.springs.grain, lists, system, FRICTIONAL, DT)


def _forces(args, update_spring):
    # a new function each call: `PIECES` is read when the call is traced
    return [np.asarray(a) for a in jax.jit(lambda *a: forces.grain_forces(
        *a, update_spring))(*args)]


def _vjp(args, cotangent, law=forces.grain_forces):
    """The float cotangents of every argument but dt (the JAX law's carries a rounding
    artefact there: tests/test_native_vjp.py)."""
    _, back = jax.vjp(lambda *a: law(*a, True), *args)
    return [np.asarray(g) for g in jax.tree_util.tree_leaves(back(cotangent)[:7])
            if g.dtype != jax.dtypes.float0]


def _assert_close(got, want, atol_scale):
    for a, b in zip(got, want, strict=True):
        scale = float(np.max(np.abs(b), initial=0.0))
        np.testing.assert_allclose(a, b, rtol=0, atol=atol_scale * scale)


@pytest.mark.parametrize("update_spring", [True, False])
@pytest.mark.parametrize("pieces", [2, 3, 7])
def test_pieces_give_the_one_piece_forces(crowded, split_small, pieces, update_spring):
    system, state, lists = crowded
    args = _inputs(system, state, lists)
    split_small(1)
    one = _forces(args, update_spring)
    split_small(pieces)
    got, again = _forces(args, update_spring), _forces(args, update_spring)
    for a, b in zip(got, again, strict=True):
        assert np.array_equal(a, b)  # the same split, the same sums: bit for bit
    assert np.array_equal(got[2], one[2])  # springs: per slot, no sum
    # per-particle sums in another order: rounding of the largest term
    _assert_close(got, one, 1e-14)
    want = [np.asarray(a) for a in forces.jax_grain_forces(*args, update_spring)]
    _assert_close(got, want, 1e-12)


@pytest.mark.parametrize("pieces", [2, 5])
def test_pieces_give_the_one_piece_vjp(crowded, split_small, pieces):
    system, state, lists = crowded
    args = _inputs(system, state, lists)
    outputs = forces.jax_grain_forces(*args, True)
    keys = jax.random.split(jax.random.key(7), len(outputs))
    cotangent = tuple(jax.random.normal(k, o.shape, o.dtype) for k, o in zip(keys, outputs,
                                                                            strict=True))
    split_small(1)
    one = _vjp(args, cotangent)
    split_small(pieces)
    got, again = _vjp(args, cotangent), _vjp(args, cotangent)
    for a, b in zip(got, again, strict=True):
        assert np.array_equal(a, b)
    _assert_close(got, one, 1e-13)
    want = _vjp(args, cotangent, forces.jax_grain_forces)
    for a, b in zip(got, want, strict=True):
        scale = float(np.max(np.abs(b), initial=0.0))
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13 * scale)


def test_pieces_under_vmap_match_a_loop(crowded, split_small):
    system, state, lists = crowded
    split_small(3)
    p = state.particles
    shifted = (p.position, p.position + 1e-6)

    def call(position):
        return forces.grain_forces(position, p.velocity, p.spin, state.springs.grain, lists,
                                   system, FRICTIONAL, DT, True)

    batched = jax.jit(jax.vmap(call))(np.stack(shifted))
    for b, position in enumerate(shifted):
        single = jax.jit(lambda x: call(x))(position)
        for a, s in zip(batched, single, strict=True):
            np.testing.assert_array_equal(np.asarray(a[b]), np.asarray(s))


@pytest.mark.parametrize("pieces", [2, 3])
def test_the_half_list_is_the_same_in_pieces(crowded, monkeypatch, pieces):
    system, state, _ = crowded
    skin = default_skin(system)
    position = state.particles.position
    monkeypatch.setattr(native, "MIN_ROWS_PER_PIECE", 16)

    def half_list(capacity):
        return [np.asarray(a) for a in jax.jit(lambda x: native.half_list(
            x, system, skin, capacity))(position)]

    for capacity in (1024, 128):  # room for every pair, and an overflow
        monkeypatch.setattr(native, "PIECES", 1)
        one = half_list(capacity)
        monkeypatch.setattr(native, "PIECES", pieces)
        for a, b in zip(half_list(capacity), one, strict=True):
            np.testing.assert_array_equal(a, b)  # the same pairs in the same order
    assert int(one[2]) > 128  # (the second capacity did overflow)


# One process per thread count (XLA sizes its pool once per process). The lattice of
# `crowded_lattice`, split in 64-slot pieces at the least: the default split is one piece per
# thread; the forces and torques after 300 steps and the 300-step states are printed as JSON.
_CHILD = r"""
import json, sys
import numpy as np
import jaxgran as jg
getattr(jg, "setup", lambda: None)()
sys.path.insert(0, sys.argv[1])
import jax
from helpers import crowded_lattice
from jaxgran import forces, native
from jaxgran.simulation import default_skin
native.MIN_SLOTS_PER_PIECE = 64
params = jg.ContactParams(mu=0.5)
system, state, lists = crowded_lattice(False, params, 2e-6, steps=300)
p = state.particles
args = (p.position, p.velocity, p.spin, state.springs.grain, lists, system, params, 2e-6)
def force(pieces):
    native.PIECES = pieces
    out = jax.jit(lambda *a: forces.grain_forces(*a, True))(*args)
    return np.concatenate([np.ravel(o) for o in out[:2]])
default = force(None)
from jaxgran.process import threads
print(json.dumps(dict(
    runtime=threads.RUNTIME,
    position=np.asarray(p.position).tolist(), spin=np.asarray(p.spin).tolist(),
    default_is=[int(k) for k in (1, 2) if np.array_equal(default, force(k))],
    force=default.tolist())))
"""


def _child(threads: int, pool: str = "team") -> dict:
    env = dict(os.environ, JAXGRAN_CPU_THREADS=str(threads), JAX_ENABLE_X64="1",
               JAXGRAN_CPU_POOL=pool)
    proc = subprocess.run([sys.executable, "-c", _CHILD, os.path.dirname(__file__)],
                          env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores")
def test_two_threads_split_in_two_and_repeat_bit_for_bit():
    if not native.available():
        pytest.skip("the native kernel is not in use here")
    first, second, serial = _child(2), _child(2), _child(1)
    on_xla_pool = _child(2, pool="xla")
    assert "one thread" in first["runtime"] and "1 helper" in first["runtime"]
    assert "XLA's thread pool: 2" in on_xla_pool["runtime"]
    assert 2 in first["default_is"]  # by default, one piece per thread
    assert 2 in on_xla_pool["default_is"]
    assert 1 in serial["default_is"]
    for key in ("position", "spin", "force"):
        assert first[key] == second[key], key  # deterministic across runs
        # the pieces on jaxgran's team of helpers or on XLA's pool: the same bits
        assert first[key] == on_xla_pool[key], key
    # one thread and two agree to rounding (the sums' order), 300 steps on
    np.testing.assert_allclose(first["position"], serial["position"], rtol=0, atol=1e-12)


# A team of three helpers (started by hand, on any number of cores) or none: each call's
# pieces, fewer than the team's threads or as many, and its forces' hash over 50 calls.
_TEAM_CHILD = r"""
import hashlib, json, sys
import numpy as np
import jaxgran as jg
jg.setup()
sys.path.insert(0, sys.argv[1])
import jax
from helpers import crowded_lattice
from jaxgran import forces, native
native.MIN_SLOTS_PER_PIECE = 64
helpers = native.start_team(int(sys.argv[2]))
native.PIECES = 1  # (the same state in either process)
params = jg.ContactParams(mu=0.5)
system, state, lists = crowded_lattice(False, params, 2e-6, steps=100)
p = state.particles
args = (p.position, p.velocity, p.spin, state.springs.grain, lists, system, params, 2e-6)
hashes = {}
for pieces in (1, 2, 3, 4):
    native.PIECES = pieces
    call = jax.jit(lambda *a: forces.grain_forces(*a, True))
    digest = hashlib.sha256()
    for _ in range(50):
        digest.update(b"".join(np.asarray(o).tobytes() for o in call(*args)))
    hashes[pieces] = digest.hexdigest()
print(json.dumps(dict(helpers=helpers, hashes=hashes)))
"""


def test_a_team_larger_than_a_calls_pieces_gives_the_same_bits():
    # a call of P pieces wakes only P - 1 of the team's helpers (pieces.h, `Team::start`); the
    # others let it pass. Whichever threads ran them, P pieces give the bits of P pieces run
    # one after another on one thread, in every one of 50 calls.
    if not native.available():
        pytest.skip("the native kernel is not in use here")

    def child(helpers):
        env = dict(os.environ, JAXGRAN_CPU_THREADS="1", JAX_ENABLE_X64="1")
        proc = subprocess.run([sys.executable, "-c", _TEAM_CHILD, os.path.dirname(__file__),
                               str(helpers)], env=env, capture_output=True, text=True,
                              timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return json.loads(proc.stdout.strip().splitlines()[-1])

    team, alone = child(3), child(0)
    assert team["helpers"] == 3 and alone["helpers"] == 0
    assert team["hashes"] == alone["hashes"]


@pytest.mark.parametrize("pieces", [2, 3])
def test_pieces_do_not_depend_on_the_list_capacity(crowded, split_small, pieces):
    # a scan's members share one capacity, grown by any member's overflow: the same pairs
    # in a longer list must give the same bits, or a member's result would depend on the
    # others in its batch
    from jaxgran.core import neighbors as nl

    system, state, lists = crowded
    skin = default_skin(system)
    split_small(pieces)
    got = []
    for capacity in (512, 640, 1024):
        longer = nl.rebuild(nl.allocate(state, system, skin, pair_capacity=capacity), state,
                            system, skin)
        springs = nl.carry_springs(lists, longer, state.springs)
        p = state.particles
        args = (p.position, p.velocity, p.spin, springs.grain, longer, system, FRICTIONAL, DT)
        force, torque, spring = _forces(args, True)
        got.append((force, torque, spring[:, :512]))
        cotangent = (np.ones_like(force), np.ones_like(torque), np.zeros_like(spring))
        # the per-particle and parameter cotangents (per-slot ones follow the capacity)
        got[-1] += tuple(g for g in _vjp(args, cotangent) if g.ndim == 0
                         or g.shape[-1] != capacity)
    for other in got[1:]:
        for a, b in zip(got[0], other, strict=True):
            assert np.array_equal(a, b)


_RUNTIME = r"""
import os, jaxgran
jaxgran.setup()
from jaxgran import native, threads
names = []
for t in os.listdir("/proc/self/task"):
    try:
        names.append(open(f"/proc/self/task/{t}/comm").read().strip())
    except OSError:  # a thread that ended meanwhile
        pass
print(native.start_team(0), sum("XLAEigen" in n for n in names), names.count("jaxgran-team"),
      threads.RUNTIME, sep="|")
"""


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores")
@pytest.mark.parametrize("pool", ["team", "xla"])
def test_on_two_cores_xla_gets_one_thread_and_the_kernels_a_helper(pool):
    # `setup()` makes the backend: by default XLA's pool of one thread (its program stays on
    # it) and one helper of jaxgran's for the kernels; JAXGRAN_CPU_POOL=xla: XLA's pool of two
    if not native.available():
        pytest.skip("the native kernel is not in use here")
    env = dict(os.environ, JAXGRAN_CPU_THREADS="2", JAXGRAN_CPU_POOL=pool)
    proc = subprocess.run([sys.executable, "-c", _RUNTIME], env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    helpers, xla_threads, team_threads, runtime = proc.stdout.strip().splitlines()[-1].split("|")
    assert int(helpers) == (1 if pool == "team" else 0)
    assert int(team_threads) == int(helpers)  # the helper threads, by their name
    if int(xla_threads):  # (where XLA's pool threads carry their usual name)
        assert int(xla_threads) == (1 if pool == "team" else 2)
    assert ("one thread" in runtime) == (pool == "team"), runtime


def test_kernels_called_from_several_threads_at_once_give_the_serial_results(crowded,
                                                                            split_small):
    # one caller at a time has the team (pieces.h, `Team`): a second caller meanwhile runs its
    # pieces itself; either way every call gives the results of the same call made alone
    import threading

    if native.team_refusals() < 0:
        pytest.skip("no team of helpers in this process (one core)")
    refused_before = native.team_refusals()
    system, state, lists = crowded
    args = _inputs(system, state, lists)
    split_small(3)
    call = jax.jit(lambda *a: forces.grain_forces(*a, True))
    want = [np.asarray(o) for o in call(*args)]
    results, errors = [], []

    def repeat():
        try:
            for _ in range(20):
                results.append([np.asarray(o) for o in call(*args)])
        except Exception as error:  # (reported below, not lost in the thread)
            errors.append(error)

    callers = [threading.Thread(target=repeat) for _ in range(3)]
    for c in callers:
        c.start()
    for c in callers:
        c.join()
    assert not errors, errors
    assert len(results) == 60
    if native.team_refusals() == refused_before:
        pytest.skip("the calls never overlapped: the busy path did not run (results checked)")
    for got in results:
        for a, b in zip(got, want, strict=True):
            assert np.array_equal(a, b)
