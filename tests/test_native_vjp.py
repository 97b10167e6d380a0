"""The native vjp kernel (`native.grain_forces_vjp`, `JaxgranGrainForcesVjp` in
`jaxgran/core/csrc/hertz_pairs.cc`) against the vjp of the JAX contact law it replaces as the
backward pass of `forces.grain_forces`: every cotangent leaf to rounding, with random output
cotangents, on states that take every branch of the law (no contact, sticking and sliding
contacts, sliding without a spring, a grazing contact, a pair exactly at contact distance,
grain-wall, dumbbell lobes, the periodic edges), in both spring modes; a pair one ulp into
contact (ill-conditioned: a looser tolerance), both with the law on a list of the touching
slots and on whole pieces; under `vmap`; lowered for another platform (no
native call); and the gradient of a windowed mean drag through 400 steps with either backward
pass."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
from helpers import crowded_lattice, export_every_platform, pushed_chain
from jaxgran import forces, native
from jaxgran import gradients as G
from jaxgran import neighbors as nl
from jaxgran.simulation import default_skin
from jaxgran.state import replace

FRICTIONAL = jg.ContactParams(mu=0.5)
DT = 2e-6
R = 0.005  # disk and lobe radius of the hand-made state (m)

pytestmark = pytest.mark.skipif(os.environ.get(native.ENVIRONMENT_VARIABLE) == "off",
                                reason="JAXGRAN_NATIVE=off")


@pytest.fixture(autouse=True)
def _kernel():
    if not native.available():
        pytest.skip("the native kernel cannot be built here")


def _atoms(rows, box):
    """AtomData from `(type, molecule, x, y)` rows, every diameter 2 R, at rest."""
    rows = np.array(rows, dtype=float)
    n = len(rows)
    return jg.AtomData(ids=np.arange(1, n + 1), types=rows[:, 0].astype(int),
                       molecule=rows[:, 1].astype(int), position=rows[:, 2:4].copy(),
                       diameter=np.full(n, 2 * R), velocity=np.zeros((n, 2)),
                       omega=np.zeros(n), box=box)


def hand_made(grazing=1e-12):
    """Pairs placed one by one so that each takes a chosen branch of the law (a bottom wall,
    no intruder). Rows (disks first, then lobes, then walls):

    - 0-1 sticking (overlap 1e-4 m, slow), 2-3 and 4-5 sliding (overlap 1e-5 m, 5 m/s
      tangential; 5-4 has no spring: sliding without one when the spring is not advanced),
    - 6-7 no contact (a 0.5 mm gap, inside the skin), 8-9 exactly at contact distance
      (`|del| = r_i + r_j` in floating point: not touching), 10-11 grazing (an overlap of
      `grazing` m; `None`: one ulp of 0.01), 12-13 across the periodic x edge, 14 on a wall
      disk,
    - dumbbells A (lobes 16, 17) and B (18, 19): lobe-lobe contact A-B, disk 15 on lobe 19.

    **Returns:** `(system, state, lists)`, random velocities (0.1 m/s) and spins (10/s),
    random springs (1e-7 m) on every touching pair but 5-4.
    """
    disk, lobe, wall = jg.systems.TYPE_DISK, jg.systems.TYPE_LOBE, jg.systems.TYPE_WALL
    rows = [
        (disk, 1, 0.0, 0.0), (disk, 2, 0.0099, 0.0),
        (disk, 3, 0.03, 0.0), (disk, 4, 0.03999, 0.0),
        (disk, 5, 0.06, 0.0), (disk, 6, 0.06999, 0.0),
        (disk, 7, -0.03, 0.0), (disk, 8, -0.0195, 0.0),
        (disk, 9, 0.0, 0.015), (disk, 10, 0.01, 0.015),
        (disk, 11, 0.0, -0.015),
        (disk, 12, np.nextafter(0.01, 0.0) if grazing is None else 0.01 - grazing, -0.015),
        (disk, 13, 0.097, 0.0), (disk, 14, -0.0931, 0.0),
        (disk, 15, 0.0, -0.0351),
        (disk, 16, 0.0098, 0.03),
        (lobe, 17, -0.03, 0.03), (lobe, 17, -0.02, 0.03),
        (lobe, 18, -0.0101, 0.03), (lobe, 18, -0.0001, 0.03),
    ]
    rows += [(wall, 100 + k, -0.1 + 0.01 * k, -0.045) for k in range(20)]
    atoms = _atoms(rows, box=(-0.1, 0.1, -0.05, 0.05))
    system, state, _ = jg.from_atoms(atoms, row_order="file")  # rows addressed by number
    p = state.particles
    # the exact edges need exact differences: x_i - x_j = 0.01 = r_i + r_j, and one ulp less
    position = p.position.at[9].set(jnp.array([0.01, 0.015])).at[8].set(
        jnp.array([0.0, 0.015]))
    lists = nl.allocate(replace(state, particles=replace(p, position=position)), system,
                        default_skin(system))

    keys = jax.random.split(jax.random.key(7), 3)
    n_mobile = system.n_mobile
    velocity = 0.1 * jax.random.normal(keys[0], p.velocity.shape)
    velocity = velocity.at[n_mobile:].set(0.0)
    velocity = velocity.at[3, 1].set(5.0).at[5, 1].set(5.0)
    spin = (10.0 * jax.random.normal(keys[1], p.spin.shape)).at[n_mobile:].set(0.0)
    spring = 1e-7 * jax.random.normal(keys[2], (2, lists.capacity))
    i, j = np.asarray(lists.pair_i), np.asarray(lists.pair_j)
    spring = jnp.where(jnp.asarray((i == 5) & (j == 4)), 0.0, spring)
    particles = replace(p, position=position, velocity=velocity, spin=spin)
    state = replace(state, particles=particles, springs=replace(state.springs, grain=spring))
    return system, state, lists


def simulated(periodic_y):
    """tests/test_native.py's jammed lattice, 200 steps on."""
    return crowded_lattice(periodic_y, FRICTIONAL, DT)


