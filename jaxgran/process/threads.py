"""How many CPU cores XLA's CPU runtime uses: the process's CPU affinity, set before JAX makes
its CPU backend.

XLA sizes its thread pool from the cores the process may run on when the backend is created
(the first computation), and there is no other switch for it (jax-ml/jax#1539: "setting the
task affinity map is the correct way to limit JAX's CPU usage"). The native kernels split
their work over that pool (`core/native.py`); below `SINGLE_CORE_BELOW` atoms the second core
gave nothing on this project's 2-core CPU (benchmarks/RESULTS.md, "A parallel native step"),
so two one-core runs side by side then do twice the work of one two-core run. (There the
steps run on one thread while the process keeps its cores for XLA's compiler: `choose_for`.)

`JAXGRAN_CPU_THREADS=N` in the environment, read by `jaxgran.setup()` (which the command calls
before anything is computed; a script calls it first), restricts the process to N of its
allowed cores, the first ones no other jaxgran process has claimed (`_claim_cores`), so that
runs started side by side get a core each: `JAXGRAN_CPU_THREADS=1 jaxgran run config.toml`.
Without it the command chooses by the system's size (`choose_for`).

Where the native kernels run on two or more cores, XLA's CPU runtime gets one thread and the
kernels a team of their own (`start_cpu_runtime`): XLA's program then stays on one thread
instead of moving between the pool's threads (each move costs the core's cache), and each
kernel splits its work between that thread and the team's helpers. `JAXGRAN_CPU_POOL=xla`
keeps XLA's pool for everything, as before (the kernels split over it).
"""

from __future__ import annotations

import os

ENVIRONMENT_VARIABLE = "JAXGRAN_CPU_THREADS"
#: whether this OS lets a process read and set its CPU affinity (Linux). Elsewhere (macOS,
#: Windows) every core counts as allowed, and the core settings cannot restrict XLA's pool:
#: they are then refused with a warning, not applied
HAS_AFFINITY = hasattr(os, "sched_getaffinity") and hasattr(os, "sched_setaffinity")


def allowed_cores() -> list[int]:
    """The cores this process may run on: its CPU affinity where the OS has one, else every
    core of the machine."""
    if HAS_AFFINITY:
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


def _no_affinity(setting: str) -> None:
    import sys
    import warnings

    warnings.warn(f"{setting}: this system ({sys.platform}) has no CPU affinity to restrict; "
                  "XLA's CPU runtime uses every core", stacklevel=3)


#: the cores this process could use when jaxgran was imported (before any restriction): the
#: cores a sweep hands out to the processes it starts side by side, one each
STARTING_CORES = tuple(allowed_cores())


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge._backends)
    except (ImportError, AttributeError):  # a JAX without the private registry: assume not
        return False


def limit_cpu_threads(n: int, source: str = "cpu_threads") -> None:
    """Restrict this process (and so XLA's CPU thread pool) to `n` of its allowed cores.

    **Arguments:** `n`, from 1 to the number of cores the process may use; `source` names the
    setting in error messages.

    Raises `ValueError` for an `n` out of range and `RuntimeError` when JAX's CPU backend
    already exists (its pool is sized; the limit would not apply to it).
    """
    allowed = allowed_cores()
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= len(allowed):
        raise ValueError(f"{source} must be an integer from 1 to {len(allowed)} (the cores "
                         f"this process may use), got {n!r}")
    if not HAS_AFFINITY:
        if n < len(allowed):
            _no_affinity(f"{source} = {n}")
        return
    if _backend_started():
        if len(allowed) == n:
            return
        raise RuntimeError(f"{source} = {n} comes too late: JAX has already made its CPU "
                           "backend with a thread pool for every core; set it before the "
                           "first computation")
    os.sched_setaffinity(0, set(_claim_cores(allowed, n)))


#: open lock files of the cores this process claimed (held until it exits)
_CLAIMED: list = []

#: below this many atoms a second core gains nothing on the 2-core CPUs this project measured
#: (benchmarks/RESULTS.md, "a parallel native step": with the pair kernels split over the
#: threads, 1 949 and 4 053 atoms took as long a step on two cores as on one, 8 132 took
#: less on two): below it the second core is better spent on a second run. XLA's own part of the
#: step does not gain from the second core at these sizes; the kernels do once the pair list
#: is long enough to split (`native.MIN_SLOTS_PER_PIECE`)
SINGLE_CORE_BELOW = 6_000
#: how this process's thread count was chosen (a run's summary.json records it)
CHOICE = "every allowed core (default)"
#: `JAXGRAN_CPU_POOL`: `team` (the default: XLA on one thread, the kernels on jaxgran's team of
#: helpers over the other cores) or `xla` (XLA's pool for all, the kernels split over it)
POOL_VARIABLE = "JAXGRAN_CPU_POOL"
POOLS = ("team", "xla")
#: what runs on the cores (a run's summary.json records it): set by `start_cpu_runtime`
RUNTIME = "XLA's thread pool (not set up)"


