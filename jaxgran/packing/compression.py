"""Dense packings (docs/packing.md): a loose packing in a taller channel is compressed to the target
wall gap with the engine, then relaxed until its kinetic energy is below a threshold.

The protocol, and why:

- **Affine compression.** Moving only the walls (the paper: "slowly moving the walls towards
  each other") compacts the grains next to the walls first; at the speeds a run can afford
  (LAMMPS at 1 m/s) the compaction fronts leave a depleted band along the middle, exactly
  where the intruder moves (docs/packing.md). Here the walls move *and* every grain's distance to
  the
  channel's mid-plane shrinks by the same factor at the same time: before every step the y
  coordinates of disks and dumbbell centres (orientations kept) and the walls' inner surfaces
  are multiplied by `exp(-strain_rate dt)`, a uniform strain of the whole packing in y (x is
  periodic and unchanged), while the engine integrates the contacts. The wall speed is
  `strain_rate * (h - w/2)` (0.475 m/s at the default 5/s for walls at +-0.1 m, 14 m/s for the
  paper's +-3 m, where the grains near the walls move no faster relative to their
  neighbours than anywhere else). The intruder stays at the origin (the mid-plane).
  The compression pauses, chunk by chunk, while the largest overlap exceeds
  `overlap_limit` of a radius or the kinetic energy `stage_ke_per_grain` per grain (a safety
  near jamming; with the defaults it rarely acts).
- **Friction** during compression and relaxation is its own knob (`mu`, default 0, as in the
  LAMMPS packings of docs/packing.md): frictionless grains slide past each other and reach a dense,
  isotropic state; with friction the compressed packing holds more stress at the same
  phi and dissipates more (see the closing note of the packings issue for the measured effect).
- **Viscous damping** (`viscous`, a rate in 1/s on every grain, LAMMPS `fix viscous` per unit
  mass) drains the energy the compression puts in, also from grains that are not touching
  anything (below jamming a packing is not a contact network, and a free grain keeps its
  velocity forever without it).
- **Relaxation** runs after the last stage until the grains' kinetic energy (translation and
  rotation) is below `ke_per_grain * n_grains`. The paper's threshold is 1e-9 J for 188 000
  grains, 5.3e-15 J per grain: kinetic energy is extensive, so the same per-grain agitation
  (an rms speed of about 3e-6 m/s) is the same threshold per grain at any size.

  This is `relax = "viscous"`, the default. `relax = "fire"` (issue 19, `fire.py`) relaxes
  with the FIRE minimizer instead, viscous damping off, until the same kinetic-energy
  threshold holds and the net forces are balanced (`Protocol`; docs/packing.md).

A run that cannot reach the threshold within `max_steps` raises `PackingError`, with
the kinetic energy reached.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import shutil
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import fire as _fire
from ..core import bodies as rigid
from ..core.contact import ContactParams
from ..io.lammps_data import AtomData
from ..core.neighbors import ContactLists
from ..core.observables import largest_overlap
from ..core.integrate import step
from ..core.neighbors import max_displacement_sq
from ..engine.chunks import ChunkPolicy, Next
from ..engine.simulation import default_skin, evaluate, prepare, simulate
from ..core.state import State, System, kinetic_energy, replace
from ..io.run_folder import RunError, checkpoint_info, load_checkpoint, save_checkpoint
from ..io.systems import WALL_DIAMETER, from_atoms, to_atoms

#: the paper's relaxation threshold, 1e-9 J for 188 000 grains, per grain
PAPER_KE_PER_GRAIN = 1e-9 / 188_000
#: FIRE's largest time step, a multiple of `packing.dt` (`fire.py`; 1 keeps the step fixed)
FIRE_DT_MAX = 10.0
#: FIRE stops when the largest net force on a grain is at most this fraction of the mean
#: contact force (`fire.force_balance`)
FIRE_FORCE_TOL = 1e-2


class PackingError(RuntimeError):
    """A packing that could not be made as asked; `atoms` holds where it got to, if anywhere."""

    def __init__(self, message, atoms=None, report=None):
        super().__init__(message)
        self.atoms = atoms
        self.report = report


#: the relaxations `Protocol.relax` may name (config key `packing.relax`)
RELAXATIONS = ("viscous", "fire")


@dataclasses.dataclass(frozen=True)
class Protocol:
    """Knobs of the compression and relaxation (config table `[packing]`).

    `relax` chooses the relaxation after the compression: `"viscous"` (the default, and how
    every stored packing was made) runs the engine with the background damping `viscous`
    until the kinetic energy is below `ke_per_grain` per grain; `"fire"` runs the FIRE
    minimizer on the same engine step (`fire.py`: viscous damping off, velocities mixed
    towards the forces, frozen on an uphill step) until the kinetic energy is below the same
    threshold and the largest net force on a grain is at most `fire_force_tol` of the mean
    contact force, with a time step from `dt` up to `fire_dt_max x dt` (1: fixed at `dt`).
    The `fire_*` knobs are not config keys; like `relax_chunk` they stay at their defaults
    for packings made from a config.
    """

    strain_rate: float = 5.0  # 1/s: the fastest the gap may shrink (exp(-strain_rate t))
    mu: float = 0.0  # friction during compression and relaxation
    viscous: float = 1000.0  # 1/s background damping rate on every grain
    ke_per_grain: float = PAPER_KE_PER_GRAIN  # J, final relaxation threshold per grain
    overlap_limit: float = 0.02  # largest overlap / smaller radius that lets compression go on
    stage_ke_per_grain: float = 1e-5  # J: the agitation that lets compression go on
    stage_steps: int = 100  # engine steps between two scalings
    relax_chunk: int = 2000  # steps between two kinetic-energy checks while relaxing
    max_steps: int = 2_000_000  # compression and relaxation together
    dt: float = 2e-6
    relax: str = "viscous"  # or "fire" (see above)
    fire_dt_max: float = FIRE_DT_MAX  # FIRE's largest step, a multiple of `dt`
    fire_force_tol: float = FIRE_FORCE_TOL  # FIRE stops at max |F| <= this x mean contact force

    def __post_init__(self):
        if self.relax not in RELAXATIONS:
            raise ValueError(f'packing.relax must be "viscous" or "fire", got {self.relax!r}')


def _largest_overlap(state: State, system: System, lists: ContactLists, params) -> dict:
    """`observe` hook: the largest overlap over the smaller radius, and the kinetic energy."""
    del params
    return dict(max_overlap=largest_overlap(state, system, lists),
                kinetic_energy=kinetic_energy(state, system))


def _scale_y(state: State, system: System, factor):
    """Shrink the channel by `factor` about its mid-plane: the y coordinate of every disk and
    dumbbell centre times `factor`, each wall's inner surface (at `+-(h - w/2)`) likewise."""
    p, b = state.particles, state.bodies
    n, nm = system.n_disks, system.n_mobile
    scale = jnp.array([1.0, 1.0]).at[1].set(factor)
    disks = p.position[:n] * scale
    centres = b.position * scale
    lobes, _, _ = rigid.lobe_kinematics(centres, b.orientation, b.velocity, b.spin,
                                        system.lobe_offset)
    walls = p.position[nm:]
    y = walls[:, 1]
    walls = walls.at[:, 1].set(y * factor + jnp.sign(y) * (0.5 * WALL_DIAMETER) * (1 - factor))
    position = jnp.concatenate([disks, lobes.reshape(-1, 2), walls])
    return replace(state, particles=replace(p, position=position),
                   bodies=replace(b, position=centres))


