"""The typed boundary below the study layer (issue 17): `PackingSpec` holds what the packing
layer takes, built from a resolved config; the store keys it gives are the keys the config
dict gave before (stored packings must still be found)."""

import hashlib
import json

import numpy as np
import pytest

from jaxgran.packing import make_packing, store
from jaxgran.packing.compression import Protocol
from jaxgran.packing.spec import PackingSpec, as_spec
from jaxgran.study import config as cfg

#: computed at 9c03db7, before the spec, with `store.packing_key(config)`
KEYS_BEFORE = {
    (): "997adf7c6954d155d30a5325",
    ("system.dumbbell_fraction=1",): "72611e0398e9133512022f9b",
}
#: the members of a scan without packing.file, at 9c03db7
SCAN = ["system.phi=[0.43, 0.8]", "system.seed=[0, 3]", "packing.store=none"]
SCAN_KEYS_BEFORE = ["92d1b3b841b4447cc6c1210d", "64c56266c4fde110a85b14e3",
                    "7e10f418f872c8fcbfdc141d", "e5f3529a5e500829eaf34741"]

#: where each field comes from in the config
TABLE = dict(phi="system", dumbbell_fraction="system", lx="system", h="system",
             polydispersity="system", seed="system", disk_diameter="grains",
             lobe_diameter="grains", areal_density="grains", inertia="grains",
             kn="contact", kt="contact", gamma_n="contact", gamma_t="contact",
             insert_phi="packing", homogeneity_cell="packing", homogeneity_band="packing",
             homogeneity_margin="packing", homogeneity_tolerance="packing", retries="packing",
             store="packing")


