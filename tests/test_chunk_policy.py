"""The chunk loop's policy (`engine.chunks.ChunkPolicy`) on fake chunks: its decisions, and
the same trace of runs, redos, rebuilds and skins as the loop `simulate` had inline before
the policy was factored out (transcribed below as the reference)."""

import math
import random

import numpy as np

import pytest

from jaxgran.engine import chunks, simulation
from jaxgran.engine.chunks import ChunkPolicy, Next


class World:
    """A fake run: every sample moves the fastest particle by `speeds[k]` (m) in chunk `k`
    (the last speed repeats); fresh lists reset the displacement since the build."""

    def __init__(self, speeds):
        self.speeds, self.chunk, self.since_build, self.trace = list(speeds), 0, 0.0, []

    def run(self, n, skin):
        speed = self.speeds[min(self.chunk, len(self.speeds) - 1)]
        self.trace.append(("run", n, skin))
        return self.since_build + speed * n  # the largest displacement since the build

    def accepted(self, moved):
        self.chunk += 1
        self.since_build = moved

    def fresh(self, why, skin):
        self.trace.append((why, skin))
        self.since_build = 0.0


def old_loop(world, total, chunk_samples, skin, rebuild_every_chunk=False):
    """`simulate`'s loop as it was before `ChunkPolicy` (lists and steps left out)."""
    limit_sq, max_skin = (0.5 * skin) ** 2, 8.0 * skin
    done, moved_before, growth = 0, 0.0, 0.0
    while done < total:
        n = min(chunk_samples, total - done)
        moved = world.run(n, skin)
        if moved * moved > limit_sq:
            world.fresh("redo", skin)
            if moved_before == 0.0:
                next_try = simulation.after_outrun(chunk_samples, skin, max_skin)
                if next_try is None:
                    world.trace.append(("give up", skin))
                    return
                chunk_samples, wider_skin = next_try
                if wider_skin > skin:
                    skin = wider_skin
                    limit_sq = (0.5 * skin) ** 2
                    world.fresh("widen", skin)
            moved_before = 0.0
            continue
        world.accepted(moved)
        done += n
        growth = max(growth, moved - moved_before)
        moved_before = moved
        if done < total and (rebuild_every_chunk or simulation.may_outrun(moved, growth,
                                                                           skin)):
            world.fresh("rebuild", skin)
            moved_before = 0.0


def new_loop(world, total, chunk_samples, skin, rebuild_every_chunk=False):
    """The same loop on `ChunkPolicy`, as `simulate` runs it now."""
    policy = ChunkPolicy.widening(chunk_samples, skin, rebuild_every_chunk)
    done = 0
    while done < total:
        n = min(policy.chunk_samples, total - done)
        moved = world.run(n, policy.skin)
        if policy.outran(moved * moved):
            world.fresh("redo", policy.skin)
            next_try = policy.redo()
            if next_try is Next.GIVE_UP:
                world.trace.append(("give up", policy.skin))
                return
            if next_try is Next.WIDER:
                world.fresh("widen", policy.skin)
            continue
        world.accepted(moved)
        done += n
        if policy.accept(moved, more=done < total):
            world.fresh("rebuild", policy.skin)


def traces(speeds, total=64, chunk_samples=8, skin=1.0, rebuild_every_chunk=False):
    old, new = World(speeds), World(speeds)
    old_loop(old, total, chunk_samples, skin, rebuild_every_chunk)
    new_loop(new, total, chunk_samples, skin, rebuild_every_chunk)
    return old.trace, new.trace


def test_the_helpers_are_still_importable_from_simulation():
    assert simulation.after_outrun is chunks.after_outrun
    assert simulation.may_outrun is chunks.may_outrun
    assert simulation.outrun_message is chunks.outrun_message


def test_a_chunk_on_fresh_lists_halves_then_widens_then_gives_up():
    policy = ChunkPolicy.widening(4, 1.0)
    assert [policy.redo() for _ in range(2)] == [Next.SHORTER, Next.SHORTER]
    assert (policy.chunk_samples, policy.skin) == (1, 1.0)
    decisions = []
    while (decision := policy.redo()) is not Next.GIVE_UP:
        decisions.append((decision, policy.skin))
    # 1.5x steps up to 8x the first skin, the last one clipped to it
    skins = [1.5, 2.25, 3.375, 5.0625, 7.59375, 8.0]
    assert decisions == [(Next.WIDER, s) for s in skins]
    assert policy.chunk_samples == 1 and policy.limit_sq == 16.0


