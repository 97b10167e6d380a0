"""Gradients of windowed time averages (the mean drag first) with respect to physical
parameters and to the initial state, by `jax.grad` through the time loop.

    value, grads, final_state = drag_gradient(state, system, lists, params, dt, n_chunks,
                                              chunk_samples, sample_every, skin,
                                              wrt=("mu", "kn"))

The differentiable loop is a nested scan: an outer `lax.scan` over chunks, each chunk
`jax.checkpoint`ed, so that the backward pass stores one state per chunk and recomputes the
steps of one chunk at a time (memory ~ n_chunks x state + chunk_steps x state, instead of
every step's state). Each chunk starts by rebuilding the contact lists at the current
positions (fixed capacities, springs carried by pair), which makes the lists' per-pair
constants (masses, radii) functions of the parameters too. The rebuild's integer outputs
(which pairs are candidates) are piecewise constant in the parameters: their derivative is
zero almost everywhere, which is the right derivative of a trajectory on which no candidate
set changes discontinuously (the skin guarantees that every contact is in the lists). After
the forward pass the largest displacement from each chunk's lists (it must stay below
`skin / 2`) and the lists' overflow bits are checked; a gradient computed on lists that may
have missed a contact is refused, not returned.

The non-smooth parts of the model and how they are handled:

- *Contact opening* (overlap -> 0): the Hertz factor `sqrt(overlap)` is evaluated on a safe
  argument where pairs do not touch (`contact.hertz_history`), so the backward pass never
  multiplies 0 by an infinite derivative; the force is continuous at opening
  (`~ overlap^1.5`), its derivative too.
- *The Coulomb cap* `|F_t| <= mu |F_n|`: a `where` between the elastic and the sliding force,
  differentiable on either side; the norm `|F_t|` has a finite (zero) gradient at 0.
- *Neighbor rebuilds*: see above (inside the loop, integer parts carry no gradient).
- *The averaging window's start* (`run.transient`): a fixed mask of samples; it does not move
  with V.

Parameters (`wrt`): the contact law's `mu`, `kn`, `kt`, `gamma_n`, `gamma_t`; the intruder's
velocity `V` and diameter `D` (its mass follows `rho_A pi D^2 / 4`); the areal density
`rho_A` (every mass and moment of inertia scales with it). Changing V at a window that does
not start at t = 0 keeps the intruder's current position (its origin moves instead).

For a reader: `docs/gradients.md` (what is differentiated, over what window it means anything).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..core import neighbors as nl
from ..core.bodies import AREAL_DENSITY
from ..core.contact import ContactParams
from ..core.integrate import evaluate_forces, step
from ..core.intruder import drag as drag_of
from ..core.neighbors import max_displacement_sq
from ..core.state import State, System, replace
from ..process.precision import check_float64

__all__ = ["PARAMETERS", "ListsDidNotHold", "apply_parameters", "check_lists", "drag_gradient",
           "parameter_values", "window_mean_drag", "window_series"]

#: the continuous parameters a gradient can be taken with respect to
PARAMETERS = ("mu", "kn", "kt", "gamma_n", "gamma_t", "V", "D", "rho_A")
_CONTACT = ("mu", "kn", "kt", "gamma_n", "gamma_t")


def parameter_values(state: State, system: System, params: ContactParams,
                     areal_density: float) -> dict:
    """The current value of every parameter in `PARAMETERS`."""
    out = {name: float(getattr(params, name)) for name in _CONTACT}
    out["V"] = float(state.intruder.velocity[0])
    out["D"] = 2.0 * float(system.intruder_radius)
    out["rho_A"] = float(areal_density)
    return out


def apply_parameters(theta: dict, state: State, system: System, params: ContactParams,
                     base: dict, dt):
    """State, system and contact parameters with the values of `theta` (a dict of some of
    `PARAMETERS`, traced or not); `base` holds the values they replace (`parameter_values`).

    **Returns:** `(state, system, params)`.
    """
    params = replace(params, **{k: theta[k] for k in _CONTACT if k in theta})
    if "rho_A" in theta:
        scale = theta["rho_A"] / base["rho_A"]
        system = replace(system, mass=system.mass * scale,
                         contact_mass=system.contact_mass * scale,
                         disk_inertia=system.disk_inertia * scale,
                         body_mass=system.body_mass * scale,
                         body_inertia=system.body_inertia * scale,
                         intruder_mass=system.intruder_mass * scale)
    if "D" in theta:
        ratio = theta["D"] / base["D"]
        system = replace(system, intruder_radius=system.intruder_radius * ratio,
                         intruder_mass=system.intruder_mass * ratio * ratio)
    if "V" in theta:
        intruder = state.intruder
        velocity = intruder.velocity.at[0].set(theta["V"])
        # keep the current position: x = origin + V t at t = step dt
        origin = intruder.position - velocity * (state.step * dt)
        state = replace(state, intruder=replace(intruder, velocity=velocity, origin=origin))
    return state, system, params


def _rebuilt(lists, state, system, skin):
    """Lists rebuilt at the state's positions (same capacities), springs moved to them."""
    new = nl.rebuild(lists, state, system, skin)
    return new, replace(state, springs=nl.carry_springs(lists, new, state.springs))