def choose_for(n_atoms: int) -> str:
    """The fast thread count for a run of `n_atoms`, when nothing else chose one: below
    `SINGLE_CORE_BELOW` atoms the steps on one thread (`start_cpu_runtime(one_thread=True)`:
    XLA's pool of one thread, no team; the process keeps its cores, which XLA's compiler
    uses, so a first run compiles faster: benchmarks/RESULTS.md), else every allowed core.
    Nothing changes where `JAXGRAN_CPU_THREADS` or `JAXGRAN_CPU_LIST` was given, or where
    JAX's CPU backend exists already (its pool is sized).

    **Returns:** how the count was chosen (also `CHOICE`)."""
    global CHOICE
    if os.environ.get(ENVIRONMENT_VARIABLE, "").strip() or \
            os.environ.get("JAXGRAN_CPU_LIST", "").strip() or _backend_started():
        start_cpu_runtime()
        return CHOICE
    if n_atoms < SINGLE_CORE_BELOW and len(allowed_cores()) > 1:
        CHOICE = (f"one core: {n_atoms} atoms, fewer than {SINGLE_CORE_BELOW} (automatic; "
                  "the steps on one thread, the compilation on every allowed core)")
        start_cpu_runtime(one_thread=True)
        return CHOICE
    CHOICE = f"every allowed core: {n_atoms} atoms (automatic)"
    start_cpu_runtime()
    return CHOICE


#: the native library's `available()` and `start_team(helpers)`, given by `core.native` when
#: it is imported (`register_native_team`: this layer imports none above it); None: no team
_NATIVE_TEAM = None


def register_native_team(available, start_team) -> None:
    """Called by `core.native` at import: how `start_cpu_runtime` asks whether the native
    kernels are in use (`available()`) and starts their team (`start_team(helpers)`)."""
    global _NATIVE_TEAM
    _NATIVE_TEAM = (available, start_team)


def pool_setting() -> str:
    """`JAXGRAN_CPU_POOL` (default `team`); `ValueError` naming it for another value."""
    from .environment import choice

    return choice(POOL_VARIABLE, POOLS, "team")


def start_cpu_runtime(one_thread: bool = False) -> str:
    """Make JAX's CPU backend now, for the cores this process may use: where the native
    kernels are in use and there are two or more cores (and `JAXGRAN_CPU_POOL` is not `xla`),
    XLA's pool gets a single thread and the kernels a team of one helper per other core
    (`core.native.start_team`, registered by `register_native_team`); else XLA's pool gets
    every core, as JAX would make it. With `one_thread` (`choose_for`'s small systems), XLA's
    pool gets a single thread and the kernels no team, whatever the pool setting: the steps
    run on one thread, while the process keeps its cores for XLA's compiler, which splits a
    program's compilation over the cores the compiling thread may use. Nothing changes where
    the backend exists already. Call it once the thread count is final (after
    `limit_cpu_threads` or `choose_for`): `setup()` and the command do.

    XLA sizes its pool from the calling thread's CPU affinity when the backend is made, so
    the backend is made with this thread restricted to one core; every thread started
    meanwhile (XLA's, and a GPU runtime's where there is one) then gets all the cores back.

    **Returns:** what runs where (also `RUNTIME`).
    """
    global RUNTIME
    if _backend_started():
        return RUNTIME
    import jax

    pool = pool_setting()  # (a bad value is refused whatever the cores)
    cores = allowed_cores()
    if len(cores) < 2 or not HAS_AFFINITY or not os.path.isdir("/proc/self/task") or (
            not one_thread and (
            pool == "xla" or _NATIVE_TEAM is None or not _NATIVE_TEAM[0]())):
        jax.devices()
        RUNTIME = f"XLA's thread pool: {len(cores)} thread(s)"
        return RUNTIME
    _backend_on_one_core(cores)
    if one_thread:
        RUNTIME = (f"XLA on one thread and the native kernels on it (no team); the "
                   f"compilation on {len(cores)} cores")
        return RUNTIME
    helpers = _NATIVE_TEAM[1](len(cores) - 1)
    if helpers == 0:  # (no thread could be started)
        RUNTIME = "XLA on one thread; the native kernels on it alone (no helper could start)"
    else:
        RUNTIME = (f"XLA on one thread; the native kernels on {helpers + 1} threads (the XLA "
                   f"thread and {helpers} helper(s))")
    return RUNTIME


