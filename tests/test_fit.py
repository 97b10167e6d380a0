"""`jaxgran fit` (issue 20): parameters recovered from series jaxgran did not make (LAMMPS on
the same packing, known mu, k_n, gamma_n, a start 37-50% off each), from a `timeseries.csv`,
a parameter the series cannot identify refused, and the target readers' checks."""

import copy
import json

import numpy as np
import pytest

import jaxgran as jg
from jaxgran import cli
from jaxgran.io import run_folder
from jaxgran.io.errors import InputError
from jaxgran.io.lammps_data import write_data
from jaxgran.io.lammps_run import LammpsModel, lammps_available, run_lammps
from jaxgran.io.series import read_force_series, read_positions
from jaxgran.io.systems import squeezed_mixture
from jaxgran.study import config as cfg
from jaxgran.study import experiment
from jaxgran.study.fit import fit

DT = 2e-6
TRUE = dict(mu=0.5, kn=2.0e9, gamma_n=8.0e6)


def squeezed_box():
    """172 grains (half dumbbells) on a lattice between walls at +-0.08 m, given a converging
    flow `v_y -= 16 y` (1/s) onto the path of a 3 cm intruder at 0.5 m/s: over 3 000 steps
    the intruder meets grains in four oblique collisions (normal and tangential forces; the
    last slides: over the first 2 000 steps mu moves the series by only 1.6% of its RMS)."""
    return squeezed_mixture(intruder_velocity=0.5, lx=0.2, h=0.08, intruder_diameter=0.03,
                            seed=1)


def config_for(data, **contact):
    return cfg.load(overrides=[
        f'packing.file="{data}"', "grains.inertia=\"disk\"", "run.sample_every=10",
        f"run.dt={DT}", "intruder.velocity=0.5", "intruder.diameter=0.03", "system.lx=0.2",
        "system.h=0.08", *(f"contact.{k}={v}" for k, v in contact.items())])


@pytest.mark.lammps
@pytest.mark.skipif(not lammps_available(), reason="LAMMPS unavailable")
def lammps_target(tmp_path, dump_every=None):
    """LAMMPS run on the squeezed box at `TRUE`'s values: `(atoms, data file, target)`, the
    target LAMMPS's own fix ave/time file (every step from 0) cut to every 10th step; with
    `dump_every`, LAMMPS's dump of every atom is `tmp_path/lammps/dump.atoms`."""
    atoms = squeezed_box()
    data = tmp_path / "box.data"
    write_data(data, atoms)
    model = LammpsModel(kn=TRUE["kn"], kt=2.456e9, gamma_n=TRUE["gamma_n"], gamma_t=8.0e6,
                        mu=TRUE["mu"], dt=DT, inertia="disk", intruder_velocity=0.5)
    run_lammps(atoms, model, 3000, dump_every=dump_every, workdir=tmp_path / "lammps")
    lines = (tmp_path / "lammps" / "intruder_force.txt").read_text().splitlines()
    kept = [ln for ln in lines if ln.startswith("#") or int(ln.split()[0]) % 10 == 0]
    target = tmp_path / "target.txt"
    target.write_text("\n".join(kept) + "\n")
    return atoms, data, target


def test_fit_recovers_the_parameters_of_a_lammps_run(tmp_path):
    atoms, data, target = lammps_target(tmp_path)
    start = dict(mu=0.3, kn=3.0e9, gamma_n=5.0e6)  # -40%, +50%, -37.5%
    # in one stage: this series is four separate collisions, and from this start the fit of
    # all of it at once converges (the notebook shows the staged fit a dense packing needs)
    result = fit(config_for(data, **start), target,
                 ["contact.mu", "contact.kn", "contact.gamma_n"], tmp_path / "fit", stages=1,
                 quiet=True)
    assert result["misfit_start"] > 1e-2  # the start is visibly off
    for name, true in TRUE.items():
        entry = result["parameters"][f"contact.{name}"]
        assert entry["value"] == pytest.approx(true, rel=1e-2), (name, entry)
        assert entry["sensitivity"] > 0.01
        assert np.isfinite(entry["uncertainty"])
    assert result["misfit"] < 1e-10  # the same law: the series agree to near round-off
    assert result["windows"] == 3 and result["samples"] == 300
    saved = json.loads((tmp_path / "fit" / "fit.json").read_text())
    assert saved["parameters"] == result["parameters"]
    assert (tmp_path / "fit" / "fit.png").stat().st_size > 0