def _chunk(carry, mask, system, params, dt, rows=None, *, skin, sample_every, n_samples,
           forces=False):
    """One chunk: rebuild the lists here, then `n_samples * sample_every` steps; returns
    the drag summed over the masked samples and the chunk's largest displacement (and with
    `forces`, the intruder's force at every sample, `[n_samples, 2]`; with `rows` too, the
    positions of those rows at every sample, `[n_samples, R, 2]`: `_positions`)."""
    state, lists = carry
    lists, state = _rebuilt(lists, state, system, skin)

    def one_step(s, _):
        s = step(s, system, lists, params, dt)
        d2 = max_displacement_sq(s.particles.position, s.intruder.position, lists, system)
        return s, d2

    def one_sample(s, weight):
        s, d2 = jax.lax.scan(one_step, s, None, length=sample_every)
        out = (weight * drag_of(s.intruder), jnp.max(d2))
        out = out + (s.intruder.force,) if forces else out
        return s, (out + (_positions(s, rows),) if rows is not None else out)

    state, outs = jax.lax.scan(one_sample, state, mask)
    summary = (jnp.sum(outs[0]), jnp.max(outs[1]), lists.overflow)
    return (state, lists), (summary + tuple(outs[2:]) if forces else summary)


def _positions(state: State, rows):
    """The positions `[R, 2]` of `rows`: particle rows `0..N-1`, and `N` for the intruder."""
    return jnp.concatenate([state.particles.position, state.intruder.position[None]])[rows]


def _traced(base: dict) -> dict:
    """`base` as float64 arrays: an argument the programs trace, so that a new value (the
    gradient at another mu, say) reuses the compiled program instead of tracing it anew. Put
    from the host: `jnp.asarray` of a float is a program of its own (jax 0.10)."""
    return {name: jax.device_put(np.asarray(value, np.float64)) for name, value in base.items()}


@functools.partial(jax.jit, static_argnames=("n_chunks", "chunk_samples", "sample_every",
                                             "skin", "setup", "remat"))
def _window(theta, state, system, lists, params, dt, mask, base, n_chunks, chunk_samples,
            sample_every, skin, setup, remat=True):
    state, system, params = apply_parameters(theta, state, system, params, base, dt)
    if setup:
        # the lists' pair masses must be those of theta already for the setup forces
        lists, state = _rebuilt(lists, state, system, skin)
        state = evaluate_forces(state, system, lists, params, dt, False)
    # recompute each chunk's steps in the backward pass instead of storing them, except the
    # last chunk's: the backward pass starts there, so its stored steps are what recomputing
    # it would hold at that moment anyway (the same peak memory, one chunk's forward less)
    chunk = functools.partial(_chunk, skin=skin, sample_every=sample_every,
                              n_samples=chunk_samples)
    masks = mask.reshape(n_chunks, chunk_samples)
    stored = 1 if remat else n_chunks
    recomputed = jax.checkpoint(chunk) if remat else chunk
    carry, outs = (state, lists), []
    for part, body in ((masks[:-stored], recomputed), (masks[-stored:], chunk)):
        if part.shape[0]:
            carry, out = jax.lax.scan(lambda c, m, f=body: f(c, m, system, params, dt), carry,
                                      part)
            outs.append(out)
    sums, moved, overflow = (jnp.concatenate(parts) for parts in zip(*outs, strict=True))
    mean = jnp.sum(sums) / jnp.maximum(jnp.sum(mask), 1.0)
    return mean, (jnp.max(moved), jnp.any(overflow), carry[0])


