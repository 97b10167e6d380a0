"""A store of packings on disk, keyed by everything that decides them, so that a sweep never
builds the same packing twice.

A packing is decided by the `[system]` and `[grains]` tables, the intruder's diameter, the
contact law's stiffness and damping (the compression runs with them), the packing protocol's
knobs in `[packing]` (not `file`, `store` or `retries`, which do not change
the result) and the packing code's version (`PACKING_VERSION`, raised whenever the
algorithm changes what it produces). The key is the SHA-256 of those values as canonical JSON.
Each entry is two files in the store folder, written atomically:

- `<key>.data`: the packing as a LAMMPS data file (docs/model.md, LAMMPS atoms), readable by
  LAMMPS and jaxgran;
- `<key>.json`: the parameters, the requested and the used seed (a retry uses the next seed),
  the code versions, the protocol's report and the homogeneity check.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from ..io import atomic
from ..io.lammps_data import AtomData, read_data, write_data

#: raise when the packing algorithms change what they produce for the same parameters
PACKING_VERSION = 2

#: `[packing]` keys that do not change the packing made
_NOT_IN_KEY = ("file", "store", "retries")


def packing_parameters(config: dict) -> dict:
    """The values of a resolved config that decide its packing."""
    return {
        "system": dict(config["system"]),
        "grains": dict(config["grains"]),
        "intruder_diameter": config["intruder"]["diameter"],
        # the compression and relaxation run with the contact law's stiffness and damping
        "contact": {k: config["contact"][k] for k in ("kn", "kt", "gamma_n", "gamma_t")},
        "packing": {k: v for k, v in config["packing"].items() if k not in _NOT_IN_KEY},
        "packing_version": PACKING_VERSION,
    }


def packing_key(config: dict) -> str:
    text = json.dumps(packing_parameters(config), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def store_folder(config: dict) -> Path | None:
    """The store folder of a config (None when the store is disabled)."""
    folder = config["packing"]["store"] or os.environ.get("JAXGRAN_PACKING_STORE", "")
    if folder.lower() == "none":
        return None
    if not folder:
        folder = Path.home() / ".cache" / "jaxgran" / "packings"
    return Path(folder).expanduser()


def lookup(config: dict) -> tuple[AtomData, dict] | None:
    """The stored packing of a config and its record, or None."""
    folder = store_folder(config)
    if folder is None:
        return None
    key = packing_key(config)
    data, record = folder / f"{key}.data", folder / f"{key}.json"
    if not (data.exists() and record.exists()):
        return None
    meta = json.loads(record.read_text())
    if meta.get("parameters") != json.loads(json.dumps(packing_parameters(config))):
        return None  # a hash collision or a hand-edited record: do not trust it
    return read_data(data), meta


def save(config: dict, atoms: AtomData, record: dict) -> Path | None:
    """Store a packing with its record. **Returns:** the data file's path (None: disabled)."""
    folder = store_folder(config)
    if folder is None:
        return None
    folder.mkdir(parents=True, exist_ok=True)
    key = packing_key(config)
    data = folder / f"{key}.data"
    write_data(data, atoms, areal_density=config["grains"]["areal_density"],
               title=f"jaxgran packing {key}")
    meta = dict(record, key=key, parameters=packing_parameters(config))
    # unique temporary names (io.atomic): workers of a sweep may store one packing at once
    atomic.write_text(folder / f"{key}.json",
                      json.dumps(meta, indent=2, sort_keys=True, default=_plain))
    return data


def _plain(value):
    """JSON for numpy scalars and arrays in records."""
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")
