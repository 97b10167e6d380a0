"""The paper's analyses of a run (docs/observables.md; the paper's Sections III A-E): what is
sampled, and how it is reduced to the figures' numbers.

Per sample (inside the jitted chunk, every `run.sample_every` steps, with the other samples;
`observer`): the contacts of the step's last force evaluation are evaluated once
(`contacts.sampled_contacts`) and give

- `intruder_stress`: the intruder's scalar stress (Fig. 5's PDF is over its samples),
- `profile_sum`, `profile_count` `[B]`, `grain_stress_mean`: the strip ahead of the intruder
  (`stress_profile.strip_profile`, Fig. 4) and the system's mean stress,
- `angle_count`, `angle_force` `[A]`: `N_ctheta` and `P_theta` of the sample
  (`angular.angular_distribution`, Fig. 6),
- `contacts_a`, `contacts_b`, `intruder_a`, `intruder_b`: the dumbbell contact types of Fig. 3
  (`contacts.classify_dumbbell_contacts`),
- `wall_top`, `wall_bottom`: the normal force the grains exert on each wall per unit length
  of wall (N/m, positive when they push the wall outward; `wall_forces`),
- `max_overlap` for the run's guard.

Per frame (every `analysis.fields_every` steps, between chunks, `frame_fields`): the
Glasser-Goldhirsch fields of `coarse_graining.py` on a grid in the intruder's frame, summed
over the frames after the transient by `FieldAverage`.

Reduction (`reduce_samples`, host side): samples after the transient (the same mask as
`summary.json`'s drag) are averaged; `sigma_s` gets an error bar from 10 blocks of samples (the
slope of each block's profile; the spread of those over sqrt(10)).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from . import coarse_graining as cg
from .angular import angle_bins, angular_distribution
from .sampled_contacts import pair_branch, classify_dumbbell_contacts, sampled_contacts
from ..core.neighbors import for_steps, minimum_image
from ..core.observables import largest_overlap
from .stress import pressure_like, stress_from_virial, virial_from_contacts
from .stress_profile import decline_slope, profile_centres, strip_profile

#: `sampled_contacts` jitted on its own, for the programs below that call it (the chunk's
#: sample, the field frames, the force network): traced once for all of them where their
#: arguments agree (XLA inlines the call, so each program computes what it did)
_contacts = jax.jit(sampled_contacts, static_argnames=("half_step",))

__all__ = ["SAMPLE_KEYS", "AnalysisSpec", "FieldAverage", "FieldSpec", "field_spec",
           "force_network", "frame_fields", "observer", "reduce_samples", "sample_analyses",
           "spec", "summary_keys"]

#: per-sample keys of the analyses (beyond `timeseries.csv`'s columns), kept in `samples.npz`
SAMPLE_KEYS = ("step", "intruder_stress", "profile_sum", "profile_count", "grain_stress_mean",
               "angle_count", "angle_force", "contacts_a", "contacts_b", "intruder_a",
               "intruder_b", "wall_top", "wall_bottom")


@dataclasses.dataclass(frozen=True)
class AnalysisSpec:
    """The knobs of the per-sample analyses (hashable: one compiled chunk per spec) and of
    their reduction. The study layer makes one from a config (`study.specs.analysis_spec`);
    the config's defaults are these (`study/config.py` reads them from here).

    `pdf_bins` only shapes the host-side reduction (`reduce_samples`), never the compiled
    sampling: it is left out of equality and hashing, so specs that differ in it share their
    compiled chunks and a scan's batch.
    """

    angle_bin: float = 10.0  # deg
    profile_bin: float = 0.01  # m
    profile_bins: int = 15
    pdf_bins: int = dataclasses.field(default=40, compare=False)  # the stress PDF's bins


@dataclasses.dataclass(frozen=True)
class FieldSpec:
    """The coarse-graining grid and kernel (hashable). The study layer makes one from a config
    (`study.specs.field_spec`); `radius` and `cutoff` are the config's defaults."""

    radius: float = 0.15  # m, the disk around the intruder
    spacing: float = 0.005  # m
    width: float = 0.01  # m, w
    cutoff: float = 3.0  # in units of w


def _direction(velocity):
    """Unit direction of motion (+x for an intruder at rest)."""
    speed = jnp.sqrt(jnp.sum(velocity * velocity))
    return jnp.where(speed > 0, velocity / jnp.where(speed > 0, speed, 1.0),
                     jnp.array([1.0, 0.0], velocity.dtype))


