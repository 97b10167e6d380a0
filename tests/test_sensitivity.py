"""`jaxgran sens` (issue 7): the gradient of the drag_mean that `jaxgran run` reports, checked
by a central difference of two runs."""

import pytest

from jaxgran import config as cfg
from jaxgran import experiment, sensitivity
from jaxgran.lammps_data import write_data
from helpers import pushed_chain_atoms


@pytest.fixture(scope="module")
def lattice_config(tmp_path_factory):
    path = tmp_path_factory.mktemp("lattice") / "lattice.data"
    # the pushed chain of test_gradients: 47 grains, contacts from the first steps
    write_data(path, pushed_chain_atoms())
    return ["system.lx=0.1001", "system.h=0.04", "intruder.diameter=0.02",
            "intruder.velocity=0.43", "run.steps=400", "run.sample_every=20",
            "run.transient=0.0001", f'packing.file="{path}"']


def test_sens_gradient_is_the_finite_difference_of_two_runs(lattice_config, tmp_path):
    config = cfg.load(overrides=lattice_config)
    result = sensitivity.sensitivity(config, ["contact.mu", "intruder.velocity"],
                                     tmp_path / "sens", quiet=True)
    assert sensitivity.read(tmp_path / "sens") == result
    summary = experiment.run(config, tmp_path / "run", quiet=True)
    # the same quantity over the same window (transient 0.1 mm: samples from the 6th on)
    assert result["samples_averaged"] == summary["samples_averaged"] == 15
    assert result["drag_mean"] == pytest.approx(summary["drag_mean"], rel=1e-10)
    for key, table, name in (("contact.mu", "contact", "mu"),
                             ("intruder.velocity", "intruder", "velocity")):
        x = config[table][name]
        h = 1e-5 * x
        ends = []
        for sign in (+1, -1):
            changed = cfg.load(overrides=lattice_config + [f"{key}={x + sign * h!r}"])
            ends.append(experiment.run(changed, tmp_path / f"{name}{sign}",
                                       quiet=True)["drag_mean"])
        difference = (ends[0] - ends[1]) / (2 * h)
        assert result["parameters"][key]["gradient"] == pytest.approx(difference, rel=1e-5)
        assert result["parameters"][key]["value"] == x


@pytest.mark.parametrize("wrt, message", [
    ("contact.friction", "contact.friction is not a continuous parameter"),
    ("run.dt", "run.dt is not a continuous parameter"),
    (",", "--wrt needs at least one key"),
])
def test_bad_wrt_is_refused_before_anything_runs(wrt, message, capsys, monkeypatch):
    from jaxgran import cli

    monkeypatch.setattr(sensitivity, "sensitivity", lambda *a, **k: pytest.fail("work done"))
    with pytest.raises(SystemExit) as exit_:
        cli.main(["sens", "--wrt", wrt])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err


def test_one_short_window_over_the_whole_run_is_the_run_gradient(lattice_config, tmp_path):
    config = cfg.load(overrides=lattice_config + ["run.transient=0"])
    # the keys of the test above, so that its compiled gradient is reused
    result = sensitivity.sensitivity(config, ["contact.mu", "intruder.velocity"], tmp_path,
                                     windows=1, window_steps=400, quiet=True)
    entry = result["parameters"]["contact.mu"]
    assert entry["windows"] == 1 and entry["window_steps"] == 400
    assert entry["estimate"] == pytest.approx(entry["gradient"], rel=1e-10)
    with pytest.raises(cfg.ConfigError, match="do not fit"):
        sensitivity.sensitivity(config, ["contact.mu"], tmp_path, windows=3, window_steps=200,
                                quiet=True)


def test_without_the_whole_run_gradient_the_estimate_and_the_run_mean_remain(lattice_config,
                                                                           tmp_path):
    config = cfg.load(overrides=lattice_config + ["run.transient=0"])
    full = sensitivity.sensitivity(config, ["contact.mu", "intruder.velocity"], tmp_path / "a",
                                   windows=2, window_steps=200, quiet=True)
    short = sensitivity.sensitivity(config, ["contact.mu", "intruder.velocity"],
                                    tmp_path / "b", windows=2, window_steps=200, quiet=True,
                                    whole_run=False)
    # the forward run's mean drag is the differentiated program's, to round-off
    assert short["drag_mean"] == pytest.approx(full["drag_mean"], rel=1e-10)
    for key, entry in short["parameters"].items():
        assert "gradient" not in entry
        assert entry["estimate"] == full["parameters"][key]["estimate"]  # the same windows
    assert "warning" not in short


def test_a_window_whose_lists_do_not_hold_is_run_again_with_shorter_chunks(lattice_config,
                                                                          tmp_path, monkeypatch):
    # at 0.9 m/s the intruder moves 0.71 mm in a chunk of 200 steps here and 0.355 mm in one
    # of 100, more than half the skin (0.35 mm): the first two tries are refused, the third
    # (chunks of 50 steps) holds, and gives what chunks of 50 steps give at once
    config = cfg.load(overrides=lattice_config + ["intruder.velocity=0.9"])
    retried = sensitivity.sensitivity(config, ["contact.mu"], tmp_path / "a", quiet=True)
    monkeypatch.setattr(sensitivity, "CHUNK_STEPS", (50,))
    direct = sensitivity.sensitivity(config, ["contact.mu"], tmp_path / "b", quiet=True)
    assert retried["parameters"] == direct["parameters"]
    assert retried["drag_mean"] == direct["drag_mean"]
    monkeypatch.setattr(sensitivity, "CHUNK_STEPS", (200,))
    with pytest.raises(sensitivity.ListsDidNotHold, match="more than skin/2"):
        sensitivity.sensitivity(config, ["contact.mu"], tmp_path / "c", quiet=True)
