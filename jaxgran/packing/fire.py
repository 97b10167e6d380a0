"""FIRE relaxation of a compressed packing (`packing.relax = "fire"`, docs/packing.md).

The FIRE minimizer (Bitzek, Koskinen, Gaehler, Moseler, Gumbsch, PRL 97, 170201 (2006)) on the
engine's own dynamics: every step is one velocity-Verlet step of `integrate.step` (free disks,
dumbbells as rigid bodies, the same contact law, walls and intruder fixed), with the background
viscous damping off, followed by FIRE's velocity update:

    P = sum_disks (F . v + tau w) + sum_bodies (F . V + T W)          the power of all forces
    v <- (1 - alpha) v + alpha |u| / |g| F / m,   w <- (1 - alpha) w + alpha |u| / |g| tau / I
    |u|^2 = sum m v^2 + I w^2 = 2 KE,   |g|^2 = sum |F|^2 / m + tau^2 / I
    P > 0 for more than N_min steps:  dt <- min(f_inc dt, dt_max),  alpha <- f_alpha alpha
    P < 0:                            dt <- f_dec dt,  alpha <- alpha_start,  every v, w <- 0
    P = 0:                            every v, w <- 0 (dt and alpha kept)

The mixing acts on all degrees of freedom at once, in the mass-weighted coordinates
`u = sqrt(m) v` (rotations `sqrt(I) w`), whose force is `g = F / sqrt(m)` (`tau / sqrt(I)`):
there `P = g . u` is the same power as above, `|u|` the kinetic energy's norm, and `u` is
mixed with a vector of its own length along `g` (units of translation and rotation never
mix). The forces are the ones the engine integrates with (contact springs and contact damping;
no viscous term), so `P` is the rate of work of the forces on the integrated motion.

`P = 0` exactly is Bitzek et al.'s uphill case too; here it only freezes: it happens where no
grain feels a force (a packing without contacts, at rest at once), and cutting `dt` there at
every step would shrink it to ~1e-24 s within a hundred steps, to be grown back by 1.1 a step
once a contact forms.

The time step. `dt` starts at the engine's `packing.dt`; with `Protocol.fire_dt_max` = 1 it
stays there (FIRE then only mixes and freezes; `f_inc` and `f_dec` do nothing), above 1 it
adapts up to `fire_dt_max x packing.dt`. Either is safe for the contact lists: every chunk is
checked for a particle that moved more than half the skin and redone on fresh lists when one
did (`chunks.ChunkPolicy`, as in the compression), whatever the step; and a relaxed packing's
contacts, overlaps ~1e-5 of a radius, are Hertz springs far softer than the collisions the
engine's `dt` is chosen for (`omega dt ~ 0.02` at `2e-6 s`).

Stopping. Right after a freeze the kinetic energy is zero whatever the forces, so the
kinetic-energy threshold alone could stop a FIRE relaxation anywhere; it stops at a check where
the kinetic energy is below the threshold **and** the packing is in force balance: the largest
net force on a grain, `sqrt(|F|^2 + (tau / l)^2)` with `l` the grain's radius (a disk) or the
lobe arm (a dumbbell), is at most `Protocol.fire_force_tol` of the mean elastic normal force of
the packing's contacts (`force_balance`).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp

from ..core import bodies as rigid
from ..core.integrate import step
from ..core.neighbors import ContactLists, max_displacement_sq, minimum_image
from ..core.state import State, System, replace
from ..engine.chunks import ChunkPolicy, Next
from ..engine.simulation import prepare

#: Bitzek et al.'s standard parameters
N_MIN = 5  # steps with P > 0 before dt may grow and alpha shrink
F_INC = 1.1  # dt growth
F_DEC = 0.5  # dt cut after an uphill step
ALPHA_START = 0.1  # mixing after an uphill step
F_ALPHA = 0.99  # mixing decay
#: the overlap (of the smallest radius) whose Hertz force is the least "typical contact
#: force" of `force_balance` (at 1e-6 x 3.2 mm and the paper's k_n: 1.4e-5 N, where a
#: relaxed jammed packing's mean is ~5e-4 N)
FLOOR_OVERLAP = 1e-6


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Fire:
    """FIRE's state between steps (kept in a compression's checkpoint).

    **Fields:** `dt` (s), `alpha`, `n_positive` (steps since the last `P <= 0`), scalars.
    """

    dt: jax.Array | float
    alpha: jax.Array | float = ALPHA_START
    n_positive: jax.Array | int = 0

    def as_json(self) -> dict:
        """Plain numbers, exact through JSON (a Python float's repr round-trips)."""
        return dict(dt=float(self.dt), alpha=float(self.alpha),
                    n_positive=int(self.n_positive))


def power_and_norms(state: State, system: System):
    """FIRE's power and the norms of the mass-weighted velocity and force.

    **Arguments:** `state` (forces, velocities of free disks `[n_disks, 2]`, spins
    `[n_disks]`, bodies `[B, 2]`, `[B]`), `system`.

    **Returns:** `(P, |u|, |g|)` scalars: `P = sum F.v + tau w`, `|u|^2 = sum m v^2 + I w^2`,
    `|g|^2 = sum |F|^2 / m + tau^2 / I` over free disks and dumbbell bodies.
    """
    n, p, b = system.n_disks, state.particles, state.bodies
    m, i_d = system.mass[:n], system.disk_inertia
    f, v, tau, w = p.force[:n], p.velocity[:n], p.torque[:n], p.spin[:n]
    big_m, i_b = system.body_mass, system.body_inertia
    power = (jnp.sum(f * v) + jnp.sum(tau * w) + jnp.sum(b.force * b.velocity)
             + jnp.sum(b.torque * b.spin))
    u2 = (jnp.sum(m[:, None] * v * v) + jnp.sum(i_d * w * w)
          + jnp.sum(big_m[:, None] * b.velocity**2) + jnp.sum(i_b * b.spin**2))
    g2 = (jnp.sum(f * f / m[:, None]) + jnp.sum(tau * tau / i_d)
          + jnp.sum(b.force**2 / big_m[:, None]) + jnp.sum(b.torque**2 / i_b))
    return power, jnp.sqrt(u2), jnp.sqrt(g2)


def _set_velocities(state: State, system: System, v_disk, w_disk, v_body, w_body) -> State:
    """The state with new velocities of free disks `[n, 2]`, `[n]` and bodies `[B, 2]`,
    `[B]`; the lobes' rows follow their bodies (`v = V + W z x lever`), walls stay at rest."""
    nm = system.n_mobile
    p, b = state.particles, state.bodies
    _, v_lobe, _ = rigid.lobe_kinematics(b.position, b.orientation, v_body, w_body,
                                         system.lobe_offset)
    velocity = jnp.concatenate([v_disk, v_lobe.reshape(-1, 2), p.velocity[nm:]])
    spin = jnp.concatenate([w_disk, jnp.repeat(w_body, 2), p.spin[nm:]])
    return replace(state, particles=replace(p, velocity=velocity, spin=spin),
                   bodies=replace(b, velocity=v_body, spin=w_body))


def fire_update(state: State, system: System, fire: Fire, dt_max, adaptive: bool):
    """FIRE's velocity update after one engine step (module docstring).

    **Arguments:** `state` after `integrate.step` (forces and velocities at the same time),
    `system`, `fire` (its `dt` the step just taken), `dt_max` (s), `adaptive` (static: False
    keeps `dt` as it is, the fixed step).

    **Returns:** `(state, fire)`: mixed (or frozen) velocities, the next step's `dt`, `alpha`
    and counter.
    """
    n, p, b = system.n_disks, state.particles, state.bodies
    power, u_norm, g_norm = power_and_norms(state, system)
    # v <- (1 - alpha) v + alpha |u| F / (m |g|); no force anywhere: nothing to turn towards
    c = fire.alpha * jnp.where(g_norm > 0, u_norm / jnp.where(g_norm > 0, g_norm, 1.0), 0.0)
    keep = jnp.where(power > 0, 1.0 - fire.alpha, 0.0)  # P <= 0: freeze
    push = jnp.where(power > 0, c, 0.0)
    v_disk = keep * p.velocity[:n] + push * p.force[:n] / system.mass[:n, None]
    w_disk = keep * p.spin[:n] + push * p.torque[:n] / system.disk_inertia
    v_body = keep * b.velocity + push * b.force / system.body_mass[:, None]
    w_body = keep * b.spin + push * b.torque / system.body_inertia
    state = _set_velocities(state, system, v_disk, w_disk, v_body, w_body)
    positive, uphill = power > 0, power < 0
    n_positive = jnp.where(positive, fire.n_positive + 1, 0)
    grow = positive & (n_positive > N_MIN)
    dt = fire.dt
    if adaptive:
        dt = jnp.where(grow, jnp.minimum(F_INC * dt, dt_max), jnp.where(uphill, F_DEC * dt, dt))
    alpha = jnp.where(grow, F_ALPHA * fire.alpha, jnp.where(uphill, ALPHA_START, fire.alpha))
    return state, Fire(dt=dt, alpha=alpha, n_positive=n_positive)


@functools.partial(jax.jit, static_argnames=("adaptive",))
def fire_chunk(state: State, system: System, lists: ContactLists, params, fire: Fire, dt_max,
               n_steps, adaptive: bool):
    """`n_steps` (traced) engine steps, each followed by `fire_update`, on fixed lists.

    **Arguments:** `params` the contact law without viscous damping; the others as
    `fire_update` and `integrate.run_chunk`.

    **Returns:** `(state, fire, moved_sq)`: `moved_sq` the largest squared displacement from
    the lists' reference positions seen at any step (the caller compares it with
    `(skin / 2)^2`).
    """

    def one_step(k, carry):
        state, fire, moved_sq = carry
        state = step(state, system, lists, params, fire.dt)
        state, fire = fire_update(state, system, fire, dt_max, adaptive)
        d2 = max_displacement_sq(state.particles.position, state.intruder.position, lists,
                                 system)
        return state, fire, jnp.maximum(moved_sq, d2)

    moved0 = jnp.zeros((), state.particles.position.dtype)
    fire = Fire(*(jnp.asarray(v) for v in (fire.dt, fire.alpha, fire.n_positive)))
    return jax.lax.fori_loop(0, n_steps, one_step, (state, fire, moved0))


@jax.jit
def force_balance(state: State, system: System, lists: ContactLists, kn):
    """How far a packing is from force balance.

    **Arguments:** `state` (its forces evaluated without viscous damping), `system`, `lists`
    valid for it, `kn` (the contact law's normal stiffness).

    **Returns:** `(largest, typical)` scalars (N): the largest net force on a grain,
    `sqrt(|F|^2 + (tau / l)^2)` (`l`: a free disk's radius, a dumbbell's lobe arm), and the
    mean elastic normal force `k_n sqrt(R xi) xi` of the touching pairs (grain-grain,
    grain-wall, grain-intruder), at least `FLOOR_OVERLAP` of a contact of two smallest
    grains: an unjammed packing has no stress, and its last touching pairs (overlaps of
    round-off size) would set no scale at all.
    """
    n, p, b = system.n_disks, state.particles, state.bodies
    arm = jnp.sqrt(jnp.sum(system.lobe_offset[:, 0] ** 2, axis=-1))
    disk = jnp.sum(p.force[:n] ** 2, axis=-1) + (p.torque[:n] / system.radius[:n]) ** 2
    body = jnp.sum(b.force**2, axis=-1) + (b.torque / arm) ** 2
    largest = jnp.sqrt(jnp.maximum(jnp.max(disk, initial=0.0), jnp.max(body, initial=0.0)))
    pos = p.position
    m = pos.shape[0]
    i, j = jnp.minimum(lists.pair_i, m - 1), jnp.minimum(lists.pair_j, m - 1)
    dx, dy = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], system)
    xi = jnp.where(lists.candidate,
                   lists.radius_i + lists.radius_j - jnp.sqrt(dx * dx + dy * dy), 0.0)
    xi = jnp.maximum(xi, 0.0)
    # F_n = k_n sqrt(R xi) xi, R = r_i r_j / (r_i + r_j) (contact.py, the elastic part)
    total = jnp.sum(kn * jnp.sqrt(lists.reduced_radius * xi) * xi)
    count = jnp.sum(xi > 0)
    if system.has_intruder:
        k = jnp.minimum(lists.intruder_neighbors, system.n_mobile - 1)
        dx, dy = minimum_image(pos[k, 0] - state.intruder.position[0],
                               pos[k, 1] - state.intruder.position[1], system)
        r, big = system.radius[k], system.intruder_radius
        xi = jnp.where(lists.intruder_candidate, r + big - jnp.sqrt(dx * dx + dy * dy), 0.0)
        xi = jnp.maximum(xi, 0.0)
        total += jnp.sum(kn * jnp.sqrt(r * big / (r + big) * xi) * xi)
        count += jnp.sum(xi > 0)
    r_min = jnp.min(system.radius[: system.n_mobile], initial=jnp.inf)
    xi_floor = FLOOR_OVERLAP * r_min
    floor = kn * jnp.sqrt(0.5 * r_min * xi_floor) * xi_floor
    return largest, jnp.maximum(total / jnp.maximum(count, 1), floor)