@pytest.fixture(scope="module", params=["hand_made", "walls_intruder", "periodic_xy"])
def config(request):
    if request.param == "hand_made":
        return request.param, hand_made()
    return request.param, simulated(periodic_y=request.param == "periodic_xy")


def _inputs(system, state, lists):
    p = state.particles
    return (p.position, p.velocity, p.spin, state.springs.grain, lists, system, FRICTIONAL, DT)


def _cotangent(outputs, seed):
    keys = jax.random.split(jax.random.key(seed), len(outputs))
    return tuple(jax.random.normal(k, o.shape, o.dtype) for k, o in zip(keys, outputs,
                                                                       strict=True))


def _jax_law_vjp(args, cotangent, update_spring):
    _, vjp = jax.vjp(lambda *a: forces.jax_grain_forces(*a, update_spring), *args)
    return vjp(cotangent)


def _jax_law_vjp_without_materialize(args, cotangent, update_spring):
    """The JAX law's vjp without `forces.materialize`'s division by dt / dt (the same
    values; its dt cotangent without the rounding artefact of that division)."""
    kept = forces.materialize
    forces.materialize = lambda arrays, one: tuple(arrays)
    try:
        return _jax_law_vjp(args, cotangent, update_spring)
    finally:
        forces.materialize = kept


def _assert_cotangents_match(got, want, skip=()):
    """Same structure and dtypes; every float leaf to rounding."""
    got_leaves, got_tree = jax.tree_util.tree_flatten_with_path(got)
    want_leaves, want_tree = jax.tree_util.tree_flatten_with_path(want)
    assert got_tree == want_tree
    for (path, a), (_, b) in zip(got_leaves, want_leaves, strict=True):
        name = jax.tree_util.keystr(path)
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        if b.dtype == jax.dtypes.float0 or name in skip:
            continue
        assert np.all(np.isfinite(a)), name
        # sums of per-pair terms in another order: rounding of the largest term
        scale = float(np.max(np.abs(b), initial=0.0))
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13 * scale, err_msg=name)


