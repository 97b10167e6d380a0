"""The native CPU kernels, called from JAX through XLA's FFI (`jaxgran/core/csrc/hertz_pairs.cc`,
`integrate.cc`): the grain-pair contact forces of a step as one compiled loop, the grain half
list at a rebuild from a cell list, the two halves of the velocity-Verlet step around the
force evaluation (`drift`, `kick`: one pass over the particle and body rows each), and the
displacement check after each step (`max_displacement_sq`).

Why: XLA's CPU compiler splits the JAX contact law (`contact.hertz_history`) into about 20 loops
over the pair slots, one per output and per square root or division, and each re-reads the
gathered inputs; the roofline put the step at ~2.7 kB of memory traffic per particle-step
against a ~0.5 kB minimum (benchmarks/RESULTS.md). The C++ loop reads each pair's inputs once
into per-slot results, then scatters them into the particles, in pieces over XLA's thread
pool (each piece into its own buffer, summed in piece order: `hertz_pairs.cc`, "Threads").
The rebuild was jax-md's `update` (57 ms of a 65 ms rebuild at N = 33 122), a quarter of a run
once the forces were native; the cell list in C++ gives the same pair set. Its search tests
each candidate without a branch (the tests on `j < i` and on the distance were unpredictable
branches, most of its time). The displacement check was a tree of XLA reductions costing a
tenth of the step at 8 000 grains; the kernel gives its value to an ulp.

The step's halves: XLA ran the integration, the rigid-body sums and the walls' rows as a few
dozen small loops and concatenations that it does not split over threads below a few hundred
kilobytes per loop, a third of the step on two threads at 8 000 particles
(benchmarks/RESULTS.md, "a parallel native step"); the kernels mirror `integrate.jax_drift`
and `jax_kick` line by line, and their gradient is those functions' vjp (`integrate.step`).
Their rows are computed alone, so the split over threads changes no bit.

The gradient: `grain_forces_vjp` is the forward kernel's vjp, derived by hand and written in
the same C++ style (each pair's forward recomputed, then its adjoint); `forces.grain_forces`
uses it as its backward pass in place of the JAX law's vjp, for the same reason as the forward
(benchmarks/RESULTS.md, "native backward pass").

Threads: the pair kernels (forward and vjp) cut the pair slots into `PIECES` contiguous pieces,
one per thread by default (the cores of `process.threads`), run them on the calling thread and
the library's own team of helpers (`start_team`; `process.threads.start_cpu_runtime` starts
one where XLA gets a single thread) or, where no team was started, XLA's intra-op pool, each
scattering into a private per-particle buffer, and sum the buffers in piece order. The cuts
fall within the filled slots, so the list's capacity (shared by a scan's members) changes
nothing. The results are a function of the piece count alone: bit-identical
from run to run on a given number of threads, the one-thread kernel's to rounding on another
(one piece is the serial loop, unchanged). Lists shorter than `2 * MIN_SLOTS_PER_PIECE`
slots stay in one piece. The half list's search is split by particle rows the same way; its
pairs come out in the same order whatever the split.

What stays in JAX: the law itself is `contact.hertz_history`, which the kernels mirror line by
line (the tests compare the forces and the vjp to the JAX law's to rounding); every platform
other than the CPU; float32 states; and every analysis that needs per-pair results
(`forces.grain_pairs`).

Build: the first use compiles the source with the C++ compiler (`$CXX`, else `c++`) against
jaxlib's FFI headers, `-O3 -march=native`, into a cache directory (`$JAXGRAN_CACHE_DIR`, else
`~/.cache/jaxgran`), keyed by the source, the flags, jaxlib's version and the CPU; later
processes load the cached library (about 2 s the first time).

`JAXGRAN_NATIVE` in the environment chooses:
- `auto` (default): the kernel where it builds; where it does not, a warning that says why and
  the JAX law;
- `off`: the JAX law everywhere (for comparisons);
- `require`: the kernel, or an error that says why it could not be built.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..process import environment
from ..process import threads as _threads

ENVIRONMENT_VARIABLE = "JAXGRAN_NATIVE"
MODES = ("auto", "off", "require")
TARGET = "jaxgran_grain_forces"
VJP_TARGET = "jaxgran_grain_forces_vjp"
HALF_LIST_TARGET = "jaxgran_half_list"
SPRING_SLOTS_TARGET = "jaxgran_spring_slots"
DRIFT_TARGET = "jaxgran_drift"
KICK_TARGET = "jaxgran_kick"
DRIFT_VJP_TARGET = "jaxgran_drift_vjp"
KICK_VJP_TARGET = "jaxgran_kick_vjp"
DISPLACEMENT_TARGET = "jaxgran_max_displacement"
INTRUDER_TARGET = "jaxgran_intruder_forces"
#: every custom-call target of the library (what `jax.export` of a CPU program may hold)
ALL_TARGETS = (TARGET, VJP_TARGET, HALF_LIST_TARGET, SPRING_SLOTS_TARGET, DRIFT_TARGET,
               KICK_TARGET, DRIFT_VJP_TARGET, KICK_VJP_TARGET, DISPLACEMENT_TARGET,
               INTRUDER_TARGET)
SOURCE = Path(__file__).with_name("csrc") / "hertz_pairs.cc"
#: every source of the library: the pair kernels, the integration step (`integrate.cc`) and
#: its vjp (`integrate_vjp.cc`)
SOURCES = (SOURCE, SOURCE.with_name("integrate.cc"), SOURCE.with_name("integrate_vjp.cc"))
#: the headers they include (part of the build's cache key)
HEADERS = (SOURCE.with_name("pieces.h"), SOURCE.with_name("step_rows.h"))
#: how the calls batch under jax.vmap: the kernels take leading batch dimensions and loop over
#: the members themselves
VMAP_METHOD = "broadcast_all"
# -mprefer-vector-width=512: the law loop ran 1.2x faster in 512-bit vectors than in GCC's
# default 256 on this project's AVX-512 CPU (a no-op where there is none); -fopenmp-simd: the
# `omp simd reduction` pragma of the vjp loop (vectorized sums of the parameters' cotangents;
# no OpenMP runtime); -w: jaxlib's FFI headers warn under GCC 12
FLAGS = ("-O3", "-march=native", "-mprefer-vector-width=512", "-fno-math-errno", "-fopenmp-simd",
         "-std=c++17", "-shared", "-fPIC", "-w")


#: the pair kernels' split over threads: the pair slots are cut into this many contiguous
#: pieces, each scattering into its own buffer, the buffers summed in piece order (so the
#: forces are a function of the piece count, bit-identical from run to run). None: one piece per
#: thread (the team's helpers and the calling thread, else XLA's intra-op pool's threads), i.e.
#: per core the process may use (`process.threads`).
#: Read when a call is traced; the tests set it to split small systems on any machine.
PIECES: int | None = None
#: the fewest pair slots a piece holds: shorter lists run in fewer pieces, one below twice
#: this (a hand-off to the pool costs more than a short piece gains; benchmarks/RESULTS.md,
#: "a parallel native step")
MIN_SLOTS_PER_PIECE = 4096
#: the same for the half list's search, in particle rows (its pairs come out in the same order
#: whatever the split)
MIN_ROWS_PER_PIECE = 2048
#: the same for the integration step's two halves (`drift`, `kick`), in mobile rows: a row
#: costs a few nanoseconds, a hand-off to the pool microseconds
MIN_ROWS_PER_STEP_PIECE = 2048
#: the same for the displacement check after each step (`max_displacement_sq`): a row costs
#: a fraction of a nanosecond there, so only long arrays are split
MIN_ROWS_PER_CHECK_PIECE = 32768
#: the vjp kernel differentiates only the pair slots that touch (the others' cotangents are
#: zeros), through a list of them where fewer than this percentage of a piece's slots touch
#: and over the whole piece where more do: the list's gathers and scatters cost more per slot
#: than the slots they skip once most touch (break-even measured near 60% on an AVX2 CPU,
#: benchmarks/RESULTS.md, "Gradient cost"). Read when a call is traced; the tests set 0 and
#: 101 to take one path everywhere.
VJP_DENSE_PERCENT = 55


#: the drift, the kick and the pair forces update the step's state and springs in their
#: operands' buffers (`input_output_aliases`), so that a scan of steps does not copy its
#: carry at every step; False: fresh result buffers (the kernels then copy the operands
#: first). Read when a call is traced (benchmarks compare the two).
IN_PLACE = True


def _aliases(pairs: dict) -> dict:
    """The operand-to-result aliases of a kernel that updates those operands in place, or
    none (`IN_PLACE`)."""
    return dict(pairs) if IN_PLACE else {}


class NativeBuildError(RuntimeError):
    """The kernel could not be compiled or loaded (the message says why)."""


def mode() -> str:
    """`JAXGRAN_NATIVE`, checked: one of `MODES`."""
    return environment.choice(ENVIRONMENT_VARIABLE, MODES, "auto")


@functools.lru_cache(maxsize=1)
def _cpuinfo() -> str | None:
    """`/proc/cpuinfo`'s text, or None where there is none."""
    try:
        return Path("/proc/cpuinfo").read_text()
    except OSError:
        return None