@pytest.mark.lammps
@pytest.mark.skipif(not lammps_available(), reason="LAMMPS unavailable")
def test_fit_recovers_the_parameters_of_a_lammps_run_from_forces_and_positions(tmp_path):
    """As above, with LAMMPS's dump of every atom's position every 100 steps (xu yu, sorted
    by id, walls and the intruder included) as the second term of the misfit."""
    atoms, data, target = lammps_target(tmp_path, dump_every=100)
    start = dict(mu=0.3, kn=3.0e9, gamma_n=5.0e6)  # -40%, +50%, -37.5%
    result = fit(config_for(data, **start), target,
                 ["contact.mu", "contact.kn", "contact.gamma_n"], tmp_path / "fit", stages=1,
                 positions=tmp_path / "lammps" / "dump.atoms", positions_weight=1e3,
                 quiet=True)
    # most of the grains' motion is the imposed flow, which no contact parameter changes:
    # relative to it the start is off by 4e-5 (the force by 9e-2), so the weight 1e3 makes
    # the positions about a third of the start's misfit
    entry = result["positions"]
    grains = int(np.sum(np.isin(atoms.types, (1, 2))))
    assert (entry["frames"], entry["atoms"]) == (30, grains)  # steps 100 ... 3000
    assert entry["ignored"] == len(atoms.ids) - grains  # the walls and the intruder
    assert entry["misfit_start"] * entry["weight"] > 0.2 * result["force_misfit_start"]
    assert entry["misfit"] < 1e-10 and result["misfit"] < 1e-10
    assert result["misfit"] == pytest.approx(result["force_misfit"] + entry["misfit"])
    for name, true in TRUE.items():
        value = result["parameters"][f"contact.{name}"]["value"]
        assert value == pytest.approx(true, rel=1e-2), (name, value)
    saved = json.loads((tmp_path / "fit" / "fit.json").read_text())
    assert saved["positions"]["misfit"] == entry["misfit"]


@pytest.fixture(scope="module")
def head_on(tmp_path_factory):
    """A 1 cm disk thrown head-on at a 2 cm intruder (no tangential force at all), and the
    `timeseries.csv` jaxgran writes of it at the default contact law."""
    folder = tmp_path_factory.mktemp("head_on")
    atoms = jg.AtomData(
        ids=np.array([1, 2]), types=np.array([3, 1]), molecule=np.array([1, 2]),
        position=np.array([[0.0, 0.0], [0.0155, 0.0]]), diameter=np.array([0.02, 0.01]),
        velocity=np.array([[0.0, 0.0], [-1.0, 0.0]]), omega=np.array([0.0, 0.0]),
        box=(-0.05, 0.05, -0.05, 0.05))
    write_data(folder / "two.data", atoms)
    system, state, _ = jg.from_atoms(atoms, 20.0, "disk", intruder_velocity=0.01)
    _, _, samples, _ = jg.simulate(state, system, jg.ContactParams(), DT, 1000,
                                   sample_every=10)
    run_folder.write_timeseries(folder / "timeseries.csv", samples)
    config = cfg.load(overrides=[f'packing.file="{folder / "two.data"}"',
                                 "grains.inertia=\"disk\"", "run.sample_every=10",
                                 "intruder.velocity=0.01", "intruder.diameter=0.02",
                                 "system.lx=0.1", "system.h=0.05"])
    return folder, config


def test_fit_reads_a_jaxgran_timeseries(head_on, tmp_path):
    folder, config = head_on
    config = copy.deepcopy(config)  # the fixture's, shared by the module's tests, unchanged
    config["contact"]["kn"] = 2.8e9  # 40% off
    result = fit(config, folder / "timeseries.csv", ["contact.kn"], tmp_path, quiet=True)
    assert result["columns"] == ["intruder_fx", "intruder_fy"]
    assert result["parameters"]["contact.kn"]["value"] == pytest.approx(2.0e9, rel=1e-6)


def test_a_parameter_the_series_cannot_identify_is_refused(head_on, tmp_path, capsys):
    folder, config = head_on
    cfg.save(config, tmp_path / "config.toml")
    argv = ["fit", str(tmp_path / "config.toml"), "--target", str(folder / "timeseries.csv"),
            "--fit", "contact.kn,contact.mu", "--out", str(tmp_path / "out"), "--quiet"]
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert "contact.mu cannot be identified from this series" in err
    assert "contact.kn" not in err.split("contact.mu")[0].split(":", 1)[1]  # kn is fine
    assert not (tmp_path / "out" / "fit.json").exists()


LAMMPS_HEADER = "# Time-averaged data for fix f\n# TimeStep c_f[1] c_f[2]\n"