def _backend_on_one_core(cores: list[int]) -> None:
    """Make JAX's CPU backend with this thread on `cores[0]` alone (XLA then sizes its pool to
    one thread), then give it and every thread started meanwhile all of `cores` back."""
    import jax

    tasks = set(os.listdir("/proc/self/task"))
    os.sched_setaffinity(0, {cores[0]})
    try:
        jax.devices()  # XLA sizes its pool from the one core
    finally:
        os.sched_setaffinity(0, set(cores))
        for task in set(os.listdir("/proc/self/task")) - tasks:
            try:
                os.sched_setaffinity(int(task), set(cores))
            except OSError:  # a thread that ended meanwhile
                pass


def _core_lock_folder():
    from pathlib import Path

    base = os.environ.get("JAXGRAN_CACHE_DIR", "").strip()
    root = Path(base).expanduser() if base else Path.home() / ".cache" / "jaxgran"
    return root / "cores"


def _claim_cores(allowed: list[int], n: int) -> list[int]:
    """`n` of the `allowed` cores, preferring those no other jaxgran process has claimed.

    Each core has a lock file (`~/.cache/jaxgran/cores/cpuK.lock`, or under
    `$JAXGRAN_CACHE_DIR`); a process takes the first free ones (`fcntl.flock`, held until it
    exits, even killed), so that runs started side by side with `JAXGRAN_CPU_THREADS=1` land
    on different cores instead of all on the first. Cores beyond the free ones are taken in
    order; where the folder cannot be written, the first `n` allowed cores.
    """
    import fcntl

    try:
        folder = _core_lock_folder()
        folder.mkdir(parents=True, exist_ok=True)
    except (OSError, RuntimeError):  # RuntimeError: no home folder to be found
        return allowed[:n]
    chosen = []
    for core in allowed:
        if len(chosen) == n:
            break
        try:
            fh = open(folder / f"cpu{core}.lock", "w")  # noqa: SIM115 - held for life
        except OSError:
            continue
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # held by another process, or no locks here (ENOLCK on NFS)
            fh.close()
            continue
        _CLAIMED.append(fh)
        chosen.append(core)
    chosen += [c for c in allowed if c not in chosen][: n - len(chosen)]
    return sorted(chosen)


def _die_with_parent() -> None:
    """`JAXGRAN_PARENT_PID` (set by a sweep for the member processes it starts): end this
    process when that parent ends (Linux `PR_SET_PDEATHSIG`; elsewhere nothing)."""
    value = os.environ.get("JAXGRAN_PARENT_PID", "").strip()
    if not value:
        return
    import ctypes
    import signal

    try:
        ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if str(os.getppid()) != value:  # the parent ended before the call took effect
        os.kill(os.getpid(), signal.SIGTERM)


def _cpu_list() -> None:
    """`JAXGRAN_CPU_LIST=0,2`: run on exactly these cores (a sweep gives each member its own)."""
    value = os.environ.get("JAXGRAN_CPU_LIST", "").strip()
    if not value:
        return
    # a process may widen its affinity within its cgroup (a sweep's members start from the
    # sweep's own, perhaps narrowed, set): the kernel says which cores exist for it
    try:
        cores = {int(v) for v in value.split(",")}
    except ValueError:
        cores = set()
    if not cores or not cores <= set(range(os.cpu_count() or 1)):
        raise ValueError(f"JAXGRAN_CPU_LIST must be a comma-separated list of cores of this "
                         f"machine (0 to {os.cpu_count() - 1}), got {value!r}")
    if not HAS_AFFINITY:
        _no_affinity(f"JAXGRAN_CPU_LIST = {value}")
        return
    if _backend_started() and cores != os.sched_getaffinity(0):
        # XLA's pool was sized already: narrowing the affinity now would not resize it
        raise RuntimeError(f"JAXGRAN_CPU_LIST = {value} comes too late: JAX has already made "
                           "its CPU backend; set it before the first computation")
    try:
        os.sched_setaffinity(0, cores)
    except OSError:
        raise ValueError(f"JAXGRAN_CPU_LIST must be a comma-separated list of cores of this "
                         f"machine (0 to {os.cpu_count() - 1}), got {value!r}") from None


def from_environment() -> None:
    """Apply `JAXGRAN_PARENT_PID`, `JAXGRAN_CPU_LIST` and `JAXGRAN_CPU_THREADS` if set."""
    global CHOICE
    _die_with_parent()
    _cpu_list()
    if os.environ.get("JAXGRAN_CPU_LIST", "").strip():
        CHOICE = f"JAXGRAN_CPU_LIST={os.environ['JAXGRAN_CPU_LIST'].strip()}"
    value = os.environ.get(ENVIRONMENT_VARIABLE, "").strip()
    if not value:
        return
    CHOICE = f"{ENVIRONMENT_VARIABLE}={value}"
    try:
        n = int(value)
    except ValueError:
        n = value
    limit_cpu_threads(n, ENVIRONMENT_VARIABLE)
