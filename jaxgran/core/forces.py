"""Grain-grain and grain-wall contact forces over the neighbor list (the intruder's contacts are
in `intruder.py`).

The list is a half list (each pair once, `neighbors.ContactLists`): the kernel runs once per
pair and the equal and opposite force and the partner's torque are scattered to the second
particle. Measured against a full dense list (each pair in both rows, no scatter): about 2x
fewer kernel evaluations, since the dense rows were padded to the most crowded row, for one
scatter-add (see benchmarks/RESULTS.md).

On the CPU in float64 `grain_forces` runs the same law as one C++ loop (`native.py`; the whole
step 1.8-3.4x faster, benchmarks/RESULTS.md), and its gradient as a second C++ loop, the vjp
by hand (`native.grain_forces_vjp`); `jax_grain_forces` is the JAX law, the reference (its vjp
the gradient elsewhere, and the backward pass with `NATIVE_BACKWARD = False`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from . import native
from .contact import ContactParams, PairResult, hertz_history
from .neighbors import ContactLists, minimum_image
from .state import System

#: whether `grain_forces`'s backward pass on the CPU is the native vjp kernel (True) or the JAX
#: law's vjp (False: for comparisons; read when a function is traced)
NATIVE_BACKWARD = True


def materialize(arrays, one):
    """The `arrays` unchanged (`x / 1` is exact), each computed once into its own buffer.

    XLA's CPU compiler fuses cheap elementwise producers into every consumer, so the gathers
    and differences feeding the contact law were recomputed inside each of the ~20 loops it
    split the law into; it never duplicates a division. `one` must be a traced 1.0 (`dt / dt`),
    or the division would be folded away. Measured: dense N = 8 132 step 700-760 -> 620-660 us
    on top of the contact law's own pass reductions (benchmarks/RESULTS.md).
    """
    return tuple(a / one for a in arrays)


def grain_pairs(position, velocity, spin, spring, lists: ContactLists, system: System,
                params: ContactParams, dt, update_spring: bool = True) -> PairResult:
    """Evaluate the contact law on every grain pair of the list.

    **Arguments:** `position`, `velocity` `[N, 2]`, `spin` `[N]` of all disks (walls included),
    `spring` `[2, K]` (x and y components), the `lists`, `system`, `params`, `dt`.

    **Returns:** a `PairResult` of shape `[K]` (forces and `torque_i` on i, `torque_j` on j).
    """
    i, j = lists.pair_i, lists.pair_j

    # One contiguous gather per column and side (structure of arrays): gathering packed
    # [N, 5] rows and slicing them strided was 1.5-2x slower on the CPU.
    def diff(a):
        return jnp.take(a, i, mode="clip") - jnp.take(a, j, mode="clip")

    del_x, del_y = minimum_image(diff(position[:, 0]), diff(position[:, 1]), system)
    del_x, del_y, vr_x, vr_y, spin_i, spin_j = materialize(
        (del_x, del_y, diff(velocity[:, 0]), diff(velocity[:, 1]),
         jnp.take(spin, i, mode="clip"), jnp.take(spin, j, mode="clip")), dt / dt)
    return hertz_history(
        del_x, del_y, vr_x, vr_y, spin_i, spin_j,
        lists.radius_i, lists.radius_j, lists.m_eff,
        spring[0], spring[1],
        lists.candidate, params, dt, update_spring, reduced_radius=lists.reduced_radius,
    )


def grain_forces(position, velocity, spin, spring, lists: ContactLists, system: System,
                 params: ContactParams, dt, update_spring: bool = True):
    """Total grain-grain and grain-wall contact force and torque on each mobile disk.

    On the CPU in float64 this is the native kernel (`native.py`) where it is available, with
    the native vjp kernel as its gradient (the JAX law's vjp on other platforms, or with
    `NATIVE_BACKWARD = False`); elsewhere the JAX law (`jax_grain_forces`).

    **Returns:** `(force [n_mobile, 2], torque [n_mobile], spring [2, K])`.
    """
    if position.dtype == jnp.float64 and native.available():
        return _native_or_jax(update_spring, position, velocity, spin, spring, lists, system,
                              params, dt)
    return jax_grain_forces(position, velocity, spin, spring, lists, system, params, dt,
                            update_spring)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _native_or_jax(update_spring, position, velocity, spin, spring, lists, system, params, dt):
    def on_cpu(*args):
        return native.grain_forces(*args, update_spring)

    def elsewhere(*args):
        return jax_grain_forces(*args, update_spring)

    # the FFI target exists on the CPU only; other platforms lower the JAX law
    return native.by_platform(position, velocity, spin, spring, lists, system, params, dt,
                              cpu=on_cpu, default=elsewhere)


def _native_forward(update_spring, *args):
    return _native_or_jax(update_spring, *args), args


def _jax_law_backward(update_spring, args, cotangent):
    # the gradient of the same law written in JAX, evaluated at the saved inputs
    _, vjp = jax.vjp(lambda *a: jax_grain_forces(*a, update_spring), *args)
    return vjp(cotangent)


def _native_backward(update_spring, args, cotangent):
    # the vjp kernel recomputes each pair's forward from the saved inputs, then its adjoint;
    # the same cotangent structure as the JAX law's vjp, which other platforms lower
    if not NATIVE_BACKWARD:
        return _jax_law_backward(update_spring, args, cotangent)

    def on_cpu(args, cotangent):
        return native.grain_forces_vjp(*args, cotangent, update_spring)

    def elsewhere(args, cotangent):
        return _jax_law_backward(update_spring, args, cotangent)

    return native.by_platform(args, cotangent, cpu=on_cpu, default=elsewhere)


_native_or_jax.defvjp(_native_forward, _native_backward)


def jax_grain_forces(position, velocity, spin, spring, lists: ContactLists, system: System,
                     params: ContactParams, dt, update_spring: bool = True):
    """`grain_forces` with the JAX law (any platform and dtype, differentiable)."""
    pairs = grain_pairs(position, velocity, spin, spring, lists, system, params, dt,
                        update_spring)
    n_mobile = system.n_mobile
    i, j = lists.pair_i, lists.pair_j
    f = jnp.stack([pairs.force_x, pairs.force_y], axis=-1)
    # Newton's third law: +f on i, -f on j. Rows >= n_mobile (walls, padding) are dropped.
    # `pair_i` is sorted (neighbors._finish): a sorted scatter-add is 2x faster on the CPU
    force = (jnp.zeros((n_mobile, 2), f.dtype).at[i].add(f, mode="drop", indices_are_sorted=True)
             .at[j].subtract(f, mode="drop"))
    # torque_i = r_i t and torque_j = r_j t with one t per pair: t is summed on both sides and
    # multiplied by each particle's radius once (one kernel output instead of two)
    t = pairs.torque_per_radius
    torque = (jnp.zeros((n_mobile,), f.dtype).at[i].add(t, mode="drop", indices_are_sorted=True)
              .at[j].add(t, mode="drop")) * system.radius[:n_mobile]
    spring = jnp.stack([pairs.spring_x, pairs.spring_y], axis=0)
    return force, torque, spring
