"""Fitting the model to an observed series of the intruder's force: `jaxgran fit`.

    fit(config, "intruder_force.txt", ["contact.mu", "contact.kn"], out_dir) -> fit.json
    fit(config, "intruder_force.txt", keys, out_dir, positions="dump.atoms",
        positions_weight=1e3)                        # the grains' positions as well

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

Positions (`positions`, `jaxgran fit --positions DUMP`): a LAMMPS text dump (`dump custom`
with an `id` column and `x y` or `xu yu`, other columns ignored, any order;
`io.series.read_positions`) of the same run adds a second term,

    m_pos(theta) = sum_k sum_i |x_i(t_k; theta) - x_i,obs(t_k)|^2
                   / sum_k sum_i |x_i,obs(t_k) - x_i(0)|^2

over the dump's frames k (after step 0) and its grain atoms i (disks and lobes, matched to
the packing's particle rows by LAMMPS atom id, `systems.Layout.atom_ids`; the walls' and
the intruder's positions are prescribed, not predicted, and are left out), x periodic
(minimum image, so wrapped `x` and unwrapped `xu` both work), and the misfit is
`m + positions_weight * m_pos`. The scale is the observed atoms' squared displacement from
the packing the run starts from: like the force term's `sum |F_obs|^2`, it makes the term
dimensionless, independent of the numbers of atoms and frames, and 1 for a model in which
nothing moves (as the force term is 1 for a model without force). It also means that motion
no parameter changes (free flight, an imposed flow) dilutes the term: in
`tests/test_fit.py`'s squeezed box a start 40-50% off misses the positions by 4e-5 of their
displacement against 9e-2 of the force series, so that test weights the positions by 1e3
to make them count about as much; the default weight is 1, and `fit.json` records both
terms at the start and the end to choose one by. A frame's timestep follows the series'
convention (`step_offset` applies to both) and must be one of the series' sample steps: the
positions are recorded at every sample inside the differentiated windows
(`window_series(..., rows=)`), so the gradient sees them as it sees the force. The force
series is required (its samples set the run's grid and the windows).

Before fitting, each parameter's *sensitivity* is measured by central differences of the
series at +-5% of it: the RMS change of the series (with positions: of the series and the
positions scaled as in the misfit), relative to the series' RMS, per unit relative change of
the parameter, after the other fitted parameters have compensated as
well as they can (`1 / sqrt(((J^T J)^-1)_ii)` of the normalized Jacobian J). A parameter
below `min_sensitivity` is refused: the data cannot identify it.

Uncertainties are those of least squares: `cov = s^2 (J^T J)^-1` at the optimum, with
`s^2 = RSS / (n - p)` and J by central differences at +-0.1% (of the residuals whose squares
sum to the misfit, positions included). They treat the residuals as
independent, which samples of a correlated series are not, and for a series made by the same
model (a LAMMPS run of the same law) they are the size of the round-off between the codes.

For a reader, with the gradients it rests on and `jaxgran sens`: `docs/gradients.md`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..core.neighbors import minimum_image
from ..engine.gradients import check_lists, parameter_values, window_series
from ..engine.simulation import default_skin
from ..io import atomic, run_folder
from ..io.errors import InputError
from ..io.lammps_data import TYPE_DISK, TYPE_LOBE
from ..io.series import PositionFrames, read_force_series, read_positions
from . import config as cfg
from . import experiment
from .sensitivity import KEYS, chunk_samples_for, gradient_lists, parse_wrt

__all__ = ["DEFAULT_WINDOW", "FitError", "check_positions", "fit", "parse_fit_keys", "read"]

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
        quiet: bool = False, positions: str | Path | None = None,
        positions_weight: float = 1.0) -> dict:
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
    - `positions`: a LAMMPS text dump of the observed atoms (`io.series.read_positions`;
      `step_offset` applies to it too), matched by atom id to the packing's particles: the
      misfit gains its positions term (module docstring), times `positions_weight`.

    **Returns:** the content of `fit.json` (also written to `out_dir`, default
    `output.dir`, with `fit.png`): `misfit_start`, `misfit` the whole misfit,
    `force_misfit_start`, `force_misfit` its force term, and with `positions` a `positions`
    entry (`file`, `columns`, `frames`, `atoms` used, `ignored` (walls, the intruder),
    `first_step`, `last_step`, `weight`, `scale_m2` (the term's denominator),
    `misfit_start`, `misfit` (before the weight), `misfit_by_frame`).
    **Raises:** `FitError`, `cfg.ConfigError`, `InputError` (the dump's faults before
    anything compiles: `check_positions`).
    """
    say = (lambda text: None) if quiet else (lambda text: print(text, flush=True))
    keys = parse_fit_keys(keys)
    experiment.check_config(config)
    observed = read_force_series(target, columns, dt=config["run"]["dt"],
                                 step_offset=step_offset)
    frames = read_positions(positions, step_offset) if positions is not None else None
    if not positions_weight >= 0:
        raise cfg.ConfigError(f"--positions-weight must be >= 0, got {positions_weight}")
    atoms, system, state, layout, params, source, warning = experiment.prepare_run(config, say)
    if warning:
        say(warning)
    skin = default_skin(system)
    plan = _plan(observed, window, _chunk_steps(state, skin, config["run"]["dt"]))
    aim = None if frames is None else _Positions.of(frames, observed, atoms, layout, state,
                                                    system, plan["every"], positions_weight)
    names = [KEYS[k] for k in keys]
    base = parameter_values(state, system, params, config["grains"]["areal_density"])
    start = np.array([base[n] for n in names])
    say(f"jaxgran fit: {', '.join(keys)} to {len(observed.step)} samples of {observed.path} "
        + ("" if aim is None else f"and {aim.describe()} ")
        + f"({plan['steps']} steps in {plan['n_windows']} windows of {plan['window']}; "
        f"{system.n_grains} grains)")
    t0 = time.perf_counter()
    spans = _spans(observed, stages)
    for room in ROOM:
        # a rebuild inside the differentiated loop cannot reallocate: where the grains crowd
        # more than the start's lists allow, start again with more room (and recompile)
        lists, at = gradient_lists(state, system, skin, room)

        def model_for(series, plan, at=at, lists=lists):
            return _Model(series, plan, at, system, lists, params, base, names,
                          config["run"]["dt"], skin,
                          None if aim is None else aim.first(int(series.step[-1])))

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
            terms = [model.terms(np.zeros(len(names))), model.terms(u)]
            by_frame = None if aim is None else model.positions_misfit_by_frame(u)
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
                  force_misfit_start=terms[0][0], force_misfit=terms[1][0],
                  misfit_by_window=by_window, iterations=len(history) - len(spans),
                  wall_time_s=time.perf_counter() - t0, parameters={}, history=history)
    if aim is not None:
        result["positions"] = dict(aim.record(), misfit_start=terms[0][1],
                                   misfit=terms[1][1], misfit_by_frame=by_frame)
    for k, key in enumerate(keys):
        result["parameters"][key] = dict(
            start=float(start[k]), value=float(fitted[k]), uncertainty=float(sigma[k]),
            sensitivity=float(sensitivity[k]))
    if covariance is not None:
        d = np.outer(*2 * [np.sqrt(np.diag(covariance))])
        # NaN, not a warning, where a residual of exactly zero leaves no uncertainty
        result["correlation"] = np.divide(covariance, d, out=np.full_like(d, np.nan),
                                          where=d > 0).tolist()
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