def _relative(position, origin, system):
    dx, dy = minimum_image(position[:, 0] - origin[0], position[:, 1] - origin[1], system)
    return jnp.stack([dx, dy], -1)


def _grain_mask(system):
    return jnp.arange(system.n_particles) < system.n_mobile


def wall_forces(contacts, position, system) -> dict:
    """Normal force of the grains on each wall per unit length of wall. Jittable.

    The force on a wall disk from a grain is minus the grain's pair force (`contacts.force`
    is on `i` from `j`). The walls' rows are the last `n_walls`; a wall disk above the mean
    height of the wall disks belongs to the top wall. The outward normal is `+y` at the top,
    `-y` at the bottom, so a compressed packing gives positive values on both walls (see
    docs/observables.md, wall normal forces).

    **Arguments:** `contacts` (`Contacts` of the state), `position` `[N, 2]`, `system`.

    **Returns:** dict of scalars `wall_top`, `wall_bottom` (N/m; 0 without walls).
    """
    i, j = contacts.pair_i, contacts.pair_j
    n = system.n_particles
    wall_y = position[:, 1]
    is_wall_i = (i >= system.n_mobile) & (i < n)
    is_wall_j = (j >= system.n_mobile) & (j < n)
    # force on the wall side of each pair (walls never pair with walls)
    on_wall_y = jnp.where(is_wall_j, -contacts.force[:, 1],
                          jnp.where(is_wall_i, contacts.force[:, 1], 0.0))
    wall_row = jnp.where(is_wall_j, j, i)
    middle = jnp.mean(wall_y[system.n_mobile:]) if system.n_walls else 0.0
    top = jnp.take(wall_y, wall_row, mode="clip") > middle
    touching = contacts.touching & (is_wall_i | is_wall_j)
    top_force = jnp.sum(jnp.where(touching & top, on_wall_y, 0.0))
    bottom_force = jnp.sum(jnp.where(touching & ~top, -on_wall_y, 0.0))
    return dict(wall_top=top_force / system.lx, wall_bottom=bottom_force / system.lx)


def sample_analyses(state, system, lists, params, dt, analysis: AnalysisSpec) -> dict:
    """Everything `observer` samples, at one state. Jittable (`analysis` static)."""
    c = _contacts(state, system, lists, params, dt)
    tensors = stress_from_virial(virial_from_contacts(c, system), system)
    sigma = pressure_like(tensors["grain"])
    direction = _direction(state.intruder.velocity)
    radius = system.intruder_radius
    profile = strip_profile(_relative(state.particles.position, state.intruder.position, system),
                            sigma, _grain_mask(system), direction, radius, radius,
                            analysis.profile_bin, analysis.profile_bins)
    angles = angular_distribution(c.intruder_branch, c.intruder_normal, c.intruder_touching,
                                  direction, radius, analysis.angle_bin)
    return dict(intruder_stress=pressure_like(tensors["intruder"]),
                profile_sum=profile["sum"], profile_count=profile["count"],
                grain_stress_mean=profile["mean"], angle_count=angles["count"],
                angle_force=angles["force_per_arc"], **classify_dumbbell_contacts(c, system),
                **wall_forces(c, state.particles.position, system))


@functools.cache
def observer(dt: float, analysis: AnalysisSpec | None = None):
    """The extra sampled observables of a run (one function per `dt` and spec, so compiled
    chunks are reused): the analyses above and the largest overlap over the smaller radius
    (for the overlap guard)."""
    analysis = analysis or AnalysisSpec()

    def observe(state, system, lists, params):
        return dict(sample_analyses(state, system, lists, params, dt, analysis),
                    max_overlap=largest_overlap(state, system, lists))

    return observe


# --------------------------------------------------------------------------------------------
# coarse-grained fields


def _max_radius(system) -> float:
    return float(np.max(np.asarray(system.radius)))


def _near(position, origin, system, reach):
    """`[N]` bool: within a square of half-width `reach` around `origin` (minimum image)."""
    d = _relative(position, origin, system)
    return (jnp.abs(d[:, 0]) <= reach) & (jnp.abs(d[:, 1]) <= reach)


def _reaches(grid: cg.PointGrid, fields: FieldSpec, max_branch: float) -> float:
    """How far from the origin a particle or a contact's first centre can be and still
    reach a grid point."""
    return grid.half_count * grid.spacing + fields.cutoff * fields.width + max_branch