def _branches(config_name, system, state, lists, update_spring):
    """Check that the state takes the branches it is meant to (the law's own outputs)."""
    args = _inputs(system, state, lists)
    pairs = forces.grain_pairs(*args, update_spring)
    touching = np.asarray(pairs.touching)
    # F_t = F - F_n del / |del|: at the cap (sliding with a spring) |F_t| = mu |F_n|
    i, j = np.asarray(lists.pair_i), np.asarray(lists.pair_j)
    x = np.asarray(state.particles.position)
    ci, cj = np.minimum(i, len(x) - 1), np.minimum(j, len(x) - 1)
    d = x[ci] - x[cj]
    d[:, 0] -= system.lx * np.round(d[:, 0] / system.lx)
    if system.periodic_y:
        d[:, 1] -= system.ly * np.round(d[:, 1] / system.ly)
    fn = np.asarray(pairs.normal_force)
    unit = d / np.maximum(np.hypot(*d.T), 1e-300)[:, None]
    ft = np.hypot(*(np.stack([pairs.force_x, pairs.force_y], -1) - fn[:, None] * unit).T)
    sliding = touching & np.isclose(ft, FRICTIONAL.mu * np.abs(fn), rtol=1e-6)
    candidate = np.asarray(lists.candidate)
    assert np.any(candidate & ~touching)  # no contact
    assert 0 < sliding.sum() < touching.sum()  # sliding and sticking
    if config_name != "hand_made":
        return
    n_mobile, n_disks = system.n_mobile, system.n_disks

    def touches(a, b):
        return bool(touching[(i == a) & (j == b)].item())

    assert touches(1, 0) and not sliding[(i == 1) & (j == 0)].item()  # sticking
    assert sliding[(i == 3) & (j == 2)].item()
    # 5-4 has no spring: sliding without one gives no tangential force at all (F_t = 0:
    # the torque vanishes) unless the spring is advanced, and then it slides with one
    t54 = float(np.asarray(pairs.torque_per_radius)[(i == 5) & (j == 4)].item())
    assert touches(5, 4)
    if update_spring:
        assert sliding[(i == 5) & (j == 4)].item()
    else:
        assert t54 == 0.0
    assert not touches(7, 6) and np.any((i == 7) & (j == 6))  # a candidate, not touching
    assert not touches(9, 8) and np.any((i == 9) & (j == 8))  # exactly at contact distance
    assert touches(11, 10)  # grazing
    assert touches(13, 12)  # across the periodic edge
    assert np.any(touching & (i >= n_mobile) & (j == 14))  # on a wall
    assert touches(n_disks + 2, n_disks + 1)  # lobe-lobe, two dumbbells
    assert touches(n_disks + 3, 15)  # lobe-disk


@pytest.fixture(params=["listed", "ranged", "default"])
def vjp_path(request, monkeypatch):
    """The vjp kernel's law on the list of touching slots everywhere, on whole pieces
    everywhere, or as chosen by the share that touches (`native.VJP_DENSE_PERCENT`, read
    when a call is traced: the caches are cleared)."""
    percent = {"listed": 101, "ranged": -1}.get(request.param)
    if percent is not None:
        monkeypatch.setattr(native, "VJP_DENSE_PERCENT", percent)
    jax.clear_caches()
    yield request.param
    jax.clear_caches()


@pytest.mark.parametrize("update_spring", [True, False])
def test_vjp_matches_the_jax_laws(config, update_spring, vjp_path):
    config_name, (system, state, lists) = config
    _branches(config_name, system, state, lists, update_spring)
    args = _inputs(system, state, lists)
    outputs = forces.jax_grain_forces(*args, update_spring)
    for seed in (0, 1):
        cotangent = _cotangent(outputs, seed)
        want = _jax_law_vjp(args, cotangent, update_spring)
        got = jax.jit(forces._native_backward, static_argnums=0)(update_spring, args,
                                                                  cotangent)
        # dt is compared below: the JAX law's has a rounding artefact
        _assert_cotangents_match(got, want, skip=("[7]",))

        # dt: `forces.materialize` divides the gathered inputs by dt / dt, whose derivative
        # in dt, 1/dt - dt/dt^2, is not exactly 0 in floating point; the JAX law's dt
        # cotangent carries that (with update_spring=False it is all there is: the law does
        # not depend on dt). Without the division the JAX law's is the kernel's.
        want_dt = _jax_law_vjp_without_materialize(args, cotangent, update_spring)[7]
        np.testing.assert_allclose(np.asarray(got[7]), np.asarray(want_dt), rtol=1e-10,
                                   atol=0.0)
        if not update_spring:
            assert float(got[7]) == 0.0


def test_vjp_one_ulp_into_contact(vjp_path):
    # a pair one ulp (1.7e-18 m) into contact: the cotangents of its positions are ~1e10
    # (d sqrt(overlap) / d overlap ~ overlap^-1/2) and finite; they are ill-conditioned, the
    # JAX law's own, jitted and not, differ by 5e-10 relative there
    system, state, lists = hand_made(grazing=None)
    args = _inputs(system, state, lists)
    assert float(forces.grain_pairs(*args, True).touching[
        (lists.pair_i == 11) & (lists.pair_j == 10)].sum()) == 1
    for update_spring in (True, False):
        cotangent = _cotangent(forces.jax_grain_forces(*args, update_spring), 2)
        want = _jax_law_vjp_without_materialize(args, cotangent, update_spring)
        got = forces._native_backward(update_spring, args, cotangent)
        assert float(np.max(np.abs(np.asarray(got[0][10])))) > 1e8
        got_leaves, want_leaves = jax.tree.leaves(got), jax.tree.leaves(want)
        for a, b in zip(got_leaves, want_leaves, strict=True):
            if b.dtype != jax.dtypes.float0:
                assert np.all(np.isfinite(np.asarray(a)))
                np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-8,
                                           atol=1e-13 * float(np.max(np.abs(b))))