@pytest.mark.parametrize("text, kwargs, message", [
    (LAMMPS_HEADER.replace("c_f[2]", "c_f[2] c_f[3]") + "10 1 2 3\n20 1 2 3\n", {},
     "3 value columns"),
    ("# Time-averaged data for fix f\n# TimeStep Number-of-rows\n10 2\n1 2 3\n", {},
     "mode vector"),
    (LAMMPS_HEADER + "10 1 2\n20 1 2\n40 1 2\n", {}, "evenly spaced"),
    (LAMMPS_HEADER + "15 1 2\n30 1 2\n", {"step_offset": 0}, None),
    (LAMMPS_HEADER + "10 0 0\n20 0 0\n", {}, "zero at every sample"),
    (LAMMPS_HEADER + "10 1 nan\n20 1 2\n", {}, "NaN"),
    ("step,drag\n10,1\n20,2\n", {}, "no column intruder_fx"),
    ("t,Fx\n2e-5,1\n4e-5,2\n", {"columns": "Fx"}, "time step run.dt is needed"),
    ("t,Fx\n2.5e-5,1\n5e-5,2\n", {"columns": "Fx", "dt": 2e-6}, "not whole numbers"),
    ("step,intruder_fx\n10,1\n", {}, "fewer than two samples"),
    (b"\xff\xfe step", {}, "not a text file"),
])
def test_a_target_that_cannot_be_used_names_the_file_and_the_fault(tmp_path, text, kwargs,
                                                                    message):
    path = tmp_path / "target.txt"
    path.write_bytes(text) if isinstance(text, bytes) else path.write_text(text)
    if message is None:  # 15, 30: a first sample at the spacing is fine
        series = read_force_series(path, **kwargs)
        assert series.spacing == 15 and series.force.shape == (2, 2)
        return
    with pytest.raises(InputError, match=message) as err:
        read_force_series(path, **kwargs)
    assert str(path) in str(err.value)


