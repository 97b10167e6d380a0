"""Broken inputs, every command: one line on stderr naming the file and the fault, exit status
2, no traceback, nothing left behind that looks like a result, and nothing compiled or run
(issue 18). The corpus is made from a good packing file by the edits a user's file might have
suffered: cut short, a nan, a wrong count, a missing section, three lobes in one molecule, an
unknown atom type, two atoms on top of each other; plus a bad config file, a checkpoint of
another config or packing, a broken checkpoint, a scan folder with a member missing and an
output folder that does not exist.
"""

import json
import subprocess
import sys

import numpy as np
import pytest

from jaxgran import cli, experiment, sensitivity, sweeps
from jaxgran.study import fit as fit_module
from jaxgran import config as cfg
from jaxgran.inputs import config_fingerprint, read_packing, velocity_note
from jaxgran.lammps_data import write_data
from jaxgran.packing import random_insertion

SETS = ["system.lx=0.15", "system.h=0.06", "intruder.diameter=0.02", "run.steps=600",
        "run.transient=0"]


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A loose packing (164 atoms) as a LAMMPS data file's lines."""
    path = tmp_path_factory.mktemp("good") / "good.data"
    write_data(path, random_insertion(0.15, 0.06, 0.45, 0.5, intruder_diameter=0.02, seed=1))
    return path.read_text().splitlines()


def atom_line(lines, atom_id):
    start = lines.index("Atoms # hybrid") + 2
    for k in range(start, len(lines)):
        if lines[k].split()[0] == str(atom_id):
            return k
    raise KeyError(atom_id)


def edit_column(lines, atom_id, column, value):
    out = list(lines)
    k = atom_line(out, atom_id)
    cols = out[k].split()
    cols[column] = value
    out[k] = " ".join(cols)
    return out