@functools.partial(jax.jit, static_argnames=("fields", "grid", "max_branch"))
def _near_counts(state, system, lists, origin, fields: FieldSpec, grid: cg.PointGrid,
                 max_branch: float):
    """How many particles and grain-pair candidates can reach the grid (host sizes the
    selection with these)."""
    reach = _reaches(grid, fields, max_branch)
    position = state.particles.position
    near = _near(position, origin, system, reach)
    # touching as the contact law decides it (`rsq < (r_i + r_j)^2`), with a margin so that
    # the count is never below the pairs the law finds touching
    branch = pair_branch(position, lists.pair_i, lists.pair_j, system)
    reach_sq = (lists.radius_i + lists.radius_j) ** 2 * (1.0 + 1e-9)
    touching = lists.candidate & (jnp.sum(branch * branch, axis=-1) < reach_sq)
    near_pair = touching & jnp.take(near, lists.pair_i, mode="fill", fill_value=False)
    return jnp.sum(near & _grain_mask(system)), jnp.sum(near_pair)


def _select(mask, capacity: int):
    """Indices `[capacity]` of the True entries of `mask` (padded with `len(mask)`)."""
    return jnp.nonzero(mask, size=capacity, fill_value=mask.shape[0])[0]


@functools.partial(jax.jit, static_argnames=("fields", "grid", "max_grain_branch",
                                             "max_intruder_branch", "n_particles", "n_pairs"))
def _frame_fields(state, system, lists, params, dt, origin, fields: FieldSpec, grid: cg.PointGrid,
                  max_grain_branch: float, max_intruder_branch: float, n_particles: int,
                  n_pairs: int):
    c = _contacts(state, system, lists, params, dt)
    p = state.particles
    grain = _grain_mask(system)
    # only what can reach the grid is deposited (the rest would be dropped off the grid): on
    # a paper-size box that is about 1% of the particles and pairs
    reach = _reaches(grid, fields, max_grain_branch)
    near = _near(p.position, origin, system, reach)
    chosen = _select(near & grain, n_particles)
    density = cg.density_fields(grid, origin, jnp.take(p.position, chosen, axis=0, mode="clip"),
                                jnp.take(system.radius, chosen, mode="clip"),
                                jnp.take(p.velocity, chosen, axis=0, mode="clip"),
                                fields.width, fields.cutoff, system.lx,
                                mask=chosen < system.n_particles)
    near_pair = c.touching & jnp.take(near, c.pair_i, mode="fill", fill_value=False)
    pairs = _select(near_pair, n_pairs)
    valid = pairs < near_pair.shape[0]
    x_i = jnp.take(p.position, jnp.take(c.pair_i, pairs, mode="clip"), axis=0, mode="clip")
    stress = cg.stress_field(grid, origin, x_i, jnp.take(c.branch, pairs, axis=0, mode="clip"),
                             jnp.take(c.force, pairs, axis=0, mode="clip"), fields.width,
                             fields.cutoff, system.lx, mask=valid,
                             max_branch=max_grain_branch)
    # intruder pairs: i is the grain, j the intruder; the branch runs from the grain's centre
    # to the intruder's, so the line integral passes through the intruder, as in Eq. (6)
    near_intruder = cg.stress_field(
        grid, origin, jnp.take(p.position, c.intruder_neighbors, axis=0, mode="clip"),
        c.intruder_branch, c.intruder_force, fields.width, fields.cutoff, system.lx,
        mask=c.intruder_touching, max_branch=max_intruder_branch)
    return dict(area_fraction=density["area_fraction"], momentum=density["momentum"],
                stress=stress["stress"] + near_intruder["stress"],
                too_long=stress["too_long"] + near_intruder["too_long"],
                missed=(jnp.sum(near & grain) > n_particles) | (jnp.sum(near_pair) > n_pairs))


def _capacities(system, fields: FieldSpec, grid: cg.PointGrid, reach: float,
                n_pair_slots: int) -> tuple[int, int]:
    """Selection sizes that hold every particle and touching pair that can reach the grid,
    from geometry alone, so that they are the same at every frame of a run (one
    compilation) and on a resumed run.

    Particles: the square of half-width `reach` (`_near`), widened by the largest radius,
    holds at most its area over the smallest particle's (grains do not overlap beyond a few
    percent of a radius; 10% margin), and never more than the system has. Pairs: a
    touching pair with its first particle in that square joins two disks of a planar
    contact graph whose vertices lie in the square widened by one more diameter; a planar
    graph of V vertices has at most 3V edges.
    """
    radius = np.asarray(system.radius)
    r_min, r_max = float(np.min(radius)), float(np.max(radius))
    height = system.ly if not system.periodic_y else np.inf

    def holds(half_width):
        area = min(2 * half_width, system.lx) * min(2 * half_width, height)
        return int(1.1 * area / (math.pi * r_min**2)) + 16

    n_particles = min(holds(reach + r_max), system.n_mobile)
    n_pairs = min(3 * holds(reach + 3 * r_max), n_pair_slots)
    return max(n_particles, 1), max(n_pairs, 1)


