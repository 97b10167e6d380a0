"""Trajectory dumps (jaxgran.trajectory): round trips, interrupted writes, LAMMPS writing the
same frame, LAMMPS reading ours, and OVITO's column mapping (when `ovito` is installed)."""

from __future__ import annotations

import os
import tempfile

import numpy as np
import pytest

import jaxgran as jg
from jaxgran import trajectory as tr
from jaxgran.lammps import lammps_available, parse_dump, run_lammps
from jaxgran.lammps_data import TYPE_INTRUDER, TYPE_LOBE, TYPE_WALL
from jaxgran.state import replace
from jaxgran.systems import lattice_atoms

COLUMNS = ["id", "type", "mol", "x", "y", "z", "ix", "radius", "vx", "vy", "vz", "fx", "fy",
           "fz", "omegaz", "tqz", "c_stress[1]", "c_stress[2]", "c_stress[4]", "v_sigma"]


def small_frame(step=7, virial=True, z=True, time=None):
    """A frame of a small lattice system (no JAX compilation: state from `from_atoms`, forces
    and stresses made up), with grains outside the periodic box."""
    atoms = lattice_atoms(lx=0.1, h=0.05, intruder_diameter=0.02, speed=0.1, seed=1)
    system, state, layout = jg.from_atoms(atoms, intruder_velocity=0.3)
    rng = np.random.default_rng(step)
    n = system.n_particles
    p = state.particles
    pos = np.asarray(p.position).copy()
    pos[:3, 0] += np.array([0.1, -0.2, 0.3])  # images +1, -2, +3
    particles = replace(p, position=pos, force=rng.normal(size=(n, 2)),
                                 torque=rng.normal(size=n), spin=rng.normal(size=n))
    state = replace(state, particles=particles, step=np.int64(step))
    stress = (dict(grain=rng.normal(size=(n, 2, 2)), intruder=rng.normal(size=(2, 2)))
              if virial else None)
    frame = tr.frame_from_state(state, system, layout, virial=stress, atoms=atoms, z=z,
                                time=time)
    return frame, state, system, layout, atoms


def assert_frames_equal(a: tr.Frame, b: tr.Frame):
    assert a.timestep == b.timestep
    assert a.time == b.time
    assert a.boundary == b.boundary
    assert a.box == b.box
    assert list(a.columns) == list(b.columns)
    for name in a.columns:
        np.testing.assert_array_equal(a.columns[name], b.columns[name], err_msg=name)


def test_frame_round_trip_is_exact(tmp_path):
    frame, state, system, layout, atoms = small_frame(time=1.25e-3)
    assert list(frame.columns) == COLUMNS
    path = tmp_path / "dump.atoms"
    with tr.TrajectoryWriter(path, append=False) as w:
        w.write(frame)
    text = path.read_text()
    assert text.startswith("ITEM: TIME\n0.00125\nITEM: TIMESTEP\n7\nITEM: NUMBER OF ATOMS\n")
    assert "ITEM: BOX BOUNDS pp ff pp\n-0.05 0.05\n" in text
    assert "ITEM: ATOMS " + " ".join(COLUMNS) + "\n" in text
    (back,) = tr.read_frames(path, strict=True)
    assert_frames_equal(frame, back)
    # contents: rows by id, intruder type 3, walls type 4, lobes share mol, x in the box
    c = back.columns
    assert np.all(np.diff(c["id"]) > 0)
    np.testing.assert_array_equal(c["type"], atoms.types)
    np.testing.assert_array_equal(c["mol"], atoms.molecule)
    lobes = c["type"] == TYPE_LOBE
    assert lobes.any() and np.all(np.bincount(c["mol"][lobes])[c["mol"][lobes]] == 2)
    lx = system.lx
    assert np.all((c["x"] >= -0.5 * lx) & (c["x"] < 0.5 * lx))
    unwrapped = dict(zip(layout.atom_ids.tolist(), np.asarray(state.particles.position)[:, 0],
                         strict=True))
    ours = np.array([unwrapped.get(int(k), 0.0) for k in c["id"]])
    grain = c["type"] != TYPE_INTRUDER
    np.testing.assert_allclose((c["x"] + c["ix"] * lx)[grain], ours[grain], rtol=0,
                               atol=1e-15)
    assert set(np.unique(c["ix"])) >= {1, -2, 3, 0}
    intr = c["type"] == TYPE_INTRUDER
    assert c["radius"][intr] == pytest.approx(0.01) and c["vx"][intr] == pytest.approx(0.3)
    np.testing.assert_allclose(
        c["v_sigma"], -(c["c_stress[1]"] + c["c_stress[2]"]) / (2 * np.pi * c["radius"] ** 2))
    # LAMMPS's own parser reads it too
    steps, ids, cols = parse_dump(path)
    np.testing.assert_array_equal(ids, c["id"])
    for name in COLUMNS:
        np.testing.assert_array_equal(cols[name][0], c[name].astype(float))