def window_mean_drag(theta: dict, state: State, system: System, lists, params: ContactParams,
                     base: dict, dt: float, n_chunks: int, chunk_samples: int,
                     sample_every: int, skin: float, mask=None, setup: bool = False,
                     remat: bool = True):
    """The mean drag over the samples of a window (a differentiable function of `theta`).

    **Arguments:**
    - `theta`: `{name: value}` for some of `PARAMETERS`; `base` their unperturbed values.
    - `state`, `lists`: where the window starts, lists valid there (`simulation.prepare`).
    - `n_chunks x chunk_samples x sample_every` steps; a sample after every `sample_every`.
    - `mask`: `[n_chunks * chunk_samples]` weights of the samples in the mean (default all 1:
      e.g. 0 for the transient).
    - `setup`: evaluate the initial forces first (a window that starts at step 0).
    - `remat`: checkpoint each chunk (False stores every step for the backward pass: only
      for measuring what checkpointing saves).

    **Returns:** `(mean_drag, (largest_displacement_sq, overflow, final_state))`.
    """
    check_float64(state.particles.position, "window_mean_drag")
    n = n_chunks * chunk_samples
    mask = jnp.ones(n) if mask is None else jnp.asarray(mask, jnp.float64)
    return _window(theta, state, system, lists, params, dt, mask, _traced(base), n_chunks,
                   chunk_samples, sample_every, float(skin), bool(setup), bool(remat))


@functools.partial(jax.jit, static_argnames=("n_chunks", "chunk_samples", "sample_every",
                                             "skin", "setup"))
def _value_and_grad(theta, state, system, lists, params, dt, mask, base, n_chunks,
                    chunk_samples, sample_every, skin, setup):
    """`_window` and its gradient in theta as one compiled program: jit of a fresh
    `jax.value_and_grad` would re-derive and recompile the backward pass at every call."""
    def window(th):
        return _window(th, state, system, lists, params, dt, mask, base, n_chunks,
                       chunk_samples, sample_every, skin, setup)

    return jax.value_and_grad(window, has_aux=True)(theta)


def drag_gradient(state: State, system: System, lists, params: ContactParams, dt: float,
                  n_chunks: int, chunk_samples: int, sample_every: int, skin: float,
                  wrt=("mu",), areal_density: float = AREAL_DENSITY, mask=None,
                  setup: bool = False):
    """Mean drag over a window and its gradient with respect to the parameters `wrt`.

    **Returns:** `(value, {name: d value / d name}, final_state)`. **Raises:** `ValueError`
    when the window's lists were not valid throughout (a particle moved more than `skin/2`
    from a chunk's lists, or a rebuild overflowed): shorten `chunk_samples` or widen `skin`.
    """
    check_float64(state.particles.position, "drag_gradient")
    unknown = [name for name in wrt if name not in PARAMETERS]
    if unknown:
        raise ValueError(f"cannot differentiate with respect to {unknown}; the parameters are "
                         f"{', '.join(PARAMETERS)}")
    base = parameter_values(state, system, params, areal_density)
    theta = {name: jnp.asarray(base[name], jnp.float64) for name in wrt}
    n = n_chunks * chunk_samples
    mask = jnp.ones(n) if mask is None else jnp.asarray(mask, jnp.float64)
    (value, (moved_sq, overflow, final)), grads = _value_and_grad(
        theta, state, system, lists, params, dt, mask, _traced(base), n_chunks, chunk_samples,
        sample_every, float(skin), bool(setup))
    _check_lists(float(moved_sq), bool(overflow), skin)
    return float(value), {k: float(v) for k, v in grads.items()}, final


@functools.partial(jax.jit, static_argnames=("n_windows", "n_chunks", "chunk_samples",
                                             "sample_every", "skin"))