def _bucket(count: int) -> int:
    """A selection size for `count` entries: 1.1 count rounded up to a quarter of its power of
    two (at most ~35% padding, few distinct sizes so few compilations)."""
    target = 1.1 * count + 16
    quarter = 1 << max(2, math.floor(math.log2(target)) - 2)
    return int(math.ceil(target / quarter) * quarter)


def frame_fields(state, system, lists, params, dt, fields: FieldSpec, origin=None) -> dict:
    """The coarse-grained fields of one frame, in the intruder's frame (grid of
    `coarse_graining.grid(fields.radius, fields.spacing)` centred on the intruder, or on
    `origin` `[2]` when given).

    Area fraction and momentum density from the disks and lobes (not walls, not the
    intruder); the contact stress from every touching pair (grain-grain, grain-wall and
    grain-intruder), with the forces of the step's last evaluation. Only the particles and
    pairs that can reach the grid are evaluated, selected into arrays sized by a geometric
    bound (`_capacities`: the same at every frame, so a run compiles this once); a frame that
    exceeded it would be redone with sizes from its own counts, so none is left out.

    **Returns:** dict of numpy arrays `area_fraction [m, n]`, `momentum [m, n, 2]`,
    `stress [m, n, 2, 2]`. **Raises:** `RuntimeError` when a touching pair was longer than
    the stencil covers or the selection missed something (it would have been dropped).
    """
    grid = cg.grid(fields.radius, fields.spacing)
    r_max = _max_radius(system)
    origin = state.intruder.position if origin is None else jnp.asarray(origin)
    reach = _reaches(grid, fields, 2 * r_max)
    n_particles, n_pairs = _capacities(system, fields, grid, reach, int(lists.pair_i.shape[0]))
    # the lists as a chunk takes them: one program whatever the lists' cutoff, and the
    # contacts' trace shared with the chunk's (`_contacts`)
    lists = for_steps(lists)
    out = _frame_fields(state, system, lists, params, dt, origin, fields, grid, 2 * r_max,
                        r_max + float(system.intruder_radius), n_particles, n_pairs)
    if bool(out["missed"]):
        # more than the geometric bound (grains overlapping far beyond a run's guard): size
        # the selection from the counts of this frame instead (another compilation)
        counted = (int(v) for v in _near_counts(state, system, lists, origin, fields, grid,
                                                2 * r_max))
        out = _frame_fields(state, system, lists, params, dt, origin, fields, grid, 2 * r_max,
                            r_max + float(system.intruder_radius),
                            *(_bucket(c) for c in counted))
    if int(out["too_long"]) or bool(out["missed"]):
        raise RuntimeError(f"coarse-graining: {int(out['too_long'])} touching pairs longer "
                           "than the stencil covers, or particles or pairs beyond the "
                           f"selection ({bool(out['missed'])}) (a bug: please report it)")
    return {k: np.asarray(v) for k, v in out.items() if k not in ("too_long", "missed")}