def test_any_frame_can_be_drawn(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from jaxgran.plots import draw_packing

    frame, state, system, layout, atoms = small_frame()
    tr.write_frame(tmp_path / "f.atoms", frame)
    (back,) = tr.read_frames(tmp_path / "f.atoms")
    drawn = tr.frame_atoms(back)
    np.testing.assert_array_equal(drawn.ids, atoms.ids)
    np.testing.assert_array_equal(drawn.types, atoms.types)
    np.testing.assert_array_equal(drawn.molecule, atoms.molecule)
    np.testing.assert_allclose(drawn.diameter, atoms.diameter, rtol=1e-15)
    ax = draw_packing(drawn)
    assert ax.get_xlim() == pytest.approx((-0.05, 0.05))


def test_every_column_is_one_ovito_maps():
    frame = small_frame()[0]
    for name in frame.columns:
        assert name in tr.OVITO_PROPERTIES or name == "v_sigma", name
    frame2d = small_frame(virial=False, z=False)[0]
    assert list(frame2d.columns) == [c for c in COLUMNS
                                     if c not in ("z", "vz", "fz") and not c.startswith(("c_",
                                                                                       "v_"))]


def test_interrupted_write_leaves_whole_frames(tmp_path):
    frames = [small_frame(step=s)[0] for s in (10, 20, 30)]
    path = tmp_path / "traj.dump"
    with tr.TrajectoryWriter(path, append=False) as w:
        w.write(frames[0])
        w.write(frames[1])
    whole = path.stat().st_size
    # a kill in the middle of the third frame's write
    text = tr.format_frame(frames[2])
    with open(path, "a") as fh:
        fh.write(text[: len(text) // 2])
    assert [f.timestep for f in tr.read_frames(path)] == [10, 20]
    with pytest.raises(ValueError, match="incomplete"):
        tr.read_frames(path, strict=True)
    # reopening cuts the partial frame off, then appends
    with tr.TrajectoryWriter(path) as w:
        assert path.stat().st_size == whole
        w.write(frames[2])
    back = tr.read_frames(path, strict=True)
    assert [f.timestep for f in back] == [10, 20, 30]
    assert_frames_equal(back[2], frames[2])
    # a cut inside the last number of the last line (no newline) is caught as well
    with open(path, "a") as fh:
        fh.write(text[:-3])
    assert len(tr.read_frames(path)) == 3
    # resuming from a checkpoint at step 20 drops the later frames
    with tr.TrajectoryWriter(path, after_step=20):
        pass
    assert [f.timestep for f in tr.read_frames(path, strict=True)] == [10, 20]
    # append=False starts over
    with tr.TrajectoryWriter(path, append=False) as w:
        w.write(frames[1])
    assert [f.timestep for f in tr.read_frames(path, strict=True)] == [20]


def test_one_file_per_frame(tmp_path):
    frames = [small_frame(step=s)[0] for s in (0, 5)]
    with tr.TrajectoryWriter(tmp_path / "frames" / "dump.*.txt") as w:
        for f in frames:
            w.write(f)
    names = sorted(os.listdir(tmp_path / "frames"))
    assert names == ["dump.0.txt", "dump.5.txt"]  # no temporary file left behind
    for f in frames:
        (back,) = tr.read_frames(tmp_path / "frames" / f"dump.{f.timestep}.txt", strict=True)
        assert_frames_equal(f, back)


# --------------------------------------------------------------------------------------------
# LAMMPS


@pytest.mark.lammps
@pytest.mark.skipif(not lammps_available(), reason="LAMMPS unavailable")
def test_lammps_writes_the_same_frame_and_reads_ours():
    # the jaxgran run of test_stress.py (cached there when both files run in one session)
    from test_stress import DT, N_STEPS, dense_run, lammps_model

    run = dense_run()
    atoms, system, layout, params = run["atoms"], run["system"], run["layout"], run["params"]
    ours = {}
    for step, (state, lists) in run["states"].items():
        # molecule ids derived from the layout (no `atoms`): lattice_atoms' convention
        ours[step] = tr.frame_from_state(state, system, layout, lists=lists, params=params,
                                         dt=DT, box=atoms.box)
    names = list(ours[0].columns)
    assert names == COLUMNS
    extra = [
        "compute stress all stress/atom NULL pair",
        "variable sigma atom -(c_stress[1]+c_stress[2])/(2*PI*radius*radius)",
        f"dump ovito all custom {N_STEPS} lammps.dump " + " ".join(names),
        "dump_modify ovito sort id format float %.17g",
    ]
    # after the run LAMMPS reads our last frame back and writes what it read
    post = [
        "undump ovito",  # read_dump resets the timestep, which LAMMPS refuses with an open dump
        f"read_dump ours.dump {N_STEPS} x y vx vy box no replace yes",
        "write_dump all custom readback.dump id x y vx vy modify sort id format float %.17g",
    ]
    with tempfile.TemporaryDirectory() as wd:
        with tr.TrajectoryWriter(os.path.join(wd, "ours.dump"), append=False) as w:
            w.write(ours[0])
            w.write(ours[N_STEPS])
        run_lammps(atoms, lammps_model(params), N_STEPS, dump_every=None, extra_commands=extra,
                   post_commands=post, workdir=wd, record_intruder_force=False)
        theirs = tr.read_frames(os.path.join(wd, "lammps.dump"), strict=True)
        (readback,) = tr.read_frames(os.path.join(wd, "readback.dump"), strict=True)

    assert [f.timestep for f in theirs] == [0, N_STEPS]
    lx = atoms.box[1] - atoms.box[0]
    for lam in theirs:
        me = ours[lam.timestep]
        assert list(lam.columns) == names
        assert lam.boundary == me.boundary == ("pp", "ff", "pp")
        np.testing.assert_allclose(np.array(lam.box), np.array(me.box), rtol=1e-15)
        a, b = me.columns, lam.columns
        for name in ("id", "type", "mol"):
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
        # positions: the unwrapped x (LAMMPS re-wraps only when it rebuilds its lists)
        np.testing.assert_allclose(a["x"] + a["ix"] * lx, b["x"] + b["ix"] * lx, rtol=0,
                                   atol=1e-12)
        np.testing.assert_allclose(a["y"], b["y"], rtol=0, atol=1e-12)
        for name in ("z", "vz", "fz"):
            assert np.all(b[name] == 0) and np.all(a[name] == 0)
        np.testing.assert_array_equal(a["radius"], b["radius"])
        intruder = b["type"] == TYPE_INTRUDER
        for name in ("vx", "vy", "fx", "fy", "omegaz", "tqz", "c_stress[1]", "c_stress[2]",
                     "c_stress[4]", "v_sigma"):
            keep = ~intruder if name == "tqz" else np.ones_like(intruder)  # see tr docstring
            scale = np.max(np.abs(b[name][keep]))
            assert scale > 0, name
            err = np.max(np.abs(a[name][keep] - b[name][keep])) / scale
            assert err < 1e-10, (lam.timestep, name, err)
        assert np.all(a["tqz"][intruder] == 0)
        # walls carry stress, and v_sigma is positive (compression) on most stressed grains
        walls = b["type"] == TYPE_WALL
        assert np.any(b["c_stress[2]"][walls] != 0)
        stressed = b["v_sigma"] != 0
        assert np.mean(b["v_sigma"][stressed] > 0) > 0.9
    # LAMMPS parsed our column names and numbers
    me = ours[N_STEPS].columns
    rb = readback.columns
    np.testing.assert_array_equal(rb["id"], me["id"])
    dx = rb["x"] - me["x"]
    np.testing.assert_allclose(dx - lx * np.round(dx / lx), 0.0, atol=1e-15)
    for name in ("y", "vx", "vy"):
        np.testing.assert_array_equal(rb[name], me[name], err_msg=name)


# --------------------------------------------------------------------------------------------
# OVITO


def test_ovito_maps_the_columns(tmp_path):
    ovito_io = pytest.importorskip("ovito.io")
    frame = small_frame(time=0.5)[0]
    flat = small_frame(z=False)[0]
    path3, path2 = tmp_path / "a.dump", tmp_path / "b.dump"
    for path, f in ((path3, frame), (path2, flat)):
        with tr.TrajectoryWriter(path, append=False) as w:
            w.write(f)
    data = ovito_io.import_file(str(path3)).compute(0)
    assert tuple(data.cell.pbc) == (True, False, True)
    assert not data.cell.is2D
    assert data.attributes["Timestep"] == 7 and data.attributes["Time"] == 0.5
    order = np.argsort(np.asarray(data.particles["Particle Identifier"]))
    for name, (prop, comp) in tr.OVITO_PROPERTIES.items():
        values = np.asarray(data.particles[prop])[order]
        if comp is not None:
            values = values[:, comp]
        rtol = 1e-6 if prop == "Radius" else 1e-15  # OVITO keeps radii in single precision
        np.testing.assert_allclose(values, frame.columns[name], rtol=rtol, err_msg=name)
    np.testing.assert_allclose(np.asarray(data.particles["v_sigma"])[order],
                               frame.columns["v_sigma"], rtol=1e-15)
    assert ovito_io.import_file(str(path2)).compute(0).cell.is2D
