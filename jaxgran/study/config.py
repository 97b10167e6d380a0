"""Configuration: TOML files with the tables and keys of the README's "Config files", validated
once, at load.

A config is plain data: `{table: {key: value}}` with every key present (defaults filled in).
`load` reads a file (or nothing: the built-in defaults), applies `--set table.key=value`
overrides, and checks every key: unknown tables or keys, wrong types and values out of range
raise `ConfigError` naming the key and what is allowed, before anything is computed.

The dict stops at the study layer: `specs.py` turns a resolved config into the dataclasses
the library takes (`ContactParams`, `PackingSpec`, `AnalysisSpec`, `FieldSpec`, `RunSettings`,
`RunView`). Each key's default is given once, here, taken from the library's dataclass where
it has one.

Values given with `--set` are read as TOML values (`0.5`, `[0.01, 0.1]`, `true`, `"disk"`);
anything that is not valid TOML is taken as a string.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import math
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import tomli_w

from ..analysis import AnalysisSpec, FieldSpec
from ..core import bodies as _grains
from ..core.bodies import AREAL_DENSITY, INERTIA, INERTIA_PREFACTOR
from ..core.contact import ContactParams
from ..io import atomic
from ..packing import homogeneity as _homogeneity
from ..packing.compression import RELAXATIONS, Protocol


class ConfigError(ValueError):
    """A config key with a wrong name, type or value."""


@dataclasses.dataclass(frozen=True)
class Key:
    """One config key: its default, accepted type and allowed range."""

    default: Any
    kind: str  # "float", "int", "bool", "str"; numbers may also be lists (a scan)
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple | None = None
    optional: bool = False  # may be absent (default None)
    doc: str = ""
    why: str = ""  # why the range is what it is, added to the message that refuses a value

    @property
    def scannable(self) -> bool:
        """Numbers may be given as a list: each value is one member of a scan."""
        return self.kind in ("float", "int")

    def allowed(self) -> str:
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        noun = {"float": "a number", "int": "an integer",
                "bool": "true or false", "str": "a string"}[self.kind]
        if self.low is None and self.high is None:
            return noun
        left = "(" if self.low_open else "["
        right = ")" if self.high_open else "]"
        low = "-inf" if self.low is None else f"{self.low:g}"
        high = "inf" if self.high is None else f"{self.high:g}"
        return f"{noun} in {left}{low}, {high}{right}"


def _f(default, low=None, high=None, doc="", **kw):
    return Key(default, "float", low, high, doc=doc, **kw)


def _i(default, low=None, high=None, doc="", **kw):
    return Key(default, "int", low, high, doc=doc, **kw)


#: every table and key, with defaults and ranges (the README's "Config files" plus the packing
#: protocol's knobs).
#: The defaults are the paper's model (contact law, grains, time step) on a small system that
#: `jaxgran run` makes and runs in a few minutes on a laptop: about 555 grains (half of them
#: dumbbells) at phi = 0.77 in a 0.3 m x 0.19 m channel, an intruder of 3 cm moved 5 cm at
#: 0.25 m/s (1.5 +- 0.6 N of drag over packings, one or two grains touching it; README, "A
#: first run"). It shows the mechanics, not the paper's numbers (docs/reproduction.md): at phi =
#: 0.8 this
#: box jams (a plug spans intruder and walls and the run stops on the overlap guard), at 0.7
#: the intruder is mostly free.
# one source for every default: the library's own dataclasses where it has one (the contact
# law, the packing protocol, the analyses); the `[run]` table's dataclass
# (`specs.RunSettings`) has none, so its defaults are the schema's
_CONTACT = ContactParams()
_PROTOCOL = Protocol()
_ANALYSIS = AnalysisSpec()
_FIELDS = FieldSpec()

SCHEMA: dict[str, dict[str, Key]] = {
    "system": {
        # random packings of these grains jam near 0.84-0.87: beyond 0.88 compression cannot go
        "phi": _f(0.77, 0.0, 0.88, low_open=True, doc="area fraction, Eq. (3)"),
        "dumbbell_fraction": _f(_grains.DUMBBELL_FRACTION, 0.0, 1.0,
                                doc="fraction of grains that are dumbbells"),
        "lx": _f(0.3, 0.0, 100.0, low_open=True, doc="periodic length (m)"),
        "h": _f(0.1, 0.0, 100.0, low_open=True, doc="walls at y = +-h (m)"),
        "polydispersity": _f(_grains.POLYDISPERSITY, 0.0, 0.5,
                             doc="diameters uniform in [1-p, 1+p] x nominal"),
        "seed": _i(0, 0, 2**63 - 1, doc="random seed of the packing"),
    },
    "grains": {
        "disk_diameter": _f(_grains.DISK_DIAMETER, 0.0, 1.0, low_open=True,
                            doc="mean disk diameter (m)"),
        "lobe_diameter": _f(_grains.LOBE_DIAMETER, 0.0, 1.0, low_open=True,
                            doc="mean lobe diameter (m)"),
        "areal_density": _f(AREAL_DENSITY, 0.0, None, low_open=True, doc="rho_A (kg/m^2)"),
        "inertia": Key(INERTIA, "str", choices=tuple(INERTIA_PREFACTOR),
                       doc="moment of inertia prefactor 1/2 (disk) or 2/5 (sphere, LAMMPS)"),
    },
    "contact": {
        "kn": _f(_CONTACT.kn, 0.0, None, low_open=True, doc="normal stiffness (kg m^-1 s^-2)"),
        # kt = 0 is refused rather than given a limit: the Coulomb cap of a sliding contact
        # rescales the spring with m_eff gamma_t / kt (contact.py, as LAMMPS's
        # gran/hertz/history), which is inf at kt = 0 and makes the spring and force NaN
        "kt": _f(_CONTACT.kt, 0.0, None, low_open=True, doc="tangential stiffness (kg m^-1 s^-2)",
                 why="a sliding contact's spring is rescaled with m_eff gamma_t / kt (as in "
                     "LAMMPS's gran/hertz/history), so kt = 0 gives NaN forces as soon as a "
                     "contact slides"),
        "gamma_n": _f(_CONTACT.gamma_n, 0.0, None, doc="normal damping ((m s)^-1)"),
        "gamma_t": _f(_CONTACT.gamma_t, 0.0, None, doc="tangential damping ((m s)^-1)"),
        "mu": _f(_CONTACT.mu, 0.0, 10.0, doc="friction coefficient"),
    },
    "intruder": {
        "diameter": _f(0.03, 0.0, 10.0, low_open=True, doc="intruder diameter D (m)"),
        "velocity": _f(0.25, 0.0, 100.0, low_open=True,
                       doc="intruder speed V (m/s), or a list of speeds for a scan"),
        "travel": _f(0.05, 0.0, None, low_open=True, doc="distance the intruder moves (m)"),
    },
    "run": {
        "dt": _f(2e-6, 0.0, 1e-3, low_open=True, doc="time step (s)"),
        "steps": _i(None, 1, None, optional=True, doc="number of steps (overrides travel)"),
        "transient": _f(0.01, 0.0, None, doc="travel discarded before averaging (m)"),
        "sample_every": _i(100, 1, None, doc="steps between samples"),
        "checkpoint_every": _i(0, 0, None, doc="steps between checkpoints (0: none)"),
        "max_overlap": _f(0.05, 0.0, 1.0, low_open=True,
                          doc="largest overlap / smaller radius before the run is stopped"),
        "precision": Key("float64", "str", choices=("float64",), doc="floating point"),
    },
    "packing": {
        "file": Key("", "str", doc="LAMMPS data file to run from instead of making a packing"),
        "insert_phi": _f(0.45, 0.0, 0.5, low_open=True,
                         doc="area fraction of random insertion before compression"),
        "strain_rate": _f(_PROTOCOL.strain_rate, 0.0, 1e4, low_open=True,
                          doc="fastest compression rate (1/s) of the gap"),
        "mu": _f(_PROTOCOL.mu, 0.0, 10.0,
                 doc="friction coefficient during compression and relaxation"),
        "viscous": _f(_PROTOCOL.viscous, 0.0, 1e5,
                      doc="background damping rate during packing (1/s)"),
        "ke_per_grain": _f(_PROTOCOL.ke_per_grain, 0.0, None, low_open=True,
                           doc="relaxation threshold of kinetic energy per grain (J)"),
        "overlap_limit": _f(_PROTOCOL.overlap_limit, 0.0, 0.5, low_open=True,
                            doc="largest overlap / radius that lets compression go on"),
        "stage_ke_per_grain": _f(_PROTOCOL.stage_ke_per_grain, 0.0, None, low_open=True,
                                 doc="kinetic energy per grain that lets compression go on (J)"),
        "stage_steps": _i(_PROTOCOL.stage_steps, 1, None,
                          doc="steps between two compression scalings"),
        "max_steps": _i(_PROTOCOL.max_steps, 1, None,
                        doc="most steps of compression and relaxation"),
        "dt": _f(_PROTOCOL.dt, 0.0, 1e-3, low_open=True, doc="time step during packing (s)"),
        "relax": Key(_PROTOCOL.relax, "str", choices=RELAXATIONS,
                     doc="relaxation after the compression: 'viscous' (damped until the "
                         "kinetic energy is below the threshold; the study's packings) or "
                         "'fire' (FIRE minimizer until the kinetic energy is below it and "
                         "the net forces are balanced; docs/packing.md)"),
        "homogeneity_cell": _f(_homogeneity.CELL, 0.0, None, low_open=True, doc="grid cell (m)"),
        "homogeneity_band": _f(_homogeneity.BAND, 0.0, None, low_open=True, doc="band width (m)"),
        "homogeneity_margin": _f(_homogeneity.WALL_MARGIN, 0.0, None,
                                 doc="width next to walls left out (m)"),
        "homogeneity_tolerance": _f(_homogeneity.TOLERANCE, 0.0, 1.0, low_open=True,
                                    doc="allowed relative deviation of a band"),
        "retries": _i(3, 0, 100, doc="new seeds tried when a packing fails the check"),
        "store": Key("", "str", doc="packing store folder (default ~/.cache/jaxgran/packings "
                                    "or $JAXGRAN_PACKING_STORE; 'none' disables it)"),
    },
    "analysis": {
        # the observables of docs/observables.md beyond drag and N_c (jaxgran/analysis/;
        # `specs.analysis_spec`, `specs.field_spec`). Unset lengths follow the mean disk
        # diameter d (grains.disk_diameter), as the paper's w = d.
        "angle_bin": _f(_ANALYSIS.angle_bin, 0.0, 180.0, low_open=True,
                        doc="angular bin of N_ctheta and P_theta (deg, dividing 360)"),
        "profile_bin": _f(None, 0.0, None, low_open=True, optional=True,
                          doc="distance bin of the stress profile ahead (m; default d)"),
        "profile_length": _f(0.15, 0.0, None, low_open=True,
                             doc="how far ahead of the intruder's surface the profile goes (m)"),
        "pdf_bins": _i(_ANALYSIS.pdf_bins, 2, 10_000, doc="bins of the intruder's stress PDF"),
        "fields_every": _i(2000, 0, None,
                           doc="steps between frames of the coarse-grained fields (0: none)"),
        "cg_width": _f(None, 0.0, None, low_open=True, optional=True,
                       doc="width w of the Gaussian coarse-graining kernel (m; default d)"),
        "cg_cutoff": _f(_FIELDS.cutoff, 1.0, 10.0, doc="kernel cut-off, in units of cg_width"),
        "cg_radius": _f(_FIELDS.radius, 0.0, None, low_open=True,
                        doc="radius of the field's disk around the intruder (m)"),
        "cg_spacing": _f(None, 0.0, None, low_open=True, optional=True,
                         doc="grid spacing of the fields (m; default cg_width / 2)"),
    },
    "output": {
        "dir": Key("jaxgran-out", "str", doc="output folder"),
        "dump_every": _i(0, 0, None, doc="steps between trajectory frames (0: none)"),
    },
}


def defaults() -> dict:
    """The built-in config: every key at its default (optional keys absent)."""
    return {table: {k: copy.deepcopy(key.default) for k, key in keys.items()
                    if not (key.optional and key.default is None)}
            for table, keys in SCHEMA.items()}


def _kind_ok(key: Key, value) -> bool:
    def number(v):
        return isinstance(v, int | float) and not isinstance(v, bool)

    if key.kind in ("float", "int") and isinstance(value, list):
        # a list of values is a scan axis (`jaxgran scan`)
        return len(value) > 0 and all(_kind_ok(key, v) for v in value)
    if key.kind == "float":
        return number(value)
    if key.kind == "int":
        return isinstance(value, int) and not isinstance(value, bool)
    if key.kind == "bool":
        return isinstance(value, bool)
    if key.kind == "str":
        return isinstance(value, str)
    raise AssertionError(key.kind)


def _in_range(key: Key, v) -> bool:
    if key.choices is not None:
        return v in key.choices
    if not isinstance(v, int | float):
        return True
    if isinstance(v, float) and not math.isfinite(v):
        return False
    if key.low is not None and (v <= key.low if key.low_open else v < key.low):
        return False
    if key.high is not None and (v >= key.high if key.high_open else v > key.high):
        return False
    return True


def _check_key(table: str, name: str, value) -> None:
    key = SCHEMA[table][name]
    where = f"{table}.{name}"
    if not _kind_ok(key, value):
        raise ConfigError(f"{where} must be {key.allowed()}"
                          f"{' or a list of them (a scan)' if key.scannable else ''}, "
                          f"got {value!r} ({type(value).__name__})")
    for v in value if isinstance(value, list) else [value]:
        if not _in_range(key, v):
            raise ConfigError(f"{where} must be {key.allowed()}, got {v!r}"
                              + (f": {key.why}" if key.why else ""))


def _check_relations(config: dict) -> None:
    """Rules between keys (each message names the keys involved)."""
    s, g, i, r = config["system"], config["grains"], config["intruder"], config["run"]
    wall = 0.01
    gap = 2 * s["h"] - wall
    d_max = max(g["disk_diameter"], g["lobe_diameter"] * 2) * (1 + s["polydispersity"])
    if i["diameter"] + 2 * d_max > gap:
        raise ConfigError(
            f"intruder.diameter ({i['diameter']} m) must leave room for grains between the "
            f"walls: it must be below 2 system.h - 0.01 - 2 x largest grain = "
            f"{gap - 2 * d_max:.4g} m")
    if s["lx"] < i["diameter"] + 2 * d_max:
        raise ConfigError(f"system.lx ({s['lx']} m) must be at least intruder.diameter + two "
                          f"grains = {i['diameter'] + 2 * d_max:.4g} m")
    if s["lx"] < 2 * wall:
        raise ConfigError(f"system.lx ({s['lx']} m) must hold at least two wall disks")
    _check_analysis(config)
    for table, name in (("run", "checkpoint_every"), ("output", "dump_every"),
                        ("analysis", "fields_every")):
        every = config[table][name]
        if every % r["sample_every"]:
            raise ConfigError(f"{table}.{name} ({every}) must be a multiple of "
                              f"run.sample_every ({r['sample_every']})")
    p = config["packing"]
    if 2 * p["homogeneity_margin"] >= gap - p["homogeneity_cell"]:
        raise ConfigError(f"packing.homogeneity_margin ({p['homogeneity_margin']} m) leaves no "
                          f"cells to test between walls at +-{s['h']} m")
    if p["file"] and not Path(p["file"]).expanduser().exists():
        raise ConfigError(f"packing.file: {p['file']} does not exist")
    steps = r.get("steps")
    if steps is not None and steps % r["sample_every"]:
        raise ConfigError(f"run.steps ({steps}) must be a multiple of run.sample_every "
                          f"({r['sample_every']})")
    travel = (r["steps"] * r["dt"] * i["velocity"] if r.get("steps") is not None
              else i["travel"])
    if r["transient"] >= travel:
        raise ConfigError(f"run.transient ({r['transient']} m) must be shorter than the "
                          f"intruder's travel ({travel:.4g} m): nothing would be averaged")


def _check_analysis(config: dict) -> None:
    a = config["analysis"]
    bins = 360.0 / a["angle_bin"]
    if abs(bins - round(bins)) > 1e-9:
        raise ConfigError(f"analysis.angle_bin ({a['angle_bin']} deg) must divide 360")
    d = config["grains"]["disk_diameter"]
    profile_bin = a.get("profile_bin") or d
    if a["profile_length"] / profile_bin > 10_000:
        raise ConfigError(f"analysis.profile_length / analysis.profile_bin "
                          f"({a['profile_length']} / {profile_bin}) must be at most 10000 bins")
    width = a.get("cg_width") or d
    spacing = a.get("cg_spacing") or width / 2
    if spacing > width:
        raise ConfigError(f"analysis.cg_spacing ({spacing} m) must be at most analysis.cg_width "
                          f"({width} m): a coarser grid misses the kernel")
    if a["fields_every"] and (2 * a["cg_radius"] / spacing) ** 2 > 4e6:
        raise ConfigError(f"analysis.cg_radius / analysis.cg_spacing ({a['cg_radius']} / "
                          f"{spacing}) gives more than 4e6 grid points")


def validate(config: dict) -> dict:
    """Check a config (every table and key known, types and ranges, relations).

    **Returns:** the config with defaults filled in. **Raises:** `ConfigError`.
    """
    if not isinstance(config, dict):
        raise ConfigError(f"a config is a table of tables, got {type(config).__name__}")
    full = defaults()
    for table, values in config.items():
        if table not in SCHEMA:
            raise ConfigError(f"unknown config table [{table}]; the tables are "
                              + ", ".join(f"[{t}]" for t in SCHEMA))
        if not isinstance(values, dict):
            raise ConfigError(f"[{table}] must be a table of keys, got {values!r}")
        for name, value in values.items():
            if name not in SCHEMA[table]:
                raise ConfigError(f"unknown key {table}.{name}; [{table}] has "
                                  + ", ".join(SCHEMA[table]))
            _check_key(table, name, value)
            kind = SCHEMA[table][name].kind
            if kind == "float":
                # 3 and 3.0 are the same length (and the same store key)
                value = [float(v) for v in value] if isinstance(value, list) else float(value)
            full[table][name] = value
    for _, member in members(full):
        _check_relations(member)
    return full


def scan_axes(config: dict) -> dict[str, list]:
    """The list-valued keys of a config, `{"table.key": [values]}`, in schema order."""
    return {f"{table}.{name}": config[table][name]
            for table, keys in SCHEMA.items() for name in keys
            if isinstance(config.get(table, {}).get(name), list)}


def members(config: dict) -> list[tuple[dict, dict]]:
    """The runs of a scan: one per combination of the list-valued keys' values (their
    Cartesian product, the first key varying slowest).

    **Returns:** `[(varied, member_config)]`: `varied` maps `"table.key"` to the member's
    value; `member_config` is the config with those keys set (a config without lists is
    one member, itself).
    """
    axes = scan_axes(config)
    out = []
    for values in itertools.product(*axes.values()):
        member = copy.deepcopy(config)
        varied = dict(zip(axes, values, strict=True))
        for dotted, value in varied.items():
            table, name = dotted.split(".")
            member[table][name] = value
        out.append((varied, member))
    return out


def parse_override(text: str) -> tuple[str, str, Any]:
    """`"table.key=value"` -> `(table, key, value)`, the value read as TOML."""
    if "=" not in text:
        raise ConfigError(f"--set takes table.key=value, got {text!r}")
    dotted, raw = text.split("=", 1)
    dotted = dotted.strip()
    if dotted.count(".") != 1:
        raise ConfigError(f"--set takes table.key=value (e.g. contact.mu=0.5), got {text!r}")
    table, name = dotted.split(".")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    key = SCHEMA.get(table, {}).get(name)
    if key is not None and key.kind == "str" and not isinstance(value, str):
        value = raw.strip()  # output.dir=2024 is a folder name
    return table, name, value


def load(path: str | Path | None = None, overrides: Iterable[str] = ()) -> dict:
    """Read a TOML config (None: the defaults), apply `table.key=value` overrides, validate.

    **Returns:** the resolved config. **Raises:** `ConfigError` (also for unreadable files).
    """
    data = {} if path is None else _read_toml(path)
    overrides = list(overrides)
    for text in overrides:
        table, name, value = parse_override(text)
        data.setdefault(table, {})
        if not isinstance(data[table], dict):
            raise ConfigError(f"[{table}] must be a table of keys")
        data[table][name] = value
    if path is None:
        return validate(data)
    try:
        return validate(data)
    except ConfigError as err:
        # name the file the value came from (the message names the key)
        where = f"{path}{' with --set' if overrides else ''}"
        raise ConfigError(f"{where}: {err}") from None


def _read_toml(path) -> dict:
    """The TOML file's tables; `ConfigError` naming the file when it cannot be read."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file {path} not found") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config file {path} is not valid TOML: {err}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"config file {path} cannot be read: {err}") from None


def dumps(config: dict) -> str:
    """The config as TOML text (optional keys left out when unset)."""
    return tomli_w.dumps({t: {k: v for k, v in keys.items() if v is not None}
                          for t, keys in config.items()})


def save(config: dict, path: str | Path) -> None:
    """Write the config as TOML, atomically (temporary file, then rename)."""
    atomic.write_text(Path(path), dumps(config))


def describe() -> str:
    """Every key with its default and allowed values (for `--help` and the README)."""
    lines = []
    for table, keys in SCHEMA.items():
        lines.append(f"[{table}]")
        for name, key in keys.items():
            default = "unset" if key.default is None else repr(key.default)
            lines.append(f"  {name} = {default}  # {key.doc}; {key.allowed()}")
    return "\n".join(lines)

