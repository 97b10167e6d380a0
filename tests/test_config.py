"""Config loading and validation (README, "Config files"): every key checked at load, with messages
that name
the key and the allowed range."""

import pytest

from jaxgran import config as cfg


def test_defaults_are_valid_and_complete():
    c = cfg.load()
    assert set(c) == set(cfg.SCHEMA)
    for table, keys in cfg.SCHEMA.items():
        for name, key in keys.items():
            if not key.optional:
                assert c[table][name] == key.default
    assert "steps" not in c["run"]  # optional, unset


def test_file_and_overrides(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[system]\nphi = 0.43\n[intruder]\nvelocity = [0.01, 0.1]\n')
    c = cfg.load(path, ["contact.mu=0", "grains.inertia=sphere", "run.steps=2000",
                        "run.transient=0", 'output.dir="out dir"'])
    assert c["system"]["phi"] == 0.43 and c["intruder"]["velocity"] == [0.01, 0.1]
    assert c["contact"]["mu"] == 0 and c["grains"]["inertia"] == "sphere"
    assert c["run"]["steps"] == 2000 and c["output"]["dir"] == "out dir"
    # the resolved config written out reads back to the same values
    cfg.save(c, tmp_path / "resolved.toml")
    assert cfg.load(tmp_path / "resolved.toml") == c


@pytest.mark.parametrize("overrides, message", [
    (["systems.phi=0.5"], r"unknown config table \[systems\]"),
    (["system.phii=0.5"], r"unknown key system\.phii; \[system\] has phi"),
    (["system.phi=0.95"], r"system\.phi must be a number in \(0, 0\.88\], got 0\.95"),
    (["system.phi=-1"], r"system\.phi must be a number in \(0, 0\.88\]"),
    (["system.phi=high"], r"system\.phi must be a number .* got 'high' \(str\)"),
    (["system.seed=1.5"], r"system\.seed must be an integer"),
    (["contact.mu=true"], r"contact\.mu must be a number .* got True \(bool\)"),
    (["grains.inertia=ball"], r"grains\.inertia must be one of 'disk', 'sphere'"),
    (["intruder.velocity=[0.1, -1]"], r"intruder\.velocity must be a number in \(0, 100\], "
                                      r"got -1"),
    (["intruder.velocity=[]"], r"intruder\.velocity must be"),
    (["run.dt=0.01"], r"run\.dt must be a number in \(0, 0\.001\]"),
    (["run.steps=150", "run.sample_every=100"], r"run\.steps \(150\) must be a multiple of "
                                                r"run\.sample_every \(100\)"),
    (["intruder.diameter=0.58", "system.h=0.3"], r"intruder\.diameter \(0\.58 m\) must leave "
                                                 r"room"),
    (["system.lx=0.05"], r"system\.lx \(0\.05 m\) must be at least intruder\.diameter"),
    (["run.transient=0.05"], r"run\.transient \(0\.05 m\) must be shorter than the "
                             r"intruder's travel \(0\.05 m\)"),
    (['packing.relax="adam"'], r"packing\.relax must be one of 'viscous', 'fire', got 'adam'"),
    (['packing.file="/nonexistent.data"'], r"packing\.file: /nonexistent\.data does not "
                                           r"exist"),
    (["system.h=-0.1"], r"system\.h must be a number in \(0, 100\]"),
    (["grains.disk_diameter=0"], r"grains\.disk_diameter must be a number in \(0, 1\]"),
    (["contact.kt=0"], r"contact\.kt must be a number in \(0, inf\], got 0: a sliding "
                       r"contact's spring is rescaled with m_eff gamma_t / kt"),
    (["contact.kt=[2e9, 0]"], r"contact\.kt must be a number in \(0, inf\], got 0"),
    (["phi=0.5"], r"--set takes table\.key=value"),
    (["system.phi"], r"--set takes table\.key=value"),
])
def test_bad_input_names_the_key(overrides, message):
    with pytest.raises(cfg.ConfigError, match=message):
        cfg.load(overrides=overrides)


def test_bad_files(tmp_path):
    with pytest.raises(cfg.ConfigError, match="not found"):
        cfg.load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[system\nphi = ")
    with pytest.raises(cfg.ConfigError, match="not valid TOML"):
        cfg.load(bad)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text("system = 3\n")
    with pytest.raises(cfg.ConfigError, match=r"\[system\] must be a table"):
        cfg.load(wrong)
    with pytest.raises(cfg.ConfigError, match="cannot be read"):
        cfg.load(tmp_path)  # a folder
    # a value refused names the file it came from
    wrong.write_text("[contact]\nmu = -1\n")
    with pytest.raises(cfg.ConfigError, match=f"^{wrong}: contact.mu must be"):
        cfg.load(wrong)


def test_kt_zero_would_give_nan_when_a_contact_slides():
    # why contact.kt = 0 is refused: an oblique frictional collision (mu = 0.1) slides
    import numpy as np

    import jaxgran as jg
    from helpers import two_disks

    atoms = two_disks(0.5, gap=1e-7, offset_y=0.008)
    system, state, _ = jg.from_atoms(atoms, periodic_y=True)
    final, _, _, _ = jg.simulate(state, system, jg.ContactParams(mu=0.1), 2e-6, 200,
                                 sample_every=200)
    assert np.all(np.isfinite(np.asarray(final.particles.velocity)))
    with pytest.raises(jg.SimulationError, match="non-finite positions"):
        jg.simulate(state, system, jg.ContactParams(kt=0.0, mu=0.1), 2e-6, 200,
                    sample_every=200)


def test_describe_lists_every_key():
    text = cfg.describe()
    for table, keys in cfg.SCHEMA.items():
        assert f"[{table}]" in text
        for name in keys:
            assert f"  {name} = " in text


def test_every_preset_in_configs_loads():
    from pathlib import Path

    presets = sorted((Path(__file__).parent.parent / "configs").glob("*.toml"))
    assert presets
    for path in presets:
        cfg.load(path)
    assert cfg.load(presets[[p.name for p in presets].index("default.toml")]) == cfg.load()
