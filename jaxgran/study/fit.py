"""Fitting the model to an observed series of the intruder's force: `jaxgran fit`.

    fit(config, "intruder_force.txt", ["contact.mu", "contact.kn"], out_dir) -> fit.json

The run starts from the config's packing at the config's values and is compared, sample by
sample, with the observed force on the intruder (`io.series`: a CSV with named columns or a
LAMMPS `fix ave/time` file). The misfit is the relative squared error

    m(theta) = sum_k |F_sim(t_k; theta) - F_obs(t_k)|^2 / sum_k |F_obs(t_k)|^2

over the observed samples (the x component, and y when the file has it), minimized over the
logarithms of the parameters (so steps are relative and values stay positive) by optax's
L-BFGS with its zoom line search, in stages: first over the first eighth of the series, then
a quarter, a half and all of it (`stages`), each stage starting from the last one's values.
Over a short span the series depends smoothly on the parameters; over a long one a dense
packing's series is a sequence of contact events whose timing moves with them, and a start
30-50% off lands in a local minimum (measured on the default 555-grain packing: from
mu = 0.35, k_n = 2.8e9 the fit of 3 000 steps at once stopped at 0.61, 1.4e9 with 12%
misfit). The gradient comes from `jax.grad` through the loop
(`engine.gradients.window_series`), in windows of `window` steps: within a window it is
exact, and each window starts from the state the earlier ones reached at the current
parameters, held fixed (the exact derivative of a long chaotic run is dominated by its
exponential growth; benchmarks/RESULTS.md measures over what window it stays meaningful).

Before fitting, each parameter's *sensitivity* is measured by central differences of the
series at +-5% of it: the RMS change of the series, relative to the series' RMS, per unit
relative change of the parameter, after the other fitted parameters have compensated as
well as they can (`1 / sqrt(((J^T J)^-1)_ii)` of the normalized Jacobian J). A parameter
below `min_sensitivity` is refused: the data cannot identify it.

Uncertainties are those of least squares: `cov = s^2 (J^T J)^-1` at the optimum, with
`s^2 = RSS / (n - p)` and J by central differences at +-0.1%. They treat the residuals as
independent, which samples of a correlated series are not, and for a series made by the same
model (a LAMMPS run of the same law) they are the size of the round-off between the codes.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..engine.gradients import check_lists, parameter_values, window_series
from ..engine.simulation import default_skin
from ..io import atomic, run_folder
from ..io.series import read_force_series
from . import config as cfg
from . import experiment
from .sensitivity import KEYS, chunk_samples_for, gradient_lists, parse_wrt

__all__ = ["DEFAULT_WINDOW", "FitError", "fit", "parse_fit_keys", "read"]

#: steps per differentiated window: the window study (benchmarks/RESULTS.md) found jax.grad
#: within 1e-5 of finite differences up to about this many steps
DEFAULT_WINDOW = 1000
#: the relative change of a parameter for the sensitivity check, and for the Jacobian at the
#: optimum (below the first the misfit is not smooth on every packing: contacts open and close)
SENSITIVITY_STEP = 0.05
JACOBIAN_STEP = 1e-3
#: the lists' room (x `sensitivity.gradient_lists`'s) tried in turn where they overflow
ROOM = (1.0, 2.0, 4.0)


class FitError(ValueError):
    """The data cannot identify a parameter, or the fit cannot proceed; one line."""


def fit(config: dict, target: str | Path, keys, out_dir: str | Path | None = None,
        window: int | None = None, iterations: int = 40, columns=None, step_offset: int = 0,
        min_sensitivity: float = 0.01, tolerance: float = 1e-7, stages: int = 4,
        quiet: bool = False) -> dict:
    """Fit `keys` (config keys, those of `jaxgran sens` but `intruder.velocity`) to the
    observed series `target`.

    **Arguments:**
    - `config`: a resolved run config (its packing, its values as the starting point).
    - `target`: the observed series (`io.series.read_force_series`; `columns`, `step_offset`).
    - `window`: steps per differentiated window (default `DEFAULT_WINDOW`, a multiple of the
      series' spacing).
    - `iterations`: the most L-BFGS iterations per stage; a stage stops earlier when no
      parameter moves by more than `tolerance` (relative) in an iteration.
    - `stages`: the fit matches the first 1/2^(stages-1) of the series first, then twice as
      much, and so on to all of it, each stage starting from the last one's values (1: the
      whole series at once).
    - `min_sensitivity`: the smallest sensitivity (see the module docstring) a fitted
      parameter may have.

    **Returns:** the content of `fit.json` (also written to `out_dir`, default
    `output.dir`, with `fit.png`). **Raises:** `FitError`, `cfg.ConfigError`, `InputError`.
    """
    say = (lambda text: None) if quiet else (lambda text: print(text, flush=True))
    keys = parse_fit_keys(keys)
    experiment.check_config(config)
    observed = read_force_series(target, columns, dt=config["run"]["dt"],
                                 step_offset=step_offset)
    _, system, state, _, params, source, warning = experiment.prepare_run(config, say)
    if warning:
        say(warning)
    skin = default_skin(system)
    plan = _plan(observed, window, _chunk_steps(state, skin, config["run"]["dt"]))
    names = [KEYS[k] for k in keys]
    base = parameter_values(state, system, params, config["grains"]["areal_density"])
    start = np.array([base[n] for n in names])
    say(f"jaxgran fit: {', '.join(keys)} to {len(observed.step)} samples of {observed.path} "
        f"({plan['steps']} steps in {plan['n_windows']} windows of {plan['window']}; "
        f"{system.n_grains} grains)")
    t0 = time.perf_counter()
    spans = _spans(observed, stages)
    for room in ROOM:
        # a rebuild inside the differentiated loop cannot reallocate: where the grains crowd
        # more than the start's lists allow, start again with more room (and recompile)
        lists, at = gradient_lists(state, system, skin, room)

        def model_for(series, plan, at=at, lists=lists):
            return _Model(series, plan, at, system, lists, params, base, names,
                          config["run"]["dt"], skin)

        model = model_for(observed, plan)
        try:
            sensitivity = model.sensitivity(np.zeros(len(names)), SENSITIVITY_STEP)
            _refuse_weak(keys, sensitivity, min_sensitivity)
            u, history = np.zeros(len(names)), []
            for stage, span in enumerate(spans):
                part = observed.first(span)
                here = model if span == spans[-1] else model_for(
                    part, _plan(part, min(plan["window"], span), plan["chunk_steps"]))
                say(f"  stage {stage + 1} of {len(spans)}: the first {span} steps")
                u, rows = _minimize(here, u, iterations, tolerance, start, say)
                history += [dict(row, stage=stage + 1, span=span) for row in rows]
            # everything that runs the model again, inside the retry: a step of the
            # Jacobian's differences can crowd the lists too
            jac, residual = model.jacobian(u, JACOBIAN_STEP)
            by_window = model.misfit_by_window(u)
            start_series, fitted_series = model.checked_series(np.zeros(len(names))), \
                model.checked_series(u)
            break
        except _Overflow:
            if room == ROOM[-1]:
                raise FitError("the contact lists overflowed inside the fitted windows even "
                               f"with {room:g}x their room: the grains crowd far beyond the "
                               "packing's density; fit a shorter target") from None
            say(f"  the contact lists overflowed: again with {2 * room:g}x their room")
    fitted = start * np.exp(u)
    covariance = _covariance(jac, residual)
    sigma = fitted * np.sqrt(np.diag(covariance)) if covariance is not None else \
        np.full(len(names), np.nan)
    result = dict(target=str(observed.path), columns=list(observed.columns),
                  components=list(observed.components), samples=int(len(observed.step)),
                  sample_every=plan["every"], steps=plan["steps"], window=plan["window"],
                  windows=plan["n_windows"], n_grains=system.n_grains, packing=source,
                  misfit_start=float(model.misfit(jnp.zeros(len(names)))),
                  misfit=float(model.misfit(jnp.asarray(u))), stages=spans,
                  misfit_by_window=by_window, iterations=len(history) - len(spans),
                  wall_time_s=time.perf_counter() - t0, parameters={}, history=history)
    for k, key in enumerate(keys):
        result["parameters"][key] = dict(
            start=float(start[k]), value=float(fitted[k]), uncertainty=float(sigma[k]),
            sensitivity=float(sensitivity[k]))
    if covariance is not None:
        d = np.sqrt(np.diag(covariance))
        result["correlation"] = (covariance / np.outer(d, d)).tolist()
    folder = Path(out_dir or config["output"]["dir"])
    folder.mkdir(parents=True, exist_ok=True)
    atomic.write_text(folder / "fit.json", run_folder.json_text(result))
    _figure(folder / "fit.png", model.dt, observed, start_series, fitted_series, keys,
            history)
    return result


def _chunk_steps(state, skin, dt) -> int:
    """Steps per chunk (the lists are rebuilt at each): at most 200, and short enough that
    a grain at twice the fastest speed of the start moves a quarter of the skin."""
    speed = max(float(np.max(np.linalg.norm(np.asarray(state.particles.velocity), axis=-1),
                             initial=0.0)),
                float(np.linalg.norm(np.asarray(state.intruder.velocity))), 1e-9)
    return max(1, min(200, int(0.25 * skin / (2 * speed * dt))))


def parse_fit_keys(text) -> list[str]:
    """The keys of `--fit`, checked (`sensitivity.parse_wrt`, less the intruder's velocity).
    **Raises:** `cfg.ConfigError`."""
    keys = parse_wrt(text, "--fit")
    if "intruder.velocity" in keys:
        # V lives in the state (the intruder's velocity and origin), which each window's
        # start holds fixed: its gradient would see the first window only
        raise cfg.ConfigError("--fit: intruder.velocity cannot be fitted (the intruder's "
                              "speed is part of the state each window starts from); fit the "
                              "contact parameters, intruder.diameter or grains.areal_density")
    return keys


def _refuse_weak(keys, sensitivity, min_sensitivity) -> None:
    weak = [(k, s) for k, s in zip(keys, sensitivity, strict=True) if not s >= min_sensitivity]
    if weak:
        raise FitError("; ".join(
            f"{k} cannot be identified from this series: changing it by 100% changes the "
            f"series by {100 * s:.2g}% of its RMS once the other parameters compensate "
            f"(--min-sensitivity {min_sensitivity:g})" for k, s in weak)
            + ": fit without it, or against a series in which it matters")


class _Overflow(ValueError):
    """The lists overflowed at a rebuild inside the window (retried with more room)."""


def _spans(observed, stages: int) -> list[int]:
    """The fitted spans of the stages: the last is the whole series, each earlier one half
    the next (rounded up to the spacing), none with fewer than 10 samples of nonzero force
    (a span before the first contact has nothing to fit)."""
    every, last = observed.spacing, int(observed.step[-1])
    touching = observed.step[np.any(observed.force != 0, axis=1)]
    shortest = int(touching[min(9, len(touching) - 1)])
    spans = [last]
    for _ in range(stages - 1):
        span = math.ceil(spans[0] / 2 / every) * every
        if span < shortest or span >= spans[0]:
            break
        spans.insert(0, span)
    return spans


def _plan(observed, window, chunk_steps=200):
    """Sampling, window length and number of windows for the observed steps."""
    every = observed.spacing
    if every > chunk_steps:
        raise FitError(f"{observed.path}: the samples are {every} steps apart, more than the "
                       f"{chunk_steps} steps the contact lists can be trusted for at this "
                       "packing's speeds (they are rebuilt between samples only): give a "
                       f"series sampled at least every {chunk_steps} steps")
    window = int(window or max(every, DEFAULT_WINDOW // every * every))
    if window % every:
        raise cfg.ConfigError(f"--window ({window}) must be a multiple of the series' "
                              f"spacing ({every} steps)")
    last = int(observed.step[-1])
    n_windows = math.ceil(last / window)
    per_window = window // every
    return dict(every=every, window=window, n_windows=n_windows, steps=n_windows * window,
                chunk_steps=chunk_steps, chunk=chunk_samples_for(per_window, every, chunk_steps),
                index=(observed.step // every - 1).astype(np.int64))


class _Model:
    """The simulated series as a function of the log-parameters `u` (`[p]`), and the misfit."""

    def __init__(self, observed, plan, state, system, lists, params, base, names, dt, skin):
        self.observed, self.plan, self.names, self.skin = observed, plan, names, skin
        self.base, self.dt = base, dt
        axes = [("x", "y").index(c) for c in observed.components]
        obs = jnp.asarray(observed.force)
        index = jnp.asarray(plan["index"])
        scale = float(np.sum(observed.force ** 2))
        per_window = plan["window"] // plan["every"]

        def series(u):
            theta = {n: base[n] * jnp.exp(u[k]) for k, n in enumerate(names)}
            forces, aux = window_series(theta, state, system, lists, params, base, dt,
                                        plan["n_windows"], per_window // plan["chunk"],
                                        plan["chunk"], plan["every"], skin)
            return forces[index][:, axes], aux

        def misfit(u):
            return jnp.sum((series(u)[0] - obs) ** 2) / scale

        self.series = jax.jit(series)
        self.misfit = jax.jit(misfit)
        self.value_and_grad = jax.jit(jax.value_and_grad(misfit))

    def checked_series(self, u) -> np.ndarray:
        """The simulated series at `u` `[S, C]`, refused if the lists missed a contact."""
        forces, (moved, overflow, _) = self.series(jnp.asarray(u))
        if bool(overflow):
            raise _Overflow("the contact lists overflowed at a rebuild inside the windows "
                            "(the grains crowd beyond the packing's density)")
        check_lists(float(moved), False, self.skin)
        return np.asarray(forces)

    def jacobian(self, u, step):
        """Central differences `d series / d u` `[S * C, p]`, and the residual at `u`."""
        columns = []
        for k in range(len(u)):
            e = np.zeros(len(u))
            e[k] = step
            columns.append((self.checked_series(u + e) - self.checked_series(u - e)).ravel()
                           / (2 * step))
        residual = (self.checked_series(u) - self.observed.force).ravel()
        return np.stack(columns, axis=1), residual

    def sensitivity(self, u, step) -> np.ndarray:
        """Per parameter: RMS change of the series (relative to its RMS) per unit relative
        change, the others compensating (0 where the Jacobian is singular)."""
        jac, _ = self.jacobian(u, step)
        jac = jac / math.sqrt(float(np.sum(self.observed.force ** 2)))
        gram = jac.T @ jac
        # a tiny ridge keeps the inverse finite where two parameters compensate exactly
        # (or one does nothing): its sensitivity then comes out ~1e-6, below any threshold
        ridge = 1e-12 * max(float(np.trace(gram)), 1e-300)
        inverse = np.linalg.inv(gram + ridge * np.eye(len(u)))
        return 1.0 / np.sqrt(np.diag(inverse))

    def misfit_by_window(self, u) -> list[float]:
        """The relative misfit of each window's samples: growing along the run where the
        simulated trajectory leaves the observed one (chaos) rather than by the parameters."""
        sim = self.checked_series(u)
        window = np.asarray(self.plan["index"]) // (self.plan["window"] // self.plan["every"])
        out = []
        for w in range(self.plan["n_windows"]):
            sel = window == w
            denom = float(np.sum(self.observed.force[sel] ** 2))
            out.append(float(np.sum((sim[sel] - self.observed.force[sel]) ** 2) / denom)
                       if denom > 0 else float("nan"))
        return out


def _minimize(model, u, iterations, tolerance, start, say):
    """L-BFGS (optax, zoom line search) on the log-parameters from `u`; returns
    `(u, history)`."""
    import optax

    optimizer = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(model.misfit)

    @jax.jit
    def iterate(u, state):
        value, grad = value_and_grad(u, state=state)
        updates, state = optimizer.update(grad, state, u, value=value, grad=grad,
                                          value_fn=model.misfit)
        return optax.apply_updates(u, updates), state, value

    u = jnp.asarray(u, jnp.float64)
    state = optimizer.init(u)
    history = []
    for k in range(iterations + 1):
        model.checked_series(u)  # a step the lists could not follow is refused, not fitted
        new, new_state, value = iterate(u, state)
        history.append(dict(iteration=k, misfit=float(value),
                            values=(start * np.exp(np.asarray(u))).tolist()))
        say(f"  iteration {k}: misfit {float(value):.3e}, "
            + ", ".join(f"{v:.6g}" for v in history[-1]["values"]))
        moved = float(jnp.max(jnp.abs(new - u)))
        if k == iterations or not np.isfinite(float(value)) or moved < tolerance:
            break
        u, state = new, new_state
    if not np.isfinite(history[-1]["misfit"]):
        raise FitError("the misfit became NaN during the fit (a step to parameters where the "
                       "run is unstable): start closer, or fit fewer parameters")
    return np.asarray(u), history


def _covariance(jac, residual):
    n, p = jac.shape
    if n <= p:
        return None
    s2 = float(residual @ residual) / (n - p)
    try:
        return s2 * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return None


def _figure(path, dt, observed, start_series, fitted_series, keys, history):
    from ..report.figures import draw_fit

    draw_fit(path, observed.step * dt, observed.force, start_series, fitted_series,
             list(observed.components), keys, history)


def read(folder: str | Path) -> dict:
    import json

    return json.loads((Path(folder) / "fit.json").read_text())

