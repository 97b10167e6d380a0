"""Sensitivities of a run's mean drag to its parameters: the gradient of the `drag_mean` that
`summary.json` of `jaxgran run` reports (same config, same steps, same averaging window),
and, because granular flow is chaotic, an estimator that stays meaningful over long runs.

    sensitivity(config, ["contact.mu", "contact.kn"], out_dir) -> sensitivity.json

- `gradient`: d drag_mean / d key through the whole run (`gradients.drag_gradient` from step 0,
  transient masked as in the summary). Exact for the discrete trajectory, so a central
  difference of two runs at key +- h checks it; but trajectories separate exponentially, and
  over a long run this derivative is dominated by that growth (benchmarks/RESULTS.md measures
  over what window it stays close to the finite differences).
- `estimate +- estimate_err`: the mean and standard error of the gradients of `windows`
  short windows of `window_steps` steps, started from states of the run spread over its
  averaging part, each with its start state held fixed. It is the derivative of the drag's
  response over a window shorter than the separation time, averaged over the flow: a biased
  but bounded estimator of d<F_D>/d key, with an error bar from its scatter.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from ..io import atomic, run_folder
from . import config as cfg
from . import experiment
from ..core import neighbors as nl
from ..engine.gradients import ListsDidNotHold, drag_gradient
from ..engine.simulation import default_skin, simulate
from ..core.state import replace

__all__ = ["KEYS", "TRUSTED_STEPS", "gradient_lists", "parse_wrt", "sensitivity"]

#: windows longer than this (steps at the paper's dt) are where trajectory gradients were
#: measured to separate from finite differences (benchmarks/RESULTS.md, issue 7)
TRUSTED_STEPS = 2000

#: what a gradient is tried again with when its lists did not hold (`ListsDidNotHold`): more
#: room (x `gradient_lists`'s) after an overflow, shorter chunks (at most these many steps)
#: after a particle outran half the skin within one
ROOM = (1.0, 2.0, 4.0)
CHUNK_STEPS = (200, 100, 50)

#: config keys a sensitivity can be taken of, and their names in `gradients.PARAMETERS`
KEYS = {"contact.mu": "mu", "contact.kn": "kn", "contact.kt": "kt",
        "contact.gamma_n": "gamma_n", "contact.gamma_t": "gamma_t",
        "intruder.velocity": "V", "intruder.diameter": "D", "grains.areal_density": "rho_A"}


def parse_wrt(text: str | list[str], option: str = "--wrt") -> list[str]:
    """`"contact.mu,contact.kn"` -> the keys, checked. **Raises:** `cfg.ConfigError`."""
    keys = [k.strip() for k in (text.split(",") if isinstance(text, str) else text) if k.strip()]
    if not keys:
        raise cfg.ConfigError(f"{option} needs at least one key, e.g. {option} contact.mu")
    for key in keys:
        if key not in KEYS:
            raise cfg.ConfigError(f"{option}: {key} is not a continuous parameter of the drag; "
                                  f"the keys are {', '.join(KEYS)}")
    if len(set(keys)) < len(keys):
        raise cfg.ConfigError(f"{option}: a key is named twice ({', '.join(keys)})")
    return keys


def chunk_samples_for(total_samples: int, sample_every: int, target_steps: int = 200) -> int:
    """The largest divisor of `total_samples` with at most `target_steps` steps per chunk."""
    best = 1
    for k in range(1, max(1, target_steps // sample_every) + 1):
        if total_samples % k == 0:
            best = k
    return best


def gradient_lists(state, system, skin, room: float = 1.0):
    """Contact lists for a differentiated loop, with springs emptied to match: generous
    capacities (`room` times more still), because a rebuild inside the differentiated loop
    cannot reallocate.

    **Returns:** `(lists, state)`."""
    lists = nl.allocate(state, system, skin, capacity_multiplier=2.0 * room,
                        pair_multiplier=1.6 * room, intruder_capacity=None)
    if room > 1.0:
        lists = nl.allocate(state, system, skin, capacity_multiplier=2.0 * room,
                            pair_multiplier=1.6 * room,
                            intruder_capacity=int(room * lists.intruder_neighbors.shape[-1]))
    return lists, replace(state, springs=nl.empty_springs(lists))


def sensitivity(config: dict, keys: list[str], out_dir: str | Path | None = None,
                windows: int = 0, window_steps: int | None = None, quiet: bool = False,
                whole_run: bool = True) -> dict:
    """Gradients of a run's `drag_mean` with respect to `keys` (see the module docstring).

    **Arguments:** a resolved run config; `keys` from `KEYS`; `out_dir` (default
    `output.dir`) receives `sensitivity.json`; `windows` short windows of `window_steps`
    steps (default 10 samples) for the estimator (0: none); `whole_run=False` skips the
    gradient through the whole run (its cost is several runs; over a long run it is not a
    useful sensitivity anyway) and reports the forward run's `drag_mean` only.

    **Returns:** the content of `sensitivity.json`.
    """
    say = (lambda text: None) if quiet else (lambda text: print(text, flush=True))
    keys = parse_wrt(keys)
    names = [KEYS[k] for k in keys]
    experiment.check_config(config)
    _, system, state, _, params, source, warning = experiment.prepare_run(config, say)
    if warning:
        say(warning)
    run = config["run"]
    dt, every = run["dt"], run["sample_every"]
    steps = experiment.step_count(config)
    total = steps // every
    v = experiment.velocity_of(config)
    travelled = v * dt * every * np.arange(1, total + 1)
    mask = (travelled >= run["transient"]).astype(np.float64)
    skin = default_skin(system)
    rho = config["grains"]["areal_density"]
    say(f"jaxgran sens: d drag_mean / d {', '.join(keys)} over {steps} steps "
        f"({system.n_grains} grains)")
    t0 = time.perf_counter()
    if whole_run:
        value, grads, _ = _gradient(state, system, params, dt, total, every, skin, names, rho,
                                    mask=mask, setup=True, say=say)
    else:
        _, _, samples, _ = simulate(state, system, params, dt, steps, sample_every=every,
                                    skin=skin)
        value, grads = float(np.sum(np.asarray(samples["drag"]) * mask) / mask.sum()), {}
    gradient_s = time.perf_counter() - t0
    result = dict(drag_mean=value, steps=steps, samples_averaged=int(mask.sum()),
                  n_grains=system.n_grains, gradient_wall_time_s=gradient_s,
                  packing=source, parameters={})
    if steps > TRUSTED_STEPS and whole_run:
        result["warning"] = (
            f"the run has {steps} steps: trajectory gradients of this chaotic flow were measured "
            f"to leave the finite differences beyond a few thousand steps (beyond {TRUSTED_STEPS} "
            "they grow exponentially), so 'gradient' is the exact derivative of this discrete "
            "trajectory but not a useful sensitivity; use the short-window estimate "
            "(--windows) or differences of runs with error bars. Over so many steps round-off "
            "also makes this run's trajectory, and so drag_mean, another realization than "
            "`jaxgran run`'s (equal within the scatter, not to round-off).")
    estimates = _window_estimates(config, state, system, params, names, skin, mask,
                                  windows, window_steps, rho, say) if windows else {}
    for key, name in zip(keys, names, strict=True):
        table, field = key.split(".")
        entry = dict(value=float(config[table][field] if not isinstance(config[table][field],
                                                                         list)
                                 else config[table][field][0]),
                     **({"gradient": grads[name]} if whole_run else {}))
        entry.update(estimates.get(name, {}))
        result["parameters"][key] = entry
    folder = Path(out_dir or config["output"]["dir"])
    folder.mkdir(parents=True, exist_ok=True)
    atomic.write_text(folder / "sensitivity.json", run_folder.json_text(result))
    return result


def _gradient(state, system, params, dt, total, every, skin, names, rho, mask=None,
              setup=False, springs_from=None, say=print):
    """`drag_gradient` over `total` samples of `every` steps from `state`, on lists made here
    (`gradient_lists`; the springs carried from the lists `springs_from` where given), tried
    again with more room (`ROOM`) or shorter chunks (`CHUNK_STEPS`) while its lists do not
    hold. **Returns:** `(value, grads, final_state)`; **Raises:** `ListsDidNotHold` when the
    last try did not hold either."""
    room, length = 0, 0
    while True:
        lists, at = gradient_lists(state, system, skin, ROOM[room])
        if springs_from is not None:
            at = replace(at, springs=nl.carry_springs(springs_from, lists, state.springs))
        chunk = chunk_samples_for(total, every, CHUNK_STEPS[length])
        try:
            return drag_gradient(at, system, lists, params, dt, n_chunks=total // chunk,
                                 chunk_samples=chunk, sample_every=every, skin=skin, wrt=names,
                                 areal_density=rho, mask=mask, setup=setup)
        except ListsDidNotHold as err:
            if err.overflow and room + 1 < len(ROOM):
                room += 1
                change = f"lists with {ROOM[room]:g}x the room"
            elif not err.overflow and any(
                    chunk_samples_for(total, every, n) < chunk for n in CHUNK_STEPS[length + 1:]):
                while chunk_samples_for(total, every, CHUNK_STEPS[length]) >= chunk:
                    length += 1
                change = f"chunks of at most {CHUNK_STEPS[length]} steps"
            else:
                raise
            say(f"  ({err}; again, with {change})")


def _window_estimates(config, state, system, params, names, skin, mask, windows,
                      window_steps, rho, say=print) -> dict:
    """Gradients of `windows` short windows started along the run, mean and standard error."""
    run = config["run"]
    dt, every = run["dt"], run["sample_every"]
    window_steps = window_steps or 10 * every
    if window_steps % every:
        raise cfg.ConfigError(f"--window ({window_steps}) must be a multiple of "
                              f"run.sample_every ({every})")
    first = int(np.argmax(mask > 0)) * every  # the first averaged sample's step
    steps = experiment.step_count(config)
    if first + windows * window_steps > steps:
        raise cfg.ConfigError(f"{windows} windows of {window_steps} steps do not fit in the "
                              f"averaged part of the run ({steps - first} steps)")
    spacing = max(window_steps, ((steps - first) // windows) // every * every)
    # the forward run, stopping at each window's start
    starts = [first + k * spacing for k in range(windows)]
    current, current_lists, done = state, None, 0
    values = {name: [] for name in names}
    for start in starts:
        if start > done:
            current, current_lists, _, _ = simulate(current, system, params, dt, start - done,
                                                    sample_every=every, skin=skin,
                                                    lists=current_lists, setup=done == 0)
            done = start
        _, grads, _ = _gradient(current, system, params, dt, window_steps // every, every, skin,
                                names, rho, setup=done == 0, springs_from=current_lists, say=say)
        for name in names:
            values[name].append(grads[name])
    out = {}
    for name, got in values.items():
        got = np.asarray(got)
        out[name] = dict(estimate=float(got.mean()),
                         estimate_err=float(got.std(ddof=1) / math.sqrt(len(got)))
                         if len(got) > 1 else float("nan"),
                         window_steps=window_steps, windows=len(got))
    return out


def read(folder: str | Path) -> dict:
    return json.loads((Path(folder) / "sensitivity.json").read_text())