def _cpu_signature() -> str:
    """What `-march=native` depends on: the CPU's model and feature flags."""
    text = _cpuinfo()
    if text is None:
        import platform

        return platform.processor() or platform.machine()
    lines = [ln for ln in text.splitlines() if ln.startswith(("model name", "flags"))]
    return "\n".join(sorted(set(lines)))


#: the vector extensions `vector_extension` names, widest first, with the `/proc/cpuinfo`
#: flag that shows each
VECTOR_FLAGS = (("avx512", "avx512f"), ("avx2", "avx2"), ("avx", "avx"), ("sse4.2", "sse4_2"),
                ("sve", "sve"), ("neon", "asimd"))


def vector_extension(cpuinfo: str | None = None) -> str:
    """The widest vector extension this CPU reports (`VECTOR_FLAGS`: "avx512", "avx2", ...;
    "unknown" where `/proc/cpuinfo` has no flags): what `-march=native` builds the kernels
    for, so a run's speed can be told apart on CPUs of one model name with different vector
    widths (a KVM guest shows "AMD EPYC" for both). `cpuinfo`: that file's text (default:
    read it)."""
    cpuinfo = _cpuinfo() if cpuinfo is None else cpuinfo
    flags = set()
    if cpuinfo is None:
        return "unknown"
    for line in cpuinfo.splitlines():
        if line.startswith(("flags", "Features")):
            flags.update(line.split(":", 1)[1].split())
    return next((name for name, flag in VECTOR_FLAGS if flag in flags), "unknown")


