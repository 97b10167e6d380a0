"""Scans as batches (issue 6): a batched scan equals separate runs member by member, the batch
axis sharded over two host devices equals the unsharded batch, and the scan's table and fits."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from jaxgran import config as cfg
from jaxgran import experiment, sweeps

# the small system of test_experiment (167 grains), so compiled single-run chunks are shared
SMALL = ["system.lx=0.2", "system.h=0.08", "intruder.diameter=0.03", "run.sample_every=100",
         "run.transient=0", "packing.store=none"]
# two speeds over the same travel: 4000 and 2000 steps, so the faster member leaves the batch
SCAN = ["intruder.velocity=[0.25, 0.5]", "intruder.travel=0.002"]


def scan_config(packing_file, *more):
    return cfg.load(overrides=SMALL + SCAN + [f'packing.file="{packing_file}"', *more])


@pytest.fixture(scope="module")
def scanned(packing_file, tmp_path_factory):
    folder = tmp_path_factory.mktemp("scan")
    rows = sweeps.scan(scan_config(packing_file), folder, quiet=True)
    return folder, rows


def test_a_batched_scan_equals_separate_runs(packing_file, scanned, tmp_path):
    folder, rows = scanned
    assert [r["steps"] for r in rows] == [4000, 2000]
    for row, v in zip(rows, (0.25, 0.5), strict=True):
        single = cfg.load(overrides=SMALL + [f'packing.file="{packing_file}"',
                                             f"intruder.velocity={v}", "intruder.travel=0.002"])
        experiment.run(single, tmp_path / f"single_{v}", quiet=True)
        a = experiment.read_timeseries(tmp_path / f"single_{v}" / "timeseries.csv")
        b = experiment.read_timeseries(folder / row["folder"] / "timeseries.csv")
        assert np.array_equal(a["step"], b["step"])
        assert np.array_equal(a["n_contacts"], b["n_contacts"])
        assert np.array_equal(a["x_intruder"], b["x_intruder"])
        scale = max(np.abs(a["drag"]).max(), 1e-3)
        for name in ("drag", "intruder_fx", "intruder_fy"):
            # the lists may be rebuilt at other steps in a batch: sums in another order
            np.testing.assert_allclose(b[name], a[name], rtol=0, atol=1e-9 * scale)
        assert np.abs(a["drag"]).max() > 0  # the intruder did touch grains
        # the analyses sampled in the batch are the single run's
        sa = experiment.load_samples(tmp_path / f"single_{v}" / "samples.npz")
        sb = experiment.load_samples(folder / row["folder"] / "samples.npz")
        assert sorted(sa) == sorted(sb)
        for name in ("step", "profile_count", "angle_count", "contacts_a", "contacts_b",
                     "intruder_a", "intruder_b"):
            np.testing.assert_array_equal(sb[name], sa[name], err_msg=name)
        for name in ("intruder_stress", "profile_sum", "grain_stress_mean", "angle_force"):
            scale = max(np.abs(sa[name]).max(), 1e-12)
            np.testing.assert_allclose(sb[name], sa[name], rtol=0, atol=1e-9 * scale,
                                       err_msg=name)


def test_member_folders_have_the_run_contract_and_the_scan_table_its_rows(scanned):
    folder, rows = scanned
    table = sweeps.read_scan(folder)
    assert [r["intruder.velocity"] for r in table] == [0.25, 0.5]
    for row in rows:
        member = folder / row["folder"]
        summary = json.loads((member / "summary.json").read_text())
        for key in ("drag_mean", "drag_err", "contacts_mean", "velocity", "travel", "steps",
                    "n_grains", "wall_time_s", "particle_steps_per_s"):
            assert key in summary
        assert cfg.load(member / "config.toml")["intruder"]["velocity"] == row["velocity"]
        assert summary["drag_mean"] == pytest.approx(row["drag_mean"], rel=1e-15)
    assert (folder / "drag_vs_velocity.png").stat().st_size > 1000
    assert json.loads((folder / "scan.json").read_text())["fits"][0]["fitted"] == 2
    for row in table:
        assert "sigma_s" in row and (folder / row["folder"] / "analysis.json").exists()


def test_plot_of_a_scan_folder_makes_the_scan_figures(scanned):
    """`jaxgran plot SCAN_DIR`: the panels against V, the members' overlays, and each
    member's own figures (no fields or force chains: scans keep no frames)."""
    folder, rows = scanned
    written = experiment.plot(folder)
    names = [p.relative_to(folder).as_posix() for p in written]
    assert names[:4] == ["scan_panels.png", "scan_profiles.png", "scan_stress_pdf.png",
                         "scan_angular.png"]
    for row in rows:
        for figure in ("drag.png", "stress_profile.png", "stress_pdf.png", "angular.png",
                       "contact_types.png"):
            assert f"{row['folder']}/{figure}" in names
        assert f"{row['folder']}/fields.png" not in names
    assert all(p.stat().st_size > 5000 for p in written)


