"""The typed boundary (issue 17): a resolved config dict in, the dataclasses the library's
layers take out. Nothing below the study layer reads a config dict; the study layer turns
each config into these values once and passes them down:

| config tables | dataclass | layer that takes it |
|---|---|---|
| `[contact]` | `ContactParams` (`contact_params`) | core, engine |
| `[system]`, `[grains]`, `[packing]`, ... | `PackingSpec` (`packing_spec`) | packing |
| `[analysis]` (sampling and reduction) | `AnalysisSpec` (`analysis_spec`) | analysis |
| `[analysis]` (coarse-grained fields) | `FieldSpec` or None (`field_spec`) | analysis |
| `[run]` | `RunSettings` (here) | study (`experiment`, `scans`) |
| the values in a run's figures | `RunView` (`run_view`) | report |

**One source for every default.** A key's default lives in the schema
(`study/config.py`), which takes it from the library's own dataclass where the library has
one (`ContactParams`, `Protocol`, `AnalysisSpec`, `FieldSpec`); the converters here and
`RunSettings` hold no defaults of their own: they read every value from a resolved config,
whose defaults the schema filled in.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..analysis import AnalysisSpec, FieldSpec
from ..core.contact import ContactParams
from ..packing.spec import PackingSpec
from ..report.figures import RunView


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """The `[run]` table of a resolved config: how a drag run is stepped, sampled, guarded and
    checkpointed. No defaults here: `study/config.py`'s schema has them (`from_config` reads
    a resolved config, in which every key is present).

    Fields: `dt` (s), `steps` (`run.steps`, or None: the steps follow from
    `intruder.travel`), `transient` (m of travel left out of the averages), `sample_every`,
    `checkpoint_every` (0: none), `max_overlap` (the overlap guard, a fraction of the smaller
    radius). `run.precision` is not a field: it has one allowed value, float64
    (`jaxgran.setup()`).
    """

    dt: float
    steps: int | None
    transient: float
    sample_every: int
    checkpoint_every: int
    max_overlap: float

    @classmethod
    def from_config(cls, config: dict) -> RunSettings:
        """**Arguments:** `config`: a resolved config (one member of a scan: no lists in
        `[run]`).

        **Returns:** its `RunSettings`. **Raises:** `KeyError` for a missing key."""
        r = config["run"]
        return cls(dt=r["dt"], steps=r.get("steps"), transient=r["transient"],
                   sample_every=r["sample_every"], checkpoint_every=r["checkpoint_every"],
                   max_overlap=r["max_overlap"])

    def step_count(self, velocity: float, travel: float) -> int:
        """`steps`, or the steps for `travel` at `velocity`, rounded up to a multiple of
        `sample_every`.

        **Arguments:** `velocity` (m/s), `travel` (m; `intruder.travel`).

        **Returns:** the number of steps of the run."""
        if self.steps is not None:
            return int(self.steps)
        raw = travel / (velocity * self.dt)
        steps = math.ceil(raw * (1 - 1e-12))  # 0.3 / (0.25 * 2e-6) is 600000, not 600001
        return int(math.ceil(steps / self.sample_every) * self.sample_every)

    def after_transient(self, velocity: float, steps) -> np.ndarray:
        """Which samples enter the time averages: those taken after `transient` of travel.

        **Arguments:** `velocity` (m/s), `steps`: the samples' step numbers.

        **Returns:** a bool array, one entry per sample."""
        travelled = velocity * self.dt * np.asarray(steps, dtype=np.float64)
        return travelled >= self.transient


def contact_params(config: dict) -> ContactParams:
    """**Returns:** the `ContactParams` of a resolved config's `[contact]` table."""
    c = config["contact"]
    return ContactParams(kn=c["kn"], kt=c["kt"], gamma_n=c["gamma_n"], gamma_t=c["gamma_t"],
                         mu=c["mu"])


def packing_spec(config: dict) -> PackingSpec:
    """**Returns:** the `PackingSpec` of a resolved config (`PackingSpec.from_config`)."""
    return PackingSpec.from_config(config)


def run_view(config: dict) -> RunView:
    """**Returns:** the `RunView` of a resolved config: what the figures of its run folder
    show (`RunView.from_config`)."""
    return RunView.from_config(config)


def analysis_spec(config: dict) -> AnalysisSpec:
    """**Returns:** the `AnalysisSpec` of a resolved config's `[analysis]` table; lengths left
    unset follow the mean disk diameter (`grains.disk_diameter`), as the paper's w = d."""
    a = config["analysis"]
    profile_bin = a.get("profile_bin") or config["grains"]["disk_diameter"]
    return AnalysisSpec(angle_bin=float(a["angle_bin"]), profile_bin=float(profile_bin),
                        profile_bins=max(1, math.ceil(a["profile_length"] / profile_bin - 1e-9)),
                        # a config resolved before pdf_bins existed has none
                        pdf_bins=int(a.get("pdf_bins", AnalysisSpec.pdf_bins)))


def field_spec(config: dict) -> FieldSpec | None:
    """**Returns:** the `FieldSpec` of a resolved config, or None when
    `analysis.fields_every` is 0 (no coarse-grained fields)."""
    a = config["analysis"]
    if not a["fields_every"]:
        return None
    width = a.get("cg_width") or config["grains"]["disk_diameter"]
    return FieldSpec(radius=float(a["cg_radius"]), spacing=float(a.get("cg_spacing") or width / 2),
                     width=float(width), cutoff=float(a["cg_cutoff"]))