def _old_key(config: dict) -> str:
    """The store key as 9c03db7 computed it from the dict (its `packing_parameters`)."""
    parameters = {
        "system": dict(config["system"]),
        "grains": dict(config["grains"]),
        "intruder_diameter": config["intruder"]["diameter"],
        "contact": {k: config["contact"][k] for k in ("kn", "kt", "gamma_n", "gamma_t")},
        # `relax` (issue 19) did not exist then; at its default it is not in the key
        "packing": {k: v for k, v in config["packing"].items()
                    if k not in ("file", "store", "retries", "relax")},
        "packing_version": store.PACKING_VERSION,
    }
    text = json.dumps(parameters, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def test_the_default_spec_has_the_schema_defaults():
    spec = PackingSpec.from_config(cfg.defaults())
    for field, table in TABLE.items():
        assert getattr(spec, field) == cfg.SCHEMA[table][field].default, field
    assert spec.intruder_diameter == cfg.SCHEMA["intruder"]["diameter"].default
    # the protocol's defaults are Protocol's own (the schema takes them from it)
    assert spec.protocol == Protocol()
    assert as_spec(spec) is spec and as_spec(cfg.defaults()) == spec


def test_the_spec_covers_every_key_that_decides_a_packing():
    # a key added to [system], [grains] or [packing] must reach the spec (and the store key)
    tables = PackingSpec.from_config(cfg.defaults()).key_parameters()
    assert set(tables["system"]) == set(cfg.SCHEMA["system"])
    assert set(tables["grains"]) == set(cfg.SCHEMA["grains"])
    # `relax` only when it is not the default (test_a_fire_relaxation_has_its_own_key)
    assert set(tables["packing"]) == set(cfg.SCHEMA["packing"]) - {"file", "store", "retries",
                                                                     "relax"}


def test_a_default_relaxation_keeps_the_key_of_before_and_fire_has_its_own():
    # issue 19: `packing.relax` enters the key only when it is not the default, so every
    # stored (viscous) packing keeps its key; the keys of before were computed at 9c03db7
    # and checked again at 9f0cfdd, before the key existed
    viscous = cfg.load(overrides=['packing.relax="viscous"'])
    fire = cfg.load(overrides=['packing.relax="fire"'])
    assert store.packing_key(viscous) == KEYS_BEFORE[()]
    assert "relax" not in PackingSpec.from_config(viscous).key_parameters()["packing"]
    assert PackingSpec.from_config(fire).key_parameters()["packing"]["relax"] == "fire"
    assert PackingSpec.from_config(fire).protocol.relax == "fire"
    assert store.packing_key(fire) != KEYS_BEFORE[()]


def test_a_default_relaxation_keeps_the_run_fingerprint_of_before():
    # a run's checkpoint holds `config_fingerprint`; computed at 9f0cfdd, before
    # `packing.relax` existed: the checkpoints of runs made then are still resumed
    from jaxgran.study.inputs import config_fingerprint

    assert config_fingerprint(cfg.load()) == "e656af238e60c627"
    assert config_fingerprint(cfg.load(overrides=['packing.relax="fire"'])) != (
        "e656af238e60c627")


@pytest.mark.parametrize("overrides", list(KEYS_BEFORE), ids=["default", "dumbbells"])
def test_store_keys_are_the_keys_of_before(overrides):
    config = cfg.load(overrides=list(overrides))
    spec = PackingSpec.from_config(config)
    assert store.packing_key(spec) == store.packing_key(config) == KEYS_BEFORE[overrides]
    assert _old_key(config) == KEYS_BEFORE[overrides]


def test_scan_member_keys_are_the_keys_of_before():
    members = [m for _, m in cfg.members(cfg.load(overrides=SCAN))]
    assert [store.packing_key(PackingSpec.from_config(m)) for m in members] == SCAN_KEYS_BEFORE
    assert [_old_key(m) for m in members] == SCAN_KEYS_BEFORE


def test_a_spec_and_its_config_make_the_same_packing():
    # phi <= packing.insert_phi: random insertion only, a second or so
    config = cfg.load(overrides=["system.phi=0.45", "system.lx=0.2", "system.h=0.08",
                                 "intruder.diameter=0.03", "packing.store=none"])
    spec = PackingSpec.from_config(config)
    from_dict, record_dict = make_packing(config)
    from_spec, record_spec = make_packing(spec)
    assert record_spec["seed"] == record_dict["seed"]
    assert record_spec["phi"] == record_dict["phi"] == pytest.approx(0.45, rel=1e-3)
    np.testing.assert_array_equal(from_spec.types, from_dict.types)
    np.testing.assert_array_equal(from_spec.position, from_dict.position)
    np.testing.assert_array_equal(from_spec.diameter, from_dict.diameter)


# --- the rest of the boundary: [run], [analysis], [contact] (study/specs.py) ---------------


def test_run_settings_hold_the_run_table_and_no_defaults_of_their_own():
    import dataclasses

    from jaxgran.study.specs import RunSettings

    config = cfg.load(overrides=["run.dt=1e-6", "run.checkpoint_every=200"])
    run = RunSettings.from_config(config)
    assert (run.dt, run.steps, run.checkpoint_every) == (1e-6, None, 200)
    for field in dataclasses.fields(RunSettings):
        assert getattr(run, field.name) == config["run"].get(field.name)
        # one source for every default: the schema's
        assert field.default is dataclasses.MISSING, field.name
    with pytest.raises(dataclasses.FrozenInstanceError):
        run.dt = 2e-6


def test_run_settings_give_the_step_count_and_transient_of_before():
    from jaxgran.study import experiment
    from jaxgran.study.specs import RunSettings

    config = cfg.load(overrides=["intruder.travel=0.3", "intruder.velocity=0.25"])
    run = RunSettings.from_config(config)
    assert run.step_count(0.25, 0.3) == experiment.step_count(config) == 600_000
    fixed = cfg.load(overrides=["run.steps=30000"])
    assert RunSettings.from_config(fixed).step_count(1.0, 1.0) == 30_000
    steps = np.arange(0, 50_001, 100)
    keep = run.after_transient(0.25, steps)
    assert np.array_equal(keep, 0.25 * 2e-6 * steps.astype(float) >= 0.01)


def test_the_analysis_spec_carries_pdf_bins_without_splitting_compiled_chunks():
    from jaxgran.analysis import AnalysisSpec, FieldSpec
    from jaxgran.study.specs import analysis_spec, field_spec

    spec = analysis_spec(cfg.load(overrides=["analysis.pdf_bins=12"]))
    assert spec.pdf_bins == 12
    default = analysis_spec(cfg.defaults())
    assert default == AnalysisSpec() and default.pdf_bins == AnalysisSpec().pdf_bins
    # pdf_bins shapes only the reduction: same hash, same compiled observer, same batch
    assert spec == default and hash(spec) == hash(default)
    assert field_spec(cfg.defaults()) == FieldSpec(width=0.01, spacing=0.005)
    assert field_spec(cfg.load(overrides=["analysis.fields_every=0"])) is None


def test_every_default_the_library_shares_with_the_schema_has_one_source():
    import inspect

    from jaxgran.core import bodies
    from jaxgran.io.systems import from_atoms, lattice_atoms
    from jaxgran.packing import homogeneity, random_insertion

    schema = cfg.SCHEMA
    assert schema["grains"]["areal_density"].default == bodies.AREAL_DENSITY
    assert schema["grains"]["inertia"].default == bodies.INERTIA
    for function in (from_atoms,):
        defaults = {k: p.default for k, p in inspect.signature(function).parameters.items()}
        assert defaults["areal_density"] == bodies.AREAL_DENSITY
        assert defaults["inertia"] == bodies.INERTIA
    for function in (random_insertion, lattice_atoms):
        defaults = {k: p.default for k, p in inspect.signature(function).parameters.items()}
        for name in ("disk_diameter", "lobe_diameter"):
            assert defaults[name] == schema["grains"][name].default
        for name in ("polydispersity", "dumbbell_fraction"):
            assert defaults[name] == schema["system"][name].default
    check = inspect.signature(homogeneity.check).parameters
    for key, arg in (("cell", "cell"), ("band", "band"), ("margin", "wall_margin"),
                     ("tolerance", "tolerance")):
        assert check[arg].default == schema["packing"][f"homogeneity_{key}"].default


def test_the_moved_analysis_readers_still_import_from_analysis_with_a_warning():
    import jaxgran.analysis as analysis
    from jaxgran.study import config, specs

    with pytest.warns(DeprecationWarning, match="study.specs.analysis_spec"):
        old = analysis.spec
    assert old is specs.analysis_spec
    assert old(config.defaults()) == specs.analysis_spec(config.defaults())
    with pytest.warns(DeprecationWarning, match="study.specs.field_spec"):
        assert analysis.field_spec is specs.field_spec
