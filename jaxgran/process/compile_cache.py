"""JAX's persistent compilation cache, on by default, so that a second process reuses what a
first one compiled (a short `jaxgran run`, a scan member, a test) instead of compiling again.

Set when jaxgran is imported, before jax-md (whose import runs JAX's first computations):

- `JAXGRAN_COMPILATION_CACHE` unset or empty: the cache is the folder `xla` inside jaxgran's
  cache folder (`$JAXGRAN_CACHE_DIR`, else `~/.cache/jaxgran`; the native kernels' folder);
- a path: that folder;
- `off` (or `0`, `none`): no persistent cache.

A cache folder that the user already gave JAX (`jax_compilation_cache_dir`, or the
`JAX_COMPILATION_CACHE_DIR` variable) is left as it is. Every compilation is cached, however
short (JAX's default keeps only those above a second, and jaxgran's chunks are often
shorter). An executable loaded from the cache is the one that was compiled, so results are
bit-identical with and without it (tested). JAX keys entries by the program, the jax and
jaxlib versions and the machine, so a cache shared between versions or machines is safe.

The folder is not size-limited by default (a few MB go in per configuration run; delete it
at any time). `JAXGRAN_COMPILATION_CACHE_MAX_MB=N` asks JAX to keep it under N MB, evicting
the least recently used entries under a file lock (the `filelock` package, a dependency).
Not the default, measured: JAX then scans the whole folder at every write (this project's
cache held 25 000 small entries after a few days), and an entry written while no limit was
set has no access-time file, on which JAX's eviction fails and every later write is lost
with a warning; jaxgran gives such entries their access-time file when the limit is turned
on.

One thing to know: an entry cut short by a process killed while writing it is never
rewritten: JAX then warns ("Error reading persistent compilation cache entry") and compiles
that program anew each time, which costs time, never results. Deleting the folder clears
it. Once jaxgran is imported the cache holds the process's other JAX programs too.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

ENVIRONMENT_VARIABLE = "JAXGRAN_COMPILATION_CACHE"
SIZE_VARIABLE = "JAXGRAN_COMPILATION_CACHE_MAX_MB"
#: the cache folder's default size limit: none (see the module docstring)
MAX_SIZE_BYTES = -1
_OFF = ("off", "0", "none", "false", "no")


def max_size_bytes() -> int:
    """The size limit the environment asks for, in bytes (-1: none, the default); a value
    that is not a whole number of MB is warned about, in one line, and no limit set (this runs
    at import, where an exception would be a traceback)."""
    value = os.environ.get(SIZE_VARIABLE, "").strip()
    if not value:
        return MAX_SIZE_BYTES
    try:
        mb = int(value)
    except ValueError:
        mb = None
    if mb is None or mb == 0:
        import warnings

        why = ("is not a whole number of MB (or -1 for no limit)" if mb is None else
               "would drop every entry (JAXGRAN_COMPILATION_CACHE=off turns the cache off)")
        warnings.warn(f"{SIZE_VARIABLE}={value!r} {why}; the compilation cache is left "
                      "without a limit", stacklevel=2)
        return MAX_SIZE_BYTES
    return -1 if mb < 0 else mb * 1024**2


def cache_folder() -> Path | None:
    """The folder the environment asks for (None: off)."""
    value = os.environ.get(ENVIRONMENT_VARIABLE, "").strip()
    if value.lower() in _OFF:
        return None
    if value:
        return Path(value).expanduser()
    base = os.environ.get("JAXGRAN_CACHE_DIR", "").strip()
    root = Path(base).expanduser() if base else Path.home() / ".cache" / "jaxgran"
    return root / "xla"


def from_environment() -> Path | None:
    """Turn the cache on as the environment says (see the module docstring).

    **Returns:** the folder in use, or None (off, set by the user, or not writable: a cache
    that cannot be written only costs the time it would have saved, so it is skipped)."""
    if jax.config.jax_compilation_cache_dir:
        return None  # the user's own choice
    folder = cache_folder()
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(folder, os.W_OK):
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    limit = max_size_bytes()
    if limit != -1 and _have_filelock():
        _give_access_times(folder)
        jax.config.update("jax_compilation_cache_max_size", limit)
    return folder


def _give_access_times(folder: Path) -> None:
    """An access-time file (`KEY-atime`, JAX's LRU format: 8 bytes of ns, little-endian) for
    every entry written while no limit was set, from its modification time: without one
    JAX's eviction raises on that entry and no write succeeds."""
    for entry in folder.glob("*-cache"):
        atime = entry.with_name(entry.name[: -len("-cache")] + "-atime")
        if not atime.exists():
            try:
                atime.write_bytes(entry.stat().st_mtime_ns.to_bytes(8, "little"))
            except OSError:  # evicted meanwhile by another process: the others still
                continue


def _have_filelock() -> bool:
    try:
        import filelock  # noqa: F401  (JAX's cache eviction locks the folder with it)
    except ImportError:
        return False
    return True
