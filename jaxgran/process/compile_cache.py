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

Two things to know: the folder is not size-limited (JAX limits it only with the `filelock`
package installed; a few MB per configuration run, delete the folder at any time), and an
entry cut short by a process killed while writing it is never rewritten: JAX then warns
("Error reading persistent compilation cache entry") and compiles that program anew each
time, which costs time, never results. Deleting the folder clears both. Once jaxgran is
imported the cache holds the process's other JAX programs too.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

ENVIRONMENT_VARIABLE = "JAXGRAN_COMPILATION_CACHE"
_OFF = ("off", "0", "none", "false", "no")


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
    return folder