def _place_walls(state: State, system: System, h):
    p = state.particles
    walls = p.position[system.n_mobile:]
    walls = walls.at[:, 1].set(jnp.sign(walls[:, 1]) * h)
    position = jnp.concatenate([p.position[: system.n_mobile], walls])
    return replace(state, particles=replace(p, position=position))


@jax.jit
def _compress_chunk(state: State, system: System, lists: ContactLists, params, dt, factor,
                    n_steps):
    """`n_steps` steps (traced) of the engine, the channel shrunk by `factor` before each.

    The lists' reference positions are shrunk with the particles, so the displacement test
    measures motion relative to the compression; the compression itself changes the distance
    of a listed pair by at most `(1 - factor^n) * cutoff`, far below the skin over a chunk.

    **Returns:** `(state, moved_sq)` as `integrate.run_chunk`.
    """
    scale = jnp.array([1.0, 1.0]).at[1].set(factor)

    def one_step(k, carry):
        state, reference, moved_sq = carry
        state = _scale_y(state, system, factor)
        reference = reference * scale
        shrunk = replace(lists, reference=reference)
        state = step(state, system, shrunk, params, dt)
        d2 = max_displacement_sq(state.particles.position, state.intruder.position, shrunk,
                                 system)
        return state, reference, jnp.maximum(moved_sq, d2)

    moved0 = jnp.zeros((), state.particles.position.dtype)
    state, _, moved_sq = jax.lax.fori_loop(0, n_steps, one_step,
                                           (state, lists.reference, moved0))
    return state, moved_sq