def check_positions(frames: PositionFrames, series, atoms) -> np.ndarray:
    """Check observed positions against the force series' steps and the packing's atoms.

    **Arguments:** `frames` (`io.series.read_positions`), `series` (the force target, whose
    samples set the run's grid), `atoms` (the packing's `AtomData`; None: the grid alone).

    **Returns:** the ids `[A]` of the dumped grain atoms (disks and lobes, sorted): the walls'
    and the intruder's positions are prescribed, not predicted, and are left out (None
    without `atoms`). **Raises:** `InputError` naming the dump and the fault.
    """
    every, last = series.spacing, int(series.step[-1])
    off = frames.step[(frames.step % every != 0) | (frames.step > last)]
    if len(off):
        raise InputError(f"{frames.path}: the frame at step {off[0]} is not on the run's grid "
                         f"(the target's samples: every {every} steps up to step {last}; "
                         f"{len(off)} frames off it)")
    if atoms is None:
        return None
    ids, types = np.asarray(atoms.ids), np.asarray(atoms.types)
    unknown = frames.ids[~np.isin(frames.ids, ids)]
    if len(unknown):
        raise InputError(f"{frames.path}: atom ids {', '.join(map(str, unknown[:5]))} "
                         f"({len(unknown)} in all) are not in the packing the fit starts from "
                         f"({len(ids)} atoms, ids {ids.min()} to {ids.max()})")
    grains = ids[np.isin(types, (TYPE_DISK, TYPE_LOBE))]
    used = frames.ids[np.isin(frames.ids, grains)]
    if not len(used):
        raise InputError(f"{frames.path}: the dump holds no grain (only walls or the "
                         "intruder, whose motion is prescribed): nothing to fit")
    return used


