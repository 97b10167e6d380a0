"""The dense-packing protocol (docs/packing.md): insertion in a taller channel, affine compression
with the engine, relaxation below the kinetic-energy threshold."""

import functools

import numpy as np
import pytest

from jaxgran import config as cfg
from jaxgran import homogeneity
from jaxgran.compression import PackingError, compress
from jaxgran.lammps_data import TYPE_DISK, TYPE_INTRUDER, TYPE_LOBE, TYPE_WALL
from jaxgran.packing import generate, grain_area_fraction, overlaps, random_insertion

SMALL = ["system.lx=0.2", "system.h=0.08", "intruder.diameter=0.03", "system.phi=0.8",
         "system.seed=2"]


@functools.cache
def dense(fraction=0.5):
    config = cfg.load(overrides=SMALL + [f"system.dumbbell_fraction={fraction}"])
    atoms, report = generate(config, seed=2)
    return config, atoms, report


def test_compressed_packing_is_dense_relaxed_and_clean():
    config, atoms, report = dense()
    h = config["system"]["h"]
    t = atoms.types
    # walls exactly at +-h, intruder at the origin, box of the target channel
    np.testing.assert_array_equal(np.abs(atoms.position[t == TYPE_WALL, 1]), h)
    np.testing.assert_array_equal(atoms.position[t == TYPE_INTRUDER], [[0.0, 0.0]])
    assert atoms.box[3] == h + 0.01
    # phi is the target from below, within one grain's area (this box holds ~270 grains;
    # the 0.1% of the packings issue holds from ~1000 grains: test_packing_statistics)
    grains = (t == TYPE_DISK) | (t == TYPE_LOBE)
    largest = np.pi / 4 * 0.011**2
    free = 0.2 * (2 * h - 0.01) - np.pi / 4 * 0.03**2
    phi = grain_area_fraction(atoms, h)
    assert 0 <= 0.8 - phi <= largest / free
    # relaxed: kinetic energy below the paper's threshold per grain
    assert report["kinetic_energy"] < report["threshold"]
    n_grains = np.sum(t == TYPE_DISK) + np.sum(t == TYPE_LOBE) // 2
    assert report["threshold"] == pytest.approx(1e-9 / 188_000 * n_grains)
    # overlaps: stated tolerance 1e-4 of the smaller radius (measured ~1e-5), walls and
    # intruder included; every grain between the walls
    worst = overlaps(atoms)
    assert max(worst["grain"], worst["wall"], worst["intruder"]) < 1e-4, worst
    y, r = atoms.position[grains, 1], 0.5 * atoms.diameter[grains]
    assert np.all(np.abs(y) - r < h)
    # dumbbells stayed rigid: lobes one lobe diameter apart
    lobes = np.flatnonzero(t == TYPE_LOBE)
    a, b = atoms.position[lobes[0::2]], atoms.position[lobes[1::2]]
    gap = a - b
    gap[:, 0] -= 0.2 * np.round(gap[:, 0] / 0.2)
    np.testing.assert_allclose(np.hypot(*gap.T), atoms.diameter[lobes[0::2]], rtol=1e-9)
    # the homogeneity check passes (at this size it can only catch a significant deviation)
    assert homogeneity.check(atoms, h).ok


def test_compression_that_cannot_finish_says_why():
    loose = random_insertion(0.2, 0.12, 0.45, 0.5, intruder_diameter=0.03, seed=0)
    from jaxgran.compression import Protocol

    with pytest.raises(PackingError, match=r"packing\.max_steps = 500") as err:
        compress(loose, 0.08, Protocol(max_steps=500))
    assert err.value.atoms is not None  # where it got to is kept


def test_target_must_be_below_the_loose_walls():
    loose = random_insertion(0.2, 0.12, 0.45, 0.5, intruder_diameter=0.03, seed=0)
    with pytest.raises(ValueError, match=r"system\.h"):
        compress(loose, 0.2)


