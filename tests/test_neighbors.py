"""The jax-md path of the contact lists (every platform but the CPU; here forced as
`JAXGRAN_NATIVE=off` does) never misses a pair: after a rebuild at a wider skin than the lists
were allocated with, after a skin widening inside `simulate`, and for every member of a batch
whose grains are larger than the first member's. The reference is the brute-force set of all
pairs within their own cutoff `r_i + r_j + skin` (wall-wall and same-dumbbell pairs excluded,
x periodic).
"""

import jax
import numpy as np
import pytest

import jaxgran as jg
from jaxgran import batch, native
from jaxgran import neighbors as nl
from jaxgran.packing import random_insertion
from jaxgran.simulation import default_skin, prepare
from jaxgran.state import replace


@pytest.fixture(autouse=True)
def jax_path(monkeypatch):
    """The jax-md rebuild and the JAX law, in freshly traced functions."""
    monkeypatch.setattr(native, "available", lambda: False)
    jax.clear_caches()
    yield
    jax.clear_caches()


def loose(scale_disks=1.0, seed=1):
    """A loose random packing (phi 0.45, ~100 grains) with its disks' diameters scaled."""
    atoms = random_insertion(0.15, 0.06, 0.45, 0.5, intruder_diameter=0.02, seed=seed)
    d = atoms.diameter * np.where(atoms.types == 1, scale_disks, 1.0)
    return jg.from_atoms(atoms.replace(diameter=d))


