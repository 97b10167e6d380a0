"""The native integration step (`jaxgran/core/csrc/integrate.cc`, `native.drift` and
`native.kick`) against the JAX step it replaces on the CPU (`integrate._jax_step`): the same
state to rounding after one step and after a few hundred on a crowded lattice of disks and
dumbbells with walls and an intruder (and in a box periodic in x and y), with background
damping, with no dumbbells and with no free disks, under `vmap` (a batch against its members
one by one), split over threads (the rows are computed alone: bit-identical whatever the
split), and its gradient against the JAX step's with either backward of the halves (the JAX
halves' vjp, the native vjps, and the default: the kick's native vjp, the drift's JAX vjp);
and the halves' native vjps
(`integrate_vjp.cc`, `native.drift_vjp`, `native.kick_vjp`) against `jax.vjp` of the JAX
halves on random rows (the constants', dt's and the damping rate's cotangents included), split
over threads and under `vmap`."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
from helpers import crowded_lattice, export_every_platform
from jaxgran import integrate, native
from jaxgran.core.state import replace

FRICTIONAL = jg.ContactParams(mu=0.5)
DT = 2e-6

pytestmark = pytest.mark.skipif(os.environ.get(native.ENVIRONMENT_VARIABLE) == "off"
                                or not native.available(), reason="no native kernels")


@pytest.fixture(scope="module", params=["walls_intruder", "periodic_xy"])
def crowded(request):
    return crowded_lattice(request.param == "periodic_xy", FRICTIONAL, DT)


@pytest.fixture
def native_vjps(monkeypatch):
    """The halves differentiated by their native vjp kernels (read when a gradient is
    traced; the default is the JAX halves' vjp)."""
    monkeypatch.setattr(integrate, "NATIVE_STEP_BACKWARD", True)


def _advance(step_function, state, system, lists, params, steps):
    def body(s, _):
        return step_function(s, system, lists, params, DT), None

    return jax.jit(lambda s: jax.lax.scan(body, s, None, length=steps)[0])(state)


def _assert_states_close(a, b, relative):
    leaves_a, tree_a = jax.tree_util.tree_flatten(a)
    leaves_b, tree_b = jax.tree_util.tree_flatten(b)
    assert tree_a == tree_b
    for x, y in zip(leaves_a, leaves_b, strict=True):
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape and x.dtype == y.dtype
        if not np.issubdtype(x.dtype, np.floating):
            np.testing.assert_array_equal(x, y)
            continue
        scale = max(np.max(np.abs(y), initial=0.0), 1e-300)
        np.testing.assert_allclose(x, y, rtol=0, atol=relative * scale)


@pytest.mark.parametrize("viscous", [0.0, 1000.0])
def test_one_step_matches_the_jax_step(crowded, viscous):
    system, state, lists = crowded
    params = jg.ContactParams(mu=0.5, viscous=viscous)
    assert system.n_bodies > 0 and system.n_disks > 0
    got = _advance(integrate._native_step, state, system, lists, params, 1)
    want = _advance(integrate._jax_step, state, system, lists, params, 1)
    # positions to 1e-16 and velocities to 1e-15 of their largest; forces and springs, whose
    # overlaps r_i + r_j - |x_i - x_j| cancel the positions' leading digits, to ~2e-13
    _assert_states_close(got, want, 1e-12)


def test_many_steps_stay_together(crowded):
    # a chaotic system: the two roundings part slowly; after 300 steps still far below any
    # physical scale
    system, state, lists = crowded
    got = _advance(integrate._native_step, state, system, lists, FRICTIONAL, 300)
    want = _advance(integrate._jax_step, state, system, lists, FRICTIONAL, 300)
    _assert_states_close(got.particles.position, want.particles.position, 1e-12)
    _assert_states_close(got.bodies, want.bodies, 1e-8)


def test_step_uses_the_native_halves_by_default(crowded):
    system, state, lists = crowded
    text = jax.jit(lambda s: integrate.step(s, system, lists, FRICTIONAL, DT)).lower(
        state).as_text()
    assert native.DRIFT_TARGET in text and native.KICK_TARGET in text


def test_split_over_threads_is_bit_identical(crowded, monkeypatch):
    system, state, lists = crowded
    one = _advance(integrate._native_step, state, system, lists, FRICTIONAL, 20)
    monkeypatch.setattr(native, "PIECES", 3)
    monkeypatch.setattr(native, "MIN_ROWS_PER_STEP_PIECE", 16)
    three = _advance(integrate._native_step, state, system, lists, FRICTIONAL, 20)
    for x, y in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(three),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("pieces", [None, 3])
def test_in_place_updates_are_bit_identical_to_fresh_buffers(crowded, pieces, monkeypatch):
    """The drift, the kick and the pair forces write the state and springs into their
    operands' buffers (`native.IN_PLACE`); with fresh buffers the kernels copy the operands
    first: the same steps bit for bit, in one piece and split over threads."""
    system, state, lists = crowded
    before = [np.array(leaf) for leaf in jax.tree_util.tree_leaves(state)]
    monkeypatch.setattr(native, "PIECES", pieces)
    monkeypatch.setattr(native, "MIN_ROWS_PER_STEP_PIECE", 16)
    monkeypatch.setattr(native, "MIN_SLOTS_PER_PIECE", 64)
    in_place = _advance(integrate._native_step, state, system, lists, FRICTIONAL, 20)
    monkeypatch.setattr(native, "IN_PLACE", False)
    fresh = _advance(integrate._native_step, state, system, lists, FRICTIONAL, 20)
    for x, y in zip(jax.tree_util.tree_leaves(in_place), jax.tree_util.tree_leaves(fresh),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # and the state passed in is left as it was (XLA copies an operand still in use)
    for x, y in zip(before, jax.tree_util.tree_leaves(state), strict=True):
        np.testing.assert_array_equal(x, np.asarray(y))


def test_vmap_matches_members(crowded):
    system, state, lists = crowded
    params = [jg.ContactParams(mu=0.5), jg.ContactParams(mu=0.3, viscous=500.0)]
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *params)
    stepped = jax.jit(jax.vmap(lambda p: integrate._native_step(state, system, lists, p, DT)))(
        batch)
    for k, p in enumerate(params):
        alone = jax.jit(lambda s, p=p: integrate._native_step(s, system, lists, p, DT))(state)
        member = jax.tree_util.tree_map(lambda x, k=k: x[k], stepped)
        for x, y in zip(jax.tree_util.tree_leaves(member), jax.tree_util.tree_leaves(alone),
                        strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _speed_gradient(crowded, step_function):
    """d/dk_n of the grains' squared speeds after 30 steps of `step_function`."""
    system, state, lists = crowded

    def mean_speed(kn):
        params = jg.ContactParams(mu=0.5, kn=kn)
        final = _advance(step_function, state, system, lists, params, 30)
        return jnp.sum(final.particles.velocity ** 2) + jnp.sum(final.bodies.spin ** 2)

    return jax.grad(mean_speed)(jg.ContactParams().kn)


@pytest.fixture(scope="module")
def jax_step_gradient(crowded):
    """`_speed_gradient` of the JAX step (the reference of each native variant below)."""
    return _speed_gradient(crowded, integrate._jax_step)


@pytest.mark.parametrize("native_step_backward", [False, True, None])
def test_gradient_matches_the_jax_step(crowded, jax_step_gradient, native_step_backward,
                                       monkeypatch):
    if native_step_backward is not None:  # None: the default, the kick's kernel only
        monkeypatch.setattr(integrate, "NATIVE_STEP_BACKWARD", native_step_backward)
    got = _speed_gradient(crowded, integrate._native_step)
    np.testing.assert_allclose(got, jax_step_gradient, rtol=1e-9)


@pytest.mark.parametrize("dumbbell_fraction", [0.0, 1.0])
def test_disks_only_and_dumbbells_only(dumbbell_fraction):
    # no bodies, or no free disks: the kernels get empty rows and must still match
    atoms = jg.lattice_atoms(lx=0.08, h=0.04, dumbbell_fraction=dumbbell_fraction, speed=1.0,
                             seed=2, spacing=0.98, polydispersity=0.01, lobe_diameter=0.01,
                             walls=True, intruder=True, intruder_diameter=0.02,
                             intruder_velocity=0.5)
    if dumbbell_fraction == 1.0:  # the lattice fills its gaps with disks: take them out
        keep = atoms.types != jg.lammps_data.TYPE_DISK
        atoms = atoms.replace(**{name: getattr(atoms, name)[keep] for name in (
            "ids", "types", "molecule", "position", "diameter", "velocity", "omega")})
    system, state, _ = jg.from_atoms(atoms, intruder_velocity=0.5)
    assert (system.n_bodies == 0) == (dumbbell_fraction == 0.0)
    assert (system.n_disks == 0) == (dumbbell_fraction == 1.0)
    state, lists, _, _ = jg.simulate(state, system, FRICTIONAL, DT, 50, sample_every=50)
    got = _advance(integrate._native_step, state, system, lists, FRICTIONAL, 20)
    want = _advance(integrate._jax_step, state, system, lists, FRICTIONAL, 20)
    _assert_states_close(got, want, 1e-11)


def _random_halves(n, bodies, dt, seed=0):
    """Random arguments of both halves (walls included; unit orientations, spins up to ~10
    rad/s so that at dt = 0.05 the Richardson update is far from linear) and random
    cotangents of their results: `[(jax_half, native_vjp, arguments, cotangent)]`."""
    rng = np.random.default_rng(seed)
    walls = 3
    rows, mobile = n + 2 * bodies + walls, n + 2 * bodies

    def normal(*shape, scale=1.0):
        return jnp.asarray(scale * rng.normal(size=shape))

    def positive(*shape):
        return jnp.asarray(rng.uniform(0.5, 2.0, size=shape))

    q = rng.normal(size=(bodies, 2))
    q = jnp.asarray(q / np.linalg.norm(q, axis=1, keepdims=True))
    constants = (positive(n), positive(n), positive(bodies), positive(bodies),
                 normal(bodies, 2, 2))
    drift_args = (normal(rows, 2), normal(rows, 2), normal(rows, scale=10.0), normal(rows, 2),
                  normal(rows), normal(bodies, 2), q, normal(bodies, 2),
                  normal(bodies, scale=10.0), normal(bodies, 2), normal(bodies), *constants, dt)
    kick_args = (normal(mobile, 2), normal(mobile), normal(rows, 2), normal(rows, scale=10.0),
                 q, normal(bodies, 2), normal(bodies, scale=10.0), *constants, dt, 3.0)
    halves = []
    for half, vjp, args in ((integrate.jax_drift, native.drift_vjp, drift_args),
                            (integrate.jax_kick, native.kick_vjp, kick_args)):
        cotangent = tuple(normal(*out.shape) for out in half(*args))
        halves.append((half, vjp, args, cotangent))
    return halves


@pytest.mark.parametrize("dt", [2e-6, 0.05])
@pytest.mark.parametrize("n, bodies", [(7, 5), (0, 4), (6, 0)])
def test_half_vjps_match_the_jax_halves(n, bodies, dt):
    for half, vjp, args, cotangent in _random_halves(n, bodies, dt):
        got = jax.jit(vjp)(args, cotangent)
        want = jax.vjp(half, *args)[1](cotangent)
        assert len(got) == len(want) == len(args)
        for k, (x, y) in enumerate(zip(got, want, strict=True)):
            x, y = np.asarray(x), np.asarray(y)
            assert x.shape == y.shape, (half.__name__, k)
            scale = max(np.max(np.abs(y), initial=0.0), 1e-300)
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-13 * scale,
                                       err_msg=f"{half.__name__}, argument {k}")


def test_half_vjps_split_over_threads_are_bit_identical(monkeypatch):
    halves = _random_halves(40, 30, 0.01, seed=1)
    one = [jax.jit(vjp)(args, ct) for _, vjp, args, ct in halves]
    monkeypatch.setattr(native, "PIECES", 3)
    monkeypatch.setattr(native, "MIN_ROWS_PER_STEP_PIECE", 8)
    jax.clear_caches()
    three = [jax.jit(vjp)(args, ct) for _, vjp, args, ct in halves]
    for x, y in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(three),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_half_vjps_under_vmap_match_members():
    members = [_random_halves(5, 3, 0.01, seed=seed) for seed in (2, 3)]
    for k in range(2):  # drift, kick
        _, vjp, _, _ = members[0][k]
        args = jax.tree_util.tree_map(lambda *x: jnp.stack(x),
                                      *[(m[k][2], m[k][3]) for m in members])
        batched = jax.jit(jax.vmap(vjp))(*args)
        for j, member in enumerate(members):
            alone = jax.jit(vjp)(member[k][2], member[k][3])
            for x, y in zip(batched, alone, strict=True):
                np.testing.assert_array_equal(np.asarray(x)[j], np.asarray(y))


@pytest.mark.parametrize("native_step_backward", [False, True, None])
def test_gradient_runs_the_chosen_vjps(crowded, native_step_backward, monkeypatch):
    # the native vjp kernels only where asked; by default (None) the kick's only
    if native_step_backward is not None:
        monkeypatch.setattr(integrate, "NATIVE_STEP_BACKWARD", native_step_backward)
    system, state, lists = crowded

    def speed(kn):  # two steps: the first step's drift is independent of kn
        params = jg.ContactParams(mu=0.5, kn=kn)
        return jnp.sum(_advance(integrate.step, state, system, lists, params, 2)
                       .particles.velocity ** 2)

    text = jax.jit(jax.grad(speed)).lower(jg.ContactParams().kn).as_text()
    expected = ((False, True) if native_step_backward is None
                else (native_step_backward,) * 2)
    for target, wanted in zip((native.DRIFT_VJP_TARGET, native.KICK_VJP_TARGET), expected,
                              strict=True):
        assert (target in text) == wanted, target
    assert native.DRIFT_TARGET in text and native.KICK_TARGET in text  # the forward native


def test_other_platforms_lower_the_jax_halves_vjp(crowded, native_vjps):
    # lowered for CUDA (no GPU needed to lower), the step's gradient holds none of the halves'
    # native calls; for the CPU it holds their vjp kernels
    system, state, lists = crowded

    def speed(kn):
        params = jg.ContactParams(mu=0.5, kn=kn)
        return jnp.sum(_advance(integrate.step, state, system, lists, params, 2)
                       .particles.velocity ** 2)

    for platform, expected in (("cpu", True), ("cuda", False)):
        exported = export_every_platform(jax.grad(speed), platform, native.ALL_TARGETS,
                                         jg.ContactParams().kn)
        text = exported.mlir_module()
        for target in (native.DRIFT_VJP_TARGET, native.KICK_VJP_TARGET):
            assert (target in text) == expected, (platform, target)


def test_gradient_through_the_custom_vjp_matches_the_jax_step(crowded, native_vjps):
    # the halves' constants (every mass and inertia scaled, as `rho_A` does), the damping
    # rate and dt reach the native vjps through `_native_or_jax`: the gradient against the JAX
    # step's, in the three scale factors at once (one program each way, not three)
    system, state, lists = crowded

    def speed(x, step_function):
        density, viscous, time_step = x
        s = replace(system, mass=system.mass * density,
                    disk_inertia=system.disk_inertia * density,
                    body_mass=system.body_mass * density,
                    body_inertia=system.body_inertia * density)
        p = jg.ContactParams(mu=0.5, viscous=200.0 * viscous)
        dt = DT * time_step

        def body(c, _):
            return step_function(c, s, lists, p, dt), None

        final = jax.lax.scan(body, state, None, length=5)[0]
        return jnp.sum(final.particles.velocity ** 2) + jnp.sum(final.bodies.spin ** 2)

    ones = jnp.ones(3)
    got = jax.jit(jax.grad(lambda x: speed(x, integrate._native_step)))(ones)
    want = jax.jit(jax.grad(lambda x: speed(x, integrate._jax_step)))(ones)
    assert np.all(np.asarray(want) != 0.0), want  # each of density, viscous, dt matters
    np.testing.assert_allclose(got, want, rtol=1e-9)