class OutranSkin(RuntimeError):
    """One FIRE step on fresh lists moved a grain more than half the skin."""


def advance(state: State, system: System, lists: ContactLists, params, fire: Fire,
            n_steps: int, sub_steps: int, skin: float, dt_max: float, adaptive: bool):
    """`n_steps` FIRE steps in checked chunks of at most `sub_steps` steps, as the
    compression runs its chunks (`chunks.ChunkPolicy`, the skin never widening): a chunk that
    let a grain move more than `skin / 2` from the lists is redone from its start on fresh
    lists, halved when its lists were fresh already; the lists are rebuilt when the next chunk
    may outrun them.

    **Arguments:** `state` with forces of `params` (no viscous damping), `system`, `lists`
    valid for it, `params`, `fire`, `n_steps`, `sub_steps`, `skin` (m), `dt_max` (s),
    `adaptive` (whether `dt` adapts).

    **Returns:** `(state, lists, fire, rebuilds)`. **Raises:** `OutranSkin` when a single
    step on fresh lists outruns the skin.
    """
    policy = ChunkPolicy(sub_steps, skin, max_skin=skin)
    lists, state, _ = prepare(state, system, skin, lists)
    done, rebuilds = 0, 1
    while done < n_steps:
        n = min(policy.chunk_samples, n_steps - done)
        new_state, new_fire, moved_sq = fire_chunk(state, system, lists, params, fire, dt_max,
                                                   n, adaptive)
        if policy.outran(float(moved_sq)):
            if policy.redo() is Next.GIVE_UP:
                raise OutranSkin(f"a grain moved more than skin/2 = {0.5 * skin:g} m in one "
                                 f"FIRE step of {float(fire.dt):.3g} s")
            lists, state, _ = prepare(state, system, skin, lists)
            rebuilds += 1
            continue
        state, fire = new_state, new_fire
        done += n
        if policy.accept(math.sqrt(float(moved_sq)), more=done < n_steps):  # (on the host)
            lists, state, _ = prepare(state, system, skin, lists)
            rebuilds += 1
    return state, lists, fire, rebuilds