@jax.jit
def _status(state: State, system: System, lists: ContactLists):
    out = _largest_overlap(state, system, lists, None)
    return out["max_overlap"], out["kinetic_energy"]


def packing_atoms(state: State, system: System, layout, template: AtomData, h: float):
    """The atoms of a state, in the template's id order, wrapped into the box of walls at
    `+-h` (image flags zero; `write_data` puts each dumbbell's lobes in one image)."""
    lx = system.lx
    rows = to_atoms(state, system, layout, template.box)
    order = np.argsort(template.ids)
    if not np.array_equal(template.ids[order], rows["ids"]):
        raise ValueError("the state does not hold the template's atoms")
    position = np.empty_like(rows["position"])
    velocity = np.empty_like(rows["velocity"])
    omega = np.empty_like(rows["omega"])
    position[order], velocity[order], omega[order] = (rows["position"], rows["velocity"],
                                                      rows["omega"])
    position[:, 0] = np.mod(position[:, 0] + 0.5 * lx, lx) - 0.5 * lx
    box = (-0.5 * lx, 0.5 * lx, -h - WALL_DIAMETER, h + WALL_DIAMETER)
    return template.replace(position=position, velocity=velocity, omega=omega, box=box,
                            image=None)


#: steps between two checkpoints of a compression given a checkpoint folder
CHECKPOINT_EVERY = 20_000


def protocol_knobs(protocol: Protocol) -> dict:
    """The protocol's fields, without `relax` and the `fire_*` knobs when `relax` is the
    default: a viscous protocol is what it was before the option existed, so the fingerprints
    of checkpoints written then still match.

    **Returns:** a dict of field name to value.
    """
    knobs = dataclasses.asdict(protocol)
    if protocol.relax == Protocol.relax:
        for name in ("relax", "fire_dt_max", "fire_force_tol"):
            del knobs[name]
    return knobs


def _fingerprint(atoms: AtomData, h: float, protocol: Protocol, params: ContactParams,
                 areal_density: float, inertia: str) -> str:
    """What a compression's result depends on: its loose packing and its knobs. A checkpoint
    of another fingerprint is not resumed."""
    digest = hashlib.sha256()
    for array in (atoms.ids, atoms.types, atoms.molecule, atoms.position, atoms.diameter,
                  atoms.velocity, atoms.omega):
        digest.update(np.ascontiguousarray(array).tobytes())
    knobs = dict(h=h, box=list(atoms.box), protocol=protocol_knobs(protocol),
                 params={k: float(v) for k, v in dataclasses.asdict(params).items()},
                 areal_density=areal_density, inertia=inertia)
    digest.update(json.dumps(knobs, sort_keys=True).encode())
    return digest.hexdigest()


def _resume(folder: Path | None, fingerprint: str, template: State, system: System,
            row_order: str):
    """`(state, lists, bookkeeping)` of a compression checkpoint in `folder`, or None when
    there is none of this compression (or it cannot be read: the compression starts over)."""
    if folder is None or not (folder / "checkpoint.npz").exists():
        return None
    try:
        state, lists, info = load_checkpoint(folder, template, system, row_order)
    except (RunError, OSError, ValueError, KeyError):
        return None
    return (state, lists, info) if info.get("fingerprint") == fingerprint else None