def test_a_target_is_read_with_times_offsets_and_named_columns(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("t,Fy,Fx\n0,0,0\n2e-5,-1,1\n4e-5,-2,2\n")
    series = read_force_series(path, columns="Fx,Fy", dt=2e-6)
    assert series.step.tolist() == [10, 20]  # step 0 (the packing) is dropped
    assert series.force.tolist() == [[1, -1], [2, -2]]
    lammps = tmp_path / "l.txt"
    lammps.write_text(LAMMPS_HEADER + "1000 0 0\n1010 3 4\n1020 5 6\n")
    series = read_force_series(lammps, step_offset=1000)
    assert series.step.tolist() == [10, 20] and series.columns == ("c_f[1]", "c_f[2]")
    only_y = tmp_path / "y.csv"
    only_y.write_text("step,intruder_fy\n10,1\n20,2\n")
    assert read_force_series(only_y).components == ("y",)  # not fitted as the x component


# --------------------------------------------------------------------------------------------
# the positions term (--positions DUMP)


@pytest.fixture(scope="module")
def head_on_run(head_on, tmp_path_factory):
    """`jaxgran run` of the head-on packing at the default law, 1 000 steps: its
    `timeseries.csv` and its `trajectory.dump` (a frame every 100 steps, step 0 included)."""
    _, config = head_on
    folder = tmp_path_factory.mktemp("head_on_run")
    run_config = copy.deepcopy(config)
    run_config["contact"]["kn"] = 2.0e9  # the default law's, as `head_on`'s series
    run_config["run"].update(steps=1000, transient=0.0)
    run_config["output"].update(dump_every=100)
    experiment.run(run_config, folder, quiet=True)
    return folder


def test_a_dump_jaxgran_wrote_of_the_same_run_has_no_positions_misfit(head_on, head_on_run,
                                                                      tmp_path):
    _, config = head_on
    config = copy.deepcopy(config)
    config["contact"]["kn"] = 2.0e9  # the run's
    result = fit(config, head_on_run / "timeseries.csv", ["contact.kn"], tmp_path, stages=1,
                 positions=head_on_run / "trajectory.dump", quiet=True)
    entry = result["positions"]
    # 10 frames after step 0 of the disk; the intruder's position is prescribed: left out
    assert (entry["frames"], entry["atoms"], entry["ignored"]) == (10, 1, 1)
    assert (entry["first_step"], entry["last_step"], entry["weight"]) == (100, 1000, 1.0)
    assert entry["misfit_start"] < 1e-24 and entry["misfit"] < 1e-24  # round-off only
    assert result["misfit_start"] < 1e-20
    assert result["parameters"]["contact.kn"]["value"] == pytest.approx(2.0e9, rel=1e-6)
    saved = json.loads((tmp_path / "fit.json").read_text())
    assert saved["positions"]["frames"] == 10 and len(saved["positions"]["misfit_by_frame"]) == 10


def test_positions_alone_pull_a_parameter_back(head_on, head_on_run, tmp_path):
    """kn 40% off, the force term weighted down to nothing: the positions recover it."""
    _, config = head_on
    config = copy.deepcopy(config)
    config["contact"]["kn"] = 2.8e9
    result = fit(config, head_on_run / "timeseries.csv", ["contact.kn"], tmp_path, stages=1,
                 positions=head_on_run / "trajectory.dump", positions_weight=1e6, quiet=True)
    entry = result["positions"]
    assert entry["misfit_start"] > 1e-6 and entry["misfit"] < 1e-6 * entry["misfit_start"]
    assert result["parameters"]["contact.kn"]["value"] == pytest.approx(2.0e9, rel=1e-4)


def dump_text(*frames, names="id type x y"):
    """A LAMMPS text dump: `frames` are `(timestep, rows)`, each row a tuple of values."""
    out = []
    for step, rows in frames:
        out += ["ITEM: TIMESTEP", str(step), "ITEM: NUMBER OF ATOMS", str(len(rows)),
                "ITEM: BOX BOUNDS pp ff pp", "-0.05 0.05", "-0.05 0.05", "-0.5 0.5",
                f"ITEM: ATOMS {names}"] + [" ".join(map(str, r)) for r in rows]
    return "\n".join(out) + "\n"


def test_a_dump_is_read_in_any_column_and_row_order(tmp_path):
    path = tmp_path / "d.dump"
    path.write_text(dump_text((1000, [(1.0, 1, 1, 0.5, 0.0), (2.0, 2, 2, 0.1, 0.0)]),
                              (1010, [(4.0, 2, 2, 0.2, 0.0), (3.0, 1, 1, 0.6, 0.0)]),
                              names="yu mol id xu vx"))
    frames = read_positions(path, step_offset=1000)  # step 1000 (the packing) left out
    assert frames.step.tolist() == [10] and frames.ids.tolist() == [1, 2]
    assert frames.position.tolist() == [[[0.6, 3.0], [0.2, 4.0]]]
    assert frames.columns == ("xu", "yu")


DUMP_ROWS = [(1, 3, 0.0, 0.0), (2, 1, 0.015, 0.0)]  # the head-on packing: intruder, disk


@pytest.mark.parametrize("text, message", [
    ("", "no dump frames"),
    ("step,x,y\n10,0,0\n", "no dump frames"),
    (dump_text((10, DUMP_ROWS), names="id type vx vy"), "no columns 'x y'"),
    (dump_text((10, [r[1:] for r in DUMP_ROWS]), names="type x y"), "no 'id' column"),
    (dump_text((10, DUMP_ROWS + [(7, 1, 0.0, 0.01)])), "atom ids 7 (1 in all) are not in"),
    (dump_text((10, DUMP_ROWS), (15, DUMP_ROWS)), "step 15 is not on the run's grid"),
    (dump_text((10, DUMP_ROWS), (2000, DUMP_ROWS)), "step 2000 is not on the run's grid"),
    (dump_text((10, DUMP_ROWS), (20, DUMP_ROWS[:1])), "other atoms than the first"),
    (dump_text((10, DUMP_ROWS[:1])), "no grain"),
    (dump_text((20, DUMP_ROWS), (10, DUMP_ROWS)), "must increase"),
    (dump_text((10, [(1, 3, 0.0, 0.0), (2, 1, "nan", 0.0)])), "NaN"),
    (dump_text((10, DUMP_ROWS)).replace("0.015", "x"), "not a usable LAMMPS text dump"),
    (dump_text((10, DUMP_ROWS)).rsplit("\n", 2)[0] + "\n", "incomplete frame"),
])
def test_a_positions_dump_that_cannot_be_used_names_the_file_and_the_fault(
        head_on, tmp_path, capsys, text, message):
    folder, config = head_on
    cfg.save(config, tmp_path / "config.toml")
    dump = tmp_path / "positions.dump"
    dump.write_text(text)
    argv = ["fit", str(tmp_path / "config.toml"), "--target", str(folder / "timeseries.csv"),
            "--fit", "contact.kn", "--positions", str(dump), "--out", str(tmp_path / "out"),
            "--quiet"]
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert str(dump) in err and message in err, err
    assert not (tmp_path / "out").exists()