def all_pairs(position, system, skin) -> set:
    """Every pair (i > j) within r_i + r_j + skin, by brute force."""
    p, r = np.asarray(position), np.asarray(system.radius)
    i, j = np.tril_indices(len(r), -1)
    dx = p[i, 0] - p[j, 0]
    dx -= system.lx * np.round(dx / system.lx)
    dy = p[i, 1] - p[j, 1]
    near = dx * dx + dy * dy < (r[i] + r[j] + skin) ** 2
    walls = (i >= system.n_mobile) & (j >= system.n_mobile)
    lobe = (i >= system.n_disks) & (i < system.n_mobile) & (j >= system.n_disks)
    same_body = lobe & ((i - system.n_disks) // 2 == (j - system.n_disks) // 2)
    keep = near & ~walls & ~same_body
    return set(zip(i[keep].tolist(), j[keep].tolist(), strict=True))


def listed(lists) -> set:
    real = np.asarray(lists.candidate)
    return set(zip(np.asarray(lists.pair_i)[real].tolist(),
                   np.asarray(lists.pair_j)[real].tolist(), strict=True))


def beyond(pairs, position, system, distance) -> int:
    """How many of `pairs` are farther apart than `distance` (jax-md's old cutoff)."""
    p = np.asarray(position)
    n = 0
    for i, j in pairs:
        dx = p[i, 0] - p[j, 0]
        dx -= system.lx * np.round(dx / system.lx)
        n += np.hypot(dx, p[i, 1] - p[j, 1]) > distance
    return n


def test_a_rebuild_at_a_wider_skin_finds_every_pair():
    system, state, _ = loose()
    skin = default_skin(system)
    lists = nl.allocate(state, system, skin)
    state = replace(state, springs=nl.empty_springs(lists))
    position = state.particles.position
    assert listed(lists) == all_pairs(position, system, skin)
    wide = 3 * skin
    expected = all_pairs(position, system, wide)
    # the case exists: pairs beyond the allocation's cutoff 2 r_max + skin
    assert beyond(expected, position, system, lists.cutoff) > 0
    # a bare rebuild cannot reach them, and says so
    assert not nl.serves(lists, system, wide)
    assert bool(jax.jit(lambda *a: nl.rebuild(*a, wide))(lists, state, system).overflow)
    # the loop's rebuild allocates anew: every pair, springs carried
    new, _, reallocations = prepare(state, system, wide, lists)
    assert reallocations >= 1 and new.cutoff >= nl.grain_cutoff(system, wide)
    assert listed(new) == expected


def test_simulate_through_a_skin_widening_finds_every_pair():
    system, state, _ = loose()
    # every grain at 1 m/s moves 2e-5 m per sample of 10 steps: more than half of a 1e-5 m skin,
    # so simulate widens the skin (1.5x at a time) until a sample fits
    moving = np.zeros((system.n_particles, 2))
    moving[: system.n_mobile] = (0.6, 0.8)
    p = state.particles
    state = replace(state, particles=replace(p, velocity=p.velocity + moving))
    bodies = replace(state.bodies, velocity=state.bodies.velocity
                     + moving[system.n_disks:system.n_mobile:2])
    state = replace(state, bodies=bodies)
    state, lists, _, info = jg.simulate(state, system, jg.ContactParams(), 2e-6, 40,
                                        sample_every=10, skin=1e-5)
    assert info.skin > 1e-5
    at_build = np.vstack([np.asarray(lists.reference),
                          np.asarray(state.particles.position)[system.n_mobile:]])
    assert listed(lists) == all_pairs(at_build, system, info.skin)
    # and lists passed on to a call at a wider skin than they were made for
    wider = 4 * info.skin
    _, again, _, _ = jg.simulate(state, system, jg.ContactParams(), 2e-6, 10, sample_every=10,
                                 lists=lists, skin=wider)
    at_build = np.vstack([np.asarray(again.reference),
                          np.asarray(state.particles.position)[system.n_mobile:]])
    assert listed(again) == all_pairs(at_build, system, wider)


def test_lists_for_a_wider_skin_keep_the_shapes_and_the_compiled_chunk():
    """Lists allocated anew for a 1.2x wider skin, keeping the capacities of the old ones
    (their pairs fit), list every pair and step in the chunk compiled for the old lists: a
    skin widening costs no compilation of the steps."""
    from jaxgran import simulation

    system, state, _ = loose()
    skin = default_skin(system)
    lists = nl.allocate(state, system, skin)
    state = replace(state, springs=nl.empty_springs(lists))
    wider = nl.allocate(state, system, 1.2 * skin, keep=lists)
    assert wider.cutoff > lists.cutoff
    assert (wider.capacity, wider.intruder_neighbors.shape) == (
        lists.capacity, lists.intruder_neighbors.shape)
    assert listed(wider) == all_pairs(state.particles.position, system, 1.2 * skin)
    run = [simulation._chunk(state, system, new, jg.ContactParams(), 2e-6, 2, 2, 5)
           for new in (lists, wider)]
    assert simulation._steps._cache_size() == 1
    np.testing.assert_array_equal(run[0][0].particles.position, run[1][0].particles.position)


def test_a_call_with_wider_lists_starts_at_their_skin():
    """`simulate(lists=...)` without a skin starts at the skin the lists serve where that is
    wider than the default (a skin widened in an earlier call stays)."""
    system, state, _ = loose()
    wide = 3 * default_skin(system)
    lists = nl.allocate(state, system, wide)
    served = nl.skin_served(lists, system)
    assert nl.serves(lists, system, served) and served == pytest.approx(wide, rel=1e-12)
    state = replace(state, springs=nl.empty_springs(lists))
    _, _, _, info = jg.simulate(state, system, jg.ContactParams(), 2e-6, 20, sample_every=10,
                                lists=lists)
    assert info.skin == served and info.reallocations == 0


@pytest.mark.parametrize("default, count, kept, expected", [
    (130, 100, None, 130),  # nothing to keep: the default
    (130, 100, 120, 120),  # fits with 10% to spare: kept
    (130, 110, 120, 130),  # does not: the default
    (90, 110, 120, 120),  # never smaller than the kept capacity
])
def test_allocate_keeps_a_capacity_only_where_the_count_fits_it(default, count, kept,
                                                                 expected):
    assert nl._kept(default, count, kept) == expected


def test_every_batch_member_gets_the_cutoff_of_the_largest_grains():
    # same particle counts; the second member's disks 1.2x larger than the first member's
    members = [loose(), loose(scale_disks=1.2)]
    assert members[0][0].n_particles == members[1][0].n_particles
    systems = batch.stack([m[0] for m in members])
    states = batch.stack([m[1] for m in members])
    skin = default_skin(members[0][0])
    lists, _ = batch._prepare(states, systems, skin)
    assert lists.cutoff == nl.grain_cutoff(systems, skin) > nl.grain_cutoff(members[0][0], skin)
    first_cutoff = nl.grain_cutoff(members[0][0], skin)
    for k, (system, state, _) in enumerate(members):
        position = state.particles.position
        expected = all_pairs(position, system, skin)
        if k == 1:  # pairs a cutoff of the first member's grains would not propose
            assert beyond(expected, position, system, first_cutoff) > 0
        assert listed(batch._member(lists, k)) == expected


def _jaxmd_lists_both_ways(system, state, multiplier):
    """jax-md's list at `state`, from jax-md's own (eager) `allocate` and from
    `neighbors._jaxmd_allocate` (its `update`, compiled, with the capacities `allocate`
    would choose)."""
    skin = default_skin(system)
    fns = nl._jaxmd_for(system, nl.grain_cutoff(system, skin), multiplier)
    position = nl._box_coordinates_jit(state.particles.position, system)
    return fns.fns.allocate(position), nl._jaxmd_allocate(fns, position)


@pytest.mark.parametrize("box, periodic_y, multiplier", [
    ((0.15, 0.06, 0.45), False, 1.5),  # a cell list, walls
    ((0.15, 0.06, 0.45), True, 1.3),  # y periodic too
    ((0.15, 0.06, 0.45), False, 2.0),  # the gradient windows' multiplier
    ((0.05, 0.05, 0.45), False, 1.5),  # fewer than three cells across: no cell list
])
def test_compiled_allocation_is_jax_mds_own(box, periodic_y, multiplier):
    # the same pairs in the same slots and the same capacities as jax-md's eager allocate
    atoms = random_insertion(*box, 0.5, intruder_diameter=0.02, seed=3)
    system, state, _ = jg.from_atoms(atoms, periodic_y=periodic_y)
    eager, compiled = _jaxmd_lists_both_ways(system, state, multiplier)
    np.testing.assert_array_equal(np.asarray(compiled.idx), np.asarray(eager.idx))
    np.testing.assert_array_equal(np.asarray(compiled.reference_position),
                                  np.asarray(eager.reference_position))
    assert int(compiled.error.code) == int(eager.error.code) == 0
    for field in ("cell_list_capacity", "max_occupancy", "cell_size", "format"):
        assert getattr(compiled, field) == getattr(eager, field), field
    assert (compiled.cell_list_fn is None) == (eager.cell_list_fn is None)
    # and it updates as jax-md's own list does
    moved = state.particles.position + 1e-4
    np.testing.assert_array_equal(np.asarray(compiled.update(moved).idx),
                                  np.asarray(eager.update(moved).idx))


def test_allocation_falls_back_to_jax_mds_own_where_its_internals_differ(monkeypatch):
    system, state, _ = loose()
    skin = default_skin(system)
    fns = nl._jaxmd_for(system, nl.grain_cutoff(system, skin), 1.5)

    def missing(position):  # as a jax-md without the private helper it reads would fail
        raise AttributeError("module 'jax_md.partition' has no attribute '_cell_dimensions'")

    monkeypatch.setattr(fns, "filling", missing)
    position = nl._box_coordinates_jit(state.particles.position, system)
    eager, fallback = fns.fns.allocate(position), nl._jaxmd_allocate(fns, position)
    np.testing.assert_array_equal(np.asarray(fallback.idx), np.asarray(eager.idx))
    assert fallback.max_occupancy == eager.max_occupancy