class FieldAverage:
    """Running sums of `frame_fields` over frames; `result()` gives the time averages.

    The velocity field is the ratio of the averages, `<momentum> / <area_fraction>` (NaN where
    no grain ever came), not the average of per-frame ratios, so that a point a grain passes
    only now and then is weighted by how often it is covered.
    """

    def __init__(self, fields: FieldSpec, sums: dict | None = None, frames: int = 0):
        self.fields = fields
        self.sums = sums
        self.frames = frames

    def add(self, frame: dict) -> None:
        if self.sums is None:
            self.sums = {k: np.array(v, dtype=np.float64) for k, v in frame.items()}
        else:
            for k, v in frame.items():
                self.sums[k] += v
        self.frames += 1

    def result(self) -> dict:
        """Time-averaged fields (empty dict before any frame)."""
        if not self.frames:
            return {}
        grid = cg.grid(self.fields.radius, self.fields.spacing)
        mean = {k: v / self.frames for k, v in self.sums.items()}
        phi = mean["area_fraction"]
        with np.errstate(invalid="ignore", divide="ignore"):
            velocity = np.where(phi[..., None] > 0, mean["momentum"] / phi[..., None], np.nan)
        return dict(mean, velocity=velocity, pressure=np.asarray(cg.pressure(mean["stress"])),
                    shear=np.asarray(cg.shear(mean["stress"])), inside=np.asarray(grid.inside),
                    offsets_x=np.asarray(grid.offsets_x), offsets_y=np.asarray(grid.offsets_y),
                    frames=np.asarray(self.frames))

    def contents(self) -> dict:
        """What `fields.npz` holds: the averages and the grid (`result`), the raw sums and
        the spec (`spec_<key>`); empty before any frame."""
        out = self.result()
        if not out:
            return {}
        return dict(out, **self.arrays(),
                    **{f"spec_{k}": v for k, v in dataclasses.asdict(self.fields).items()})

    def arrays(self) -> dict:
        """The running sums as flat arrays (`sum_<field>`, `frames`), for a checkpoint."""
        return dict({f"sum_{k}": v for k, v in (self.sums or {}).items()},
                    frames=np.asarray(self.frames))

    @classmethod
    def from_arrays(cls, fields: FieldSpec, arrays: dict) -> FieldAverage:
        """The inverse of `arrays`."""
        sums = {k[4:]: np.array(v) for k, v in arrays.items() if k.startswith("sum_")}
        return cls(fields, sums or None, int(arrays["frames"]))


# --------------------------------------------------------------------------------------------
# reduction of the samples


def _block_slopes(samples: dict, keep, centres, n_blocks: int = 10) -> float:
    """Standard error of `sigma_s` from the slopes of `n_blocks` consecutive blocks."""
    index = np.flatnonzero(keep)
    if len(index) < 2 * n_blocks:
        return float("nan")
    slopes = []
    for block in np.array_split(index, n_blocks):
        total = samples["profile_sum"][block].sum(0)
        count = samples["profile_count"][block].sum(0)
        with np.errstate(invalid="ignore", divide="ignore"):
            profile = np.where(count > 0, total / count, np.nan)
        slopes.append(decline_slope(centres, profile,
                                    samples["grain_stress_mean"][block].mean())["sigma_s"])
    slopes = np.asarray(slopes)
    slopes = slopes[np.isfinite(slopes)]
    if len(slopes) < 2:
        return float("nan")
    return float(slopes.std(ddof=1) / math.sqrt(len(slopes)))


def _stress_pdf(stress, bins: int):
    """PDF of the positive stresses on logarithmic bins (the samples in compression: an
    intruder touching nothing has zero stress, a spike that a PDF of the loaded states leaves
    out; its share is `loaded_fraction`). Normalized over the positive samples."""
    loaded = stress[stress > 0]
    if len(loaded) < 2 or loaded.min() == loaded.max():
        return np.zeros(0), np.zeros(0)
    edges = np.geomspace(loaded.min(), loaded.max() * (1 + 1e-12), bins + 1)
    return np.histogram(loaded, bins=edges, density=True)


def reduce_samples(samples: dict, keep, analysis: AnalysisSpec,
                   pdf_bins: int | None = None) -> dict:
    """The time-averaged analyses of a run's samples (host side).

    **Arguments:** `samples` (arrays with a leading sample axis, keys `SAMPLE_KEYS`), `keep`
    `[S]` bool (after the transient), `analysis`, `pdf_bins` (default `analysis.pdf_bins`;
    kept for callers that passed it separately).

    **Returns:** a JSON-ready dict: `profile` (distance, sigma, count, system mean and the
    fit), `sigma_s`, `sigma_s_err`, `angular` (bin centres, `N_ctheta`, `P_theta`),
    `intruder_stress` (mean over all samples, `loaded_fraction` of samples in compression,
    and the PDF of the loaded samples on log bins: `pdf`, `edges`), `contact_types` (means per
    sample).
    """
    keep = np.asarray(keep, bool)
    n = int(keep.sum())
    centres = profile_centres(analysis.profile_bin, analysis.profile_bins)
    total = samples["profile_sum"][keep].sum(0)
    count = samples["profile_count"][keep].sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        profile = np.where(count > 0, total / count, np.nan)
    system_mean = float(samples["grain_stress_mean"][keep].mean()) if n else float("nan")
    fit = decline_slope(centres, profile, system_mean)
    _, theta = angle_bins(analysis.angle_bin)
    stress = np.asarray(samples["intruder_stress"])[keep]
    density, edges = _stress_pdf(stress, analysis.pdf_bins if pdf_bins is None else pdf_bins)
    types = {k: float(np.mean(samples[k][keep])) if n else float("nan")
             for k in ("contacts_a", "contacts_b", "intruder_a", "intruder_b")}
    return dict(
        samples_averaged=n,
        sigma_s=fit["sigma_s"], sigma_s_err=_block_slopes(samples, keep, centres),
        profile=dict(distance=centres.tolist(), sigma=profile.tolist(), count=count.tolist(),
                     system_mean=system_mean, bin_width=analysis.profile_bin, fit=fit),
        angular=dict(theta=list(theta), bin_width=analysis.angle_bin,
                     n_contacts=(samples["angle_count"][keep].mean(0) if n
                                 else np.full(len(theta), np.nan)).tolist(),
                     force_per_arc=(samples["angle_force"][keep].mean(0) if n
                                    else np.full(len(theta), np.nan)).tolist()),
        intruder_stress=dict(mean=float(stress.mean()) if n else float("nan"),
                             loaded_fraction=float(np.mean(stress > 0)) if n else float("nan"),
                             pdf=density.tolist(), edges=edges.tolist()),
        contact_types=types,
    )