def compress(atoms: AtomData, h: float, protocol: Protocol | None = None,
             contact: ContactParams | None = None, areal_density: float = rigid.AREAL_DENSITY,
             inertia: str = rigid.INERTIA, progress=None, on_chunk=None,
             checkpoint: str | Path | None = None, checkpoint_every: int = CHECKPOINT_EVERY):
    """Compress a packing with walls at `+-h0` (from its box) to walls at `+-h`, then relax.

    The channel shrinks continuously at `strain_rate` in chunks of `stage_steps` steps
    (lists rebuilt after each, springs carried), pausing a chunk whenever the packing is too
    overlapped or agitated (see the module docstring); then the grains relax, with the walls
    at `+-h` exactly, until the kinetic energy is below the threshold.

    **Arguments:**
    - `atoms`: a loose packing (e.g. from `random_insertion` in a taller channel).
    - `h`: the target wall position (m), below the current one.
    - `protocol`: the knobs (see `Protocol` and the module docstring).
    - `contact`: the contact law (its `mu` and `viscous` are replaced by the protocol's).
    - `progress`: optional `progress(text)`.
    - `on_chunk`: optional `on_chunk(state, system, lists, params, info)`, called after every
      compression chunk (paused ones included) with the state after its last step, lists
      valid for it (springs in their slots) and the contact law of the compression, so a
      caller can record the packing along the way (e.g. contacts and stress against phi);
      `info` is a dict: `steps`, `phi` (eq. (3) at the current gap), `h` (current wall
      position), `compressed` (False for a paused chunk), `max_overlap` and `kinetic_energy`
      (as measured before the chunk). Its return value is ignored; it changes nothing.
    - `checkpoint`: a folder for `checkpoint.npz` (state, lists and the loop's bookkeeping,
      written atomically about every `checkpoint_every` steps and after every relaxation
      chunk). A compression killed part way continues from its last checkpoint when called
      again with the same arguments, to the same packing bit for bit as an uninterrupted
      one; a checkpoint of other inputs (`_fingerprint`) is ignored. The folder is removed
      when the packing is done. `on_chunk` is not called again for the chunks before the
      checkpoint.

    **Returns:** `(atoms, report)`: the relaxed packing in a box of walls at `+-h`, and a dict
    (`steps`, `compression_steps`, `relax_steps`, `kinetic_energy`, `threshold`,
    `max_overlap`, `wall_speed`, `rebuilds`, `wall_time_s`).
    """
    t0 = time.perf_counter()
    protocol = Protocol() if protocol is None else protocol
    contact = ContactParams() if contact is None else contact
    w = WALL_DIAMETER
    h0 = float(atoms.box[3]) - w
    if not h < h0:
        raise ValueError(f"system.h ({h} m) must be below the loose packing's walls ({h0} m)")
    params = dataclasses.replace(contact, mu=protocol.mu, viscous=protocol.viscous)
    folder = None if checkpoint is None else Path(checkpoint)
    fingerprint = _fingerprint(atoms, h, protocol, params, areal_density, inertia)
    # rows in a checkpoint's order if it is one of this compression (versions before the
    # spatial order wrote theirs in file order), else along the Z curve (systems.ROW_ORDERS)
    saved = None if folder is None else checkpoint_info(folder)
    row_order = (saved["row_order"] if saved and saved.get("fingerprint") == fingerprint
                 else "spatial")
    system, state, layout = from_atoms(atoms, areal_density, inertia, intruder_velocity=0.0,
                                       row_order=row_order)
    dt, n_grains = protocol.dt, system.n_grains
    half_gap, target = h0 - 0.5 * w, h - 0.5 * w
    lists, rebuilds, steps, stage = None, 0, 0, 0
    overlap, energy = 0.0, 0.0

    # relaxation chunks hold a whole number of samples
    relax_chunk = max(1, round(protocol.relax_chunk / protocol.stage_steps)) * protocol.stage_steps

    def advance(state, lists, n_steps, setup):
        state, lists, samples, info = simulate(
            state, system, params, dt, n_steps, sample_every=protocol.stage_steps,
            lists=lists, setup=setup, observe=_largest_overlap)
        return (state, lists, info.rebuilds, float(samples["max_overlap"][-1]),
                float(samples["kinetic_energy"][-1]))

    fire_mode = protocol.relax == "fire"
    fire_params = dataclasses.replace(params, viscous=0.0)  # FIRE's own damping replaces it
    adaptive = protocol.fire_dt_max > 1.0

    def advance_fire(state, lists, fire, n_steps, setup):
        if setup:  # the compression's forces hold the viscous term: evaluate without it
            state = evaluate(state, system, lists, fire_params, dt, False)
        try:
            state, lists, fire, n_builds = _fire.advance(
                state, system, lists, fire_params, fire, n_steps, protocol.stage_steps, skin,
                protocol.fire_dt_max * dt, adaptive)
        except _fire.OutranSkin as err:
            give_up(str(err))
        if not np.isfinite(np.asarray(state.particles.position)).all():  # (on the host)
            give_up("FIRE relaxation gave non-finite positions")
        overlap, energy = (float(v) for v in _status(state, system, lists))
        balance = tuple(float(v) for v in _fire.force_balance(state, system, lists,
                                                              fire_params.kn))
        return state, lists, fire, n_builds, overlap, energy, balance

    def give_up(what):
        raise PackingError(
            f"{what} within packing.max_steps = {protocol.max_steps} (walls at "
            f"+-{half_gap + 0.5 * w:.4g} m, target +-{h} m; largest overlap {overlap:.3g} of "
            f"a radius, kinetic energy {energy:.3g} J): the target phi may be beyond jamming "
            "for this mixture, or the protocol too fast",
            atoms=packing_atoms(state, system, layout, atoms, half_gap + 0.5 * w))

    skin = default_skin(system)
    lists, state, _ = prepare(state, system, skin)
    stuck = 0
    grain_area = float(np.sum(np.pi * np.asarray(system.radius)[: system.n_mobile] ** 2))
    intruder_area = float(np.pi * system.intruder_radius**2)
    state = evaluate(state, system, lists, params, dt, False)  # forces before the first step
    # the chunk loop's policy with two differences, as this protocol has always run: the
    # skin never widens (a chunk that outruns it halves, down to one step, then gives up),
    # and the lists are rebuilt after every chunk (the scaling moves every grain)
    policy = ChunkPolicy(protocol.stage_steps, skin, max_skin=skin, rebuild_every_chunk=True)
    per_step = math.exp(-protocol.strain_rate * dt)

    phase, first, compression_steps, earlier_s = "compress", True, None, 0.0
    resumed = _resume(folder, fingerprint, state, system, layout.row_order)
    if resumed is not None:
        state, lists, book = resumed
        half_gap, steps, stage = book["half_gap"], book["steps"], book["stage"]
        rebuilds, stuck, phase, first = (book["rebuilds"], book["stuck"], book["phase"],
                                         book["first"])
        compression_steps, earlier_s = book["compression_steps"], book["wall_time_s"]
        overlap, energy = book["overlap"], book["energy"]
        policy = ChunkPolicy(**book["policy"])
        if progress is not None:
            progress(f"packing resumed from {folder / 'checkpoint.npz'} at step {steps} "
                     f"({phase})")
    saved_at = steps

    def save(phase_now: str) -> None:
        nonlocal saved_at
        saved_at = steps
        folder.mkdir(parents=True, exist_ok=True)
        save_checkpoint(folder, state, lists, dict(
            fingerprint=fingerprint, steps_done=int(state.step), skin=skin,
            n_grains=n_grains, row_order=layout.row_order, half_gap=half_gap, steps=steps,
            stage=stage, rebuilds=rebuilds, stuck=stuck, phase=phase_now, first=first,
            compression_steps=compression_steps, overlap=overlap, energy=energy,
            policy=dataclasses.asdict(policy),
            wall_time_s=earlier_s + time.perf_counter() - t0,
            **({} if not (fire_mode and phase_now == "relax")
               else dict(fire=fire.as_json(), balance=list(balance)))))

    while phase == "compress" and half_gap > target * (1 + 1e-12):
        if steps >= protocol.max_steps:
            give_up("compression did not reach the target gap")
        overlap, energy = (float(v) for v in _status(state, system, lists))
        ready = (overlap <= protocol.overlap_limit
                 and energy <= protocol.stage_ke_per_grain * n_grains)
        # at rest and still overlapped: a jammed (frictional) packing that holds its stress;
        # waiting cannot help
        stuck = stuck + 1 if (not ready and energy <= 1e-6 * protocol.stage_ke_per_grain
                              * n_grains) else 0
        if stuck >= 20:
            phi_now = grain_area / (system.lx * 2 * half_gap - intruder_area)
            raise PackingError(
                f"the packing jammed at phi = {phi_now:.4f} (walls at "
                f"+-{half_gap + 0.5 * w:.4g} m, target +-{h} m): it is at rest with overlaps "
                f"of {overlap:.3g} of a radius, above packing.overlap_limit = "
                f"{protocol.overlap_limit}" + (
                    f", and friction (packing.mu = {protocol.mu}) holds them; compress "
                    "frictionless (packing.mu = 0) or ask for a lower phi" if protocol.mu > 0
                    else ": the target phi is beyond jamming for this mixture"),
                atoms=packing_atoms(state, system, layout, atoms, half_gap + 0.5 * w))
        chunk = policy.chunk_samples  # steps, here
        # pause the compression while the packing is too agitated or overlapped
        factor = max(per_step, (target / half_gap) ** (1.0 / chunk)) if ready else 1.0
        saved_state, saved_lists = state, lists
        new_state, moved_sq = _compress_chunk(state, system, lists, params, dt, factor, chunk)
        if policy.outran(float(moved_sq)):
            # every chunk starts on fresh lists here, so `redo` never says `Next.REDO`; the
            # decision comes before the fresh lists (an error needs none)
            if policy.redo() is Next.GIVE_UP:
                give_up("grains move more than half the skin within one step")
            lists, state, _ = prepare(saved_state, system, skin, saved_lists)
            rebuilds += 1
            continue
        state = new_state
        half_gap *= factor**chunk
        steps += chunk
        stage += 1
        if policy.accept(math.sqrt(float(moved_sq))):  # always (`rebuild_every_chunk`)
            lists, state, _ = prepare(state, system, skin, lists)
            rebuilds += 1
        if on_chunk is not None:
            on_chunk(state, system, lists, params, dict(
                steps=steps, phi=grain_area / (system.lx * 2 * half_gap - intruder_area),
                h=half_gap + 0.5 * w, compressed=factor != 1.0, max_overlap=overlap,
                kinetic_energy=energy))
        if progress is not None and stage % 100 == 0:
            progress(f"compression: {steps} steps, walls at +-{half_gap + 0.5 * w:.4f} m, "
                     f"largest overlap {overlap:.2g}, kinetic energy {energy:.2g} J")
        if folder is not None and steps - saved_at >= checkpoint_every:
            save("compress")
    threshold = protocol.ke_per_grain * n_grains
    if phase == "compress":
        half_gap = target
        state = _place_walls(state, system, h)  # exactly at +-h (the scalings leave round-off)
        compression_steps = steps
        overlap, energy = (float(v) for v in _status(state, system, lists))
        phase = "relax"
    if fire_mode:
        # the FIRE relaxation's own state, carried in the checkpoint (`save`)
        fire = (_fire.Fire(**book["fire"]) if resumed is not None and "fire" in book
                else _fire.Fire(dt=dt))
        balance = (tuple(book["balance"]) if resumed is not None and "balance" in book
                   else (math.inf, 0.0))  # not measured yet: not balanced

    def relaxed() -> bool:
        # `not >=`: the viscous loop's test as it always was (`while energy >= threshold`)
        calm = not energy >= threshold
        # FIRE: a check just after a freeze has no kinetic energy whatever the forces
        return calm and (not fire_mode or balance[0] <= protocol.fire_force_tol * balance[1])

    while not relaxed():
        if steps >= protocol.max_steps:
            give_up(f"relaxation did not bring the kinetic energy below {threshold:.3g} J "
                    f"(packing.ke_per_grain = {protocol.ke_per_grain:g} J x {n_grains} grains)"
                    + ("" if not fire_mode else
                       f" with the largest net force on a grain at most "
                       f"{protocol.fire_force_tol:g} of the mean contact force"))
        if fire_mode:
            state, lists, fire, n_builds, overlap, energy, balance = advance_fire(
                state, lists, fire, relax_chunk, first)
        else:
            state, lists, n_builds, overlap, energy = advance(state, lists, relax_chunk, first)
        first = False
        rebuilds += n_builds
        steps += relax_chunk
        if folder is not None:
            save("relax")
        if progress is not None:
            progress(f"relaxation: {steps - compression_steps} steps, kinetic energy "
                     f"{energy:.3g} J (threshold {threshold:.3g} J)"
                     + ("" if not fire_mode else
                        f", largest force {balance[0]:.3g} N of a mean contact force "
                        f"{balance[1]:.3g} N, FIRE dt {float(fire.dt):.3g} s"))
    out = packing_atoms(state, system, layout, atoms, h)
    report = dict(steps=steps, compression_steps=compression_steps,
                  relax_steps=steps - compression_steps, kinetic_energy=energy,
                  threshold=threshold, max_overlap=overlap,
                  wall_speed=protocol.strain_rate * target, rebuilds=rebuilds,
                  wall_time_s=earlier_s + time.perf_counter() - t0)
    if fire_mode:
        report.update(relax="fire", largest_force=balance[0], mean_contact_force=balance[1],
                      fire_dt=float(fire.dt))
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)
    return out, report
