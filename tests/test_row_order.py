"""The engine's rows in spatial order (`systems.from_atoms(row_order=...)`, docs/model.md,
"Row order"): the same atoms either way, results equal to rounding, neighbours close in
memory, and checkpoints that remember their order."""

import json

import jax
import numpy as np
import pytest

import jaxgran as jg
from jaxgran.io import systems
from jaxgran.packing import random_insertion
from jaxgran.io.run_folder import RunError, checkpoint_info, load_checkpoint, save_checkpoint
from jaxgran.simulation import prepare


def _z_key(ix: int, iy: int) -> int:
    """The Z-order key by its definition: bit b of x at 2b, bit b of y at 2b + 1."""
    return sum((((ix >> b) & 1) << (2 * b)) | (((iy >> b) & 1) << (2 * b + 1))
               for b in range(21))


@pytest.fixture(scope="module")
def shuffled():
    """A loose packing (phi 0.5) whose atom ids are in random places, as insertion leaves
    them, with dumbbells."""
    atoms = random_insertion(0.3, 0.1, 0.5, 0.5, intruder_diameter=0.03, seed=7)
    rng = np.random.default_rng(0)
    ids = rng.permutation(atoms.n_atoms) + 1
    molecule = ids[np.searchsorted(atoms.ids, atoms.molecule)]  # each molecule its first id
    lobe = np.asarray(atoms.types) == 2
    molecule[~lobe] = ids[~lobe]
    order = np.argsort(ids)
    return atoms.replace(
        ids=ids[order], types=np.asarray(atoms.types)[order], molecule=molecule[order],
        position=np.asarray(atoms.position)[order], diameter=np.asarray(atoms.diameter)[order],
        velocity=np.asarray(atoms.velocity)[order], omega=np.asarray(atoms.omega)[order])


def test_spatial_order_follows_the_z_curve():
    rng = np.random.default_rng(1)
    cells = rng.integers(0, 300, size=(500, 2))
    xy = (cells + rng.uniform(0.1, 0.9, size=cells.shape)) * 0.02
    xy[:, 1] += 0.5
    y0 = np.min(xy[:, 1])  # y counts from the lowest point, x from x_low
    order = systems.spatial_order(xy, 0.0, 10.0, 0.02)
    assert sorted(order) == list(range(len(xy)))
    keys = [_z_key(int(np.floor(x / 0.02)), int(np.floor((y - y0) / 0.02))) for x, y in xy[order]]
    assert keys == sorted(keys)


def test_spatial_order_wraps_x_into_the_box():
    xy = np.array([[0.05, 0.0], [1.05, 0.0], [-0.95, 0.0], [0.55, 0.0]])
    # x = 1.05 and -0.95 are x = 0.05 in a box [0, 1): the same cell, kept in the given order
    np.testing.assert_array_equal(systems.spatial_order(xy, 0.0, 1.0, 0.1), [0, 1, 2, 3])


def test_either_order_holds_the_same_atoms(shuffled):
    built = {order: systems.from_atoms(shuffled, intruder_velocity=0.5, row_order=order)
             for order in systems.ROW_ORDERS}
    (sys_a, state_a, lay_a), (sys_b, state_b, lay_b) = built["spatial"], built["file"]
    assert lay_a.row_order == "spatial" and lay_b.row_order == "file"
    assert not np.array_equal(lay_a.atom_ids, lay_b.atom_ids)
    assert sorted(lay_a.atom_ids) == sorted(lay_b.atom_ids)
    a = systems.to_atoms(state_a, sys_a, lay_a, shuffled.box)
    b = systems.to_atoms(state_b, sys_b, lay_b, shuffled.box)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    radius_of = lambda system, layout: dict(zip(layout.atom_ids, np.asarray(system.radius),  # noqa: E731
                                                   strict=True))
    assert radius_of(sys_a, lay_a) == radius_of(sys_b, lay_b)
    # a dumbbell's two lobes stay side by side, in one body's rows
    body = np.asarray(sys_a.body)
    lobes = slice(sys_a.n_disks, sys_a.n_disks + 2 * sys_a.n_bodies)
    np.testing.assert_array_equal(body[lobes][0::2], body[lobes][1::2])
    by_id = dict(zip(shuffled.ids, shuffled.molecule, strict=True))
    ids = lay_a.atom_ids[lobes]
    assert all(by_id[i] == by_id[j] for i, j in zip(ids[0::2], ids[1::2], strict=True))