def test_a_chunk_on_older_lists_is_just_redone_on_fresh_ones():
    policy = ChunkPolicy.widening(8, 1.0)
    assert not policy.accept(0.1)  # 0.1 + 1.5 * 0.1 < 0.5: no rebuild
    assert policy.outran(0.6**2)
    assert policy.redo() is Next.REDO
    assert (policy.chunk_samples, policy.skin, policy.moved_before) == (8, 1.0, 0.0)
    assert policy.redo() is Next.SHORTER  # now on fresh lists


def test_rebuild_when_the_next_chunk_may_outrun_the_skin():
    policy = ChunkPolicy.widening(8, 1.0)
    assert not policy.accept(0.15)
    assert policy.accept(0.3)  # 0.3 + 1.5 * 0.15 > 0.5
    assert policy.moved_before == 0.0 and policy.growth == 0.15
    assert not policy.accept(0.4, more=False)  # nothing after the last chunk


def test_the_outrun_test_is_strict():
    policy = ChunkPolicy.widening(8, 1.0)
    assert not policy.outran(0.25) and policy.outran(math.nextafter(0.25, 1.0))


def test_the_compression_halves_to_one_step_and_gives_up_without_widening():
    policy = ChunkPolicy(100, 0.002, max_skin=0.002, rebuild_every_chunk=True)
    assert policy.accept(1e-6)  # it rebuilds after every chunk, however little moved
    decisions = [policy.redo() for _ in range(8)]
    assert decisions == [Next.SHORTER] * 6 + [Next.GIVE_UP] * 2
    assert (policy.chunk_samples, policy.skin) == (1, 0.002)


@pytest.mark.parametrize("speeds", [
    [0.01],  # slow: rebuilds now and then, never redone
    [0.01, 0.01, 0.2, 0.01],  # one fast chunk: redone on older lists, then on fresh ones
    [0.01, 0.3, 0.01],  # outruns once on fresh lists: halves
    [0.9, 0.01],  # one sample outruns: the skin widens
    [5.0],  # nothing helps: gives up
])
@pytest.mark.parametrize("rebuild_every_chunk", [False, True])
def test_the_policy_makes_the_old_loops_decisions(speeds, rebuild_every_chunk):
    old, new = traces(speeds, rebuild_every_chunk=rebuild_every_chunk)
    assert new == old
    assert any(event[0] == "run" for event in new)


def test_the_policy_makes_the_old_loops_decisions_on_random_runs():
    rng = random.Random(17)
    for _ in range(200):
        speeds = [rng.choice([0.001, 0.01, 0.05, 0.1, 0.3, 0.7, 2.0]) for _ in range(12)]
        total, chunk = rng.randint(1, 80), rng.randint(1, 16)
        old, new = traces(speeds, total, chunk, rng.choice([0.5, 1.0]),
                          rng.random() < 0.3)
        assert new == old


def test_a_member_gone_non_finite_does_not_hide_the_others_displacement():
    # the batch loop's skin test takes the largest displacement over its members; a NaN
    # member (retired by the finite check) must not turn that into NaN, which passes any test
    from jaxgran.engine.batch import largest_move

    assert largest_move(np.array([4.0e-6, np.nan, 9.0e-6, 1.0]), 3) == pytest.approx(3.0e-3)
    assert largest_move(np.array([np.nan, np.inf]), 2) == 0.0
    assert largest_move(np.array([2.5e-7, 1.0e-6]), 2) == math.sqrt(1.0e-6)  # as before


def test_a_batch_outrunning_the_widest_skin_stops_its_members_with_the_reason_not_a_crash():
    # two disks flying apart at 40 m/s move 8 mm per 100-step sample: more than any skin
    # the policy may widen to, so the batch cannot keep its lists; each member must come back
    # with that reason and its last good state (the scan layer then writes its row)
    import jaxgran as jg
    from jaxgran.engine.batch import simulate_batch, stack
    from helpers import two_disks

    atoms = two_disks(-80.0, gap=1e-3)
    system, state, _ = jg.from_atoms(atoms, inertia="sphere")
    params = jg.ContactParams()
    results = simulate_batch(stack([state, state]), stack([system, system]),
                             stack([params, params]), 2e-6, [400, 400], sample_every=100)
    for result in results:
        assert "sample more often" in result.error
        assert int(result.state.step) == 0
        assert np.array_equal(np.asarray(result.state.particles.position),
                              np.asarray(state.particles.position))