def test_grad_of_grain_forces_is_the_native_vjp(config):
    # jax.grad through forces.grain_forces runs the native backward and agrees with the JAX
    # law's (the parameters and the positions, as a loss would use them)
    _, (system, state, lists) = config
    weights = jax.random.normal(jax.random.key(3), (system.n_mobile, 2))
    p = state.particles

    def loss(grain_forces, position, kn, mu):
        params = jg.ContactParams(kn=kn, mu=mu)
        force, torque, spring = grain_forces(position, p.velocity, p.spin, state.springs.grain,
                                             lists, system, params, DT, True)
        return jnp.sum(force * weights) + jnp.sum(torque) * 100.0 + jnp.sum(spring) * 1e6

    def grad(grain_forces):
        return jax.jit(jax.grad(lambda *a: loss(grain_forces, *a), (0, 1, 2)))(
            p.position, 2.0e9, 0.5)

    jaxpr = str(jax.make_jaxpr(jax.grad(lambda *a: loss(forces.grain_forces, *a)))(
        p.position, 2.0e9, 0.5))
    assert native.VJP_TARGET in jaxpr
    _assert_cotangents_match(grad(forces.grain_forces), grad(forces.jax_grain_forces))


def test_vjp_under_vmap_matches_a_loop(config):
    _, (system, state, lists) = config
    p = state.particles
    shifts = jnp.array([0.0, 0.01, -0.02])
    args = _inputs(system, state, lists)
    cotangent = _cotangent(forces.jax_grain_forces(*args, True), 5)

    def vjp_at(shift):
        moved = (p.position, p.velocity + shift, *args[2:])
        return forces._native_backward(True, moved, cotangent)

    batched = jax.jit(jax.vmap(vjp_at))(shifts)
    one = jax.jit(vjp_at)
    for b, shift in enumerate(shifts):
        member = jax.tree.map(lambda x, b=b: x[b] if x.dtype != jax.dtypes.float0 else x,
                              batched)
        for got, want in zip(jax.tree.leaves(member), jax.tree.leaves(one(shift)),
                             strict=True):
            if want.dtype != jax.dtypes.float0:
                np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_other_platforms_lower_the_jax_laws_vjp(config):
    # lowered for CUDA (no GPU needed to lower), the gradient holds no native call; for the
    # CPU it holds the vjp kernel
    _, (system, state, lists) = config
    p = state.particles

    def loss(position):
        force, torque, spring = forces.grain_forces(position, p.velocity, p.spin,
                                                    state.springs.grain, lists, system,
                                                    FRICTIONAL, DT, True)
        return jnp.sum(force) + jnp.sum(torque) + jnp.sum(spring)

    targets = (native.TARGET, native.VJP_TARGET)
    for platform, expected in (("cpu", True), ("cuda", False)):
        exported = export_every_platform(jax.grad(loss), platform, targets, p.position)
        assert (native.VJP_TARGET in exported.mlir_module()) == expected, platform


# 47 grains (14 dumbbells), a chain pushed by an intruder: tests/test_gradients.py's window
WINDOW = dict(n_chunks=4, chunk_samples=5, sample_every=20)


def test_drag_gradient_is_the_jax_backwards(monkeypatch):
    system, state, lists, skin = pushed_chain()
    params = jg.ContactParams(mu=0.5)

    def gradient(native_backward):
        # the backward pass is chosen when the window is traced: trace it anew
        jax.clear_caches()
        monkeypatch.setattr(forces, "NATIVE_BACKWARD", native_backward)
        return G.drag_gradient(state, system, lists, params, DT, wrt=G.PARAMETERS, skin=skin,
                               setup=True, **WINDOW)

    value, grads, _ = gradient(True)
    value_jax, grads_jax, _ = gradient(False)
    assert value == value_jax  # the same forward pass
    assert value > 1.0
    for name in G.PARAMETERS:
        assert grads[name] != 0.0, name
        assert grads[name] == pytest.approx(grads_jax[name], rel=1e-9), name
