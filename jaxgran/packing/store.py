"""A store of packings on disk, keyed by everything that decides them, so that a sweep never
builds the same packing twice.

A packing is decided by the `[system]` and `[grains]` tables, the intruder's diameter, the
contact law's stiffness and damping (the compression runs with them), the packing protocol's
knobs in `[packing]` (not `file`, `store` or `retries`, which do not change
the result) and the packing code's version (`PACKING_VERSION`, raised whenever the
algorithm changes what it produces). The key is the SHA-256 of those values as canonical JSON;
they are a `PackingSpec`'s (`spec.py`), laid out as the config tables they come from.
Each entry is two files in the store folder, written atomically:

- `<key>.data`: the packing as a LAMMPS data file (docs/model.md, LAMMPS atoms), readable by
  LAMMPS and jaxgran;
- `<key>.json`: the parameters, the requested and the used seed (a retry uses the next seed),
  the code versions, the protocol's report and the homogeneity check.

While one is being made, `<key>.seed<N>.partial/` holds its compression's checkpoint
(`compression.compress`; docs/packing.md, "The store").
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from ..io import atomic
from ..io.lammps_data import AtomData, read_data, write_data
from .spec import PackingSpec, as_spec

#: raise when the packing algorithms change what they produce for the same parameters
PACKING_VERSION = 2


def packing_parameters(spec: PackingSpec | dict) -> dict:
    """The values that decide a packing.

    **Arguments:** `spec`: a `PackingSpec`, or a resolved config dict (converted).

    **Returns:** the dict whose canonical JSON is hashed into the key (and kept in the record).
    """
    return dict(as_spec(spec).key_parameters(), packing_version=PACKING_VERSION)


def packing_key(spec: PackingSpec | dict) -> str:
    """The store key of a packing: 24 hex digits of the SHA-256 of `packing_parameters`.

    **Arguments:** `spec`: a `PackingSpec`, or a resolved config dict (converted).
    """
    text = json.dumps(packing_parameters(spec), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def store_folder(spec: PackingSpec | dict) -> Path | None:
    """The store folder of a spec or config (None when the store is disabled)."""
    folder = as_spec(spec).store or os.environ.get("JAXGRAN_PACKING_STORE", "")
    if folder.lower() == "none":
        return None
    if not folder:
        folder = Path.home() / ".cache" / "jaxgran" / "packings"
    return Path(folder).expanduser()


def lookup(spec: PackingSpec | dict) -> tuple[AtomData, dict] | None:
    """The stored packing of a spec (or config) and its record, or None."""
    spec = as_spec(spec)
    folder = store_folder(spec)
    if folder is None:
        return None
    key = packing_key(spec)
    data, record = folder / f"{key}.data", folder / f"{key}.json"
    if not (data.exists() and record.exists()):
        return None
    meta = json.loads(record.read_text())
    if meta.get("parameters") != json.loads(json.dumps(packing_parameters(spec))):
        return None  # a hash collision or a hand-edited record: do not trust it
    return read_data(data), meta


def save(spec: PackingSpec | dict, atoms: AtomData, record: dict) -> Path | None:
    """Store a packing with its record. **Returns:** the data file's path (None: disabled)."""
    spec = as_spec(spec)
    folder = store_folder(spec)
    if folder is None:
        return None
    folder.mkdir(parents=True, exist_ok=True)
    key = packing_key(spec)
    data = folder / f"{key}.data"
    write_data(data, atoms, areal_density=spec.areal_density,
               title=f"jaxgran packing {key}")
    meta = dict(record, key=key, parameters=packing_parameters(spec))
    # unique temporary names (io.atomic): workers of a sweep may store one packing at once
    atomic.write_text(folder / f"{key}.json",
                      json.dumps(meta, indent=2, sort_keys=True, default=_plain))
    return data


def _plain(value):
    """JSON for numpy scalars and arrays in records."""
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")