@dataclasses.dataclass(frozen=True)
class _Positions:
    """The positions term: the observed grain atoms' frames and their rows in the system."""

    frames: PositionFrames  # the used atoms only: position [F, A, 2]
    rows: np.ndarray  # [A] their particle rows
    start: np.ndarray  # [A, 2] their positions in the packing (step 0)
    index: np.ndarray  # [F] the sample each frame is (`window_series`'s sample k)
    system: object  # for the minimum image (x periodic)
    scale: float  # sum |x_obs - x_start|^2 over the frames and atoms (m^2)
    weight: float
    ignored: int  # dumped atoms left out (walls, the intruder)

    @classmethod
    def of(cls, frames, series, atoms, layout, state, system, every, weight):
        """The term for `frames` (`check_positions` first); **Raises:** `InputError`."""
        used = check_positions(frames, series, atoms)
        row_of = {int(i): k for k, i in enumerate(np.asarray(layout.atom_ids))}
        keep = np.isin(frames.ids, used)
        rows = np.array([row_of[int(i)] for i in frames.ids[keep]], dtype=np.int64)
        frames = dataclasses.replace(frames, ids=frames.ids[keep],
                                     position=frames.position[:, keep])
        start = np.asarray(state.particles.position)[rows]
        aim = cls(frames, rows, start, frames.step // every - 1, system, 0.0, float(weight),
                  int(np.sum(~keep)))._scaled()
        if aim is None:
            raise InputError(f"{frames.path}: the dumped grains are where the packing has "
                             "them in every frame: nothing to fit")
        return aim

    def _scaled(self):
        """This term with its scale from its frames (None if the atoms never move)."""
        scale = float(np.sum(self.difference(self.start[None])))
        return dataclasses.replace(self, scale=scale) if scale > 0 else None

    def first(self, steps: int):
        """The term over the frames up to step `steps` (None if none, or none moved)."""
        keep = self.frames.step <= steps
        if not np.any(keep):
            return None
        return dataclasses.replace(self, frames=self.frames.first(steps),
                                   index=self.index[keep])._scaled()

    def difference(self, where):
        """`|x_sim - x_obs|^2` `[F, A]` (minimum image) for simulated positions `[F, A, 2]`."""
        d = jnp.asarray(where) - jnp.asarray(self.frames.position)
        dx, dy = minimum_image(d[..., 0], d[..., 1], self.system)
        return dx * dx + dy * dy

    def misfit(self, where):
        """The positions term (relative, before the weight) of simulated positions."""
        return jnp.sum(self.difference(where)) / self.scale

    def describe(self) -> str:
        return (f"{len(self.frames.step)} frames of {len(self.rows)} grain atoms in "
                f"{self.frames.path}")

    def record(self) -> dict:
        return dict(file=self.frames.path, columns=list(self.frames.columns),
                    frames=len(self.frames.step), atoms=len(self.rows), ignored=self.ignored,
                    first_step=int(self.frames.step[0]), last_step=int(self.frames.step[-1]),
                    weight=self.weight, scale_m2=self.scale)