def truncated(lines):
    k = atom_line(lines, 60)
    return lines[:k] + [lines[k][: len(lines[k]) // 2]]


def overlapping(lines):
    # atom 1 (a disk) put 1 mm from atom 2 (a lobe): they overlap by most of a radius
    x, y = (float(v) for v in lines[atom_line(lines, 2)].split()[2:4])
    return edit_column(edit_column(lines, 1, 2, repr(x + 1e-3)), 1, 3, repr(y))


#: name -> (edit of the good file's lines, what the message must say)
BROKEN = {
    "truncated": (truncated, "Atoms line has 4 columns, expected 11"),
    "nan": (lambda lines: edit_column(lines, 5, 2, "nan"), "atom 5 has a non-finite position"),
    "count": (lambda lines: [ln.replace("164 atoms", "170 atoms") for ln in lines],
              "header says 170 atoms but the Atoms section has 164 lines"),
    "no_atoms": (lambda lines: lines[: lines.index("Atoms # hybrid")], "no Atoms section"),
    "no_box": (lambda lines: [ln for ln in lines if not ln.endswith("xlo xhi")],
               "no 'xlo xhi' line"),
    "odd_lobes": (lambda lines: edit_column(lines, 4, 7, "2"),
                  "molecule id 2 is shared by 3 atoms"),
    "unknown_type": (lambda lines: edit_column(lines, 1, 1, "7"),
                     "atom 1 has unknown atom type 7"),
    "overlap": (overlapping, "atoms 1 and 2 overlap by"),
}


def outcome(argv, capsys):
    """Exit status and stderr of `jaxgran ARGV` run in this process."""
    try:
        status = cli.main(argv)
    except SystemExit as exit_:
        status = exit_.code
    return status, capsys.readouterr().err


def assert_refused(status, err, name, message=""):
    assert status == 2, err
    assert "Traceback" not in err
    assert err.endswith("\n") and err.count("\n") == 1, err  # one line
    assert name in err and message in err, err


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if anything would be simulated."""
    def fail(*args, **kwargs):
        pytest.fail("work was done")

    monkeypatch.setattr(experiment, "simulate", fail)
    monkeypatch.setattr(sweeps, "_run_group", fail)
    monkeypatch.setattr(sensitivity, "simulate", fail)
    monkeypatch.setattr(fit_module, "_Model", fail)


TARGET = "step,intruder_fx,intruder_fy\n100,-1.0,0.1\n200,-2.0,0.2\n"


def argv_for(command, data, tmp_path):
    """The command line of `command` on a config whose packing.file is `data`."""
    out = str(tmp_path / "out")
    sets = sum((["--set", s] for s in SETS + [f'packing.file="{data}"']), [])
    if command == "sweep":
        config = cfg.load(overrides=SETS + [f'packing.file="{data}"'])
        cfg.save(config, tmp_path / "scan.toml")
        return ["sweep", str(tmp_path / "scan.toml"), "--out", out]
    if command == "sens":
        return ["sens", "--wrt", "contact.mu", "--out", out, *sets]
    if command == "fit":
        (tmp_path / "target.csv").write_text(TARGET)
        return ["fit", "--fit", "contact.mu", "--target", str(tmp_path / "target.csv"),
                "--out", out, *sets]
    return [command, "--out", out, *sets]


@pytest.mark.parametrize("command", ["run", "scan", "sweep", "sens", "fit"])
@pytest.mark.parametrize("case", sorted(BROKEN))
def test_a_broken_data_file_is_one_line_and_status_2(case, command, good, tmp_path, capsys,
                                                     no_work):
    edit, message = BROKEN[case]
    data = tmp_path / f"{case}.data"
    data.write_text("\n".join(edit(good)) + "\n")
    status, err = outcome(argv_for(command, data, tmp_path), capsys)
    assert_refused(status, err, data.name, message)
    assert err.startswith(f"jaxgran {command}: ")
    assert not (tmp_path / "out").exists()  # nothing that looks like a result


@pytest.mark.parametrize("command", ["run", "scan", "sens", "pack", "fit"])
def test_a_broken_config_file_is_one_line_and_status_2(command, tmp_path, capsys, no_work):
    bad = tmp_path / "bad.toml"
    bad.write_text("[system\nphi = ")
    argv = [command, str(bad), "--out", str(tmp_path / "out")]
    if command == "sens":
        argv += ["--wrt", "contact.mu"]
    if command == "fit":
        (tmp_path / "target.csv").write_text(TARGET)
        argv += ["--fit", "contact.mu", "--target", str(tmp_path / "target.csv")]
    status, err = outcome(argv, capsys)
    assert_refused(status, err, str(bad), "is not valid TOML")
    refused = tmp_path / "refused.toml"
    refused.write_text("[contact]\nkt = 0\n")
    status, err = outcome([*argv[:1], str(refused), *argv[2:]], capsys)
    assert_refused(status, err, str(refused), "contact.kt must be a number in (0, inf]")
    assert not (tmp_path / "out").exists()


def test_pack_into_a_missing_folder_is_refused_before_packing(tmp_path, capsys, monkeypatch):
    from jaxgran import packing

    monkeypatch.setattr(packing, "make_packing", lambda *a, **k: pytest.fail("work was done"))
    target = tmp_path / "missing" / "p.data"
    status, err = outcome(["pack", "--out", str(target)], capsys)
    assert_refused(status, err, str(target), "does not exist")


@pytest.fixture
def run_folder(good, tmp_path):
    """A run folder as a run with checkpoints leaves it when killed: its config, its packing
    and a checkpoint at step 200 written by `experiment.save_checkpoint`."""
    from jaxgran import neighbors as nl
    from jaxgran.systems import from_atoms

    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "packing.data").write_text("\n".join(good) + "\n")
    config = cfg.load(overrides=SETS + ["run.checkpoint_every=200",
                                        f'packing.file="{folder / "packing.data"}"'])
    cfg.save(config, folder / "config.toml")
    atoms = read_packing(folder / "packing.data", config, warn=False)
    system, state, _ = from_atoms(atoms, intruder_velocity=0.25)
    lists = nl.allocate(state, system, 0.001)
    state = experiment.replace(state, step=np.int64(200), springs=nl.empty_springs(lists))
    experiment.save_checkpoint(folder, state, lists, dict(
        steps_done=200, wall_time_s=1.0, skin=0.001, n_grains=system.n_grains,
        source=dict(source="file"), config=config_fingerprint(config)))
    return folder, config


def assert_resume_refused(folder, capsys, message):
    """`jaxgran resume folder` exits non-zero with a one-line error naming checkpoint.npz
    and `message`, and writes nothing into the folder (the tests' `no_work` fixture fails
    any run that starts)."""
    before = sorted(p.name for p in folder.iterdir())
    status, err = outcome(["resume", str(folder)], capsys)
    assert_refused(status, err, "checkpoint.npz", message)
    assert sorted(p.name for p in folder.iterdir()) == before  # nothing written


def test_resume_refuses_a_checkpoint_of_another_config(run_folder, capsys, no_work):
    folder, config = run_folder
    # the user's config.toml now says mu = 0.3: the checkpoint is of the run at mu = 0.5
    cfg.save(dict(config, contact=dict(config["contact"], mu=0.3)), folder / "config.toml")
    assert_resume_refused(folder, capsys, "was written by a run of another config")


def test_resume_refuses_a_checkpoint_of_another_packing(run_folder, capsys, no_work):
    folder, config = run_folder
    write_data(folder / "packing.data", random_insertion(0.15, 0.06, 0.45, 0.5,
                                                         intruder_diameter=0.02, seed=2))
    assert_resume_refused(folder, capsys, "grains")


def test_resume_refuses_a_broken_checkpoint(run_folder, capsys, no_work):
    folder, _ = run_folder
    (folder / "checkpoint.npz").write_bytes(b"not a zip file")
    assert_resume_refused(folder, capsys, "is not a readable checkpoint")


def test_resume_of_a_missing_folder(tmp_path, capsys):
    status, err = outcome(["resume", str(tmp_path / "nowhere")], capsys)
    assert_refused(status, err, "nowhere", "no such folder")


def test_plot_refuses_a_scan_folder_with_a_member_missing(tmp_path, capsys):
    folder = tmp_path / "scan"
    folder.mkdir()
    header = ("contact.mu,drag_mean,drag_err,contacts_mean,velocity,travel,steps,n_grains,"
              "wall_time_s,batch,error,folder")
    rows = [f"{mu},1.0,0.1,1.0,0.25,0.05,600,80,1.0,0,,{name}"
            for mu, name in ((0.3, "000_mu=0.3"), (0.5, "001_mu=0.5"))]
    (folder / "scan.csv").write_text("\n".join([header, *rows]) + "\n")
    (folder / "scan.json").write_text(json.dumps({"axes": ["contact.mu"], "series": []}))
    (folder / "000_mu=0.3").mkdir()
    status, err = outcome(["plot", str(folder)], capsys)
    assert_refused(status, err, "001_mu=0.5", "which is missing")
    assert not list(folder.glob("*.png"))
    status, err = outcome(["plot", str(tmp_path / "nowhere")], capsys)
    assert_refused(status, err, "nowhere", "no such folder")


def test_the_command_itself_exits_2_with_one_line(good, tmp_path):
    data = tmp_path / "nan.data"
    data.write_text("\n".join(edit_column(good, 5, 2, "nan")) + "\n")
    sets = sum((["--set", s] for s in SETS + [f'packing.file="{data}"']), [])
    out = subprocess.run([sys.executable, "-m", "jaxgran.cli", "run", "--out",
                          str(tmp_path / "out"), *sets], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 2
    assert out.stderr == f"jaxgran run: {data}: atom 5 has a non-finite position\n"
    assert out.stdout == "" and not (tmp_path / "out").exists()


# --------------------------------------------------------------------------------------------
# data-file velocities that a run does not use (issue 18, item 5)


def test_velocities_a_run_replaces_are_named(good, tmp_path, capsys):
    from jaxgran.lammps_data import read_data

    path = tmp_path / "good.data"
    path.write_text("\n".join(good) + "\n")
    config = cfg.load(overrides=SETS)
    atoms = read_packing(path, config)  # jaxgran's own packing: rigid lobes, walls at rest
    assert capsys.readouterr().err == ""
    # one lobe of dumbbell (2, 3) given another velocity, one wall disk moving
    v = atoms.velocity.copy()
    v[1] = (0.1, 0.0)
    wall = int(np.flatnonzero(atoms.types == 4)[0])
    v[wall] = (0.0, 0.02)
    moved = tmp_path / "moved.data"
    write_data(moved, atoms.replace(velocity=v))
    read_packing(moved, config)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(moved) in err
    assert "velocities of 3 atoms (2 dumbbell lobes, 1 wall disks) are not used" in err
    # the rigid motion of two equal lobes (disk inertia 1/2 m R^2 each): the mean velocity
    # and the spin of the angular momentum about the centre
    p1, p2 = atoms.position[1], atoms.position[2]
    radius = 0.5 * atoms.diameter[1]
    r = 0.5 * (p1 - p2)  # lobe 1 from the centre (lobe 2 at -r); unit mass
    spin = (r[0] * v[1, 1] - r[1] * v[1, 0]) / (2 * r @ r + radius**2)
    rigid = [0.5 * v[1] + sign * spin * np.array([-r[1], r[0]]) for sign in (1, -1)]
    lobes = max(max(np.hypot(*(rigid[k] - v[1 + k])), abs(spin) * radius) for k in (0, 1))
    assert f"largest difference {max(lobes, 0.02):.3g} m/s" in err
    # a file whose velocities are what the run uses: no warning
    used = v.copy()
    used[wall] = 0.0
    used[1:3] = rigid
    omega = atoms.omega.copy()
    omega[1:3] = spin
    write_data(tmp_path / "used.data", atoms.replace(velocity=used, omega=omega))
    assert velocity_note(read_data(tmp_path / "used.data"), "used.data") == ""


@pytest.mark.parametrize("args, name, message", [
    (["--fit", "contact.friction"], "--fit", "contact.friction is not a continuous parameter"),
    (["--fit", "contact.mu,contact.mu"], "--fit", "named twice"),
    (["--fit", "contact.mu", "--window", "150"], "--window", "multiple of the target's spacing"),
    (["--fit", "contact.mu", "--iterations", "0"], "--iterations", "at least 1"),
    (["--fit", "contact.mu", "--columns", "Fx"], "target.csv", "no column Fx"),
    (["--fit", "intruder.velocity"], "--fit", "intruder.velocity cannot be fitted"),
    (["--fit", "contact.mu", "--set", "system.lx=[0.2, 0.3]"], "system.lx", "list"),
])
def test_fit_arguments_are_checked_before_anything_runs(args, name, message, tmp_path, capsys,
                                                        no_work):
    (tmp_path / "target.csv").write_text(TARGET)
    status, err = outcome(["fit", "--target", str(tmp_path / "target.csv"), *args,
                           "--out", str(tmp_path / "out")], capsys)
    assert_refused(status, err, name, message)
    assert not (tmp_path / "out").exists()


def test_fit_refuses_a_missing_target(tmp_path, capsys, no_work):
    missing = tmp_path / "nowhere.csv"
    status, err = outcome(["fit", "--target", str(missing), "--fit", "contact.kn"], capsys)
    assert_refused(status, err, str(missing), "cannot read the target series")
