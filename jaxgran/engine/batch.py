"""Many runs of one system size advanced together: a batch axis over states, systems and
contact parameters, one jitted `vmap`ped chunk of steps, and the batch axis sharded over the
devices JAX sees.

Design (README, "Scans"):

- *One step for all members.* `integrate.run_chunk` is `vmap`ped over the leading axis of the
  state, the system (its array leaves: radii, masses, the intruder's size), the contact lists
  and `ContactParams`; `dt` and `sample_every` are shared. Members may differ in anything that
  is an array leaf: intruder velocity and diameter, mu, kn, ..., and the packing itself as long
  as the particle counts (the static shapes) are equal.
- *Shared rebuild decision, no `lax.cond`.* The step never rebuilds (`neighbors.py`): between
  chunks the host looks at the largest displacement over all members and, if any member may
  pass `skin / 2` in the next chunk, rebuilds every member's lists in one `vmap`ped call.
  Under `vmap` a rebuild test inside the step would become a `select` and rebuild every
  member every step; here a member pays at most one extra rebuild per chunk.
- *Common capacities.* Stacked lists need equal shapes: every member's lists are built from
  one template (the largest needed so far); when a rebuild overflows for any member, the
  template grows and every member is rebuilt with it (springs carried by pair).
- *Members of different lengths* (the same travel at different speeds) retire at the chunk
  boundary where they are done; the batch then shrinks, which costs one compilation per
  batch size met. So a batch costs the sum of its members' steps, as separate runs would,
  and never runs a finished member on.
- *A member that fails* (non-finite positions, a `guard` that refuses its samples) is retired
  with its error and its samples so far; the others go on.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..core import neighbors as nl
from ..core.contact import ContactParams
from ..core.integrate import evaluate_forces, run_chunk
from .chunks import ChunkPolicy, Next, outrun_message
from .simulation import SimulationError, default_skin
from ..core.state import State, System, replace
from ..process.precision import check_float64

__all__ = ["MemberResult", "batch_devices", "simulate_batch", "stack", "unstack"]


def stack(trees: Sequence):
    """Stack pytrees of one structure along a new leading axis `[B, ...]`."""
    return jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *trees)


def unstack(tree, size: int) -> list:
    """The members of a stacked pytree, `[B, ...]` -> `B` pytrees."""
    return [jax.tree_util.tree_map(lambda leaf, k=k: leaf[k], tree) for k in range(size)]


def _take(tree, index):
    """The members `index` of a stacked tree, in that order.

    Gathers only (no arithmetic), jitted: one dispatch for the whole tree instead of one per
    leaf; leaf by leaf, taking the three input trees cost a 555-grain batch about 20 ms per
    `simulate_batch` call on a 2-core CPU, 4-7% of a 5 000-step run (issue 19). Taking
    every member in order returns the tree itself (the loop's trees are never written in
    place, so sharing them is safe)."""
    index = [int(k) for k in index]
    size = jax.tree_util.tree_leaves(tree)[0].shape[0]
    if index == list(range(size)):
        return tree
    return _gather(tree, jnp.asarray(index))


@jax.jit
def _gather(tree, index):
    return jax.tree_util.tree_map(lambda leaf: leaf[index], tree)


@functools.partial(jax.jit, static_argnames=("size",))
def _broadcast(tree, size: int):
    # jitted for the same reason as `_take` (copies only)
    return jax.tree_util.tree_map(lambda leaf: jnp.broadcast_to(leaf, (size,) + leaf.shape),
                                  tree)


@dataclasses.dataclass
class MemberResult:
    """What one member of a batch ended with."""

    state: State | None  # the state after its last completed chunk
    samples: dict  # name -> [n_samples] numpy arrays, as `simulation.simulate` returns them
    steps: int  # completed steps
    error: str = ""  # why it stopped early ("" if it finished)
    wall_time_s: float = 0.0  # time from the batch's start to this member's last chunk


# --------------------------------------------------------------------------------------------
# compiled pieces (module level, so that every batch of the same shapes reuses them)


@jax.jit
def _batch_setup(states, systems, lists, params, dt):
    """Initial forces without advancing the springs (LAMMPS's `setup`), every member."""
    return jax.vmap(lambda s, sy, nb, p: evaluate_forces(s, sy, nb, p, dt, False))(
        states, systems, lists, params)


@functools.partial(jax.jit, static_argnames=("skin",))
def _batch_fresh(template, states, systems, skin):
    """Lists of the template's capacities at each member's positions (springs not moved)."""
    def one(nb, state, system):
        return nl.rebuild(nb, state, system, skin)

    return jax.vmap(one)(template, states, systems)


@functools.partial(jax.jit, static_argnames=("skin",))
def _batch_rebuild(template, states, systems, skin, lists):
    """`_batch_fresh` and, in the same dispatch, the springs carried from `lists` into the
    new lists (`lists=None`: zero springs), as `simulation._rebuild` does for one run. The
    carry is gathers and selects only, so fusing it changes no bit; the caller discards it
    when a member overflowed."""
    new = _batch_fresh(template, states, systems, skin)
    springs = (jax.vmap(nl.empty_springs)(new) if lists is None
               else jax.vmap(nl.carry_springs)(lists, new, states.springs))
    return new, springs


def largest_move(moved_sq, n_members: int) -> float:
    """The largest displacement since the last rebuild over the first `n_members` slots,
    from their squares `[B]`, ignoring members whose displacement is not finite: those are
    retired by the finite-position check, and a NaN must not hide the others' displacements
    from the skin test (a NaN compares false with any threshold)."""
    moved_sq = np.asarray(moved_sq)[:n_members]
    finite = moved_sq[np.isfinite(moved_sq)]
    return math.sqrt(float(finite.max())) if finite.size else 0.0


@jax.jit
def _all_finite(position):
    """[B] bool: every coordinate of the member finite."""
    return jnp.all(jnp.isfinite(position), axis=(1, 2))


@jax.jit
def _batch_carry(old, new, springs):
    return jax.vmap(nl.carry_springs)(old, new, springs)


@functools.partial(jax.jit, static_argnames=("capacity", "sample_every", "observe"))
def _batch_steps(states, systems, lists, params, dt, n_samples, capacity, sample_every,
                 observe=None):
    def one(state, system, nb, p):
        return run_chunk(state, system, nb, p, dt, n_samples, capacity, sample_every, observe)

    return jax.vmap(one)(states, systems, lists, params)


def _batch_chunk(states, systems, lists, params, dt, n_samples, capacity, sample_every,
                 observe=None):
    """The members' chunk, jitted, on lists without jax-md's part (`nl.for_steps`): lists
    of the same shapes allocated for a wider skin reuse its compilation."""
    return _batch_steps(states, systems, nl.for_steps(lists), params, dt, n_samples, capacity,
                        sample_every, observe)


# --------------------------------------------------------------------------------------------
# devices


def batch_devices(devices=None) -> list:
    """The devices a batch is split over: `devices`, or all that JAX sees."""
    return list(jax.devices() if devices is None else devices)


def _place(tree, devices):
    """Shard the leading (batch) axis of every leaf over `devices` (a 1-D mesh)."""
    if len(devices) <= 1:
        return tree
    mesh = jax.sharding.Mesh(np.array(devices), ("batch",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    return jax.device_put(tree, sharding)


# --------------------------------------------------------------------------------------------
# lists for a batch


def _prepare(states, systems, skin, lists=None):
    """Lists for every member at its positions, one set of capacities, springs carried from
    `lists` (zero without them). Lists whose cutoff is too short for `skin` (a wider skin)
    are allocated anew, keeping their capacities where the pairs fit them; an overflow grows
    them.

    Every member's lists get jax-md's cutoff of the largest grain over all members
    (`nl.grain_cutoff` of the stacked systems): the template is allocated on one member, and
    with that member's own cutoff a member of larger grains would miss pairs.

    **Returns:** `(lists, states)`.
    """
    size = states.step.shape[0]
    cutoff = nl.grain_cutoff(systems, skin)
    if lists is None or not nl.serves(lists, systems, skin):
        # capacities kept where the first member's counts fit them (the same shapes: no new
        # compilation of the chunk); a member that does not fit overflows below
        template = _broadcast(nl.allocate(_first(states), _first(systems), skin,
                                          cutoff=cutoff,
                                          keep=lists),
                              size)
    else:
        template = lists
    # the common case (no overflow) in one dispatch; after an overflow the springs are
    # carried below, from the lists they were valid in
    new, springs = _batch_rebuild(template, states, systems, skin, lists)
    for attempt in range(8):
        overflow = np.asarray(new.overflow)
        if not overflow.any():
            break
        k = int(np.flatnonzero(overflow)[0])
        # grow geometrically from the member that overflowed (each size is one compilation)
        grown = nl.allocate(_member(states, k), _member(systems, k), skin,
                            intruder_capacity=2 * new.intruder_neighbors.shape[1],
                            capacity_multiplier=2.0 + 0.5 * attempt,
                            pair_capacity=int(1.5 * new.pair_i.shape[1]) + 64,
                            cutoff=cutoff)
        new = _batch_fresh(_broadcast(grown, size), states, systems, skin)
        springs = None
    else:
        raise SimulationError("neighbor capacity overflow that reallocation cannot fix "
                              f"(member {int(np.flatnonzero(np.asarray(new.overflow))[0])})")
    if springs is None:
        springs = (jax.vmap(nl.empty_springs)(new) if lists is None
                   else _batch_carry(lists, new, states.springs))
    return new, replace(states, springs=springs)


def _first(tree):
    return _member(tree, 0)


def _member(tree, k: int):
    return _one(tree, jnp.asarray(k))


@jax.jit
def _one(tree, k):
    # one dispatch for the tree (as `_take`); a copy, so bit-identical to eager indexing
    return jax.tree_util.tree_map(lambda leaf: leaf[k], tree)


# --------------------------------------------------------------------------------------------
# the loop


def simulate_batch(states: State, systems: System, params: ContactParams, dt: float,
                   n_steps: Sequence[int], sample_every: int = 1, skin: float | None = None,
                   chunk_samples: int | None = None, setup: bool = True, observe=None,
                   guard: Callable[[int, dict], str] | None = None,
                   progress: Callable[[np.ndarray, np.ndarray], None] | None = None,
                   devices=None) -> list[MemberResult]:
    """Advance a batch of runs together.

    **Arguments:**
    - `states` `[B, ...]`, `systems` `[B, ...]` and `params` `[B]`: stacked with `stack`
      (the systems' static fields, i.e. the particle counts and box, must be equal).
    - `dt`, `sample_every`: shared. `n_steps`: `[B]` steps per member, each a multiple of
      `sample_every`.
    - `skin`: neighbor skin (m), default `simulation.default_skin` of the first member.
    - `chunk_samples`: samples per chunk (default about 200 steps).
    - `setup`: evaluate the initial forces first (LAMMPS's `setup`), as `simulate` does at
      step 0.
    - `observe`: extra jittable observables, as in `simulation.simulate`.
    - `guard(member, new_samples) -> message`: checked after every chunk; a message retires
      that member with it as its error.
    - `progress(steps_done [B], n_steps [B])`: called after every chunk.
    - `devices`: split the batch axis over these devices (default: all JAX sees). The batch
      is padded with copies of a member to a multiple of their number.

    **Returns:** one `MemberResult` per member, in order. A member that stopped early (its
    guard, non-finite positions, or particles outrunning the widest skin, which stops every
    member still running) has its `error` set, the samples it took and the last good state.
    **Raises:** `PrecisionError` for states that are not float64 (`jaxgran.setup()`);
    `SimulationError` for lists that reallocation cannot make large enough.
    """
    check_float64(states.particles.position, "simulate_batch")
    n_steps = np.asarray(n_steps, dtype=np.int64)
    size = int(states.step.shape[0])
    if n_steps.shape != (size,):
        raise ValueError(f"n_steps must give one count per member ({size}), got {n_steps}")
    if np.any(n_steps % sample_every) or np.any(n_steps < 0):
        raise ValueError(f"every n_steps must be a multiple of sample_every ({sample_every}), "
                         f"got {n_steps.tolist()}")
    devices = batch_devices(devices)
    skin = default_skin(_first(systems)) if skin is None else float(skin)
    if chunk_samples is None:
        chunk_samples = max(1, 200 // sample_every)
    capacity = chunk_samples
    policy = ChunkPolicy.widening(chunk_samples, skin)

    results = [MemberResult(None, {}, 0) for _ in range(size)]
    pieces: list[list[dict]] = [[] for _ in range(size)]
    done = np.zeros(size, np.int64)  # samples done per member
    total = n_steps // sample_every
    active = [k for k in range(size) if total[k] > 0]
    for k in range(size):
        if total[k] == 0:
            results[k].state = _member(states, k)

    def slots_of(members):
        # pad to a multiple of the device count with copies of the first member
        pad = (-len(members)) % len(devices)
        return members + [members[0]] * pad

    slots = slots_of(active) if active else []
    if slots:
        s_states, s_systems, s_params = (_place(_take(t, slots), devices)
                                         for t in (states, systems, params))
        s_lists, s_states = _prepare(s_states, s_systems, skin)
        if setup:
            s_states = _batch_setup(s_states, s_systems, s_lists, s_params, dt)
    t0 = time.perf_counter()
    while active:
        n = int(min(policy.chunk_samples, min(total[k] - done[k] for k in active)))
        saved = s_states
        new_states, samples, moved_sq = _batch_chunk(s_states, s_systems, s_lists, s_params, dt,
                                                     n, capacity, sample_every, observe)
        moved = largest_move(moved_sq, len(active))
        # the square of the largest member's displacement, as this loop has always tested
        # it (`simulate` tests the squared value it gets; they may differ in the last bit)
        if policy.outran(moved * moved):
            # some member may have missed a contact: redo the chunk for all, on fresh lists
            # for the skin the policy now asks for (lists that do not serve a wider one are
            # allocated anew by `_prepare`)
            if policy.redo() is Next.GIVE_UP:
                # every member still running stops here with what it measured (as `simulate`
                # keeps its samples in the SimulationError): the state before the chunk
                message = outrun_message(policy.skin, sample_every, moved)
                for slot, k in enumerate(active):
                    results[k].state = _member(saved, slot)
                    results[k].error = message
                    results[k].wall_time_s = time.perf_counter() - t0
                break
            s_lists, s_states = _prepare(saved, s_systems, policy.skin, s_lists)
            continue
        finite = np.asarray(_all_finite(new_states.particles.position))
        s_states = new_states
        samples = jax.tree_util.tree_map(np.asarray, samples)
        retire = {}
        for slot, k in enumerate(active):
            if not finite[slot]:
                retire[k] = (f"non-finite positions between steps {done[k] * sample_every} and "
                             f"{(done[k] + n) * sample_every}; the time step may be too large "
                             "for the contact stiffness")
                continue
            piece = {name: v[slot, :n] for name, v in samples.items()}
            pieces[k].append(piece)
            done[k] += n
            message = guard(k, piece) if guard is not None else ""
            if message:
                retire[k] = message
            elif done[k] == total[k]:
                retire[k] = ""
        # decided now, done after retiring (the retired members' displacement counts)
        rebuild = policy.accept(moved)
        if progress is not None:
            progress(done * sample_every, n_steps)
        if retire:
            for slot, k in enumerate(active):
                if k in retire:
                    good = saved if not finite[slot] else s_states
                    results[k].state = _member(good, slot)
                    results[k].error = retire[k]
                    results[k].wall_time_s = time.perf_counter() - t0
            keep = [slot for slot, k in enumerate(active) if k not in retire]
            active = [active[slot] for slot in keep]
            if not active:
                break
            index = [keep[i] if i < len(keep) else keep[0]
                     for i in range(len(slots_of(active)))]
            s_states, s_systems, s_params, s_lists = (
                _place(_take(t, index), devices)
                for t in (s_states, s_systems, s_params, s_lists))
        if rebuild:
            s_lists, s_states = _prepare(s_states, s_systems, policy.skin, s_lists)
    for k in range(size):
        got = pieces[k]
        results[k].samples = ({name: np.concatenate([p[name] for p in got]) for name in got[0]}
                              if got else {})
        results[k].steps = int(done[k] * sample_every)
    return results