def _series(theta, state, system, lists, params, dt, base, n_windows, n_chunks, chunk_samples,
            sample_every, skin, rows=None):
    state, system, params = apply_parameters(theta, state, system, params, base, dt)
    lists, state = _rebuilt(lists, state, system, skin)
    state = evaluate_forces(state, system, lists, params, dt, False)
    chunk = jax.checkpoint(functools.partial(_chunk, skin=skin, sample_every=sample_every,
                                             n_samples=chunk_samples, forces=True))
    ones = jnp.ones((n_chunks, chunk_samples), state.particles.position.dtype)

    def window(carry, _):
        carry, (_, moved, overflow, *recorded) = jax.lax.scan(
            lambda c, m: chunk(c, m, system, params, dt, rows), carry, ones)
        # the next window starts from this state with its dependence on theta cut: the
        # gradient of each window's misfit holds its start fixed (truncated backpropagation)
        per_sample = tuple(r.reshape(-1, *r.shape[2:]) for r in recorded)
        return jax.lax.stop_gradient(carry), (per_sample, jnp.max(moved), jnp.any(overflow))

    (state, _), (recorded, moved, overflow) = jax.lax.scan(window, (state, lists), None,
                                                           length=n_windows)
    recorded = tuple(r.reshape(-1, *r.shape[2:]) for r in recorded)
    # without rows, the forces alone (what the series was before positions could be recorded)
    return recorded if rows is not None else recorded[0], \
        (jnp.max(moved), jnp.any(overflow), state)


def window_series(theta: dict, state: State, system: System, lists, params: ContactParams,
                  base: dict, dt: float, n_windows: int, n_chunks: int, chunk_samples: int,
                  sample_every: int, skin: float, rows=None):
    """The intruder's force at every sample of consecutive windows from step 0, a
    differentiable function of `theta` whose gradient holds each window's start state fixed.

    The run is `n_windows` windows of `n_chunks x chunk_samples x sample_every` steps; the
    forces are evaluated at step 0 first (the run starts at the packing). Through window 0
    the derivative is exact; a later window starts from the state the earlier ones reached
    at `theta`, but `jax.grad` does not follow that start back (`lax.stop_gradient`): over
    many windows the exact derivative of a chaotic trajectory grows exponentially and says
    nothing about a misfit that a change of the parameters can reduce.

    **Arguments:** as `window_mean_drag`; `base` from `parameter_values`. `rows`: `[R]`
    (int) rows whose positions are recorded at every sample as well, the particle rows
    `0..N-1` (`systems.Layout.atom_ids` gives their LAMMPS ids) and `N` for the intruder
    (default none: the forces alone, the same program as before `rows` existed).

    **Returns:** `(forces [S, 2], (largest_displacement_sq, overflow, final_state))` with
    `S = n_windows * n_chunks * chunk_samples`: sample k is the force after
    `(k + 1) * sample_every` steps. With `rows`: `((forces [S, 2], positions [S, R, 2]),
    (...))`, the positions unwrapped (x is not folded back into the periodic box).
    """
    check_float64(state.particles.position, "window_series")
    rows = None if rows is None else jnp.asarray(rows, jnp.int32)
    return _series(theta, state, system, lists, params, dt, _traced(base), int(n_windows),
                   int(n_chunks), int(chunk_samples), int(sample_every), float(skin), rows)


class ListsDidNotHold(ValueError):
    """A differentiated window's lists may have missed a contact: `overflow` (a rebuild
    overflowed their capacities: allocate them with more room) or not (a particle moved more
    than skin/2 within a chunk: use shorter chunks or a wider skin)."""

    def __init__(self, message: str, overflow: bool):
        super().__init__(message)
        self.overflow = overflow


def check_lists(moved_sq: float, overflow: bool, skin: float) -> None:
    """Refuse a result computed on lists that may have missed a contact (`ListsDidNotHold`)."""
    _check_lists(moved_sq, overflow, skin)


def _check_lists(moved_sq: float, overflow: bool, skin: float) -> None:
    if overflow:
        raise ListsDidNotHold("a rebuild inside the gradient window overflowed the lists' "
                              "capacities (or needed a larger cutoff than they were "
                              "allocated with): allocate the lists with more room, at this "
                              "skin", overflow=True)
    if moved_sq > (0.5 * skin) ** 2:
        raise ListsDidNotHold(f"a particle moved {np.sqrt(moved_sq):.3g} m from a chunk's "
                              f"lists (more than skin/2 = {0.5 * skin:g} m), so contacts may "
                              "have been missed: use shorter chunks or a wider skin",
                              overflow=False)
