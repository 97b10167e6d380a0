"""The packing store and `jaxgran pack` (issue: packings): a packing asked for twice is made
once; the key follows the parameters that decide the packing and nothing else."""

import dataclasses
import re

import numpy as np
import pytest

from jaxgran import cli
from jaxgran import config as cfg
from jaxgran import packing, store
from jaxgran.compression import PackingError
from jaxgran.lammps_data import read_data

LOOSE = ["system.phi=0.43", "system.lx=0.3", "system.h=0.1", "intruder.diameter=0.03"]


def test_key_follows_the_packing_parameters_only():
    base = cfg.load(overrides=LOOSE)
    same = [cfg.load(overrides=LOOSE + [o]) for o in
            ("packing.retries=7", "contact.mu=0", "intruder.velocity=0.01", "run.dt=1e-6",
             "output.dir=elsewhere", "packing.store=/tmp/x")]
    different = [cfg.load(overrides=LOOSE + [o]) for o in
                 ("system.seed=1", "system.phi=0.42", "system.dumbbell_fraction=0.3",
                  "grains.lobe_diameter=0.006", "intruder.diameter=0.04",
                  "packing.strain_rate=2", "packing.mu=0.5")]
    key = store.packing_key(base)
    assert all(store.packing_key(c) == key for c in same)
    assert len({store.packing_key(c) for c in different} | {key}) == len(different) + 1


def test_a_packing_is_made_once_then_reloaded(tmp_path, monkeypatch):
    config = cfg.load(overrides=LOOSE + [f"packing.store={tmp_path}"])
    atoms, record = packing.make_packing(config)
    assert not record["from_store"] and record["seed"] == 0
    assert record["homogeneity"]["ok"]
    key = store.packing_key(config)
    assert (tmp_path / f"{key}.data").exists() and (tmp_path / f"{key}.json").exists()

    def no_generation(*args, **kwargs):
        raise AssertionError("the stored packing should have been used")

    monkeypatch.setattr(packing, "generate", no_generation)
    again, record2 = packing.make_packing(config)
    assert record2["from_store"] and record2["key"] == key
    np.testing.assert_array_equal(again.ids, atoms.ids)
    np.testing.assert_array_equal(again.position, atoms.position)  # exact through the file
    np.testing.assert_array_equal(again.diameter, atoms.diameter)
    np.testing.assert_array_equal(again.molecule, atoms.molecule)


def test_a_failing_packing_is_regenerated_with_the_next_seed(monkeypatch):
    from jaxgran import homogeneity

    config = cfg.load(overrides=LOOSE + ["packing.store=none", "packing.retries=2"])
    real_check, seen = homogeneity.check, []

    def first_fails(atoms, h, **kw):
        result = real_check(atoms, h, **kw)
        seen.append(result)
        return result if len(seen) > 1 else dataclasses.replace(result, ok=False)

    monkeypatch.setattr(homogeneity, "check", first_fails)
    atoms, record = packing.make_packing(config)
    assert record["seed"] == 1 and record["requested_seed"] == 0 and len(seen) == 2
    # every attempt failing is an error that names the knob and keeps the last attempt
    monkeypatch.setattr(homogeneity, "check",
                        lambda a, h, **kw: dataclasses.replace(real_check(a, h, **kw), ok=False))
    with pytest.raises(PackingError, match=r"packing\.retries = 2") as err:
        packing.make_packing(config)
    assert err.value.atoms is not None


def test_pack_command_writes_a_lammps_data_file(tmp_path, capsys):
    out = tmp_path / "p.data"
    code = cli.main(["pack", "--out", str(out), "--no-store"] + sum(
        (["--set", o] for o in LOOSE), []))
    assert code == 0
    atoms = read_data(out)
    assert packing.grain_area_fraction(atoms, 0.1) == pytest.approx(0.43, rel=2e-3)
    printed = capsys.readouterr().out
    assert "phi = 0.4" in printed and "homogeneous" in printed


@pytest.mark.parametrize("overrides, message", [
    (["system.phi=0.9"], r"system\.phi must be a number in \(0, 0\.88\]"),
    (["system.h=0.02"], r"intruder\.diameter"),
    (["system.lx=-1"], r"system\.lx must be a number in \(0, 100\]"),
])
def test_pack_refuses_bad_requests_before_any_work(tmp_path, capsys, overrides, message,
                                                  monkeypatch):
    monkeypatch.setattr(packing, "generate", lambda *a, **k: pytest.fail("work was done"))
    with pytest.raises(SystemExit) as err:
        cli.main(["pack", "--out", str(tmp_path / "x.data")]
                 + sum((["--set", o] for o in overrides), []))
    assert err.value.code == 2
    assert re.search(message, capsys.readouterr().err)