def test_on_chunk_hook_records_the_compression_and_changes_nothing():
    from jaxgran.compression import Protocol
    from jaxgran.observables import largest_overlap

    loose = random_insertion(0.2, 0.12, 0.45, 0.5, intruder_diameter=0.03, seed=0)
    protocol = Protocol(strain_rate=50.0)  # a short compression: 0.12 -> 0.1 m in ~1 900 steps
    seen = []

    def on_chunk(state, system, lists, params, info):
        # lists valid for the state: the largest overlap is the one compress measures next
        seen.append(dict(info, overlap_now=float(largest_overlap(state, system, lists)),
                         mu=float(params.mu)))

    plain, plain_report = compress(loose, 0.1, protocol)
    hooked, report = compress(loose, 0.1, protocol, on_chunk=on_chunk)
    np.testing.assert_array_equal(hooked.position, plain.position)
    assert report["compression_steps"] == plain_report["compression_steps"]
    assert len(seen) == report["compression_steps"] // protocol.stage_steps
    steps = [s["steps"] for s in seen]
    assert steps == sorted(steps) and steps[-1] == report["compression_steps"]
    phi = np.array([s["phi"] for s in seen])
    assert np.all(np.diff(phi) >= 0) and phi[0] > 0.45
    assert phi[-1] == pytest.approx(grain_area_fraction(hooked, 0.1), rel=1e-9)
    assert seen[-1]["h"] == pytest.approx(0.1, rel=1e-9)
    assert all(s["mu"] == protocol.mu for s in seen)
    # each chunk's max_overlap is the one measured before the next chunk
    np.testing.assert_allclose([s["max_overlap"] for s in seen[1:]],
                               [s["overlap_now"] for s in seen[:-1]], rtol=1e-12, atol=1e-15)


class _Killed(Exception):
    """Stands for the process being killed part way."""


@pytest.mark.parametrize("phase", ["compression", "relaxation"])
def test_a_compression_killed_part_way_resumes_to_the_same_packing(phase, tmp_path):
    from jaxgran.compression import Protocol

    loose = random_insertion(0.2, 0.12, 0.45, 0.5, intruder_diameter=0.03, seed=0)
    # a short compression (0.12 -> 0.1 m in ~1 900 steps) and relaxation chunks of 200 steps
    protocol = Protocol(strain_rate=50.0, relax_chunk=200, ke_per_grain=1e-16)
    plain, plain_report = compress(loose, 0.1, protocol)
    folder = tmp_path / "partial"
    calls = []

    def kill(state, system, lists, params, info):
        calls.append(info["steps"])
        if phase == "compression" and len(calls) == 12:  # after the checkpoint at 1 000
            raise _Killed

    def kill_in_relaxation(text):
        if phase == "relaxation" and text.startswith("relaxation: 600 steps"):
            raise _Killed

    with pytest.raises(_Killed):
        compress(loose, 0.1, protocol, on_chunk=kill, progress=kill_in_relaxation,
                 checkpoint=folder, checkpoint_every=500)
    assert (folder / "checkpoint.npz").exists()
    messages = []
    resumed, report = compress(loose, 0.1, protocol, progress=messages.append,
                               checkpoint=folder, checkpoint_every=500)
    assert messages[0].startswith("packing resumed from")
    assert ("(relax)" in messages[0]) == (phase == "relaxation")
    for name in ("position", "velocity", "omega"):
        np.testing.assert_array_equal(getattr(resumed, name), getattr(plain, name))
    for key in ("steps", "compression_steps", "relax_steps", "rebuilds", "kinetic_energy"):
        assert report[key] == plain_report[key], key
    assert not folder.exists()  # removed once the packing is done


def test_a_checkpoint_of_another_compression_is_not_resumed(tmp_path):
    from jaxgran.compression import Protocol

    protocol = Protocol(strain_rate=50.0)
    first = random_insertion(0.2, 0.12, 0.45, 0.5, intruder_diameter=0.03, seed=0)
    other = random_insertion(0.2, 0.12, 0.45, 0.5, intruder_diameter=0.03, seed=1)
    folder = tmp_path / "partial"

    def kill(state, system, lists, params, info):
        if info["steps"] >= 1000:
            raise _Killed

    with pytest.raises(_Killed):
        compress(first, 0.1, protocol, on_chunk=kill, checkpoint=folder, checkpoint_every=500)
    messages = []
    resumed, _ = compress(other, 0.1, protocol, progress=messages.append, checkpoint=folder)
    plain, _ = compress(other, 0.1, protocol)
    assert not any(m.startswith("packing resumed") for m in messages)
    np.testing.assert_array_equal(resumed.position, plain.position)


def test_a_packing_killed_in_its_relaxation_continues_from_the_store(tmp_path):
    from jaxgran.packing import make_packing

    config, plain, _ = dense()
    config = cfg.load(overrides=SMALL + ["system.dumbbell_fraction=0.5",
                                         f'packing.store="{tmp_path}"'])

    def kill(text):
        if text.startswith("relaxation:"):
            raise _Killed

    with pytest.raises(_Killed):
        make_packing(config, progress=kill)
    assert len(list(tmp_path.glob("*.seed2.partial/checkpoint.npz"))) == 1
    messages = []
    atoms, record = make_packing(config, progress=messages.append)
    assert any(m.startswith("packing resumed from") for m in messages)
    np.testing.assert_array_equal(atoms.position, plain.position)
    assert not record["from_store"] and not list(tmp_path.glob("*.partial"))
