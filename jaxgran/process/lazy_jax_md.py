"""jax-md without its package `__init__` until something else asks for it.

jaxgran uses only `jax_md.partition` (neighbor lists), but `import jax_md.partition` first
runs `jax_md/__init__.py`, which imports every jax-md module: `jax_md.nn` (e3nn_jax, scipy)
and `jax_md.rigid_body`, which runs JAX computations at import. That was most of a short
run's start-up (`benchmarks/RESULTS.md`, "Start-up"). `install()` puts a placeholder package
`jax_md` in `sys.modules` (the real package's folder as its path, so `jax_md.partition` and
its few imports load as usual); a submodule asked for by name (`jax_md.energy`, `from jax_md
import simulate`) is imported then, and any other name of `jax_md` runs the real `__init__`
into the placeholder, so code that uses jax-md itself sees the whole package. Where jax-md is
imported already, nothing is done.
"""

from __future__ import annotations

import importlib.util
import sys
import types


def _load_real_init(module: types.ModuleType) -> None:
    """Run jax-md's own `__init__.py` in the placeholder (once)."""
    if module.__dict__.pop("__getattr__", None) is None:
        return  # already run
    with open(module.__file__, encoding="utf-8") as fh:
        code = compile(fh.read(), module.__file__, "exec")
    exec(code, module.__dict__)  # noqa: S102 - the installed package's own __init__


def install() -> None:
    """Put the placeholder `jax_md` in `sys.modules`, unless jax-md is imported already."""
    if "jax_md" in sys.modules:
        return
    spec = importlib.util.find_spec("jax_md")
    if spec is None or not spec.submodule_search_locations or not spec.origin:
        return
    module = types.ModuleType("jax_md", "jax-md (its __init__ runs on first use)")
    module.__spec__ = spec
    module.__file__ = spec.origin
    module.__path__ = list(spec.submodule_search_locations)
    module.__package__ = "jax_md"

    def __getattr__(name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        # a submodule (`jax_md.energy`, and `from jax_md import partition`, which asks with
        # hasattr first): import just that one, as the real __init__ would have
        if importlib.util.find_spec(f"jax_md.{name}") is not None:
            return importlib.import_module(f"jax_md.{name}")
        _load_real_init(module)  # anything else: the whole package, as if imported normally
        return getattr(module, name)

    module.__getattr__ = __getattr__
    sys.modules["jax_md"] = module