def test_sharded_over_two_host_devices_equals_unsharded(packing_file, tmp_path):
    script = textwrap.dedent(f"""
        import jax, numpy as np
        import jaxgran
        from jaxgran import config as cfg, experiment, sweeps
        jaxgran.setup()
        assert len(jax.devices()) == 2, jax.devices()
        config = cfg.load(overrides={SMALL + SCAN + [f'packing.file="{packing_file}"']!r})
        out = {{}}
        for name, devices in (("one", jax.devices()[:1]), ("two", jax.devices())):
            rows = sweeps.scan(config, {str(tmp_path)!r} + "/" + name, quiet=True,
                               devices=devices)
            out[name] = [experiment.read_timeseries({str(tmp_path)!r} + "/" + name + "/"
                                                    + r["folder"] + "/timeseries.csv")
                         for r in rows]
        worst = 0.0
        for a, b in zip(out["one"], out["two"], strict=True):
            for k in ("step", "n_contacts", "x_intruder"):
                assert np.array_equal(a[k], b[k]), k
            scale = max(np.abs(a["drag"]).max(), 1e-3)
            for k in ("drag", "intruder_fx", "intruder_fy"):
                worst = max(worst, np.abs(a[k] - b[k]).max() / scale)
        print("relative difference", worst)
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          env=env, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    # one member per device compiles to other vector code than two members on one device:
    # sums may round differently, nothing more
    worst = float(done.stdout.split("relative difference")[-1])
    print("sharded vs unsharded, largest drag difference relative to the largest drag:", worst)
    assert worst < 1e-10


def test_a_list_in_any_numeric_key_is_a_scan_axis():
    config = cfg.load(overrides=["intruder.velocity=[0.1, 0.2]", "contact.mu=[0, 0.5]"])
    members = cfg.members(config)
    assert [m[0] for m in members] == [
        {"contact.mu": 0.0, "intruder.velocity": 0.1},
        {"contact.mu": 0.0, "intruder.velocity": 0.2},
        {"contact.mu": 0.5, "intruder.velocity": 0.1},
        {"contact.mu": 0.5, "intruder.velocity": 0.2}]
    assert members[3][1]["contact"]["mu"] == 0.5
    with pytest.raises(cfg.ConfigError, match=r"contact.mu, intruder.velocity are lists"):
        experiment.check_config(config)
    with pytest.raises(cfg.ConfigError, match=r"contact.mu must be a number in \[0, 10\]"):
        cfg.load(overrides=["contact.mu=[0, -1]"])
    # relations are checked for each member
    with pytest.raises(cfg.ConfigError, match=r"intruder.diameter \(0.5 m\)"):
        cfg.load(overrides=["intruder.diameter=[0.03, 0.5]"])


def test_a_scan_member_with_a_bad_time_step_is_named_before_anything_runs():
    config = cfg.load(overrides=["contact.kn=[2e9, 2e13]"])
    with pytest.raises(cfg.ConfigError, match=r"scan member contact.kn = 2e\+13: run.dt"):
        sweeps.plan(config)


def test_quadratic_fit_recovers_exact_coefficients():
    v = np.array([0.01, 0.03, 0.1, 0.25])
    fit = sweeps.fit_quadratic(v, 0.4 + 7.0 * v**2, np.full(4, 0.01))
    assert fit["F0"] == pytest.approx(0.4, rel=1e-12)
    assert fit["c"] == pytest.approx(7.0, rel=1e-12)
    assert fit["chi2_per_dof"] == pytest.approx(0.0, abs=1e-18)
    assert 0 < fit["c_err"] < 1


def test_power_law_fit_uses_only_speeds_above_v_min():
    v = np.array([0.001, 0.005, 0.02, 0.05, 0.1, 0.25])
    drag = np.where(v > 0.01, 3.0 * v**2, 0.5)  # quasi-static plateau below 0.01 m/s
    fit = sweeps.fit_power_law(v, drag, 0.05 * drag)
    assert fit["points"] == 4
    assert fit["exponent"] == pytest.approx(2.0, rel=1e-12)
    assert np.exp(fit["log_A"]) == pytest.approx(3.0, rel=1e-12)
    few = sweeps.fit_power_law(v[:3], drag[:3])
    assert few["points"] == 1 and np.isnan(few["exponent"])


def test_a_sweep_on_a_local_dask_cluster_gives_the_in_process_table(packing_file, tmp_path):
    one = cfg.load(overrides=SMALL + [f'packing.file="{packing_file}"',
                                      "intruder.velocity=[0.25, 0.5]", "intruder.travel=0.0008"])
    two = cfg.load(overrides=SMALL + [f'packing.file="{packing_file}"',
                                      "intruder.velocity=0.5", "intruder.travel=0.0008",
                                      "contact.mu=0"])
    here = sweeps.sweep([one, two], tmp_path / "here")
    there = sweeps.sweep([one, two], tmp_path / "there", cluster="local", workers=1)
    assert len(here) == len(there) == 3
    for a, b in zip(here, there, strict=True):
        assert not a["error"] and not b["error"]
        for key in ("scan", "intruder.velocity", "drag_mean", "drag_err", "contacts_mean",
                    "steps", "n_grains", "folder"):
            assert a.get(key) == b.get(key), key  # the same compiled code on one machine
    assert (tmp_path / "there" / "sweep.csv").read_text().count("\n") == 4


def test_a_failing_scan_is_retried_and_reported_not_lost(packing_file, tmp_path):
    doomed = tmp_path / "doomed.data"
    doomed.write_bytes(packing_file.read_bytes())
    bad = cfg.load(overrides=SMALL + [f'packing.file="{doomed}"', "intruder.velocity=[0.25, 0.5]",
                                      "intruder.travel=0.0008"])
    doomed.write_text("not a LAMMPS data file\n")  # breaks after validation, at run time
    rows = sweeps.sweep([bad], tmp_path / "out", retries=1)
    assert [r["intruder.velocity"] for r in rows] == [0.25, 0.5]
    assert all(r["error"] for r in rows)
    assert "sweep.csv" in os.listdir(tmp_path / "out")


def _table_without_wall_times(path):
    import csv

    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in rows]


def test_a_killed_sweep_run_again_ends_with_the_uninterrupted_table(packing_file, tmp_path):
    """A sweep killed inside a member (after its first checkpoint) and run again with the same
    arguments resumes that member and runs the rest; its sweep.csv and every member's time
    series equal an uninterrupted sweep's (all but the wall times)."""
    import signal
    import time

    config = scan_config(packing_file, "run.checkpoint_every=1000")
    path = tmp_path / "sweep.toml"
    cfg.save(config, path)
    whole = tmp_path / "whole"
    sweeps.sweep([cfg.load(path)], whole)
    broken = tmp_path / "broken"
    command = [sys.executable, "-m", "jaxgran.cli", "sweep", str(path), "--out", str(broken)]
    # its output into a file, not a pipe that nobody reads while it runs (a full pipe stops
    # the child: test_experiment.py's `jaxgran`)
    log = tmp_path / "victim.log"
    with open(log, "w") as out:
        victim = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, text=True)
    first = broken / "scan_000" / "000_velocity=0.25"
    deadline = time.time() + 300
    while not (first / "checkpoint.npz").exists():
        assert victim.poll() is None, log.read_text()[-2000:]
        assert time.time() < deadline, log.read_text()[-2000:]
        time.sleep(0.05)
    os.kill(victim.pid, signal.SIGKILL)
    victim.wait()
    assert not (first / "summary.json").exists() and not (broken / "sweep.csv").exists()
    again = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert _table_without_wall_times(broken / "sweep.csv") == _table_without_wall_times(
        whole / "sweep.csv")
    for member in ("000_velocity=0.25", "001_velocity=0.5"):
        a = (whole / "scan_000" / member / "timeseries.csv").read_text()
        assert (broken / "scan_000" / member / "timeseries.csv").read_text() == a
    # run a third time: everything is done, nothing runs, the table stays
    before = (broken / "scan_000" / "000_velocity=0.25" / "summary.json").stat().st_mtime_ns
    rows = sweeps.sweep([cfg.load(path)], broken)
    assert (broken / "scan_000" / "000_velocity=0.25" / "summary.json").stat(
    ).st_mtime_ns == before
    assert [r["steps"] for r in rows] == [4000, 2000]