class _Model:
    """The simulated series as a function of the log-parameters `u` (`[p]`), and the misfit
    (with `aim`, a `_Positions`, its positions term too)."""

    def __init__(self, observed, plan, state, system, lists, params, base, names, dt, skin,
                 aim=None):
        self.observed, self.plan, self.names, self.skin = observed, plan, names, skin
        self.base, self.dt, self.aim = base, dt, aim
        axes = [("x", "y").index(c) for c in observed.components]
        obs = jnp.asarray(observed.force)
        index = jnp.asarray(plan["index"])
        scale = float(np.sum(observed.force ** 2))
        per_window = plan["window"] // plan["every"]
        # the positions' residuals in force units: |residual|^2 = scale * misfit
        self.factor = 0.0 if aim is None else math.sqrt(aim.weight * scale / aim.scale)

        def outputs(u):
            theta = {n: base[n] * jnp.exp(u[k]) for k, n in enumerate(names)}
            recorded, aux = window_series(theta, state, system, lists, params, base, dt,
                                          plan["n_windows"], per_window // plan["chunk"],
                                          plan["chunk"], plan["every"], skin,
                                          rows=None if aim is None else aim.rows)
            if aim is None:
                return recorded[index][:, axes], None, aux
            forces, where = recorded
            return forces[index][:, axes], where[jnp.asarray(aim.index)], aux

        def misfit(u):
            forces, where, _ = outputs(u)
            force = jnp.sum((forces - obs) ** 2) / scale
            return force if aim is None else force + aim.weight * aim.misfit(where)

        self.outputs = jax.jit(outputs)
        self.misfit = jax.jit(misfit)
        self.value_and_grad = jax.jit(jax.value_and_grad(misfit))

    def terms(self, u) -> tuple[float, float]:
        """The force term and the positions term (before its weight; 0 without) at `u`,
        from `outputs` (no program of their own to compile)."""
        forces, where = self.checked_outputs(u)
        force = float(np.sum((forces - self.observed.force) ** 2)
                      / np.sum(self.observed.force ** 2))
        return force, (0.0 if where is None else float(self.aim.misfit(where)))

    def checked_outputs(self, u):
        """The simulated series at `u` `[S, C]` and the positions at the frames `[F, A, 2]`
        (None without `aim`), refused if the lists missed a contact."""
        forces, where, (moved, overflow, _) = self.outputs(jnp.asarray(u))
        if bool(overflow):
            raise _Overflow("the contact lists overflowed at a rebuild inside the windows "
                            "(the grains crowd beyond the packing's density)")
        check_lists(float(moved), False, self.skin)
        return np.asarray(forces), (None if where is None else np.asarray(where))

    def checked_series(self, u) -> np.ndarray:
        """The simulated series at `u` `[S, C]`, refused if the lists missed a contact."""
        return self.checked_outputs(u)[0]

    def _data(self, u) -> np.ndarray:
        """The simulated data at `u`, flat: the series, then the positions times `factor`."""
        forces, where = self.checked_outputs(u)
        return forces.ravel() if where is None else np.concatenate(
            [forces.ravel(), self.factor * where.ravel()])

    def jacobian(self, u, step):
        """Central differences `d data / d u` `[S * C (+ F * A * 2), p]`, and the residual at
        `u` (the positions' in force units: `|residual|^2 = sum |F_obs|^2 * misfit`)."""
        columns = []
        for k in range(len(u)):
            e = np.zeros(len(u))
            e[k] = step
            columns.append((self._data(u + e) - self._data(u - e)) / (2 * step))
        forces, where = self.checked_outputs(u)
        residual = (forces - self.observed.force).ravel()
        if where is not None:
            d = jnp.asarray(where) - jnp.asarray(self.aim.frames.position)
            residual = np.concatenate([residual, self.factor * np.stack(
                [np.asarray(a) for a in minimum_image(d[..., 0], d[..., 1], self.aim.system)],
                axis=-1).ravel()])
        return np.stack(columns, axis=1), residual

    def positions_misfit_by_frame(self, u) -> list[float]:
        """The positions term of each frame alone (relative to that frame's displacements)."""
        where = self.checked_outputs(u)[1]
        error = np.sum(np.asarray(self.aim.difference(where)), axis=1)
        moved = np.sum(np.asarray(self.aim.difference(self.aim.start[None])), axis=1)
        return [float(e / m) if m > 0 else float("nan") for e, m in zip(error, moved,
                                                                         strict=True)]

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
    # optax's initial state holds weakly typed scalars that its updates return strongly
    # typed: cast them now, or `iterate` is traced and compiled a second time at iteration 1
    state = jax.tree.map(lambda leaf: jnp.asarray(leaf, leaf.dtype), optimizer.init(u))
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

