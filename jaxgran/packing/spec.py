"""What the packing layer takes: `PackingSpec`, the values of a resolved config that make a
packing and say where it is stored (issue 17: a typed boundary below the study layer).

The study layer builds one spec per config (`PackingSpec.from_config`) and passes it down;
`make_packing`, `generate` and the store also take a resolved config dict and convert it.
The spec holds no defaults of its own: every value comes from the resolved config, whose
defaults are the schema's (`study/config.py`) and, for the compression's knobs, `Protocol`'s.
Values are kept as the config gives them (no `float()`): the store key is their canonical
JSON, and `1` and `1.0` are different text.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # compression imports JAX; importing the spec should stay cheap
    from .compression import Protocol

#: the `[packing]` keys that are `Protocol` fields. `Protocol.relax_chunk` (steps between two
#: kinetic-energy checks while relaxing) is deliberately not one: relaxation stops at the first
#: check below the threshold, so the chunk decides the packing, and as a key it would have to
#: enter the store key (`key_parameters`), whose layout must not change (a changed layout
#: orphans every stored packing). It stays at `Protocol`'s default, its one source; Python
#: callers of `compression.compress` may still pass another `Protocol`.
PROTOCOL_KEYS = ("strain_rate", "mu", "viscous", "ke_per_grain", "overlap_limit",
                 "stage_ke_per_grain", "stage_steps", "max_steps", "dt")

#: `packing.relax`, the relaxation (`Protocol.relax`): a `Protocol` field and a config key,
#: but not in `PROTOCOL_KEYS`, because it enters the store key only when it is not the
#: default (`key_parameters`): a packing relaxed the default way keeps the key it always had
RELAX_KEY = "relax"

#: the `[packing]` keys of the homogeneity check, without their `homogeneity_` prefix
HOMOGENEITY_KEYS = ("cell", "band", "margin", "tolerance")

#: the contact law's values the compression and relaxation run with (its `mu` is the
#: protocol's `packing.mu`, not `contact.mu`)
CONTACT_KEYS = ("kn", "kt", "gamma_n", "gamma_t")


@dataclasses.dataclass(frozen=True)
class PackingSpec:
    """Everything a packing is made from, and where it is stored.

    Fields follow the config tables: `[system]` (phi ... seed), `[grains]` (disk_diameter ...
    inertia), `intruder.diameter`, the contact law's stiffness and damping, and `[packing]`
    (insert_phi, the compression `protocol`, the homogeneity check, retries, store) without
    `packing.file`, which the study layer reads (a run from a file makes no packing).
    """

    # [system]
    phi: float
    dumbbell_fraction: float
    lx: float
    h: float
    polydispersity: float
    seed: int
    # [grains]
    disk_diameter: float
    lobe_diameter: float
    areal_density: float
    inertia: str
    # [intruder]
    intruder_diameter: float
    # [contact]
    kn: float
    kt: float
    gamma_n: float
    gamma_t: float
    # [packing]
    insert_phi: float
    protocol: Protocol
    homogeneity_cell: float
    homogeneity_band: float
    homogeneity_margin: float
    homogeneity_tolerance: float
    retries: int
    store: str

    @classmethod
    def from_config(cls, config: dict) -> PackingSpec:
        """The spec of a resolved config (every key present: `study.config.load` or
        `validate` fills the defaults).

        **Arguments:** `config`: a resolved config dict, one member of a scan (no lists).

        **Returns:** the `PackingSpec`. **Raises:** `KeyError` for a missing key.
        """
        from .compression import Protocol

        s, g, c, p = config["system"], config["grains"], config["contact"], config["packing"]
        return cls(
            phi=s["phi"], dumbbell_fraction=s["dumbbell_fraction"], lx=s["lx"], h=s["h"],
            polydispersity=s["polydispersity"], seed=s["seed"],
            disk_diameter=g["disk_diameter"], lobe_diameter=g["lobe_diameter"],
            areal_density=g["areal_density"], inertia=g["inertia"],
            intruder_diameter=config["intruder"]["diameter"],
            **{k: c[k] for k in CONTACT_KEYS},
            insert_phi=p["insert_phi"],
            protocol=Protocol(**{k: p[k] for k in PROTOCOL_KEYS}, relax=p[RELAX_KEY]),
            **{f"homogeneity_{k}": p[f"homogeneity_{k}"] for k in HOMOGENEITY_KEYS},
            retries=p["retries"], store=p["store"])

    def key_parameters(self) -> dict:
        """The values that decide the packing, laid out as the store has always keyed them
        (tables `system`, `grains`, `contact`, `packing` and `intruder_diameter`; the store
        adds the code version): a changed layout would orphan every stored packing.
        `packing.relax` is in it only when it is not the default `"viscous"`, so the key of a
        default packing is the one it had before the option existed.

        **Returns:** a dict of plain values (JSON-ready).
        """
        from .compression import Protocol

        relax = self.protocol.relax
        extra = {} if relax == Protocol.relax else {RELAX_KEY: relax}
        return {
            "system": {k: getattr(self, k) for k in
                       ("phi", "dumbbell_fraction", "lx", "h", "polydispersity", "seed")},
            "grains": {k: getattr(self, k) for k in
                       ("disk_diameter", "lobe_diameter", "areal_density", "inertia")},
            "intruder_diameter": self.intruder_diameter,
            "contact": {k: getattr(self, k) for k in CONTACT_KEYS},
            "packing": {"insert_phi": self.insert_phi,
                        **{k: getattr(self.protocol, k) for k in PROTOCOL_KEYS},
                        **{f"homogeneity_{k}": getattr(self, f"homogeneity_{k}")
                           for k in HOMOGENEITY_KEYS}, **extra},
        }


def as_spec(spec_or_config) -> PackingSpec:
    """A `PackingSpec` as is, or the spec of a resolved config dict (for the callers that
    still pass the dict).

    **Arguments:** `spec_or_config`: a `PackingSpec` or a resolved config dict.

    **Returns:** the `PackingSpec`.
    """
    if isinstance(spec_or_config, PackingSpec):
        return spec_or_config
    return PackingSpec.from_config(spec_or_config)