def test_a_sweep_refuses_a_folder_of_another_config(packing_file, tmp_path):
    config = scan_config(packing_file, "intruder.travel=0.0008")
    sweeps.sweep([config], tmp_path)
    other = scan_config(packing_file, "intruder.travel=0.0008", "contact.mu=0.1")
    rows = sweeps.sweep([other], tmp_path, retries=0)
    assert all("holds a run of another config" in r["error"] for r in rows)


def test_a_member_stopped_by_a_guard_is_done_not_resumed(packing_file, tmp_path):
    """A jammed member (stopped by the overlap guard after a checkpoint, which the run keeps)
    is a result: a sweep run again does not resume it; an interrupted one (no summary) is."""
    config = scan_config(packing_file, "run.checkpoint_every=1000", "run.max_overlap=1e-6")
    rows = sweeps.sweep([config], tmp_path)
    member = tmp_path / "scan_000" / rows[0]["folder"]
    assert "overlap" in rows[0]["error"]
    (member / "checkpoint.npz").write_bytes(b"")  # as if it had stopped after a checkpoint
    assert sweeps.member_status(member, cfg.members(config)[0][1]) == "done"
    (member / "summary.json").unlink()
    assert sweeps.member_status(member, cfg.members(config)[0][1]) == "checkpoint"


def test_jobs_run_members_in_processes_with_the_in_process_results(packing_file, tmp_path):
    """--jobs 2: members run as `jaxgran run` processes on cores of their own; the table is
    the in-process one (the same program on the same machine: the same numbers)."""
    config = scan_config(packing_file, "run.checkpoint_every=1000", "intruder.travel=0.0008")
    here = sweeps.sweep([config], tmp_path / "here")
    there = sweeps.sweep([config], tmp_path / "there", jobs=2)
    assert [r["error"] for r in there] == ["", ""]
    for a, b in zip(here, there, strict=True):
        for key in ("drag_mean", "drag_err", "contacts_mean", "steps", "folder"):
            assert a[key] == b[key], key
    assert not list((tmp_path / "there").rglob("error.txt"))
