"""Gradients through the time loop (issue 7): jax.grad of the mean drag over a window against
central finite differences for every parameter, and finite gradients through contact opening,
sliding and neighbor rebuilds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran as jg
from helpers import pushed_chain
from jaxgran import gradients as G
from jaxgran.simulation import default_skin, prepare

DT = 2e-6
# four chunks (a rebuild at the start of each) of 5 samples of 20 steps: 400 steps
WINDOW = dict(n_chunks=4, chunk_samples=5, sample_every=20)

# central-difference step per parameter (relative): small enough that the difference has
# converged (it agrees with the one at half the step, checked below), large enough for
# round-off (the drag carries round-off of ~1e-12 relative). D moves the intruder's surface,
# and so the contact onsets: its drag is smooth only on a finer scale.
FD_STEP = dict(mu=1e-5, kn=1e-5, kt=1e-5, gamma_n=1e-5, gamma_t=1e-5, V=1e-5, D=1e-7,
               rho_A=1e-5)


@pytest.fixture(scope="module")
def window():
    """The pushed chain of `helpers.pushed_chain` (47 grains), its 400-step window."""
    system, state, lists, skin = pushed_chain()
    params = jg.ContactParams(mu=0.5)
    value, grads, final = G.drag_gradient(state, system, lists, params, DT, wrt=G.PARAMETERS,
                                          skin=skin, setup=True, **WINDOW)
    base = G.parameter_values(state, system, params, 20.0)

    def mean_drag(**changes):
        theta = {k: jnp.asarray(changes.get(k, v)) for k, v in base.items()}
        return float(G.window_mean_drag(theta, state, system, lists, params, base, DT,
                                        skin=skin, setup=True, **WINDOW)[0])

    return dict(value=value, grads=grads, base=base, mean_drag=mean_drag, final=final,
                state=state, system=system, lists=lists, skin=skin)


def test_window_value_is_the_mean_drag_a_run_measures(window):
    # the same 400 steps with simulate (rebuilds at other steps) give the same mean drag
    state, lists, samples, _ = jg.simulate(window["state"], window["system"],
                                           jg.ContactParams(mu=0.5), DT, 400, sample_every=20,
                                           skin=window["skin"])
    assert window["value"] == pytest.approx(float(np.mean(samples["drag"])), rel=1e-10)
    assert window["value"] > 1.0  # the intruder pushes grains
    # ... and grains push grains: tangential springs of grain pairs at the window's end
    assert int(np.sum(np.abs(np.asarray(window["final"].springs.grain)).sum(0) > 0)) >= 3


@pytest.mark.parametrize("name", G.PARAMETERS)
def test_gradient_matches_central_differences(window, name):
    x, h = window["base"][name], FD_STEP[name] * abs(window["base"][name])
    f = window["mean_drag"]

    def central(step):
        return (f(**{name: x + step}) - f(**{name: x - step})) / (2 * step)

    fd, fd_half = central(h), central(h / 2)
    assert fd_half == pytest.approx(fd, rel=1e-5)  # the reference itself has converged
    assert window["grads"][name] == pytest.approx(fd, rel=1e-5)
    assert window["grads"][name] != 0.0


def test_a_gradient_at_other_parameter_values_reuses_the_compiled_window(window):
    # the parameters' values are arguments of the program, not constants in it: a loop over
    # mu (a notebook's) neither traces nor compiles the window anew
    before = G._value_and_grad._cache_size()
    value, grads, _ = G.drag_gradient(window["state"], window["system"], window["lists"],
                                      jg.ContactParams(mu=0.41), DT, wrt=G.PARAMETERS,
                                      skin=window["skin"], setup=True, **WINDOW)
    assert G._value_and_grad._cache_size() == before
    # ... and computes there: the forward window at mu = 0.41 (a program of its own)
    assert value != window["value"]
    assert value == pytest.approx(window["mean_drag"](mu=0.41), rel=1e-12)
    assert grads["mu"] != window["grads"]["mu"]


def test_rebuilds_inside_the_window_change_the_lists_and_keep_gradients_finite(window):
    fresh, _, _ = prepare(window["final"], window["system"], window["skin"])

    def pairs(lists):
        keep = np.asarray(lists.candidate)
        return set(zip(np.asarray(lists.pair_i)[keep].tolist(),
                       np.asarray(lists.pair_j)[keep].tolist(), strict=True))

    assert pairs(fresh) != pairs(window["lists"])  # the candidate set changed in the window
    assert all(np.isfinite(v) for v in window["grads"].values())


def collision(mu, offset_y=0.0, spin=0.0):
    """A 1 cm disk thrown at a slow 2 cm intruder; it touches it and bounces off."""
    atoms = jg.AtomData(
        ids=np.array([1, 2]), types=np.array([3, 1]), molecule=np.array([1, 2]),
        position=np.array([[0.0, 0.0], [np.sqrt(0.01500001**2 - offset_y**2), offset_y]]),
        diameter=np.array([0.02, 0.01]), velocity=np.array([[0.0, 0.0], [-1.0, 0.0]]),
        omega=np.array([0.0, spin]), box=(-0.05, 0.05, -0.05, 0.05))
    system, state, _ = jg.from_atoms(atoms, 20.0, "disk", intruder_velocity=0.01)
    skin = default_skin(system)
    lists, state, _ = prepare(state, system, skin)
    params = jg.ContactParams(mu=mu)
    out = G.drag_gradient(state, system, lists, params, DT, n_chunks=4, chunk_samples=5,
                          sample_every=10, skin=skin, setup=True, wrt=G.PARAMETERS)
    return out, state


def test_gradient_is_finite_through_contact_opening():
    (value, grads, final), start = collision(mu=0.5)
    assert value > 0  # the disk pushed the intruder during the window
    assert float(jnp.abs(final.intruder.force).max()) == 0.0  # and has left it
    assert float(final.particles.velocity[0, 0]) > 0  # bounced back
    assert all(np.isfinite(v) for v in grads.values()), grads


def test_gradient_is_finite_through_sliding():
    # an oblique hit on a spinning disk with little friction slides: only then does the
    # tangential force, and so the drag, depend on mu
    (value, grads, _), _ = collision(mu=0.05, offset_y=0.008, spin=200.0)
    assert all(np.isfinite(v) for v in grads.values()), grads
    assert grads["mu"] != 0.0


def test_unknown_parameter_is_refused(window):
    with pytest.raises(ValueError, match="cannot differentiate with respect to"):
        G.drag_gradient(window["state"], window["system"], window["lists"],
                        jg.ContactParams(), DT, wrt=("friction",), skin=window["skin"],
                        **WINDOW)


def test_gradient_with_respect_to_the_initial_state(window):
    state, system, lists = window["state"], window["system"], window["lists"]

    def mean_drag(start):
        return G.window_mean_drag({}, start, system, lists, jg.ContactParams(mu=0.5),
                                  window["base"], DT, skin=window["skin"], setup=True,
                                  **WINDOW)[0]

    grads = jax.grad(mean_drag, allow_int=True)(state)  # (the step counter is an integer)
    # the free disk nearest to the intruder's front
    position = np.asarray(state.particles.position[: system.n_disks])
    k = int(np.argmin(np.where(position[:, 0] > 0, np.hypot(*position.T), np.inf)))
    h = 1e-9
    moved = [state.particles.position.at[k, 0].add(s * h) for s in (+1, -1)]
    values = [float(mean_drag(jg.state.replace(
        state, particles=jg.state.replace(state.particles, position=p)))) for p in moved]
    difference = (values[0] - values[1]) / (2 * h)
    assert float(grads.particles.position[k, 0]) == pytest.approx(difference, rel=1e-5)
    assert abs(difference) > 1.0  # pushing that disk changes the drag


def test_the_recomputed_intruder_law_gives_the_direct_laws_gradient(window, monkeypatch):
    # the intruder's contact law is differentiated by recomputing it from its inputs
    # (`intruder._recomputed_law`); differentiated directly, it must give the same gradient
    import functools

    from jaxgran.core import contact, intruder

    direct = {u: functools.partial(contact.hertz_history, update_spring=u)
              for u in (True, False)}
    monkeypatch.setattr(intruder, "_LAW", direct)
    jax.clear_caches()  # the law is chosen when the window is traced
    value, grads, _ = G.drag_gradient(window["state"], window["system"], window["lists"],
                                      jg.ContactParams(mu=0.5), DT, wrt=G.PARAMETERS,
                                      skin=window["skin"], setup=True, **WINDOW)
    assert float(value) == float(window["value"])
    for name in G.PARAMETERS:
        np.testing.assert_allclose(float(grads[name]), float(window["grads"][name]),
                                   rtol=1e-10, err_msg=name)