def summary_keys(reduced: dict) -> dict:
    """The scalars of `reduce_samples` that go into `summary.json` (and a scan's table)."""
    types = reduced["contact_types"]
    return dict(sigma_s=reduced["sigma_s"], sigma_s_err=reduced["sigma_s_err"],
                intruder_stress_mean=reduced["intruder_stress"]["mean"],
                contacts_a_mean=types["contacts_a"], contacts_b_mean=types["contacts_b"])


# --------------------------------------------------------------------------------------------
# the force network of one state (for the force-chain snapshot)


@jax.jit
def _network(state, system, lists, params, dt):
    c = _contacts(state, system, lists, params, dt)
    p = state.particles.position
    start = jnp.take(p, c.pair_i, axis=0, mode="clip")
    near = jnp.take(p, c.intruder_neighbors, axis=0, mode="clip")
    # each segment runs from i's centre along the minimum-image branch, so it never spans
    # the periodic box
    return dict(start=jnp.concatenate([start, near]),
                end=jnp.concatenate([start - c.branch, near - c.intruder_branch]),
                normal=jnp.concatenate([c.normal, c.intruder_normal]),
                touching=jnp.concatenate([c.touching, c.intruder_touching]),
                with_intruder=jnp.concatenate([jnp.zeros(c.touching.shape, bool),
                                               jnp.ones(c.intruder_touching.shape, bool)]))


def force_network(state, system, lists, params, dt) -> dict:
    """The touching contacts of a state as segments between centres, with their normal forces.

    **Returns:** dict of numpy arrays: `start`, `end` `[K, 2]` (m), `normal` `[K]` (N),
    `with_intruder` `[K]` bool, and the particles: `position` `[N, 2]`, `radius` `[N]`,
    `kind` `[N]` (0 disk, 1 lobe, 2 wall), `intruder_position` `[2]`, `intruder_radius`,
    `lx`, `step`.
    """
    # the lists as a chunk takes them (see `frame_fields`)
    net = {k: np.asarray(v)
           for k, v in _network(state, system, for_steps(lists), params, dt).items()}
    on = net.pop("touching")
    n = system.n_particles
    kind = np.full(n, 2)
    kind[:system.n_disks] = 0
    kind[system.n_disks:system.n_mobile] = 1
    return dict({k: v[on] for k, v in net.items()},
                position=np.asarray(state.particles.position), radius=np.asarray(system.radius),
                kind=kind, intruder_position=np.asarray(state.intruder.position),
                intruder_radius=np.asarray(system.intruder_radius), lx=np.asarray(system.lx),
                step=np.asarray(state.step))


#: names that moved to the study layer (the config dict is read there only), kept importable
#: from here for old scripts: `jaxgran.analysis.spec(config)` still works, with a warning
_MOVED = {"spec": "analysis_spec", "field_spec": "field_spec"}


def __getattr__(name):
    if name in _MOVED:
        import importlib
        import warnings

        warnings.warn(f"jaxgran.analysis.{name} moved to jaxgran.study.specs.{_MOVED[name]}",
                      DeprecationWarning, stacklevel=2)
        # by name at call time: the analysis layer does not import the study layer
        return getattr(importlib.import_module("jaxgran.study.specs"), _MOVED[name])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