def _cache_dir() -> Path:
    """`$JAXGRAN_CACHE_DIR`, else `~/.cache/jaxgran`, else (not writable) a per-user temporary
    directory."""
    env = os.environ.get("JAXGRAN_CACHE_DIR")
    if env:
        return Path(env)
    home = Path.home() / ".cache" / "jaxgran"
    try:
        home.mkdir(parents=True, exist_ok=True)
        if os.access(home, os.W_OK):
            return home
    except OSError:
        pass
    return Path(tempfile.gettempdir()) / f"jaxgran-cache-{os.getuid()}"


def build() -> Path:
    """Compile the kernel if no cached build matches; return the shared library's path.

    Raises `NativeBuildError` with the compiler's message when it cannot.
    """
    import jaxlib

    compiler = shutil.which(os.environ.get("CXX", "c++"))
    if compiler is None:
        raise NativeBuildError(f"no C++ compiler found (tried $CXX, then c++) to build {SOURCE}")
    key = hashlib.sha256()
    for part in (*(f.read_bytes() for f in (*SOURCES, *HEADERS)), " ".join(FLAGS).encode(),
                 jaxlib.__version__.encode(), _cpu_signature().encode(), compiler.encode()):
        key.update(part)
        key.update(b"\0")
    target = _cache_dir() / f"hertz_pairs-{key.hexdigest()[:20]}.so"
    if target.exists():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    # compile to a private name and rename: concurrent processes (pytest, Dask workers) never
    # load a half-written library
    fd, partial = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    command = [compiler, *FLAGS, "-I", jax.ffi.include_dir(), *map(str, SOURCES), "-o", partial]
    try:
        done = subprocess.run(command, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            names = ", ".join(source.name for source in SOURCES)
            raise NativeBuildError(f"compiling {names} failed ({' '.join(command)}):\n"
                                   f"{done.stderr.strip()[-2000:]}")
        os.replace(partial, target)
    finally:
        if os.path.exists(partial):
            os.remove(partial)
    return target


@functools.lru_cache(maxsize=1)
def _load() -> str | None:
    """Build, load and register the kernel once per process. Returns None when it is in use,
    else the reason it is not."""
    if mode() == "off":
        return f"{ENVIRONMENT_VARIABLE}=off"
    try:
        library = ctypes.cdll.LoadLibrary(str(build()))
        global _LIBRARY
        _LIBRARY = library
        jax.ffi.register_ffi_target(TARGET, jax.ffi.pycapsule(library.JaxgranGrainForces),
                                    platform="cpu")
        jax.ffi.register_ffi_target(VJP_TARGET,
                                    jax.ffi.pycapsule(library.JaxgranGrainForcesVjp),
                                    platform="cpu")
        jax.ffi.register_ffi_target(HALF_LIST_TARGET,
                                    jax.ffi.pycapsule(library.JaxgranHalfList), platform="cpu")
        jax.ffi.register_ffi_target(SPRING_SLOTS_TARGET,
                                    jax.ffi.pycapsule(library.JaxgranSpringSlots),
                                    platform="cpu")
        jax.ffi.register_ffi_target(DRIFT_TARGET, jax.ffi.pycapsule(library.JaxgranDrift),
                                    platform="cpu")
        jax.ffi.register_ffi_target(KICK_TARGET, jax.ffi.pycapsule(library.JaxgranKick),
                                    platform="cpu")
        jax.ffi.register_ffi_target(DRIFT_VJP_TARGET,
                                    jax.ffi.pycapsule(library.JaxgranDriftVjp), platform="cpu")
        jax.ffi.register_ffi_target(KICK_VJP_TARGET,
                                    jax.ffi.pycapsule(library.JaxgranKickVjp), platform="cpu")
        jax.ffi.register_ffi_target(INTRUDER_TARGET,
                                    jax.ffi.pycapsule(library.JaxgranIntruderForces),
                                    platform="cpu")
        jax.ffi.register_ffi_target(DISPLACEMENT_TARGET,
                                    jax.ffi.pycapsule(library.JaxgranMaxDisplacement),
                                    platform="cpu")
    except (NativeBuildError, OSError, AttributeError) as error:
        if mode() == "require":
            raise NativeBuildError(f"{ENVIRONMENT_VARIABLE}=require: {error}") from error
        warnings.warn(f"jaxgran's native CPU kernel is not in use, the JAX contact law runs "
                      f"instead (slower, same results): {error}", RuntimeWarning, stacklevel=3)
        return str(error)
    return None


#: the loaded library (ctypes), once `_load` has loaded it
_LIBRARY = None


def start_team(helpers: int) -> int:
    """Start the library's own helper threads: from now on every kernel's pieces run on the
    calling XLA thread and `helpers` threads of jaxgran's (not on XLA's intra-op pool), one
    piece per thread by default. `process.threads` starts them where it gives XLA's CPU
    runtime one thread (so that XLA's program stays on one thread while the kernels use every
    core). The helpers inherit the calling thread's CPU affinity. A team is started once per
    process and never replaced.

    **Returns:** the team's helpers (0 where the library is not in use, or where no thread
    could be started: the kernels then stay on XLA's pool).
    """
    return _team_call("JaxgranStartTeam", helpers, unloaded=0)


def team_refusals() -> int:
    """How many kernel calls found the team busy with another caller's call (and ran their
    pieces themselves); -1 where no team was started."""
    return _team_call("JaxgranTeamRefusals", unloaded=-1)


def team_spin(microseconds: int) -> int:
    """How long (microseconds) the team's helpers look for the next piece before they sleep;
    returns the previous value (-1: no team)."""
    return _team_call("JaxgranTeamSpin", microseconds, unloaded=-1)


def _team_call(name: str, *arguments: int, unloaded: int) -> int:
    """The library's C function `name` of int64 arguments and result; `unloaded` where the
    library is not in use."""
    if _load() is not None:
        return unloaded
    function = getattr(_LIBRARY, name)
    function.argtypes, function.restype = [ctypes.c_int64] * len(arguments), ctypes.c_int64
    return int(function(*(int(a) for a in arguments)))


def available() -> bool:
    """Whether the kernel is built, loaded and enabled in this process."""
    return _load() is None


_threads.register_native_team(available, start_team)  # (for `threads.start_cpu_runtime`)


#: trace every platform's branch also where JAX has CPUs only (`by_platform`): to export a
#: program for another platform from such a process (`jax.export.export(...,
#: platforms=("cuda",))`); set by `JAXGRAN_TRACE_ALL_PLATFORMS=1`, read at trace time (a
#: change within a process needs `jax.clear_caches()`: JAX reuses a function's traces)
EVERY_PLATFORM = os.environ.get("JAXGRAN_TRACE_ALL_PLATFORMS", "").strip() not in ("", "0")


def by_platform(*args, cpu, default):
    """`jax.lax.platform_dependent(*args, cpu=cpu, default=default)`, with `cpu` alone
    where JAX has no device but CPUs (`cpu_only`) and `EVERY_PLATFORM` is off.

    `platform_dependent` traces, and under `jax.grad` differentiates, every branch, and the
    JAX laws' branch is most of the tracing of a step and of its gradient; where no other
    platform can run the program, that branch is never used. On a GPU machine both are
    kept, so that a program can still be placed on either.
    """
    if cpu_only() and not EVERY_PLATFORM:
        return cpu(*args)
    # new functions: the switch under platform_dependent caches each branch's trace on its
    # function, and a branch such as `drift` reads PIECES or IN_PLACE while it is traced
    return jax.lax.platform_dependent(*args, cpu=lambda *a: cpu(*a),
                                      default=lambda *a: default(*a))


@functools.lru_cache(maxsize=1)
def cpu_only() -> bool:
    """Whether every device of JAX's default backend is a CPU and no GPU or TPU backend
    is present (asked once per process)."""
    if any(device.platform != "cpu" for device in jax.devices()):
        return False
    for platform in ("gpu", "tpu"):
        try:
            jax.devices(platform)
        except RuntimeError:
            continue
        return False
    return True


def unavailable_reason() -> str | None:
    """Why the JAX law runs instead of the kernel in this process (None: the kernel runs),
    without the warning `available` gives; `JAXGRAN_NATIVE=require` still raises
    `NativeBuildError`."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return _load()


def _law_scalars(system, params, dt):
    """The law's `[8]` scalars, as the pair and intruder kernels read them: kn kt gamma_n
    gamma_t mu dt lx ly."""
    return jnp.stack([jnp.asarray(v, jnp.float64) for v in (
        params.kn, params.kt, params.gamma_n, params.gamma_t, params.mu, dt, system.lx,
        system.ly)])


def _float_inputs(position, velocity, spin, spring, lists, system, params, dt):
    """The kernels' float operands, in their order: `position`, `velocity` `[N, 2]`, `spin`
    `[N]`, `spring` `[2, K]`, `radius_i`, `radius_j`, `m_eff`, `reduced_radius` `[K]`, the
    mobile radii `[n_mobile]` and the scalars `[8]` (kn kt gamma_n gamma_t mu dt lx ly).

    A function of the pytrees so that `jax.vjp` of it carries the vjp kernel's cotangents back
    to the structure `jax.vjp` of the JAX law gives (`lx` and `ly` are static fields of the
    `System`: their cotangents stop here)."""
    f64 = jnp.float64
    return (position, velocity, spin, spring, lists.radius_i, lists.radius_j, lists.m_eff,
            lists.reduced_radius, system.radius[:system.n_mobile].astype(f64),
            _law_scalars(system, params, dt))


def _attributes(system, update_spring: bool) -> dict:
    return dict(periodic_y=np.int64(bool(system.periodic_y)),
                update_spring=np.int64(bool(update_spring)), pieces=np.int64(PIECES or 0),
                min_slots=np.int64(MIN_SLOTS_PER_PIECE))


def grain_forces(position, velocity, spin, spring, lists, system, params, dt,
                 update_spring: bool):
    """The kernel's `(force [n_mobile, 2], torque [n_mobile], spring [2, K])`, the same as
    `forces.grain_forces`'s JAX path (float64 only; call only where `available()`)."""
    f64 = jnp.float64
    floats = _float_inputs(position, velocity, spin, spring, lists, system, params, dt)
    # every row's radius (the kernel reads the mobile ones): a scan of steps would slice the
    # mobile radii anew at every step, a copy XLA does not hoist out of the loop
    floats = floats[:8] + (jnp.asarray(system.radius, f64),) + floats[9:]
    n_mobile = system.n_mobile
    out_types = (
        jax.ShapeDtypeStruct((n_mobile, 2), f64),
        jax.ShapeDtypeStruct((n_mobile,), f64),
        jax.ShapeDtypeStruct(spring.shape, f64),
    )
    # the springs (operand 3) are updated in place, into result 2: no copy of the scan's
    # carry at every step
    call = jax.ffi.ffi_call(TARGET, out_types, vmap_method=VMAP_METHOD,
                            input_output_aliases=_aliases({3: 2}))
    return call(*floats[:4], lists.pair_i.astype(jnp.int32), lists.pair_j.astype(jnp.int32),
                *floats[4:], **_attributes(system, update_spring))


def grain_forces_vjp(position, velocity, spin, spring, lists, system, params, dt, cotangent,
                     update_spring: bool):
    """The vjp of `grain_forces` by the native vjp kernel.

    **Arguments:** `grain_forces`'s arguments; `cotangent`: the cotangents of its outputs,
    `(force [n_mobile, 2], torque [n_mobile], spring [2, K])`.

    **Returns:** the cotangents of `(position, velocity, spin, spring, lists, system, params,
    dt)`, the same structure as `jax.vjp` of `forces.jax_grain_forces` returns (zeros, or
    float0 for integers, where the law does not depend on a leaf). Float64 only; call only
    where `available()`.
    """
    floats, back = jax.vjp(_float_inputs, position, velocity, spin, spring, lists, system,
                           params, dt)
    out_types = tuple(jax.ShapeDtypeStruct(a.shape, jnp.float64) for a in floats)
    call = jax.ffi.ffi_call(VJP_TARGET, out_types, vmap_method=VMAP_METHOD)
    g_force, g_torque, g_spring = (jnp.asarray(c, jnp.float64) for c in cotangent)
    g_floats = call(*floats[:4], lists.pair_i.astype(jnp.int32),
                    lists.pair_j.astype(jnp.int32), *floats[4:], g_force, g_torque, g_spring,
                    **_attributes(system, update_spring),
                    dense_percent=np.int64(VJP_DENSE_PERCENT))
    return back(tuple(g_floats))


def half_list(position, system, skin, capacity: int):
    """The grain half list at `position` `[N, 2]`: `(pair_i [capacity], pair_j [capacity],
    count [])`, pairs `j < i` within `r_i + r_j + skin` in order of `i` (wall-wall and
    same-dumbbell pairs excluded), `N` in empty slots; `count` is the number of pairs found, so
    `count > capacity` means some did not fit. The pairs jax-md's list gives after
    `neighbors._within_pair_cutoff` (float64 only; call only where `available()`).

    The list is piecewise constant in the positions: no gradient flows through it.
    """
    f64 = jnp.float64
    position = jax.lax.stop_gradient(position)
    radius = jax.lax.stop_gradient(system.radius).astype(f64)
    cell_size = 2.0 * jnp.max(radius) + skin
    scalars = jnp.stack([jnp.asarray(v, f64) for v in (
        system.lx, system.ly, system.y_low, skin, cell_size)])
    out_types = (
        jax.ShapeDtypeStruct((capacity,), jnp.int32),
        jax.ShapeDtypeStruct((capacity,), jnp.int32),
        jax.ShapeDtypeStruct((), jnp.int32),
    )
    call = jax.ffi.ffi_call(HALF_LIST_TARGET, out_types, vmap_method=VMAP_METHOD)
    return call(position, radius, jax.lax.stop_gradient(scalars),
                n_disks=np.int64(system.n_disks), n_mobile=np.int64(system.n_mobile),
                periodic_y=np.int64(bool(system.periodic_y)), pieces=np.int64(PIECES or 0),
                min_rows=np.int64(MIN_ROWS_PER_PIECE))


def spring_slots(old_i, old_j, new_i, new_j, n: int):
    """Where each pair of a new half list was in an old one: `[K1]` int32, the old slot holding
    the pair of new slot k, or -1 where none does (or slot k holds no pair). `old_i, old_j`
    `[K0]` and `new_i, new_j` `[K1]` are particle indices, `n` (the particle count) in empty
    slots. The matching of `neighbors.carry_springs` (call only where `available()`)."""
    i32 = jnp.int32
    call = jax.ffi.ffi_call(SPRING_SLOTS_TARGET, jax.ShapeDtypeStruct(new_i.shape, i32),
                            vmap_method=VMAP_METHOD)
    return call(*(jax.lax.stop_gradient(a).astype(i32) for a in (old_i, old_j, new_i, new_j)),
                n=np.int64(n))


def _step_attributes() -> dict:
    return dict(pieces=np.int64(PIECES or 0), min_rows=np.int64(MIN_ROWS_PER_STEP_PIECE))


def _like(*arrays):
    """float64 results of the arrays' shapes."""
    return tuple(jax.ShapeDtypeStruct(a.shape, jnp.float64) for a in arrays)


def _kick_scalars(dt, viscous):
    """The kick's `[2]` scalars: dt and the damping rate."""
    return jnp.stack([jnp.asarray(dt, jnp.float64), jnp.asarray(viscous, jnp.float64)])


def drift(position, velocity, spin, force, torque, body_position, orientation, body_velocity,
          body_spin, body_force, body_torque, mass, inertia, body_mass, body_inertia,
          lobe_offset, dt):
    """The first half of a velocity-Verlet step by the native kernel (`integrate.cc`): the
    same as `integrate.jax_drift` (its arguments and results; float64 only; call only where
    `available()`)."""
    out_types = _like(position, velocity, spin, body_position, orientation, body_velocity,
                      body_spin)
    # the state is updated in place (position, velocity, spin and the bodies' position,
    # orientation, velocity and spin into results 0-6): no copy of the scan's carry
    call = jax.ffi.ffi_call(DRIFT_TARGET, out_types, vmap_method=VMAP_METHOD,
                            input_output_aliases=_aliases(
                                {0: 0, 1: 1, 2: 2, 5: 3, 6: 4, 7: 5, 8: 6}))
    return call(position, velocity, spin, force, torque, body_position, orientation,
                body_velocity, body_spin, body_force, body_torque, mass, inertia, body_mass,
                body_inertia, lobe_offset, jnp.asarray(dt, jnp.float64), **_step_attributes())


def kick(force, torque, velocity, spin, orientation, body_velocity, body_spin, mass, inertia,
         body_mass, body_inertia, lobe_offset, dt, viscous):
    """The second half of a velocity-Verlet step by the native kernel (`integrate.cc`): the
    same as `integrate.jax_kick` (its arguments and results; float64 only; call only where
    `available()`)."""
    # the stored forces have the shapes of the velocities: (force, torque, body_force,
    # body_torque, velocity, spin, body_velocity, body_spin)
    out_types = _like(*(velocity, spin, body_velocity, body_spin) * 2)
    # the velocities and spins (operands 2, 3, 5, 6) are updated in place, into results 4-7
    call = jax.ffi.ffi_call(KICK_TARGET, out_types, vmap_method=VMAP_METHOD,
                            input_output_aliases=_aliases({2: 4, 3: 5, 5: 6, 6: 7}))
    return call(force, torque, velocity, spin, orientation, body_velocity, body_spin, mass,
                inertia, body_mass, body_inertia, lobe_offset, _kick_scalars(dt, viscous),
                **_step_attributes())


def intruder_forces(position, velocity, spin, spring, intruder, lists, system, params, dt,
                    update_spring: bool, grain_force, grain_torque):
    """The intruder's contacts by the native kernel (`hertz_pairs.cc`): the same as
    `intruder.intruder_forces`'s JAX path with the grain accumulators given, to rounding:
    `(grain_force [n_mobile, 2], grain_torque [n_mobile], intruder_force [2], spring [C, 2])`
    (float64 only; call only where `available()`; no gradient: `intruder.intruder_forces`
    differentiates the JAX path)."""
    f64 = jnp.float64
    scalars = _law_scalars(system, params, dt)
    body = jnp.concatenate([jnp.asarray(intruder.position, f64),
                            jnp.asarray(intruder.velocity, f64),
                            jnp.asarray(system.intruder_radius, f64)[None]])
    out_types = _like(grain_force, grain_torque) + (
        jax.ShapeDtypeStruct((2,), f64), jax.ShapeDtypeStruct(spring.shape, f64))
    # the grain forces and torques (operands 0, 1) are added to in place
    call = jax.ffi.ffi_call(INTRUDER_TARGET, out_types, vmap_method=VMAP_METHOD,
                            input_output_aliases=_aliases({0: 0, 1: 1}))
    return call(grain_force, grain_torque, position, velocity, spin,
                jnp.asarray(system.radius, f64), spring,
                lists.intruder_neighbors.astype(jnp.int32), lists.intruder_m_eff, body,
                scalars, periodic_y=np.int64(bool(system.periodic_y)),
                update_spring=np.int64(bool(update_spring)))


def max_displacement_sq(position, reference, intruder_position, intruder_reference):
    """The largest squared displacement of a mobile row (`position[:n_mobile]` `[N, 2]`
    against `reference` `[n_mobile, 2]`) or of the intruder (`[2]` each) by the native kernel
    (`integrate.cc`): `[]`, `neighbors.max_displacement_sq`'s JAX value to an ulp (XLA fuses
    some sums of two squares into multiply-adds), NaN where it is NaN (float64 only; call
    only where `available()`). Information for the rebuild decision: no gradient flows
    through it."""
    arrays = (position, reference, intruder_position, intruder_reference)
    call = jax.ffi.ffi_call(DISPLACEMENT_TARGET,
                            jax.ShapeDtypeStruct(position.shape[:-2], jnp.float64),
                            vmap_method=VMAP_METHOD)
    return call(*(jax.lax.stop_gradient(a) for a in arrays), pieces=np.int64(PIECES or 0),
                min_rows=np.int64(MIN_ROWS_PER_CHECK_PIECE))


def _in_dtypes(primals, cotangents):
    """Each cotangent in its primal's dtype (the kernels compute in float64; a float32 dt or
    constant beside a float64 state gets a float32 cotangent, as `jax.vjp` gives it)."""
    return tuple(c.astype(jnp.result_type(p)) for p, c in zip(primals, cotangents, strict=True))


def drift_vjp(primals, cotangent):
    """The vjp of `drift` by the native kernel (`integrate_vjp.cc`): the cotangents of all of
    `drift`'s arguments (a tuple in their order) from `cotangent`, the cotangents of its
    results; the same as `jax.vjp(integrate.jax_drift, *primals)[1](cotangent)` to rounding
    (float64 only; call only where `available()`)."""
    (position, velocity, spin, force, torque, body_position, orientation, body_velocity,
     body_spin, body_force, body_torque, mass, inertia, body_mass, body_inertia, lobe_offset,
     dt) = primals
    f64 = jnp.float64
    dt = jnp.asarray(dt, f64)
    rows = jax.ShapeDtypeStruct(mass.shape[:-1] + (mass.shape[-1] + body_mass.shape[-1],), f64)
    out_types = (*_like(position, velocity, spin, force, torque, body_position, orientation,
                        body_velocity, body_spin, body_force, body_torque, mass, inertia,
                        body_mass, body_inertia, lobe_offset), rows)
    call = jax.ffi.ffi_call(DRIFT_VJP_TARGET, out_types, vmap_method=VMAP_METHOD)
    *cotangents, per_row = call(
        velocity, spin, force, torque, orientation, body_velocity, body_spin, body_force,
        body_torque, mass, inertia, body_mass, body_inertia, lobe_offset, dt,
        *(jnp.asarray(c, f64) for c in cotangent), **_step_attributes())
    return _in_dtypes(primals, (*cotangents, jnp.sum(per_row, axis=-1)))


def kick_vjp(primals, cotangent):
    """The vjp of `kick` by the native kernel (`integrate_vjp.cc`): the cotangents of all of
    `kick`'s arguments (a tuple in their order) from `cotangent`, the cotangents of its
    results; the same as `jax.vjp(integrate.jax_kick, *primals)[1](cotangent)` to rounding
    (float64 only; call only where `available()`)."""
    (force, torque, velocity, spin, orientation, body_velocity, body_spin, mass, inertia,
     body_mass, body_inertia, lobe_offset, dt, viscous) = primals
    f64 = jnp.float64
    scalars = _kick_scalars(dt, viscous)
    rows = jax.ShapeDtypeStruct(
        mass.shape[:-1] + (mass.shape[-1] + body_mass.shape[-1], 2), f64)
    out_types = (*_like(force, torque, velocity, spin, orientation, body_velocity, body_spin,
                        mass, inertia, body_mass, body_inertia, lobe_offset), rows)
    call = jax.ffi.ffi_call(KICK_VJP_TARGET, out_types, vmap_method=VMAP_METHOD)
    *cotangents, per_row = call(
        force, torque, velocity, spin, orientation, body_velocity, body_spin, mass, inertia,
        body_mass, body_inertia, lobe_offset, scalars,
        *(jnp.asarray(c, f64) for c in cotangent), **_step_attributes())
    c_scalars = jnp.sum(per_row, axis=-2)
    return _in_dtypes(primals, (*cotangents, c_scalars[..., 0], c_scalars[..., 1]))
