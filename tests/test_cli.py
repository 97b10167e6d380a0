"""The `jaxgran` command as a user types it."""

import subprocess
import sys

import pytest

from jaxgran.lammps_data import write_data
from jaxgran.packing import random_insertion


def jaxgran(*args):
    return subprocess.run([sys.executable, "-m", "jaxgran.cli", *args], capture_output=True,
                          text=True, timeout=600)


def test_run_prints_the_drag_with_an_error_bar(tmp_path):
    packing = tmp_path / "p.data"
    write_data(packing, random_insertion(0.15, 0.06, 0.45, 0.5, intruder_diameter=0.02,
                                         seed=1))
    sets = ["system.lx=0.15", "system.h=0.06", "intruder.diameter=0.02", "run.steps=600",
            "run.transient=0", f'packing.file="{packing}"']
    out = jaxgran("run", "--out", str(tmp_path / "out"), "--quiet",
                  *sum((["--set", s] for s in sets), []))
    assert out.returncode == 0, out.stderr
    line = out.stdout.strip().splitlines()[-1]
    assert line.startswith("drag = ") and " +- " in line and "N_c = " in line
    assert (tmp_path / "out" / "summary.json").exists()


@pytest.mark.parametrize("args, message", [
    (["--set", "system.dumbbell_fraction=2"],
     "system.dumbbell_fraction must be a number in [0, 1], got 2"),
    (["--set", "run.steps=150"], "run.steps (150) must be a multiple of run.sample_every (100)"),
    (["--set", "run.dt=0.01"], "run.dt must be a number in (0, 0.001], got 0.01"),
    (["--set", "contact.mu=-1"], "contact.mu must be a number in [0, 10], got -1"),
    (["--set", "contact.friction=1"], "unknown key contact.friction"),
    (["--set", "intruder.velocity=[0.1, 0.2]"], "jaxgran scan"),
])
def test_bad_options_are_refused_with_the_allowed_range(args, message, capsys, monkeypatch):
    from jaxgran import cli, experiment

    monkeypatch.setattr(experiment, "run", lambda *a, **k: pytest.fail("work was done"))
    with pytest.raises(SystemExit) as exit_:
        cli.main(["run", *args])  # refused before anything is built or compiled
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err


def test_help_lists_the_config_keys(capsys):
    from jaxgran import cli

    with pytest.raises(SystemExit) as exit_:
        cli.main(["run", "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    for line in ("[system]", "  phi = 0.77", "[packing]", "  file = ''", "  checkpoint_every"):
        assert line in text


@pytest.mark.parametrize("args, message", [
    (["--set", "contact.kn=[2e9, 2e13]"], "scan member contact.kn = 2e+13: run.dt"),
    (["--set", "contact.mu=[0.5, -1]"], "contact.mu must be a number in [0, 10], got -1"),
    (["--set", "intruder.diameter=[0.03, 0.5]"], "intruder.diameter (0.5 m) must leave room"),
])
def test_a_bad_scan_member_is_refused_before_anything_runs(args, message, capsys, monkeypatch):
    from jaxgran import cli, sweeps

    monkeypatch.setattr(sweeps, "scan", lambda *a, **k: pytest.fail("work was done"))
    with pytest.raises(SystemExit) as exit_:
        cli.main(["scan", *args])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err


def test_native_says_which_force_path_runs_and_why(monkeypatch, tmp_path):
    from jaxgran.core import native

    out = jaxgran("native")
    expected = 0 if native.available() else 1
    assert out.returncode == expected, out.stdout + out.stderr
    assert out.stdout.startswith("jaxgran native: " + ("in use: " if expected == 0 else
                                                       "not in use"))
    monkeypatch.setenv("JAXGRAN_NATIVE", "off")
    out = jaxgran("native")
    assert out.returncode == 1
    assert out.stdout.strip() == ("jaxgran native: not in use, the JAX contact law runs "
                                  "instead: JAXGRAN_NATIVE=off")
    monkeypatch.setenv("JAXGRAN_NATIVE", "require")
    monkeypatch.setenv("CXX", str(tmp_path / "no-such-compiler"))
    monkeypatch.setenv("JAXGRAN_CACHE_DIR", str(tmp_path / "cache"))  # no cached build
    out = jaxgran("native")
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert "no C++ compiler found" in out.stdout
