"""The flat module names of jaxgran before its subpackages (`jaxgran.simulation`,
`jaxgran.sweeps`, ...), kept working for users' scripts and notebooks: importing an old name
gives the very module object of its new place (so `monkeypatch.setattr`, `functools.cache`
and compiled functions are shared, not copied)."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys

#: old name -> new name, under `jaxgran.`
ALIASES = {
    **{m: f"core.{m}" for m in ("state", "contact", "bodies", "intruder", "forces", "native",
                                "neighbors", "integrate", "observables")},
    **{m: f"engine.{m}" for m in ("simulation", "batch", "gradients")},
    **{m: f"analysis.{m}" for m in ("angular", "stress", "stress_profile", "coarse_graining")},
    "contacts": "analysis.sampled_contacts",
    **{m: f"io.{m}" for m in ("lammps_data", "systems", "trajectory")},
    "lammps": "io.lammps_run",
    **{m: f"packing.{m}" for m in ("compression", "homogeneity", "store")},
    "figures": "report.figures",
    "plots": "report.packing_picture",
    **{m: f"study.{m}" for m in ("config", "experiment", "sensitivity", "inputs")},
    "sweeps": "study.scans",
    "threads": "process.threads",
    "compile_cache": "process.compile_cache",
}


class _AliasFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds `jaxgran.<old>` and loads it as the module `jaxgran.<new>`."""

    def find_spec(self, fullname, path=None, target=None):
        package, _, name = fullname.partition(".")
        if package == "jaxgran" and name in ALIASES:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        module = importlib.import_module("jaxgran." + ALIASES[spec.name.partition(".")[2]])
        # the import machinery sets the alias's spec on the module it is given; keep the
        # real one to put back (relative imports and reload read it)
        self._real_spec = getattr(self, "_real_spec", {})
        self._real_spec[module.__name__] = module.__spec__
        return module

    def exec_module(self, module):
        # already executed under its real name: only undo what the machinery overwrote
        real = self._real_spec.get(module.__name__)
        if real is not None:
            module.__spec__ = real
            module.__loader__ = real.loader
            module.__package__ = real.parent


def install() -> None:
    """Put the alias finder on `sys.meta_path` (once)."""
    if not any(isinstance(f, _AliasFinder) for f in sys.meta_path):
        sys.meta_path.append(_AliasFinder())