def _place(rows, n_disks, n_lobes):
    """A row's fraction of its own range (disks, lobes); -1 for the walls."""
    return np.where(rows < n_disks, rows / n_disks,
                    np.where(rows < n_disks + n_lobes, (rows - n_disks) / n_lobes, -1.0))


def test_spatial_rows_put_touching_grains_close_in_memory(shuffled):
    """What the order is for: a pair's two rows sit at nearby places of their arrays. The
    disks and the lobes are two ranges of rows (a disk-lobe pair is always a range apart),
    so a row's place is its fraction of its own range; the pairs' median distance in that
    measure shrinks from about a third (random) by far."""
    spread = {}
    for order in systems.ROW_ORDERS:
        system, state, _ = systems.from_atoms(shuffled, intruder_velocity=0.5, row_order=order)
        lists, _, _ = prepare(state, system, 0.002)
        real = np.asarray(lists.candidate)
        nd, nl = system.n_disks, 2 * system.n_bodies
        i, j = (_place(np.asarray(rows)[real], nd, nl) for rows in (lists.pair_i, lists.pair_j))
        grains = (i >= 0) & (j >= 0)  # not the walls
        spread[order] = np.median(np.abs(i - j)[grains])
    assert spread["file"] > 0.2, spread
    assert spread["spatial"] < 0.2 * spread["file"], spread


def test_a_run_does_not_depend_on_the_row_order_beyond_rounding(shuffled):
    """The forces are the same sums in another order: after 1 000 steps of the intruder
    ploughing through, every atom is where the other order put it to 1e-12 m, and the drag
    agrees to 1e-9 of its size."""
    params = jg.ContactParams(mu=0.5)
    out = {}
    for order in systems.ROW_ORDERS:
        system, state, layout = systems.from_atoms(shuffled, intruder_velocity=0.5,
                                                   row_order=order)
        state, _, samples, _ = jg.simulate(state, system, params, 2e-6, 1000, sample_every=100)
        out[order] = systems.to_atoms(state, system, layout, shuffled.box), samples
    (a, sa), (b, sb) = out["spatial"], out["file"]
    np.testing.assert_array_equal(a["ids"], b["ids"])
    np.testing.assert_allclose(a["position"], b["position"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(a["velocity"], b["velocity"], rtol=0, atol=1e-9)
    drag_a, drag_b = np.asarray(sa["drag"]), np.asarray(sb["drag"])
    assert np.max(np.abs(drag_a)) > 0  # the intruder touched something
    np.testing.assert_allclose(drag_a, drag_b, rtol=0, atol=1e-9 * np.max(np.abs(drag_b)))


def test_an_unknown_row_order_is_refused(shuffled):
    with pytest.raises(ValueError, match="row_order must be one of"):
        systems.from_atoms(shuffled, row_order="hilbert")


def test_a_checkpoint_remembers_its_row_order(shuffled, tmp_path):
    """Written with the order; one of an earlier version (no `row_order`) reads as "file";
    loading into a system of the other order is refused, naming both."""
    system, state, layout = systems.from_atoms(shuffled, intruder_velocity=0.5)
    lists, state, _ = prepare(state, system, 0.002)
    info = dict(steps_done=0, wall_time_s=0.0, skin=0.002, n_grains=system.n_grains)
    save_checkpoint(tmp_path, state, lists, dict(info, row_order=layout.row_order))
    assert checkpoint_info(tmp_path)["row_order"] == "spatial"
    got, _, _ = load_checkpoint(tmp_path, state, system, "spatial")
    for x, y in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(got),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(RunError, match="'spatial' order, this system in 'file'"):
        load_checkpoint(tmp_path, state, system, "file")
    save_checkpoint(tmp_path, state, lists, info)  # as versions before the row order did
    assert checkpoint_info(tmp_path)["row_order"] == "file"
    with np.load(tmp_path / "checkpoint.npz") as data:
        assert "row_order" not in json.loads(str(data["info"]))
    assert checkpoint_info(tmp_path / "nothing_here") is None
