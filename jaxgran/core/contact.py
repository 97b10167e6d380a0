"""The contact law: LAMMPS `pair_style gran/hertz/history` with `dampflag = 1` (docs/model.md,
contact law).

One vectorized kernel evaluates any batch of pairs `(i, j)` given as arrays of the same shape
`[...]`. It returns the force and torques on `i` and the updated tangential spring; the force on
`j` is minus the force on `i` (the caller applies it, or evaluates the pair `(j, i)` as well,
which gives exactly the negated force and spring because every expression below is symmetric
under `i <-> j` up to sign).

The 2D reduction of LAMMPS's kernel (`src/GRANULAR/pair_gran_hertz_history.cpp`), with
`del = x_i - x_j`, `r = |del|`, `vr = v_i - v_j`, spins `w` about z:

    xi        = r_i + r_j - r                             overlap, contact iff xi > 0
    polyhertz = sqrt(xi r_i r_j / (r_i + r_j))
    ccel      = polyhertz (k_n xi / r - m_eff gamma_n (vr . del) / r^2)     F_n = ccel del
    vtr       = vr - del (vr . del) / r^2 + (r_i w_i + r_j w_j) / r (del_y, -del_x)
    s        += vtr dt ;  s -= del (s . del) / r^2         spring, projected onto the tangent
    F_t       = -polyhertz (k_t s + m_eff gamma_t vtr)
    if |F_t| > mu |F_n|:  s = (mu|F_n|/|F_t|)(s + m_eff gamma_t vtr / k_t) - m_eff gamma_t vtr / k_t
                          F_t *= mu|F_n| / |F_t|       (F_t = 0 if |s| was 0)
    torque_i = -r_i (del x F_t)_z / r ,  torque_j = -r_j (del x F_t)_z / r
    s = 0 when the pair is not touching.

Parity details kept on purpose: the cap compares against `mu |F_n|` with the damping included;
the spring is projected (its length is not restored); there is no `limit_damping`, so `F_n` may be
slightly attractive while a pair separates; with `mu = 0` the tangential force vanishes
identically (damping included).

Rounding differs from LAMMPS's C++ in a few places, each by about an ulp, because the CPU pays
for every division and square root with a separate pass over the pairs: `1/rsq` is `rinv^2`,
the cap compares `|F_t|^2 > (mu |F_n|)^2` and takes `mu |F_n| / |F_t|` as one reciprocal square
root, and `|s| != 0` is `|s|^2 != 0` (the same test). The parity tests against LAMMPS bound the
effect.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ContactParams:
    """Parameters of the Hertz-history law (SI). Leaves are differentiable scalars.

    **Arguments:**
    - `kn`, `kt`: normal and tangential stiffness (kg m^-1 s^-2).
    - `gamma_n`, `gamma_t`: normal and tangential damping ((m s)^-1).
    - `mu`: Coulomb friction coefficient.
    - `viscous`: background viscous damping rate (1/s): every grain feels `-viscous m v` and
      `-viscous I omega` (LAMMPS `fix viscous`, per unit mass). Not part of the paper's drag
      model (default 0); the packing protocol uses it to let a compressed packing come to rest.
    """

    kn: jax.Array | float = 2.0e9
    kt: jax.Array | float = 2.456e9
    gamma_n: jax.Array | float = 8.0e6
    gamma_t: jax.Array | float = 8.0e6
    mu: jax.Array | float = 0.5
    viscous: jax.Array | float = 0.0


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PairResult:
    """What the kernel returns for pairs of shape `[...]`."""

    force_x: jax.Array  # [...] force on i (x)
    force_y: jax.Array  # [...] force on i (y)
    torque_i: jax.Array  # [...] z torque on i
    torque_j: jax.Array  # [...] z torque on j
    torque_per_radius: jax.Array  # [...] torque_i / r_i = torque_j / r_j
    spring_x: jax.Array  # [...] updated tangential spring (x)
    spring_y: jax.Array  # [...] updated tangential spring (y)
    touching: jax.Array  # [...] bool
    normal_force: jax.Array  # [...] signed normal force magnitude ccel*r (>0 repulsive)


def hertz_history(
    del_x, del_y, vr_x, vr_y, spin_i, spin_j, radius_i, radius_j, m_eff,
    spring_x, spring_y, candidate, params: ContactParams, dt, update_spring: bool = True,
    reduced_radius=None,
) -> PairResult:
    """Hertz contact with tangential history for a batch of pairs.

    **Arguments:** arrays broadcastable to one shape `[...]`:
    - `del_x, del_y`: `x_i - x_j` (minimum image).
    - `vr_x, vr_y`: `v_i - v_j`.
    - `spin_i, spin_j`: z spins; `radius_i, radius_j`; `m_eff`: effective mass of the pair.
    - `spring_x, spring_y`: tangential spring from the previous step.
    - `candidate`: bool, the slot holds a real pair (padding and excluded pairs are False).
    - `params`: `ContactParams`; `dt`: time step.
    - `update_spring`: False reproduces LAMMPS's force evaluation during `setup` (step 0), where
      the history is read but not advanced.
    - `reduced_radius`: `r_i r_j / (r_i + r_j)` if already known (a pair constant of the
      neighbor lists); computed here otherwise.

    **Returns:** a `PairResult`.
    """
    rsq = del_x * del_x + del_y * del_y
    radsum = radius_i + radius_j
    touching = candidate & (rsq < radsum * radsum)
    # Safe denominators for pairs that are not touching (their results are discarded below);
    # the double `where` keeps gradients finite through contact opening.
    rsq = jnp.where(touching, rsq, 1.0)
    r = jnp.sqrt(rsq)
    rinv = 1.0 / r
    # LAMMPS divides once more (1/rsq); rinv^2 differs by an ulp and saves a pass on the CPU
    rsqinv = rinv * rinv
    overlap = jnp.where(touching, radsum - r, 0.0)

    # Relative velocity split into normal and tangential parts; spins enter with full radii.
    vnnr = vr_x * del_x + vr_y * del_y
    vt_x = vr_x - del_x * vnnr * rsqinv
    vt_y = vr_y - del_y * vnnr * rsqinv
    wr = (radius_i * spin_i + radius_j * spin_j) * rinv
    vtr_x = vt_x + del_y * wr
    vtr_y = vt_y - del_x * wr

    # Normal force: F_n = polyhertz (k_n xi - m_eff gamma_n v_n), along del (ccel * del).
    # sqrt of a safe argument where not touching: d sqrt(x)/dx is infinite at 0, and
    # 0 * inf in the backward pass would be NaN
    if reduced_radius is None:
        reduced_radius = radius_i * radius_j / radsum
    polyhertz = jnp.where(touching, jnp.sqrt(jnp.where(
        touching, overlap * reduced_radius, 1.0)), 0.0)
    damp = m_eff * params.gamma_n * vnnr * rsqinv
    ccel = polyhertz * (params.kn * overlap * rinv - damp)

    # Spring: accumulate the contact-point slip, then project onto the current tangent.
    if update_spring:
        spring_x = spring_x + vtr_x * dt
        spring_y = spring_y + vtr_y * dt
    # LAMMPS tests shrmag = |s| != 0; |s|^2 != 0 is the same test without a square root
    has_spring = spring_x * spring_x + spring_y * spring_y != 0.0
    if update_spring:
        rsht = (spring_x * del_x + spring_y * del_y) * rsqinv
        spring_x = spring_x - rsht * del_x
        spring_y = spring_y - rsht * del_y

    # Tangential force: F_t = -polyhertz (k_t s + m_eff gamma_t v_t), capped at mu |F_n|.
    damp_t = m_eff * params.gamma_t
    fs_x = -polyhertz * (params.kt * spring_x + damp_t * vtr_x)
    fs_y = -polyhertz * (params.kt * spring_y + damp_t * vtr_y)
    fs_sq = fs_x * fs_x + fs_y * fs_y
    fn = params.mu * jnp.abs(ccel * r)
    # |F_t| > fn compared squared, and fn/|F_t| as fn rsqrt(|F_t|^2): one rounding from
    # LAMMPS's sqrt and divide, two passes fewer on the CPU
    sliding = fs_sq > fn * fn
    ratio = fn * jax.lax.rsqrt(jnp.where(sliding, fs_sq, 1.0))
    # LAMMPS: s = (fn/fs)(s + m_eff gamma_t vtr / k_t) - m_eff gamma_t vtr / k_t
    slip = m_eff * (params.gamma_t / params.kt)
    slip_x = slip * vtr_x
    slip_y = slip * vtr_y
    rescale = sliding & has_spring
    spring_x = jnp.where(rescale, ratio * (spring_x + slip_x) - slip_x, spring_x)
    spring_y = jnp.where(rescale, ratio * (spring_y + slip_y) - slip_y, spring_y)
    scale = jnp.where(sliding, jnp.where(has_spring, ratio, 0.0), 1.0)
    fs_x = fs_x * scale
    fs_y = fs_y * scale

    zero = jnp.zeros_like(ccel)
    force_x = jnp.where(touching, del_x * ccel + fs_x, zero)
    force_y = jnp.where(touching, del_y * ccel + fs_y, zero)
    # torque_i = -r_i (del x F_t)_z / r = r_i * torque_per_radius (and r_j for j)
    torque_per_radius = jnp.where(touching, rinv * (del_y * fs_x - del_x * fs_y), zero)
    return PairResult(
        force_x=force_x,
        force_y=force_y,
        torque_i=radius_i * torque_per_radius,
        torque_j=radius_j * torque_per_radius,
        torque_per_radius=torque_per_radius,
        spring_x=jnp.where(touching, spring_x, zero),
        spring_y=jnp.where(touching, spring_y, zero),
        touching=touching,
        normal_force=jnp.where(touching, ccel * r, zero),
    )


def hertz_energy(overlap, reduced_radius, kn):
    """Elastic energy of a Hertz contact: `U = (2/5) k_n sqrt(r_i r_j/(r_i+r_j)) xi^(5/2)`.

    The integral of the normal spring force `k_n sqrt(R xi) xi` over the overlap; used to check
    energy conservation with `gamma = mu = 0`.
    """
    overlap = jnp.maximum(overlap, 0.0)
    return 0.4 * kn * jnp.sqrt(reduced_radius) * overlap**2.5
